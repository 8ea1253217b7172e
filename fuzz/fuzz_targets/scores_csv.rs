#![no_main]
//! Fuzz target `scores_csv`: see `aegis_fuzz::checks::scores_csv`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::scores_csv(data));
