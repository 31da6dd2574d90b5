//! The refinement on readings made by the solver's own forward model
//! (the physics-level run, with the simulated array: `demo --refine` and
//! tests/refine.rs).

use super::*;
use crate::core::flight_cal::tests::{flight, model, truth, LEGS};
use crate::core::flight_cal::Sample;
use crate::core::turntable::Turntable;

/// A small deterministic noise, mT.
fn noisy(s: &mut [Sample], mt: f64) {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for x in s.iter_mut() {
        for r in x.raw.iter_mut().flatten() {
            r[0] += mt * 3.46 * next();
            r[1] += mt * 3.46 * next();
        }
    }
}

/// The true whiskers with their gains and axes as a nominal start: the
/// mean gain, unit axes, the true offsets (a ground zero).
fn nominal(t: &[WhiskerFit]) -> Vec<WhiskerFit> {
    let g = t.iter().map(|f| response_size(&f.response)).sum::<f64>() / t.len() as f64;
    t.iter()
        .map(|f| WhiskerFit {
            response: Matrix2::identity() * g,
            speed_scale: 1.0,
            ..*f
        })
        .collect()
}

fn run(r: &mut Refiner, samples: &[Sample], wind: Vector2<f64>) -> usize {
    let mut ok = 0;
    for s in samples {
        r.seed_wind(wind + Vector2::new(0.8, -0.6));
        if r.observe(s.time_us, &s.raw, Some((&s.r_an, &s.v_ned))).is_ok() {
            ok += 1;
        }
    }
    ok
}

#[test]
fn the_filter_finds_the_true_calibration_and_the_wind() {
    let t = truth();
    let wind = Vector2::new(-1.0, 5.0);
    let mut s = flight(&t, wind, &LEGS, true);
    noisy(&mut s, 0.05);
    let mut r = Refiner::new(
        model(),
        &nominal(&t),
        RefineOptions {
            max_change_per_min: 10.0,
            // The truth's speed scales differ; the noise here is white.
            speed_scale: true,
            correlated_stretches: 1.0,
            ..RefineOptions::default()
        },
    );
    let ok = run(&mut r, &s, wind);
    assert!(
        ok > s.len() / 2,
        "{ok} of {} learnt from: {:?}",
        s.len(),
        r.stats()
    );
    let (w, sigma) = r.wind().unwrap();
    assert!((w - wind).norm() < 0.1, "wind {w:?} +-{sigma}");
    for (j, (st, want)) in r.state().iter().zip(&t).enumerate() {
        let rel = (st.fit.response - want.response).norm() / want.response.norm();
        assert!(rel < 0.02, "whisker {j}: response off by {rel:.4}");
        assert!(st.response_sigma_rel < 0.03, "whisker {j}: {st:?}");
        let applied = (r.applied()[j].response - want.response).norm() / want.response.norm();
        assert!(
            applied < 0.03,
            "whisker {j}: applied response off by {applied:.4}"
        );
    }
}

#[test]
fn the_calibration_in_use_moves_no_faster_than_the_limit() {
    let t = truth();
    let wind = Vector2::new(-1.0, 5.0);
    let s = flight(&t, wind, &LEGS, true);
    let start = nominal(&t);
    let opts = RefineOptions::default();
    let mut r = Refiner::new(model(), &start, opts);
    let n = s.len() * 2 / 3;
    run(&mut r, &s[..n], wind);
    let minutes = (s[n - 1].time_us - s[0].time_us) as f64 / 60e6;
    let mut moved_any = false;
    for (j, (a, b)) in r.applied().iter().zip(&start).enumerate() {
        let size = response_size(&b.response);
        let most = (a.response - b.response)
            .iter()
            .map(|e| e.abs())
            .fold(0.0, f64::max);
        assert!(
            most <= opts.max_change_per_min * minutes * size + 1e-9,
            "whisker {j}: moved {most:.3} mT in {minutes:.2} min"
        );
        moved_any |= most > 0.0;
    }
    assert!(moved_any, "nothing applied: {:?}", r.stats());
}

#[test]
fn it_pauses_without_telemetry_a_whisker_or_a_wind() {
    let t = truth();
    let s = flight(&t, Vector2::new(0.0, 5.0), &LEGS, false);
    let mut r = Refiner::new(model(), &nominal(&t), RefineOptions::default());
    let x = &s[10];
    assert_eq!(
        r.observe(x.time_us, &x.raw, Some((&x.r_an, &x.v_ned))),
        Err(Pause::NoWind)
    );
    r.seed_wind(Vector2::new(0.0, 5.0));
    assert_eq!(r.observe(x.time_us, &x.raw, None), Err(Pause::Stale));
    let mut out = x.raw.clone();
    out[2] = None;
    assert_eq!(
        r.observe(x.time_us, &out, Some((&x.r_an, &x.v_ned))),
        Err(Pause::WhiskerOut)
    );
    // Flying with the wind at its speed: no airflow to learn from.
    let still = Vector3::new(0.0, 5.0, 0.0);
    assert_eq!(
        r.observe(x.time_us, &x.raw, Some((&x.r_an, &still))),
        Err(Pause::OutOfRange)
    );
    assert_eq!(r.stats().paused, [1, 1, 1, 1, 0, 0]);
    assert_eq!(r.stats().updates, 0);
    assert_eq!(r.applied(), &nominal(&t)[..]);
}

