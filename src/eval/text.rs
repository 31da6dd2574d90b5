//! The report as text (what `flowshadow eval` prints), each figure beside
//! the paper's.

use super::blind::{self, AFTER_S, LEG_S, TOLD_S};
use super::geometry::RESOLVED_DEG;
use super::occlusion::PAPER_SLOPE;
use super::{EvalReport, SAMPLES};

fn paper_cell(p: Option<[f64; 3]>, k: usize) -> String {
    p.map(|v| format!("{:5.1}", v[k]))
        .unwrap_or_else(|| "    -".into())
}

fn ratio(a: f64, b: f64) -> String {
    if b > 0.0 && a.is_finite() {
        format!("{:4.2}", a / b)
    } else {
        "   -".into()
    }
}

/// Table I cell by cell (`--per-cell`).
fn cells_text(r: &EvalReport) -> String {
    let mut s = String::from(
        "4a. Table I cell by cell (heading RMSE deg, v2 RMSE m/s; CRB 1 sigma; fit columns - with --paper-only)\n   \
         phi1  alpha   v1   v2 | M1 phi2 fit1 phi2  CRB fit1 v2 |  M2 phi1  M2 phi2 | fit2 phi1 fit2 phi2  CRB1  CRB2 fit2 v2\n",
    );
    let f = |v: f64, w: usize, p: usize| {
        if v.is_finite() {
            format!("{v:w$.p$}")
        } else {
            format!("{:>w$}", "-")
        }
    };
    for c in &r.cells {
        s += &format!(
            "   {:4.0} {:6.0} {:4.1} {:4.1} | {} {} {} {} | {} {} | {} {} {} {} {}\n",
            c.phi1_deg,
            c.alpha_deg,
            c.v1_mps,
            c.v2_mps,
            f(c.m1_phi2, 7, 1),
            f(c.fit1[0], 9, 1),
            f(c.crb[0], 4, 1),
            f(c.fit1[1], 7, 2),
            f(c.m2[0], 8, 1),
            f(c.m2[1], 8, 1),
            f(c.fit2[0], 9, 1),
            f(c.fit2[1], 9, 1),
            f(c.crb[1], 5, 1),
            f(c.crb[2], 5, 1),
            f(c.fit2[2], 7, 2),
        );
    }
    s + "\n"
}

