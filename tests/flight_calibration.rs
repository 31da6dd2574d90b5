//! In-flight calibration (`calibrate --from-flight`) on a simulated flight:
//! the simulated array, whose whiskers' true calibration differs from the
//! bench one (gains +-20 %, axes +-10 deg, offsets, speed scale 15 % off),
//! flies legs and hover yaw turns in a constant wind; the log and the
//! array recording (one clock) are written as `run --record-tlog
//! --record-array` would, and calibrated from.

use flowshadow::calibrate_flight::{self, FlightCalOptions};
use flowshadow::core::calibration::Calibration;
use flowshadow::io::config::Config;
use flowshadow::link::dialect;
use flowshadow::link::Msg;
use flowshadow::replay::{ReplayOptions, Score};
use flowshadow::sim::flight::{self, State};
use flowshadow::sim::{ArraySim, SimParams};
use mavlink::MavHeader;
use nalgebra::Matrix2;
use std::path::{Path, PathBuf};

const T0_US: u64 = 1_760_000_000_000_000;
const WIND: [f64; 2] = [3.0, -4.0];
const SEED: u64 = 11;

/// Gain, axis turn (deg), offset change (mT) and speed scale per whisker.
const PERTURB: [(f64, f64, [f64; 3], f64); 4] = [
    (1.2, 10.0, [1.5, -1.0, 0.5], 0.85),
    (0.8, -10.0, [-2.0, 0.7, -0.5], 1.15),
    (1.1, 6.0, [0.4, 1.8, 0.0], 0.85),
    (0.85, -8.0, [-1.2, -1.5, 0.3], 1.15),
];

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flowshadow-flightcal-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The array as built, its bench calibration (taken before the whiskers
/// changed), and the truth after: per whisker the bench-equivalent matrix
/// and the speed scale.
fn perturbed_array() -> (
    ArraySim,
    flowshadow::core::calibration::CalibrationFile,
    Vec<(Matrix2<f64>, f64)>,
) {
    perturbed_array_with(SimParams::default())
}

/// The simulated array's seed: 11, or `FLOWSHADOW_FLIGHT_CAL_SEED`.
fn seed() -> u64 {
    let s = std::env::var("FLOWSHADOW_FLIGHT_CAL_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(SEED);
    eprintln!("array seed {s} (FLOWSHADOW_FLIGHT_CAL_SEED)");
    s
}

/// [`perturbed_array`] with other physics.
fn perturbed_array_with(
    p: SimParams,
) -> (
    ArraySim,
    flowshadow::core::calibration::CalibrationFile,
    Vec<(Matrix2<f64>, f64)>,
) {
    perturbed_array_seeded(p, seed())
}

/// [`perturbed_array_with`] on the array of `seed`.
fn perturbed_array_seeded(
    p: SimParams,
    seed: u64,
) -> (
    ArraySim,
    flowshadow::core::calibration::CalibrationFile,
    Vec<(Matrix2<f64>, f64)>,
) {
    let g = flowshadow::core::geometry::Geometry::default_2x2();
    let mut sim = ArraySim::new(g, p, seed);
    let bench = sim.calibrate(400);
    let mut truth = vec![];
    for (i, &(gain, deg, off, k)) in PERTURB.iter().enumerate() {
        let mut b = sim.builds()[i];
        let (s, c) = deg.to_radians().sin_cos();
        b.gain = Matrix2::new(c, -s, s, c) * b.gain * gain;
        for (o, d) in b.offset.iter_mut().zip(off) {
            *o += d;
        }
        b.speed_scale = k;
        sim.set_build(i, b);
        // The raw response at the calibration speed along each axis is
        // gain * k^2 (1 - nl k^4): the bench matrix is its inverse.
        let a = b.gain * (k * k * (1.0 - p.nonlinearity * k.powi(4)));
        truth.push((a.try_inverse().unwrap(), k));
    }
    // The air the flight meets: by default drawn on from the array's seed;
    // FLOWSHADOW_FLIGHT_CAL_AIR_SEED flies the same array in other gusts.
    if let Some(air) = std::env::var("FLOWSHADOW_FLIGHT_CAL_AIR_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        eprintln!("air seed {air} (FLOWSHADOW_FLIGHT_CAL_AIR_SEED)");
        sim.reseed(air);
    }
    (sim, bench, truth)
}

fn write_tlog(path: &Path, states: &[State]) {
    let mut w =
        flowshadow::io::tlog::TlogWriter::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap()));
    let mut seq = 0u8;
    let mut header = || {
        seq = seq.wrapping_add(1);
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        }
    };
    for (i, s) in states.iter().enumerate() {
        let t = T0_US + (s.t_s * 1e6).round() as u64;
        let ms = (s.t_s * 1000.0) as u32;
        if i % 100 == 0 {
            let hb = Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
                mavtype: dialect::MavType::MAV_TYPE_QUADROTOR,
                autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                system_status: dialect::MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
                ..Default::default()
            });
            w.write_message(t, header(), &hb).unwrap();
        }
        if i % 5 == 0 {
            let a = s.attitude;
            let att = Msg::ATTITUDE(dialect::ATTITUDE_DATA {
                time_boot_ms: ms,
                roll: a.roll as f32,
                pitch: a.pitch as f32,
                yaw: a.yaw as f32,
                ..Default::default()
            });
            w.write_message(t, header(), &att).unwrap();
            let v = s.v_ned;
            let lp = Msg::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                z: -20.0,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
                ..Default::default()
            });
            w.write_message(t, header(), &lp).unwrap();
        }
    }
    w.flush().unwrap();
}

