//! The solver on readings made by its own forward model: exact recovery
//! (noise-free) and honest refusals. The physics-level tests, with the
//! simulated array, are in tests/flight_calibration.rs.

use super::*;
use crate::core::estimator::forward::ModelParams;
use crate::core::frames::Attitude;
use crate::core::geometry::Geometry;
use crate::core::signal::SpeedLaw;

/// The default array's forward model.
pub(crate) fn model() -> ForwardModel {
    ForwardModel::new(
        Geometry::default_2x2(),
        ModelParams::default(),
        SpeedLaw::default(),
    )
}

/// Four whiskers unlike the nominal: gains, turned axes, cross-talk,
/// offsets and speed scales.
pub(crate) fn truth() -> Vec<WhiskerFit> {
    let rot = |deg: f64, g: f64| {
        let (s, c) = deg.to_radians().sin_cos();
        Matrix2::new(c, -s, s, c) * g
    };
    [
        (4.0, 8.0, 1.15, [1.0, -2.0]),
        (3.2, -6.0, 0.87, [0.5, 0.3]),
        (4.6, 3.0, 1.0, [-1.5, 2.0]),
        (3.6, -9.0, 0.92, [2.5, -0.7]),
    ]
    .iter()
    .map(|&(g, deg, k, o)| WhiskerFit {
        offset: Vector2::new(o[0], o[1]),
        response: rot(deg, g) * Matrix2::new(1.0, 0.05, -0.03, 1.1),
        speed_scale: k,
        bz0: 20.0,
        z_gain: Some(-1.5),
        heading: [0.0; 4],
    })
    .collect()
}

/// A hover yaw turn then four legs at right angles, in a wind toward the
/// east at 5 m/s: samples every 0.1 s, readings from the model itself.
pub(crate) fn flight(
    truth: &[WhiskerFit],
    wind: Vector2<f64>,
    legs: &[(f64, f64)],
    turn: bool,
) -> Vec<Sample> {
    flight_in(truth, wind, legs, turn, |r| r)
}

/// As [`flight`], the readings made in the airflow `air(r)` instead of
/// the mean airflow `r` the telemetry gives (a gust).
pub(crate) fn flight_in(
    truth: &[WhiskerFit],
    wind: Vector2<f64>,
    legs: &[(f64, f64)],
    turn: bool,
    mut air: impl FnMut(Vector2<f64>) -> Vector2<f64>,
) -> Vec<Sample> {
    let fm = model();
    let mut out = vec![];
    let mut t = 0.0;
    let mut push = |yaw: f64, v: Vector3<f64>, t: f64| {
        let att = Attitude {
            roll: 0.02,
            pitch: -0.05,
            yaw,
        };
        let r_an = att.r_na(0.0).transpose();
        let s = Sample {
            time_us: (t * 1e6) as u64,
            raw: vec![None; 4],
            r_an,
            v_ned: v,
        };
        let r = air(s.airflow(&wind));
        let raw = truth
            .iter()
            .enumerate()
            .map(|(j, f)| {
                let b = reading(&fm, j, &r, f.speed_scale, &f.heading);
                let xy = f.offset + f.response * b;
                let z = f.bz0 + f.z_gain.unwrap() * fm.z_of(local_speed(&fm, j, &r));
                Some([xy.x, xy.y, z])
            })
            .collect();
        out.push(Sample { raw, ..s });
    };
    if turn {
        for i in 0..300 {
            push((i as f64 * 1.2).to_radians(), Vector3::zeros(), t);
            t += 0.1;
        }
    }
    for &(course, speed) in legs {
        let c = course.to_radians();
        for i in 0..150 {
            // Yaw wanders +-40 deg about the course along the leg.
            let yaw = c + (i as f64 / 150.0 * 6.0).sin() * 0.7;
            push(yaw, Vector3::new(c.cos(), c.sin(), 0.0) * speed, t);
            t += 0.1;
        }
    }
    out
}

