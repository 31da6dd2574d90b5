use super::*;
use crate::core::estimator::Single;
use crate::sim::{ArraySim, Flow, SimParams};

/// A fit2 flow held at its speed bound reads to the range guard as at
/// least the bound; a free one, a one-flow estimate or no bound as the
/// local airflow.
#[test]
fn a_fit2_flow_held_at_its_bound_reaches_the_guard() {
    let config = Config::default_config();
    let mut model = config.model(&Calibration::identity(&config.geometry, 5.5));
    let fm = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
    let rs: Vec<Reading> = fm
        .response(&[(0.0, 5.0), (90f64.to_radians(), 8.0)])
        .into_iter()
        .enumerate()
        .map(|(i, b)| Reading::xy(i, b))
        .collect();
    model.fit.max_flow_mps = 6.0;
    let mut held = Fit::new(FitKind::Two, model.clone());
    let e = held.estimate(&rs, None).unwrap();
    assert_eq!(e.uncertainty.map(|u| u.flows), Some(2), "{e:?}");
    assert!(e.v2_mps.unwrap() > 5.9, "{e:?}");
    assert_eq!(held_airflow(&e, held.two_flow_bound(), 4.0), 6.0);
    assert_eq!(held_airflow(&e, f64::INFINITY, 4.0), 4.0);
    model.fit.max_flow_mps = 0.0;
    let mut free = Fit::new(FitKind::Two, model);
    let e = free.estimate(&rs, None).unwrap();
    assert_eq!(held_airflow(&e, free.two_flow_bound(), 4.0), 4.0, "{e:?}");
    let mut one = e;
    one.uncertainty = one
        .uncertainty
        .map(|u| crate::core::estimator::Uncertainty { flows: 1, ..u });
    one.v2_mps = Some(20.0);
    assert_eq!(held_airflow(&one, free.two_flow_bound(), 4.0), 4.0);
}

/// A core over a simulated array that flies in `wind` with `att`, `v`.
fn run(method: ServiceMethod, att: Attitude, v: Vector3<f64>, wind: Vector3<f64>, telemetry: bool) -> Core {
    let mut config = Config::default_config();
    config.file.service.method = method;
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 4);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let mut core = Core::new(&config, cal);
    let r = crate::core::frames::relative_array(&att.r_na(0.0), &wind, &v);
    let flows = [Flow {
        heading_rad: r.y.atan2(r.x),
        speed_mps: r.norm(),
    }];
    sim.settle(&flows);
    for k in 0..300u64 {
        let t = k * 10_000;
        if telemetry {
            core.on_incoming(t, &Incoming::Attitude(att));
            core.on_incoming(t, &Incoming::LocalVelocity(v));
        }
        let mut f = sim.step(&flows);
        f.time_us = t;
        core.on_frame(&f);
    }
    core
}

#[test]
fn triangle_recovers_the_wind_in_flight() {
    // Nose east, flying north at 4 m/s in a wind toward the east at 5 m/s.
    let wind = Vector3::new(0.0, 5.0, 0.0);
    let mut core = run(
        ServiceMethod::Auto,
        Attitude::deg(0.0, -5.0, 90.0),
        Vector3::new(4.0, 0.0, 0.0),
        wind,
        true,
    );
    let w = core.wind_out(2_990_000).unwrap();
    assert_eq!(core.in_use(), Some(InUse::Triangle));
    let err = (Vector2::new(w.north, w.east) - Vector2::new(0.0, 5.0)).norm();
    assert!(err < 1.0, "{w:?}");
    assert!(w.horiz_accuracy >= w.var_horiz && w.horiz_accuracy > 0.0);
    let ev = core.take_events();
    assert_eq!(
        ev,
        vec![CoreEvent::Method {
            to: InUse::Triangle,
            reason: "telemetry fresh"
        }]
    );
}

#[test]
fn stale_telemetry_falls_back_to_method2_without_inventing_a_frame() {
    let core = run(
        ServiceMethod::Auto,
        Attitude::default(),
        Vector3::zeros(),
        Vector3::new(5.0, 0.0, 0.0),
        false,
    );
    assert_eq!(core.in_use(), Some(InUse::Method2));
    // No attitude ever: no NED wind.
    let mut core = core;
    assert!(core.wind_out(2_990_000).is_none());
    assert!(core.stats().estimates > 250);
}

#[test]
fn method1_in_velocity_units_reduces_to_the_triangle() {
    // One air mass, a moving vehicle: the array feels r = w - v. The
    // paper's Method 1 would subtract flow 1's expected *response* from
    // the readings; done in *velocity* units instead, it subtracts flow
    // 1's velocity, f1 = -R^T v, from the measured relative airflow:
    // w_a = r_a - f1. Rotated to NED that is the triangle, w = R r + v.
    let config = Config::default_config();
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 8);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let model = config.model(&cal);
    let att = Attitude::deg(0.0, 0.0, 30.0);
    let rot = att.r_na(0.0);
    let (wind, v) = (Vector3::new(-3.0, 4.0, 0.0), Vector3::new(3.0, 1.0, 0.0));
    let r = crate::core::frames::relative_array(&rot, &wind, &v);
    let flows = [Flow {
        heading_rad: r.y.atan2(r.x),
        speed_mps: r.norm(),
    }];
    sim.settle(&flows);
    let mut front = Front::new(cal, config.file.signal.window);
    let mut single = Single::new(model.clone());
    let mut m1 = Method1::new(model, config.file.estimator.options());
    let f1 = flow1_array(&rot, &v);
    let (mut n, mut tri_err, mut m1_err) = (0, 0.0, 0.0);
    for k in 0..300u64 {
        let mut f = sim.step(&flows);
        f.time_us = k * 10_000;
        let Some(rs) = front.push(&f).map(|r| r.to_vec()) else {
            continue;
        };
        let e = single.estimate(&rs, None).unwrap();
        let r_a = crate::core::angle::unit(e.phi1_deg.unwrap().to_radians()) * e.v1_mps.unwrap();
        // The triangle.
        let w_tri = wind_ned(&rot, &r_a, &v).unwrap();
        // Method 1 in velocity units.
        let w_a = r_a - f1;
        let w_m1 = rot * Vector3::new(w_a.x, w_a.y, 0.0);
        assert!(
            (w_tri - Vector2::new(w_m1.x, w_m1.y)).norm() < 1e-9,
            "{w_tri} vs {w_m1}"
        );
        tri_err += (w_tri - Vector2::new(wind.x, wind.y)).norm();
        // The paper's Method 1 in response units, on the same readings.
        let hint = Flow1 {
            phi1_rad: f1.y.atan2(f1.x),
            v1_mps: Some(f1.norm()),
        };
        let p = m1.estimate(&rs, Some(hint)).unwrap();
        let w2 = crate::core::angle::unit(p.phi2_deg.unwrap().to_radians()) * p.v2_mps.unwrap();
        let w2 = rot * Vector3::new(w2.x, w2.y, 0.0);
        m1_err += (Vector2::new(w2.x, w2.y) - Vector2::new(wind.x, wind.y)).norm();
        n += 1;
    }
    let (tri_err, m1_err) = (tri_err / n as f64, m1_err / n as f64);
    eprintln!("uniform flow: triangle error {tri_err:.2} m/s, Method 1 in response units {m1_err:.2} m/s");
    assert!(tri_err < 1.0, "{tri_err}");
    // Subtracting responses of one air mass as if two flows is wrong.
    assert!(m1_err > 2.0 * tri_err, "{m1_err} vs {tri_err}");
}
/// A core fed by the simulator under `flows` with fresh telemetry.
fn run_flows(method: ServiceMethod, att: Attitude, v: Vector3<f64>, flows: &[Flow], seed: u64) -> Core {
    run_flows_for(method, att, v, flows, seed, 300, 300)
}

