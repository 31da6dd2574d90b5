//! UDP transports of our own: `udpin:` held to the autopilot's address,
//! and `udpout:`.
//!
//! The `mavlink` crate's UDP server answers whoever sent last, so on a
//! shared port a ground station's heartbeat, or anyone on the Wi-Fi, took
//! our WIND_COVs and could steer what we were told. Here `udpin` answers
//! the sender of the last datagram only until the autopilot is heard: the
//! first address that carries a HEARTBEAT of a real autopilot matching
//! `[link] target_system` / `target_component` (0 = any) is held, every
//! reply goes there, and datagrams from any other address are dropped and
//! counted. If the held address falls silent for [`RELOCK_AFTER`] and the
//! autopilot's HEARTBEAT comes from another address (a router restarted on
//! a new port), that one is held instead.

use super::codec::{self, Incoming};
use super::{parse_frames, raw_bytes, LinkError, Raw, Transport};
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

/// A held address silent this long may be replaced.
pub const RELOCK_AFTER: Duration = Duration::from_secs(5);

#[derive(Default)]
struct State {
    /// Frames of a datagram not handed out yet.
    pending: VecDeque<Raw>,
    /// The sender of the last datagram (udpin, before the autopilot).
    last_sender: Option<SocketAddr>,
    /// The autopilot's address, and when it last sent.
    held: Option<(SocketAddr, Instant)>,
}

/// A UDP transport.
pub struct UdpTransport {
    socket: UdpSocket,
    /// `udpout`: the peer, fixed.
    peer: Option<SocketAddr>,
    /// `[link] target_system`, `target_component` (0 = any).
    target: (u8, u8),
    state: Mutex<State>,
    /// The receive buffer, made once (only the reading task locks it).
    rx_buf: tokio::sync::Mutex<Vec<u8>>,
    dropped: AtomicU64,
    relock_after: Duration,
}

fn io(address: &str) -> impl Fn(std::io::Error) -> LinkError + '_ {
    move |source| LinkError::Connect {
        address: address.to_string(),
        source,
    }
}

impl UdpTransport {
    /// `udpin:HOST:PORT`: bind and wait for the autopilot.
    pub async fn bind(host_port: &str, target: (u8, u8)) -> Result<Self, LinkError> {
        let socket = UdpSocket::bind(host_port).await.map_err(io(host_port))?;
        Ok(Self {
            socket,
            peer: None,
            target,
            state: Mutex::new(State::default()),
            rx_buf: tokio::sync::Mutex::new(vec![0u8; 65_536]),
            dropped: AtomicU64::new(0),
            relock_after: RELOCK_AFTER,
        })
    }

    /// `udpout:HOST:PORT`: send to the peer, read what it sends back.
    pub async fn connect(host_port: &str) -> Result<Self, LinkError> {
        let peer = tokio::net::lookup_host(host_port)
            .await
            .map_err(io(host_port))?
            .next()
            .ok_or_else(|| io(host_port)(std::io::Error::other("no address")))?;
        let any: SocketAddr = if peer.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let socket = UdpSocket::bind(any).await.map_err(io(host_port))?;
        Ok(Self {
            socket,
            peer: Some(peer),
            target: (0, 0),
            state: Mutex::new(State::default()),
            rx_buf: tokio::sync::Mutex::new(vec![0u8; 65_536]),
            dropped: AtomicU64::new(0),
            relock_after: RELOCK_AFTER,
        })
    }

    /// How long the held address must be silent before another may be
    /// held ([`RELOCK_AFTER`] unless set).
    pub fn relock_after(mut self, d: Duration) -> Self {
        self.relock_after = d;
        self
    }

    /// Our local address.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The autopilot's address, once held (`udpin`).
    pub fn held(&self) -> Option<SocketAddr> {
        self.lock().held.map(|h| h.0)
    }

    /// Datagrams dropped: from an address other than the autopilot's.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic elsewhere cannot leave the state half-written: every
        // update below is a single assignment.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether `raw` is the HEARTBEAT of the autopilot we want.
    fn is_target_heartbeat(&self, raw: &Raw) -> bool {
        let Incoming::Autopilot {
            system, component, ..
        } = codec::decode(raw)
        else {
            return false;
        };
        (self.target.0 == 0 || self.target.0 == system) && (self.target.1 == 0 || self.target.1 == component)
    }

