//! The fuzz targets' regression inputs, replayed on stable Rust.
//!
//! Every file under `fuzz/regressions/<target>/` (seeds made by hand, and
//! each crash a fuzzer found, minimised) goes through the same harness
//! function as `cargo +nightly fuzz run <target>` (see fuzz/README.md). A
//! panic here is that input's crash coming back.

#[path = "../fuzz/harness.rs"]
mod harness;

use std::path::{Path, PathBuf};

const TARGETS: [&str; 6] = [
    "mavlink_input",
    "tlog_reader",
    "csv_inputs",
    "toml_inputs",
    "serial_lines",
    "tle493d_decode",
];

fn regressions() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions")
}

fn replay(target: &str, run: fn(&[u8])) {
    let dir = regressions().join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no inputs", dir.display());
    for f in &files {
        let data = std::fs::read(f).unwrap();
        eprintln!("{target}: {} ({} bytes)", f.display(), data.len());
        run(&data);
    }
}

#[test]
fn every_regression_folder_is_a_target() {
    for e in std::fs::read_dir(regressions()).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        assert!(
            TARGETS.contains(&name.as_str()),
            "fuzz/regressions/{name}: no such target"
        );
    }
}

#[test]
fn mavlink_input() {
    replay("mavlink_input", harness::mavlink_input);
}

#[test]
fn tlog_reader() {
    replay("tlog_reader", harness::tlog_reader);
}

#[test]
fn csv_inputs() {
    replay("csv_inputs", harness::csv_inputs);
}

#[test]
fn toml_inputs() {
    replay("toml_inputs", harness::toml_inputs);
}

#[test]
fn serial_lines() {
    replay("serial_lines", harness::serial_lines);
}

#[test]
fn tle493d_decode() {
    replay("tle493d_decode", harness::tle493d_decode);
}
