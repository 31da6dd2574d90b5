//! Tests of the fit estimators.

use super::*;
use crate::core::angle::{diff_deg, unit};
use crate::core::estimator::testutil::default_model;

/// The simulated default 2x2 (seed `seed`), its calibration, and the
/// fits' model of it.
fn simulated_2x2(
    seed: u64,
) -> (
    crate::sim::ArraySim,
    crate::core::calibration::Calibration,
    ArrayModel,
) {
    let config = crate::io::config::Config::default_config();
    let mut sim = crate::sim::ArraySim::new(config.geometry.clone(), crate::sim::SimParams::default(), seed);
    let cal =
        crate::core::calibration::Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let model = config.model(&cal);
    (sim, cal, model)
}

/// A fit of `kind` on `model`, and the same with the z readings off.
fn with_and_without_z(kind: FitKind, model: ArrayModel) -> (Fit, Fit) {
    let mut no_z = model.clone();
    no_z.fit.z_sigma = 0.0;
    (Fit::new(kind, model), Fit::new(kind, no_z))
}

/// Six settled trials of 40 frames of each cell `(phi1, alpha, v1, v2)`
/// (deg, m/s) through the calibrated pipeline: `f(cell, readings)` on
/// every window-5 input.
fn on_sim_cells(
    seed: u64,
    cells: &[(f64, f64, f64, f64)],
    mut f: impl FnMut(&ArrayModel, (f64, f64, f64, f64), &[Reading]),
) {
    use crate::core::pipeline::{Frame, Front};
    use crate::sim::Flow;
    let (mut sim, cal, model) = simulated_2x2(seed);
    let mut frame = Frame::new(4);
    for &(phi1, alpha, v1, v2) in cells {
        let flows = [Flow::deg(phi1, v1), Flow::deg(phi1 + alpha, v2)];
        for _ in 0..6 {
            sim.settle(&flows);
            let mut front = Front::new(cal.clone(), 5);
            for _ in 0..40 {
                sim.step_into(&flows, &mut frame);
                if let Some(rs) = front.push(&frame) {
                    f(&model, (phi1, alpha, v1, v2), rs);
                }
            }
        }
    }
}

fn readings(model: &ForwardModel, flows: &[(f64, f64)]) -> Vec<Reading> {
    let f: Vec<(f64, f64)> = flows.iter().map(|&(d, v)| (d.to_radians(), v)).collect();
    model
        .response(&f)
        .into_iter()
        .enumerate()
        .map(|(index, b)| Reading::xy(index, b))
        .collect()
}

#[test]
fn the_turntable_correction_reaches_the_fit() {
    let am = default_model();
    let mut plain = Fit::new(FitKind::Zero, am.clone());
    let fm = plain.forward().clone();
    // Every whisker reads 4 deg sin(3 h) off its local flow angle h.
    let mut c = vec![0.0; 2 * crate::core::turntable::HARMONICS + 1];
    c[6] = 4f64.to_radians();
    let t = Turntable {
        whiskers: vec![Some(c); 4],
    };
    let mut corrected = Fit::new(
        FitKind::Zero,
        ArrayModel {
            turntable: Some(t.clone()),
            ..am
        },
    );
    let (mut worst_plain, mut worst_corrected) = (0.0f64, 0.0f64);
    for k in 0..24 {
        let phi = 15.0 * k as f64 + 5.0;
        let mut rs = readings(&fm, &[(phi, 6.5)]);
        for r in &mut rs {
            let h = r.b.y.atan2(r.b.x);
            r.b = unit(h + t.error(r.index, h)) * r.b.norm();
        }
        let e = |f: &mut Fit| diff_deg(f.estimate(&rs, None).unwrap().phi1_deg.unwrap(), phi).abs();
        worst_plain = worst_plain.max(e(&mut plain));
        worst_corrected = worst_corrected.max(e(&mut corrected));
    }
    assert!(worst_plain > 3.0, "{worst_plain}");
    assert!(worst_corrected < 0.01, "{worst_corrected}");
    // And through `set_turntable`.
    plain.set_turntable(Some(t));
    let mut rs = readings(&fm, &[(35.0, 6.5)]);
    for r in &mut rs {
        let h = r.b.y.atan2(r.b.x);
        r.b = unit(h + 4f64.to_radians() * (3.0 * h).sin()) * r.b.norm();
    }
    let e = plain.estimate(&rs, None).unwrap();
    assert!(diff_deg(e.phi1_deg.unwrap(), 35.0).abs() < 0.01, "{e:?}");
}