/// Four legs at right angles, 4-8 m/s.
pub(crate) const LEGS: [(f64, f64); 4] = [(0.0, 7.0), (90.0, 4.0), (180.0, 8.0), (270.0, 5.0)];

#[test]
fn recovers_its_own_model_exactly() {
    let t = truth();
    let wind = Vector2::new(-1.0, 5.0);
    let s = flight(&t, wind, &LEGS, true);
    let sol = solve(&model(), &s, &Start::Nothing, &Options::default()).unwrap();
    assert!((sol.winds[0].wind_ne - wind).norm() < 1e-3, "{:?}", sol.winds[0]);
    for (got, want) in sol.whiskers.iter().zip(&t) {
        let rel = (got.fit.response - want.response).norm() / want.response.norm();
        assert!(rel < 1e-3, "whisker {}: response off by {rel}", got.id);
        assert!((got.fit.speed_scale - want.speed_scale).abs() < 1e-3, "{got:?}");
        assert!((got.fit.offset - want.offset).norm() < 1e-3, "{got:?}");
        assert!(
            (got.fit.bz0 - 20.0).abs() < 1e-3 && (got.fit.z_gain.unwrap() + 1.5).abs() < 1e-3,
            "{got:?}"
        );
    }
    assert!(sol.condition.is_finite() && sol.condition > 1.0);
}

#[test]
fn windows_follow_a_changing_wind() {
    let t = truth();
    let mut s = flight(&t, Vector2::new(0.0, 5.0), &LEGS, true);
    let half = flight(&t, Vector2::new(2.0, 4.0), &LEGS, true);
    let t_end = s.last().unwrap().time_us + 100_000;
    s.extend(half.into_iter().map(|x| Sample {
        time_us: x.time_us + t_end,
        ..x
    }));
    let opts = Options {
        wind_window_us: t_end,
        ..Options::default()
    };
    let sol = solve(&model(), &s, &Start::Nothing, &opts).unwrap();
    assert_eq!(sol.winds.len(), 2);
    assert!(
        (sol.winds[0].wind_ne - Vector2::new(0.0, 5.0)).norm() < 1e-2,
        "{:?}",
        sol.winds
    );
    assert!(
        (sol.winds[1].wind_ne - Vector2::new(2.0, 4.0)).norm() < 1e-2,
        "{:?}",
        sol.winds
    );
}

#[test]
fn a_flight_without_the_turn_or_speed_is_refused_with_what_to_fly() {
    let t = truth();
    // Legs only along one line, slow: few headings, no speed.
    let s = flight(
        &t,
        Vector2::new(0.0, 3.0),
        &[(0.0, 3.0), (180.0, 3.0), (0.0, 3.0), (180.0, 3.0)],
        false,
    );
    let e = solve(&model(), &s, &Start::Nothing, &Options::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing headings"), "{e}");
    assert!(e.contains("yaw a full turn"), "{e}");
    assert!(e.contains(&format!("at {} m/s", coverage::FAST_MPS)), "{e}");
    let e = solve(&model(), &s[..100], &Start::Nothing, &Options::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("100 samples"), "{e}");
}

#[test]
fn recovers_the_heading_harmonics_and_writes_them_as_the_turntables() {
    let mut t = truth();
    t[0].heading = [0.03, -0.02, 0.0, 0.04];
    t[3].heading = [-0.04, 0.0, 0.025, 0.01];
    let wind = Vector2::new(-1.0, 5.0);
    let s = flight(&t, wind, &LEGS, true);
    let sol = solve(&model(), &s, &Start::Nothing, &Options::default()).unwrap();
    for (got, want) in sol.whiskers.iter().zip(&t) {
        for (g, w) in got.fit.heading.iter().zip(&want.heading) {
            assert!(
                (g - w).abs() < 1e-3,
                "whisker {}: {:?} vs {:?}",
                got.id,
                got.fit.heading,
                want.heading
            );
        }
        let rel = (got.fit.response - want.response).norm() / want.response.norm();
        assert!(rel < 1e-3, "whisker {}: response off by {rel}", got.id);
    }
    // Into the file as the turntable's 3rd and 4th terms, which load.
    let r = sol.whiskers[0].fit.readings(1);
    let tt = r.turntable.clone().unwrap();
    assert_eq!(tt.len(), 9);
    assert!(
        (tt[5] - 0.03).abs() < 1e-3 && (tt[8] - 0.04).abs() < 1e-3,
        "{tt:?}"
    );
    assert!(tt[..5].iter().all(|&c| c == 0.0));
    let file = crate::core::calibration::CalibrationFile {
        speed_mps: 5.5,
        whisker: sol.whiskers.iter().map(|w| w.fit.readings(w.id)).collect(),
    };
    let cal = crate::core::calibration::Calibration::from_file(&file, model().geometry()).unwrap();
    assert!(cal.turntable.is_some());
}

/// Gusts: slow (0.5 s) speed changes of `speed` (1 sigma, a share) and
/// heading changes of `heading_deg`, common to the whole array, as the
/// air `flight_in` flies in; seeded.
pub(crate) fn gusts(speed: f64, heading_deg: f64, seed: u64) -> impl FnMut(Vector2<f64>) -> Vector2<f64> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut normal = move || {
        // Sum of 12 uniforms, less 6: near enough a unit normal.
        (0..12)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64
            })
            .sum::<f64>()
            - 6.0
    };
    let a = (-0.1f64 / 0.5).exp();
    let b = (1.0 - a * a).sqrt();
    let (mut g, mut h) = (normal(), normal());
    move |r| {
        g = a * g + b * normal();
        h = a * h + b * normal();
        nalgebra::Rotation2::new((heading_deg * h).to_radians()) * r * (1.0 + speed * g)
    }
}

