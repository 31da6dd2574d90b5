//! What the service says in STATUSTEXT, and how often: the texts of a
//! method change, a change of the telemetry's state and a whisker found
//! faulty, each within STATUSTEXT's 50 characters, and the token bucket
//! that limits the first two.

use super::core::{InUse, TelemetryState};
use crate::link::dialect::MavSeverity;

/// The STATUSTEXT of a whisker found faulty, within STATUSTEXT's 50
/// characters: `flowshadow: whisker 2 turned ~17 deg, left out`, `...
/// gain -31 %, left out`, `... offset ~6 %, left out` (the log line says
/// more, and what to do: re-calibrate).
pub fn faulty_text(id: u32, fault: &crate::core::fault::Fault) -> String {
    format!("flowshadow: whisker {id} {}, left out", fault.kind.short())
}

/// The STATUSTEXT of a change of method, and its severity: the blind ones
/// and those carried on after a loss of the velocity are WARNINGs.
pub fn method_text(to: InUse, reason: &str) -> (MavSeverity, String) {
    match to {
        InUse::Method2 => (
            MavSeverity::MAV_SEVERITY_WARNING,
            format!("flowshadow: {reason}, Method 2 (blind)"),
        ),
        InUse::Fit2 => (
            MavSeverity::MAV_SEVERITY_WARNING,
            format!("flowshadow: {reason}, fit2 (blind)"),
        ),
        // The velocity lost after it served: the wind carried on from the
        // last state.
        InUse::Track2 => (
            MavSeverity::MAV_SEVERITY_WARNING,
            "flowshadow: velocity lost, wind tracked (track2)".to_string(),
        ),
        InUse::Held => (
            MavSeverity::MAV_SEVERITY_WARNING,
            "flowshadow: velocity lost, wind held".to_string(),
        ),
        m => (
            MavSeverity::MAV_SEVERITY_INFO,
            format!("flowshadow: {reason}, wind by {}", m.name()),
        ),
    }
}

/// Method changes are said at once up to this many in a row; then one per
/// [`METHOD_TEXT_EVERY_US`] (a token bucket). The newest held back goes out
/// when a token is due, unless the method is back to the one last said.
/// The telemetry's changes ([`telemetry_text`]) are limited the same way,
/// with a bucket of their own.
pub const METHOD_TEXT_BURST: f64 = 3.0;
/// See [`METHOD_TEXT_BURST`], us.
pub const METHOD_TEXT_EVERY_US: u64 = 10_000_000;

/// The STATUSTEXT for a change of the telemetry's state
/// ([`CoreEvent::Telemetry`]), and its severity: a loss is a WARNING, the
/// way back INFO. Each fits STATUSTEXT's 50 characters.
pub fn telemetry_text(state: TelemetryState) -> (MavSeverity, &'static str) {
    match state {
        TelemetryState::Fresh => (MavSeverity::MAV_SEVERITY_INFO, "flowshadow: telemetry back"),
        TelemetryState::VelocityLost => (
            MavSeverity::MAV_SEVERITY_WARNING,
            "flowshadow: velocity lost, attitude fresh",
        ),
        TelemetryState::Lost => (MavSeverity::MAV_SEVERITY_WARNING, "flowshadow: telemetry lost"),
    }
}

/// The STATUSTEXT for the GNSS fix lost (a WARNING: the autopilot's
/// velocity is not used from then on) or back (INFO); limited with the
/// telemetry's texts.
pub fn gnss_text(lost: bool) -> (MavSeverity, &'static str) {
    if lost {
        (
            MavSeverity::MAV_SEVERITY_WARNING,
            "flowshadow: GNSS fix lost, velocity unused",
        )
    } else {
        (MavSeverity::MAV_SEVERITY_INFO, "flowshadow: GNSS fix back")
    }
}

/// The STATUSTEXT, once per boot, when velocities come but no GPS word
/// (GPS_RAW_INT, GPS2_RAW) ever has though it was asked for: a GNSS loss
/// would go unseen, its dead-reckoned velocity taken as measured.
pub const GNSS_UNSEEN_TEXT: &str = "flowshadow: no GPS_RAW_INT, GNSS loss unseen";

/// One kind of STATUSTEXT under a rate limit ([`METHOD_TEXT_BURST`]): the
/// text last sent, the newest one held back, and the limit's tokens (with
/// when they were counted).
#[derive(Debug)]
pub(super) struct Limited {
    pub(super) said: Option<String>,
    pub(super) pending: Option<(MavSeverity, String)>,
    pub(super) tokens: (u64, f64),
}