#[test]
fn fit0_near_tracks_from_a_guess() {
    let am = default_model();
    let mut f0 = Fit::new(FitKind::Zero, am);
    let fm = f0.forward().clone();
    for phi in (0..360).step_by(30) {
        let phi = phi as f64 + 7.0;
        for v in [3.0, 6.5, 10.0] {
            let rs = readings(&fm, &[(phi, v)]);
            // 15 deg and 20 % off, as between two frames of a turning
            // vehicle and more.
            let e = f0.fit0_near(&rs, (phi + 15.0).to_radians(), v * 0.8).unwrap();
            assert_eq!(e.method, Method::Fit0);
            assert!(diff_deg(e.phi1_deg.unwrap(), phi).abs() < 1e-4, "{phi} {v} {e:?}");
            assert!((e.v1_mps.unwrap() - v).abs() < 1e-4, "{phi} {v} {e:?}");
            let full = f0.estimate(&rs, None).unwrap();
            let (a, b) = (e.uncertainty.unwrap(), full.uncertainty.unwrap());
            assert!((a.rss - b.rss).abs() <= 1e-9 * b.rss.max(1e-12), "{a:?} {b:?}");
        }
    }
    let rs = readings(&fm, &[(10.0, 5.0)]);
    assert_eq!(
        f0.fit0_near(&rs, f64::NAN, 5.0).unwrap_err(),
        EstimateError::NonFinite
    );
    assert!(f0.fit0_near(&rs[..1], 0.0, 5.0).is_err());
}

#[test]
fn golden_exact_recovery_on_the_forward_model() {
    let am = default_model();
    let mut f0 = Fit::new(FitKind::Zero, am.clone());
    let mut f1 = Fit::new(FitKind::One, am.clone());
    let mut f2 = Fit::new(FitKind::Two, am.clone());
    let fm = f0.forward().clone();
    for phi in (0..360).step_by(20) {
        let phi = phi as f64 + 3.0;
        let rs = readings(&fm, &[(phi, 6.5)]);
        let e = f0.estimate(&rs, None).unwrap();
        assert!(diff_deg(e.phi1_deg.unwrap(), phi).abs() < 1e-4, "{phi} {e:?}");
        assert!((e.v1_mps.unwrap() - 6.5).abs() < 1e-5);
        // fit2 does not split one flow in two.
        let e = f2.estimate(&rs, None).unwrap();
        assert_eq!(e.uncertainty.unwrap().flows, 1, "{phi} {e:?}");
        assert!(e.phi2_deg.is_none());
        for alpha in [45.0, -45.0, 90.0, -90.0, 135.0, -135.0] {
            let phi2 = phi + alpha;
            let rs = readings(&fm, &[(phi, 5.2), (phi2, 8.3)]);
            let f = Flow1 {
                phi1_rad: phi.to_radians(),
                v1_mps: Some(5.2),
            };
            let e = f1.estimate(&rs, Some(f)).unwrap();
            assert!(
                diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-4,
                "{phi} {alpha} {e:?}"
            );
            assert!((e.v2_mps.unwrap() - 8.3).abs() < 1e-4, "{e:?}");
            // Without v1, and blind: speeds whose sum stays below the
            // response's peak (11 m/s here); beyond it these searches
            // can miss.
            let rs = readings(&fm, &[(phi, 4.0), (phi2, 6.0)]);
            let e = f1.estimate(&rs, Some(Flow1 { v1_mps: None, ..f })).unwrap();
            assert!(
                diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-3,
                "no v1 {phi} {alpha} {e:?}"
            );
            assert!((e.v1_mps.unwrap() - 4.0).abs() < 1e-3, "{e:?}");
            let e = f2.estimate(&rs, None).unwrap();
            assert_eq!(e.uncertainty.unwrap().flows, 2, "{phi} {alpha} {e:?}");
            assert!(
                diff_deg(e.phi1_deg.unwrap(), phi).abs() < 1e-3,
                "{phi} {alpha} {e:?}"
            );
            assert!(
                diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-3,
                "{phi} {alpha} {e:?}"
            );
            assert!((e.v1_mps.unwrap() - 4.0).abs() < 1e-3 && (e.v2_mps.unwrap() - 6.0).abs() < 1e-3);
        }
    }
}

