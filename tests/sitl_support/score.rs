//! Scoring wind estimates against the simulator's wind, the same way for
//! ours (WIND_COV) and the autopilot's (WIND).

use super::gcs::Rx;
use mavlink::dialects::ardupilotmega::MavMessage as Msg;

/// One wind, toward (north, east), m/s, at a time (s).
#[derive(Clone, Copy, Debug)]
pub struct Wind {
    /// Arrival, s.
    pub t: f64,
    /// Toward north, m/s.
    pub n: f64,
    /// Toward east, m/s.
    pub e: f64,
}

/// Errors of a set of winds against one truth.
#[derive(Clone, Copy, Debug, Default)]
pub struct Score {
    /// How many were scored.
    pub n: usize,
    /// Heading error, deg: median and p90.
    pub dir_median: f64,
    /// p90.
    pub dir_p90: f64,
    /// |speed error|, m/s: median and p90.
    pub speed_median: f64,
    /// p90.
    pub speed_p90: f64,
}

/// The `q` quantile of `v` (sorted in place; NaN when empty).
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i]
}

/// Heading difference, deg, in [0, 180].
pub fn heading_error(a: (f64, f64), b: (f64, f64)) -> f64 {
    let d = (a.1.atan2(a.0) - b.1.atan2(b.0)).to_degrees();
    let w = d.rem_euclid(360.0);
    w.min(360.0 - w)
}

/// Score `winds` against the truth (toward north, east).
pub fn score(winds: &[Wind], truth: [f64; 2]) -> Score {
    let mut dir: Vec<f64> = winds
        .iter()
        .map(|w| heading_error((w.n, w.e), (truth[0], truth[1])))
        .collect();
    let tv = truth[0].hypot(truth[1]);
    let mut spd: Vec<f64> = winds.iter().map(|w| (w.n.hypot(w.e) - tv).abs()).collect();
    Score {
        n: winds.len(),
        dir_median: quantile(&mut dir, 0.5),
        dir_p90: quantile(&mut dir, 0.9),
        speed_median: quantile(&mut spd, 0.5),
        speed_p90: quantile(&mut spd, 0.9),
    }
}

impl std::fmt::Display for Score {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:5} winds: heading error median {:5.1} deg, p90 {:5.1} deg; speed error median {:4.2} m/s, p90 {:4.2} m/s",
            self.n, self.dir_median, self.dir_p90, self.speed_median, self.speed_p90
        )
    }
}

/// Our WIND_COVs from `(sys, comp)` in `[from, to]`: every one (NaN = none
/// claimed) as (t, message).
pub fn wind_covs(
    log: &[Rx],
    sys: u8,
    comp: u8,
) -> Vec<(f64, mavlink::dialects::ardupilotmega::WIND_COV_DATA)> {
    log.iter()
        .filter(|r| r.sys == sys && r.comp == comp)
        .filter_map(|r| match &r.msg {
            Msg::WIND_COV(w) => Some((r.t, w.clone())),
            _ => None,
        })
        .collect()
}

/// The claimed winds among WIND_COVs (finite wind_x and wind_y).
pub fn claimed(
    covs: &[(f64, mavlink::dialects::ardupilotmega::WIND_COV_DATA)],
    from: f64,
    to: f64,
) -> Vec<Wind> {
    covs.iter()
        .filter(|(t, w)| *t >= from && *t <= to && w.wind_x.is_finite() && w.wind_y.is_finite())
        .map(|(t, w)| Wind {
            t: *t,
            n: w.wind_x as f64,
            e: w.wind_y as f64,
        })
        .collect()
}

/// WIND_COVs that claim a wind but carry a non-finite accuracy, an
/// infinite variability (NaN is "unknown", as in the first 2 s of a
/// method), or claim half a wind.
pub fn non_finite_claims(covs: &[(f64, mavlink::dialects::ardupilotmega::WIND_COV_DATA)]) -> Vec<String> {
    covs.iter()
        .filter(|(_, w)| {
            let half = w.wind_x.is_finite() != w.wind_y.is_finite();
            let claims = w.wind_x.is_finite() && w.wind_y.is_finite();
            half || (claims && (w.var_horiz.is_infinite() || !w.horiz_accuracy.is_finite()))
        })
        .map(|(t, w)| format!("{t:.2} s: {w:?}"))
        .collect()
}

/// WIND (direction = FROM, deg) from `(sys, comp)`, as winds toward.
pub fn ardupilot_winds(log: &[Rx], sys: u8, comp: u8, from: f64, to: f64) -> Vec<Wind> {
    log.iter()
        .filter(|r| r.sys == sys && r.comp == comp && r.t >= from && r.t <= to)
        .filter_map(|r| match &r.msg {
            Msg::WIND(w) if w.speed.is_finite() && w.direction.is_finite() => {
                let toward = (w.direction as f64 + 180.0).to_radians();
                Some(Wind {
                    t: r.t,
                    n: w.speed as f64 * toward.cos(),
                    e: w.speed as f64 * toward.sin(),
                })
            }
            _ => None,
        })
        .collect()
}

/// Toward (north, east) from a SIM_WIND_DIR (FROM, deg) and speed.
pub fn toward_ned(from_deg: f64, speed: f64) -> [f64; 2] {
    let t = (from_deg + 180.0).to_radians();
    [speed * t.cos(), speed * t.sin()]
}

/// Every WIND_COV from (sys, 191) and WIND from (sys, 1) as CSV with the
/// attitude and ground velocity just before it, for a look at a flight.
pub fn write_csv(path: &std::path::Path, log: &[Rx], sys: u8, truth: [f64; 2]) {
    use std::fmt::Write as _;
    let mut out =
        String::from("t,source,north,east,heading_err_deg,speed_err_mps,roll_deg,pitch_deg,yaw_deg,vn,ve\n");
    let (mut att, mut vel) = ((f64::NAN, f64::NAN, f64::NAN), (f64::NAN, f64::NAN));
    for r in log.iter().filter(|r| r.sys == sys) {
        let w = match &r.msg {
            Msg::ATTITUDE(a) => {
                att = (a.roll as f64, a.pitch as f64, a.yaw as f64);
                None
            }
            Msg::LOCAL_POSITION_NED(p) => {
                vel = (p.vx as f64, p.vy as f64);
                None
            }
            Msg::WIND_COV(w) if r.comp == 191 => Some(("ours", w.wind_x as f64, w.wind_y as f64)),
            Msg::WIND(w) if r.comp != 191 => {
                let t = (w.direction as f64 + 180.0).to_radians();
                Some(("autopilot", w.speed as f64 * t.cos(), w.speed as f64 * t.sin()))
            }
            _ => None,
        };
        if let Some((src, n, e)) = w {
            let he = heading_error((n, e), (truth[0], truth[1]));
            let se = n.hypot(e) - truth[0].hypot(truth[1]);
            let _ = writeln!(
                out,
                "{:.3},{src},{n:.3},{e:.3},{he:.2},{se:.3},{:.1},{:.1},{:.1},{:.2},{:.2}",
                r.t,
                att.0.to_degrees(),
                att.1.to_degrees(),
                att.2.to_degrees(),
                vel.0,
                vel.1
            );
        }
    }
    let _ = std::fs::write(path, out);
}
