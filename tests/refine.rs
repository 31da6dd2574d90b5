//! Live refinement of the calibration in flight (issue 19, item 3): the
//! service's core on the demo's simulated flight, from a nominal
//! calibration (ground zero, design axes and gain), against the same
//! flight with the array's bench calibration and with the nominal one
//! left as it is. `flowshadow demo --refine` prints the same curve;
//! `cargo test --test refine -- --nocapture` prints these.

use flowshadow::eval::refine::{fly, RefineOutcome};
use flowshadow::io::config::Config;
use flowshadow::sim::vehicle::VehicleConfig;

const SECONDS: f64 = 150.0;
const AFTER_S: f64 = 60.0;

fn report(seed: u64, out: &RefineOutcome) -> (f64, f64, f64) {
    let (b, r, n) = out.means_from(AFTER_S);
    eprintln!(
        "seed {seed}: after {AFTER_S} s, wind error bench {b:.2} m/s, refining {r:.2} ({:.2}x), nominal {n:.2} ({:.2}x); matrix vs bench, nominal -> refined: {}; {:?}",
        r / b,
        n / b,
        out.matrix_error
            .iter()
            .map(|(n, r)| format!("{:.0} -> {:.0} %", 100.0 * n, 100.0 * r))
            .collect::<Vec<_>>()
            .join(", "),
        out.stats
    );
    (b, r, n)
}

/// From 60 s of flight on, the refining run's wind error is within 1.5x
/// the bench calibration's, on four arrays (seeds); the matrices end
/// closer to the bench's than the nominal was.
#[test]
fn from_nominal_the_wind_error_is_within_1_5x_the_bench_figure_after_60_s() {
    let config = Config::default_config();
    let mut failed = vec![];
    for seed in 1..=4 {
        let out = fly(&config, &VehicleConfig::default(), seed, SECONDS);
        if seed == 1 {
            for r in out.curve(10.0) {
                eprintln!(
                    "{:4.0}-{:3.0} s  bench {:.2} m/s {:4.1} deg   refining {:.2} m/s {:4.1} deg   nominal {:.2} m/s",
                    r.from_s, r.to_s, r.bench_mps, r.bench_deg, r.refining_mps, r.refining_deg, r.nominal_mps
                );
            }
        }
        let (b, r, _) = report(seed, &out);
        let within = r <= 1.5 * b;
        if !within {
            failed.push(format!("seed {seed}: {r:.2} m/s against the bench's {b:.2}"));
        }
        let mean = |f: fn(&(f64, f64)) -> f64| out.matrix_error.iter().map(f).sum::<f64>() / 4.0;
        let closer = mean(|e| e.1) < mean(|e| e.0);
        if !closer {
            failed.push(format!(
                "seed {seed}: matrices not closer: {:?}",
                out.matrix_error
            ));
        }
        assert!(
            out.stats.updates > 500 && out.stats.applied > 0,
            "{:?}",
            out.stats
        );
    }
    assert!(failed.is_empty(), "{failed:?}");
}

