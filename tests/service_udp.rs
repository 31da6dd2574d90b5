//! The service against the simulated vehicle over loopback UDP (port 0).

use flowshadow::io::config::Config;
use flowshadow::link::codec::{self, Incoming};
use flowshadow::service::core::InUse;
use flowshadow::service::{self, CancellationToken, Clock};
use flowshadow::sim::vehicle::{self, Leg, VehicleConfig, VehicleHandle};
use nalgebra::Vector2;
use std::time::Duration;

fn legs() -> Vec<Leg> {
    let l = |course_deg, speed_mps, seconds| Leg {
        course_deg,
        speed_mps,
        seconds,
    };
    vec![
        l(0.0, 0.0, 2.0),
        l(0.0, 5.0, 3.0),
        l(120.0, 7.0, 3.0),
        l(250.0, 4.0, 3.0),
    ]
}

struct Setup {
    vehicle: VehicleHandle,
    running: service::Running,
    shutdown: CancellationToken,
    config: Config,
}

async fn start(wind: [f64; 2], vcfg: VehicleConfig) -> Setup {
    start_with(wind, vcfg, |_| {}).await
}

/// As [`start`], the service's config changed by `tweak` first.
async fn start_with(wind: [f64; 2], vcfg: VehicleConfig, tweak: impl FnOnce(&mut Config)) -> Setup {
    let shutdown = CancellationToken::new();
    let vehicle = vehicle::spawn(
        "127.0.0.1:0",
        VehicleConfig {
            wind_ned: wind,
            ..vcfg
        },
        shutdown.clone(),
    )
    .await
    .unwrap();
    let mut config = Config::default_config();
    config.file.link.connect = format!("udpout:{}", vehicle.addr);
    config.file.sim.wind_ned = wind;
    tweak(&mut config);
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), Default::default()).unwrap();
    Setup {
        vehicle,
        running,
        shutdown,
        config,
    }
}

