//! The simulated whisker array: seeded, deterministic, physical.
//!
//! It is a model of the bench, not of the estimators: nothing here uses the
//! paper's `1 - k*occ` law. The paper's numbers are *targets* the physics is
//! tuned to land near on average (see `flowshadow eval`).
//!
//! ## Physics, per frame (`rate_hz`, default 100 Hz)
//! 1. **Flows.** Each flow f has a heading and a speed; a per-flow gust
//!    (Ornstein-Uhlenbeck, shared by every whisker) modulates its speed, and
//!    a per-flow wobble its heading.
//! 2. **Wakes.** For each flow, whiskers are visited upstream first. Behind a
//!    whisker j, at distance `a` along the flow and lateral offset `y`, the
//!    velocity deficit is `D(a) * exp(-y^2 / (2 sigma(a)^2))`, with
//!    `D(a) = wake_deficit * (a / wake_ref_mm)^-wake_decay` and
//!    `sigma(a) = wake_width * d * (a / wake_ref_mm)^0.5`, scaled by j's own
//!    incident velocity. Deficits of several upstream whiskers (axis and
//!    diagonal neighbours alike) add in quadrature, as wind-farm wake models
//!    do, capped at 95 %. Beyond `wake_range_mm` a wake has mixed out. The
//!    drag on the downstream cylinder integrates `velocity^2` over its
//!    frontal width (8-point strip theory), so the shadow's effect depends on
//!    both lateral offset and spacing.
//! 3. **Velocities add, not responses.** The local air velocity at whisker n
//!    is the vector sum over flows of each flow's velocity after its wakes.
//! 4. **Turbulence.** Per-whisker velocity jitter (OU, short correlation
//!    time), larger in a wake (`jitter + wake_jitter * deficit`); vortex
//!    shedding at `St * |v| / d` (St = 0.2: 70-110 Hz at 5-8 m/s), a lateral
//!    velocity oscillation, larger behind an upstream cylinder, with a phase
//!    that random-walks (finite coherence).
//! 5. **Mechanics.** Drag `|v| v` (quadratic) against a linear spring: the
//!    equilibrium deflection in calibrated units is `|v| v / v_cal^2`. The
//!    whisker is a damped second-order oscillator (`natural_hz`, `damping`)
//!    integrated at `substeps` per frame, so shedding above the sample rate
//!    is attenuated by the mechanics and **aliased** by the 100 Hz sampling,
//!    not filtered away. A printed cylinder is not perfectly round: its drag
//!    direction carries 3rd and 4th angular harmonics (`drag_harmonic_deg`).
//! 6. **Hall sensor.** Per sensor: offset, gain, axis misalignment and
//!    cross-talk, a cubic compression as the magnet tilts, Bz falling with the
//!    square of the deflection, Gaussian noise, 12-bit quantisation at
//!    0.13 mT/LSB (the TLE493D full range, +-266 mT).
//!
//! Every default of [`SimParams`] says where its number comes from.

pub mod flight;
pub mod rng;
pub mod scenario;
pub mod synth;
pub mod vehicle;

use crate::core::angle::unit;
use crate::core::calibration::{CalibrationFile, WhiskerReadings};
use crate::core::geometry::Geometry;
use crate::core::pipeline::Frame;
use crate::sim::rng::Rng;
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