/// Past the response's peak: 6.5 and 8.3 m/s 45 deg apart put the
/// upstream whiskers at 13.7 m/s (peak 11.1), where the velocity-space
/// speed misleads the coarse search; fit1 still recovers flow 2 from
/// the model's own readings (without [`SPEED_LADDER`] it missed 64 of
/// these 192).
#[test]
fn fit1_past_the_response_peak() {
    let am = default_model();
    let mut f1 = Fit::new(FitKind::One, am);
    let fm = f1.forward().clone();
    assert!(fm.peak_speed() < 12.0, "{}", fm.peak_speed());
    let mut missed = vec![];
    // Upstream local speeds 13.7-14.4 m/s: past the peak, short of the
    // response's zero (14.6 m/s), beyond which it reverses and these
    // searches can still miss.
    let cases = [
        (6.5, 8.3, 45.0),
        (6.5, 9.0, 45.0),
        (5.2, 9.5, 45.0),
        (5.2, 9.5, 30.0),
    ];
    for (v1, v2, a) in cases {
        for k in 0..24 {
            let phi = 15.0 * k as f64 + 2.0;
            for alpha in [a, -a] {
                let phi2 = phi + alpha;
                let hint = Some(Flow1 {
                    phi1_rad: phi.to_radians(),
                    v1_mps: Some(v1),
                });
                let rs = readings(&fm, &[(phi, v1), (phi2, v2)]);
                let e = f1.estimate(&rs, hint).unwrap();
                let ok =
                    diff_deg(e.phi2_deg.unwrap(), phi2).abs() < 1e-3 && (e.v2_mps.unwrap() - v2).abs() < 1e-3;
                if !ok {
                    missed.push((v1, v2, phi, alpha, e.phi2_deg, e.v2_mps));
                }
            }
        }
    }
    assert!(missed.is_empty(), "{} missed: {missed:?}", missed.len());
}

/// The simulator's hardest fit1 cell: 6.5 + 8.3 m/s at 45 deg, every
/// whisker near or past the response's peak; with and without the z
/// readings, on the same frames.
#[test]
fn fit1_noisy_cell_past_the_peak() {
    use crate::core::pipeline::{Frame, Front};
    use crate::sim::Flow;
    let (mut sim, cal, model) = simulated_2x2(23);
    let (mut fit1, mut fit1_xy) = with_and_without_z(FitKind::One, model);
    let mut frame = Frame::new(4);
    let (mut errs, mut errs_xy) = (vec![], vec![]);
    for alpha in [45.0, -45.0] {
        let flows = [Flow::deg(0.0, 6.5), Flow::deg(alpha, 8.3)];
        let hint = Some(Flow1 {
            phi1_rad: 0.0,
            v1_mps: Some(6.5),
        });
        for _ in 0..8 {
            sim.settle(&flows);
            let mut front = Front::new(cal.clone(), 5);
            for step in 0..44 {
                sim.step_into(&flows, &mut frame);
                let Some(rs) = front.push(&frame) else { continue };
                if step % 4 == 0 {
                    assert!(rs.iter().all(|r| r.z.is_some()));
                    let e = fit1.estimate(rs, hint).unwrap();
                    errs.push(diff_deg(e.phi2_deg.unwrap(), alpha));
                    let e = fit1_xy.estimate(rs, hint).unwrap();
                    errs_xy.push(diff_deg(e.phi2_deg.unwrap(), alpha));
                }
            }
        }
    }
    let score = |errs: &[f64]| {
        let rmse = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        let wrong = errs.iter().filter(|e| e.abs() > 20.0).count() as f64 / errs.len() as f64;
        (rmse, wrong)
    };
    let ((rmse, wrong), (rmse_xy, wrong_xy)) = (score(&errs), score(&errs_xy));
    eprintln!(
        "fit1 at 45 deg, 6.5 + 8.3 m/s: phi2 RMSE {rmse:.1} deg, {wrong:.3} off by > 20 deg; \
         without z {rmse_xy:.1} deg, {wrong_xy:.3}"
    );
    // Without z: before SPEED_LADDER RMSE 37 deg, 19 % off by > 20 deg;
    // with it 20 deg and 4 %. With z (measured): 18.6 deg and 3.1 %.
    assert!(wrong_xy < 0.1, "{wrong_xy}");
    assert!(rmse_xy < 28.0, "{rmse_xy}");
    assert!(rmse < 0.95 * rmse_xy && wrong <= wrong_xy, "{rmse} {wrong}");
}