/// As [`run_flows`], `frames` frames at 100 Hz, telemetry for the
/// first `telemetry` of them.
fn run_flows_for(
    method: ServiceMethod,
    att: Attitude,
    v: Vector3<f64>,
    flows: &[Flow],
    seed: u64,
    frames: u64,
    telemetry: u64,
) -> Core {
    let mut config = Config::default_config();
    config.file.service.method = method;
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), seed);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let mut core = Core::new(&config, cal);
    sim.settle(flows);
    for k in 0..frames {
        let t = k * 10_000;
        // The velocity stops after `telemetry` frames (GNSS lost); the
        // attitude goes on, as a blind wind's rotation needs.
        core.on_incoming(t, &Incoming::Attitude(att));
        if k < telemetry {
            core.on_incoming(t, &Incoming::LocalVelocity(v));
        }
        let mut f = sim.step(flows);
        f.time_us = t;
        core.on_frame(&f);
    }
    core
}

fn flow_of(r: Vector2<f64>) -> Flow {
    Flow {
        heading_rad: r.y.atan2(r.x),
        speed_mps: r.norm(),
    }
}

#[test]
fn no_wind_from_a_window_of_one_estimate() {
    // A window of one estimate once went out claiming var_horiz = 0.
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let flows = [flow_of(Vector2::new(0.0, 5.0))];
    for (frames, want) in [(5u64, 1usize), (6, 2), (7, 3)] {
        let mut core = run_flows_for(
            ServiceMethod::Triangle,
            att,
            Vector3::zeros(),
            &flows,
            3,
            frames,
            frames,
        );
        assert_eq!(core.stats.estimates as usize, want);
        let out = core.wind_out((frames - 1) * 10_000);
        assert_eq!(
            out.is_some(),
            want >= MIN_OUTPUT_ESTIMATES,
            "{want} estimates: {out:?}"
        );
    }
}

/// The wind's errors with whiskers out: (median heading error deg,
/// median speed error m/s, median horiz_accuracy m/s, winds) over
/// several airflow headings, the triangle flying at 5 m/s in a 4 m/s
/// wind.
fn with_whiskers_out(method: ServiceMethod, out: &[usize]) -> (f64, f64, f64, usize) {
    let mut config = Config::default_config();
    config.file.service.method = method;
    let (mut dh, mut ds, mut acc) = (vec![], vec![], vec![]);
    for (i, course) in [0.0f64, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0]
        .iter()
        .enumerate()
    {
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 20 + i as u64);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let mut core = Core::new(&config, cal);
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let c = course.to_radians();
        let v = Vector3::new(5.0 * c.cos(), 5.0 * c.sin(), 0.0);
        let wind = Vector3::new(0.0, 4.0, 0.0);
        let r = crate::core::frames::relative_array(&att.r_na(0.0), &wind, &v);
        let flows = [flow_of(r.xy())];
        sim.settle(&flows);
        for k in 0..400u64 {
            let t = k * 10_000;
            core.on_incoming(t, &Incoming::Attitude(att));
            core.on_incoming(t, &Incoming::LocalVelocity(v));
            let mut f = sim.step(&flows);
            f.time_us = t;
            for &w in out {
                f.samples[w] = None;
            }
            core.on_frame(&f);
            if k >= 200 && k % 20 == 0 {
                if let Some(o) = core.wind_out(t) {
                    let e = Vector2::new(o.east, o.north);
                    let h = (e.x.atan2(e.y).to_degrees() - 90.0).abs();
                    dh.push(h.min(360.0 - h));
                    ds.push((e.norm() - 4.0).abs());
                    acc.push(o.horiz_accuracy);
                }
            }
        }
    }
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let n = dh.len();
    (med(dh), med(ds), med(acc), n)
}

#[test]
fn a_nan_is_not_a_tilt() {
    let mut core = run(
        ServiceMethod::Triangle,
        Attitude::deg(0.0, 0.0, 0.0),
        Vector3::zeros(),
        Vector3::new(0.0, 5.0, 0.0),
        true,
    );
    core.take_events();
    let level = Attitude::deg(0.0, 0.0, 0.0);
    assert!(core
        .rotate(&level, &Vector2::new(f64::NAN, 1.0), &Vector3::zeros())
        .is_none());
    assert!(core.take_events().is_empty());
    assert!(core
        .rotate(
            &Attitude::deg(70.0, 0.0, 0.0),
            &Vector2::new(3.0, 1.0),
            &Vector3::zeros()
        )
        .is_none());
    assert_eq!(core.take_events(), vec![CoreEvent::Tilt]);
}

#[test]
fn whiskers_out_three_and_two() {
    // `cargo test --release --lib whiskers_out -- --nocapture` prints
    // the figures of docs/reliability.md.
    let all = with_whiskers_out(ServiceMethod::Triangle, &[]);
    let three = with_whiskers_out(ServiceMethod::Triangle, &[3]);
    let two = with_whiskers_out(ServiceMethod::Triangle, &[2, 3]);
    for (name, r) in [
        ("4 whiskers", all),
        ("3 (whisker 4 out)", three),
        ("2 (3 and 4 out)", two),
    ] {
        eprintln!(
            "triangle, {name}: heading error median {:.1} deg, speed error median {:.2} m/s, horiz_accuracy median {:.2} m/s, {} winds",
            r.0, r.1, r.2, r.3
        );
    }
    for r in [all, three, two] {
        assert!(r.3 >= 60, "{r:?}");
        assert!(r.0 < 10.0 && r.1 < 1.0, "{r:?}");
        // The accuracy claimed covers the error.
        assert!(r.2 > r.1, "{r:?}");
    }
}

#[test]
fn var_horiz_is_the_variability_of_the_low_passed_wind() {
    // The spec: "variability of wind in XY, RMS of a 1 Hz lowpassed
    // wind estimate". It once carried the spread of the output window
    // (or a fit's accuracy), and 0 for a window of one estimate.
    let mut config = Config::default_config();
    config.file.service.method = ServiceMethod::Triangle;
    let run = |gust: f64| {
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 5);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let mut core = Core::new(&config, cal);
        let att = Attitude::deg(0.0, 0.0, 0.0);
        let wind_at = |t: f64| Vector2::new(0.0, 5.0 + gust * (2.0 * std::f64::consts::PI * 0.1 * t).sin());
        sim.settle(&[flow_of(wind_at(0.0))]);
        let mut seen = vec![];
        for k in 0..1200u64 {
            let t = k * 10_000;
            core.on_incoming(t, &Incoming::Attitude(att));
            core.on_incoming(t, &Incoming::LocalVelocity(Vector3::zeros()));
            let mut f = sim.step(&[flow_of(wind_at(t as f64 / 1e6))]);
            f.time_us = t;
            core.on_frame(&f);
            if let Some(w) = core.wind_out(t) {
                seen.push((t as f64 / 1e6, w.var_horiz));
            }
        }
        seen
    };
    let steady = run(0.0);
    let early: Vec<_> = steady.iter().filter(|s| s.0 < 1.9).collect();
    assert!(
        !early.is_empty() && early.iter().all(|s| s.1.is_nan()),
        "{early:?}"
    );
    let last = steady.last().unwrap().1;
    assert!(last.is_finite() && last < 0.3, "steady wind: var_horiz {last}");
    // A wind swinging +-1.5 m/s at 0.1 Hz: RMS 1.06 m/s over a period.
    let gusty = run(1.5).last().unwrap().1;
    assert!((0.8..1.3).contains(&gusty), "gusty wind: var_horiz {gusty}");
}

