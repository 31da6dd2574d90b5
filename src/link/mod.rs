//! The MAVLink link: a small transport trait of our own, the crate's
//! connections behind it, an in-memory pair for tests and replays, and the
//! pure codec of estimates to messages ([`codec`]).
//!
//! Dialect: `ardupilotmega`, which includes `common`, so ArduPilot's WIND,
//! SIMSTATE and friends decode. `dialect-all` would add 47 % to the mavlink
//! crate's release build (16 s to 23.5 s on this machine, measured with
//! `cargo build --release` of the crate alone) and nothing we read.
//! MAVLink 1 and 2 frames are both accepted; we send MAVLink 2.

pub mod codec;
pub mod signing;
pub mod udp;

use std::future::Future;

pub use mavlink::dialects::ardupilotmega as dialect;

/// A decoded message of our dialect.
pub type Msg = dialect::MavMessage;

/// A raw, CRC-checked MAVLink 1 or 2 frame.
pub type Raw = mavlink::MAVLinkMessageRaw;

/// Why the link failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The connection string is not one the crate knows, or connecting failed.
    #[error("connecting to {address}: {source}")]
    Connect {
        /// The connection string.
        address: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Reading failed: the connection is gone.
    #[error("receiving: {0}")]
    Recv(String),
    /// Writing failed.
    #[error("sending: {0}")]
    Send(String),
    /// The other end of an in-memory link went away.
    #[error("the link is closed")]
    Closed,
}

/// A MAVLink transport: frames in, frames out, from two tasks at once.
pub trait Transport: Send + Sync {
    /// The next valid frame (invalid bytes are skipped by the transport).
    fn recv(&self) -> impl Future<Output = Result<Raw, LinkError>> + Send;
    /// Send a frame.
    fn send(&self, frame: &Raw) -> impl Future<Output = Result<(), LinkError>> + Send;
}

/// A connection of the `mavlink` crate: `udpin:`, `udpout:`, `udpbcast:`,
/// `tcpin:`, `tcpout:`, `serial:PORT:BAUD`.
pub struct MavlinkTransport {
    conn: mavlink::AsyncConnection<Msg>,
}

impl MavlinkTransport {
    /// Connect.
    pub async fn connect(address: &str) -> Result<Self, LinkError> {
        use mavlink::AsyncMavConnection;
        let mut conn = mavlink::connect_async::<Msg>(address)
            .await
            .map_err(|source| LinkError::Connect {
                address: address.to_string(),
                source,
            })?;
        conn.set_protocol_version(mavlink::MavlinkVersion::V2);
        conn.set_allow_recv_any_version(true);
        Ok(Self { conn })
    }
}

impl Transport for MavlinkTransport {
    async fn recv(&self) -> Result<Raw, LinkError> {
        use mavlink::AsyncMavConnection;
        self.conn
            .recv_raw()
            .await
            .map_err(|e| LinkError::Recv(e.to_string()))
    }

    async fn send(&self, frame: &Raw) -> Result<(), LinkError> {
        use mavlink::AsyncMavConnection;
        self.conn
            .send_raw(frame)
            .await
            .map(|_| ())
            .map_err(|e| LinkError::Send(e.to_string()))
    }
}

/// The link to the autopilot: `udpin:` and `udpout:` our own
/// ([`udp::UdpTransport`]: `udpin` held to the autopilot's address), the
/// rest (`tcpin:`, `tcpout:`, `udpbcast:`, `serial:`) the crate's.
pub enum Link {
    /// Ours.
    Udp(udp::UdpTransport),
    /// The crate's.
    Crate(MavlinkTransport),
}

impl Link {
    /// Open `address`; `target` is `[link] target_system`,
    /// `target_component` (0 = any), for `udpin`.
    pub async fn open(address: &str, target: (u8, u8)) -> Result<Self, LinkError> {
        if let Some(hp) = address.strip_prefix("udpin:") {
            return Ok(Self::Udp(udp::UdpTransport::bind(hp, target).await?));
        }
        if let Some(hp) = address.strip_prefix("udpout:") {
            return Ok(Self::Udp(udp::UdpTransport::connect(hp).await?));
        }
        Ok(Self::Crate(MavlinkTransport::connect(address).await?))
    }
}

impl Transport for Link {
    async fn recv(&self) -> Result<Raw, LinkError> {
        match self {
            Self::Udp(t) => t.recv().await,
            Self::Crate(t) => t.recv().await,
        }
    }

    async fn send(&self, frame: &Raw) -> Result<(), LinkError> {
        match self {
            Self::Udp(t) => t.send(frame).await,
            Self::Crate(t) => t.send(frame).await,
        }
    }
}

/// One end of an in-memory link.
pub struct MemTransport {
    rx: tokio::sync::Mutex<tokio::sync::mpsc::Receiver<Raw>>,
    tx: tokio::sync::mpsc::Sender<Raw>,
}

impl MemTransport {
    /// Two connected ends.
    pub fn pair(capacity: usize) -> (Self, Self) {
        let (atx, arx) = tokio::sync::mpsc::channel(capacity);
        let (btx, brx) = tokio::sync::mpsc::channel(capacity);
        let end = |rx, tx| Self {
            rx: tokio::sync::Mutex::new(rx),
            tx,
        };
        (end(arx, btx), end(brx, atx))
    }
}

impl Transport for MemTransport {
    async fn recv(&self) -> Result<Raw, LinkError> {
        self.rx.lock().await.recv().await.ok_or(LinkError::Closed)
    }

    async fn send(&self, frame: &Raw) -> Result<(), LinkError> {
        self.tx.send(copy(frame)).await.map_err(|_| LinkError::Closed)
    }
}

/// Split a datagram (or any byte buffer) into the valid frames it holds,
/// skipping garbage and bad CRCs. Returns the frames and the bytes skipped.
pub fn parse_frames(bytes: &[u8]) -> (Vec<Raw>, usize) {
    let mut out = vec![];
    let mut reader = mavlink::MavlinkReader::new(bytes);
    while let Ok(raw) = reader.read_any_raw_message::<Msg>() {
        out.push(raw);
    }
    let used: usize = out.iter().map(|r| raw_bytes(r).len()).sum();
    (out, bytes.len().saturating_sub(used))
}

/// The bytes of a frame, as sent on the wire.
pub fn raw_bytes(r: &Raw) -> &[u8] {
    match r {
        Raw::V1(m) => m.raw_bytes(),
        Raw::V2(m) => m.raw_bytes(),
    }
}

/// A copy of a frame (the crate's enum is not `Clone`; its variants are).
pub fn copy(r: &Raw) -> Raw {
    match r {
        Raw::V1(m) => Raw::V1(*m),
        Raw::V2(m) => Raw::V2(*m),
    }
}
