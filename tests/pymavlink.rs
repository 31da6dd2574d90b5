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

/// The velocity aid's hand-laid messages, with their MAVLink 2 extensions
/// (which the Rust dialect leaves out), as pymavlink decodes them:
/// VISION_SPEED_ESTIMATE for ArduPilot, ODOMETRY for PX4.
#[test]
fn pymavlink_decodes_the_velocity_aid() {
    use flowshadow::link::codec::{self, VelocityAid};
    let a = VelocityAid {
        time_usec: 123_456_789,
        north: 3.25,
        east: -1.5,
        sigma_mps: 0.5,
    };
    let h = mavlink::MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 7,
    };
    let mut bytes = vec![];
    for raw in [
        codec::vision_speed_estimate(h, &a),
        codec::odometry_velocity(h, &a),
    ] {
        bytes.extend_from_slice(flowshadow::link::raw_bytes(&raw));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frames.bin");
    std::fs::write(&path, &bytes).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(common::python())
        .arg(root.join("tests/python/decode_frames.py"))
        .arg(&path)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.contains("OK: 2 messages"), "{out}");
    let msgs: Vec<serde_json::Value> = out
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let vse = &msgs[0];
    assert_eq!(vse["mavpackettype"], "VISION_SPEED_ESTIMATE", "{out}");
    assert_eq!(vse["usec"], 123_456_789);
    assert_eq!(
        (vse["x"].as_f64(), vse["y"].as_f64(), vse["z"].as_f64()),
        (Some(3.25), Some(-1.5), Some(0.0))
    );
    let cov: Vec<f64> = vse["covariance"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(cov, [0.25, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 100.0]);
    let odo = &msgs[1];
    assert_eq!(odo["mavpackettype"], "ODOMETRY", "{out}");
    assert_eq!(odo["time_usec"], 123_456_789);
    assert_eq!(
        (odo["vx"].as_f64(), odo["vy"].as_f64(), odo["vz"].as_f64()),
        (Some(3.25), Some(-1.5), Some(0.0))
    );
    assert!(odo["x"].is_null() && odo["q"][0].is_null(), "{odo}");
    // MAV_FRAME_LOCAL_NED for both frames.
    assert_eq!(
        (odo["frame_id"].as_u64(), odo["child_frame_id"].as_u64()),
        (Some(1), Some(1))
    );
    let vc = odo["velocity_covariance"].as_array().unwrap();
    assert_eq!(
        (vc[0].as_f64(), vc[6].as_f64(), vc[11].as_f64()),
        (Some(0.25), Some(0.25), Some(100.0))
    );
    assert!(vc[15].is_null() && odo["pose_covariance"][0].is_null(), "{odo}");
    assert_eq!(
        (odo["estimator_type"].as_u64(), odo["quality"].as_i64()),
        (Some(0), Some(0))
    );
}