#[test]
fn fit_rule_tells_one_air_mass_from_two_sources() {
    // The simulator in the service's two modes (see service::source):
    // `flight`, one relative airflow w - v; `two_sources`, flow 1 = -v
    // and the wind crossing it. Nose north, flying at v; winds of 6 m/s
    // from four sides.
    let mut cases = vec![];
    for (k, speed) in [3.0, 5.5, 8.0].into_iter().enumerate() {
        for (j, toward) in [0.0f64, 90.0, 135.0, -100.0].into_iter().enumerate() {
            cases.push((speed, toward, (10 * k + j) as u64));
        }
    }
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let r = att.r_na(0.0);
    let (mut one_ok, mut two_ok) = (0, 0);
    let (mut one_stat, mut two_stat) = (f64::NEG_INFINITY, f64::INFINITY);
    for &(speed, toward, seed) in &cases {
        let wind = Vector3::new(
            6.0 * toward.to_radians().cos(),
            6.0 * toward.to_radians().sin(),
            0.0,
        );
        let truth = Vector2::new(wind.x, wind.y);
        let v = Vector3::new(speed, 0.0, 0.0);
        let flight = [flow_of(crate::core::frames::relative_array(&r, &wind, &v))];
        let mut core = run_flows(ServiceMethod::Auto, att, v, &flight, seed);
        let (two, stat) = core.rule();
        one_stat = one_stat.max(stat);
        if !two && core.in_use() == Some(InUse::Triangle) {
            one_ok += 1;
            // One air mass: the triangle's wind.
            let w = core.wind_out(2_990_000).unwrap();
            eprintln!(
                "  triangle error {:.2}",
                (Vector2::new(w.north, w.east) - truth).norm()
            );
        }
        let sources = [
            flow_of(crate::core::frames::flow1_array(&r, &v)),
            flow_of(crate::core::frames::relative_array(&r, &wind, &Vector3::zeros())),
        ];
        let mut core = run_flows(ServiceMethod::Auto, att, v, &sources, seed);
        let (two, stat2) = core.rule();
        two_stat = two_stat.min(stat2);
        eprintln!("v {speed} wind toward {toward}: flight {stat:+.2}, two sources {stat2:+.2}");
        if two && core.in_use() == Some(InUse::Fit1) {
            two_ok += 1;
            // Two sources: flow 2 is the wind, and the accuracy comes from
            // the fit's covariance.
            let w = core.wind_out(2_990_000).unwrap();
            eprintln!(
                "  fit1 error {:.2}",
                (Vector2::new(w.north, w.east) - truth).norm()
            );
            assert!(w.var_horiz > 0.0 && w.var_horiz.is_finite() && w.horiz_accuracy >= w.var_horiz);
        }
    }
    eprintln!("statistic: flight at most {one_stat:+.2}, two sources at least {two_stat:+.2}");
    assert_eq!(one_ok, cases.len(), "one air mass taken for two sources");
    assert_eq!(two_ok, cases.len(), "two sources taken for one air mass");
}

/// Past the array's range (the calibrated response's zero, 14.6 m/s)
/// the service gives no wind and says so once; back in range, wind
/// again. Flying at 17 m/s the ground speed alone says so; hovering in
/// 15-17 m/s of wind the z readings do (the estimate alone folds back),
/// and this prints what it did.
#[test]
fn no_wind_past_the_arrays_range() {
    let config = Config::default_config();
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let r = att.r_na(0.0);
    let leg = |v: Vector3<f64>, wind: Vector3<f64>| {
        (v, [flow_of(crate::core::frames::relative_array(&r, &wind, &v))])
    };
    let run = |legs: &[(Vector3<f64>, [Flow; 1])]| {
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 41);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let mut core = Core::new(&config, cal);
        let mut outs = vec![];
        let mut t = 0;
        for (v, flows) in legs {
            sim.settle(flows);
            for _ in 0..300 {
                core.on_incoming(t, &Incoming::Attitude(att));
                core.on_incoming(t, &Incoming::LocalVelocity(*v));
                let mut f = sim.step(flows);
                f.time_us = t;
                core.on_frame(&f);
                t += 10_000;
            }
            outs.push((core.wind_out(t - 10_000), core.stats().past_range));
        }
        (core, outs)
    };
    assert!(
        (Core::new(&config, Calibration::identity(&config.geometry, 5.5)).max_airflow - 14.61).abs() < 0.01
    );
    // 8 m/s, then 17 m/s, then 8 m/s again, in calm air.
    let calm = Vector3::zeros();
    let legs = [
        leg(Vector3::new(8.0, 0.0, 0.0), calm),
        leg(Vector3::new(17.0, 0.0, 0.0), calm),
        leg(Vector3::new(8.0, 0.0, 0.0), calm),
    ];
    let (mut core, outs) = run(&legs);
    let ev = core.take_events();
    eprintln!(
        "8, 17, 8 m/s in calm air: refused after each leg {:?}; the last leg's wind {:?}",
        outs.iter().map(|o| o.1).collect::<Vec<_>>(),
        outs[2].0.map(|w| Vector2::new(w.north, w.east).norm())
    );
    assert!(outs[0].0.is_some() && outs[0].1 == 0, "{outs:?}");
    // The whole fast leg refused, its window empty; back in range, an
    // output window held before the wind goes out again (and before it,
    // the time the z readings' window mean takes to fall under the
    // limit, and the readings over twice the response's peak at 17 m/s
    // to leave the output window: at most another output window).
    assert!(outs[1].0.is_none(), "{outs:?}");
    assert!(outs[1].1 >= 290, "{outs:?}");
    assert!((110..=210).contains(&(outs[2].1 - outs[1].1)), "{outs:?}");
    let w = outs[2].0.expect("wind again");
    assert!(Vector2::new(w.north, w.east).norm() < 1.0, "{w:?}");
    let past: Vec<_> = ev
        .iter()
        .filter(|e| matches!(e, CoreEvent::PastRange { .. } | CoreEvent::InRange))
        .collect();
    assert_eq!(past.len(), 2, "{ev:?}");
    match past[0] {
        CoreEvent::PastRange { speed_mps, limit_mps } => {
            // 17 m/s less the last wind accepted, or the estimate's own.
            assert!(*speed_mps > 15.5 && *speed_mps < 18.0, "{speed_mps}");
            assert!((*limit_mps - 14.61).abs() < 0.01);
        }
        e => panic!("{e:?}"),
    }
    assert_eq!(past[1], &CoreEvent::InRange);
    // Flying at 16 m/s with a 5 m/s tailwind is 11 m/s of airflow: in
    // range once the wind is known (here from a slower leg before).
    let tail = Vector3::new(5.0, 0.0, 0.0);
    let (_, outs) = run(&[
        leg(Vector3::new(8.0, 0.0, 0.0), tail),
        leg(Vector3::new(16.0, 0.0, 0.0), tail),
    ]);
    let w = outs[1].0.expect("wind");
    eprintln!("16 m/s with a 5 m/s tailwind: refused {}; wind {w:?}", outs[1].1);
    assert_eq!(outs[1].1, 0, "{outs:?}");
    assert!(
        (Vector2::new(w.north, w.east) - Vector2::new(5.0, 0.0)).norm() < 1.5,
        "{w:?}"
    );
    // Hovering in 17 m/s of wind, then in 5: back in range once the
    // estimates are (a wind known from before does not hold it past).
    let (mut core, outs) = run(&[
        leg(Vector3::zeros(), Vector3::new(-17.0, 0.0, 0.0)),
        leg(Vector3::zeros(), Vector3::new(-5.0, 0.0, 0.0)),
    ]);
    let w = outs[1].0.expect("wind again");
    let err = (Vector2::new(w.north, w.east) - Vector2::new(-5.0, 0.0)).norm();
    eprintln!("hover in 17 m/s, then 5: wind again, {err:.2} m/s off");
    assert!(err < 1.5, "{w:?}");
    assert!(core.take_events().contains(&CoreEvent::InRange));
    // Hovering in wind: no ground speed to go by.
    for speed in [13.0, 15.0, 16.0, 17.0] {
        let (core, outs) = run(&[leg(Vector3::zeros(), Vector3::new(-speed, 0.0, 0.0))]);
        let refused = core.stats().past_range;
        let err = outs[0]
            .0
            .map(|w| (Vector2::new(w.north, w.east) - Vector2::new(-speed, 0.0)).norm());
        let said = core
            .events
            .iter()
            .filter(|e| matches!(e, CoreEvent::PastRange { .. }))
            .count();
        eprintln!("hover in {speed} m/s of wind: {refused} of 300 estimates refused ({said} warning); the output's error {err:?} m/s");
        assert!(said <= 1, "{said}");
        if speed == 13.0 {
            assert!(refused == 0 && err.is_some_and(|e| e < 1.5), "{refused} {err:?}");
        }
        // Past the response's zero, where the in-plane readings fold
        // back onto slower flows, the z readings still tell.
        if speed >= 15.0 {
            assert!(refused >= 200 && err.is_none() && said == 1, "{refused} {err:?}");
        }
        if speed == 17.0 {
            assert!(refused >= 270, "{refused}");
        }
    }
}