/// Drain what the vehicle received: (seconds since `t0`, wind) of each WIND_COV.
fn drain(v: &mut VehicleHandle, t0: tokio::time::Instant, out: &mut Vec<(f64, Vector2<f64>, u8, u8)>) {
    while let Ok((_, raw)) = v.received.try_recv() {
        if let Incoming::WindCov(w) = codec::decode(&raw) {
            let t = t0.elapsed().as_secs_f64();
            out.push((
                t,
                Vector2::new(w.wind_x as f64, w.wind_y as f64),
                raw.system_id() as u8,
                raw.component_id(),
            ));
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

async fn fly_and_score(wind: [f64; 2]) -> (f64, f64, f64) {
    let mut s = start(
        wind,
        VehicleConfig {
            legs: legs(),
            ..Default::default()
        },
    )
    .await;
    let t0 = tokio::time::Instant::now();
    let mut covs = vec![];
    for _ in 0..110 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        drain(&mut s.vehicle, t0, &mut covs);
    }
    s.shutdown.cancel();
    s.running.join().await;
    let truth = Vector2::new(wind[0], wind[1]);
    // Rate over 3..11 s; accuracy from 2 s on (the vehicle flies three legs).
    let rate = covs.iter().filter(|c| c.0 >= 3.0).count() as f64 / (covs.last().unwrap().0 - 3.0);
    let scored: Vec<_> = covs.iter().filter(|c| c.0 >= 2.0).collect();
    let dir = median(
        scored
            .iter()
            .map(|c| {
                flowshadow::core::angle::diff_deg(
                    flowshadow::core::frames::toward_deg(&c.1),
                    flowshadow::core::frames::toward_deg(&truth),
                )
                .abs()
            })
            .collect(),
    );
    let spd = median(scored.iter().map(|c| (c.1.norm() - truth.norm()).abs()).collect());
    // Sent with the autopilot's system id and component 191.
    assert!(covs.iter().all(|c| c.2 == 1 && c.3 == 191));
    (rate, dir, spd)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wind_cov_at_rate_and_right_for_several_winds() {
    let winds = [[0.0, 5.0], [4.0, -3.0], [-5.5, 1.0]];
    let runs = winds.map(|w| tokio::spawn(fly_and_score(w)));
    for (w, r) in winds.iter().zip(runs) {
        let (rate, dir, spd) = r.await.unwrap();
        eprintln!("wind {w:?}: WIND_COV {rate:.2} Hz, median direction error {dir:.1} deg, speed error {spd:.2} m/s");
        assert!((4.0..=5.5).contains(&rate), "{w:?}: rate {rate}");
        assert!(dir < 10.0, "{w:?}: direction error {dir}");
        assert!(spd < 1.0, "{w:?}: speed error {spd}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telemetry_loss_means_method2_and_back() {
    let mut s = start(
        [3.0, 3.0],
        VehicleConfig {
            legs: legs(),
            ..Default::default()
        },
    )
    .await;
    let snap = s.running.snapshot.clone();
    let stale_s = s.config.file.service.stale_s;
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(snap.borrow().in_use, Some(InUse::Triangle));
    s.vehicle.control.send_modify(|c| c.silent = true);
    // Held through a gap for at most BRIDGE_MAX_S (telemetry in bursts),
    // then stale.
    let bridge = flowshadow::service::core::BRIDGE_MAX_S;
    tokio::time::sleep(Duration::from_secs_f64(stale_s.max(bridge) + 1.5)).await;
    // Attitude gone too (the link, not the GNSS): no wind is held; the
    // blind method of one window, rotated with the last attitude.
    assert_eq!(snap.borrow().in_use, Some(InUse::Method2));
    // WIND_COV goes on, rotated with the last attitude, saying it is worth less.
    let acc_blind = snap.borrow().wind.unwrap().horiz_accuracy;
    let asked = snap.borrow().interval_requests;
    s.vehicle.control.send_modify(|c| c.silent = false);
    tokio::time::sleep(Duration::from_secs(2)).await;
    let now = snap.borrow().clone();
    // The streams stopped: it asked for them again.
    assert!(asked > 3, "{asked}");
    assert_eq!(now.in_use, Some(InUse::Triangle));
    assert!(
        acc_blind > now.wind.unwrap().horiz_accuracy,
        "{acc_blind} vs {:?}",
        now.wind
    );
    let texts = now.statustexts.join(" | ");
    assert!(texts.contains("telemetry stale, Method 2 (blind)"), "{texts}");
    assert!(!texts.contains("wind held"), "{texts}");
    assert!(
        texts.matches("telemetry fresh, wind by triangle").count() >= 2,
        "{texts}"
    );
    // The telemetry's own texts: lost (attitude too), then back.
    assert_eq!(texts.matches("flowshadow: telemetry lost").count(), 1, "{texts}");
    assert_eq!(texts.matches("flowshadow: telemetry back").count(), 1, "{texts}");
    assert!(!texts.contains("velocity lost"), "{texts}");
    // Said once per change, not on every frame.
    assert!(now.statustexts.len() <= 6, "{texts}");
    s.shutdown.cancel();
    s.running.join().await;
    // And the STATUSTEXTs went out on the link.
    let mut seen = vec![];
    while let Ok((_, raw)) = s.vehicle.received.try_recv() {
        if let Incoming::StatusText(t) = codec::decode(&raw) {
            seen.push(t);
        }
    }
    assert!(seen.iter().any(|t| t.contains("Method 2")), "{seen:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn survives_a_vehicle_restart_and_garbage_on_the_link() {
    let shutdown = CancellationToken::new();
    let vs = CancellationToken::new();
    let mut v = vehicle::spawn(
        "127.0.0.1:0",
        VehicleConfig {
            legs: legs(),
            ..Default::default()
        },
        vs.clone(),
    )
    .await
    .unwrap();
    let addr = v.addr;
    let mut config = Config::default_config();
    config.file.link.connect = format!("udpout:{addr}");
    config.file.sim.wind_ned = [0.0, 5.0];
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), Default::default()).unwrap();
    let snap = running.snapshot.clone();
    tokio::time::sleep(Duration::from_secs(2)).await;
    // Where the service sends from: garbage goes there.
    let mut service_addr = None;
    while let Ok((from, _)) = v.received.try_recv() {
        service_addr = Some(from);
    }
    let service_addr = service_addr.expect("the service sent something");
    let junk = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let good = codec::encode(
        mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &codec::heartbeat(),
    );
    let mut bad_crc = flowshadow::link::raw_bytes(&good).to_vec();
    let n = bad_crc.len();
    bad_crc[n - 1] ^= 0xFF;
    let mut rng = flowshadow::sim::rng::Rng::new(9);
    let before = snap.borrow().frames_in;
    for k in 0..200 {
        let garbage: Vec<u8> = (0..(k % 300 + 1)).map(|_| rng.next_u64() as u8).collect();
        junk.send_to(&garbage, service_addr).await.unwrap();
        junk.send_to(&bad_crc, service_addr).await.unwrap();
        junk.send_to(&bad_crc[..n / 2], service_addr).await.unwrap();
        // 0xFD then nothing: a truncated MAVLink 2 start.
        junk.send_to(&[0xFD, 0x09], service_addr).await.unwrap();
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    let mid = snap.borrow().clone();
    assert!(
        mid.frames_in > before + 20,
        "the link stalled: {} -> {}",
        before,
        mid.frames_in
    );
    assert_eq!(mid.in_use, Some(InUse::Triangle));

    // The vehicle restarts on the same port.
    vs.cancel();
    let _ = v.task.await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(snap.borrow().in_use, Some(InUse::Method2));
    let vs2 = CancellationToken::new();
    let mut v2 = vehicle::spawn(
        &addr.to_string(),
        VehicleConfig {
            legs: legs(),
            ..Default::default()
        },
        vs2.clone(),
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let after = snap.borrow().clone();
    assert_eq!(after.in_use, Some(InUse::Triangle), "{:?}", after.statustexts);
    let mut covs = 0;
    while let Ok((_, raw)) = v2.received.try_recv() {
        if raw.message_id() == codec::ids::WIND_COV {
            covs += 1;
        }
    }
    assert!(covs >= 8, "only {covs} WIND_COV reached the restarted vehicle");
    shutdown.cancel();
    vs2.cancel();
    running.join().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copes_with_an_autopilot_that_does_not_answer() {
    let vcfg = VehicleConfig {
        legs: legs(),
        answer_commands: false,
        autopilot: codec::AutopilotKind::ArduPilot,
        system_id: 7,
        ..Default::default()
    };
    let mut s = start([0.0, -4.0], vcfg).await;
    tokio::time::sleep(Duration::from_secs(5)).await;
    let snap = s.running.snapshot.borrow().clone();
    assert_eq!(snap.autopilot, Some((7, 1, codec::AutopilotKind::ArduPilot)));
    // It asked for the three streams, got no answer, and did not stall...
    assert!(snap.interval_requests >= 3, "{}", snap.interval_requests);
    // ...and estimates from the 4 Hz default streams all the same.
    assert_eq!(snap.in_use, Some(InUse::Triangle));
    assert!(snap.wind_covs >= 15, "{}", snap.wind_covs);
    s.shutdown.cancel();
    s.running.join().await;
    let mut sys = vec![];
    while let Ok((_, raw)) = s.vehicle.received.try_recv() {
        if raw.message_id() == codec::ids::WIND_COV {
            sys.push(raw.system_id());
        }
    }
    // WIND_COV carries the learned system id.
    assert!(!sys.is_empty() && sys.iter().skip(2).all(|&s| s == 7), "{sys:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn external_wind_estimate_is_sent_when_asked_for() {
    let shutdown = CancellationToken::new();
    let mut v = vehicle::spawn(
        "127.0.0.1:0",
        VehicleConfig {
            legs: legs(),
            ..Default::default()
        },
        shutdown.clone(),
    )
    .await
    .unwrap();
    let mut config = Config::default_config();
    config.file.link.connect = format!("udpout:{}", v.addr);
    config.file.sim.wind_ned = [0.0, 5.0];
    config.file.service.external_wind = true;
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), Default::default()).unwrap();
    tokio::time::sleep(Duration::from_secs(5)).await;
    shutdown.cancel();
    running.join().await;
    let mut cmds = vec![];
    while let Ok((_, raw)) = v.received.try_recv() {
        let p = raw.payload();
        if raw.message_id() == 76
            && p.len() >= 30
            && u16::from_le_bytes([p[28], p[29]]) == codec::CMD_EXTERNAL_WIND_ESTIMATE
        {
            let f = |i: usize| f32::from_le_bytes(p[4 * i..4 * i + 4].try_into().unwrap());
            cmds.push((f(0), f(1), f(2), f(3)));
        }
    }
    // At most 1 Hz, from the second on; the wind comes FROM the west (270).
    assert!((2..=5).contains(&cmds.len()), "{cmds:?}");
    for (speed, acc, from, dir_acc) in cmds {
        assert!((speed - 5.0).abs() < 1.0, "speed {speed}");
        assert!((from - 270.0).abs() < 15.0, "from {from}");
        assert!(acc > 0.0 && dir_acc > 0.0 && dir_acc < 90.0, "{acc} {dir_acc}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn accepts_mavlink1_from_the_peer() {
    use flowshadow::link::{MavlinkTransport, Transport};
    // The peer's socket; the transport sends to it first (udpout), then the
    // peer answers in MAVLink 1.
    let peer = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let t = MavlinkTransport::connect(&format!("udpout:{}", peer.local_addr().unwrap()))
        .await
        .unwrap();
    let hb = codec::encode(
        mavlink::MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        },
        &codec::heartbeat(),
    );
    t.send(&hb).await.unwrap();
    let mut buf = [0u8; 512];
    let (_, from) = peer.recv_from(&mut buf).await.unwrap();
    let att = flowshadow::link::Msg::ATTITUDE(flowshadow::link::dialect::ATTITUDE_DATA {
        yaw: 1.25,
        ..Default::default()
    });
    let mut v1 = Vec::new();
    mavlink::write_versioned_msg(
        &mut v1,
        mavlink::MavlinkVersion::V1,
        mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 3,
        },
        &att,
    )
    .unwrap();
    assert_eq!(v1[0], 0xFE);
    peer.send_to(&v1, from).await.unwrap();
    let raw = tokio::time::timeout(Duration::from_secs(2), t.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(raw.version(), mavlink::MavlinkVersion::V1);
    match codec::decode(&raw) {
        Incoming::Attitude(a) => assert!((a.yaw - 1.25).abs() < 1e-6),
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn monitor_prints_toward_and_from() {
    use flowshadow::link::{MemTransport, Transport};
    let (a, b) = MemTransport::pair(16);
    let w = codec::WindOut {
        time_usec: 2_000_000,
        north: 0.0,
        east: 5.0,
        var_horiz: 0.2,
        horiz_accuracy: 0.5,
        alt_amsl_m: Some(100.0),
    };
    let h = mavlink::MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    };
    b.send(&codec::encode(h, &codec::wind_cov(&w))).await.unwrap();
    b.send(&codec::encode(h, &codec::named_value("FS_METHOD", 1.0, 2000)))
        .await
        .unwrap();
    let shutdown = CancellationToken::new();
    let mut lines = vec![];
    let sd = shutdown.clone();
    let run = flowshadow::service::monitor::run(a, sd, |l| {
        lines.push(l.to_string());
        if lines.len() == 2 {
            shutdown.cancel();
        }
    });
    tokio::time::timeout(Duration::from_secs(2), run)
        .await
        .unwrap()
        .unwrap();
    assert!(
        lines[0].contains("5.00 m/s toward 90 deg, from 270 deg"),
        "{lines:?}"
    );
    assert!(lines[0].contains("alt 100.0 m"), "{lines:?}");
    assert!(lines[1].contains("FS_METHOD = 1.000"), "{lines:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reconnects_with_backoff_when_a_tcp_link_drops() {
    use tokio::io::AsyncReadExt;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let shutdown = CancellationToken::new();
    let mut config = Config::default_config();
    config.file.link.connect = format!("tcpout:127.0.0.1:{port}");
    config.file.link.reconnect_max_s = 0.5;
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), Default::default()).unwrap();
    let mut buf = [0u8; 64];
    let hb = codec::encode(
        mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &flowshadow::link::dialect::MavMessage::HEARTBEAT(flowshadow::link::dialect::HEARTBEAT_DATA {
            mavtype: flowshadow::link::dialect::MavType::MAV_TYPE_QUADROTOR,
            autopilot: flowshadow::link::dialect::MavAutopilot::MAV_AUTOPILOT_PX4,
            mavlink_version: 3,
            ..Default::default()
        }),
    );
    for round in 0..2 {
        use tokio::io::AsyncWriteExt;
        let (mut s, _) = tokio::time::timeout(Duration::from_secs(5), listener.accept())
            .await
            .unwrap_or_else(|_| panic!("no connection in round {round}"))
            .unwrap();
        // The autopilot's heartbeat (nothing goes out before one is
        // heard), then ours arrives, as MAVLink 2.
        s.write_all(flowshadow::link::raw_bytes(&hb)).await.unwrap();
        let n = tokio::time::timeout(Duration::from_secs(3), s.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0 && buf[0] == 0xFD, "round {round}: {:?}", &buf[..n]);
        drop(s); // the autopilot goes away; the service must come back
    }
    shutdown.cancel();
    running.join().await;
}

/// `auto` in the sim source's `two_sources` mode: the drone's motion and a
/// crossing wind are two distinct flows; the rule moves from the triangle
/// to fit1 and flow 2 is the wind.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_takes_two_sources_for_two_sources() {
    let wind = [0.0, 7.0];
    let vcfg = VehicleConfig {
        legs: vec![Leg {
            course_deg: 0.0,
            speed_mps: 5.5,
            seconds: 30.0,
        }],
        ..Default::default()
    };
    let Setup {
        mut vehicle,
        running,
        shutdown,
        ..
    } = start_with(wind, vcfg, |c| {
        c.file.sim.mode = flowshadow::io::config::SimMode::TwoSources
    })
    .await;
    let snap = running.snapshot.clone();
    let t0 = tokio::time::Instant::now();
    let mut covs = vec![];
    for _ in 0..60 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        drain(&mut vehicle, t0, &mut covs);
    }
    let now = snap.borrow().clone();
    shutdown.cancel();
    running.join().await;
    assert_eq!(now.in_use, Some(InUse::Fit1), "{:?}", now.statustexts);
    let texts = now.statustexts.join(" | ");
    assert!(texts.contains("two sources, wind by fit1"), "{texts}");
    let truth = Vector2::new(wind[0], wind[1]);
    let late: Vec<f64> = covs
        .iter()
        .filter(|c| c.0 >= 4.0)
        .map(|c| (c.1 - truth).norm())
        .collect();
    assert!(late.len() >= 5, "{} WIND_COV after 4 s", late.len());
    let err = median(late);
    eprintln!("two sources under auto: median wind error {err:.2} m/s");
    assert!(err < 1.5, "median wind error {err} m/s");
}

/// A peer that accepts and closes at once carried nothing: the backoff
/// keeps growing (it once started over at every connection: 40 in 10 s).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_that_closes_at_once_is_retried_ever_more_slowly() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let shutdown = CancellationToken::new();
    let mut config = Config::default_config();
    config.file.link.connect = format!("tcpout:127.0.0.1:{port}");
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), Default::default()).unwrap();
    let t0 = tokio::time::Instant::now();
    let mut connections = 0;
    while t0.elapsed() < Duration::from_secs(6) {
        if let Ok(Ok((s, _))) = tokio::time::timeout(Duration::from_millis(200), listener.accept()).await {
            connections += 1;
            drop(s);
        }
    }
    shutdown.cancel();
    running.join().await;
    // 0.25 + 0.5 + 1 + 2 s of waits fit in 6 s: five connections at most.
    assert!((2..=6).contains(&connections), "{connections} connections in 6 s");
}

/// After an outage nothing stale bursts out: what queued while the link
/// was down (heartbeats, requests, winds) is dropped at the reconnection.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nothing_stale_bursts_out_after_an_outage() {
    use tokio::io::AsyncReadExt;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let shutdown = CancellationToken::new();
    let mut config = Config::default_config();
    config.file.link.connect = format!("tcpout:{addr}");
    config.file.link.reconnect_max_s = 0.5;
    let running = service::spawn(&config, Clock::start(), shutdown.clone(), Default::default()).unwrap();
    // Up for 2 s, with an autopilot heartbeat so the service speaks.
    let (mut s, _) = tokio::time::timeout(Duration::from_secs(5), listener.accept())
        .await
        .unwrap()
        .unwrap();
    let hb = codec::encode(
        mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &flowshadow::link::Msg::HEARTBEAT(flowshadow::link::dialect::HEARTBEAT_DATA {
            mavtype: flowshadow::link::dialect::MavType::MAV_TYPE_QUADROTOR,
            autopilot: flowshadow::link::dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavlink_version: 3,
            ..Default::default()
        }),
    );
    use tokio::io::AsyncWriteExt;
    s.write_all(flowshadow::link::raw_bytes(&hb)).await.unwrap();
    let mut buf = vec![0u8; 65536];
    let t0 = tokio::time::Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        let _ = tokio::time::timeout(Duration::from_millis(100), s.read(&mut buf)).await;
    }
    // Down for 5 s: the port closed, nothing accepts.
    drop(s);
    drop(listener);
    tokio::time::sleep(Duration::from_secs(5)).await;
    let listener = tokio::net::TcpListener::bind(addr).await.unwrap();
    let (mut s, _) = tokio::time::timeout(Duration::from_secs(5), listener.accept())
        .await
        .unwrap()
        .unwrap();
    // What arrives in the first 0.2 s after the reconnection.
    let t1 = tokio::time::Instant::now();
    let mut got = vec![];
    while t1.elapsed() < Duration::from_millis(200) {
        if let Ok(Ok(n)) = tokio::time::timeout(Duration::from_millis(20), s.read(&mut buf)).await {
            got.extend_from_slice(&buf[..n]);
        }
    }
    shutdown.cancel();
    running.join().await;
    let (frames, _) = flowshadow::link::parse_frames(&got);
    assert!(
        frames.len() <= 3,
        "{} messages burst out after the outage",
        frames.len()
    );
}