fn write_array(path: &Path, sim: &mut ArraySim, states: &[State]) {
    write_array_in(path, sim, states, WIND, T0_US);
}

/// The array's recording over `states` in `wind`, stamped `t0_us + t` on
/// the UNIX clock, as `run --record-array` writes it.
fn write_array_in(path: &Path, sim: &mut ArraySim, states: &[State], wind: [f64; 2], t0_us: u64) {
    let frames = flight::array_frames(sim, states, wind, 0.0, t0_us);
    let mut w = flowshadow::io::recording::ArrayWriter::new(
        std::io::BufWriter::new(std::fs::File::create(path).unwrap()),
        sim.geometry(),
    )
    .unwrap();
    w.comment(flowshadow::io::recording::UNIX_CLOCK_COMMENT).unwrap();
    for f in &frames {
        w.write(f).unwrap();
    }
    w.flush().unwrap();
}

fn replay_score(tlog: &Path, array: &Path, cal: &Path) -> Score {
    replay_score_with(tlog, array, cal, false, WIND)
}

/// `replay --array` with `cal`, refining it in flight or not, scored
/// against `wind`.
fn replay_score_with(tlog: &Path, array: &Path, cal: &Path, refine: bool, wind: [f64; 2]) -> Score {
    let mut config = Config::default_config();
    config.file.service.calibration = Some(cal.display().to_string());
    config.file.calibration.refine_in_flight = refine;
    let r = flowshadow::replay::run(ReplayOptions {
        tlog: tlog.into(),
        array: Some(array.into()),
        array_offset_s: None,
        record_array: None,
        wind_ned: Some(wind),
        config,
    })
    .unwrap();
    r.scores.unwrap().0
}

/// `sim` flown through the calibration flight in [`WIND`], recorded in
/// `dir` as `run --record-tlog --record-array` records it, and
/// `calibrate --from-flight` on it with `solve`: the log, the recording
/// and the report.
fn fly_and_calibrate(
    sim: &mut ArraySim,
    dir: &Path,
    solve: flowshadow::core::flight_cal::Options,
) -> (PathBuf, PathBuf, calibrate_flight::FlightCalReport) {
    fly_plan_and_calibrate(sim, dir, solve, &flight::calibration_flight())
}

/// [`fly_and_calibrate`] through the flight `plan`.
fn fly_plan_and_calibrate(
    sim: &mut ArraySim,
    dir: &Path,
    solve: flowshadow::core::flight_cal::Options,
    plan: &[flight::Maneuver],
) -> (PathBuf, PathBuf, calibrate_flight::FlightCalReport) {
    let states = flight::fly(plan, WIND, 0.03, 100.0);
    let (tlog, array) = (dir.join("flight.tlog"), dir.join("rec.csv"));
    write_tlog(&tlog, &states);
    write_array(&array, sim, &states);
    let opts = FlightCalOptions {
        tlog: tlog.clone(),
        array: array.clone(),
        start: None,
        config: Config::default_config(),
        solve,
    };
    let report = calibrate_flight::run(&opts).unwrap();
    (tlog, array, report)
}

