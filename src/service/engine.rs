//! The engine task: the core, the identity, and the schedule of what we send.

use super::core::{Core, CoreEvent, InUse, WindEstimate};
use super::requests::{Requests, GNSS_UNSEEN_AFTER_US};
pub use super::texts::{
    faulty_text, gnss_text, method_text, telemetry_text, METHOD_TEXT_BURST, METHOD_TEXT_EVERY_US,
};
use super::texts::{Limited, GNSS_UNSEEN_TEXT};
use super::whiskers::{Level, LiveWatch};
use super::{CancellationToken, Clock};
use crate::core::pipeline::Frame;
use crate::io::config::Config;
use crate::link::codec::{self, AutopilotKind, WindOut};
use crate::link::{dialect::MavSeverity, Msg, Raw};
use crate::sensor::stuck::{StuckChange, StuckWatch};
use crate::service::telemetry::VehicleState;
use mavlink::MavHeader;
use std::collections::HashSet;
use tokio::sync::{mpsc, watch};

mod incoming;

/// What the engine shows the rest of the process (demo, tests, bench).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// The array has sent no frame for [`ARRAY_SILENT_US`] (a dead or
    /// unplugged source): HEARTBEAT says MAV_STATE_CRITICAL.
    pub array_down: bool,
    /// The newest estimate.
    pub estimate: Option<WindEstimate>,
    /// The newest WIND_COV content sent.
    pub wind: Option<WindOut>,
    /// WIND_COVs sent.
    pub wind_covs: u64,
    /// The method in use.
    pub in_use: Option<InUse>,
    /// The autopilot: (system, component, kind).
    pub autopilot: Option<(u8, u8, AutopilotKind)>,
    /// Frames received from the link.
    pub frames_in: u64,
    /// Array frames processed.
    pub array_frames: u64,
    /// SET_MESSAGE_INTERVAL requests sent.
    pub interval_requests: u64,
    /// Heartbeats, telemetry and ACKs ignored: not from the autopilot held.
    pub ignored_from_others: u64,
    /// Reboots of the autopilot seen (its ATTITUDE's time_boot_ms went back
    /// by more than a second): each cleared its telemetry history.
    pub autopilot_reboots: u64,
    /// Commands to our component answered (COMMAND_ACK UNSUPPORTED).
    pub commands_answered: u64,
    /// Telemetry dropped for a non-finite or impossible field.
    pub telemetry_rejected: u64,
    /// The ids of the whiskers sitting out now because their reading has
    /// not changed for `[sensor] stuck_after_s` (see
    /// [`crate::sensor::stuck`]).
    pub whiskers_stuck: Vec<u32>,
    /// The ids of the whiskers left out for the rest of the run because
    /// they read what the others do not explain (turned, their gain or
    /// offset changed: `[sensor] fault_watch`, see [`crate::core::fault`]).
    pub whiskers_faulty: Vec<u32>,
    /// STATUSTEXTs sent.
    pub statustexts: Vec<String>,
    /// Stretches the live refinement learnt from (`[calibration]
    /// refine_in_flight`), and times the calibration in use moved.
    pub refine_updates: u64,
    /// See [`Snapshot::refine_updates`].
    pub refine_applied: u64,
    /// Refined calibrations written.
    pub refined_saves: u64,
    /// Latency of each WIND_COV from the acquisition of the frame it
    /// carries, us (the newest few hundred).
    pub latencies_us: Vec<u64>,
}