/// `udpin` with an autopilot and a second sender on the same port: the
/// crate's server answered whoever sent last, which left the autopilot
/// with 2 of 60 WIND_COVs and no HEARTBEAT.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udpin_answers_the_autopilot_not_a_second_sender() {
    use flowshadow::link::dialect::{self, MavMessage as Msg};
    use flowshadow::link::udp::UdpTransport;
    use flowshadow::link::{raw_bytes, Link};
    use tokio::net::UdpSocket;
    let t = UdpTransport::bind("127.0.0.1:0", (0, 0)).await.unwrap();
    let at = t.local_addr().unwrap();
    let mut config = Config::default_config();
    config.file.link.connect = format!("udpin:{at}");
    config.file.sim.wind_ned = [0.0, 5.0];
    let shutdown = CancellationToken::new();
    let mut link = Some(Link::Udp(t));
    let running = service::spawn_with(
        &config,
        Clock::start(),
        shutdown.clone(),
        Default::default(),
        move || {
            let l = link.take();
            async move { l.ok_or(flowshadow::link::LinkError::Closed) }
        },
    )
    .unwrap();
    let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let other = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let frame = |sys: u8, comp: u8, m: &Msg| {
        let h = mavlink::MavHeader {
            system_id: sys as u32,
            component_id: comp,
            sequence: 0,
        };
        raw_bytes(&codec::encode(h, m)).to_vec()
    };
    let count = |s: &UdpSocket, n: &mut [u32; 2]| {
        let mut b = [0u8; 2048];
        while let Ok((k, _)) = s.try_recv_from(&mut b) {
            for raw in flowshadow::link::parse_frames(&b[..k]).0 {
                match raw.message_id() {
                    codec::ids::WIND_COV => n[0] += 1,
                    0 => n[1] += 1,
                    _ => {}
                }
            }
        }
    };
    let (mut to_vehicle, mut to_other) = ([0u32; 2], [0u32; 2]);
    for k in 0..200u32 {
        // 20 Hz from both: the autopilot's heartbeat and telemetry; a
        // ground station's heartbeat and the same telemetry as system 1.
        if k % 20 == 0 {
            let hb = |mavtype, autopilot| {
                Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
                    mavtype,
                    autopilot,
                    mavlink_version: 3,
                    ..Default::default()
                })
            };
            vehicle
                .send_to(
                    &frame(
                        1,
                        1,
                        &hb(
                            dialect::MavType::MAV_TYPE_QUADROTOR,
                            dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                        ),
                    ),
                    at,
                )
                .await
                .unwrap();
            other
                .send_to(
                    &frame(
                        255,
                        190,
                        &hb(
                            dialect::MavType::MAV_TYPE_GCS,
                            dialect::MavAutopilot::MAV_AUTOPILOT_INVALID,
                        ),
                    ),
                    at,
                )
                .await
                .unwrap();
        }
        let ms = k * 50;
        for (s, yaw) in [(&vehicle, 0.0f32), (&other, 1.5)] {
            s.send_to(
                &frame(
                    1,
                    1,
                    &Msg::ATTITUDE(dialect::ATTITUDE_DATA {
                        time_boot_ms: ms,
                        yaw,
                        ..Default::default()
                    }),
                ),
                at,
            )
            .await
            .unwrap();
            s.send_to(
                &frame(
                    1,
                    1,
                    &Msg::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA {
                        time_boot_ms: ms,
                        ..Default::default()
                    }),
                ),
                at,
            )
            .await
            .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        count(&vehicle, &mut to_vehicle);
        count(&other, &mut to_other);
    }
    let snap = running.snapshot.borrow().clone();
    shutdown.cancel();
    running.join().await;
    eprintln!(
        "udpin, 10 s: the autopilot got {to_vehicle:?} (WIND_COV, HEARTBEAT), the other sender {to_other:?}"
    );
    assert!(
        to_vehicle[0] >= 40,
        "the autopilot got {} WIND_COVs in 10 s",
        to_vehicle[0]
    );
    assert!(
        to_vehicle[1] >= 8,
        "the autopilot got {} HEARTBEATs in 10 s",
        to_vehicle[1]
    );
    assert_eq!(to_other, [0, 0], "the second sender got our messages");
    // The wind is the autopilot's (nose north, wind toward the east), not
    // turned by the other sender's yaw.
    let w = snap.wind.unwrap();
    let toward = w.east.atan2(w.north).to_degrees();
    assert!((toward - 90.0).abs() < 10.0, "wind toward {toward:.1} deg");
}

