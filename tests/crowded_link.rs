//! The service on a crowded link (issue 17): one autopilot held, telemetry
//! from anyone else ignored, a camera not taken for the autopilot, blind
//! winds only with a fresh attitude. The link is in memory and the clock
//! paused, so each case runs in a fraction of a second, deterministically.

use flowshadow::io::config::Config;
use flowshadow::link::codec::{self, Incoming};
use flowshadow::link::dialect::{self, MavMessage as Msg};
use flowshadow::link::{MemTransport, Transport};
use flowshadow::service::{self, CancellationToken, Clock};
use mavlink::MavHeader;
use std::time::Duration;

/// Someone on the link.
#[derive(Clone, Copy)]
struct Peer {
    sys: u8,
    comp: u8,
    mavtype: dialect::MavType,
    autopilot: dialect::MavAutopilot,
    /// Nose, deg from north.
    yaw_deg: f32,
    /// Sends ATTITUDE / LOCAL_POSITION_NED / GLOBAL_POSITION_INT until then, s.
    telemetry_until_s: f64,
    /// Heartbeats from then on, s.
    heartbeat_from_s: f64,
    /// Answers SET_MESSAGE_INTERVAL with MAV_RESULT_UNSUPPORTED.
    refuse_intervals: bool,
    /// Telemetry in bursts: nothing for the last `.1` s of every `.0` s
    /// (0: a steady stream).
    gaps: (f64, f64),
    /// Reboots then: its time_boot_ms starts again from 0, s.
    reboot_at_s: f64,
    /// No velocity (LOCAL_POSITION_NED, GLOBAL_POSITION_INT) from `.0` to
    /// `.1` s, the ATTITUDE going on (a GNSS outage).
    no_velocity: (f64, f64),
    /// No ATTITUDE from `.0` to `.1` s.
    no_attitude: (f64, f64),
}

const VEHICLE: Peer = Peer {
    sys: 1,
    comp: 1,
    mavtype: dialect::MavType::MAV_TYPE_QUADROTOR,
    autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
    yaw_deg: 0.0,
    telemetry_until_s: f64::INFINITY,
    heartbeat_from_s: 0.0,
    refuse_intervals: false,
    gaps: (0.0, 0.0),
    reboot_at_s: f64::INFINITY,
    no_velocity: (0.0, 0.0),
    no_attitude: (0.0, 0.0),
};

/// What the service sent: (seconds, sender, message).
type Sent = Vec<(f64, (u8, u8), Msg)>;

/// What a run gave: what the service sent, its snapshot at the end, and
/// the yaw (deg) of its view of the vehicle at every step.
struct Flown {
    sent: Sent,
    snap: service::engine::Snapshot,
    yaws: Vec<f64>,
    /// Every COMMAND_ACK we sent: (command, result, (target system, component)).
    acks: Vec<(u16, u8, (u8, u8))>,
}

async fn fly(peers: &[Peer], seconds: f64, tweak: impl FnOnce(&mut Config)) -> Flown {
    fly_script(peers, &[], seconds, tweak).await
}

