//! Two crossing flows with whiskers out (issue 17): fit1, fit2, Method 1
//! and Method 2 on the simulated 2x2 with 4, 3 and 2 whiskers reading.
//!
//! Flow 1 is the drone's motion (3-8 m/s, at six headings), flow 2 the wind
//! (2-5 m/s, 60-180 deg from it, either side). One simulated array,
//! calibrated the paper's way (`ArraySim::calibrate`), is run through each
//! cell; every frame goes to one front (calibration, window-5 average) per
//! set of whiskers out, a whisker out being a sample that is not there, as
//! a dead or stuck whisker reaches the estimators. Every set is run: no
//! whisker out, each of the four, each of the six pairs. fit1 and Method 1
//! are given flow 1's heading and speed, as telemetry gives them (and fit1
//! once more with the heading alone, as a `phi1.csv` without v1 gives it);
//! fit2 and Method 2 are blind, and of their two flows the one matching the
//! wind is scored (the assignment of the two to the true flows that fits
//! best). The truth is the cells' set points, as the fits' own coverage
//! tests score them.
//!
//! `cargo test --release --test whiskers_out -- --nocapture` prints the
//! table of docs/reliability.md ("Whiskers out") and a line per set of
//! whiskers out. The seed is printed; `FLOWSHADOW_WHISKERS_OUT_SEED=N` runs
//! another. It takes about 10 s in release and in debug.

use flowshadow::core::angle::{diff_deg, wrap_deg};
use flowshadow::core::calibration::Calibration;
use flowshadow::core::estimator::{self, Estimate, EstimateError, Estimator, Flow1, Method};
use flowshadow::core::pipeline::{Frame, Front};
use flowshadow::io::config::Config;
use flowshadow::sim::rng::Rng;
use flowshadow::sim::{ArraySim, Flow, SimParams};

const SEED_VAR: &str = "FLOWSHADOW_WHISKERS_OUT_SEED";
const DEFAULT_SEED: u64 = 17;

/// The estimators: (label, method, whether flow 1's speed is given with
/// its heading).
const METHODS: [(&str, Method, bool); 5] = [
    ("fit1", Method::Fit1, true),
    ("fit1, phi1 only", Method::Fit1, false),
    ("fit2", Method::Fit2, false),
    ("method1", Method::Method1, true),
    ("method2", Method::Method2, false),
];
const FIT1: usize = 0;
const FIT1_PHI1: usize = 1;
const FIT2: usize = 2;
const METHOD1: usize = 3;
const METHOD2: usize = 4;

/// Whiskers reading in each group of rows.
const GROUPS: [usize; 3] = [4, 3, 2];

/// One cell: flow 1 (motion) and flow 2 (wind), headings deg, speeds m/s.
#[derive(Debug, Clone, Copy)]
struct Cell {
    phi1: f64,
    v1: f64,
    phi2: f64,
    v2: f64,
}

/// Six headings of flow 1, each with the wind on either side in turn, at
/// speeds and angles drawn from `rng`.
fn cells(rng: &mut Rng, n: usize) -> Vec<Cell> {
    const HEADINGS: [f64; 6] = [0.0, 40.0, 95.0, 150.0, 215.0, 290.0];
    (0..n)
        .map(|k| {
            let phi1 = HEADINGS[k % HEADINGS.len()];
            let side = if (k / HEADINGS.len()) % 2 == 0 { 1.0 } else { -1.0 };
            let alpha = side * rng.range(60.0, 180.0);
            Cell {
                phi1,
                v1: rng.range(3.0, 8.0),
                phi2: wrap_deg(phi1 + alpha),
                v2: rng.range(2.0, 5.0),
            }
        })
        .collect()
}

/// Every set of whiskers out (0-based), with the whiskers left.
fn whiskers_out() -> Vec<(usize, Vec<usize>)> {
    let mut v = vec![(4, vec![])];
    v.extend((0..4).map(|i| (3, vec![i])));
    for a in 0..4 {
        v.extend((a + 1..4).map(|b| (2, vec![a, b])));
    }
    v
}

/// Flow 2 as one estimate gave it: errors against the truth and the
/// reported 1-sigma (`NaN` where the estimator gives none).
#[derive(Debug, Clone, Copy)]
struct Scored {
    head_err: f64,
    speed_err: f64,
    sigma_head: f64,
    sigma_speed: f64,
    cell: Cell,
    /// The frame's number: the same frame with other whiskers out has the
    /// same.
    id: usize,
}