/// One flow of 13-14 m/s, past the response's peak (11 m/s), where the
/// in-plane reading of 14 m/s is that of a flow under half as fast: the
/// z readings keep fit0 on the right branch.
#[test]
fn fit0_past_the_peak_with_z() {
    use crate::core::pipeline::{Frame, Front};
    use crate::sim::Flow;
    let (mut sim, cal, model) = simulated_2x2(29);
    let (mut with_z, mut xy) = with_and_without_z(FitKind::Zero, model);
    let mut frame = Frame::new(4);
    let mut errs: [Vec<(f64, f64)>; 2] = [vec![], vec![]];
    for (heading, speed) in [(180.0, 13.0), (180.0, 14.0), (30.0, 14.0)] {
        let flows = [Flow::deg(heading, speed)];
        for _ in 0..4 {
            sim.settle(&flows);
            let mut front = Front::new(cal.clone(), 5);
            for _ in 0..60 {
                sim.step_into(&flows, &mut frame);
                let Some(rs) = front.push(&frame) else { continue };
                for (k, f) in [&mut with_z, &mut xy].into_iter().enumerate() {
                    let e = f.estimate(rs, None).unwrap();
                    errs[k].push((diff_deg(e.phi1_deg.unwrap(), heading), e.v1_mps.unwrap() - speed));
                }
            }
        }
    }
    // Headings more than 90 deg off (the reading reversed, near the
    // response's zero at 14.6 m/s) counted apart.
    let score = |e: &[(f64, f64)]| {
        let ok: Vec<_> = e.iter().filter(|x| x.0.abs() <= 90.0).collect();
        let rms = |f: fn(&(f64, f64)) -> f64| {
            (ok.iter().map(|x| f(x).powi(2)).sum::<f64>() / ok.len() as f64).sqrt()
        };
        (rms(|x| x.0), rms(|x| x.1), 1.0 - ok.len() as f64 / e.len() as f64)
    };
    let [(hz, vz, fz), (hx, vx, fx)] = [0, 1].map(|k| score(&errs[k]));
    eprintln!(
        "fit0 at 13-14 m/s: heading RMSE {hz:.1} deg, speed {vz:.2} m/s, {fz:.3} reversed; \
         without z {hx:.1} deg, {vx:.2} m/s, {fx:.3} reversed"
    );
    assert!(vz < 2.0 && vz < 0.5 * vx, "{vz} {vx}");
    assert!(hz < 10.0 && hz < hx, "{hz} {hx}");
    assert!(fz < 0.15 && fz <= fx, "{fz} {fx}");
}

#[test]
fn errors() {
    let am = default_model();
    let mut f1 = Fit::new(FitKind::One, am.clone());
    let rs: Vec<Reading> = (0..4)
        .map(|index| Reading::xy(index, Vector2::new(1.0, 0.0)))
        .collect();
    assert_eq!(f1.estimate(&rs, None), Err(EstimateError::NeedsPhi1));
    let mut f2 = Fit::new(FitKind::Two, am);
    assert_eq!(f2.estimate(&rs[..2], None), Err(EstimateError::TooFewWhiskers(2)));
    let zero: Vec<Reading> = rs
        .iter()
        .map(|r| Reading {
            b: Vector2::zeros(),
            ..*r
        })
        .collect();
    assert_eq!(f2.estimate(&zero, None), Err(EstimateError::NoSignal));
}
/// Noisy simulator cells through the calibrated pipeline: fit1 near the
/// truth, and its 95 % interval covering it about 95 % of the time.
#[test]
fn noisy_simulator_cells_and_coverage() {
    let (mut n, mut hit, mut se) = (0usize, 0usize, 0.0);
    let mut fit1: Option<Fit> = None;
    let cells = [
        (0.0, 90.0, 5.2, 7.3),
        (15.0, -135.0, 6.5, 8.3),
        (0.0, 135.0, 5.2, 8.3),
    ];
    on_sim_cells(21, &cells, |model, (phi1, alpha, v1, _), rs| {
        let fit1 = fit1.get_or_insert_with(|| Fit::new(FitKind::One, model.clone()));
        let hint = Some(Flow1 {
            phi1_rad: f64::to_radians(phi1),
            v1_mps: Some(v1),
        });
        let e = fit1.estimate(rs, hint).unwrap();
        let err = diff_deg(e.phi2_deg.unwrap(), phi1 + alpha);
        n += 1;
        se += err * err;
        if err.abs() < 1.96 * e.uncertainty.unwrap().sigma_phi2_deg() {
            hit += 1;
        }
    });
    let rmse = (se / n as f64).sqrt();
    let cover = hit as f64 / n as f64;
    eprintln!("fit1 on noisy cells: phi2 RMSE {rmse:.2} deg, coverage {cover:.3} over {n}");
    assert!(rmse < 6.0, "{rmse}");
    assert!((0.88..=1.0).contains(&cover), "{cover}");
}

