#![no_main]
//! Fuzz target `config_toml`: see `aegis_fuzz::checks::config_toml`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::config_toml(data));