/// As [`fly`], with `script`'s messages (time s, sender, message) sent too.
async fn fly_script(
    peers: &[Peer],
    script: &[(f64, (u8, u8), Msg)],
    seconds: f64,
    tweak: impl FnOnce(&mut Config),
) -> Flown {
    let mut config = Config::default_config();
    config.file.sim.wind_ned = [0.0, 5.0];
    config.file.service.wind_cov_hz = 5.0;
    tweak(&mut config);
    let (ours, theirs) = MemTransport::pair(4096);
    let shutdown = CancellationToken::new();
    let mut link = Some(ours);
    let running = service::spawn_with(
        &config,
        Clock::start(),
        shutdown.clone(),
        Default::default(),
        move || {
            let t = link.take();
            async move { t.ok_or(flowshadow::link::LinkError::Closed) }
        },
    )
    .unwrap();
    let snapshot = running.snapshot.clone();
    let vehicle = running.vehicle.clone();
    let mut yaws = vec![];
    let mut sent = vec![];
    let mut acks = vec![];
    let mut seq = 0u8;
    let step = 0.02;
    let mut t = 0.0;
    let mut refusals = vec![];
    while t < seconds {
        let mut script_out: Vec<((u8, u8), Msg)> = script
            .iter()
            .filter(|(at, _, _)| *at >= t && *at < t + step)
            .map(|(_, from, m)| (*from, m.clone()))
            .collect();
        script_out.append(&mut refusals);
        for (from, m) in script_out {
            let h = MavHeader {
                system_id: from.0 as u32,
                component_id: from.1,
                sequence: 0,
            };
            theirs.send(&codec::encode(h, &m)).await.unwrap();
        }
        for p in peers {
            let h = MavHeader {
                system_id: p.sys as u32,
                component_id: p.comp,
                sequence: seq,
            };
            seq = seq.wrapping_add(1);
            let mut out = vec![];
            if t >= p.heartbeat_from_s && (t / step).round() as u64 % 50 == 0 {
                out.push(Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
                    mavtype: p.mavtype,
                    autopilot: p.autopilot,
                    system_status: dialect::MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                    ..Default::default()
                }));
            }
            let in_gap = p.gaps.0 > 0.0 && (t + 1e-9) % p.gaps.0 >= p.gaps.0 - p.gaps.1;
            if t < p.telemetry_until_s && !in_gap && (t / step).round() as u64 % 2 == 0 {
                let boot = if t >= p.reboot_at_s { t - p.reboot_at_s } else { t };
                let ms = (boot * 1000.0) as u32;
                let within = |(a, b): (f64, f64)| t >= a && t < b;
                if !within(p.no_attitude) {
                    out.push(Msg::ATTITUDE(dialect::ATTITUDE_DATA {
                        time_boot_ms: ms,
                        yaw: p.yaw_deg.to_radians(),
                        ..Default::default()
                    }));
                }
                // The GPS word, a 3D fix (with none, a GNSS loss would go
                // unseen and the service would say so).
                out.push(Msg::GPS_RAW_INT(dialect::GPS_RAW_INT_DATA {
                    fix_type: dialect::GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    ..Default::default()
                }));
                if !within(p.no_velocity) {
                    out.push(Msg::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA {
                        time_boot_ms: ms,
                        ..Default::default()
                    }));
                    out.push(Msg::GLOBAL_POSITION_INT(dialect::GLOBAL_POSITION_INT_DATA {
                        time_boot_ms: ms,
                        alt: 600_000,
                        ..Default::default()
                    }));
                }
            }
            for m in out {
                theirs.send(&codec::encode(h, &m)).await.unwrap();
            }
        }
        tokio::time::sleep(Duration::from_secs_f64(step)).await;
        t += step;
        if let Some(v) = *vehicle.borrow() {
            yaws.push(v.attitude.yaw.to_degrees());
        }
        while let Ok(Ok(raw)) = tokio::time::timeout(Duration::ZERO, theirs.recv()).await {
            let from = (raw.system_id() as u8, raw.component_id());
            if let Ok(m) = <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload()) {
                if let Msg::COMMAND_LONG(c) = &m {
                    let to = peers
                        .iter()
                        .find(|p| (p.sys, p.comp) == (c.target_system, c.target_component));
                    if to.is_some_and(|p| p.refuse_intervals) {
                        refusals.push((
                            (c.target_system, c.target_component),
                            Msg::COMMAND_ACK(dialect::COMMAND_ACK_DATA {
                                command: c.command,
                                result: dialect::MavResult::MAV_RESULT_UNSUPPORTED,
                            }),
                        ));
                    }
                }
                sent.push((t, from, m));
            }
            if raw.message_id() == 77 {
                // Every COMMAND_ACK from its bytes: command, result, and the
                // target (an extension field the crate does not expose).
                let p = raw.payload();
                let b = |i: usize| p.get(i).copied().unwrap_or(0);
                acks.push((u16::from_le_bytes([b(0), b(1)]), b(2), (b(8), b(9))));
            }
        }
    }
    shutdown.cancel();
    running.join().await;
    let snap = snapshot.borrow().clone();
    Flown {
        sent,
        snap,
        yaws,
        acks,
    }
}

