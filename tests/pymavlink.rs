//! Cross-implementation check: pymavlink decodes what `flowshadow run` sends.
//! Uses the system python3 when it has pymavlink, else a venv the tests
//! make under `target/` (`tests/common`).

mod common;

use std::path::Path;
use std::process::Command;

/// Run a check script of `tests/python` with the binary and `args`; it
/// must print `OK: ...`.
fn check(script: &str, args: &[&Path]) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(common::python())
        .arg(root.join("tests/python").join(script))
        .arg(env!("CARGO_BIN_EXE_flowshadow"))
        .args(args)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.starts_with("OK:"), "{out}");
    eprintln!("{out}");
}

#[test]
fn pymavlink_decodes_heartbeat_wind_cov_and_named_values() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    check("check_service.py", &[&root.join("config/sim.toml")]);
}

#[test]
fn mavlink2_signing_both_ways_with_pymavlink() {
    check("check_signing.py", &[]);
}