/// Far past the range the free whiskers' axes reach the sensor's full
/// scale and the readers leave those samples out, while the shadowed
/// whiskers read a slower flow: their z and the estimate alone can pass
/// as in range. The full-scale samples and the readings no airflow in
/// range gives keep every wind out ([`Core::rail_airflow`]). Hovering
/// in 19-40 m/s of wind and flying at 25 m/s in calm air, two seeds
/// each, 600 frames at 100 Hz: no wind at any frame. Before them,
/// hovering in 23, 25 and 40 m/s sent winds 11-51 m/s off.
#[test]
fn no_wind_far_past_the_range() {
    let config = Config::default_config();
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let r = att.r_na(0.0);
    for (v, w) in [(0.0, 19.0), (0.0, 23.0), (0.0, 25.0), (0.0, 40.0), (25.0, 0.0)] {
        for seed in [41u64, 42] {
            let vel = Vector3::new(v, 0.0, 0.0);
            let flows = [flow_of(crate::core::frames::relative_array(
                &r,
                &Vector3::new(-w, 0.0, 0.0),
                &vel,
            ))];
            let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), seed);
            let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
            let mut core = Core::new(&config, cal);
            sim.settle(&flows);
            let (mut sent, mut left_out) = (0, 0);
            for k in 0..600u64 {
                let t = k * 10_000;
                core.on_incoming(t, &Incoming::Attitude(att));
                core.on_incoming(t, &Incoming::LocalVelocity(vel));
                let mut f = sim.step(&flows);
                f.time_us = t;
                left_out += f
                    .full_scale
                    .iter()
                    .flatten()
                    .filter(|s| s.axes[0] || s.axes[1])
                    .count();
                core.on_frame(&f);
                sent += usize::from(core.wind_out(t).is_some());
            }
            let said = core
                .take_events()
                .iter()
                .filter(|e| matches!(e, CoreEvent::PastRange { .. }))
                .count();
            eprintln!(
                "v {v} m/s, wind {w} m/s, seed {seed}: {} refused, {left_out} samples left out (Bx or By at full scale), winds out {sent}",
                core.stats().past_range
            );
            assert_eq!(sent, 0, "v {v} wind {w} seed {seed}");
            assert!(core.stats().past_range > 0, "v {v} wind {w} seed {seed}");
            assert_eq!(said, 1, "v {v} wind {w} seed {seed}");
            if w >= 23.0 {
                assert!(left_out > 100, "{left_out}");
            }
        }
    }
}

/// What says the airflow is at least some speed whatever the estimate
/// (the guard takes it past the limit): Bx or By at full scale when the
/// sample as read is over twice the response's peak, Bz on the rail z
/// grows toward, an in-plane sample over twice the peak; from two
/// whiskers, each in two frames of the output window, never one alone
/// nor one frame.
#[test]
fn full_scale_and_impossible_samples_bound_the_airflow() {
    let config = Config::default_config();
    let mut cal = Calibration::identity(&config.geometry, 5.5);
    for w in &mut cal.whiskers {
        // Bz falls with the tilt: z = (bz - 30) / -1.5.
        w.z = Some(crate::core::calibration::ZCal {
            offset_mt: 30.0,
            gain_mt: -1.5,
        });
    }
    let mut core = Core::new(&config, cal.clone());
    let limit = core.max_airflow;
    let fm = core.forward.clone();
    let frame = |t: u64, rails: &[(usize, [f64; 3], [bool; 3])]| {
        let mut f = Frame::new(4);
        f.time_us = t;
        for i in 0..4 {
            f.set_sample(i, [0.5, 0.0, 29.0], [false; 3]);
        }
        for &(i, raw, axes) in rails {
            f.set_sample(i, raw, axes);
        }
        f
    };
    let feed = |core: &mut Core, t: u64, rails: &[(usize, [f64; 3], [bool; 3])]| {
        core.note_full_scale(t, &frame(t, rails));
        core.rail_airflow()
    };
    let x = [true, false, false];
    let x_rail = [266.1, 0.0, 29.0];
    let s_rail = fm.reversed_speed(266.1);
    assert!(s_rail > limit, "{s_rail}");
    // One whisker with Bx at full scale, in two frames: a fault, not
    // the airflow.
    assert_eq!(feed(&mut core, 0, &[(1, x_rail, x)]), None);
    assert_eq!(feed(&mut core, 10_000, &[(1, x_rail, x)]), None);
    // A second one, in one frame: not yet; in two: the bound.
    assert_eq!(feed(&mut core, 20_000, &[(3, x_rail, x)]), None);
    let s = feed(&mut core, 30_000, &[(3, x_rail, x)]).unwrap();
    assert!((s - s_rail).abs() < 1e-9, "{s} {s_rail}");
    assert_eq!(core.rail_past(), Some(s));
    // Past the output window it is forgotten.
    assert_eq!(feed(&mut core, 2_000_000, &[]), None);
    // Bx at full scale with a sample under twice the peak (a magnet
    // close enough to reach full scale in range): nothing.
    let near = [4.0, 0.0, 29.0];
    for t in [3_000_000, 3_010_000] {
        assert_eq!(feed(&mut core, t, &[(0, near, x), (2, near, x)]), None);
    }
    // Bz on its lower rail, where z grows (z = 197): at least that
    // speed.
    let zb = [false, false, true];
    let z_low = [0.5, 0.0, -266.1];
    let s_low = fm.speed_of_z((-266.1 - 30.0) / -1.5);
    assert!(s_low > limit, "{s_low}");
    assert_eq!(
        feed(&mut core, 5_000_000, &[(0, z_low, zb), (2, z_low, zb)]),
        None
    );
    let s = feed(&mut core, 5_010_000, &[(0, z_low, zb), (2, z_low, zb)]).unwrap();
    assert!((s - s_low).abs() < 1e-9, "{s} {s_low}");
    // A bound is the median of its whisker's frames: one odd frame (Bx
    // at full scale, far faster) does not raise it.
    let s = feed(&mut core, 5_020_000, &[(0, x_rail, x), (2, z_low, zb)]).unwrap();
    assert!((s - s_low).abs() < 1e-9, "{s} {s_low}");
    // Bz on its upper rail, which z moves away from (z < 0): nothing.
    let z_high = [0.5, 0.0, 266.1];
    for t in [8_000_000, 8_010_000] {
        assert_eq!(feed(&mut core, t, &[(0, z_high, zb), (2, z_high, zb)]), None);
    }
    // A Bz rail reached in range (a gain of -30 mT: the rail is z =
    // 9.9) bounds the airflow under the limit: the guard takes nothing.
    let mut slow = cal.clone();
    for w in &mut slow.whiskers {
        w.z = Some(crate::core::calibration::ZCal {
            offset_mt: 30.0,
            gain_mt: -30.0,
        });
    }
    let mut c2 = Core::new(&config, slow);
    feed(&mut c2, 0, &[(0, z_low, zb), (2, z_low, zb)]);
    let s = feed(&mut c2, 10_000, &[(0, z_low, zb), (2, z_low, zb)]).unwrap();
    assert!(s < limit, "{s}");
    assert_eq!(c2.rail_past(), None);
    // With z off the Bz rail says nothing (Bx still does).
    let mut off = config.clone();
    off.file.fit.z_sigma = 0.0;
    let mut c3 = Core::new(&off, cal.clone());
    for t in [0, 10_000] {
        assert_eq!(feed(&mut c3, t, &[(0, z_low, zb), (2, z_low, zb)]), None);
    }
    let y = [false, true, false];
    let y_rail = [0.0, -266.1, 29.0];
    feed(&mut c3, 20_000, &[(0, x_rail, x), (2, y_rail, y)]);
    let s = feed(&mut c3, 30_000, &[(0, x_rail, x), (2, y_rail, y)]);
    assert!(s.is_some_and(|s| (s - s_rail).abs() < 1e-9), "{s:?}");
    // In-plane samples over twice the peak response, from two whiskers
    // in two frames, bound the airflow past the response's zero; with
    // the limit raised past that bound the guard takes nothing.
    let peak = fm.curve(fm.peak_speed()).0;
    let at = |k: f64| [k * peak, 0.0, 29.0];
    let none = [false; 3];
    let mut c4 = Core::new(&config, cal.clone());
    assert_eq!(feed(&mut c4, 0, &[(0, at(1.9), none), (1, at(1.9), none)]), None);
    assert_eq!(
        feed(&mut c4, 10_000, &[(0, at(1.9), none), (1, at(1.9), none)]),
        None
    );
    assert_eq!(feed(&mut c4, 20_000, &[(0, at(2.1), none)]), None);
    assert_eq!(
        feed(&mut c4, 30_000, &[(0, at(2.1), none), (1, at(2.1), none)]),
        None
    );
    let s = feed(&mut c4, 40_000, &[(0, at(2.1), none), (1, at(2.1), none)]).unwrap();
    let want = fm.reversed_speed(2.1 * peak);
    assert!((s - want).abs() < 1e-9 && s > limit, "{s} {want}");
    assert_eq!(c4.rail_past(), Some(s));
    let mut raised = config.clone();
    raised.file.service.max_airflow_mps = 30.0;
    let mut c5 = Core::new(&raised, cal);
    feed(&mut c5, 0, &[(0, at(2.1), none), (1, at(2.1), none)]);
    let s = feed(&mut c5, 10_000, &[(0, at(2.1), none), (1, at(2.1), none)]).unwrap();
    assert!((s - want).abs() < 1e-9, "{s}");
    assert_eq!(c5.rail_past(), None);
}