/// Headings (deg, toward) of the WIND_COVs that claim a wind after `from` s.
fn winds(sent: &Sent, from: f64) -> Vec<f64> {
    sent.iter()
        .filter(|(t, _, _)| *t >= from)
        .filter_map(|(_, _, m)| match m {
            Msg::WIND_COV(w) if w.wind_x.is_finite() => {
                Some((w.wind_y as f64).atan2(w.wind_x as f64).to_degrees())
            }
            _ => None,
        })
        .collect()
}

#[tokio::test(start_paused = true)]
async fn a_second_vehicle_neither_turns_the_wind_nor_takes_the_link() {
    // A second ArduPilot vehicle (system 7, nose east) on the same link, as
    // behind mavlink-router. Its ATTITUDE once turned the wind by 90 deg.
    let other = Peer {
        sys: 7,
        yaw_deg: 90.0,
        ..VEHICLE
    };
    let Flown { sent, snap, yaws, .. } = fly(&[VEHICLE, other], 8.0, |_| {}).await;
    // The service's view of the vehicle: ours, nose north, all along.
    assert!(
        yaws.len() > 300 && yaws.iter().all(|y| y.abs() < 1.0),
        "{:?}",
        yaws.iter().find(|y| y.abs() >= 1.0)
    );
    let w = winds(&sent, 3.0);
    assert!(w.len() >= 20, "only {} winds", w.len());
    for h in &w {
        assert!((h - 90.0).abs() < 10.0, "wind toward {h:.1} deg, truth 90: {w:?}");
    }
    assert_eq!(snap.autopilot.map(|a| (a.0, a.1)), Some((1, 1)));
    assert!(snap.ignored_from_others > 100, "{}", snap.ignored_from_others);
    // Everything we sent, as system 1.
    assert!(
        sent.iter().all(|(_, from, _)| *from == (1, 191)),
        "{:?}",
        sent.iter().find(|s| s.1 != (1, 191))
    );
}

#[tokio::test(start_paused = true)]
async fn a_camera_is_not_the_autopilot() {
    // A camera (MAV_TYPE_CAMERA, MAV_AUTOPILOT_GENERIC, component 100) that
    // heartbeats a second before the autopilot does, and a gimbal, both
    // with telemetry at 90 deg (sent after the autopilot's, so newest).
    let camera = Peer {
        comp: 100,
        mavtype: dialect::MavType::MAV_TYPE_CAMERA,
        autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_GENERIC,
        yaw_deg: 90.0,
        ..VEHICLE
    };
    let gimbal = Peer {
        comp: 154,
        mavtype: dialect::MavType::MAV_TYPE_GIMBAL,
        autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        yaw_deg: 90.0,
        ..VEHICLE
    };
    let late = Peer {
        heartbeat_from_s: 1.0,
        ..VEHICLE
    };
    let Flown { sent, snap, yaws, .. } = fly(&[late, camera, gimbal], 6.0, |_| {}).await;
    assert!(
        yaws.iter().all(|y| y.abs() < 1.0),
        "the camera's attitude was taken"
    );
    assert_eq!(snap.autopilot.map(|a| (a.0, a.1)), Some((1, 1)));
    // SET_MESSAGE_INTERVAL went to the autopilot only.
    for (_, _, m) in &sent {
        if let Msg::COMMAND_LONG(c) = m {
            assert_eq!((c.target_system, c.target_component), (1, 1), "{c:?}");
        }
    }
    let w = winds(&sent, 3.0);
    assert!(
        !w.is_empty() && w.iter().all(|h| (h - 90.0).abs() < 10.0),
        "{w:?}"
    );
}

