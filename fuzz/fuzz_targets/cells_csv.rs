#![no_main]
//! Fuzz target `cells_csv`: see `aegis_fuzz::checks::cells_csv`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::cells_csv(data));