/// What one estimator did with one set of whiskers out.
#[derive(Debug, Default, Clone)]
struct Tally {
    tried: usize,
    refused: usize,
    /// Returned one flow and no flow 2 (fit2's one-flow answer).
    one_flow: usize,
    scored: Vec<Scored>,
    errors: Vec<EstimateError>,
}

impl Tally {
    fn add(&mut self, other: &Tally) {
        self.tried += other.tried;
        self.refused += other.refused;
        self.one_flow += other.one_flow;
        self.scored.extend_from_slice(&other.scored);
        for e in &other.errors {
            if !self.errors.contains(e) {
                self.errors.push(*e);
            }
        }
    }

    fn returned(&self) -> f64 {
        1.0 - self.refused as f64 / self.tried as f64
    }

    fn of(&self, f: impl Fn(&Scored) -> f64) -> Vec<f64> {
        self.scored.iter().map(f).filter(|v| !v.is_nan()).collect()
    }

    fn head(&self, q: f64) -> f64 {
        quantile(&self.of(|s| s.head_err), q)
    }

    fn speed(&self) -> f64 {
        quantile(&self.of(|s| s.speed_err), 0.5)
    }

    fn sigma_head(&self) -> f64 {
        quantile(&self.of(|s| s.sigma_head), 0.5)
    }

    fn sigma_speed(&self) -> f64 {
        quantile(&self.of(|s| s.sigma_speed), 0.5)
    }

    /// The reported heading sigma against `all`'s (no whisker out) on the
    /// same frames: (median ratio, fraction of frames where it is larger).
    fn sigma_vs(&self, all: &Tally) -> (f64, f64) {
        let base: std::collections::HashMap<usize, f64> =
            all.scored.iter().map(|s| (s.id, s.sigma_head)).collect();
        let ratios: Vec<f64> = self
            .scored
            .iter()
            .filter_map(|s| Some(s.sigma_head / base.get(&s.id)?))
            .filter(|r| !r.is_nan())
            .collect();
        let grown = ratios.iter().filter(|&&r| r > 1.0).count() as f64 / ratios.len() as f64;
        (quantile(&ratios, 0.5), grown)
    }

    /// The figures, for an assertion's message.
    fn brief(&self) -> String {
        format!(
            "{} tried, {} refused ({:?}), {} one flow; heading error {:.1} / p90 {:.1} deg, \
             speed error {:.2} m/s; 1-sigma {:.1} deg / {:.2} m/s; within 2 / 3 sigma {:.3} / {:.3}, speed {:.3}",
            self.tried,
            self.refused,
            self.errors,
            self.one_flow,
            self.head(0.5),
            self.head(0.9),
            self.speed(),
            self.sigma_head(),
            self.sigma_speed(),
            self.head_within(2.0),
            self.head_within(3.0),
            self.speed_within(2.0),
        )
    }

    /// Fraction of the heading errors within `k` reported sigma.
    fn head_within(&self, k: f64) -> f64 {
        within(&self.of(|s| s.head_err / s.sigma_head), k)
    }

    /// Fraction of the speed errors within `k` reported sigma.
    fn speed_within(&self, k: f64) -> f64 {
        within(&self.of(|s| s.speed_err / s.sigma_speed), k)
    }
}

fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

fn within(z: &[f64], k: f64) -> f64 {
    if z.is_empty() {
        return f64::NAN;
    }
    z.iter().filter(|&&z| z <= k).count() as f64 / z.len() as f64
}

