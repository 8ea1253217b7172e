#![no_main]
//! Fuzz target `traces_csv`: see `aegis_fuzz::checks::traces_csv`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::traces_csv(data));
