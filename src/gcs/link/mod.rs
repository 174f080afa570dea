//! The GCS transport: MAVLink over UDP with a peer table per socket.
//!
//! Why it exists: the `mavlink` crate's `udpin` answers only the last peer heard and drops
//! sends until someone talks. A vehicle serves several GCSs at once (QGroundControl on 14550,
//! MAVSDK on 14540, a MAVProxy somewhere else), so every socket here keeps its own table of
//! peers and telemetry goes to all of them. Like PX4 SITL, the default links *send first*: from
//! a fixed local port to 127.0.0.1:14550 (GCS) and 127.0.0.1:14540 (API), so a GCS that only
//! listens sees the vehicle at once. A `udpin` endpoint listens on an address and serves
//! whoever talks to it. Datagrams are walked by [`qp_wire::framing::walk_frames`] (the one
//! framer, also the SITL's), which checks CRCs, counts every garbage byte, hands each frame's
//! bytes and parsed message to the signature check and never panics.
//!
//! With a key ([`LinkOptions::signing_key`]) every frame sent is signed (link id = socket
//! index) and every frame received gets a verdict from [`super::signing`], counted in
//! [`AuthCounters`]; refused frames are delivered flagged so the GCS task can say so, never
//! acted on. With a tlog ([`LinkOptions::tlog`]) every valid frame sent or received is recorded
//! (SETUP_SIGNING excepted: it carries the key).
//!
//! One [`Signer`] serves both directions (the spec's single local stamp: outgoing stamps
//! follow the newest accepted incoming one). SETUP_SIGNING is handled here, in the receive
//! path, by the rule in [`super::signing`]: an accepted one switches the key (or turns signing
//! off) from the next frame on, a refused one is counted in [`SetupCounters`]; either way the
//! link says so in a STATUSTEXT and, with [`GcsLink::persist_signing`], writes the state file
//! (key + stamp) at once, every [`signing::STATE_WRITE_PERIOD`] and on
//! [`GcsLink::save_signing_state`] (clean shutdown). When an accepted incoming stamp pulls the
//! local one more than [`signing::EARLY_WRITE_RISE`] above the stored one, the receive path
//! wakes the periodic writer, which writes at once (the restart margin covers wall-clock
//! progress between writes, not a jump); the receive path itself never writes for this. The
//! frame itself still goes to the GCS task, which ignores it (or says "refused" like any refused
//! frame).
//!
//! Peers that stop talking are forgotten after [`PEER_TIMEOUT`] (the fixed remotes of `udpout`
//! endpoints never are).
//!
//! The rooms: [`endpoint`] (what to bind), [`peers`] (the peer table of each socket),
//! [`transport`] (binding, the reader tasks, sends and the tlog), [`rx`] (the pure receive
//! path: framing, signing verdicts, SETUP_SIGNING), [`signing_state`] (persisting the key and
//! stamp, announcing key changes); this file holds the link itself and its counters.

pub mod endpoint;
pub mod peers;
pub mod rx;
pub mod signing_state;
pub mod transport;

pub use endpoint::Endpoint;
pub use peers::PeerId;
pub use rx::{AuthCounters, KeyEvent, RxPath, SetupCounters};

use super::signing::{self, Auth, SigningKey, SigningState};
use crate::tlog::TlogWriter;
use mavlink::MavHeader;
use peers::Socket;
use qp_wire::codec::MavMessage;
use qp_wire::Counters;
use std::net::SocketAddr;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

/// quadpilot's system id on the GCS link.
pub const SYSTEM_ID: u8 = 1;
/// quadpilot's component id on the GCS link (MAV_COMP_ID_AUTOPILOT1).
pub const COMPONENT_ID: u8 = 1;
/// A peer not heard from for this long is dropped from the table.
pub const PEER_TIMEOUT: Duration = Duration::from_secs(10);

