//! Criterion benchmarks: one estimate of each method, `estimate`
//! throughput on a generated 10-minute recording, and `track2` window by
//! window (seeded and blind, and cold), with its per-window p99 printed.
//!
//! `cargo bench --bench estimators`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use flowshadow::core::calibration::Calibration;
use flowshadow::core::estimator::{self, Estimator, Flow1, ForwardModel, Method, Reading};
use flowshadow::core::geometry::Geometry;
use flowshadow::io::config::Config;
use flowshadow::io::recording::{ArrayReader, ArrayWriter, EstimateWriter, Phi1Track};
use flowshadow::sim::synth::{Segment, Synth};
use std::hint::black_box;

fn one_estimate(c: &mut Criterion) {
    let config = Config::default_config();
    let cal = Calibration::identity(&config.geometry, 5.5);
    let model = config.model(&cal);
    let a = |v: f64| model.speed_law.magnitude(v);
    let resp = model
        .shadow
        .array_response(&model.geometry, &[(0.0, a(6.5)), (90f64.to_radians(), a(8.3))]);
    let readings: Vec<Reading> = resp
        .into_iter()
        .enumerate()
        .map(|(index, b)| Reading::xy(index, b))
        .collect();
    // The fits on what the physical forward model says the array reads.
    let forward = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
    // With the z reading the hardware gives (Bz), as the fits use it.
    let flows = [(0.0, 6.5), (90f64.to_radians(), 8.3)];
    let fit_readings: Vec<Reading> = forward
        .response(&flows)
        .into_iter()
        .zip(forward.velocities(&flows))
        .enumerate()
        .map(|(index, (b, v))| Reading {
            z: Some(forward.z_of(v.norm())),
            ..Reading::xy(index, b)
        })
        .collect();
    let flow1 = Some(Flow1 {
        phi1_rad: 0.0,
        v1_mps: Some(6.5),
    });
    let mut g = c.benchmark_group("estimate");
    for (name, method, f1) in [
        ("single", Method::Single, None),
        ("method1", Method::Method1, flow1),
        (
            "method1_no_v1",
            Method::Method1,
            Some(Flow1 {
                phi1_rad: 0.0,
                v1_mps: None,
            }),
        ),
        ("method2", Method::Method2, None),
        ("fit0", Method::Fit0, None),
        ("fit1", Method::Fit1, flow1),
        ("fit2", Method::Fit2, None),
    ] {
        let mut est = estimator::build(method, model.clone(), config.file.estimator.options());
        let rs = if name.starts_with("fit") {
            &fit_readings
        } else {
            &readings
        };
        g.bench_function(name, |b| b.iter(|| black_box(est.estimate(black_box(rs), f1))));
    }
    g.finish();
}

fn throughput(c: &mut Criterion) {
    let geometry = Geometry::default_2x2();
    let synth = Synth::new(geometry.clone(), 3, 100.0, 0.05);
    let mut segments = vec![];
    for k in 0..60 {
        let phi1 = (k * 37 % 360) as f64;
        segments.push(Segment {
            phi1_deg: phi1,
            v1_mps: 6.5,
            phi2_deg: Some(phi1 + 90.0),
            v2_mps: 8.3,
            seconds: 10.0,
        });
    }
    let mut w = ArrayWriter::new(Vec::new(), &geometry).unwrap();
    let rows = synth.generate(&segments, 3, |f| w.write(f).unwrap());
    let csv = w.into_inner();
    let frames = csv.iter().filter(|&&b| b == b'\n').count() as u64 - 1;
    let config = Config::default_config();
    let cal = Calibration::from_file(&synth.calibration(), &geometry).unwrap();
    let mut g = c.benchmark_group("throughput");
    g.sample_size(10);
    g.throughput(Throughput::Elements(frames));
    for (name, method) in [
        ("estimate_10min_auto_method1", Method::Auto),
        ("estimate_10min_method2", Method::Method2),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut reader = ArrayReader::new(&csv[..], "bench", &geometry, false).unwrap();
                let mut pipeline = config.pipeline(cal.clone(), method);
                let mut phi1 = Phi1Track::from_rows(rows.clone());
                let track = (method == Method::Auto).then_some(&mut phi1);
                let mut out = EstimateWriter::new(std::io::sink(), false).unwrap();
                let s =
                    flowshadow::io::offline::estimate(&mut reader, &mut pipeline, track, &mut out, &geometry)
                        .unwrap();
                assert_eq!(s.frames, frames);
                s
            })
        });
    }
    g.finish();
}

/// Windows of the forward model's readings, seeded flight: one wind
/// (100 deg, 7 m/s), flow 1 new every 100 windows, noise 0.03 per axis.
fn flight_windows(forward: &ForwardModel) -> Vec<Vec<Reading>> {
    let mut state = 11u64;
    let mut normal = move || {
        let mut u = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    };
    let motions = [
        (-20.0f64, 5.0),
        (200.0, 4.0),
        (-60.0, 6.5),
        (230.0, 3.5),
        (0.0, 7.5),
    ];
    let mut out = vec![];
    for &(p1, v1) in motions.iter().cycle().take(20) {
        let flows = [(p1.to_radians(), v1), (100f64.to_radians(), 7.0)];
        for _ in 0..100 {
            out.push(
                forward
                    .response(&flows)
                    .into_iter()
                    .enumerate()
                    .map(|(i, b)| Reading::xy(i, b + nalgebra::Vector2::new(normal(), normal()) * 0.03))
                    .collect(),
            );
        }
    }
    out
}

/// `track2`, one window: seeded (told the first 100 windows, then blind)
/// and cold. Also prints each case's per-window p99 over the sequence.
fn track2(c: &mut Criterion) {
    let config = Config::default_config();
    let cal = Calibration::identity(&config.geometry, 5.5);
    let model = config.model(&cal);
    let forward = ForwardModel::new(model.geometry.clone(), model.wake, model.speed_law);
    let windows = flight_windows(&forward);
    let told = Flow1 {
        phi1_rad: (-20f64).to_radians(),
        v1_mps: Some(5.0),
    };
    let mut g = c.benchmark_group("track2");
    for (name, seeded) in [("seeded_window", true), ("cold_window", false)] {
        // The p99 of single windows over the whole sequence.
        let mut est = estimator::Track2::new(model.clone());
        let mut times = vec![];
        for (k, rs) in windows.iter().enumerate() {
            let f1 = (seeded && k < 100).then_some(told);
            let t = std::time::Instant::now();
            black_box(est.estimate_at(k as u64 * 10_000, rs, f1).ok());
            times.push(t.elapsed().as_secs_f64() * 1e6);
        }
        times.sort_by(f64::total_cmp);
        let q = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
        eprintln!(
            "track2/{name}: per window over {} windows: median {:.0} us, p99 {:.0} us, max {:.0} us",
            times.len(),
            q(0.5),
            q(0.99),
            q(1.0)
        );
        // Criterion: windows after the loss (or all, cold), in turn.
        let mut est = estimator::Track2::new(model.clone());
        let mut k = 0usize;
        if seeded {
            for (i, rs) in windows.iter().take(100).enumerate() {
                let _ = est.estimate_at(i as u64 * 10_000, rs, Some(told));
            }
            k = 100;
        }
        g.bench_function(name, |b| {
            b.iter(|| {
                let rs = &windows[k % windows.len()];
                k += 1;
                black_box(est.estimate_at(k as u64 * 10_000, black_box(rs), None))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, one_estimate, throughput, track2);
criterion_main!(benches);