/// The engine.
pub struct Engine {
    core: Core,
    clock: Clock,
    out: mpsc::Sender<Raw>,
    snapshot: watch::Sender<Snapshot>,
    state: watch::Sender<Option<VehicleState>>,
    system_id: Option<u8>,
    component_id: u8,
    autopilot: Option<(u8, u8, AutopilotKind)>,
    /// `[link] target_system`, `target_component` (0 = any).
    target: (u8, u8),
    /// What to ask the autopilot to stream, and when.
    requests: Requests,
    /// The simulated array follows the autopilot simulator's truth
    /// (SIM_STATE, HIL_STATE_QUATERNION) while it arrives (source `sim`, `[sim]
    /// follow_sim_state`; ArduPilot SITL, PX4 SIH): after a GNSS loss the
    /// autopilot's own velocity is dead-reckoned, or not used at all, and
    /// the simulated whiskers must still feel the motion.
    follow_sim_state: bool,
    /// When the simulator's truth last arrived, us.
    last_sim_state_us: Option<u64>,
    seq: u8,
    wind_period_us: u64,
    last_wind_us: Option<u64>,
    /// `[output] velocity_aid`: its period and when it last went out.
    aid_period_us: Option<u64>,
    last_aid_us: Option<u64>,
    named_values: bool,
    wind_messages: crate::io::config::WindMessages,
    external_wind: bool,
    external_period_us: u64,
    last_external_us: Option<u64>,
    external_pending: super::external::Pending,
    warned: HashSet<String>,
    /// The method STATUSTEXTs, rate limited.
    method_text: Limited,
    /// The telemetry-state STATUSTEXTs ([`telemetry_text`]), limited as
    /// the method's are, with their own tokens.
    telemetry_text: Limited,
    /// The GNSS STATUSTEXTs ([`gnss_text`]), with tokens of their own: said
    /// in the same instant as the telemetry's.
    gnss_text: Limited,
    /// The link is `udpout`/`udpbcast`: its peer may wait to hear from us
    /// before it sends, so heartbeats go out before the autopilot is heard.
    wake_up: bool,
    /// When the last array frame came, and whether the array is down.
    last_frame_us: Option<u64>,
    array_down: bool,
    /// The autopilot's newest ATTITUDE time_boot_ms (a reboot sends it back).
    last_boot_ms: Option<u32>,
    /// What was to go out before our system id was known (the autopilot's,
    /// with `[link] system_id = 0`): sent once it is, the oldest dropped
    /// past [`HELD_BACK`].
    held_back: std::collections::VecDeque<Msg>,
    /// Whiskers stuck at one reading sit out of the frames.
    stuck: StuckWatch,
    stuck_changes: Vec<StuckChange>,
    /// The whiskers in use, said when they drop to two or fewer.
    live: LiveWatch,
    frame_buf: Frame,
    whisker_ids: Vec<u32>,
    /// Sees every frame taken in (`run --record-array`).
    array_tap: Option<Box<dyn super::recorder::FrameTap>>,
    /// Writes the calibration refined in flight.
    refined: Option<super::refined::RefinedSaver>,
}

/// No array frame for this long, us: the array is down (HEARTBEAT
/// MAV_STATE_CRITICAL, a STATUSTEXT) until frames come again.
pub const ARRAY_SILENT_US: u64 = 1_000_000;
/// Before the first frame the HEARTBEAT says MAV_STATE_BOOT, for this long
/// (a serial bridge's hello, the first I2C cycle), us; then the array is down.
pub const ARRAY_BOOT_US: u64 = 3_000_000;

/// Messages kept while our system id is not known yet.
pub const HELD_BACK: usize = 16;

