//! What comes in from the link: which sender is the autopilot, what is
//! dropped (another vehicle's telemetry, an impossible field), commands
//! answered, acknowledgements, a reboot, and the telemetry handed to the
//! core and to the vehicle view.

use super::Engine;
use crate::link::codec::{self, AutopilotKind, Incoming};
use crate::link::Raw;
use crate::service::telemetry::VehicleState;

/// The fastest ground speed taken as real, m/s.
const MAX_SPEED_MPS: f64 = 150.0;

/// Why a telemetry message cannot be true: a non-finite field, an angle
/// outside +-2 pi, a speed over 150 m/s.
fn impossible(msg: &Incoming) -> Option<&'static str> {
    let tau = std::f64::consts::TAU;
    match msg {
        Incoming::Attitude(a) => {
            let ok = [a.roll, a.pitch, a.yaw]
                .iter()
                .all(|x| x.is_finite() && x.abs() <= tau);
            (!ok).then_some("an attitude angle not finite or outside +-2 pi")
        }
        Incoming::LocalVelocity(v) | Incoming::GlobalPosition { v_ned: v, .. } => {
            let ok = v.iter().all(|x| x.is_finite()) && v.norm() <= MAX_SPEED_MPS;
            (!ok).then_some("a velocity not finite or over 150 m/s")
        }
        _ => None,
    }
}

impl Engine {
    /// A frame arrived from the link at `t_us`.
    pub fn on_raw(&mut self, t_us: u64, raw: &Raw) {
        let msg = codec::decode(raw);
        let from = (raw.system_id() as u8, raw.component_id());
        self.snapshot.send_modify(|s| s.frames_in += 1);
        if let Incoming::Autopilot { kind, armed, .. } = &msg {
            if self.autopilot.is_none() && self.wanted(from) {
                self.hold(from, *kind);
            }
            if self.autopilot.is_some_and(|a| (a.0, a.1) == from) {
                let now = self.clock.now_us();
                if let Some(why) = self.refined.as_mut().and_then(|r| r.on_heartbeat(*armed, now)) {
                    self.save_refined(why);
                }
            }
        }
        if let Incoming::Command {
            command,
            target_system,
            target_component,
        } = msg
        {
            // For us: answered, whoever asks (we support none).
            let ours = target_component == self.component_id
                && (target_system == 0 || Some(target_system) == self.system_id);
            if ours && self.system_id.is_some() {
                let h = self.header();
                self.send_raw(codec::command_ack(
                    h,
                    command,
                    codec::RESULT_UNSUPPORTED,
                    from.0,
                    from.1,
                ));
                self.snapshot.send_modify(|s| s.commands_answered += 1);
            }
            return;
        }
        let from_target = self.autopilot.is_some_and(|a| (a.0, a.1) == from);
        let counts = matches!(
            msg,
            Incoming::Autopilot { .. }
                | Incoming::Attitude(_)
                | Incoming::LocalVelocity(_)
                | Incoming::GlobalPosition { .. }
                | Incoming::NavStatus { .. }
                | Incoming::SimState { .. }
                | Incoming::CommandAck { .. }
        );
        if counts && !from_target {
            // Another vehicle, a camera, a second autopilot on a merged
            // link: its telemetry must not steer our wind.
            self.snapshot.send_modify(|s| s.ignored_from_others += 1);
            let text = match self.autopilot {
                Some((sys, comp, _)) => format!(
                    "ignoring system {}, component {}: the autopilot is system {sys}, component {comp}",
                    from.0, from.1
                ),
                None => format!(
                    "ignoring telemetry from system {}, component {} until an autopilot's HEARTBEAT",
                    from.0, from.1
                ),
            };
            self.warn_once(&text);
            return;
        }
        if let Some(why) = impossible(&msg) {
            // Dropped before the history: a corrupted or buggy sender must
            // not steer the wind.
            self.snapshot.send_modify(|s| s.telemetry_rejected += 1);
            self.warn_once(&format!("dropping telemetry with {why}"));
            return;
        }
        self.requests.seen(raw.message_id(), t_us);
        if let Incoming::CommandAck {
            command,
            result,
            component,
            ..
        } = &msg
        {
            self.on_ack(*command, *result, *component);
        }
        if let Incoming::Attitude(_) = msg {
            // time_boot_ms, the first field (MAVLink 2 trims only trailing
            // zeros).
            let p = raw.payload();
            let b = |i: usize| p.get(i).copied().unwrap_or(0);
            let ms = u32::from_le_bytes([b(0), b(1), b(2), b(3)]);
            if self.last_boot_ms.is_some_and(|l| ms.saturating_add(1000) < l) {
                // Rebooted: what came before is another flight's.
                self.core.reset_telemetry();
                tracing::warn!(
                    "the autopilot rebooted (ATTITUDE time_boot_ms {} -> {ms}): its telemetry history cleared{}",
                    self.last_boot_ms.unwrap_or(0),
                    if self.core.telemetry().gnss_lost() {
                        "; the GNSS fix stays lost until a receiver says a 3D fix"
                    } else {
                        ""
                    }
                );
                // A rebooted autopilot forgets the message intervals asked.
                self.requests.rebooted();
                self.snapshot.send_modify(|s| s.autopilot_reboots += 1);
            }
            self.last_boot_ms = Some(ms);
        }
        self.core.on_incoming(t_us, &msg);
        match msg {
            Incoming::SimState { attitude, v_ned }
                if self.follow_sim_state && attitude.is_finite() && v_ned.iter().all(|x| x.is_finite()) =>
            {
                self.last_sim_state_us = Some(t_us);
                self.state.send_replace(Some(VehicleState {
                    attitude,
                    v_ned,
                    alt_amsl_m: self.core.telemetry().at(t_us).and_then(|s| s.alt_amsl_m),
                    newest_us: t_us,
                }));
            }
            Incoming::Attitude(_) | Incoming::LocalVelocity(_) | Incoming::GlobalPosition { .. }
                if !self.sim_state_fresh(t_us) =>
            {
                self.state.send_replace(self.core.telemetry().at(t_us));
            }
            _ => {}
        }
    }