/// fit2's covariance spans what the readings cannot tell: two flows of
/// nearly one speed may be either label, and its sigma says so; with
/// the speeds well apart it does not.
#[test]
fn fit2_covariance_spans_the_labels_it_cannot_tell() {
    let am = default_model();
    let mut f2 = Fit::new(FitKind::Two, am);
    let fm = f2.forward().clone();
    let close = f2
        .estimate(&readings(&fm, &[(0.0, 6.5), (90.0, 6.55)]), None)
        .unwrap();
    let apart = f2
        .estimate(&readings(&fm, &[(0.0, 5.2), (90.0, 8.3)]), None)
        .unwrap();
    for e in [&close, &apart] {
        assert_eq!(e.uncertainty.unwrap().flows, 2, "{e:?}");
    }
    // The estimates themselves are exact, labels by speed.
    assert!(diff_deg(close.phi1_deg.unwrap(), 0.0).abs() < 1e-3, "{close:?}");
    assert!(diff_deg(apart.phi2_deg.unwrap(), 90.0).abs() < 1e-3, "{apart:?}");
    let (uc, ua) = (close.uncertainty.unwrap(), apart.uncertainty.unwrap());
    // Close: nearly even odds of either label, 90 deg apart.
    assert!(uc.sigma_phi1_deg() > 45.0 && uc.sigma_phi2_deg() > 45.0, "{uc:?}");
    assert!(uc.sigma_phi1_deg() < 90.0, "{uc:?}");
    // Apart: the Jacobian's sigma and the floor.
    assert!(ua.sigma_phi1_deg() < 6.0 && ua.sigma_phi2_deg() < 6.0, "{ua:?}");
    assert!(ua.sigma_phi1_deg() >= 3.0, "{ua:?}");
}

/// Noisy simulator cells: fit2's 95 % intervals, with the other minima
/// and the labels in them, cover the truth about 95 % of the time
/// (the Jacobian's alone covered 70-80 %: docs/science.md).
#[test]
fn fit2_coverage_on_noisy_cells() {
    let (mut n, mut hit, mut finite) = (0usize, [0usize; 2], 0usize);
    let mut fit2: Option<Fit> = None;
    let cells = [
        (0.0, 90.0, 5.2, 7.3),
        (15.0, -135.0, 6.5, 8.3),
        (15.0, 90.0, 5.2, 8.3),
        (0.0, 135.0, 6.5, 7.3),
    ];
    on_sim_cells(23, &cells, |model, (phi1, alpha, _, _), rs| {
        let fit2 = fit2.get_or_insert_with(|| Fit::new(FitKind::Two, model.clone()));
        let e = fit2.estimate(rs, None).unwrap();
        let u = e.uncertainty.unwrap();
        let Some(p2) = e.phi2_deg.filter(|_| u.flows == 2) else {
            return;
        };
        n += 1;
        let errs = [diff_deg(e.phi1_deg.unwrap(), phi1), diff_deg(p2, phi1 + alpha)];
        let sig = [u.sigma_phi1_deg(), u.sigma_phi2_deg()];
        finite += usize::from(sig.iter().all(|s| s.is_finite()));
        for k in 0..2 {
            hit[k] += usize::from(sig[k].is_finite() && errs[k].abs() < 1.96 * sig[k]);
        }
    });
    assert_eq!(finite, n, "every sigma finite");
    let cover = hit.map(|h| h as f64 / n as f64);
    eprintln!(
        "fit2 on noisy cells: coverage phi1 {:.3} phi2 {:.3} over {n}",
        cover[0], cover[1]
    );
    assert!(n > 400, "{n}");
    // About 95 %: neither the Jacobian's alone nor a covariance so wide
    // it says nothing.
    for c in cover {
        assert!((0.88..=0.98).contains(&c), "{cover:?}");
    }
}

