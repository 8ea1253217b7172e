#![no_main]
//! Fuzz target `summary_json`: see `aegis_fuzz::checks::summary_json`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::summary_json(data));
