//! `cargo +nightly fuzz run tle493d_decode`: see fuzz/README.md.
#![no_main]

// One harness for every target (and tests/fuzz_regressions.rs): each
// target uses one of its functions.
#[allow(dead_code)]
#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::tle493d_decode(data));