    /// Take in one datagram from `from`: its frames, if they may be read.
    fn accept(&self, from: SocketAddr, frames: Vec<Raw>) {
        if self.peer.is_some() {
            self.lock().pending.extend(frames);
            return;
        }
        let now = Instant::now();
        let mut s = self.lock();
        match s.held {
            Some((addr, _)) if addr == from => {
                s.held = Some((from, now));
                s.pending.extend(frames);
            }
            Some((addr, last)) => {
                let silent = now.duration_since(last) >= self.relock_after;
                if silent && frames.iter().any(|f| self.is_target_heartbeat(f)) {
                    tracing::warn!(
                        "link: the autopilot now sends from {from} ({addr} silent for {:.0} s); held",
                        now.duration_since(last).as_secs_f64()
                    );
                    s.held = Some((from, now));
                    s.pending.extend(frames);
                } else {
                    drop(s);
                    if self.dropped.fetch_add(1, Ordering::Relaxed) == 0 {
                        tracing::warn!("link: dropping datagrams from {from}: the autopilot is at {addr}");
                    }
                }
            }
            None => {
                if frames.iter().any(|f| self.is_target_heartbeat(f)) {
                    tracing::info!("link: the autopilot is at {from}; replies go there only");
                    s.held = Some((from, now));
                }
                s.last_sender = Some(from);
                s.pending.extend(frames);
            }
        }
    }
}