/// Single in-plane samples over twice the response's peak, the range
/// guard's evidence, in the simulator: none at 11 m/s, rare at 13 m/s
/// (within the range), the rule past it. One flow at five headings,
/// 2,000 frames each, a count of whisker samples; prints the counts.
#[test]
fn samples_over_twice_the_peak_come_from_past_the_range() {
    let config = Config::default_config();
    let mut counts = vec![];
    for speed in [11.0, 13.0, 14.0, 16.0] {
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 7);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let big = Core::new(&config, cal.clone()).big_reading;
        let (mut over, mut all) = (0usize, 0usize);
        for phi in [0.0, 30.0, 45.0, 90.0, 180.0] {
            let flows = [Flow::deg(phi, speed)];
            sim.settle(&flows);
            for _ in 0..2000 {
                let f = sim.step(&flows);
                for (w, raw) in cal.whiskers.iter().zip(&f.samples) {
                    if let Some(raw) = raw {
                        all += 1;
                        over += usize::from(w.apply(raw).norm() > big);
                    }
                }
            }
        }
        eprintln!("{speed} m/s: {over} of {all} single samples over twice the peak ({big:.2})");
        counts.push(over as f64 / all as f64);
    }
    assert_eq!(counts[0], 0.0, "{counts:?}");
    assert!(counts[1] < 1e-3, "{counts:?}");
    assert!(counts[3] > 0.1, "{counts:?}");
}

/// Frames that give no readings (every whisker left out at full scale)
/// still forget what has left the output window.
#[test]
fn full_scale_evidence_stays_within_the_output_window() {
    let config = Config::default_config();
    let mut core = Core::new(&config, Calibration::identity(&config.geometry, 5.5));
    for k in 0..1000u64 {
        let mut f = Frame::new(4);
        f.time_us = k * 10_000;
        for i in 0..4 {
            f.set_sample(i, [266.1, 0.0, 0.0], [true, false, false]);
        }
        assert_eq!(core.on_frame(&f), None);
    }
    // 1 s of output window at 100 Hz, 4 whiskers.
    assert!(
        (1..=4 * 101).contains(&core.rail_seen.len()),
        "{}",
        core.rail_seen.len()
    );
}

/// The z readings' airflow: the fastest whisker's when the second
/// agrees, else the second's; none with fewer than two z readings or
/// with z off; the output window's mean.
#[test]
fn bz_airflow_needs_two_whiskers_and_can_be_off() {
    let config = Config::default_config();
    let cal = Calibration::identity(&config.geometry, 5.5);
    let mut core = Core::new(&config, cal.clone());
    let fm = core.forward.clone();
    let at = |zs: &[Option<f64>]| -> Vec<Reading> {
        zs.iter()
            .enumerate()
            .map(|(i, &z)| Reading {
                z,
                ..Reading::xy(i, Vector2::new(1.0, 0.0))
            })
            .collect()
    };
    let (z15, z14, z13) = (fm.z_of(15.0), fm.z_of(14.0), fm.z_of(13.0));
    // Agreeing whiskers: the fastest.
    let s = core
        .bz_airflow(0, &at(&[Some(z15), Some(z14), Some(z13), None]))
        .unwrap();
    assert!((s - 15.0).abs() < 1e-9, "{s}");
    // One whisker's z on its rail: the second fastest (window mean of
    // the two frames: (15 + 13) / 2).
    let s = core
        .bz_airflow(10_000, &at(&[Some(fm.z_of(25.0)), Some(z13), Some(z13), None]))
        .unwrap();
    assert!((s - 14.0).abs() < 1e-9, "{s}");
    // One z reading, or none: nothing to say (and nothing added).
    assert_eq!(core.bz_airflow(20_000, &at(&[Some(z15), None, None, None])), None);
    assert_eq!(
        core.bz_airflow(30_000, &at(&[Some(f64::NAN), Some(z15), None, None])),
        None
    );
    // Past the output window, the old frames are gone.
    let s = core
        .bz_airflow(5_000_000, &at(&[Some(z13), Some(z13), None, None]))
        .unwrap();
    assert!((s - 13.0).abs() < 1e-9, "{s}");
    // z off.
    let mut off = config.clone();
    off.file.fit.z_sigma = 0.0;
    let mut core = Core::new(&off, cal);
    assert_eq!(core.bz_airflow(0, &at(&[Some(z15), Some(z15), None, None])), None);
}

#[test]
fn the_triangle_past_the_response_peak() {
    // 10 m/s into a 3.5 m/s headwind: 13.5 m/s of relative airflow, past
    // the sensor's response peak (11 m/s); the one-flow fit's speed
    // ladder and the z readings keep it on the right branch. (At 14 m/s
    // the simulator's 5 % gusts carry the airflow itself past the range,
    // 14.6 m/s, for seconds at a time, and the z readings say so.)
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let (v, wind) = (Vector3::new(10.0, 0.0, 0.0), Vector3::new(-3.5, 0.0, 0.0));
    let flight = [flow_of(crate::core::frames::relative_array(
        &att.r_na(0.0),
        &wind,
        &v,
    ))];
    let mut core = run_flows(ServiceMethod::Auto, att, v, &flight, 31);
    assert_eq!(core.in_use(), Some(InUse::Triangle), "{:?}", core.rule());
    let w = core.wind_out(2_990_000).unwrap();
    let err = (Vector2::new(w.north, w.east) - Vector2::new(-3.5, 0.0)).norm();
    eprintln!("13.5 m/s relative airflow: triangle error {err:.2} m/s");
    assert!(err < 1.5, "{w:?}");
    // At 14 m/s, printed only: how much the gusts put past the range.
    let wind = Vector3::new(-4.0, 0.0, 0.0);
    let flight = [flow_of(crate::core::frames::relative_array(
        &att.r_na(0.0),
        &wind,
        &v,
    ))];
    let mut core = run_flows(ServiceMethod::Auto, att, v, &flight, 31);
    let said = core
        .take_events()
        .iter()
        .filter(|e| matches!(e, CoreEvent::PastRange { .. }))
        .count();
    assert!(said <= 1, "{said}");
    let w = core.wind_out(2_990_000);
    eprintln!(
        "14 m/s relative airflow: {} of {} estimates refused past the range; at 3 s {}",
        core.stats().past_range,
        core.stats().past_range + core.stats().estimates,
        w.map_or("no wind".into(), |w| format!(
            "{:.2} m/s off",
            (Vector2::new(w.north, w.east) - Vector2::new(-4.0, 0.0)).norm()
        ))
    );
}