/// The engine of `run` on the demo's flight (driven frame by frame, the
/// vehicle's telemetry as MAVLink): refining from a nominal file, it
/// writes the refined calibration beside it when the autopilot disarms,
/// says so in a STATUSTEXT, and leaves the original as it was.
#[test]
fn run_writes_the_refined_calibration_beside_the_original_on_disarm() {
    use flowshadow::core::calibration::{Calibration, CalibrationFile};
    use flowshadow::io::config::SimMode;
    use flowshadow::link::codec::{self, Incoming};
    use flowshadow::link::{dialect, Msg};
    use flowshadow::service::core::Core;
    use flowshadow::service::engine::Engine;
    use flowshadow::service::refined::SAVED_TEXT;
    use flowshadow::service::telemetry::VehicleState;
    use flowshadow::sim::vehicle::Flight;
    use flowshadow::sim::ArraySim;

    let dir = std::env::temp_dir().join(format!("flowshadow-refine-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let original = dir.join("nominal.toml");
    let mut config = Config::default_config();
    let g = config.geometry.clone();
    let mut sim = ArraySim::new(g.clone(), config.file.sim.params, 2);
    let bench = Calibration::from_file(&sim.calibrate(1000), &g).unwrap();
    let nominal_file = flowshadow::eval::refine::nominal_calibration(&mut sim);
    std::fs::write(&original, nominal_file.to_toml()).unwrap();
    let before = std::fs::read(&original).unwrap();
    config.file.service.calibration = Some(original.display().to_string());
    config.file.calibration.refine_in_flight = true;
    config.file.calibration.save_every_min = 0.0;
    let nominal = Calibration::load(&original, &g).unwrap();
    let (out_tx, mut out) = tokio::sync::mpsc::channel(1 << 16);
    let (mut engine, snapshot, _) = Engine::new(
        &config,
        Core::new(&config, nominal.clone()),
        flowshadow::service::Clock::start(),
        out_tx,
    );
    let mut seq = 0u8;
    let mut raw = |msg: &Msg| {
        seq = seq.wrapping_add(1);
        codec::encode(
            mavlink::MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: seq,
            },
            msg,
        )
    };
    let heartbeat = |armed: bool| {
        Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
            mavtype: dialect::MavType::MAV_TYPE_QUADROTOR,
            autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: if armed {
                dialect::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            } else {
                dialect::MavModeFlag::empty()
            },
            system_status: dialect::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
            ..Default::default()
        })
    };
    let vehicle = VehicleConfig::default();
    let mut flight = Flight::new(&vehicle);
    let wind = nalgebra::Vector3::new(vehicle.wind_ned[0], vehicle.wind_ned[1], 0.0);
    let mut frame = flowshadow::core::pipeline::Frame::new(g.len());
    let mut texts = vec![];
    let drain = |out: &mut tokio::sync::mpsc::Receiver<_>, texts: &mut Vec<String>| {
        while let Ok(r) = out.try_recv() {
            if let Incoming::StatusText(t) = codec::decode(&r) {
                texts.push(t);
            }
        }
    };
    for k in 0..(120 * 100u64) {
        let t_us = k * 10_000;
        let truth = flight.step(k as f64 / 100.0, 0.01);
        if k % 100 == 0 {
            engine.on_raw(t_us, &raw(&heartbeat(true)));
        }
        if k % 4 == 0 {
            let a = truth.attitude;
            let v = truth.v_ned;
            engine.on_raw(
                t_us,
                &raw(&Msg::ATTITUDE(dialect::ATTITUDE_DATA {
                    time_boot_ms: (t_us / 1000) as u32,
                    roll: a.roll as f32,
                    pitch: a.pitch as f32,
                    yaw: a.yaw as f32,
                    ..Default::default()
                })),
            );
            engine.on_raw(
                t_us,
                &raw(&Msg::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA {
                    time_boot_ms: (t_us / 1000) as u32,
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                    ..Default::default()
                })),
            );
        }
        let state = VehicleState {
            attitude: truth.attitude,
            v_ned: truth.v_ned,
            alt_amsl_m: None,
            newest_us: t_us,
        };
        let flows = flowshadow::service::source::sim_flows(SimMode::Flight, Some(&state), &wind, 0.0);
        sim.step_into(&flows, &mut frame);
        frame.time_us = t_us;
        engine.on_frame(&frame);
        drain(&mut out, &mut texts);
    }
    let refined_path = dir.join("nominal.refined.toml");
    assert!(!refined_path.exists(), "written before the disarm");
    engine.on_raw(120_000_000, &raw(&heartbeat(false)));
    drain(&mut out, &mut texts);
    assert!(texts.iter().any(|t| t == SAVED_TEXT), "{texts:?}");
    assert_eq!(snapshot.borrow().refined_saves, 1);
    assert_eq!(
        std::fs::read(&original).unwrap(),
        before,
        "the original was changed"
    );
    let text = std::fs::read_to_string(&refined_path).unwrap();
    assert!(
        text.starts_with("# flowshadow run, [calibration] refine_in_flight"),
        "{text}"
    );
    let file = CalibrationFile::parse(&text, "refined").unwrap();
    let refined = Calibration::from_file(&file, &g).unwrap();
    let off = |c: &Calibration| {
        c.whiskers
            .iter()
            .zip(&bench.whiskers)
            .map(|(w, b)| (w.matrix - b.matrix).norm() / b.matrix.norm())
            .sum::<f64>()
            / 4.0
    };
    eprintln!(
        "matrices off the bench's: nominal {:.1} %, refined {:.1} %",
        100.0 * off(&nominal),
        100.0 * off(&refined)
    );
    assert!(off(&refined) < off(&nominal));
    let _ = std::fs::remove_dir_all(&dir);
}