#[test]
fn the_file_keeps_the_templates_bz_and_turntable() {
    let t = truth();
    let g = crate::core::geometry::Geometry::default_2x2();
    let mut template = Calibration::identity(&g, 5.5);
    template.whiskers[1].z = Some(crate::core::calibration::ZCal {
        offset_mt: 30.0,
        gain_mt: -1.5,
    });
    let coeffs = vec![0.01, 0.0, 0.0, 0.0, 0.0, 0.02, -0.01, 0.0, 0.03];
    template.turntable = Some(Turntable {
        whiskers: vec![None, Some(coeffs.clone()), None, None],
    });
    let r = Refiner::new(model(), &t, RefineOptions::default());
    let file = r.file(&template);
    assert_eq!(file.whisker[1].turntable.as_ref(), Some(&coeffs));
    assert_eq!(file.whisker[0].turntable, None);
    let back = Calibration::from_file(&file, &g).unwrap();
    for (j, (w, want)) in back.whiskers.iter().zip(&t).enumerate() {
        let a = w.matrix.try_inverse().unwrap();
        assert!((a - want.response).norm() < 1e-9, "whisker {j}");
        assert!((w.offset - want.offset).norm() < 1e-9, "whisker {j}");
        assert!((w.speed_scale - want.speed_scale).abs() < 1e-12, "whisker {j}");
    }
    assert_eq!(back.whiskers[1].z, template.whiskers[1].z);
    assert_eq!(back.whiskers[0].z, None);
}

#[test]
fn the_loaded_heading_correction_is_in_the_prediction() {
    let mut t = truth();
    let h = [0.04, -0.03, 0.02, 0.05];
    for f in t.iter_mut() {
        f.heading = h;
    }
    let wind = Vector2::new(-1.0, 5.0);
    let s = flight(&t, wind, &LEGS, true);
    let start: Vec<WhiskerFit> = t
        .iter()
        .map(|f| WhiskerFit {
            heading: [0.0; 4],
            ..*f
        })
        .collect();
    let turntable = Turntable {
        whiskers: vec![Some(vec![0.0, 0.0, 0.0, 0.0, 0.0, h[0], h[1], h[2], h[3]]); 4],
    };
    let opts = RefineOptions {
        speed_scale: true,
        correlated_stretches: 1.0,
        ..RefineOptions::default()
    };
    // Started at the truth: with the correction it stays there; without
    // it the harmonics pull the matrices away.
    let mut with = Refiner::new(model(), &start, opts).with_turntable(Some(turntable));
    let mut without = Refiner::new(model(), &start, opts);
    run(&mut with, &s, wind);
    run(&mut without, &s, wind);
    let off = |r: &Refiner| {
        r.state()
            .iter()
            .zip(&t)
            .map(|(s, w)| (s.fit.response - w.response).norm() / w.response.norm())
            .fold(0.0, f64::max)
    };
    assert!(off(&with) < 2e-3, "with the correction: {}", off(&with));
    assert!(
        off(&without) > 5.0 * off(&with),
        "{} vs {}",
        off(&without),
        off(&with)
    );
}

#[test]
fn a_step_in_the_wind_starts_the_filters_wind_again() {
    let t = truth();
    let w1 = Vector2::new(0.0, 5.0);
    let w2 = Vector2::new(2.5, 3.0);
    let mut s = flight(&t, w1, &LEGS, true);
    let second = flight(&t, w2, &LEGS, true);
    let t_end = s.last().unwrap().time_us + 100_000;
    let split = s.len();
    s.extend(second.into_iter().map(|x| Sample {
        time_us: x.time_us + t_end,
        ..x
    }));
    let mut r = Refiner::new(model(), &t, RefineOptions::default());
    for (i, x) in s.iter().enumerate() {
        // The service's own wind follows the change.
        r.seed_wind(if i < split { w1 } else { w2 });
        let _ = r.observe(x.time_us, &x.raw, Some((&x.r_an, &x.v_ned)));
    }
    let (w, _) = r.wind().unwrap();
    assert!((w - w2).norm() < 0.2, "{w:?}: {:?}", r.stats());
    assert!(
        r.stats().paused[Pause::Gust as usize] >= LOCKED_OUT as u64,
        "{:?}",
        r.stats()
    );
}