#[test]
fn the_rule_runs_at_its_rate_and_fit_is_auto() {
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let v = Vector3::new(5.0, 0.0, 0.0);
    let r = att.r_na(0.0);
    let flight = [flow_of(crate::core::frames::relative_array(
        &r,
        &Vector3::new(0.0, 6.0, 0.0),
        &v,
    ))];
    let auto = run_flows(ServiceMethod::Auto, att, v, &flight, 11);
    // 3 s of frames at 100 Hz, the rule at 10 Hz.
    let n = auto.stats().rule_fits;
    assert!((28..=32).contains(&n), "{n} rule steps in 3 s");
    assert_eq!(auto.stats().estimates, 296);
    let fit = run_flows(ServiceMethod::Fit, att, v, &flight, 11);
    assert_eq!(fit.rule(), auto.rule());
    assert_eq!(fit.stats(), auto.stats());
    // The method names round-trip through the config.
    for m in [ServiceMethod::Auto, ServiceMethod::Fit] {
        let c = Config::parse(&format!("[service]\nmethod = \"{}\"\n", m.name()), "t.toml").unwrap();
        assert_eq!(c.file.service.method, m);
    }
}

#[test]
fn the_rule_without_telemetry() {
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let v = Vector3::new(5.5, 0.0, 0.0);
    let wind = Vector3::new(0.0, 7.5, 0.0);
    let r = att.r_na(0.0);
    // Two sources, then the telemetry stops: the blind fit goes on, flow 2
    // is still the wind, rotated with the last attitude.
    let sources = [
        flow_of(crate::core::frames::flow1_array(&r, &v)),
        flow_of(crate::core::frames::relative_array(&r, &wind, &Vector3::zeros())),
    ];
    let mut core = run_flows_for(ServiceMethod::Auto, att, v, &sources, 12, 600, 300);
    let (two, share) = core.rule();
    assert!(two, "share {share}");
    assert_eq!(core.in_use(), Some(InUse::Track2));
    let ev = core.take_events();
    assert!(
        ev.contains(&CoreEvent::Method {
            to: InUse::Track2,
            reason: "velocity lost, two sources: tracked"
        }),
        "{ev:?}"
    );
    let w = core.wind_out(5_990_000).unwrap();
    let err = (Vector2::new(w.north, w.east) - Vector2::new(0.0, 7.5)).norm();
    eprintln!("blind two sources: wind {w:?}, error {err:.2} m/s");
    // The tracker carries the wind fit1 measured (fit2 alone was within
    // 3 m/s here), and says how well.
    assert!(err < 2.0, "{w:?}");
    assert!(w.horiz_accuracy > 0.5 * err && w.horiz_accuracy < 2.0, "{w:?}");
    // One air mass, then the telemetry stops: nothing tells the wind
    // from the relative airflow; the last wind is held, its accuracy
    // growing with the time since the loss.
    let flight = [flow_of(crate::core::frames::relative_array(&r, &wind, &v))];
    let mut core = run_flows_for(ServiceMethod::Auto, att, v, &flight, 12, 600, 300);
    assert!(!core.rule().0);
    assert_eq!(core.in_use(), Some(InUse::Held));
    let held = core.wind_out(5_990_000).unwrap();
    let err = (Vector2::new(held.north, held.east) - Vector2::new(0.0, 7.5)).norm();
    assert!(err < 1.0, "{held:?}");
    // Lost once the last velocity (at 2.99 s) was too old to bridge
    // (BRIDGE_MAX_S after stale_s at most).
    let since = core.blind_since_s(5_990_000).unwrap();
    assert!(since > 0.5 && since < 3.0, "{since}");
    let walk = super::blind::HELD_WALK * since.sqrt();
    assert!(held.horiz_accuracy >= walk, "{held:?}");
}

/// Blind, the wind is the flow farther from the drone's last known
/// motion, not fit2's stronger flow: flying at 8 m/s across a 5 m/s
/// wind, the stronger flow is the drone's own.
#[test]
fn blind_two_sources_keep_the_wind_by_continuity() {
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let r = att.r_na(0.0);
    let (v, wind) = (Vector3::new(8.0, 0.0, 0.0), Vector3::new(0.0, 5.0, 0.0));
    let sources = [
        flow_of(crate::core::frames::flow1_array(&r, &v)),
        flow_of(crate::core::frames::relative_array(&r, &wind, &Vector3::zeros())),
    ];
    let mut core = run_flows_for(ServiceMethod::Auto, att, v, &sources, 13, 600, 300);
    assert!(core.rule().0, "{:?}", core.rule());
    assert_eq!(core.in_use(), Some(InUse::Track2));
    let w = core.wind_out(5_990_000).unwrap();
    let err = (Vector2::new(w.north, w.east) - Vector2::new(0.0, 5.0)).norm();
    eprintln!("blind, flying faster than the wind: wind {w:?}, error {err:.2} m/s");
    // What the tracker sends is the wind, not the drone's own motion (-v,
    // 8 m/s south), which fit2's stronger flow would have made of it
    // (10.4 m/s off).
    let from_motion = (Vector2::new(w.north, w.east) - Vector2::new(-8.0, 0.0)).norm();
    assert!(err < 4.0 && from_motion > 2.0 * err, "{w:?}");
    assert!(w.horiz_accuracy > err, "{w:?}");
    // The estimate's labels follow: flow 1 is the motion (toward the tail).
    let mut e = Estimate {
        method: crate::core::estimator::Method::Fit2,
        phi1_deg: Some(90.0),
        phi2_deg: Some(180.0),
        v1_mps: Some(5.0),
        v2_mps: Some(8.0),
        used: Default::default(),
        uncertainty: None,
    };
    motion_first(&mut e, &Core::hint(&att, &v, 0.0));
    assert_eq!(
        (e.phi1_deg, e.v1_mps, e.phi2_deg, e.v2_mps),
        (Some(180.0), Some(8.0), Some(90.0), Some(5.0))
    );
    motion_first(&mut e, &Core::hint(&att, &v, 0.0));
    assert_eq!(e.phi1_deg, Some(180.0));
}

#[test]
fn fit2_is_blind_and_reports_its_covariance() {
    let att = Attitude::deg(0.0, 0.0, 0.0);
    let v = Vector3::new(6.0, 0.0, 0.0);
    let r = att.r_na(0.0);
    let sources = [
        flow_of(crate::core::frames::flow1_array(&r, &v)),
        flow_of(crate::core::frames::relative_array(
            &r,
            &Vector3::new(0.0, 8.0, 0.0),
            &Vector3::zeros(),
        )),
    ];
    let mut core = run_flows(ServiceMethod::Fit2, att, v, &sources, 5);
    assert_eq!(core.in_use(), Some(InUse::Fit2));
    let w = core.wind_out(2_990_000).unwrap();
    assert!(w.var_horiz.is_finite() && w.var_horiz > 0.0, "{w:?}");
}