/// Two flows about opposite each other can cancel: much faster flows,
/// nearly opposite, add up to the same small local velocities. fit2
/// keeps every flow of a two-flow fit within `max_flow_mps` (default:
/// the response's zero speed, the array's range), so that family cannot
/// run off; with the bound lifted (1000 m/s) it does, on the same
/// frames. One-flow estimates are left out (unbounded by design).
#[test]
fn fit2_speeds_stay_within_the_arrays_range() {
    let cells = [(0.0, 135.0, 5.2, 7.3), (0.0, -135.0, 5.2, 8.3)];
    // (sum of squared errors, count, fastest) for each fit.
    let mut acc = [(0.0, 0usize, 0f64); 2];
    let mut fits: Option<[Fit; 2]> = None;
    on_sim_cells(31, &cells, |model, (_, _, v1, v2), rs| {
        let fits = fits.get_or_insert_with(|| {
            let mut lifted = model.clone();
            lifted.fit.max_flow_mps = 1000.0;
            [
                Fit::new(FitKind::Two, model.clone()),
                Fit::new(FitKind::Two, lifted),
            ]
        });
        for (fit, acc) in fits.iter_mut().zip(acc.iter_mut()) {
            let e = fit.estimate(rs, None).unwrap();
            let (Some(a), Some(b)) = (e.v1_mps, e.v2_mps) else {
                continue;
            };
            if e.uncertainty.is_none_or(|u| u.flows != 2) {
                continue;
            }
            acc.2 = acc.2.max(a).max(b);
            acc.0 += (a - v1).powi(2) + (b - v2).powi(2);
            acc.1 += 2;
        }
    });
    let zero = Fit::new(FitKind::Two, default_model()).forward().zero_speed();
    let rmse = acc.map(|(sq, n, _)| (sq / n as f64).sqrt());
    eprintln!(
        "fit2 at alpha +-135: speed RMSE {:.2} m/s over {}, fastest {:.2} (zero {zero:.2}); \
         bound lifted: {:.2} m/s over {}, fastest {:.2}",
        rmse[0], acc[0].1, acc[0].2, rmse[1], acc[1].1, acc[1].2
    );
    assert!(acc.iter().all(|a| a.1 > 300), "{acc:?}");
    assert!(acc[0].2 <= zero + 1e-9, "{} > {zero}", acc[0].2);
    assert!(rmse[0] < 2.5, "{rmse:?}");
    // The family is there on these frames: without the bound fit2
    // finds it.
    assert!(acc[1].2 > 2.0 * zero && rmse[1] > 2.0 * rmse[0], "{acc:?}");
}

/// `max_flow_mps` is checked, and a positive one is the bound.
#[test]
fn fit2_speed_bound_is_configurable() {
    let bad = FitOptions {
        max_flow_mps: -1.0,
        ..FitOptions::default()
    };
    assert!(bad.validate().unwrap_err().contains("max_flow_mps"));
    let mut am = default_model();
    am.fit.max_flow_mps = 6.0;
    let mut fit2 = Fit::new(FitKind::Two, am);
    let fm = fit2.forward().clone();
    // Flows of 5 and 8 m/s: the 8 cannot be fitted past 6.
    let rs = readings(&fm, &[(0.0, 5.0), (90.0, 8.0)]);
    let e = fit2.estimate(&rs, None).unwrap();
    assert_eq!(e.uncertainty.map(|u| u.flows), Some(2), "{e:?}");
    assert!(e.v1_mps.unwrap() <= 6.0 + 1e-9, "{e:?}");
    let v2 = e.v2_mps.unwrap();
    assert!(v2 > 5.9 && v2 <= 6.0 + 1e-9, "near the bound: {e:?}");
    assert_eq!(fit2.two_flow_bound(), 6.0);
    // Lifted, the same readings give their 8 m/s back.
    let mut open = default_model();
    open.fit.max_flow_mps = 1000.0;
    let e = Fit::new(FitKind::Two, open).estimate(&rs, None).unwrap();
    assert!((e.v2_mps.unwrap() - 8.0).abs() < 0.05, "{e:?}");
    let tiny = FitOptions {
        max_flow_mps: 0.5,
        ..FitOptions::default()
    };
    assert!(tiny.validate().is_err());
}