/// The UDP autopilot silent for 10 s, then back: no wind claimed from
/// telemetry that old, our heartbeats go on, and the triangle is back
/// within 3 s of the telemetry.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_udp_autopilot_silent_for_10_s() {
    let mut s = start(
        [3.0, 3.0],
        VehicleConfig {
            legs: legs(),
            ..Default::default()
        },
    )
    .await;
    let snap = s.running.snapshot.clone();
    let t0 = tokio::time::Instant::now();
    let mut covs = vec![];
    let mut heartbeats = 0u32;
    let pump = |v: &mut VehicleHandle, covs: &mut Vec<(f64, Vector2<f64>, u8, u8)>, hb: &mut u32| {
        while let Ok((_, raw)) = v.received.try_recv() {
            match codec::decode(&raw) {
                Incoming::WindCov(w) => covs.push((
                    t0.elapsed().as_secs_f64(),
                    Vector2::new(w.wind_x as f64, w.wind_y as f64),
                    raw.system_id() as u8,
                    raw.component_id(),
                )),
                _ if raw.message_id() == 0 && raw.component_id() == 191 => *hb += 1,
                _ => {}
            }
        }
    };
    tokio::time::sleep(Duration::from_secs(3)).await;
    pump(&mut s.vehicle, &mut covs, &mut heartbeats);
    assert_eq!(snap.borrow().in_use, Some(InUse::Triangle));
    s.vehicle.control.send_modify(|c| c.silent = true);
    let hb_before = heartbeats;
    for _ in 0..100 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        pump(&mut s.vehicle, &mut covs, &mut heartbeats);
    }
    let silent_hb = heartbeats - hb_before;
    // Held through the first BRIDGE_MAX_S at most, then nothing claimed.
    let late = covs
        .iter()
        .filter(|c| {
            (3.0 + flowshadow::service::core::BRIDGE_MAX_S + 1.5..13.0).contains(&c.0) && c.1.x.is_finite()
        })
        .count();
    s.vehicle.control.send_modify(|c| c.silent = false);
    let back = tokio::time::Instant::now();
    while snap.borrow().in_use != Some(InUse::Triangle) && back.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let back_s = back.elapsed().as_secs_f64();
    tokio::time::sleep(Duration::from_secs(2)).await;
    pump(&mut s.vehicle, &mut covs, &mut heartbeats);
    let after = covs
        .iter()
        .filter(|c| c.0 > 13.0 + back_s && c.1.x.is_finite())
        .count();
    s.shutdown.cancel();
    s.running.join().await;
    eprintln!("silent 10 s: {silent_hb} heartbeats of ours meanwhile, {late} winds claimed from old telemetry, triangle back {back_s:.2} s after the telemetry, {after} winds in the next 2 s");
    assert!(silent_hb >= 9, "{silent_hb} heartbeats in 10 s of silence");
    assert_eq!(late, 0, "winds claimed from telemetry over 3.5 s old");
    assert!(back_s < 3.0, "the triangle took {back_s:.2} s to come back");
    assert!(after >= 7, "{after} winds in 2 s after the telemetry came back");
}

