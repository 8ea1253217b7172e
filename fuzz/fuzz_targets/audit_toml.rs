#![no_main]
//! Fuzz target `audit_toml`: see `aegis_fuzz::checks::audit_toml`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::audit_toml(data));