/// Sections 5-8: the fits beside the paper's methods.
fn fit_text(r: &EvalReport) -> String {
    let mut s = String::new();
    let w = &r.wake;
    let p = &w.fitted;
    s += "5. Forward model, calibrated as a bench user would: compression from a speed sweep (one whisker\n   alone, 2-14 m/s), then the wake from the occlusion and spacing runs above\n   sweep (m/s: magnitude):";
    for q in &w.sweep {
        s += &format!(" {:.0}: {:.3}", q.speed_mps, q.magnitude);
    }
    s += &format!(
        "\n   compression {:.4}  deficit {:.3}  width {:.3} d  decay {:.3}  max_deficit {:.3}  (growth {:.2}, ref {:.0} mm assumed)\n   RMS residual of the ratios {:.4} over {} points\n",
        p.compression, p.deficit, p.width, p.decay, p.max_deficit, p.growth, p.ref_mm, w.rms, w.points
    );
    let u = &w.used;
    s += &format!(
        "   the fits below ran with: compression {:.4}  deficit {:.3}  width {:.3}  decay {:.3}  max_deficit {:.3}\n\n",
        u.compression, u.deficit, u.width, u.decay, u.max_deficit
    );
    if !r.turntable_rms_deg.is_empty() {
        s.truncate(s.len() - 1);
        s += "   turntable (the array in one 6.5 m/s flow, 72 headings, 5 s each; see src/turntable.rs):
   heading correction of each whisker, RMS over the circle (deg):";
        for d in &r.turntable_rms_deg {
            s += &format!(" {d:.2}");
        }
        s += "; the fits read through it

";
    }
    s += "6. Table I, the fits beside the paper's methods (same trials): heading RMSE deg, CRB = Cramer-Rao bound\n";
    s += "   fit1: phi1 and v1 known (as Method 1); fit2: blind (as Method 2), labels: flow 1 = the weaker flow\n";
    s += "   alpha  v1/v2 |   M1 phi2  fit1 phi2 ratio   CRB  fit/CRB |  M2 phi1  fit2 phi1 ratio   CRB  fit/CRB |  M2 phi2  fit2 phi2 ratio   CRB  fit/CRB | two-flow\n";
    for row in &r.table1 {
        let f = &row.fit;
        s += &format!(
            "   {:5.0}  {:5.1} | {:9.1} {:10.1} {} {:5.1}  {} | {:8.1} {:10.1} {} {:5.1}  {} | {:8.1} {:10.1} {} {:5.1}  {} | {:5.1} %\n",
            row.alpha_deg,
            row.ratio,
            row.m1_phi2,
            f.fit1_phi2,
            ratio(f.fit1_phi2, row.m1_phi2),
            f.crb1_phi2,
            ratio(f.fit1_phi2, f.crb1_phi2),
            row.m2_phi1,
            f.fit2_phi1,
            ratio(f.fit2_phi1, row.m2_phi1),
            f.crb2_phi1,
            ratio(f.fit2_phi1, f.crb2_phi1),
            row.m2_phi2,
            f.fit2_phi2,
            ratio(f.fit2_phi2, row.m2_phi2),
            f.crb2_phi2,
            ratio(f.fit2_phi2, f.crb2_phi2),
            100.0 * f.fit2_two,
        );
    }
    s += "   (ratio = fit / paper's method; fit/CRB = fit RMSE / CRB; two-flow = share of fit2 estimates that chose two flows)\n";
    if let Some(n) = r.fit2_average {
        s += &format!(
        "   opt-in, temporal, NOT comparable with the rows above: fit2 with [fit] average = {n} (the mean of its last {n}\n   window-5 inputs, the flows static within each trial, restarted at each trial)\n   alpha  v1/v2 | fit2avg phi1  fit2avg phi2  fit2avg v2 | two-flow\n"
    );
        for row in &r.table1 {
            let f = &row.fit;
            s += &format!(
                "   {:5.0}  {:5.1} | {:12.1} {:13.1} {:11.2} | {:5.1} %\n",
                row.alpha_deg,
                row.ratio,
                f.fit2a_phi1,
                f.fit2a_phi2,
                f.fit2a_v2,
                100.0 * f.fit2a_two
            );
        }
    }
    s += "\n";
    s += &blind_text(r);
    s += "7. Speeds, RMSE m/s (true v1 5.2 or 6.5, v2 7.3 or 8.3)\n";
    s += "   alpha  v1/v2 | fit1 v2   CRB | fit2 v1 fit2 v2\n";
    for row in &r.table1 {
        let f = &row.fit;
        s += &format!(
            "   {:5.0}  {:5.1} | {:7.2} {:5.2} | {:7.2} {:7.2}\n",
            row.alpha_deg, row.ratio, f.fit1_v2, f.crb1_v2, f.fit2_v1, f.fit2_v2
        );
    }
    s += "\n7a. The same trials scored against the flows as they blew: each estimate against the window mean of the\n    simulator's gusted speeds and wobbled headings (set-point scoring above; flow 1 is still given at its set point)\n";
    s += "   alpha  v1/v2 |  M1 phi2  fit1 phi2 ratio |  M2 phi1  M2 phi2 | fit1 v2\n";
    for row in &r.table1 {
        let b = &row.as_blown;
        s += &format!(
            "   {:5.0}  {:5.1} | {:8.1} {:10.1} {} | {:8.1} {:8.1} | {:7.2}\n",
            row.alpha_deg,
            row.ratio,
            b.m1_phi2,
            b.fit1_phi2,
            ratio(b.fit1_phi2, b.m1_phi2),
            b.m2_phi1,
            b.m2_phi2,
            b.fit1_v2
        );
    }
    s += "\n7b. What the set point leaves: the flows as they blew scored against the set point (the floor: an estimate of the flow\n    at that moment carries it as well as its own error), and Method 1 and fit1 told flow 1 as it blew instead of its set\n    point (as a flying drone's telemetry gives its own motion), scored against the set point like Table I\n";
    s += "   alpha  v1/v2 | floor phi2 floor v2 |  M1 phi2  fit1 phi2 ratio | fit1 v2\n";
    for row in &r.table1 {
        let t = &row.told;
        s += &format!(
            "   {:5.0}  {:5.1} | {:10.1} {:8.2} | {:8.1} {:10.1} {} | {:7.2}\n",
            row.alpha_deg,
            row.ratio,
            t.floor_phi2,
            t.floor_v2,
            t.m1_phi2,
            t.fit1_phi2,
            ratio(t.fit1_phi2, t.m1_phi2),
            t.fit1_v2
        );
    }
    let c = &r.coverage;
    s += &format!(
        "\n8. Coverage of the fits' 95 % intervals (|error| < 1.96 sigma), every Table I estimate ({} each)\n   fit1 phi2 {:.3}  v2 {:.3} | fit2 (two flows chosen) phi1 {:.3}  phi2 {:.3}  v1 {:.3}  v2 {:.3}\n\n",
        c.samples, c.fit1_phi2, c.fit1_v2, c.fit2_phi1, c.fit2_phi2, c.fit2_v1, c.fit2_v2
    );
    let k = &r.cost;
    s += &format!(
        "   cost per estimate inside eval: Method 1 {:.2} us, Method 2 {:.2} us, fit1 {:.1} us, fit2 {:.1} us, track2 {:.1} us\n\n",
        k.method1_us, k.method2_us, k.fit1_us, k.fit2_us, k.track2_us
    );
    if !r.geometry.is_empty() {
        s += &format!(
            "9. Geometry: the same flows on each array (phi1 0 and 15, +-alpha, v1/v2 5.2/8.3 and 6.5/7.3); heading RMSE deg\n   resolvable: fit2 RMSE of both headings < {RESOLVED_DEG} deg\n"
        );
        s += "   array  n | alpha |  M1 phi2  fit1 phi2 |  M2 phi1  M2 phi2 | fit2 phi1 fit2 phi2 two-flow  fit2 v2\n";
        for g in &r.geometry {
            for c in &g.cells {
                s += &format!(
                    "   {:5} {:2} | {:5.0} | {:8.1} {:10.1} | {:8.1} {:8.1} | {:9.1} {:9.1} {:6.1} % {:7.2}\n",
                    g.name,
                    g.whiskers,
                    c.alpha_deg,
                    c.m1_phi2,
                    c.fit1_phi2,
                    c.m2.0,
                    c.m2.1,
                    c.fit2.0,
                    c.fit2.1,
                    100.0 * c.fit2_two,
                    c.fit2_v2
                );
            }
        }
        s += "   smallest alpha resolved (and every larger one):";
        for g in &r.geometry {
            s += &format!(
                "  {} {}",
                g.name,
                g.smallest_alpha_deg
                    .map(|a| format!("{a:.0} deg"))
                    .unwrap_or_else(|| "none".into())
            );
        }
        s += "\n\n";
    }
    if let Some(f) = &r.flight {
        s += &format!(
            "10. The seeded flight of `flowshadow blind --seed {} --flights {}` ({} flight(s) of {TOLD_S} s told + {AFTER_S} s\n    blind, flow 1 new every {LEG_S} s; the config's wake model), after the loss:\n\n",
            r.seed, f.flights, f.flights
        );
        s += &blind::score_table(&blind::FLIGHT_ROWS, &f.flight);
        s += &format!("\n   {}\n", blind::reacquire_line(&f.reacquire_s));
    }
    s
}