/// Flow 2 of an estimate scored against the cell; `None` for an estimate
/// without a flow 2. The blind methods' two flows are matched to the truth.
fn score(e: &Estimate, c: Cell, id: usize) -> Option<Scored> {
    let u = e.uncertainty;
    let p2 = e.phi2_deg.filter(|_| u.is_none_or(|u| u.flows == 2))?;
    let blind = matches!(e.method, Method::Fit2 | Method::Method2);
    let swapped = blind
        && e.phi1_deg.is_some_and(|p1| {
            let kept = diff_deg(p1, c.phi1).abs() + diff_deg(p2, c.phi2).abs();
            let swap = diff_deg(p2, c.phi1).abs() + diff_deg(p1, c.phi2).abs();
            swap < kept
        });
    let (phi, v, sh, sv) = match (swapped, u) {
        (true, u) => (
            e.phi1_deg.unwrap(),
            e.v1_mps,
            u.map(|u| u.sigma_phi1_deg()),
            u.map(|u| u.sigma_v1_mps()),
        ),
        (false, u) => (
            p2,
            e.v2_mps,
            u.map(|u| u.sigma_phi2_deg()),
            u.map(|u| u.sigma_v2_mps()),
        ),
    };
    Some(Scored {
        head_err: diff_deg(phi, c.phi2).abs(),
        speed_err: v.map_or(f64::NAN, |v| (v - c.v2).abs()),
        sigma_head: sh.unwrap_or(f64::NAN),
        sigma_speed: sv.unwrap_or(f64::NAN),
        cell: c,
        id,
    })
}

/// Run every estimator on every set of whiskers out over `n_cells` cells
/// of `frames` frames, estimating every `stride`-th frame once the window
/// is full: one tally per set of whiskers out per estimator.
fn measure(seed: u64, n_cells: usize, frames: usize, stride: usize) -> Vec<Vec<Tally>> {
    let config = Config::default_config();
    let mut sim = ArraySim::new(config.geometry.clone(), SimParams::default(), seed);
    let cal = Calibration::from_file(&sim.calibrate(500), &config.geometry).unwrap();
    let model = config.model(&cal);
    let opts = config.file.estimator.options();
    let window = config.file.signal.window;
    let outs = whiskers_out();
    let mut ests: Vec<Vec<Box<dyn Estimator>>> = outs
        .iter()
        .map(|_| {
            METHODS
                .iter()
                .map(|&(_, m, _)| estimator::build(m, model.clone(), opts))
                .collect()
        })
        .collect();
    let mut tally = vec![vec![Tally::default(); METHODS.len()]; outs.len()];
    let mut rng = Rng::new(seed).fork(17);
    let mut frame = Frame::new(config.geometry.len());
    let mut id = 0;
    for c in cells(&mut rng, n_cells) {
        let flows = [Flow::deg(c.phi1, c.v1), Flow::deg(c.phi2, c.v2)];
        sim.settle(&flows);
        let mut fronts: Vec<Front> = outs.iter().map(|_| Front::new(cal.clone(), window)).collect();
        for k in 0..frames {
            sim.step_into(&flows, &mut frame);
            let take = k >= 2 * window && k % stride == 0;
            id += usize::from(take);
            for (o, (_, out)) in outs.iter().enumerate() {
                let mut f = frame.clone();
                out.iter().for_each(|&w| f.samples[w] = None);
                let Some(rs) = fronts[o].push(&f) else { continue };
                if !take {
                    continue;
                }
                for (m, est) in ests[o].iter_mut().enumerate() {
                    let hint = Flow1 {
                        phi1_rad: c.phi1.to_radians(),
                        v1_mps: METHODS[m].2.then_some(c.v1),
                    };
                    let t = &mut tally[o][m];
                    t.tried += 1;
                    match est.estimate(rs, Some(hint)) {
                        Err(e) => {
                            t.refused += 1;
                            if !t.errors.contains(&e) {
                                t.errors.push(e);
                            }
                        }
                        Ok(e) => {
                            assert!(
                                out.iter().all(|&w| !e.used.contains(w)),
                                "{} used a whisker that is out: {e:?}",
                                METHODS[m].0
                            );
                            if let Some(u) = e.uncertainty {
                                // A variance is never negative or NaN
                                // (the sigmas would read it as 0: a
                                // confident answer); infinite says "cannot
                                // tell".
                                assert!(
                                    (0..4).all(|k| u.cov[(k, k)] >= 0.0),
                                    "{} with whiskers {:?} out: a negative variance, {e:?}",
                                    METHODS[m].0,
                                    out.iter().map(|w| w + 1).collect::<Vec<_>>()
                                );
                            }
                            match score(&e, c, id) {
                                Some(s) => t.scored.push(s),
                                None => t.one_flow += 1,
                            }
                        }
                    }
                }
            }
        }
    }
    tally
}

fn pct(x: f64) -> String {
    if x.is_nan() {
        "-".into()
    } else {
        format!("{:.0} %", 100.0 * x)
    }
}

fn num(x: f64, digits: usize, unit: &str) -> String {
    if x.is_nan() {
        "-".into()
    } else {
        format!("{x:.digits$} {unit}")
    }
}

