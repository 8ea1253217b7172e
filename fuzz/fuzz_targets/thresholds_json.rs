#![no_main]
//! Fuzz target `thresholds_json`: see `aegis_fuzz::checks::thresholds_json`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::thresholds_json(data));