#[test]
fn recovers_the_true_calibration_and_the_wind() {
    let dir = tmp("sim");
    let (mut sim, bench, truth) = perturbed_array();
    let mut fresh_bench = sim.clone();
    let (tlog, array, report) = fly_and_calibrate(&mut sim, &dir, Default::default());
    for l in calibrate_flight::wind_lines(&report.solution)
        .iter()
        .chain(&calibrate_flight::whisker_lines(&report.solution))
    {
        eprintln!("{l}");
    }
    let g = flowshadow::core::geometry::Geometry::default_2x2();
    let cal = Calibration::from_file(&report.file, &g).unwrap();
    // For scale: a bench calibration taken now, on the changed array (four
    // directions at 5.5 m/s, the drag's heading harmonics aliased in).
    let fresh = Calibration::from_file(&fresh_bench.calibrate(2000), &g).unwrap();
    for (i, (m, k)) in truth.iter().enumerate() {
        let w = &cal.whiskers[i];
        let rel = (w.matrix - m).norm() / m.norm();
        eprintln!(
            "whisker {}: matrix off by {:.2} % (Frobenius), speed scale {:.3} (true {k}); a fresh bench calibration's matrix: off by {:.2} %",
            w.id,
            100.0 * rel,
            w.speed_scale,
            100.0 * (fresh.whiskers[i].matrix - m).norm() / m.norm()
        );
        assert!(rel < 0.03, "whisker {}: matrix off by {:.2} %", w.id, 100.0 * rel);
        assert!(
            (w.speed_scale - k).abs() / k < 0.03,
            "whisker {}: scale {} vs {k}",
            w.id,
            w.speed_scale
        );
    }
    let wind = report.solution.winds[0].wind_ne;
    assert!(
        (wind - nalgebra::Vector2::new(WIND[0], WIND[1])).norm() < 0.3,
        "{wind:?}"
    );
    // The file loads back, its comment block says where it came from.
    assert!(report
        .text
        .starts_with("# flowshadow calibrate --from-flight\n# tlog: "));
    let out = dir.join("cal.toml");
    flowshadow::io::calibration_file::write_atomic(&out, &report.text).unwrap();
    Calibration::load(&out, &g).unwrap();
    // The wind that replay estimates with it, and with the stale bench one.
    let stale = dir.join("bench.toml");
    std::fs::write(&stale, bench.to_toml()).unwrap();
    let fitted = replay_score(&tlog, &array, &out);
    let old = replay_score(&tlog, &array, &stale);
    eprintln!(
        "replay --array: in-flight calibration {:.2} deg median, {:.2} deg p90, {:.2} m/s; stale bench calibration {:.2} deg, {:.2} deg, {:.2} m/s",
        fitted.dir_median, fitted.dir_p90, fitted.speed_median, old.dir_median, old.dir_p90, old.speed_median
    );
    assert!(fitted.dir_median < 2.0 && fitted.speed_median < 0.3, "{fitted:?}");
    assert!(
        fitted.dir_median < old.dir_median && fitted.speed_median < old.speed_median,
        "{fitted:?} vs {old:?}"
    );
}

/// The calibration flight with its four held legs flown twice (199 s):
/// hover, turn, the four legs with their hovers; a hover; the four legs
/// again; the second turn and the legs nose first.
fn longer_flight() -> Vec<flight::Maneuver> {
    let once = flight::calibration_flight();
    let mut plan = once[..9].to_vec();
    plan.push(once[3]);
    plan.extend_from_slice(&once[2..]);
    plan
}

/// A longer flight, the four held legs flown twice (199 s), is solved
/// from the right wind, and as well. The start's grid of winds once took
/// a 15 m/s wind for this flight's 5 m/s: the mean residual over the
/// samples a wind kept in range favoured a wind that pushed the fast ones
/// out, and the solve then refused the flight ("2 of 12 sectors").
#[test]
fn a_longer_flight_starts_from_the_right_wind() {
    let dir = tmp("twice");
    let (mut sim, _, truth) = perturbed_array();
    let (_, _, report) = fly_plan_and_calibrate(&mut sim, &dir, Default::default(), &longer_flight());
    let wind = report.solution.winds[0].wind_ne;
    eprintln!("longer flight: {} samples, wind {wind:?}", report.samples);
    assert!(
        (wind - nalgebra::Vector2::new(WIND[0], WIND[1])).norm() < 0.3,
        "{wind:?}"
    );
    let g = flowshadow::core::geometry::Geometry::default_2x2();
    let errs = errors(&truth, &Calibration::from_file(&report.file, &g).unwrap());
    eprintln!(
        "longer flight, matrix / speed scale error per whisker: {}",
        cells(&errs)
    );
    assert!(
        errs.iter().all(|(m, k)| *m < 0.03 && k.abs() < 0.03),
        "{}",
        cells(&errs)
    );
}

