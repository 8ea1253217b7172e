#![no_main]
//! Fuzz target `plan_toml`: see `aegis_fuzz::checks::plan_toml`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::plan_toml(data));
