#![no_main]
//! Fuzz target `ledger_jsonl`: see `aegis_fuzz::checks::ledger_jsonl`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| aegis_fuzz::checks::ledger_jsonl(data));