#[test]
fn two_flows_with_whiskers_out() {
    let seed = std::env::var(SEED_VAR)
        .ok()
        .map(|s| s.parse::<u64>().expect("FLOWSHADOW_WHISKERS_OUT_SEED: a number"))
        .unwrap_or(DEFAULT_SEED);
    // 24 estimates a cell, each with the 11 sets of whiskers out: about
    // 10 s in release and in debug (the dev profile optimises).
    let (n_cells, frames, stride) = (96, 250, 10);
    eprintln!("whiskers_out: seed {seed} (set {SEED_VAR} for another), {n_cells} cells of {frames} frames");
    let t0 = std::time::Instant::now();
    let tally = measure(seed, n_cells, frames, stride);
    let outs = whiskers_out();
    let mut pooled = vec![vec![Tally::default(); METHODS.len()]; GROUPS.len()];
    for (o, (n, _)) in outs.iter().enumerate() {
        let g = GROUPS.iter().position(|x| x == n).unwrap();
        for m in 0..METHODS.len() {
            pooled[g][m].add(&tally[o][m]);
        }
    }
    // Pooled rows: the whiskers reading, then the estimator.
    let t = |m: usize, n: usize| &pooled[GROUPS.iter().position(|&x| x == n).unwrap()][m];

    println!(
        "| estimator | whiskers | returned | flow 2 heading error median / p90 | speed error median | \
         1-sigma reported, heading / speed (median) | sigma vs 4 whiskers, same frames (median ratio; larger in) | \
         heading error within 2 / 3 / 5 sigma | speed error within 2 / 3 sigma |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (m, (name, _, _)) in METHODS.iter().enumerate() {
        for n in GROUPS {
            let x = t(m, n);
            let mut returned = pct(x.returned());
            if x.one_flow > 0 {
                returned += &format!(" ({} one flow)", pct(x.one_flow as f64 / x.tried as f64));
            }
            if x.refused == x.tried {
                returned += &format!(" ({:?})", x.errors);
            }
            let has_sigma = !x.sigma_head().is_nan();
            let sigma = if has_sigma {
                format!(
                    "{} / {}",
                    num(x.sigma_head(), 1, "deg"),
                    num(x.sigma_speed(), 2, "m/s")
                )
            } else if x.scored.is_empty() {
                "-".into()
            } else {
                "none".into()
            };
            let (ratio, grown) = x.sigma_vs(t(m, 4));
            let vs = if n == 4 || !has_sigma {
                "-".into()
            } else {
                format!("{ratio:.2}; {}", pct(grown))
            };
            let head = if has_sigma {
                format!(
                    "{} / {} / {}",
                    pct(x.head_within(2.0)),
                    pct(x.head_within(3.0)),
                    pct(x.head_within(5.0))
                )
            } else {
                "-".into()
            };
            let speed = if has_sigma {
                format!("{} / {}", pct(x.speed_within(2.0)), pct(x.speed_within(3.0)))
            } else {
                "-".into()
            };
            println!(
                "| {name} | {n} | {returned} | {} / {} | {} | {sigma} | {vs} | {head} | {speed} |",
                num(x.head(0.5), 1, "deg"),
                num(x.head(0.9), 1, "deg"),
                num(x.speed(), 2, "m/s"),
            );
        }
    }
    println!();
    for (o, (_, out)) in outs.iter().enumerate() {
        let ids: Vec<usize> = out.iter().map(|w| w + 1).collect();
        for (m, (name, _, _)) in METHODS.iter().enumerate() {
            let x = &tally[o][m];
            println!(
                "whiskers {ids:?} out, {name}: {}/{} returned, {} one flow, flow 2 heading error {:.1} (p90 {:.1}) deg, \
                 speed error {:.2} m/s, 1-sigma {:.1} deg / {:.2} m/s, heading error within 2 / 3 sigma {} / {}",
                x.tried - x.refused,
                x.tried,
                x.one_flow,
                x.head(0.5),
                x.head(0.9),
                x.speed(),
                x.sigma_head(),
                x.sigma_speed(),
                pct(x.head_within(2.0)),
                pct(x.head_within(3.0)),
            );
        }
    }
    // The estimates furthest outside their own sigma.
    for m in [FIT1, FIT1_PHI1, FIT2] {
        for n in GROUPS {
            let mut s = t(m, n).scored.clone();
            s.sort_by(|a, b| (b.head_err / b.sigma_head).total_cmp(&(a.head_err / a.sigma_head)));
            if let Some(x) = s.first() {
                println!(
                    "{}, {n} whiskers, furthest out: error {:.1} deg at 1-sigma {:.1} deg ({:.1} sigma), {:?}",
                    METHODS[m].0,
                    x.head_err,
                    x.sigma_head,
                    x.head_err / x.sigma_head,
                    x.cell
                );
            }
        }
    }
    eprintln!("whiskers_out: measured in {:.1} s", t0.elapsed().as_secs_f64());

    // The bounds: what seeds 17, 1, 2 and 3 measured, with margin. fit1 with flow 1 known: every frame an estimate, as good
    // with two whiskers as with four, and the covariance says what it is
    // and grows with a whisker out.
    for n in GROUPS {
        let x = t(FIT1, n);
        let ctx = format!("fit1, {n} whiskers: {}", x.brief());
        assert_eq!(x.refused, 0, "{ctx}");
        assert!(x.head(0.5) < 6.0 && x.head(0.9) < 20.0, "{ctx}");
        assert!(x.speed() < 0.5, "{ctx}");
        assert!(x.head_within(2.0) > 0.75 && x.head_within(3.0) > 0.88, "{ctx}");
        assert!(x.speed_within(2.0) > 0.8, "{ctx}");
        if n < 4 {
            let (ratio, grown) = x.sigma_vs(t(FIT1, 4));
            assert!(
                ratio > 1.0 && grown > 0.6,
                "fit1, {n} whiskers: sigma ratio {ratio}, larger in {grown}"
            );
        }
    }
    // fit1 with flow 1's heading alone estimates every frame, less well.
    // Its covariance is too small even with four whiskers (the Jacobian's
    // alone, no other minima in it), so only loosely asserted; but it grows
    // with whiskers out: with two it once held only the floors (s^2 taken
    // as 0, the pinned phi1 counted as moved: 45 % within 3 sigma, the
    // sigma half that of four).
    for n in GROUPS {
        let x = t(FIT1_PHI1, n);
        let ctx = format!("fit1 phi1 only, {n} whiskers: {}", x.brief());
        assert_eq!(x.refused, 0, "{ctx}");
        assert!(x.head(0.5) < if n == 2 { 20.0 } else { 10.0 }, "{ctx}");
        assert!(x.head_within(3.0) > 0.65, "{ctx}");
    }
    let (ratio, _) = t(FIT1_PHI1, 2).sigma_vs(t(FIT1_PHI1, 4));
    assert!(
        ratio > 1.05,
        "fit1 phi1 only, sigma ratio with two whiskers out: {ratio}"
    );
    // fit2: three whiskers or none; with three its covariance, the other
    // minima in it, covers the wind and grows.
    for n in [4, 3] {
        let x = t(FIT2, n);
        let ctx = format!("fit2, {n} whiskers: {}", x.brief());
        assert_eq!(x.refused, 0, "{ctx}");
        assert!(x.one_flow as f64 / (x.tried as f64) < 0.3, "{ctx}");
        assert!(x.head(0.5) < if n == 4 { 10.0 } else { 15.0 }, "{ctx}");
        assert!(x.head_within(2.0) > 0.9 && x.head_within(3.0) > 0.93, "{ctx}");
    }
    let (ratio, _) = t(FIT2, 3).sigma_vs(t(FIT2, 4));
    assert!(ratio > 1.1, "fit2 sigma ratio with a whisker out: {ratio}");
    let x = t(FIT2, 2);
    assert_eq!(x.refused, x.tried, "fit2 with two whiskers: {}", x.brief());
    assert_eq!(x.errors, vec![EstimateError::TooFewWhiskers(2)]);
    // Methods 1 and 2 estimate with two whiskers, and never say how sure.
    for n in GROUPS {
        for (m, bound) in [(METHOD1, 16.0), (METHOD2, 60.0)] {
            let x = t(m, n);
            let ctx = format!("{}, {n} whiskers: {}", METHODS[m].0, x.brief());
            assert_eq!(x.refused, 0, "{ctx}");
            assert!(x.head(0.5) < bound, "{ctx}");
            assert!(x.sigma_head().is_nan(), "{ctx}");
        }
    }
}
