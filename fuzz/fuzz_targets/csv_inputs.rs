//! `cargo +nightly fuzz run csv_inputs`: see fuzz/README.md.
#![no_main]

// One harness for every target (and tests/fuzz_regressions.rs): each
// target uses one of its functions.
#[allow(dead_code)]
#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::csv_inputs(data));