#[tokio::test(start_paused = true)]
async fn the_configured_target_is_held() {
    // [link] target_system = 7: system 1's heartbeat comes first and is
    // ignored; we speak as system 7.
    let seven = Peer { sys: 7, ..VEHICLE };
    let Flown { sent, snap, .. } = fly(&[VEHICLE, seven], 5.0, |c| c.file.link.target_system = 7).await;
    assert_eq!(snap.autopilot.map(|a| (a.0, a.1)), Some((7, 1)));
    let ours: Vec<_> = sent
        .iter()
        .filter(|(_, _, m)| matches!(m, Msg::WIND_COV(_)))
        .collect();
    assert!(!ours.is_empty());
    assert!(ours.iter().all(|(_, from, _)| *from == (7, 191)));
}

#[tokio::test(start_paused = true)]
async fn no_blind_wind_rotated_with_an_old_attitude() {
    // Telemetry stops at 3 s (heartbeats go on). The blind estimate must
    // not be rotated with the attitude of 3 s: no wind is claimed from
    // 1 s after telemetry went stale (the output window) on.
    let v = Peer {
        telemetry_until_s: 3.0,
        ..VEHICLE
    };
    let Flown { sent, .. } = fly(&[v], 8.0, |c| {
        c.file.service.method = flowshadow::io::config::ServiceMethod::Method2
    })
    .await;
    assert!(!winds(&sent, 1.5).is_empty(), "no wind while telemetry was fresh");
    let late = winds(&sent, 5.0);
    assert!(
        late.is_empty(),
        "{} winds claimed with an attitude 2-5 s old",
        late.len()
    );
    // wind_alt is not kept for ever either.
    for (t, _, m) in &sent {
        if let (true, Msg::WIND_COV(w)) = (*t > 5.0, m) {
            assert!(w.wind_alt.is_nan(), "{t:.2} s: wind_alt {}", w.wind_alt);
        }
    }
    // The decoder agrees that the telemetry was ours.
    assert!(matches!(
        codec::decode(&codec::encode(
            MavHeader::default(),
            &Msg::ATTITUDE(dialect::ATTITUDE_DATA::default())
        )),
        Incoming::Attitude(_)
    ));
}

#[tokio::test(start_paused = true)]
async fn commands_to_us_are_answered_and_a_refusal_is_not_repeated() {
    // A ground station (255/190) asks our component for something, and for
    // something our dialect does not even know; the autopilot refuses
    // SET_MESSAGE_INTERVAL.
    let cmd = |command: dialect::MavCmd| {
        Msg::COMMAND_LONG(dialect::COMMAND_LONG_DATA {
            command,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        })
    };
    let script = [
        (2.0, (255, 190), cmd(dialect::MavCmd::MAV_CMD_REQUEST_MESSAGE)),
        (
            2.5,
            (255, 190),
            cmd(dialect::MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN),
        ),
    ];
    let v = Peer {
        refuse_intervals: true,
        ..VEHICLE
    };
    let Flown { sent, snap, acks, .. } = fly_script(&[v], &script, 10.0, |_| {}).await;
    assert_eq!(
        acks,
        vec![(512, 3, (255, 190)), (246, 3, (255, 190))],
        "REQUEST_MESSAGE and PREFLIGHT_REBOOT_SHUTDOWN, UNSUPPORTED, to the ground station"
    );
    assert_eq!(snap.commands_answered, 2);
    // SET_MESSAGE_INTERVAL: asked once per stream, then never again.
    let asks: Vec<f64> = sent
        .iter()
        .filter(|(_, _, m)| matches!(m, Msg::COMMAND_LONG(c) if c.command == dialect::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL))
        .map(|(t, _, _)| *t)
        .collect();
    assert!(
        !asks.is_empty() && asks.iter().all(|t| *t < asks[0] + 0.1),
        "asked again after the refusal: {asks:?}"
    );
    assert_eq!(snap.interval_requests as usize, asks.len());
}