/// One received message.
#[derive(Debug, Clone)]
pub struct Inbound {
    pub from: PeerId,
    pub header: MavHeader,
    pub msg: MavMessage,
    /// Signing verdict. Refused messages are delivered only so the GCS task can say so; they
    /// must not be acted on.
    pub auth: Auth,
}

/// Counters of the GCS link (framing ones as `wire` counts them, signing, sends).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    pub rx: Counters,
    pub auth: AuthCounters,
    pub setup_signing: SetupCounters,
    /// Signing state file writes, and the ones that failed.
    pub state_writes: u64,
    /// Of `state_writes`, those made early (not on the period) because the local stamp rose
    /// more than [`signing::EARLY_WRITE_RISE`] above the stored one: a jump, or the clock just
    /// ahead of the periodic tick.
    pub state_writes_early: u64,
    pub state_write_errors: u64,
    pub sent: u64,
    /// Sends the kernel refused (buffer full, nobody listening).
    pub send_errors: u64,
    pub peers_seen: u64,
    /// Tlog records that could not be written.
    pub tlog_errors: u64,
}

/// Options of the link beyond its endpoints.
#[derive(Debug, Clone, Default)]
pub struct LinkOptions {
    /// Sign every outgoing frame and demand signatures on incoming control traffic.
    pub signing_key: Option<SigningKey>,
    /// Record every datagram sent and received here (`.tlog`, wall-clock µs since 1970).
    pub tlog: Option<std::path::PathBuf>,
    /// Which SETUP_SIGNING messages are taken.
    pub setup_signing: signing::SetupPolicy,
}

/// The send side: a sequence number per system id sent as (signatures use the receive path's
/// [`Signer`]).
struct TxPath {
    sequence: [u8; 256],
}

/// What every clone of a [`GcsLink`] shares: the sockets and their peer tables, both paths, the
/// counters, the tlog and the signing state file.
struct SharedLink {
    sockets: Vec<Socket>,
    /// Lock order: `tx` before `rx`.
    tx: Mutex<TxPath>,
    rx: Mutex<RxPath>,
    counters: Mutex<LinkCounters>,
    tlog: Option<Mutex<TlogWriter<std::fs::File>>>,
    /// The signing state file; its lock also serialises writes.
    state_file: Mutex<Option<std::path::PathBuf>>,
    /// The stamp last written to the state file (`u64::MAX` before the first write: nothing
    /// to compare with).
    on_disk: AtomicU64,
    /// Wakes the periodic writer for an early write (the receive path never writes itself).
    write_now: tokio::sync::Notify,
    /// When the last "SETUP_SIGNING refused" STATUSTEXT went out.
    last_setup_text: Mutex<Option<Instant>>,
    /// Detached links keep their last sends here instead ([`GcsLink::take_outbox`]).
    outbox: Option<Mutex<Outbox>>,
}

/// The sends a detached link keeps.
type Outbox = std::collections::VecDeque<(PeerId, Vec<u8>)>;

/// A detached link keeps at most this many sends.
pub const OUTBOX_LEN: usize = 256;

/// Wall-clock µs since the UNIX epoch (the tlog stamp QGC and MAVProxy write).
pub fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// The GCS link. Cheap to clone; sends never block.
///
/// A clone speaks as one system: its frames carry [`GcsLink::system_id`] and its broadcasts
/// go only to the sockets that system owns ([`GcsLink::for_system`]; all of them, system
/// [`SYSTEM_ID`], for the link as bound). `serve SWARM.json` runs one such view per vehicle
/// over one set of sockets, one signer and one set of counters.
#[derive(Clone)]
pub struct GcsLink {
    inner: Arc<SharedLink>,
    system_id: u8,
    /// The sockets this view broadcasts on (`None`: every socket).
    owned: Option<Arc<[usize]>>,
}