/// Per whisker of `cal`, the matrix error (Frobenius, relative) and the
/// speed scale error (relative) against `truth`.
fn errors(truth: &[(Matrix2<f64>, f64)], cal: &Calibration) -> Vec<(f64, f64)> {
    truth
        .iter()
        .zip(&cal.whiskers)
        .map(|((m, k), w)| ((w.matrix - m).norm() / m.norm(), (w.speed_scale - k) / k))
        .collect()
}

/// A flight that cannot determine the calibration (a hover, one short
/// leg nose first) is refused by the command, saying what is missing and
/// what to fly; nothing is written.
#[test]
fn a_flight_too_narrow_is_refused_with_what_to_fly() {
    let dir = tmp("narrow");
    let (mut sim, _, _) = perturbed_array();
    let plan = [
        flight::Maneuver {
            leg: flowshadow::sim::vehicle::Leg {
                course_deg: 0.0,
                speed_mps: 0.0,
                seconds: 30.0,
            },
            yaw_rate_dps: None,
        },
        flight::Maneuver {
            leg: flowshadow::sim::vehicle::Leg {
                course_deg: 0.0,
                speed_mps: 4.0,
                seconds: 50.0,
            },
            yaw_rate_dps: None,
        },
    ];
    let states = flight::fly(&plan, WIND, 0.03, 100.0);
    let (tlog, array, out) = (dir.join("flight.tlog"), dir.join("rec.csv"), dir.join("cal.toml"));
    write_tlog(&tlog, &states);
    write_array(&array, &mut sim, &states);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args(["calibrate", "--from-flight", "--tlog"])
        .arg(&tlog)
        .arg("--array")
        .arg(&array)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("cannot determine the calibration"), "{err}");
    assert!(
        err.contains("missing headings") && err.contains("yaw a full turn"),
        "{err}"
    );
    assert!(!out.exists());
}

/// The vehicle's states from a log: ATTITUDE (yaw unwrapped) and
/// LOCAL_POSITION_NED interpolated at 100 Hz over the armed part, times
/// in s from the log's first vehicle record; that record's UNIX us.
fn states_of_log(path: &Path) -> (Vec<State>, u64) {
    let flight = flowshadow::replay::load(path).unwrap();
    let (t0, _) = flight.span().unwrap();
    let (a0, a1) = flight.armed().unwrap();
    let track = calibrate_flight::Track::of(&flight, t0);
    let out = (a0 - t0..a1 - t0)
        .step_by(10_000)
        .filter_map(|t| {
            let (attitude, v_ned) = track.at(t as i64)?;
            Some(State {
                t_s: t as f64 / 1e6,
                v_ned,
                attitude,
            })
        })
        .collect();
    (out, t0)
}