/// Gusts common to the array (5 % of the speed, 3 deg of heading, 0.5 s)
/// over a flight flown three times, readings from the model itself: each
/// stretch's gust solved, the calibration comes back within 2.5 % (matrix)
/// and 1.5 % (scale), and the gusts' share is the one flown (7.2 % RMS).
/// Left to the whiskers' noise, the same flight misses the scales by far
/// more (`cargo test --lib gusts_common -- --nocapture`: solved 0.6 % and
/// 0.5 %, as noise 2.7 % and 31 %).
#[test]
fn gusts_common_to_the_array_are_solved() {
    let t = truth();
    let wind = Vector2::new(-1.0, 5.0);
    let legs: Vec<(f64, f64)> = LEGS.iter().cycle().take(3 * LEGS.len()).copied().collect();
    let s = flight_in(&t, wind, &legs, true, gusts(0.05, 3.0, 2));
    let worst = |sol: &Solution| {
        sol.whiskers
            .iter()
            .zip(&t)
            .fold((0.0f64, 0.0f64), |(m, k), (got, want)| {
                let rel = (got.fit.response - want.response).norm() / want.response.norm();
                let dk = (got.fit.speed_scale / want.speed_scale - 1.0).abs();
                (m.max(rel), k.max(dk))
            })
    };
    let sol = solve(&model(), &s, &Start::Nothing, &Options::default()).unwrap();
    let (m, k) = worst(&sol);
    assert!(m < 0.025 && k < 0.015, "gusts solved: matrix {m}, scale {k}");
    assert!((sol.winds[0].wind_ne - wind).norm() < 0.1, "{:?}", sol.winds[0]);
    assert!((0.06..0.085).contains(&sol.gust_share), "{}", sol.gust_share);
    let noise = Options {
        gust_fraction: 0.0,
        ..Options::default()
    };
    let (m0, k0) = solve(&model(), &s, &Start::Nothing, &noise).map_or((1.0, 1.0), |s| worst(&s));
    eprintln!(
        "gusts solved: matrix {:.2} %, scale {:.2} %, gusts {:.2} %; as noise: matrix {:.2} %, scale {:.2} %",
        100.0 * m,
        100.0 * k,
        100.0 * sol.gust_share,
        100.0 * m0,
        100.0 * k0
    );
    assert!(k0 > 2.0 * k, "gusts as noise: scale {k0}, solved {k}");
}