impl GcsLink {
    /// A link with no sockets: sends go nowhere (but are signed, counted and logged) and
    /// datagrams come in through [`GcsLink::ingest`] only. For tests and fuzzing.
    pub fn detached(opts: LinkOptions) -> std::io::Result<GcsLink> {
        let mut link = Self::from_sockets(Vec::new(), opts)?;
        if let Some(inner) = Arc::get_mut(&mut link.inner) {
            inner.outbox = Some(Mutex::new(std::collections::VecDeque::new()));
        }
        Ok(link)
    }

    /// The last [`OUTBOX_LEN`] sends of a detached link (empty for a bound one), oldest first.
    pub fn take_outbox(&self) -> Vec<(PeerId, Vec<u8>)> {
        match &self.inner.outbox {
            Some(o) => o.lock().expect("outbox lock").drain(..).collect(),
            None => Vec::new(),
        }
    }

    fn from_sockets(sockets: Vec<Socket>, opts: LinkOptions) -> std::io::Result<GcsLink> {
        let tlog = match &opts.tlog {
            Some(p) => {
                let f = std::fs::File::create(p).map_err(|e| {
                    std::io::Error::new(e.kind(), format!("tlog {}: {e}", p.display()))
                })?;
                Some(Mutex::new(TlogWriter::new(f)))
            }
            None => None,
        };
        Ok(GcsLink {
            inner: Arc::new(SharedLink {
                sockets,
                tx: Mutex::new(TxPath { sequence: [0; 256] }),
                rx: Mutex::new(RxPath::with_policy(opts.signing_key, opts.setup_signing)),
                counters: Mutex::new(LinkCounters::default()),
                tlog,
                state_file: Mutex::new(None),
                on_disk: AtomicU64::new(u64::MAX),
                write_now: tokio::sync::Notify::new(),
                last_setup_text: Mutex::new(None),
                outbox: None,
            }),
            system_id: SYSTEM_ID,
            owned: None,
        })
    }

    /// The same link speaking as system `system_id`, broadcasting only on `sockets` (`None`:
    /// every socket). Replies to a peer ([`GcsLink::send_to`]) go wherever the peer is.
    pub fn for_system(&self, system_id: u8, sockets: Option<Vec<usize>>) -> GcsLink {
        GcsLink {
            inner: self.inner.clone(),
            system_id,
            owned: sockets.map(Into::into),
        }
    }

    /// The system id this view's frames carry.
    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    /// Whether this view broadcasts on socket `socket`.
    pub fn owns(&self, socket: usize) -> bool {
        self.owned.as_ref().is_none_or(|o| o.contains(&socket))
    }

    /// The system ids whose SETUP_SIGNING the link takes (one key for the whole link; by
    /// default [`SYSTEM_ID`] only).
    pub fn set_system_ids(&self, ids: Vec<u8>) {
        self.inner.rx.lock().expect("rx lock").system_ids = ids;
    }

    /// Signing is on.
    pub fn signing(&self) -> bool {
        self.inner.rx.lock().expect("rx lock").signer.is_some()
    }

    /// The signing state now: key in use (None: off) and the local stamp.
    pub fn signing_state(&self) -> SigningState {
        self.inner.rx.lock().expect("rx lock").state()
    }

    /// The local address of socket `i`.
    pub fn local_addr(&self, i: usize) -> Option<SocketAddr> {
        self.inner.sockets.get(i)?.sock.local_addr().ok()
    }

    pub fn counters(&self) -> LinkCounters {
        let mut c = *self.inner.counters.lock().expect("counters lock");
        let r = self.inner.rx.lock().expect("rx lock").counters;
        c.rx = r.rx;
        c.auth = r.auth;
        c.setup_signing = r.setup_signing;
        c
    }