#[tokio::test(start_paused = true)]
async fn impossible_telemetry_is_dropped_and_counted() {
    // Our own autopilot, now and then sending nonsense: a yaw of 100 rad
    // (it wraps to -30 deg) and a velocity of 400 m/s.
    let script: Vec<(f64, (u8, u8), Msg)> = (0..20)
        .flat_map(|k| {
            let t = 2.0 + 0.2 * k as f64;
            [
                (
                    t,
                    (1, 1),
                    Msg::ATTITUDE(dialect::ATTITUDE_DATA {
                        yaw: 100.0,
                        ..Default::default()
                    }),
                ),
                (
                    t + 0.01,
                    (1, 1),
                    Msg::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA {
                        vx: 400.0,
                        ..Default::default()
                    }),
                ),
            ]
        })
        .collect();
    let Flown { sent, snap, yaws, .. } = fly_script(&[VEHICLE], &script, 7.0, |_| {}).await;
    assert!(
        yaws.iter().all(|y| y.abs() < 1.0),
        "{:?}",
        yaws.iter().find(|y| y.abs() >= 1.0)
    );
    assert_eq!(snap.telemetry_rejected, 40);
    let w = winds(&sent, 3.0);
    assert!(
        !w.is_empty() && w.iter().all(|h| (h - 90.0).abs() < 10.0),
        "{w:?}"
    );
}

/// The STATUSTEXTs the service sent: (seconds, severity, text).
fn texts(sent: &Sent) -> Vec<(f64, dialect::MavSeverity, String)> {
    sent.iter()
        .filter_map(|(t, _, m)| match m {
            Msg::STATUSTEXT(s) => {
                let end = s.text.iter().position(|&b| b == 0).unwrap_or(s.text.len());
                Some((
                    *t,
                    s.severity,
                    String::from_utf8_lossy(&s.text[..end]).into_owned(),
                ))
            }
            _ => None,
        })
        .collect()
}