/// `[output] velocity_aid`: the vehicle (ArduPilot, then PX4) loses its
/// GNSS velocity mid-flight, the attitude going on; the service sends the
/// air data's ground velocity as VISION_SPEED_ESTIMATE (ArduPilot) or
/// ODOMETRY (PX4), close to the vehicle's true velocity, and nothing while
/// the velocity was known.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_velocity_aid_goes_out_when_the_velocity_is_lost() {
    use flowshadow::link::codec::AutopilotKind;
    for (kind, id) in [(AutopilotKind::ArduPilot, 103u32), (AutopilotKind::Px4, 331)] {
        let mut s = start_with(
            [0.0, 5.0],
            VehicleConfig {
                legs: vec![Leg {
                    course_deg: 45.0,
                    speed_mps: 4.0,
                    seconds: 3600.0,
                }],
                autopilot: kind,
                ..Default::default()
            },
            |c| c.file.output.velocity_aid = true,
        )
        .await;
        tokio::time::sleep(Duration::from_secs(4)).await;
        let before = std::iter::from_fn(|| s.vehicle.received.try_recv().ok())
            .filter(|(_, raw)| raw.message_id() == id)
            .count();
        s.vehicle.control.send_modify(|c| c.no_velocity = true);
        tokio::time::sleep(Duration::from_secs(4)).await;
        let truth = s.vehicle.truth.borrow().v_ned;
        let snap = s.running.snapshot.borrow().clone();
        s.shutdown.cancel();
        s.running.join().await;
        let mut errs = vec![];
        while let Ok((_, raw)) = s.vehicle.received.try_recv() {
            if raw.message_id() != id {
                continue;
            }
            // The velocity's first two floats after the u64 time (both
            // messages start so; ODOMETRY's after x, y, z and q).
            let p = raw.payload();
            let at = if id == 103 { 8 } else { 36 };
            let f = |o: usize| f32::from_le_bytes(p[o..o + 4].try_into().unwrap()) as f64;
            errs.push((Vector2::new(f(at), f(at + 4)) - truth.xy()).norm());
        }
        assert_eq!(before, 0, "{kind:?}: an aid while the velocity was known");
        assert_eq!(snap.in_use, Some(InUse::Held), "{kind:?}");
        assert!(errs.len() >= 20, "{kind:?}: {} aids in 4 s", errs.len());
        let m = median(errs);
        eprintln!("{kind:?}: velocity aid error median {m:.2} m/s");
        assert!(m < 1.5, "{kind:?}: {m}");
    }
}

