//! The ground-station side: WIND_COV and NAMED_VALUE_FLOAT from any sender,
//! a line per update (`flowshadow monitor`, and the demo's monitor).

use crate::link::codec::{self, Incoming};
use crate::link::{Raw, Transport};
use crate::service::CancellationToken;
use nalgebra::Vector2;

/// One line for a frame worth showing.
pub fn describe(raw: &Raw) -> Option<String> {
    let (sys, comp) = (raw.system_id(), raw.component_id());
    match codec::decode(raw) {
        Incoming::WindCov(w) => {
            let v = Vector2::new(w.wind_x as f64, w.wind_y as f64);
            if !(v.x.is_finite() && v.y.is_finite()) {
                return Some(format!("[{sys}:{comp}] WIND_COV: wind unknown (NaN)"));
            }
            Some(format!(
                "[{sys}:{comp}] WIND_COV t={:.2}s  {:.2} m/s toward {:.0} deg, from {:.0} deg  (N {:+.2} E {:+.2}, var {:.2}, acc {:.2}, alt {})",
                w.time_usec as f64 / 1e6,
                v.norm(),
                crate::core::frames::toward_deg(&v).rem_euclid(360.0),
                crate::core::frames::from_deg(&v),
                v.x,
                v.y,
                w.var_horiz,
                w.horiz_accuracy,
                if w.wind_alt.is_finite() { format!("{:.1} m", w.wind_alt) } else { "NaN".into() }
            ))
        }
        Incoming::NamedValue { name, value } => {
            Some(format!("[{sys}:{comp}] NAMED_VALUE_FLOAT {name} = {value:.3}"))
        }
        Incoming::ArduWind { from_deg, speed } => Some(format!(
            "[{sys}:{comp}] WIND (ArduPilot): {speed:.2} m/s from {from_deg:.0} deg"
        )),
        Incoming::StatusText(t) => Some(format!("[{sys}:{comp}] STATUSTEXT {t}")),
        _ => None,
    }
}

/// Print what arrives on `link` until shutdown, sending a ground-station
/// HEARTBEAT every second (so that `udpout:` peers learn where we are).
pub async fn run<T: Transport>(
    link: T,
    shutdown: CancellationToken,
    mut print: impl FnMut(&str),
) -> Result<(), crate::link::LinkError> {
    use crate::link::dialect;
    let hb = crate::link::Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
        mavtype: dialect::MavType::MAV_TYPE_GCS,
        autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_INVALID,
        mavlink_version: 3,
        ..Default::default()
    });
    let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
    let mut seq = 0u8;
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(()),
            _ = tick.tick() => {
                seq = seq.wrapping_add(1);
                let h = mavlink::MavHeader { system_id: 255, component_id: 190, sequence: seq };
                link.send(&codec::encode(h, &hb)).await?;
            }
            r = link.recv() => {
                if let Some(line) = describe(&r?) {
                    print(&line);
                }
            }
        }
    }
}
