//! Cross-implementation check: pymavlink decodes what `flowshadow run` sends.
//! Needs `python3` with `pymavlink` (`pip install pymavlink`; `.ci/run` does it).

use std::path::Path;
use std::process::Command;

#[test]
fn pymavlink_decodes_heartbeat_wind_cov_and_named_values() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let have = Command::new("python3").args(["-c", "import pymavlink"]).output();
    match have {
        Ok(o) if o.status.success() => {}
        _ => panic!("this test needs python3 with pymavlink: pip install pymavlink"),
    }
    let o = Command::new("python3")
        .arg(root.join("tests/python/check_service.py"))
        .arg(env!("CARGO_BIN_EXE_flowshadow"))
        .arg(root.join("config/sim.toml"))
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