/// The `[sim]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimParams {
    /// Sample rate, Hz. The paper's Arduino sampled the array at > 100 Hz.
    pub rate_hz: f64,
    /// Mechanical integration steps per sample (10: 1 kHz at 100 Hz).
    pub substeps: u32,
    /// Calibration flow speed, m/s (the paper's 5.5 m/s).
    pub calibration_speed_mps: f64,
    /// Centreline velocity deficit at `wake_ref_mm`: 0.92. Fitted (with
    /// `wake_width`) so the pair response ratio follows the paper's
    /// `1 - 0.8*occ` at s = 35 mm on average: 0.82 fits the noise-free law,
    /// and the wake's extra turbulence lifts the mean downstream magnitude,
    /// so with it 0.92 lands the fitted slope at 0.77 (`flowshadow eval`).
    pub wake_deficit: f64,
    /// Wake Gaussian width at `wake_ref_mm`, in diameters: 0.28 (same fit).
    /// A wake about as wide as the cylinder is what a linear-in-occlusion
    /// law with intercept 1 implies.
    pub wake_width: f64,
    /// Reference distance of the wake law, mm: the paper's 35 mm spacing.
    pub wake_ref_mm: f64,
    /// Decay exponent of the deficit with distance: 1.0, the near wake
    /// recovering quickly at x/d = 2-4; gives a full-occlusion ratio of
    /// 0.26 at 30 mm rising to 0.37 at 50 mm (`flowshadow eval`), the
    /// paper's "weaker shadowing with spacing".
    pub wake_decay: f64,
    /// Distance past which a wake has mixed out, mm: 10 diameters.
    pub wake_range_mm: f64,
    /// Whisker natural frequency, Hz: a 50 mm cylinder on a 0.1 mm steel
    /// spring rings at tens of Hz; 45 Hz.
    pub natural_hz: f64,
    /// Damping ratio: 0.2 (lightly damped; the paper's whiskers visibly
    /// oscillate about their equilibrium).
    pub damping: f64,
    /// Per-flow gust intensity (speed fraction, 1 sigma): 0.05, a box fan.
    pub gust_intensity: f64,
    /// Gust correlation time, s: 0.5.
    pub gust_tau_s: f64,
    /// Per-flow heading wobble, deg (1 sigma): 3, a box fan's unsteady jet.
    /// Together with the harmonics below it sets the single-sensor heading
    /// RMSE near the paper's 5.22 deg.
    pub heading_wobble_deg: f64,
    /// Heading wobble correlation time, s: 0.3.
    pub wobble_tau_s: f64,
    /// Per-whisker velocity jitter in free stream (fraction, 1 sigma): 0.04.
    pub jitter: f64,
    /// Extra jitter at full wake deficit: 0.3. The paper's Fig.
    /// VisFlowShadow shows the downstream whisker far more oscillatory.
    pub wake_jitter: f64,
    /// Jitter correlation time, s: 0.01 (small eddies, about d / v).
    pub jitter_tau_s: f64,
    /// Strouhal number of vortex shedding from a cylinder: 0.2.
    pub strouhal: f64,
    /// Lateral shedding oscillation in free stream (velocity fraction): 0.05.
    pub shedding: f64,
    /// Extra lateral shedding oscillation at full wake deficit: 0.25
    /// (the upstream cylinder's vortex street).
    pub wake_shedding: f64,
    /// Shedding phase coherence, cycles: 20.
    pub shedding_coherence_cycles: f64,
    /// Amplitude of each of the 3rd and 4th angular drag harmonics, deg: 2.5.
    pub drag_harmonic_deg: f64,
    /// Hall gain, mT per calibrated unit (mean): 4.0.
    pub gain_mt: f64,
    /// Gain spread between sensors and axes (fraction): 0.15.
    pub gain_spread: f64,
    /// Offset spread, mT: 3.0.
    pub offset_mt: f64,
    /// Mean Bz with no flow, mT: 30 (a 2 mm magnet a few mm above the die).
    pub bz_mt: f64,
    /// Bz change per calibrated unit squared, mT: -1.5 (the field's z part
    /// falls as the magnet tilts).
    pub bz_coupling_mt: f64,
    /// Axis misalignment, deg (uniform +-): 5.
    pub misalign_deg: f64,
    /// Cross-talk between the Hall axes (uniform +-): 0.08.
    pub crosstalk: f64,
    /// Cubic compression of the Hall response: 0.02 per unit^2.
    pub nonlinearity: f64,
    /// Hall noise per axis, mT (1 sigma): 0.1, about the TLE493D's
    /// full-range noise.
    pub noise_mt: f64,
    /// Quantisation step, mT: 0.13 (12 bits over +-266 mT).
    pub lsb_mt: f64,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            substeps: 10,
            calibration_speed_mps: 5.5,
            wake_deficit: 0.92,
            wake_width: 0.28,
            wake_ref_mm: 35.0,
            wake_decay: 1.0,
            wake_range_mm: 150.0,
            natural_hz: 45.0,
            damping: 0.2,
            gust_intensity: 0.05,
            gust_tau_s: 0.5,
            heading_wobble_deg: 3.0,
            wobble_tau_s: 0.3,
            jitter: 0.04,
            wake_jitter: 0.3,
            jitter_tau_s: 0.01,
            strouhal: 0.2,
            shedding: 0.05,
            wake_shedding: 0.25,
            shedding_coherence_cycles: 20.0,
            drag_harmonic_deg: 2.5,
            gain_mt: 4.0,
            gain_spread: 0.15,
            offset_mt: 3.0,
            bz_mt: 30.0,
            bz_coupling_mt: -1.5,
            misalign_deg: 5.0,
            crosstalk: 0.08,
            nonlinearity: 0.02,
            noise_mt: 0.1,
            lsb_mt: 0.13,
        }
    }
}

