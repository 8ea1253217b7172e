#![no_main]
//! Fuzz target `episode_npz`: see `aegis_fuzz::checks::episode_npz`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::episode_npz(data));
