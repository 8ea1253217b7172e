#![no_main]
//! Fuzz target `worker_frame`: see `aegis_fuzz::checks::worker_frame`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::worker_frame(data));
