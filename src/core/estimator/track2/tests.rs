use super::*;
use crate::core::angle::diff_deg;
use crate::core::estimator::forward::ForwardModel;
use crate::core::estimator::testutil::default_model;

/// A small deterministic normal generator (the core has no simulator).
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// The forward model's readings of `flows` (deg, m/s), with noise `sigma`
/// per axis.
fn readings(fm: &ForwardModel, flows: &[(f64, f64)], sigma: f64, noise: &mut Noise) -> Vec<Reading> {
    let f: Vec<(f64, f64)> = flows.iter().map(|&(d, v)| (d.to_radians(), v)).collect();
    fm.response(&f)
        .into_iter()
        .enumerate()
        .map(|(i, b)| Reading::xy(i, b + Vector2::new(noise.normal(), noise.normal()) * sigma))
        .collect()
}

fn forward(model: &ArrayModel) -> ForwardModel {
    ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law)
}

/// Told flow 1 for 2 s, then blind: the wind held, flow 1 found again
/// after every abrupt change, both headings right in nearly every window.
#[test]
fn seeded_by_flow1_it_tracks_on_blind() {
    let model = default_model();
    let fm = forward(&model);
    let mut t2 = Track2::new(model);
    let mut noise = Noise(7);
    let wind = (100.0, 7.0);
    let motions = [
        (-20.0, 5.0),
        (200.0, 4.0),
        (-60.0, 6.5),
        (230.0, 3.5),
        (0.0, 7.5),
        (-45.0, 5.0),
    ];
    let (mut n, mut both, mut v2err) = (0usize, 0usize, vec![]);
    let mut found_after = vec![];
    let mut t_us = 0u64;
    for (leg, &(p1, v1)) in motions.iter().enumerate() {
        let mut found: Option<usize> = None;
        let mut run = 0;
        for k in 0..200 {
            t_us += 10_000;
            let rs = readings(&fm, &[(p1, v1), wind], 0.03, &mut noise);
            let told = (leg == 0).then_some(Flow1 {
                phi1_rad: p1.to_radians(),
                v1_mps: Some(v1),
            });
            let e = t2.estimate_at(t_us, &rs, told).unwrap();
            assert_eq!(e.method, Method::Track2);
            if leg == 0 {
                continue;
            }
            n += 1;
            let ok1 = e.phi1_deg.is_some_and(|p| diff_deg(p, p1).abs() <= 10.0);
            let ok2 = e.phi2_deg.is_some_and(|p| diff_deg(p, wind.0).abs() <= 10.0);
            if ok1 && ok2 {
                both += 1;
            }
            if let Some(v) = e.v2_mps {
                v2err.push((v - wind.1).abs());
            }
            run = if ok1 { run + 1 } else { 0 };
            if run == 5 && found.is_none() {
                found = Some(k + 1 - 5);
            }
        }
        if leg > 0 {
            found_after.push(found.unwrap_or(usize::MAX));
        }
    }
    v2err.sort_by(f64::total_cmp);
    let share = both as f64 / n as f64;
    eprintln!("track2 seeded: both within 10 deg {share:.3}, v2 median error {:.3}, re-acquired after {found_after:?} windows", v2err[v2err.len() / 2]);
    assert!(share >= 0.9, "{share}");
    assert!(v2err[v2err.len() / 2] < 0.3);
    // Every change found within 0.5 s (50 windows at 100 Hz).
    assert!(found_after.iter().all(|&k| k <= 50), "{found_after:?}");
}

/// Cold, the same flows window after window: the basins carried give both
/// flows, fit2's labels (flow 1 the weaker).
#[test]
fn cold_it_carries_fit2s_basins() {
    let model = default_model();
    let fm = forward(&model);
    let mut t2 = Track2::new(model);
    let mut noise = Noise(3);
    let (f1, f2) = ((15.0, 5.2), (120.0, 8.3));
    let mut last = None;
    for k in 0..100u64 {
        let rs = readings(&fm, &[f1, f2], 0.01, &mut noise);
        last = Some(t2.estimate_at(k * 10_000, &rs, None).unwrap());
    }
    let e = last.unwrap();
    let (p1, p2) = (e.phi1_deg.unwrap(), e.phi2_deg.unwrap());
    assert!(
        diff_deg(p1, f1.0).abs() < 5.0 && diff_deg(p2, f2.0).abs() < 5.0,
        "{e:?}"
    );
    assert!(e.v1_mps.unwrap() < e.v2_mps.unwrap());
    assert!(e.uncertainty.is_some_and(|u| u.sigma_phi2_deg().is_finite()));
}