    /// The simulator's truth arrived in the last half second: the simulated array
    /// follows it, not the telemetry.
    fn sim_state_fresh(&self, t_us: u64) -> bool {
        self.last_sim_state_us
            .is_some_and(|t| t_us.saturating_sub(t) <= 500_000)
    }

    /// Whether `from` may be taken for the autopilot (`[link]
    /// target_system` / `target_component`, 0 = any).
    fn wanted(&self, from: (u8, u8)) -> bool {
        (self.target.0 == 0 || self.target.0 == from.0) && (self.target.1 == 0 || self.target.1 == from.1)
    }

    /// Take `from` for the autopilot, for the rest of the run.
    fn hold(&mut self, (system, component): (u8, u8), kind: AutopilotKind) {
        let names = match self.wind_messages.resolve(Some(kind)) {
            (true, true) => "WIND_COV and WIND",
            (true, false) => "WIND_COV",
            (false, _) => "WIND",
        };
        tracing::info!(
            "autopilot: {} at system {system}, component {component}, held for the run; sending {names} ([output] wind_messages = {})",
            kind.name(),
            self.wind_messages.name()
        );
        self.autopilot = Some((system, component, kind));
        if self.system_id.is_none() {
            self.system_id = Some(system);
        }
        for m in std::mem::take(&mut self.held_back) {
            self.send(&m);
        }
        let a = self.autopilot;
        self.snapshot.send_modify(|s| s.autopilot = a);
    }

    fn on_ack(&mut self, command: u16, result: u8, component: u8) {
        match command {
            codec::CMD_SET_MESSAGE_INTERVAL if result != 0 => {
                self.requests.refused();
                self.warn_once(&format!(
                    "the autopilot refused SET_MESSAGE_INTERVAL ({}): not asking again; set its stream rates (SRn_*, MAV_n_RATE)",
                    codec::result_name(result)
                ));
            }
            codec::CMD_EXTERNAL_WIND_ESTIMATE => {
                // Each kind of answer logged once (the command repeats).
                let text = format!(
                    "MAV_CMD_EXTERNAL_WIND_ESTIMATE: COMMAND_ACK {} from component {component}",
                    codec::result_name(result)
                );
                if self.warned.insert(text.clone()) {
                    tracing::info!("{text}");
                }
                // PX4 answers twice: ACCEPTED from EKF2, UNSUPPORTED from
                // Commander. Any ACCEPTED settles it.
                self.external_pending.on_ack(result);
            }
            _ => {}
        }
    }
}