#[tokio::test(start_paused = true)]
async fn telemetry_in_bursts_is_bridged_without_a_storm_of_statustexts() {
    // A 0.6 s gap in the telemetry every second, as over a radio link: 33
    // STATUSTEXTs went out in 30 s, half of them WARNINGs, and the output
    // window mixed triangle and blind estimates. The hovering vehicle
    // cannot have changed much in 0.6 s: the triangle goes on.
    let v = Peer {
        gaps: (1.0, 0.6),
        ..VEHICLE
    };
    let Flown { sent, snap, .. } = fly(&[v], 30.0, |_| {}).await;
    let said = texts(&sent);
    let methods: Vec<_> = said
        .iter()
        .filter(|s| s.2.contains("wind by") || s.2.contains("blind"))
        .collect();
    assert_eq!(methods.len(), 1, "{said:?}");
    assert!(methods[0].2.contains("wind by triangle"), "{said:?}");
    assert!(
        said.iter()
            .all(|s| s.1 != dialect::MavSeverity::MAV_SEVERITY_WARNING),
        "{said:?}"
    );
    assert_eq!(snap.in_use.map(|m| m.name()), Some("triangle"));
    // The wind (5 m/s toward the east) all along, at its rate.
    let w = winds(&sent, 2.0);
    assert!(
        w.len() as f64 >= 0.9 * 5.0 * 28.0,
        "only {} winds in 28 s",
        w.len()
    );
    for h in &w {
        assert!((h - 90.0).abs() < 10.0, "wind toward {h:.1} deg, truth 90");
    }
    // The accuracy says when the telemetry was held: it grows in the gaps.
    let acc: Vec<f32> = sent
        .iter()
        .filter_map(|(t, _, m)| match m {
            Msg::WIND_COV(c) if *t > 2.0 && c.wind_x.is_finite() => Some(c.horiz_accuracy),
            _ => None,
        })
        .collect();
    let (lo, hi) = acc
        .iter()
        .fold((f32::MAX, 0.0f32), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(
        hi > lo + 0.1,
        "horiz_accuracy {lo:.2}..{hi:.2} m/s: the gaps do not show"
    );
}

#[tokio::test(start_paused = true)]
async fn a_flickering_stream_is_said_at_most_every_10_s() {
    // 3.5 s without telemetry every 5 s: more than the held telemetry may
    // bridge, so the service goes blind in each gap, and back. Each change
    // was a STATUSTEXT (12 in 30 s); now three at once, then at most one
    // each 10 s.
    let v = Peer {
        gaps: (5.0, 3.5),
        ..VEHICLE
    };
    let Flown { sent, snap, .. } = fly(&[v], 30.0, |_| {}).await;
    let said = texts(&sent);
    assert_eq!(snap.statustexts.len(), said.len());
    // The method's changes, and the telemetry's (lost, back), each kind
    // with its own bucket.
    let methods: Vec<_> = said
        .iter()
        .filter(|s| s.2.contains("wind by") || s.2.contains("blind"))
        .collect();
    let telemetry: Vec<_> = said
        .iter()
        .filter(|s| s.2.ends_with("telemetry lost") || s.2.ends_with("telemetry back"))
        .collect();
    assert!(methods.len() >= 3, "the loss was never said: {said:?}");
    assert!(telemetry.len() >= 2, "the loss was never said: {said:?}");
    // A token bucket: over any stretch, at most 3 plus one per 10 s.
    for kind in [methods, telemetry] {
        for i in 0..kind.len() {
            for j in i..kind.len() {
                let n = (j - i + 1) as f64;
                assert!(
                    n <= 3.0 + (kind[j].0 - kind[i].0) / 10.0 + 1e-9,
                    "{n} in {:.1} s: {kind:?}",
                    kind[j].0 - kind[i].0
                );
            }
        }
    }
}

#[tokio::test(start_paused = true)]
async fn velocity_lost_with_attitude_fresh_is_said_apart_from_telemetry_lost() {
    // Fresh until 3 s; then only ATTITUDE (a GNSS outage): held through
    // the gap, then "velocity lost, attitude fresh"; at 6 s the attitude
    // stops too: "telemetry lost"; both back at 9 s: "telemetry back".
    // Each said once, beside the method's own texts.
    let v = Peer {
        no_velocity: (3.0, 9.0),
        no_attitude: (6.0, 9.0),
        ..VEHICLE
    };
    let Flown { sent, snap, .. } = fly(&[v], 12.0, |_| {}).await;
    let said = texts(&sent);
    let is = |s: &(f64, dialect::MavSeverity, String), text: &str| s.2 == text;
    let telemetry: Vec<_> = said
        .iter()
        .filter(|s| {
            !s.2.contains("wind by")
                && !s.2.contains("blind")
                && !s.2.contains("wind held")
                && !s.2.contains("wind tracked")
        })
        .collect();
    use dialect::MavSeverity::{MAV_SEVERITY_INFO as INFO, MAV_SEVERITY_WARNING as WARNING};
    // One air mass: the method carries the last wind on, said with the loss.
    assert!(
        said.iter()
            .any(|s| s.1 == WARNING && s.2 == "flowshadow: velocity lost, wind held"),
        "{said:?}"
    );
    let kinds: Vec<_> = telemetry.iter().map(|s| (s.1, s.2.as_str())).collect();
    assert_eq!(
        kinds,
        [
            (WARNING, "flowshadow: velocity lost, attitude fresh"),
            (WARNING, "flowshadow: telemetry lost"),
            (INFO, "flowshadow: telemetry back"),
        ],
        "{said:?}"
    );
    let stale_s = Config::default_config().file.service.stale_s;
    let bridge = service::core::BRIDGE_MAX_S;
    let at = |text: &str| said.iter().find(|s| is(s, text)).map_or(f64::NAN, |s| s.0);
    let lost_v = at("flowshadow: velocity lost, attitude fresh");
    assert!(lost_v > 3.0 + stale_s && lost_v < 3.0 + bridge + 0.2, "{said:?}");
    assert!(
        (at("flowshadow: telemetry lost") - (6.0 + stale_s)).abs() < 0.2,
        "{said:?}"
    );
    assert!((at("flowshadow: telemetry back") - 9.0).abs() < 0.2, "{said:?}");
    // The method's texts as before: blind in the outage, the triangle after.
    let methods: Vec<&str> = said
        .iter()
        .filter(|s| s.2.contains("wind by") || s.2.contains("blind"))
        .map(|s| s.2.as_str())
        .collect();
    assert_eq!(
        methods,
        [
            "flowshadow: telemetry fresh, wind by triangle",
            "flowshadow: telemetry stale, Method 2 (blind)",
            "flowshadow: telemetry fresh, wind by triangle",
        ],
        "{said:?}"
    );
    assert_eq!(snap.in_use.map(|m| m.name()), Some("triangle"));
}

#[tokio::test(start_paused = true)]
async fn nothing_goes_out_under_a_guessed_system_id() {
    // A system-7 autopilot heard only from 2 s on. Before, 4 heartbeats and
    // a WARNING went out as system 1 first. Now nothing goes out before its
    // heartbeat, and what was to be said (a STATUSTEXT) is said then, as
    // system 7.
    let seven = Peer {
        sys: 7,
        heartbeat_from_s: 2.0,
        telemetry_until_s: 0.0,
        ..VEHICLE
    };
    let Flown { sent, snap, .. } = fly(&[seven], 5.0, |_| {}).await;
    assert_eq!(snap.autopilot.map(|a| (a.0, a.1)), Some((7, 1)));
    let first = sent.first().map(|s| s.0).unwrap_or(f64::NAN);
    assert!(
        first >= 2.0,
        "sent at {first:.2} s, before the autopilot was heard: {:?}",
        sent.first()
    );
    assert!(
        sent.iter().all(|(_, from, _)| *from == (7, 191)),
        "{:?}",
        sent.iter().find(|s| s.1 != (7, 191))
    );
    assert!(sent.iter().any(|(_, _, m)| matches!(m, Msg::HEARTBEAT(_))));
    // The first thing the service had to say (no telemetry: blind) was
    // kept, and said as system 7.
    let said = texts(&sent);
    assert!(said.iter().any(|s| s.2.contains("Method 2 (blind)")), "{said:?}");
}

#[tokio::test(start_paused = true)]
async fn a_reboot_of_the_autopilot_clears_its_history() {
    // At 5 s the autopilot reboots: its time_boot_ms starts again. What it
    // said before is another flight's; the history is cleared once, and
    // the wind goes on from the new telemetry.
    let v = Peer {
        reboot_at_s: 5.0,
        ..VEHICLE
    };
    let Flown { sent, snap, .. } = fly(&[v], 10.0, |_| {}).await;
    assert_eq!(snap.autopilot_reboots, 1);
    let w = winds(&sent, 7.0);
    assert!(w.len() >= 10, "only {} winds after the reboot", w.len());
    for h in &w {
        assert!((h - 90.0).abs() < 10.0, "wind toward {h:.1} deg, truth 90");
    }
    // A steady stream is no reboot.
    let Flown { snap, .. } = fly(&[VEHICLE], 6.0, |_| {}).await;
    assert_eq!(snap.autopilot_reboots, 0);
}