/// Why sim parameters are refused.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("[sim] {0}")]
pub struct SimParamsError(pub String);

impl SimParams {
    /// Check ranges.
    pub fn validate(&self) -> Result<(), SimParamsError> {
        let pos = [
            ("rate_hz", self.rate_hz),
            ("calibration_speed_mps", self.calibration_speed_mps),
            ("wake_width", self.wake_width),
            ("wake_ref_mm", self.wake_ref_mm),
            ("natural_hz", self.natural_hz),
            ("gust_tau_s", self.gust_tau_s),
            ("wobble_tau_s", self.wobble_tau_s),
            ("jitter_tau_s", self.jitter_tau_s),
            ("shedding_coherence_cycles", self.shedding_coherence_cycles),
            ("lsb_mt", self.lsb_mt),
            ("gain_mt", self.gain_mt),
        ];
        for (name, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimParamsError(format!("{name} must be positive, got {v}")));
            }
        }
        let nonneg = [
            ("wake_deficit", self.wake_deficit),
            ("wake_decay", self.wake_decay),
            ("wake_range_mm", self.wake_range_mm),
            ("damping", self.damping),
            ("gust_intensity", self.gust_intensity),
            ("heading_wobble_deg", self.heading_wobble_deg),
            ("jitter", self.jitter),
            ("wake_jitter", self.wake_jitter),
            ("strouhal", self.strouhal),
            ("shedding", self.shedding),
            ("wake_shedding", self.wake_shedding),
            ("drag_harmonic_deg", self.drag_harmonic_deg),
            ("gain_spread", self.gain_spread),
            ("offset_mt", self.offset_mt),
            ("misalign_deg", self.misalign_deg),
            ("crosstalk", self.crosstalk),
            ("nonlinearity", self.nonlinearity),
            ("noise_mt", self.noise_mt),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimParamsError(format!("{name} must be >= 0, got {v}")));
            }
        }
        if !(1..=1000).contains(&self.substeps) {
            return Err(SimParamsError(format!(
                "substeps must be 1..=1000, got {}",
                self.substeps
            )));
        }
        if self.wake_deficit > 1.0 || self.gain_spread >= 1.0 {
            return Err(SimParamsError(
                "wake_deficit must be <= 1 and gain_spread < 1".into(),
            ));
        }
        // The calibration steps must read within the 12-bit full scale
        // (at rest and at the calibration speed, deflection 1): beyond it
        // the readers leave samples out, and there would be nothing to
        // calibrate from.
        let full = 2047.0 * self.lsb_mt;
        let xy = self.offset_mt + self.gain_mt * (1.0 + self.gain_spread) + 6.0 * self.noise_mt;
        let z = self.bz_mt.abs() + self.offset_mt + self.bz_coupling_mt.abs() + 6.0 * self.noise_mt;
        if xy >= full || z >= full {
            return Err(SimParamsError(format!(
                "the calibration would read past the sensor's full scale ({full:.1} mT): \
                 offset_mt + gain_mt (1 + gain_spread) is {:.1} mT, |bz_mt| + offset_mt + |bz_coupling_mt| {:.1} mT",
                xy - 6.0 * self.noise_mt,
                z - 6.0 * self.noise_mt
            )));
        }
        Ok(())
    }

    /// Sample period, microseconds.
    pub fn period_us(&self) -> f64 {
        1e6 / self.rate_hz
    }
}

/// One flow acting on the array.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flow {
    /// Heading the air moves toward, array frame, radians.
    pub heading_rad: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
}

impl Flow {
    /// A flow from a heading in degrees.
    pub fn deg(heading_deg: f64, speed_mps: f64) -> Self {
        Self {
            heading_rad: heading_deg.to_radians(),
            speed_mps,
        }
    }
}

/// Flows the simulator keeps gust state for (flow 1 and flow 2).
pub const MAX_FLOWS: usize = 2;

/// A unit-variance Ornstein-Uhlenbeck process.
#[derive(Debug, Clone, Copy)]
struct Ou(f64);

impl Ou {
    fn step(&mut self, dt: f64, tau: f64, rng: &mut Rng) -> f64 {
        let a = (-dt / tau).exp();
        self.0 = a * self.0 + (1.0 - a * a).sqrt() * rng.normal();
        self.0
    }
}