/// ArduPilot SITL's GNSS loss over the link: GPS_RAW_INT says no fix, the
/// velocity goes on dead-reckoned (held here), and the vehicle turns
/// 90 deg a second later. The service says the fix is lost, drops that
/// velocity, holds the wind and sends the aid; its simulated array follows
/// SIM_STATE (the truth), so the aid follows the turn the dead-reckoned
/// velocity missed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_ardupilot_gnss_loss_starts_the_fallback_and_the_aid() {
    use flowshadow::link::codec::AutopilotKind;
    let l = |course_deg, seconds| Leg {
        course_deg,
        speed_mps: 4.0,
        seconds,
    };
    let mut s = start_with(
        [0.0, 5.0],
        VehicleConfig {
            legs: vec![l(45.0, 5.0), l(135.0, 3600.0)],
            autopilot: AutopilotKind::ArduPilot,
            sim_state: true,
            ..Default::default()
        },
        |c| {
            c.file.output.velocity_aid = true;
            c.file.sim.follow_sim_state = true;
        },
    )
    .await;
    let t0 = tokio::time::Instant::now();
    tokio::time::sleep(Duration::from_secs(4)).await;
    s.vehicle.control.send_modify(|c| c.gnss_lost = true);
    let mut got = vec![];
    while t0.elapsed() < Duration::from_secs(12) {
        tokio::time::sleep(Duration::from_millis(50)).await;
        let truth = s.vehicle.truth.borrow().v_ned.xy();
        while let Ok((_, raw)) = s.vehicle.received.try_recv() {
            got.push((t0.elapsed().as_secs_f64(), truth, codec::decode(&raw), raw));
        }
    }
    let in_use = s.running.snapshot.borrow().in_use;
    s.shutdown.cancel();
    s.running.join().await;
    let texts: Vec<(f64, String)> = got
        .iter()
        .filter_map(|(t, _, m, _)| match m {
            Incoming::StatusText(x) => Some((*t, x.clone())),
            _ => None,
        })
        .collect();
    let at = |want: &str| texts.iter().find(|(_, x)| x.contains(want)).map(|(t, _)| *t);
    let lost = at("GNSS fix lost").unwrap_or_else(|| panic!("no GNSS text: {texts:?}"));
    assert!(
        (4.5..=6.5).contains(&lost),
        "GNSS fix lost said at {lost:.1} s: {texts:?}"
    );
    assert!(at("wind held").is_some_and(|t| t >= lost), "{texts:?}");
    assert!(at("GNSS loss unseen").is_none(), "{texts:?}");
    assert_eq!(in_use, Some(InUse::Held));
    // The aid (VISION_SPEED_ESTIMATE) after the turn has settled, against
    // the true velocity; the dead-reckoned one is 5.7 m/s off.
    let errs: Vec<f64> = got
        .iter()
        .filter(|(t, _, _, raw)| *t >= 9.0 && raw.message_id() == 103)
        .map(|(_, truth, _, raw)| {
            let p = raw.payload();
            let f = |o: usize| f32::from_le_bytes(p[o..o + 4].try_into().unwrap()) as f64;
            (Vector2::new(f(8), f(12)) - truth).norm()
        })
        .collect();
    assert!(errs.len() >= 15, "{} aids in 3 s", errs.len());
    let m = median(errs);
    eprintln!("GNSS lost said at {lost:.2} s; velocity aid error after the turn: median {m:.2} m/s");
    assert!(m < 1.5, "{m}");
    // No aid before the loss was said.
    let early = got
        .iter()
        .filter(|(t, _, _, raw)| *t < lost && raw.message_id() == 103)
        .count();
    assert_eq!(early, 0);
}