/// The model selection on noisy single flows: mostly one flow.
#[test]
fn selection_keeps_single_flows_whole() {
    use crate::core::pipeline::{Frame, Front};
    use crate::sim::Flow;
    let (mut sim, cal, model) = simulated_2x2(22);
    let mut fit2 = Fit::new(FitKind::Two, model);
    let (mut ones, mut twos) = ((0usize, 0usize), (0usize, 0usize));
    let mut frame = Frame::new(4);
    for k in 0..12 {
        let phi = 30.0 * k as f64;
        for flows in [
            vec![Flow::deg(phi, 6.0)],
            vec![Flow::deg(phi, 5.2), Flow::deg(phi + 100.0, 7.3)],
        ] {
            sim.settle(&flows);
            let mut front = Front::new(cal.clone(), 5);
            for step in 0..30 {
                sim.step_into(&flows, &mut frame);
                let Some(rs) = front.push(&frame) else { continue };
                if step % 5 != 0 {
                    continue;
                }
                let two = fit2.estimate(rs, None).unwrap().uncertainty.unwrap().flows == 2;
                let c = if flows.len() == 1 { &mut ones } else { &mut twos };
                c.0 += two as usize;
                c.1 += 1;
            }
        }
    }
    let (split, seen) = (ones.0 as f64 / ones.1 as f64, twos.0 as f64 / twos.1 as f64);
    eprintln!("one flow called two: {split:.2}; two flows called two: {seen:.2}");
    assert!(split < 0.3, "{split}");
    assert!(seen > 0.7, "{seen}");
}

/// Where fit2's error comes from on noisy two-flow frames at alpha >=
/// 90 deg (window 5, the simulator through the calibrated pipeline):
/// one flow selected; two flows near the truth under the stated labels
/// (both headings within 20 deg); the same with the labels swapped; a
/// wrong minimum the search should have beaten (its cost above that of
/// LM started at the truth: a search failure); or a wrong minimum that
/// fits the readings better than the truth's own basin (ambiguity: no
/// search can fix it). The search must almost never fail.
#[test]
fn fit2_errors_are_ambiguity_not_search_failures() {
    use crate::core::pipeline::{Frame, Front};
    use crate::sim::Flow;
    let (mut sim, cal, model) = simulated_2x2(23);
    let mut fit2 = Fit::new(FitKind::Two, model);
    let mut frame = Frame::new(4);
    // one, right, swapped, search failure, ambiguity
    let mut count = [0usize; 5];
    for phi1 in [0.0, 15.0] {
        for alpha in [90.0, -90.0, 135.0, -135.0] {
            for (v1, v2) in [(5.2, 7.3), (5.2, 8.3), (6.5, 7.3), (6.5, 8.3)] {
                let phi2: f64 = phi1 + alpha;
                let flows = [Flow::deg(phi1, v1), Flow::deg(phi2, v2)];
                let truth = Vector4::new(f64::to_radians(phi1), v1, phi2.to_radians(), v2);
                for _ in 0..2 {
                    sim.settle(&flows);
                    let mut front = Front::new(cal.clone(), 5);
                    for step in 0..44 {
                        sim.step_into(&flows, &mut frame);
                        let Some(rs) = front.push(&frame) else { continue };
                        if step % 2 != 0 {
                            continue;
                        }
                        let rs = rs.to_vec();
                        let e = fit2.estimate(&rs, None).unwrap();
                        if e.uncertainty.unwrap().flows == 1 {
                            count[0] += 1;
                            continue;
                        }
                        let (e1, e2) = (e.phi1_deg.unwrap(), e.phi2_deg.unwrap());
                        let near = |a: f64, b: f64| diff_deg(a, b).abs() < 20.0;
                        if near(e1, phi1) && near(e2, phi2) {
                            count[1] += 1;
                            continue;
                        }
                        if near(e2, phi1) && near(e1, phi2) {
                            count[2] += 1;
                            continue;
                        }
                        // The blind search's two-flow solution against
                        // LM from the truth, at the same weights.
                        fit2.prepare(&rs);
                        let found = fit2.solve_two();
                        let from_truth = fit2.refine(truth, 2);
                        let failed = found.nll > from_truth.nll + 1e-6 * from_truth.nll.abs();
                        count[if failed { 3 } else { 4 }] += 1;
                    }
                }
            }
        }
    }
    let n: usize = count.iter().sum();
    let share = count.map(|c| c as f64 / n as f64);
    eprintln!(
        "fit2 at alpha >= 90 over {n}: one flow {:.3}, right {:.3}, swapped {:.3}, search failure {:.3}, ambiguity {:.3}",
        share[0], share[1], share[2], share[3], share[4]
    );
    assert!(share[3] < 0.02, "search failures {}", share[3]);
    assert!(share[1] > 0.4, "right {}", share[1]);
}

