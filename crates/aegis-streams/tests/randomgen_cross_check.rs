//! The stream against an independent implementation: PyPI `randomgen` 2.5.1
//! (`Philox(number=4, width=32)`, numpy 2.4.6, Python 3.11.7). The generating
//! script, randomgen's counter conventions and the vectors are in
//! `tests/data/randomgen_philox.md`; this test parses the vectors from there so
//! the two cannot drift apart.

use aegis_streams::Stream;
use rand_core::RngCore;

fn vector(name: &str) -> Vec<u32> {
    let text = include_str!("data/randomgen_philox.md");
    let line = text
        .lines()
        .find(|l| l.starts_with(&format!("{name}: ")))
        .unwrap_or_else(|| panic!("vector {name} missing from randomgen_philox.md"));
    line[name.len() + 2..]
        .split_whitespace()
        .map(|w| u32::from_str_radix(w, 16).expect("hex word"))
        .collect()
}

#[test]
fn case_a_three_blocks_from_the_start() {
    let mut s = Stream::from_parts([0x0123_4567, 0x89ab_cdef], [0xdead_beef, 0x00c0_ffee]);
    let got: Vec<u32> = (0..12).map(|_| s.next_u32()).collect();
    assert_eq!(got, vector("case_a"));
}

#[test]
fn case_b_carries_across_the_low_counter_word() {
    let mut s = Stream::from_parts([0xffff_ffff, 0x0000_0001], [0, 0]);
    s.seek_block(0xffff_ffff);
    let got: Vec<u32> = (0..8).map(|_| s.next_u32()).collect();
    assert_eq!(got, vector("case_b"));
}