/// The ArduPilot fixture (a real ArduCopter SITL flight: five legs nose
/// first, in 5 m/s of wind toward the east): its logged attitude and
/// velocity drive the simulated array with the perturbed calibration.
/// `cargo test --test flight_calibration on_the_ardupilot -- --nocapture`
/// prints the refusal and the three replays.
#[test]
fn on_the_ardupilot_fixture() {
    let dir = tmp("fixture");
    let log =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ardupilot-copter-wind5-from270.tlog");
    let (states, t0) = states_of_log(&log);
    let (mut sim, bench, _) = perturbed_array();
    let wind = [0.0, 5.0];
    let array = dir.join("rec.csv");
    write_array_in(&array, &mut sim, &states, wind, t0);
    let opts = FlightCalOptions {
        tlog: log.clone(),
        array: array.clone(),
        start: None,
        config: Config::default_config(),
        solve: Default::default(),
    };
    // Flown nose first, with no yaw turn: the flight cannot determine
    // the calibration, and the command says so and what to fly.
    let e = calibrate_flight::run(&opts).unwrap_err().to_string();
    eprintln!("calibrate --from-flight: {e}");
    assert!(
        e.contains("missing headings") && e.contains("yaw a full turn"),
        "{e}"
    );
    // The live refinement on the same flight, from the stale bench
    // calibration, against that calibration left as it is and the array's
    // true one (the bench calibration it would have now).
    let mut now = sim.clone();
    let true_file = dir.join("true.toml");
    std::fs::write(&true_file, now.calibrate(400).to_toml()).unwrap();
    let stale = dir.join("bench.toml");
    std::fs::write(&stale, bench.to_toml()).unwrap();
    let t = replay_score_with(&log, &array, &true_file, false, wind);
    let s = replay_score_with(&log, &array, &stale, false, wind);
    let r = replay_score_with(&log, &array, &stale, true, wind);
    eprintln!("replay --array on the fixture (direction median, p90 deg; speed median m/s):");
    for (name, x) in [
        ("true calibration", &t),
        ("stale bench", &s),
        ("stale bench, refined in flight", &r),
    ] {
        eprintln!(
            "  {name:<32} {:5.2} {:5.2} {:5.2}",
            x.dir_median, x.dir_p90, x.speed_median
        );
    }
    // Refined in flight, the stale calibration gives a better wind, short
    // of the true one's (it refines offsets and matrices, not the speed
    // scales, and learns over the flight it is scored on).
    assert!(
        r.dir_median < s.dir_median && r.dir_p90 < s.dir_p90,
        "{r:?} vs {s:?}"
    );
}

/// `calibrate --from-flight` over the calibration flight with physics `p`
/// on the array of `seed`: per whisker the matrix error (Frobenius,
/// relative) and the speed scale's (relative).
fn recovery(p: SimParams, seed: u64, name: &str) -> Vec<(f64, f64)> {
    recovery_with(p, seed, name, Default::default()).0
}

/// What a flight calibration recovers of array `seed` flown in physics
/// `p` and solved with `solve`: per whisker the matrix error (Frobenius,
/// relative) and the speed scale error (relative), the solve's gust share,
/// and the wind `replay --array` estimates with it.
fn recovery_with(
    p: SimParams,
    seed: u64,
    name: &str,
    solve: flowshadow::core::flight_cal::Options,
) -> (Vec<(f64, f64)>, f64, Score) {
    let (mut sim, _, truth) = perturbed_array_seeded(p, seed);
    let dir = tmp(&format!(
        "budget-{seed}-{}-{}",
        name.replace([' ', ','], ""),
        solve.gust_fraction
    ));
    // `FLOWSHADOW_FLIGHT_CAL_TWICE=1`: the longer flight, its legs flown twice.
    let plan = match std::env::var("FLOWSHADOW_FLIGHT_CAL_TWICE").as_deref() {
        Ok("1") => longer_flight(),
        _ => flight::calibration_flight(),
    };
    let (tlog, array, report) = fly_plan_and_calibrate(&mut sim, &dir, solve, &plan);
    let g = flowshadow::core::geometry::Geometry::default_2x2();
    let cal = Calibration::from_file(&report.file, &g).unwrap();
    let out = dir.join("cal.toml");
    flowshadow::io::calibration_file::write_atomic(&out, &report.text).unwrap();
    let errs = errors(&truth, &cal);
    (
        errs,
        report.solution.gust_share,
        replay_score(&tlog, &array, &out),
    )
}

fn cells(errs: &[(f64, f64)]) -> String {
    errs.iter()
        .map(|(m, k)| format!("{:.2} % / {:+.1} %", 100.0 * m, 100.0 * k))
        .collect::<Vec<_>>()
        .join(", ")
}

/// No gusts, heading wobble, jitter or shedding in the free stream.
fn calm_free_stream(p: &mut SimParams) {
    p.gust_intensity = 0.0;
    p.heading_wobble_deg = 0.0;
    p.jitter = 0.0;
    p.shedding = 0.0;
}

/// No extra jitter or shedding in the wakes.
fn no_wake_turbulence(p: &mut SimParams) {
    p.wake_jitter = 0.0;
    p.wake_shedding = 0.0;
}

/// Calm air: the free stream and the wakes.
fn calm(p: &mut SimParams) {
    calm_free_stream(p);
    no_wake_turbulence(p);
}