impl Transport for UdpTransport {
    async fn recv(&self) -> Result<Raw, LinkError> {
        let mut buf = self.rx_buf.lock().await;
        loop {
            if let Some(raw) = self.lock().pending.pop_front() {
                return Ok(raw);
            }
            let (n, from) = self
                .socket
                .recv_from(&mut buf[..])
                .await
                .map_err(|e| LinkError::Recv(e.to_string()))?;
            if self.peer.is_some_and(|p| p != from) {
                // udpout: only our peer's datagrams.
                self.dropped.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            let (frames, _) = parse_frames(&buf[..n]);
            self.accept(from, frames);
        }
    }

    async fn send(&self, frame: &Raw) -> Result<(), LinkError> {
        let to = match self.peer {
            Some(p) => Some(p),
            None => {
                let s = self.lock();
                s.held.map(|h| h.0).or(s.last_sender)
            }
        };
        // Nobody heard from yet (udpin): nowhere to send.
        let Some(to) = to else { return Ok(()) };
        match self.socket.send_to(raw_bytes(frame), to).await {
            Ok(_) => Ok(()),
            // Nobody listening there yet (ICMP port unreachable): not a
            // dead link for a datagram socket.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(LinkError::Send(e.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::{dialect, Msg};
    use mavlink::MavHeader;

    fn frame(sys: u8, comp: u8, msg: &Msg) -> Vec<u8> {
        let h = MavHeader {
            system_id: sys as u32,
            component_id: comp,
            sequence: 0,
        };
        raw_bytes(&codec::encode(h, msg)).to_vec()
    }

    fn heartbeat(mavtype: dialect::MavType, autopilot: dialect::MavAutopilot) -> Msg {
        Msg::HEARTBEAT(dialect::HEARTBEAT_DATA {
            mavtype,
            autopilot,
            mavlink_version: 3,
            ..Default::default()
        })
    }

    fn vehicle_hb() -> Msg {
        heartbeat(
            dialect::MavType::MAV_TYPE_QUADROTOR,
            dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        )
    }

    fn gcs_hb() -> Msg {
        heartbeat(
            dialect::MavType::MAV_TYPE_GCS,
            dialect::MavAutopilot::MAV_AUTOPILOT_INVALID,
        )
    }

    async fn got(s: &UdpSocket) -> bool {
        let mut b = [0u8; 512];
        tokio::time::timeout(Duration::from_millis(200), s.recv_from(&mut b))
            .await
            .is_ok()
    }

    #[tokio::test]
    async fn udpin_answers_only_the_autopilot_once_heard() {
        // The crate's server answered whoever sent last: a ground station's
        // heartbeat took a WIND_COV each time, and a second sender at the
        // autopilot's rate took nearly all of them.
        let t = UdpTransport::bind("127.0.0.1:0", (0, 0)).await.unwrap();
        let at = t.local_addr().unwrap();
        let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let gcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let ours = codec::encode(MavHeader::default(), &codec::heartbeat());
        // Before the autopilot: to the last sender (all there is).
        gcs.send_to(&frame(255, 190, &gcs_hb()), at).await.unwrap();
        assert!(t.recv().await.is_ok());
        t.send(&ours).await.unwrap();
        assert!(got(&gcs).await, "nothing to the only sender");
        // The autopilot's heartbeat: held.
        vehicle.send_to(&frame(1, 1, &vehicle_hb()), at).await.unwrap();
        assert_eq!(
            codec::decode(&t.recv().await.unwrap()),
            Incoming::Autopilot {
                system: 1,
                component: 1,
                kind: codec::AutopilotKind::ArduPilot,
                // The crate's default base mode: MAV_MODE_FLAG_SAFETY_ARMED.
                armed: true
            }
        );
        assert_eq!(t.held(), Some(vehicle.local_addr().unwrap()));
        // The ground station speaks again, and sends telemetry as system 1:
        // dropped, and the replies still go to the autopilot.
        gcs.send_to(&frame(255, 190, &gcs_hb()), at).await.unwrap();
        gcs.send_to(&frame(1, 1, &Msg::ATTITUDE(Default::default())), at)
            .await
            .unwrap();
        vehicle
            .send_to(&frame(1, 1, &Msg::ATTITUDE(Default::default())), at)
            .await
            .unwrap();
        let r = t.recv().await.unwrap();
        assert_eq!(r.message_id(), codec::ids::ATTITUDE);
        t.send(&ours).await.unwrap();
        assert!(got(&vehicle).await, "the autopilot got nothing");
        assert!(!got(&gcs).await, "the ground station got our reply");
        assert_eq!(t.dropped(), 2);
    }

    #[tokio::test]
    async fn the_configured_target_and_a_new_address_after_silence() {
        let t = UdpTransport::bind("127.0.0.1:0", (7, 1))
            .await
            .unwrap()
            .relock_after(Duration::from_millis(100));
        let at = t.local_addr().unwrap();
        let other = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let ours = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        // Another autopilot (system 1) is not the target (system 7).
        other.send_to(&frame(1, 1, &vehicle_hb()), at).await.unwrap();
        t.recv().await.unwrap();
        assert_eq!(t.held(), None);
        ours.send_to(&frame(7, 1, &vehicle_hb()), at).await.unwrap();
        t.recv().await.unwrap();
        assert_eq!(t.held(), Some(ours.local_addr().unwrap()));
        // Its router restarts on a new port: the old one falls silent, and
        // the target's heartbeat from the new address is held after 100 ms
        // (not before).
        let moved = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        moved.send_to(&frame(7, 1, &vehicle_hb()), at).await.unwrap();
        let early = tokio::time::timeout(Duration::from_millis(50), t.recv()).await;
        assert!(early.is_err(), "taken at once");
        tokio::time::sleep(Duration::from_millis(100)).await;
        moved.send_to(&frame(7, 1, &vehicle_hb()), at).await.unwrap();
        t.recv().await.unwrap();
        assert_eq!(t.held(), Some(moved.local_addr().unwrap()));
        assert_eq!(t.dropped(), 1);
    }

    #[tokio::test]
    async fn udpout_reads_its_peer_only() {
        let peer = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let t = UdpTransport::connect(&peer.local_addr().unwrap().to_string())
            .await
            .unwrap();
        let me = t.local_addr().unwrap();
        t.send(&codec::encode(MavHeader::default(), &codec::heartbeat()))
            .await
            .unwrap();
        let mut b = [0u8; 512];
        let (_, from) = peer.recv_from(&mut b).await.unwrap();
        assert_eq!(from.port(), me.port());
        let stranger = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        stranger
            .send_to(&frame(1, 1, &vehicle_hb()), ("127.0.0.1", me.port()))
            .await
            .unwrap();
        peer.send_to(
            &frame(1, 1, &Msg::ATTITUDE(Default::default())),
            ("127.0.0.1", me.port()),
        )
        .await
        .unwrap();
        assert_eq!(t.recv().await.unwrap().message_id(), codec::ids::ATTITUDE);
        assert_eq!(t.dropped(), 1);
    }
}