/// Feed a hovering core frames at 100 Hz from `from_s` to `to_s` (s),
/// each with an ATTITUDE and a velocity as `(att, vel)` say; the telemetry
/// events go to `said`, with their time (s).
fn feed_phase(
    core: &mut Core,
    sim: &mut ArraySim,
    flows: &[Flow],
    (from_s, to_s): (f64, f64),
    (att, vel): (bool, bool),
    said: &mut Vec<(f64, TelemetryState)>,
) {
    let (from, to) = ((from_s * 100.0).round() as u64, (to_s * 100.0).round() as u64);
    for k in from..to {
        let t = k * 10_000;
        if att {
            core.on_incoming(t, &Incoming::Attitude(Attitude::default()));
        }
        if vel {
            core.on_incoming(t, &Incoming::LocalVelocity(Vector3::zeros()));
        }
        let mut f = sim.step(flows);
        f.time_us = t;
        core.on_frame(&f);
        for e in core.take_events() {
            if let CoreEvent::Telemetry(s) = e {
                said.push((t as f64 / 1e6, s));
            }
        }
    }
}

#[test]
fn velocity_lost_attitude_fresh_is_its_own_state_said_once_per_change() {
    let config = Config::default_config();
    let stale_s = config.file.service.stale_s;
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 11);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let mut core = Core::new(&config, cal);
    let flows = [flow_of(Vector2::new(5.0, 0.0))];
    sim.settle(&flows);
    let mut said = vec![];
    assert_eq!(core.telemetry_state(), TelemetryState::Lost);
    // Start-up: attitude first, then velocity too. Its waits are no loss:
    // nothing said on the way to fresh.
    feed_phase(&mut core, &mut sim, &flows, (0.0, 1.0), (true, false), &mut said);
    assert_eq!(core.telemetry_state(), TelemetryState::VelocityLost);
    feed_phase(&mut core, &mut sim, &flows, (1.0, 3.0), (true, true), &mut said);
    assert_eq!(core.telemetry_state(), TelemetryState::Fresh);
    assert_eq!(said, []);
    // The velocity stops (a GNSS outage), ATTITUDE goes on: held through
    // the gap at most BRIDGE_MAX_S, then velocity lost.
    feed_phase(&mut core, &mut sim, &flows, (3.0, 7.0), (true, false), &mut said);
    assert_eq!(core.telemetry_state(), TelemetryState::VelocityLost);
    // The attitude stops too: lost once it is older than stale_s.
    feed_phase(
        &mut core,
        &mut sim,
        &flows,
        (7.0, 10.0),
        (false, false),
        &mut said,
    );
    assert_eq!(core.telemetry_state(), TelemetryState::Lost);
    // Both back: fresh at once.
    feed_phase(&mut core, &mut sim, &flows, (10.0, 12.0), (true, true), &mut said);
    assert_eq!(core.telemetry_state(), TelemetryState::Fresh);
    let states: Vec<TelemetryState> = said.iter().map(|s| s.1).collect();
    assert_eq!(
        states,
        [
            TelemetryState::VelocityLost,
            TelemetryState::Lost,
            TelemetryState::Fresh
        ],
        "{said:?}"
    );
    let (lost_v, lost, back) = (said[0].0, said[1].0, said[2].0);
    assert!(
        lost_v > 3.0 + stale_s && lost_v <= 3.0 + BRIDGE_MAX_S + 0.01,
        "{said:?}"
    );
    assert!((lost - (7.0 + stale_s)).abs() < 0.02, "{said:?}");
    assert!((back - 10.0).abs() < 0.02, "{said:?}");
    // The methods follow the telemetry as before: the triangle again.
    assert_eq!(core.in_use(), Some(InUse::Triangle));

    // An autopilot reboot starts over as at start-up: the attitude before
    // the velocity is not said, nor the fresh telemetry after it.
    core.reset_telemetry();
    assert_eq!(core.telemetry_state(), TelemetryState::Lost);
    feed_phase(
        &mut core,
        &mut sim,
        &flows,
        (12.0, 12.5),
        (true, false),
        &mut said,
    );
    feed_phase(&mut core, &mut sim, &flows, (12.5, 14.0), (true, true), &mut said);
    assert_eq!(core.telemetry_state(), TelemetryState::Fresh);
    assert_eq!(said.len(), 3, "{said:?}");
    // And attitude only, never fresh: nothing said at all.
    let mut quiet = Core::new(&config, core.calibration().clone());
    let mut none = vec![];
    feed_phase(&mut quiet, &mut sim, &flows, (0.0, 2.0), (true, false), &mut none);
    feed_phase(
        &mut quiet,
        &mut sim,
        &flows,
        (2.0, 3.0),
        (false, false),
        &mut none,
    );
    assert_eq!(quiet.telemetry_state(), TelemetryState::Lost);
    assert_eq!(none, []);
}

/// Two sources, then the ground velocity is lost while ATTITUDE goes on
/// and the vehicle turns (20 deg/s for 4.5 s, flying on in the same
/// direction over the ground): the tracked wind's heading in the array
/// frame follows the yaw, and the NED wind it sends stays the wind.
#[test]
fn the_tracked_wind_follows_the_yaw() {
    let mut config = Config::default_config();
    config.file.service.method = ServiceMethod::Auto;
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 21);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let mut core = Core::new(&config, cal);
    let v = Vector3::new(5.5, 0.0, 0.0);
    let wind = Vector3::new(0.0, 7.5, 0.0);
    let yaw_at = |t: f64| {
        if t < 4.0 {
            0.0
        } else {
            (20.0 * (t - 4.0)).min(90.0)
        }
    };
    let flows_at = |yaw: f64| {
        let r = Attitude::deg(0.0, 0.0, yaw).r_na(0.0);
        [
            flow_of(crate::core::frames::flow1_array(&r, &v)),
            flow_of(crate::core::frames::relative_array(&r, &wind, &Vector3::zeros())),
        ]
    };
    sim.settle(&flows_at(0.0));
    let mut errs = vec![];
    for k in 0..1400u64 {
        let t = k * 10_000;
        let ts = t as f64 / 1e6;
        let yaw = yaw_at(ts);
        core.on_incoming(t, &Incoming::Attitude(Attitude::deg(0.0, 0.0, yaw)));
        if ts < 3.0 {
            core.on_incoming(t, &Incoming::LocalVelocity(v));
        }
        let mut f = sim.step(&flows_at(yaw));
        f.time_us = t;
        core.on_frame(&f);
        if ts > 9.0 && k % 10 == 0 {
            if let Some(w) = core.wind_out(t) {
                errs.push((Vector2::new(w.north, w.east) - Vector2::new(0.0, 7.5)).norm());
            }
        }
    }
    assert_eq!(core.in_use(), Some(InUse::Track2));
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    eprintln!(
        "tracked through a 90 deg turn: wind error median {median:.2} m/s over {} outputs",
        errs.len()
    );
    assert!(errs.len() > 40, "{}", errs.len());
    // Not followed, the wind would be 90 deg off: 10.6 m/s.
    assert!(median < 2.0, "{median}");
}