/// What makes one physical whisker and its Hall sensor unique.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WhiskerBuild {
    /// Hall offset (bx, by, bz), mT.
    pub offset: [f64; 3],
    /// Hall (bx, by) per calibrated unit of deflection.
    pub gain: Matrix2<f64>,
    /// Drag direction harmonics: (amplitude rad, phase rad) for k = 3, 4.
    pub harmonics: [(f64, f64); 2],
    /// The whisker's speed scale: its spring and drag make it deflect as
    /// a nominal whisker does at `speed_scale` times the speed (1: nominal;
    /// a stiffer spring, below 1). Random builds are nominal; tests of
    /// in-flight calibration set it with [`ArraySim::set_build`].
    pub speed_scale: f64,
}

#[derive(Debug, Clone, Copy)]
struct WhiskerState {
    defl: Vector2<f64>,
    rate: Vector2<f64>,
    jitter: [Ou; 2],
    phase: f64,
}

/// The simulated array.
#[derive(Debug, Clone)]
pub struct ArraySim {
    geometry: Geometry,
    params: SimParams,
    builds: Vec<WhiskerBuild>,
    state: Vec<WhiskerState>,
    gust: [Ou; MAX_FLOWS],
    wobble: [Ou; MAX_FLOWS],
    rng: Rng,
    frames: u64,
    wakes: bool,
    // Scratch, per flow per whisker.
    factor: Vec<[f64; MAX_FLOWS]>,
    order: Vec<usize>,
}

/// Quadrature points across a cylinder's frontal width.
const STRIPS: usize = 8;

impl ArraySim {
    /// A simulated array: the whiskers' builds come from `seed`, and so
    /// does all later noise.
    pub fn new(geometry: Geometry, params: SimParams, seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let mut build_rng = rng.fork(1);
        let builds = (0..geometry.len())
            .map(|_| random_build(&params, &mut build_rng))
            .collect();
        let n = geometry.len();
        let state = (0..n)
            .map(|_| WhiskerState {
                defl: Vector2::zeros(),
                rate: Vector2::zeros(),
                jitter: [Ou(rng.normal()), Ou(rng.normal())],
                phase: rng.range(0.0, std::f64::consts::TAU),
            })
            .collect();
        let gust = [Ou(rng.normal()), Ou(rng.normal())];
        let wobble = [Ou(rng.normal()), Ou(rng.normal())];
        Self {
            geometry,
            params,
            builds,
            state,
            gust,
            wobble,
            rng,
            frames: 0,
            wakes: true,
            factor: vec![[1.0; MAX_FLOWS]; n],
            order: (0..n).collect(),
        }
    }

    /// The geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The parameters.
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// The whiskers' builds.
    pub fn builds(&self) -> &[WhiskerBuild] {
        &self.builds
    }

    /// Frames produced so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Time of the next frame, microseconds.
    pub fn time_us(&self) -> u64 {
        (self.frames as f64 * self.params.period_us()).round() as u64
    }

    /// Velocity factor of each whisker per flow in the last frame (1 = no
    /// wake). For tests and plots.
    pub fn wake_factors(&self) -> Vec<[f64; MAX_FLOWS]> {
        self.factor.clone()
    }

    /// The flows as they actually blew in the last frame: each flow's
    /// heading with its wobble and its speed with its gust (the first
    /// [`MAX_FLOWS`] of `flows`, the set points passed to
    /// [`step`](Self::step)). Read-only, for scoring estimates against the
    /// wind as it was (`flowshadow eval`); no estimator sees it.
    pub fn actual_flows(&self, flows: &[Flow]) -> Vec<Flow> {
        let p = &self.params;
        flows
            .iter()
            .take(MAX_FLOWS)
            .enumerate()
            .map(|(f, fl)| Flow {
                heading_rad: fl.heading_rad + p.heading_wobble_deg.to_radians() * self.wobble[f].0,
                speed_mps: fl.speed_mps * (1.0 + p.gust_intensity * self.gust[f].0),
            })
            .collect()
    }