/// `average`: fit2 fits the per-whisker mean of its last `average`
/// inputs; the history restarts on `reset` and when the whiskers change.
#[test]
fn average_fits_the_mean_of_the_last_inputs() {
    let am = default_model();
    let mut opts = am.fit;
    opts.average = 3;
    assert!(opts.validate().is_ok());
    assert!(FitOptions { average: 0, ..opts }.validate().is_err());
    let fm = Fit::new(FitKind::Two, am.clone()).forward().clone();
    let mut avg = Fit::with_forward(FitKind::Two, fm.clone(), opts);
    let mut plain = Fit::with_forward(FitKind::Two, fm.clone(), am.fit);
    let sets: Vec<Vec<Reading>> = [(10.0, 110.0), (30.0, 150.0), (-20.0, 60.0), (40.0, 200.0)]
        .iter()
        .map(|&(p1, p2)| readings(&fm, &[(p1, 4.0), (p2, 6.0)]))
        .collect();
    let mean = |s: &[Vec<Reading>]| -> Vec<Reading> {
        (0..s[0].len())
            .map(|i| {
                let b = s.iter().map(|r| r[i].b).sum::<Vector2<f64>>() / s.len() as f64;
                Reading::xy(s[0][i].index, b)
            })
            .collect()
    };
    let close = |x: Option<f64>, y: Option<f64>| match (x, y) {
        (Some(x), Some(y)) => (x - y).abs() < 1e-9,
        (None, None) => true,
        _ => false,
    };
    let same = |a: &Estimate, b: &Estimate| {
        close(a.phi1_deg, b.phi1_deg)
            && close(a.phi2_deg, b.phi2_deg)
            && close(a.v1_mps, b.v1_mps)
            && close(a.v2_mps, b.v2_mps)
    };
    // The first input alone, then the mean of two, then of three, then
    // of the last three.
    for k in 0..4 {
        let e = avg.estimate(&sets[k], None).unwrap();
        let lo = k.saturating_sub(2);
        let want = plain.estimate(&mean(&sets[lo..=k]), None).unwrap();
        assert!(same(&e, &want), "{k}: {e:?} {want:?}");
    }
    // A reset forgets: the next estimate is its input's own.
    avg.reset();
    let e = avg.estimate(&sets[1], None).unwrap();
    assert!(same(&e, &plain.estimate(&sets[1], None).unwrap()));
    // A different set of whiskers restarts the history.
    let three: Vec<Reading> = sets[2][..3].to_vec();
    let e = avg.estimate(&three, None).unwrap();
    assert!(same(&e, &plain.estimate(&three, None).unwrap()));
    // fit0 and fit1 ignore it.
    let mut f0 = Fit::with_forward(FitKind::Zero, fm.clone(), opts);
    let mut p0 = Fit::with_forward(FitKind::Zero, fm, am.fit);
    for s in &sets {
        assert!(same(
            &f0.estimate(s, None).unwrap(),
            &p0.estimate(s, None).unwrap()
        ));
    }
}