/// An autopilot whose link carries no GPS_RAW_INT (its stream not set up,
/// a router filtering it): a GNSS loss could not be seen, so the service
/// asks for it again every 5 s and, 10 s after first asking, says once
/// that the loss would go unseen. The wind goes on meanwhile.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_gps_word_is_asked_again_and_said() {
    use flowshadow::link::codec::AutopilotKind;
    use flowshadow::link::{dialect::MavCmd, Msg};
    let mut s = start(
        [0.0, 5.0],
        VehicleConfig {
            autopilot: AutopilotKind::ArduPilot,
            gps_word: false,
            ..Default::default()
        },
    )
    .await;
    let t0 = tokio::time::Instant::now();
    let (mut texts, mut gps_asks, mut winds) = (vec![], 0, 0);
    while t0.elapsed() < Duration::from_secs(13) {
        tokio::time::sleep(Duration::from_millis(50)).await;
        while let Ok((_, raw)) = s.vehicle.received.try_recv() {
            match codec::decode(&raw) {
                Incoming::StatusText(x) => texts.push((t0.elapsed().as_secs_f64(), x)),
                Incoming::WindCov(w) if w.wind_x.is_finite() => winds += 1,
                _ => {}
            }
            if let Ok(Msg::COMMAND_LONG(c)) =
                <Msg as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload())
            {
                if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && c.param1 == 24.0 {
                    gps_asks += 1;
                }
            }
        }
    }
    s.shutdown.cancel();
    s.running.join().await;
    let unseen: Vec<_> = texts
        .iter()
        .filter(|(_, x)| x.contains("GNSS loss unseen"))
        .collect();
    eprintln!("GPS_RAW_INT asked {gps_asks} times in 13 s; said {unseen:?}; {winds} winds");
    assert_eq!(unseen.len(), 1, "{texts:?}");
    assert!((9.5..=12.5).contains(&unseen[0].0), "{texts:?}");
    assert!((2..=4).contains(&gps_asks), "GPS_RAW_INT asked {gps_asks} times");
    assert!(winds >= 40, "{winds} winds in 13 s");
}