    /// Frame `msg` once per socket in `sockets` (same sequence number; the signature differs
    /// only by link id, which is the socket index).
    fn encode_for(&self, msg: &MavMessage, sockets: &[usize]) -> Vec<(usize, Vec<u8>)> {
        let mut tx = self.inner.tx.lock().expect("tx lock");
        let seq = &mut tx.sequence[self.system_id as usize];
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: COMPONENT_ID,
            sequence: *seq,
        };
        *seq = seq.wrapping_add(1);
        let mut rx = self.inner.rx.lock().expect("rx lock");
        match rx.signer.as_mut() {
            None => {
                let raw = signing::serialise(header, msg, None);
                let bytes = raw.raw_bytes().to_vec();
                sockets.iter().map(|&s| (s, bytes.clone())).collect()
            }
            Some(signer) => {
                let mut raw = mavlink::MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(header, msg);
                let now = signing::now_timestamp();
                sockets
                    .iter()
                    .map(|&s| {
                        let ts = signer.next_timestamp(now);
                        signer.sign(&mut raw, s.min(255) as u8, ts);
                        (s, raw.raw_bytes().to_vec())
                    })
                    .collect()
            }
        }
    }

    /// Send to one peer.
    pub fn send_to(&self, peer: PeerId, msg: &MavMessage) {
        for (_, bytes) in self.encode_for(msg, &[peer.socket]) {
            self.send_bytes(peer, &bytes);
        }
    }

    /// Send to every peer of every socket.
    pub fn broadcast(&self, msg: &MavMessage) {
        self.broadcast_where(msg, |_| true);
    }

    /// Send to every peer of socket `socket` only (one MAVLink link: one sequence number for
    /// all its peers, as [`GcsLink::broadcast`] does per socket).
    pub fn broadcast_on(&self, socket: usize, msg: &MavMessage) {
        self.broadcast_where(msg, |s| s == socket);
    }

    /// The sockets that have peers now, in order.
    pub fn active_sockets(&self) -> Vec<usize> {
        let mut sockets: Vec<usize> = self
            .peers()
            .iter()
            .map(|p| p.socket)
            .filter(|&s| self.owns(s))
            .collect();
        sockets.dedup();
        sockets
    }

    fn broadcast_where(&self, msg: &MavMessage, on: impl Fn(usize) -> bool) {
        let peers: Vec<PeerId> = self
            .peers()
            .into_iter()
            .filter(|p| self.owns(p.socket) && on(p.socket))
            .collect();
        if peers.is_empty() {
            return;
        }
        let mut sockets: Vec<usize> = peers.iter().map(|p| p.socket).collect();
        sockets.dedup();
        for (s, bytes) in self.encode_for(msg, &sockets) {
            for p in peers.iter().filter(|p| p.socket == s) {
                self.send_bytes(*p, &bytes);
            }
        }
    }

    /// Take in one datagram received on socket `socket` from `src`: log it, frame it, check
    /// signatures, note the peer. Returns the messages, refused ones included (flagged).
    ///
    /// A SETUP_SIGNING carries a secret key in clear, and the spec says keys must not reach
    /// log files: the tlog gets the datagram's other frames only.
    pub fn ingest(&self, socket: usize, src: SocketAddr, bytes: &[u8]) -> Vec<Inbound> {
        self.record_where(bytes, |m| !matches!(m, MavMessage::SETUP_SIGNING(_)));
        let from = PeerId { socket, addr: src };
        let mut out = Vec::new();
        let (events, ts) = {
            let mut rx = self.inner.rx.lock().expect("rx lock");
            rx.receive(bytes, signing::now_timestamp(), |header, msg, auth| {
                out.push(Inbound {
                    from,
                    header,
                    msg,
                    auth,
                })
            });
            (rx.take_events(), rx.timestamp())
        };
        // An incoming stamp ahead of our clock pulled the local one up: the restart margin
        // covers wall-clock progress between periodic writes, not such a jump, so the writer
        // stores it now (a stored wake-up if it is busy; never a write on this path).
        if self.needs_early_write(ts) {
            self.inner.write_now.notify_one();
        }
        if !out.is_empty() {
            self.note_peer(socket, src);
        }
        // After the peer is known, so the sender hears the outcome too.
        if !events.is_empty() {
            self.on_key_events(from, events);
        }
        out
    }
}

#[cfg(test)]
mod tests;