/// Section 6b: Method 2, fit2 and track2 on Table I's trials, as
/// `flowshadow blind` scores them.
fn blind_text(r: &EvalReport) -> String {
    let mut s = String::from(
        "6b. Table I, the blind estimators on the same trials, scored as `flowshadow blind` scores them; each cell\n    Method 2 / fit2 / track2. track2 restarted at every trial (cold, as the others). both = both headings\n    within 10 deg (one flow chosen: a miss); heading errors over the two-flow answers, deg; two = chose two flows\n",
    );
    s += "   alpha  v1/v2 |     n | both within 10, % | median phi2           | RMSE phi1             | RMSE phi2             | two flows, %\n";
    for row in &r.table1 {
        let share = |get| row.blind.joined(get, |x| format!("{:3.0}", 100.0 * x));
        let deg = |get| row.blind.joined(get, |x| format!("{x:5.1}"));
        s += &format!(
            "   {:5.0}  {:5.1} | {:>5} | {:17} | {:21} | {:21} | {:21} | {}\n",
            row.alpha_deg,
            row.ratio,
            row.blind.n(),
            share(|x| x.both_within_10),
            deg(|x| x.median_phi2_deg),
            deg(|x| x.rmse_phi1_deg),
            deg(|x| x.rmse_phi2_deg),
            share(|x| x.two_flows),
        );
    }
    s + "\n"
}