    /// Draw this array's noise from a new seed from now on (its whiskers,
    /// their builds and calibration, stay as they are): a copy of one
    /// physical array for another run.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
    }

    /// Put every whisker at rest at its mean equilibrium under `flows`
    /// (the start of a test, after the fans have spun up).
    pub fn settle(&mut self, flows: &[Flow]) {
        self.compute_wakes(flows, [0.0; MAX_FLOWS]);
        for i in 0..self.geometry.len() {
            let v = self.mean_velocity(i, flows, [0.0; MAX_FLOWS], [0.0; MAX_FLOWS]);
            let eq = self.drag(i, &v);
            self.state[i].defl = eq;
            self.state[i].rate = Vector2::zeros();
        }
    }

    /// Advance one sample period under `flows` (at most [`MAX_FLOWS`]) and
    /// return the frame the Hall sensors read at its end.
    pub fn step(&mut self, flows: &[Flow]) -> Frame {
        let mut frame = Frame::new(self.geometry.len());
        self.step_into(flows, &mut frame);
        frame
    }

    /// As [`step`](Self::step), into an existing frame.
    pub fn step_into(&mut self, flows: &[Flow], frame: &mut Frame) {
        let p = self.params;
        let dt = 1.0 / p.rate_hz;
        let mut gust = [0.0; MAX_FLOWS];
        let mut wob = [0.0; MAX_FLOWS];
        for f in 0..flows.len().min(MAX_FLOWS) {
            gust[f] = p.gust_intensity * self.gust[f].step(dt, p.gust_tau_s, &mut self.rng);
            wob[f] =
                p.heading_wobble_deg.to_radians() * self.wobble[f].step(dt, p.wobble_tau_s, &mut self.rng);
        }
        self.compute_wakes(flows, wob);
        let h = dt / p.substeps as f64;
        let w = std::f64::consts::TAU * p.natural_hz;
        let d_m = self.geometry.diameter_mm() / 1000.0;
        for i in 0..self.geometry.len() {
            let mean = self.mean_velocity(i, flows, gust, wob);
            let speed = mean.norm();
            // Fraction of the local flow lost to wakes, speed-weighted.
            let (mut lost, mut total) = (0.0, 0.0);
            for (f, fl) in flows.iter().enumerate().take(MAX_FLOWS) {
                lost += fl.speed_mps * (1.0 - self.factor[i][f]);
                total += fl.speed_mps;
            }
            let deficit = if total > 0.0 { lost / total } else { 0.0 };
            let jit = p.jitter + p.wake_jitter * deficit;
            let shed = p.shedding + p.wake_shedding * deficit;
            let along = if speed > 1e-9 {
                mean / speed
            } else {
                Vector2::new(1.0, 0.0)
            };
            let perp = Vector2::new(-along.y, along.x);
            let f_shed = p.strouhal * speed / d_m;
            let phase_sigma = std::f64::consts::TAU * (f_shed / p.shedding_coherence_cycles).sqrt();
            for _ in 0..p.substeps {
                let st = &mut self.state[i];
                let jx = st.jitter[0].step(h, p.jitter_tau_s, &mut self.rng);
                let jy = st.jitter[1].step(h, p.jitter_tau_s, &mut self.rng);
                st.phase += std::f64::consts::TAU * f_shed * h + phase_sigma * h.sqrt() * self.rng.normal();
                let v = mean + Vector2::new(jx, jy) * (jit * speed) + perp * (shed * speed * st.phase.sin());
                let eq = self.drag(i, &v);
                let st = &mut self.state[i];
                let acc = (eq - st.defl) * (w * w) - st.rate * (2.0 * p.damping * w);
                st.rate += acc * h;
                st.defl += st.rate * h;
            }
        }
        frame.time_us = self.time_us();
        // As the readers treat a real sensor: an axis at the ADC's full
        // scale is not used (crate::sensor::unsaturated).
        for i in 0..self.geometry.len() {
            let (raw, sat) = self.hall(i, self.state[i].defl);
            frame.set_sample(i, raw, sat);
        }
        self.frames += 1;
    }

    /// Equilibrium deflection (calibrated units) of whisker `i` in velocity `v`.
    fn drag(&self, i: usize, v: &Vector2<f64>) -> Vector2<f64> {
        let s = v.norm();
        if s < 1e-12 {
            return Vector2::zeros();
        }
        let theta = v.y.atan2(v.x);
        let [(a3, p3), (a4, p4)] = self.builds[i].harmonics;
        let err = a3 * (3.0 * theta + p3).sin() + a4 * (4.0 * theta + p4).sin();
        let vc = self.params.calibration_speed_mps / self.builds[i].speed_scale;
        unit(theta + err) * (s * s / (vc * vc))
    }

    /// Raw Hall reading (mT) of whisker `i` at deflection `defl`, and
    /// which axes sit at the 12-bit full scale.
    fn hall(&mut self, i: usize, defl: Vector2<f64>) -> ([f64; 3], [bool; 3]) {
        let p = self.params;
        let b = &self.builds[i];
        let m2 = defl.norm_squared();
        let xy = b.gain * (defl * (1.0 - p.nonlinearity * m2));
        let raw = [
            b.offset[0] + xy.x,
            b.offset[1] + xy.y,
            b.offset[2] + p.bz_coupling_mt * m2,
        ];
        let mut out = [0.0; 3];
        let mut sat = [false; 3];
        for ((o, s), r) in out.iter_mut().zip(&mut sat).zip(raw) {
            let noisy = r + p.noise_mt * self.rng.normal();
            // 12 bits: -2048..=2047 LSB.
            let lsb = (noisy / p.lsb_mt).round().clamp(-2048.0, 2047.0);
            *s = crate::sensor::at_full_scale(lsb as i16);
            // Round to 0.1 uT so the CSV's 4 decimals are exact.
            *o = (lsb * p.lsb_mt * 1e4).round() / 1e4;
        }
        (out, sat)
    }

    /// Mean (non-turbulent) local velocity at whisker `i`, m/s, array frame.
    fn mean_velocity(
        &self,
        i: usize,
        flows: &[Flow],
        gust: [f64; MAX_FLOWS],
        wob: [f64; MAX_FLOWS],
    ) -> Vector2<f64> {
        flows
            .iter()
            .enumerate()
            .take(MAX_FLOWS)
            .map(|(f, fl)| {
                unit(fl.heading_rad + wob[f]) * (fl.speed_mps * (1.0 + gust[f]) * self.factor[i][f])
            })
            .sum()
    }

    /// Velocity factor of every whisker in each flow's wakes.
    fn compute_wakes(&mut self, flows: &[Flow], wob: [f64; MAX_FLOWS]) {
        let n = self.geometry.len();
        for f in self.factor.iter_mut() {
            *f = [1.0; MAX_FLOWS];
        }
        if !self.wakes {
            return;
        }
        let p = self.params;
        let d = self.geometry.diameter_mm();
        for (f, fl) in flows.iter().enumerate().take(MAX_FLOWS) {
            let u = unit(fl.heading_rad + wob[f]);
            let pos = self.geometry.positions();
            self.order
                .sort_by(|&a, &b| pos[a].dot(&u).total_cmp(&pos[b].dot(&u)));
            for oi in 0..n {
                let i = self.order[oi];
                let mut sum_f2 = 0.0;
                for k in 0..STRIPS {
                    let eta = ((k as f64 + 0.5) / STRIPS as f64 - 0.5) * d;
                    let mut def2 = 0.0;
                    for &j in &self.order[..oi] {
                        let rel = pos[i] - pos[j];
                        let a = rel.dot(&u);
                        if a <= 0.0 || a > p.wake_range_mm {
                            continue;
                        }
                        let y = rel.x * u.y - rel.y * u.x + eta;
                        let ar = a / p.wake_ref_mm;
                        let dmax = p.wake_deficit * ar.powf(-p.wake_decay);
                        let sigma = p.wake_width * d * ar.sqrt();
                        let def = self.factor[j][f] * dmax * (-(y * y) / (2.0 * sigma * sigma)).exp();
                        def2 += def * def;
                    }
                    let fac = 1.0 - def2.sqrt().min(0.95);
                    sum_f2 += fac * fac;
                }
                self.factor[i][f] = (sum_f2 / STRIPS as f64).sqrt();
            }
        }
    }

    /// Simulate the paper's calibration: each whisker alone (no wakes), zero
    /// flow, then `calibration_speed_mps` toward +x, -x, +y and -y, each
    /// reading the mean of `samples` frames after settling.
    pub fn calibrate(&mut self, samples: usize) -> CalibrationFile {
        let was = self.wakes;
        self.wakes = false;
        let v = self.params.calibration_speed_mps;
        let dirs = [None, Some(0.0), Some(180.0), Some(90.0), Some(-90.0)];
        let n = self.geometry.len();
        let mut means = vec![[[0.0; 3]; 5]; n];
        for (k, dir) in dirs.iter().enumerate() {
            let flows: Vec<Flow> = dir.iter().map(|&deg| Flow::deg(deg, v)).collect();
            self.settle(&flows);
            // Means of the samples given (an axis at full scale leaves
            // them out; `validate` keeps the calibration's within it): no
            // sample, NaN, and the calibration is refused, not a panic.
            let mut got = vec![0usize; n];
            for _ in 0..samples.max(1) {
                let f = self.step(&flows);
                for (i, s) in f.samples.iter().enumerate() {
                    let Some(r) = s else { continue };
                    got[i] += 1;
                    for a in 0..3 {
                        means[i][k][a] += r[a];
                    }
                }
            }
            for (m, &c) in means.iter_mut().zip(&got) {
                m[k] = if c == 0 {
                    [f64::NAN; 3]
                } else {
                    m[k].map(|v| v / c as f64)
                };
            }
        }
        self.wakes = was;
        let whisker = self
            .geometry
            .whiskers()
            .iter()
            .zip(means)
            .map(|(w, m)| WhiskerReadings {
                id: w.id,
                zero: m[0],
                plus_x: Some(m[1]),
                minus_x: Some(m[2]),
                plus_y: Some(m[3]),
                minus_y: Some(m[4]),
                turntable: None,
                speed_scale: None,
            })
            .collect();
        CalibrationFile {
            speed_mps: v,
            whisker,
        }
    }

    /// Restart the frame clock at 0 (the whiskers keep their state).
    pub fn reset_clock(&mut self) {
        self.frames = 0;
    }

    /// Replace whisker `i`'s build: a whisker re-built, bent or drifted
    /// (in-flight calibration and fault tests). Its motion goes on.
    pub fn set_build(&mut self, i: usize, build: WhiskerBuild) {
        self.builds[i] = build;
    }

    /// Turn wakes off (each whisker alone) or back on.
    pub fn set_wakes(&mut self, on: bool) {
        self.wakes = on;
    }
}

