#![no_main]
//! Fuzz target `probe`: see `aegis_fuzz::checks::probe`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::probe(data));