/// The report as text, each figure beside the paper's.
pub fn text(r: &EvalReport) -> String {
    let mut s = String::new();
    s += &format!(
        "flowshadow eval: seed {}, {} trials per cell, {} samples per trial\n\n",
        r.seed, r.trials, SAMPLES
    );
    if r.sim_changed.is_empty() {
        s += "simulator: the default physics (SimParams::default())\n\n";
    } else {
        let d: Vec<String> = r.sim_changed.iter().map(|(k, v)| format!("{k} = {v}")).collect();
        s += &format!(
            "simulator: [sim.params] of the config, changed: {}\n\n",
            d.join(", ")
        );
    }
    s += "1. Sensor characterisation (one whisker, 6.5 m/s, 0-350 deg by 10, 2 trials)\n";
    s += &format!(
        "   heading RMSE {:.2} deg (per filtered sample; trial means {:.2} deg)   paper {:.2} deg\n\n",
        r.sensor.rmse_deg, r.sensor.trial_mean_rmse_deg, r.sensor.paper_deg
    );
    s += "2. Occlusion (pair, 6.5 m/s, -30..30 deg by 5, both roles)\n";
    for o in &r.occlusion {
        s += &format!(
            "   s = {:.0} mm: ratio = {:.3} - {:.3} * occ   paper slope {:.1}\n",
            o.spacing_mm, o.intercept, o.slope, PAPER_SLOPE
        );
    }
    s += "\n3. Spacing (pair at 100 % occlusion, 6.5 m/s)\n   s (mm):  ";
    for p in &r.spacing {
        s += &format!("{:6.0}", p.spacing_mm);
    }
    s += "\n   ratio:   ";
    for p in &r.spacing {
        s += &format!("{:6.3}", p.ratio);
    }
    s += "\n   (paper: shadowing weakens as s grows; ratio rises)\n\n";
    s += "4. Table I: flow heading RMSE (deg), ours | paper\n";
    s += "   alpha  v1/v2 | M1 phi2       | M2 phi1       | M2 phi2       | samples\n";
    for row in &r.table1 {
        s += &format!(
            "   {:5.0}  {:5.1} | {:5.1} | {} | {:5.1} | {} | {:5.1} | {} | {}\n",
            row.alpha_deg,
            row.ratio,
            row.m1_phi2,
            paper_cell(row.paper, 0),
            row.m2_phi1,
            paper_cell(row.paper, 1),
            row.m2_phi2,
            paper_cell(row.paper, 2),
            row.samples
        );
    }
    s += "   (the paper left alpha = 45 out; v1/v2 grouped to its 0.6, 0.7, 0.9)\n\n";
    if r.per_cell {
        s += &cells_text(r);
    }
    if r.fits {
        s += &fit_text(r);
    } else {
        s += "(--paper-only: the fits, sections 5-8, were not run)\n\n";
    }
    s += &format!("wall time {:.2} s\n", r.wall_s);
    s
}