impl Limited {
    pub(super) fn new() -> Self {
        Self {
            said: None,
            pending: None,
            tokens: (0, METHOD_TEXT_BURST),
        }
    }

    /// What to send at `now_us`, if anything: the pending text, when the
    /// tokens allow and it is not the one last sent.
    pub(super) fn due(&mut self, now_us: u64) -> Option<(MavSeverity, String)> {
        let (at, tokens) = self.tokens;
        let tokens =
            (tokens + now_us.saturating_sub(at) as f64 / METHOD_TEXT_EVERY_US as f64).min(METHOD_TEXT_BURST);
        self.tokens = (now_us, tokens);
        let (sev, text) = self.pending.take()?;
        if self.said.as_ref() == Some(&text) {
            // Back to what was last said: nothing new to say.
            None
        } else if tokens >= 1.0 {
            self.said = Some(text.clone());
            self.tokens.1 -= 1.0;
            Some((sev, text))
        } else {
            self.pending = Some((sev, text));
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::fault::{Fault, FaultKind};

    /// Every kind's STATUSTEXT fits MAVLink's 50 characters, at its largest.
    #[test]
    fn faulty_texts_fit_a_statustext() {
        for kind in [
            FaultKind::Turned(-179.6),
            FaultKind::Gain(9.99),
            FaultKind::Gain(0.01),
            FaultKind::Offset(nalgebra::Vector2::new(9.0, 0.0)),
        ] {
            let f = Fault {
                index: 0,
                kind,
                chi2: 1e9,
            };
            let t = faulty_text(254, &f);
            assert!(t.len() <= 50, "{t} ({} characters)", t.len());
        }
        let f = Fault {
            index: 1,
            kind: FaultKind::Turned(16.8),
            chi2: 40.0,
        };
        assert_eq!(
            faulty_text(2, &f),
            "flowshadow: whisker 2 turned ~17 deg, left out"
        );
    }

    /// The telemetry's STATUSTEXTs: distinct, within 50 characters, a loss
    /// a WARNING and the way back INFO.
    #[test]
    fn telemetry_texts_fit_a_statustext() {
        use MavSeverity::{MAV_SEVERITY_INFO as INFO, MAV_SEVERITY_WARNING as WARNING};
        let all = [
            TelemetryState::Fresh,
            TelemetryState::VelocityLost,
            TelemetryState::Lost,
        ]
        .map(telemetry_text);
        assert_eq!(
            all,
            [
                (INFO, "flowshadow: telemetry back"),
                (WARNING, "flowshadow: velocity lost, attitude fresh"),
                (WARNING, "flowshadow: telemetry lost"),
            ]
        );
        assert_eq!(
            [true, false].map(gnss_text),
            [
                (WARNING, "flowshadow: GNSS fix lost, velocity unused"),
                (INFO, "flowshadow: GNSS fix back"),
            ]
        );
        for (_, t) in all.into_iter().chain([true, false].map(gnss_text)) {
            assert!(t.len() <= 50, "{t} ({} characters)", t.len());
        }
        assert!(GNSS_UNSEEN_TEXT.len() <= 50);
    }

    /// A rate-limited kind: three at once, then one per 10 s; the newest
    /// held back goes out when due, unless it is what was last said.
    #[test]
    fn limited_texts_burst_then_wait() {
        let mut l = Limited::new();
        let say = |l: &mut Limited, t_s: f64, text: Option<&str>| {
            if let Some(text) = text {
                l.pending = Some((MavSeverity::MAV_SEVERITY_INFO, text.to_string()));
            }
            l.due((t_s * 1e6) as u64).map(|x| x.1)
        };
        assert_eq!(say(&mut l, 0.0, Some("a")).as_deref(), Some("a"));
        assert_eq!(say(&mut l, 1.0, Some("b")).as_deref(), Some("b"));
        assert_eq!(say(&mut l, 2.0, Some("a")).as_deref(), Some("a"));
        // Out of tokens: held, replaced by a newer one, sent when due.
        assert_eq!(say(&mut l, 3.0, Some("b")), None);
        assert_eq!(say(&mut l, 4.0, Some("c")), None);
        assert_eq!(say(&mut l, 9.0, None), None);
        assert_eq!(say(&mut l, 10.5, None).as_deref(), Some("c"));
        // Held, then back to what was last said: dropped.
        assert_eq!(say(&mut l, 11.0, Some("a")), None);
        assert_eq!(say(&mut l, 12.0, Some("c")), None);
        assert_eq!(say(&mut l, 30.0, None), None);
    }
}