/// Where the recovery's error comes from: the same flight with each kind
/// of unsteady air taken away, with all of it (calm), with whiskers that
/// point along their flow (no drag harmonics), and with both.
/// `cargo test --release --test flight_calibration error_budget -- --ignored --nocapture`
/// (`FLOWSHADOW_FLIGHT_CAL_SEED` for another array).
#[test]
#[ignore = "a diagnostic: prints the error budget"]
fn error_budget() {
    fn straight(p: &mut SimParams) {
        p.drag_harmonic_deg = 0.0;
    }
    type Change = fn(&mut SimParams);
    let variants: [(&str, Change); 12] = [
        ("as simulated", |_| {}),
        ("no wake turbulence", no_wake_turbulence),
        ("calm free stream", calm_free_stream),
        ("no gusts", |p| p.gust_intensity = 0.0),
        ("gusts only", |p| {
            calm(p);
            p.gust_intensity = 0.05;
        }),
        ("gusts only, of 5 s", |p| {
            calm(p);
            p.gust_intensity = 0.05;
            p.gust_tau_s = 5.0;
        }),
        ("no wobble", |p| p.heading_wobble_deg = 0.0),
        ("no jitter", |p| {
            p.jitter = 0.0;
            p.wake_jitter = 0.0;
        }),
        ("no shedding", |p| {
            p.shedding = 0.0;
            p.wake_shedding = 0.0;
        }),
        ("calm air", calm),
        ("no drag harmonics", straight),
        ("calm, no harmonics", |p| {
            calm(p);
            straight(p);
        }),
    ];
    let seed = seed();
    for (name, change) in variants {
        let mut p = SimParams::default();
        change(&mut p);
        eprintln!(
            "{name:<20} matrix / speed scale error per whisker: {}",
            cells(&recovery(p, seed, name))
        );
    }
}

/// The recovery on other arrays (seeds 1-8 and the tests' 11), as
/// simulated, with each stretch's gust solved (the default) and left to
/// the whiskers' noise (`gust_fraction = 0`), and in calm air. In calm
/// air the model is the physics, and every whisker comes back within
/// 0.5 % (matrix) and 1 % (scale): that is asserted; the rest is printed,
/// with the wind `replay --array` estimates with each calibration.
/// `cargo test --release --test flight_calibration across_array_seeds -- --ignored --nocapture`
#[test]
#[ignore = "a diagnostic: prints the recovery on nine arrays (about 60 s in release)"]
fn across_array_seeds() {
    use flowshadow::core::flight_cal::Options;
    let noise = Options {
        gust_fraction: 0.0,
        ..Options::default()
    };
    let mut worst = [[0.0f64; 2]; 2];
    let mut winds: [Vec<Score>; 2] = [vec![], vec![]];
    for seed in (1..=8).chain([SEED]) {
        for (i, (label, solve)) in [("gusts solved", Options::default()), ("gusts as noise", noise)]
            .into_iter()
            .enumerate()
        {
            let (errs, share, wind) = recovery_with(SimParams::default(), seed, label, solve);
            eprintln!(
                "seed {seed:>2}, {label:<14}: {}; gusts {:.1} %; replay {:.2} deg median, {:.2} deg p90, {:.2} m/s",
                cells(&errs),
                100.0 * share,
                wind.dir_median,
                wind.dir_p90,
                wind.speed_median
            );
            for (m, k) in &errs {
                worst[i][0] = worst[i][0].max(*m);
                worst[i][1] = worst[i][1].max(k.abs());
            }
            winds[i].push(wind);
        }
        let mut p = SimParams::default();
        calm(&mut p);
        let still = recovery(p, seed, "calm");
        eprintln!("seed {seed:>2}, calm air      : {}", cells(&still));
        for (m, k) in &still {
            assert!(
                *m < 0.005 && k.abs() < 0.01,
                "seed {seed}, calm: {}",
                cells(&still)
            );
        }
    }
    for (i, label) in ["gusts solved", "gusts as noise"].iter().enumerate() {
        let med = |f: fn(&Score) -> f64| {
            let mut v: Vec<f64> = winds[i].iter().map(f).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        eprintln!(
            "{label}, worst over the nine arrays: matrix {:.2} %, speed scale {:.1} %; replay, median over the arrays: {:.2} deg median, {:.2} deg p90, {:.2} m/s",
            100.0 * worst[i][0],
            100.0 * worst[i][1],
            med(|s| s.dir_median),
            med(|s| s.dir_p90),
            med(|s| s.speed_median)
        );
    }
}