impl Engine {
    /// An engine over a core.
    pub fn new(
        config: &Config,
        core: Core,
        clock: Clock,
        out: mpsc::Sender<Raw>,
    ) -> (
        Self,
        watch::Receiver<Snapshot>,
        watch::Receiver<Option<VehicleState>>,
    ) {
        let (snapshot, snap_rx) = watch::channel(Snapshot::default());
        let (state, state_rx) = watch::channel(None);
        let l = &config.file.link;
        let s = &config.file.service;
        let follow_sim_state =
            config.file.source.kind == crate::io::config::SourceKind::Sim && config.file.sim.follow_sim_state;
        let refined = core
            .refining()
            .and_then(|_| super::refined::RefinedSaver::new(config));
        let e = Self {
            refined,
            core,
            clock,
            out,
            snapshot,
            state,
            system_id: (l.system_id != 0).then_some(l.system_id),
            component_id: l.component_id,
            autopilot: None,
            target: (l.target_system, l.target_component),
            requests: Requests::new((1e6 / l.stream_hz) as f32, follow_sim_state),
            follow_sim_state,
            last_sim_state_us: None,
            seq: 0,
            wind_period_us: (1e6 / s.wind_cov_hz) as u64,
            last_wind_us: None,
            aid_period_us: config
                .file
                .output
                .velocity_aid
                .then(|| (1e6 / config.file.output.velocity_aid_hz) as u64),
            last_aid_us: None,
            named_values: s.named_values,
            wind_messages: config.file.output.wind_messages,
            external_wind: s.external_wind,
            external_period_us: (1e6 / s.external_wind_hz) as u64,
            last_external_us: None,
            external_pending: Default::default(),
            warned: HashSet::new(),
            method_text: Limited::new(),
            telemetry_text: Limited::new(),
            gnss_text: Limited::new(),
            wake_up: l.connect.starts_with("udpout:") || l.connect.starts_with("udpbcast:"),
            held_back: std::collections::VecDeque::new(),
            last_frame_us: None,
            array_down: false,
            last_boot_ms: None,
            stuck: StuckWatch::new((config.file.sensor.stuck_after_s * 1e6).round() as u64),
            stuck_changes: vec![],
            live: LiveWatch::new(config.geometry.len()),
            frame_buf: Frame::new(config.geometry.len()),
            whisker_ids: config.geometry.whiskers().iter().map(|w| w.id).collect(),
            array_tap: None,
        };
        (e, snap_rx, state_rx)
    }

    fn header(&mut self) -> MavHeader {
        self.seq = self.seq.wrapping_add(1);
        MavHeader {
            system_id: self.system_id.unwrap_or(0) as u32,
            component_id: self.component_id,
            sequence: self.seq,
        }
    }

    fn send(&mut self, msg: &Msg) {
        if self.system_id.is_none() {
            // Nothing goes out under a guessed system id: kept until the
            // autopilot's is known. (Heartbeats are not kept; see
            // `heartbeat`.)
            if !matches!(msg, Msg::HEARTBEAT(_)) {
                if self.held_back.len() == HELD_BACK {
                    self.held_back.pop_front();
                }
                self.held_back.push_back(msg.clone());
            }
            return;
        }
        let raw = codec::encode(self.header(), msg);
        self.send_raw(raw);
    }

    fn send_raw(&mut self, raw: Raw) {
        if self.out.try_send(raw).is_err() {
            self.warn_once("link queue full: a message was dropped");
        }
    }

    fn warn_once(&mut self, text: &str) {
        if self.warned.insert(text.to_string()) {
            tracing::warn!("{text}");
        }
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        tracing::info!("STATUSTEXT: {text}");
        self.send(&codec::statustext(severity, text));
        let t = text.to_string();
        self.snapshot.send_modify(|s| {
            // The newest 64: a long flight's list must not grow for ever.
            if s.statustexts.len() >= 64 {
                s.statustexts.remove(0);
            }
            s.statustexts.push(t)
        });
    }

    /// Send the pending GNSS, telemetry and method STATUSTEXTs (in that order:
    /// the telemetry's change explains the method's) as their rate limits
    /// allow.
    fn say_limited(&mut self) {
        let now = self.clock.now_us();
        for (sev, text) in [
            self.gnss_text.due(now),
            self.telemetry_text.due(now),
            self.method_text.due(now),
        ]
        .into_iter()
        .flatten()
        {
            self.statustext(sev, &text);
        }
    }