/// One flow only, cold: one flow reported, as fit2 would.
#[test]
fn cold_one_flow_is_one_flow() {
    let model = default_model();
    let fm = forward(&model);
    let mut t2 = Track2::new(model);
    let mut noise = Noise(5);
    let mut twos = 0;
    for k in 0..100u64 {
        let rs = readings(&fm, &[(40.0, 6.0)], 0.01, &mut noise);
        let e = t2.estimate_at(k * 10_000, &rs, None).unwrap();
        if k >= 30 {
            assert!(e.phi1_deg.is_some_and(|p| diff_deg(p, 40.0).abs() < 5.0), "{e:?}");
            twos += usize::from(e.phi2_deg.is_some());
        }
    }
    assert_eq!(twos, 0);
}

/// The vehicle yaws: a wind fixed in the world turns the other way in
/// the array frame.
#[test]
fn turn_follows_the_yaw() {
    let mut t2 = Track2::new(default_model());
    t2.seed(0, Vector2::new(5.0, 0.0), 0.3, Some((0.5, 4.0)));
    t2.turn(30f64.to_radians());
    let (w, p) = t2.wind().unwrap();
    assert!((heading_rad(&w).to_degrees() + 30.0).abs() < 1e-9, "{w:?}");
    assert!((w.norm() - 5.0).abs() < 1e-12);
    assert!((p[(0, 0)] - 0.09).abs() < 1e-12 && p[(0, 1)].abs() < 1e-12);
    assert!(t2.hyps[0]
        .motion
        .is_some_and(|m| (m.0 - (0.5 - 30f64.to_radians())).abs() < 1e-12));
    // Not a number: nothing turns.
    t2.turn(f64::NAN);
    assert!((heading_rad(&t2.wind().unwrap().0).to_degrees() + 30.0).abs() < 1e-9);
}

/// With no evidence the wind's covariance grows by the walk, `q^2 dt`.
#[test]
fn the_wind_grows_uncertain_with_time() {
    let mut t2 = Track2::new(default_model());
    t2.seed(0, Vector2::new(0.0, 6.0), 0.2, None);
    t2.predict(1_000_000);
    t2.predict(61_000_000);
    let (_, p) = t2.wind().unwrap();
    let q = t2.options().wind_walk;
    // From the seed's time on.
    assert!((p[(0, 0)] - (0.04 + q * q * 61.0)).abs() < 1e-9, "{p}");
}

/// Bad input: too few whiskers, or a reading that is not a number, is an
/// error, not a panic, and leaves the state as it was.
#[test]
fn bad_readings_are_errors() {
    let mut t2 = Track2::new(default_model());
    t2.seed(0, Vector2::new(0.0, 6.0), 0.2, None);
    assert!(t2
        .estimate(&[Reading::xy(0, Vector2::new(1.0, 0.0))], None)
        .is_err());
    let nan = vec![
        Reading::xy(0, Vector2::new(f64::NAN, 0.0)),
        Reading::xy(1, Vector2::new(1.0, 0.0)),
        Reading::xy(2, Vector2::new(1.0, 0.0)),
    ];
    assert!(t2.estimate(&nan, None).is_err());
    assert_eq!(t2.hypotheses(), 1);
    // A seed that is not a number is ignored.
    t2.seed(0, Vector2::new(f64::NAN, 0.0), 0.2, None);
    assert!(t2.wind().unwrap().0.y == 6.0);
}

/// `carried`: a seeded or told tracker names the wind by continuity; a
/// cold one gives fit2's labels. With two whiskers (no fit2), a seeded
/// tracker goes on with fit1.
#[test]
fn carried_says_whose_labels() {
    let model = default_model();
    let fm = forward(&model);
    let mut noise = Noise(9);
    let flows = [(-20.0, 5.0), (100.0, 7.0)];
    let mut cold = Track2::new(model.clone());
    for k in 0..20u64 {
        let rs = readings(&fm, &flows, 0.01, &mut noise);
        cold.estimate_at(k * 10_000, &rs, None).unwrap();
        assert!(!cold.carried());
    }
    let mut seeded = Track2::new(model);
    seeded.seed(0, crate::core::angle::unit(100f64.to_radians()) * 7.0, 0.3, None);
    for k in 1..20u64 {
        let rs = readings(&fm, &flows, 0.01, &mut noise);
        let e = seeded.estimate_at(k * 10_000, &rs, None).unwrap();
        assert!(seeded.carried(), "{e:?}");
        assert!(
            e.phi2_deg.is_some_and(|p| diff_deg(p, 100.0).abs() < 3.0),
            "{e:?}"
        );
    }
    // Two whiskers: no fit2, the held wind goes on.
    let rs: Vec<Reading> = readings(&fm, &flows, 0.01, &mut noise)
        .into_iter()
        .take(2)
        .collect();
    let e = seeded.estimate_at(30 * 10_000, &rs, None).unwrap();
    assert!(e.phi2_deg.is_some(), "{e:?}");
}