/// `[output] velocity_aid`: with the ground velocity lost, the held wind
/// less the relative airflow (one air mass), or flow 1 (two sources), is
/// the ground velocity; off by default, and stopped past
/// `velocity_aid_max_s`.
#[test]
fn the_velocity_aid_is_the_ground_velocity_from_air_data() {
    let att = Attitude::deg(0.0, 0.0, 30.0);
    let r = att.r_na(0.0);
    let v = Vector3::new(4.0, 3.0, 0.0);
    let wind = Vector3::new(0.0, 6.0, 0.0);
    let one_air_mass = [flow_of(crate::core::frames::relative_array(&r, &wind, &v))];
    let two_sources = [
        flow_of(crate::core::frames::flow1_array(&r, &v)),
        flow_of(crate::core::frames::relative_array(&r, &wind, &Vector3::zeros())),
    ];
    for (name, flows, aid_on, method) in [
        ("one air mass", &one_air_mass[..], true, InUse::Held),
        ("two sources", &two_sources[..], true, InUse::Track2),
        ("off", &one_air_mass[..], false, InUse::Held),
    ] {
        let mut config = Config::default_config();
        config.file.output.velocity_aid = aid_on;
        config.file.output.velocity_aid_max_s = 5.0;
        let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 31);
        let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
        let mut core = Core::new(&config, cal);
        sim.settle(flows);
        let mut errs = vec![];
        let mut late = 0;
        for k in 0..1200u64 {
            let t = k * 10_000;
            core.on_incoming(t, &Incoming::Attitude(att));
            if k < 400 {
                core.on_incoming(t, &Incoming::LocalVelocity(v));
            }
            let mut f = sim.step(flows);
            f.time_us = t;
            core.on_frame(&f);
            let aid = core.velocity_aid(t);
            if k < 400 {
                assert!(aid.is_none(), "{name}: no aid while the velocity is known");
            }
            match (aid, core.blind_since_s(t)) {
                (Some(a), Some(s)) if s <= 5.0 => {
                    errs.push((Vector2::new(a.north, a.east) - v.xy()).norm());
                    assert!(
                        a.sigma_mps >= 0.3 && a.sigma_mps <= config.file.output.velocity_aid_max_sigma_mps,
                        "{name}: {a:?}"
                    );
                }
                (Some(_), _) => late += 1,
                _ => {}
            }
        }
        assert_eq!(core.in_use(), Some(method), "{name}");
        assert_eq!(late, 0, "{name}: an aid past velocity_aid_max_s");
        if !aid_on {
            assert!(errs.is_empty(), "{name}");
            continue;
        }
        errs.sort_by(f64::total_cmp);
        let median = errs[errs.len() / 2];
        eprintln!(
            "velocity aid, {name}: {} aids, error median {median:.2} m/s",
            errs.len()
        );
        assert!(errs.len() > 300, "{name}: {}", errs.len());
        assert!(median < 1.0, "{name}: {median}");
    }
}

/// The aid through a return home: once the GNSS is gone ArduCopter flies
/// RTL, here at 5 m/s into a 5 m/s wind, a 9 m/s airflow. The aid must not
/// go silent there: at a 1.5 m/s cap it did from the turn on (the airflow's
/// 0.3 m/s + 10 % beside the held wind's), and in ArduCopter SITL the
/// EKF's velocity then ran 9 m/s off. With the default cap it goes on
/// through 45 s of the outage.
#[test]
fn the_velocity_aid_goes_on_through_a_return_home() {
    let wind = Vector3::new(1.71, 4.70, 0.0);
    // Before the loss: north at 5 m/s, nose north; after: home, 200 deg.
    let legs = [
        (Attitude::deg(0.0, 0.0, 0.0), Vector3::new(5.0, 0.0, 0.0)),
        (Attitude::deg(0.0, 0.0, 200.0), Vector3::new(-4.70, -1.71, 0.0)),
    ];
    let mut config = Config::default_config();
    config.file.output.velocity_aid = true;
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 33);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let mut core = Core::new(&config, cal);
    let flows = |(att, v): &(Attitude, Vector3<f64>)| {
        [flow_of(crate::core::frames::relative_array(
            &att.r_na(0.0),
            &wind,
            v,
        ))]
    };
    sim.settle(&flows(&legs[0]));
    let (mut steps, mut errs, mut worst_sigma) = (0, vec![], 0.0f64);
    // 4 s with the velocity, then 45 s without it.
    for k in 0..4900u64 {
        let t = k * 10_000;
        // Home from 4 s after the loss (ArduCopter's RTL came 10 s after).
        let leg = &legs[usize::from(k >= 800)];
        core.on_incoming(t, &Incoming::Attitude(leg.0));
        if k < 400 {
            core.on_incoming(t, &Incoming::LocalVelocity(leg.1));
        }
        let mut f = sim.step(&flows(leg));
        f.time_us = t;
        core.on_frame(&f);
        // Judged every 0.1 s from 1 s after the loss.
        if k >= 500 && k % 10 == 0 {
            steps += 1;
            if let Some(a) = core.velocity_aid(t) {
                errs.push((Vector2::new(a.north, a.east) - leg.1.xy()).norm());
                worst_sigma = worst_sigma.max(a.sigma_mps);
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    let median = errs.get(errs.len() / 2).copied().unwrap_or(f64::NAN);
    eprintln!(
        "velocity aid through a return home: {} of {steps} steps, error median {median:.2} m/s, sigma up to {worst_sigma:.2} m/s",
        errs.len()
    );
    assert!(errs.len() * 100 >= 95 * steps, "{} of {steps}", errs.len());
    assert!(median < 1.0, "{median}");
}

/// ArduPilot's GNSS loss: LOCAL_POSITION_NED goes on (dead-reckoned) but
/// GPS_RAW_INT says no fix. The velocity is dropped a second later, said
/// once (lost, then back), and the blind fallback holds the wind; once the
/// fix is back the triangle again.
#[test]
fn a_gnss_loss_is_a_velocity_loss_though_the_velocity_flows() {
    use crate::link::codec::NavSource;
    let config = Config::default_config();
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), 12);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let mut core = Core::new(&config, cal);
    // Hovering in a 5 m/s wind toward North (the vehicle faces North).
    let flows = [flow_of(Vector2::new(5.0, 0.0))];
    sim.settle(&flows);
    let mut gnss = vec![];
    let mut states = vec![];
    let mut used = vec![];
    for k in 0..2000u64 {
        let t = k * 10_000;
        let fix = !(500..1200).contains(&k);
        core.on_incoming(t, &Incoming::Attitude(Attitude::default()));
        core.on_incoming(t, &Incoming::LocalVelocity(Vector3::zeros()));
        if k % 20 == 0 {
            core.on_incoming(
                t,
                &Incoming::NavStatus {
                    source: NavSource::Gnss(0),
                    velocity_valid: fix,
                },
            );
        }
        let mut f = sim.step(&flows);
        f.time_us = t;
        core.on_frame(&f);
        for e in core.take_events() {
            match e {
                CoreEvent::Gnss { lost } => gnss.push((t as f64 / 1e6, lost)),
                CoreEvent::Telemetry(s) => states.push((t as f64 / 1e6, s)),
                _ => {}
            }
        }
        if k == 1150 {
            used.push(core.in_use());
            let w = core.wind_out(t).expect("the wind held through the loss");
            assert!(
                (Vector2::new(w.north, w.east) - Vector2::new(5.0, 0.0)).norm() < 1.0,
                "{w:?}"
            );
        }
    }
    let gnss_at: Vec<bool> = gnss.iter().map(|g| g.1).collect();
    assert_eq!(gnss_at, [true, false], "{gnss:?}");
    assert!((gnss[0].0 - 6.0).abs() < 0.25, "{gnss:?}");
    assert!((gnss[1].0 - 13.0).abs() < 0.25, "{gnss:?}");
    let st: Vec<TelemetryState> = states.iter().map(|s| s.1).collect();
    assert_eq!(
        st,
        [TelemetryState::VelocityLost, TelemetryState::Fresh],
        "{states:?}"
    );
    assert_eq!(used, [Some(InUse::Held)]);
    assert_eq!(core.in_use(), Some(InUse::Triangle));

    // With `velocity_needs_gnss = false` the same stream is no loss.
    let mut off = config.clone();
    off.file.service.velocity_needs_gnss = false;
    let mut core = Core::new(&off, core.calibration().clone());
    for k in 0..1000u64 {
        let t = k * 10_000;
        core.on_incoming(t, &Incoming::Attitude(Attitude::default()));
        core.on_incoming(t, &Incoming::LocalVelocity(Vector3::zeros()));
        core.on_incoming(
            t,
            &Incoming::NavStatus {
                source: NavSource::Gnss(0),
                velocity_valid: k < 300,
            },
        );
        let mut f = sim.step(&flows);
        f.time_us = t;
        core.on_frame(&f);
        for e in core.take_events() {
            assert!(
                !matches!(e, CoreEvent::Gnss { .. } | CoreEvent::Telemetry(_)),
                "{e:?}"
            );
        }
    }
    assert_eq!(core.in_use(), Some(InUse::Triangle));
}