    /// An array frame from the source.
    pub fn on_frame(&mut self, frame: &Frame) {
        // A frame in which no whisker gave a sample (every one dead) is no
        // reading of the array: the array stays down.
        let live = frame.samples.iter().any(Option::is_some);
        if live {
            self.last_frame_us = Some(self.clock.now_us());
        }
        if live && self.array_down {
            self.array_down = false;
            self.snapshot.send_modify(|s| s.array_down = false);
            self.statustext(MavSeverity::MAV_SEVERITY_INFO, "flowshadow: array frames back");
        }
        let mut f = std::mem::replace(&mut self.frame_buf, Frame::new(0));
        f.clone_from(frame);
        self.stuck.observe(&mut f, &mut self.stuck_changes);
        self.core.leave_out_faulty(&mut f);
        let in_use = f.samples.iter().filter(|s| s.is_some()).count();
        let est = self.core.on_frame(&f);
        self.frame_buf = f;
        self.say_stuck();
        if let Some((level, n)) = self.live.observe(in_use, self.clock.now_us()) {
            let sev = match level {
                Level::Enough => MavSeverity::MAV_SEVERITY_INFO,
                _ => MavSeverity::MAV_SEVERITY_WARNING,
            };
            self.statustext(sev, &LiveWatch::text(level, n));
        }
        for ev in self.core.take_events() {
            match ev {
                CoreEvent::Method { to, reason } => {
                    let (sev, text) = method_text(to, reason);
                    self.method_text.pending = Some((sev, text));
                    self.say_limited();
                }
                CoreEvent::Telemetry(state) => {
                    let (sev, text) = telemetry_text(state);
                    tracing::info!("telemetry {}", state.name());
                    self.telemetry_text.pending = Some((sev, text.to_string()));
                    self.say_limited();
                }
                CoreEvent::Tilt => self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "flowshadow: tilt over 60 deg, no wind",
                ),
                CoreEvent::PastRange { speed_mps, limit_mps } => self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("flowshadow: airflow {speed_mps:.1} m/s > {limit_mps:.1}, no wind"),
                ),
                CoreEvent::InRange => self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "flowshadow: airflow back in range",
                ),
                CoreEvent::Faulty(fault) => self.say_faulty(&fault),
                CoreEvent::Gnss { lost } => {
                    let (sev, text) = gnss_text(lost);
                    tracing::info!("{text}");
                    self.gnss_text.pending = Some((sev, text.to_string()));
                    self.say_limited();
                }
            }
        }
        let now = self.clock.now_us();
        let in_use = self.core.in_use();
        self.snapshot.send_modify(|s| {
            s.array_frames += 1;
            s.in_use = in_use;
            if est.is_some() {
                s.estimate = est;
            }
        });
        let Some(e) = est else { return };
        self.send_velocity_aid(now, e.time_us);
        let due = self
            .last_wind_us
            .is_none_or(|l| now + 1000 >= l + self.wind_period_us);
        if !due {
            return;
        }
        let Some(w) = self.core.wind_out(e.time_us) else {
            return;
        };
        self.last_wind_us = Some(now);
        let (cov, wind) = self.wind_messages.resolve(self.autopilot.map(|a| a.2));
        if cov {
            self.send(&codec::wind_cov(&w));
        }
        if wind {
            self.send(&codec::ardupilot_wind(&w));
        }
        if self.named_values {
            let ms = (e.time_us / 1000) as u32;
            let nan = f32::NAN;
            let p1 = e.phi1_deg.map(|v| v as f32).unwrap_or(nan);
            let p2 = e.phi2_deg.map(|v| v as f32).unwrap_or(nan);
            self.send(&codec::named_value("FS_PHI1", p1, ms));
            self.send(&codec::named_value("FS_PHI2", p2, ms));
            self.send(&codec::named_value("FS_METHOD", e.method.code(), ms));
            // The wind itself, for a ground station to plot beside the
            // autopilot's: where it comes FROM (deg) and its speed (m/s).
            let ne = nalgebra::Vector2::new(w.north, w.east);
            self.send(&codec::named_value(
                "FS_WDIR",
                crate::core::frames::from_deg(&ne) as f32,
                ms,
            ));
            self.send(&codec::named_value("FS_WSPD", ne.norm() as f32, ms));
        }
        let latency = self.clock.now_us().saturating_sub(frame.time_us);
        self.snapshot.send_modify(|s| {
            s.wind = Some(w);
            s.wind_covs += 1;
            if s.latencies_us.len() >= 4096 {
                s.latencies_us.drain(..2048);
            }
            s.latencies_us.push(latency);
        });
    }

    /// Write the calibration refined in flight (`why`: disarmed,
    /// periodic, shutdown), and say so.
    fn save_refined(&mut self, why: &str) {
        let now = self.clock.now_us();
        let faulty: Vec<u32> = (0..self.whisker_ids.len())
            .filter(|&i| self.core.is_faulty(i))
            .map(|i| self.whisker_ids[i])
            .collect();
        let (Some(saver), Some(refining)) = (self.refined.as_mut(), self.core.refining()) else {
            return;
        };
        match saver.save(refining, why, now, &faulty) {
            Ok(true) => {
                tracing::info!("refined calibration saved to {} ({why})", saver.path().display());
                let saves = saver.saves();
                self.snapshot.send_modify(|s| s.refined_saves = saves);
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, super::refined::SAVED_TEXT);
            }
            Ok(false) => tracing::debug!("refined calibration: nothing new to save ({why})"),
            Err(e) => {
                tracing::error!(
                    "refined calibration NOT saved to {} ({why}): {e}",
                    saver.path().display()
                );
                self.statustext(MavSeverity::MAV_SEVERITY_WARNING, super::refined::NOT_SAVED_TEXT);
            }
        }
    }

    /// Once a second: streams, the external wind estimate.
    pub fn housekeeping(&mut self) {
        self.say_limited();
        let now = self.clock.now_us();
        if let Some(why) = self.refined.as_ref().and_then(|r| r.due(now)) {
            self.save_refined(why);
        }
        if let Some(r) = self.core.refining() {
            let st = r.stats();
            self.snapshot.send_modify(|s| {
                s.refine_updates = st.updates;
                s.refine_applied = st.applied;
            });
        }
        if let Some((sys, comp, kind)) = self.autopilot {
            let due = self
                .requests
                .due(now, kind, self.core.telemetry().gnss_unwatched());
            if due.gnss_unseen {
                tracing::warn!(
                    "no GPS_RAW_INT from the autopilot {} s after asking: a GNSS loss would go unseen and its dead-reckoned velocity be taken as measured; stream GPS_RAW_INT to the companion (ArduPilot SRn_EXT_STAT, PX4 mavlink stream), or set [service] velocity_needs_gnss = false if the velocity does not come from GNSS",
                    GNSS_UNSEEN_AFTER_US / 1_000_000
                );
                self.statustext(MavSeverity::MAV_SEVERITY_WARNING, GNSS_UNSEEN_TEXT);
            }
            for (id, interval) in due.asks {
                self.send(&codec::set_message_interval(sys, comp, id, interval));
                self.snapshot.send_modify(|s| s.interval_requests += 1);
            }
            if self.external_wind {
                self.external(now, sys, comp);
            }
        }
    }

    /// Log a refusal of the external wind command, once per kind.
    fn external_refused(&mut self, negatives: Option<Vec<u8>>) {
        if let Some(negatives) = negatives {
            self.warn_once(&format!(
                "MAV_CMD_EXTERNAL_WIND_ESTIMATE not accepted (MAV_RESULT {negatives:?})"
            ));
        }
    }

    fn external(&mut self, now: u64, sys: u8, comp: u8) {
        let refused = self.external_pending.settle(now);
        self.external_refused(refused);
        if self
            .last_external_us
            .is_some_and(|l| now.saturating_sub(l) + 1000 < self.external_period_us)
        {
            return;
        }
        let Some(w) = self.core.wind_out(now) else { return };
        let speed = w.north.hypot(w.east);
        let from = crate::core::frames::from_deg(&nalgebra::Vector2::new(w.north, w.east));
        let dir_acc = w.horiz_accuracy.atan2(speed.max(1e-6)).to_degrees().min(180.0);
        let h = self.header();
        let raw = codec::external_wind_estimate(
            h,
            sys,
            comp,
            speed as f32,
            w.horiz_accuracy as f32,
            from as f32,
            dir_acc as f32,
        );
        self.send_raw(raw);
        self.last_external_us = Some(now);
        // A command still waiting (a rate over 1 Hz) is settled by what it
        // got so far, not overwritten unsaid.
        let refused = self.external_pending.sent(now);
        self.external_refused(refused);
    }

    /// `[output] velocity_aid`: the air data's ground velocity while the
    /// autopilot's is lost, at its rate, as the autopilot takes it
    /// (VISION_SPEED_ESTIMATE for ArduPilot, ODOMETRY for PX4; nothing
    /// before its HEARTBEAT says which).
    fn send_velocity_aid(&mut self, now: u64, t_us: u64) {
        let Some(period) = self.aid_period_us else { return };
        if self.last_aid_us.is_some_and(|l| now + 1000 < l + period) {
            return;
        }
        let Some(a) = self.core.velocity_aid(t_us) else {
            return;
        };
        let h = self.header();
        let raw = match self.autopilot.map(|a| a.2) {
            Some(AutopilotKind::ArduPilot) => codec::vision_speed_estimate(h, &a),
            Some(AutopilotKind::Px4) => codec::odometry_velocity(h, &a),
            _ => return,
        };
        self.send_raw(raw);
        self.last_aid_us = Some(now);
    }

    /// Our HEARTBEAT.
    pub fn heartbeat(&mut self) {
        use crate::link::dialect::MavState;
        let now = self.clock.now_us();
        let status = match self.last_frame_us {
            Some(l) if now.saturating_sub(l) <= ARRAY_SILENT_US => MavState::MAV_STATE_ACTIVE,
            None if now <= ARRAY_BOOT_US => MavState::MAV_STATE_BOOT,
            _ => MavState::MAV_STATE_CRITICAL,
        };
        if status == MavState::MAV_STATE_CRITICAL && !self.array_down {
            self.array_down = true;
            self.snapshot.send_modify(|s| s.array_down = true);
            let secs = self.last_frame_us.map_or(now, |l| now.saturating_sub(l)) as f64 / 1e6;
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("flowshadow: no array frames for {secs:.0} s, no wind"),
            );
        }
        match self.system_id {
            Some(_) => self.send(&codec::heartbeat_with(status)),
            // A udpout peer (a UDP server endpoint of mavlink-router, the
            // demo's vehicle) learns our address from what we send: before
            // the autopilot is heard, our heartbeat goes out as system 1,
            // the autopilots' default (`[link] system_id` makes it exact).
            // On any other link nothing goes out until then.
            None if self.wake_up => {
                self.seq = self.seq.wrapping_add(1);
                let h = MavHeader {
                    system_id: 1,
                    component_id: self.component_id,
                    sequence: self.seq,
                };
                self.send_raw(codec::encode(h, &codec::heartbeat_with(status)));
            }
            None => {}
        }
    }

    /// Say each whisker that went stuck or came back, once.
    fn say_stuck(&mut self) {
        if self.stuck_changes.is_empty() {
            return;
        }
        let changes = std::mem::take(&mut self.stuck_changes);
        for c in &changes {
            let (i, sev, text) = match *c {
                StuckChange::Stuck(i) => (
                    i,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "stuck at one reading, left out",
                ),
                StuckChange::Back(i) => (i, MavSeverity::MAV_SEVERITY_INFO, "reading again, back in"),
            };
            let id = self.whisker_ids.get(i).copied().unwrap_or(i as u32 + 1);
            let text = format!("flowshadow: whisker {id} {text}");
            match c {
                StuckChange::Stuck(_) => tracing::warn!("{text}"),
                StuckChange::Back(_) => tracing::info!("{text}"),
            }
            self.statustext(sev, &text);
        }
        let stuck: Vec<u32> = (0..self.whisker_ids.len())
            .filter(|&i| self.stuck.is_stuck(i))
            .map(|i| self.whisker_ids[i])
            .collect();
        self.snapshot.send_modify(|s| s.whiskers_stuck = stuck);
        self.stuck_changes = changes;
        self.stuck_changes.clear();
    }

    /// Say a whisker found faulty (the core leaves it out for the rest of
    /// the run), once: the core finds each whisker at most once.
    fn say_faulty(&mut self, fault: &crate::core::fault::Fault) {
        let id = self
            .whisker_ids
            .get(fault.index)
            .copied()
            .unwrap_or(fault.index as u32 + 1);
        tracing::warn!(
            "whisker {id} faulty: {} ({}, chi2 {:.0}): left out until restart; re-calibrate it (flowshadow calibrate, or calibrate --from-flight)",
            fault.kind.name(),
            fault.kind.short(),
            fault.chi2
        );
        self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &faulty_text(id, fault));
        let ids: Vec<u32> = (0..self.whisker_ids.len())
            .filter(|&i| self.core.is_faulty(i))
            .map(|i| self.whisker_ids[i])
            .collect();
        self.snapshot.send_modify(|s| s.whiskers_faulty = ids);
    }

    /// A message from the source (a dead whisker, a source error).
    pub fn on_source_event(&mut self, text: &str) {
        self.statustext(MavSeverity::MAV_SEVERITY_WARNING, text);
    }

    /// Hand every frame taken in to `tap` (the array recorder) before it
    /// is processed; flushed every [`super::recorder::FLUSH_EVERY`] and at
    /// shutdown, after the frames still queued are handed over too.
    pub fn tap_frames(&mut self, tap: Box<dyn super::recorder::FrameTap>) {
        self.array_tap = Some(tap);
    }

    /// Run until shutdown.
    pub async fn run(
        mut self,
        mut frames: mpsc::Receiver<Frame>,
        mut incoming: mpsc::Receiver<(u64, Raw)>,
        mut source_events: mpsc::Receiver<String>,
        shutdown: CancellationToken,
    ) {
        let mut hb = tokio::time::interval(std::time::Duration::from_secs(1));
        let mut house = tokio::time::interval(std::time::Duration::from_secs(1));
        hb.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        house.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut flush = tokio::time::interval(super::recorder::FLUSH_EVERY);
        flush.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let tapped = self.array_tap.is_some();
        loop {
            tokio::select! {
                biased;
                _ = shutdown.cancelled() => break,
                // The timers first: ready once a second, cheap, and never
                // starved by frames an estimator cannot keep up with.
                _ = hb.tick() => self.heartbeat(),
                _ = house.tick() => self.housekeeping(),
                Some((t, raw)) = incoming.recv() => self.on_raw(t, &raw),
                _ = flush.tick(), if tapped => {
                    if let Some(t) = self.array_tap.as_mut() {
                        t.flush();
                    }
                }
                Some(f) = frames.recv() => {
                    if let Some(t) = self.array_tap.as_mut() {
                        t.frame(&f);
                    }
                    self.on_frame(&f)
                }
                Some(text) = source_events.recv() => self.on_source_event(&text),
            }
        }
        // Nothing the source made is lost from the recording: what is
        // still queued goes in before the last flush.
        if let Some(t) = self.array_tap.as_mut() {
            // Closed first: a frame sent after this fails at the source
            // instead of being queued and dropped unseen.
            frames.close();
            while let Ok(f) = frames.try_recv() {
                t.frame(&f);
            }
            t.flush();
        }
        self.save_refined("shutdown");
    }
}