fn random_build(p: &SimParams, rng: &mut Rng) -> WhiskerBuild {
    let rot = rng.range(-p.misalign_deg, p.misalign_deg).to_radians();
    let (s, c) = rot.sin_cos();
    let gx = p.gain_mt * (1.0 + rng.range(-p.gain_spread, p.gain_spread));
    let gy = p.gain_mt * (1.0 + rng.range(-p.gain_spread, p.gain_spread));
    let xt1 = rng.range(-p.crosstalk, p.crosstalk);
    let xt2 = rng.range(-p.crosstalk, p.crosstalk);
    let gain = Matrix2::new(c, -s, s, c) * Matrix2::new(gx, xt1 * gy, xt2 * gx, gy);
    let h = p.drag_harmonic_deg.to_radians();
    let harmonics = [
        (h * rng.range(0.5, 1.5), rng.range(0.0, std::f64::consts::TAU)),
        (h * rng.range(0.5, 1.5), rng.range(0.0, std::f64::consts::TAU)),
    ];
    WhiskerBuild {
        offset: [
            rng.range(-p.offset_mt, p.offset_mt),
            rng.range(-p.offset_mt, p.offset_mt),
            p.bz_mt + rng.range(-p.offset_mt, p.offset_mt),
        ],
        gain,
        harmonics,
        speed_scale: 1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::calibration::Calibration;

    #[test]
    fn same_seed_same_frames() {
        let g = Geometry::default_2x2();
        let flows = [Flow::deg(0.0, 6.5), Flow::deg(90.0, 8.3)];
        let run = |seed| {
            let mut s = ArraySim::new(g.clone(), SimParams::default(), seed);
            s.settle(&flows);
            (0..50).map(|_| s.step(&flows)).collect::<Vec<_>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    #[test]
    fn readings_are_quantised_to_the_lsb() {
        let mut s = ArraySim::new(Geometry::default_2x2(), SimParams::default(), 1);
        let f = s.step(&[Flow::deg(30.0, 6.0)]);
        assert_eq!(f.samples.iter().flatten().count(), 4);
        for r in f.samples.iter().flatten() {
            for v in r {
                let q = v / 0.13;
                assert!((q - q.round()).abs() < 1e-3, "{v}");
            }
        }
    }

    /// A magnet close enough to put Bz past full scale (400 mT at rest):
    /// the z is NaN, as from a real sensor; one whose in-plane gain puts Bx
    /// there sits out the frame.
    #[test]
    fn full_scale_axes_are_treated_as_the_readers_do() {
        // One settled frame in one flow.
        let frame = |p: SimParams, speed: f64| {
            let flows = [Flow::deg(0.0, speed)];
            let mut s = ArraySim::new(Geometry::default_2x2(), p, 1);
            s.settle(&flows);
            s.step(&flows).samples
        };
        let f = frame(
            SimParams {
                bz_mt: 400.0,
                ..SimParams::default()
            },
            14.0,
        );
        assert!(
            f.iter()
                .all(|b| b.is_some_and(|b| b[2].is_nan() && b[0].is_finite())),
            "{f:?}"
        );
        // 150 mT per unit at 11 m/s, near the response's peak (2.7 units):
        // the free upstream whiskers 1 and 3 read past full scale; the
        // shadowed 2 and 4 do not.
        let p = SimParams {
            gain_mt: 150.0,
            ..SimParams::default()
        };
        let f = frame(p, 11.0);
        assert!(f[0].is_none() && f[2].is_none(), "{f:?}");
        assert!(f[1].is_some() && f[3].is_some(), "{f:?}");
        // That gain still calibrates within full scale and is accepted;
        // 240 mT per unit, or a Bz of -264 mT at rest, is refused: even the
        // calibration would read past full scale.
        assert!(p.validate().is_ok());
        for bad in [
            SimParams {
                gain_mt: 240.0,
                ..SimParams::default()
            },
            SimParams {
                bz_mt: -264.0,
                ..SimParams::default()
            },
        ] {
            assert!(bad.validate().unwrap_err().to_string().contains("full scale"));
        }
        let f = frame(SimParams::default(), 11.0);
        assert!(f.iter().all(|b| b.is_some_and(|b| b[2].is_finite())), "{f:?}");
        // The defaults at equilibrium: Bz (30 mT at rest, -1.5 mT per unit
        // of deflection squared) reaches full scale near 20.6 m/s, Bx/By
        // (past the response's zero, growing again) near 22. In range at
        // 19 m/s; at 30 the free whiskers 1 and 3 give no z, or no sample.
        let f = frame(SimParams::default(), 19.0);
        assert!(f.iter().all(|b| b.is_some_and(|b| b[2].is_finite())), "{f:?}");
        let f = frame(SimParams::default(), 30.0);
        assert!(
            !f[0].is_some_and(|b| b[2].is_finite()) && !f[2].is_some_and(|b| b[2].is_finite()),
            "{f:?}"
        );
    }

    #[test]
    fn wakes_follow_the_geometry() {
        let g = Geometry::default_2x2();
        let mut s = ArraySim::new(g, SimParams::default(), 1);
        s.compute_wakes(&[Flow::deg(0.0, 6.5)], [0.0; 2]);
        let f = s.wake_factors();
        // Toward +x: 1 and 3 lead, 2 and 4 trail in their wakes.
        assert_eq!(f[0][0], 1.0);
        assert_eq!(f[2][0], 1.0);
        assert!(f[1][0] < 0.6 && f[3][0] < 0.6, "{f:?}");
        // Diagonal: toward 45 deg, 2 sits behind 3 at 49.5 mm.
        s.compute_wakes(&[Flow::deg(45.0, 6.5)], [0.0; 2]);
        let f = s.wake_factors();
        assert!(f[1][0] < 0.7, "{f:?}");
        assert!(f[0][0] > 0.99 && f[3][0] > 0.99, "{f:?}");
    }

    #[test]
    fn actual_flows_are_the_set_points_gusted_and_wobbled() {
        let g = Geometry::default_2x2();
        let flows = [Flow::deg(10.0, 6.5), Flow::deg(100.0, 8.3)];
        let calm = SimParams {
            gust_intensity: 0.0,
            heading_wobble_deg: 0.0,
            ..SimParams::default()
        };
        let mut s = ArraySim::new(g.clone(), calm, 4);
        s.step(&flows);
        assert_eq!(s.actual_flows(&flows), flows.to_vec());
        let mut s = ArraySim::new(g, SimParams::default(), 4);
        let (mut sv, mut sh, n) = ([0.0; 2], [0.0; 2], 3000);
        for _ in 0..n {
            s.step(&flows);
            let a = s.actual_flows(&flows);
            assert_eq!(a.len(), 2);
            for f in 0..2 {
                sv[f] += (a[f].speed_mps / flows[f].speed_mps - 1.0).powi(2) / n as f64;
                sh[f] += (a[f].heading_rad - flows[f].heading_rad).to_degrees().powi(2) / n as f64;
            }
        }
        // 30 s against gust (5 %, tau 0.5 s) and wobble (3 deg, tau 0.3 s).
        for f in 0..2 {
            assert!((0.03..0.07).contains(&sv[f].sqrt()), "{sv:?}");
            assert!((2.0..4.0).contains(&sh[f].sqrt()), "{sh:?}");
        }
    }

    #[test]
    fn calibration_recovers_unit_response() {
        let g = Geometry::default_2x2();
        let mut s = ArraySim::new(g.clone(), SimParams::default(), 3);
        let file = s.calibrate(1000);
        let cal = Calibration::from_file(&file, &g).unwrap();
        // Alone at 5.5 m/s toward +y, a whisker reads about (0, 1).
        s.set_wakes(false);
        let flows = [Flow::deg(90.0, 5.5)];
        s.settle(&flows);
        let mut sum = Vector2::zeros();
        for _ in 0..1000 {
            let f = s.step(&flows);
            sum += cal.whiskers[0].apply(&f.samples[0].unwrap());
        }
        let m = sum / 1000.0;
        assert!((m - Vector2::new(0.0, 1.0)).norm() < 0.08, "{m}");
    }
}
