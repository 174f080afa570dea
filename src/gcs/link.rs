//! The GCS transport: MAVLink over UDP with a peer table per socket.
//!
//! Why it exists: the `mavlink` crate's `udpin` answers only the last peer heard and drops
//! sends until someone talks. A vehicle serves several GCSs at once (QGroundControl on 14550,
//! MAVSDK on 14540, a MAVProxy somewhere else), so every socket here keeps its own table of
//! peers and telemetry goes to all of them. Like PX4 SITL, the default links *send first*: from
//! a fixed local port to 127.0.0.1:14550 (GCS) and 127.0.0.1:14540 (API), so a GCS that only
//! listens sees the vehicle at once. A `udpin` endpoint listens on an address and serves
//! whoever talks to it. The crate checks CRCs and decodes; datagrams are walked by
//! [`qp_sitl::wire::walk_frames`] (the SITL's own walk), which counts every garbage byte, hands
//! each frame's bytes to the signature check and never panics.
//!
//! With a key ([`LinkOptions::signing_key`]) every frame sent is signed (link id = socket
//! index) and every frame received gets a verdict from [`super::signing`], counted in
//! [`AuthCounters`]; refused frames are delivered flagged so the GCS task can say so, never
//! acted on. With a tlog ([`LinkOptions::tlog`]) every datagram sent or received is recorded.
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
//! progress between writes, not a jump); the receive path itself never writes for this. The frame itself still goes to the GCS
//! task, which ignores it (or says "refused" like any refused frame).
//!
//! Peers that stop talking are forgotten after [`PEER_TIMEOUT`] (the fixed remotes of `udpout`
//! endpoints never are).

use super::signing::{self, Auth, Refusal, Setup, SetupRefusal, Signer, SigningKey, SigningState};
use crate::tlog::TlogWriter;
use mavlink::MavHeader;
use qp_sitl::wire::{self, Counters, MavMessage};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

/// quadpilot's system id on the GCS link.
pub const SYSTEM_ID: u8 = 1;
/// quadpilot's component id on the GCS link (MAV_COMP_ID_AUTOPILOT1).
pub const COMPONENT_ID: u8 = 1;
/// A peer not heard from for this long is dropped from the table.
pub const PEER_TIMEOUT: Duration = Duration::from_secs(10);

/// One UDP endpoint of the GCS link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// Send to `remote` from `local` (PX4 SITL: 18570 → 14550, 14580 → 14540) and answer
    /// anyone else who talks to `local`.
    UdpOut {
        local: SocketAddr,
        remote: SocketAddr,
    },
    /// Listen on `local`; serve every peer that talks.
    UdpIn { local: SocketAddr },
}

impl Endpoint {
    /// Parse `udpout:LOCAL->REMOTE`, `udpout:REMOTE` (local port 0), `udpin:ADDR` or a bare
    /// `ADDR` (= udpin).
    pub fn parse(s: &str) -> Result<Endpoint, String> {
        let addr = |a: &str| -> Result<SocketAddr, String> {
            use std::net::ToSocketAddrs;
            a.to_socket_addrs()
                .ok()
                .and_then(|mut i| i.next())
                .ok_or_else(|| format!("not a UDP address: {a:?} (use HOST:PORT)"))
        };
        if let Some(rest) = s.strip_prefix("udpout:") {
            return match rest.split_once("->") {
                Some((l, r)) => Ok(Endpoint::UdpOut {
                    local: addr(l)?,
                    remote: addr(r)?,
                }),
                None => Ok(Endpoint::UdpOut {
                    local: "0.0.0.0:0".parse().unwrap(),
                    remote: addr(rest)?,
                }),
            };
        }
        let rest = s
            .strip_prefix("udpin:")
            .or_else(|| s.strip_prefix("udp:"))
            .unwrap_or(s);
        Ok(Endpoint::UdpIn { local: addr(rest)? })
    }

    /// PX4 SITL's defaults: the GCS link (18570 → 14550) and the API link (14580 → 14540).
    pub fn px4_defaults() -> Vec<Endpoint> {
        vec![
            Endpoint::UdpOut {
                local: "0.0.0.0:18570".parse().unwrap(),
                remote: "127.0.0.1:14550".parse().unwrap(),
            },
            Endpoint::UdpOut {
                local: "0.0.0.0:14580".parse().unwrap(),
                remote: "127.0.0.1:14540".parse().unwrap(),
            },
        ]
    }
}

/// A peer: which socket it talks to and from where.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PeerId {
    pub socket: usize,
    pub addr: SocketAddr,
}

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

#[derive(Debug, Clone, Copy)]
struct PeerInfo {
    last_heard: Option<Instant>,
    /// Fixed remote of a udpout endpoint: never expires.
    fixed: bool,
}

struct Socket {
    sock: Arc<UdpSocket>,
    tx: std::net::UdpSocket,
    peers: Mutex<HashMap<SocketAddr, PeerInfo>>,
}

/// Signing verdicts on received frames. With signing on, every frame that passed framing is
/// in exactly one of `signed`, `unsigned_accepted` and the three refusals; with it off, in
/// `unchecked`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AuthCounters {
    pub unchecked: u64,
    pub signed: u64,
    pub unsigned_accepted: u64,
    pub unsigned_refused: u64,
    pub bad_signature: u64,
    pub replayed: u64,
}

impl AuthCounters {
    pub fn refused(&self) -> u64 {
        self.unsigned_refused + self.bad_signature + self.replayed
    }

    /// Every frame given a verdict.
    pub fn total(&self) -> u64 {
        self.unchecked + self.signed + self.unsigned_accepted + self.refused()
    }

    fn count(&mut self, a: Auth) {
        match a {
            Auth::Unchecked => self.unchecked += 1,
            Auth::Signed => self.signed += 1,
            Auth::UnsignedAccepted => self.unsigned_accepted += 1,
            Auth::Refused(Refusal::Unsigned) => self.unsigned_refused += 1,
            Auth::Refused(Refusal::BadSignature) => self.bad_signature += 1,
            Auth::Refused(Refusal::Replayed) => self.replayed += 1,
        }
    }
}

/// SETUP_SIGNING messages addressed to us, by outcome (ones for other systems are not
/// counted).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SetupCounters {
    pub installed: u64,
    pub disabled: u64,
    /// Unsigned / wrong-key / replayed while a key is set, a bad initial timestamp, or not
    /// taken under the operator's [`signing::SetupPolicy`].
    pub refused: u64,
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

// ----------------------------------------------------------------------------------------------
// The receive path (pure)
// ----------------------------------------------------------------------------------------------

/// A change of the signing key made by a SETUP_SIGNING (or a refusal to make one), for the
/// link to announce and persist.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyEvent {
    /// A key was installed by (system, component).
    Installed(u8, u8),
    /// Signing was turned off by (system, component).
    Disabled(u8, u8),
    /// A SETUP_SIGNING from (system, component) was refused.
    Refused(SetupRefusal, u8, u8),
}

/// The STATUSTEXT of a refused SETUP_SIGNING: reason, sender, running count —
/// `SETUP_SIGNING refused (unsigned) 255/190 #3`. STATUSTEXT holds 50 characters; where the
/// whole does not fit (a long reason, a large count) the sender is left out, so the reason
/// and the count are never cut.
fn setup_refusal_text(why: signing::SetupRefusal, s: u8, c: u8, n: u64) -> String {
    let full = format!("SETUP_SIGNING refused ({}) {s}/{c} #{n}", why.as_str());
    if full.len() <= wire::STATUSTEXT_LEN {
        full
    } else {
        format!("SETUP_SIGNING refused ({}) #{n}", why.as_str())
    }
}

/// SETUP_SIGNING's message id.
const SETUP_SIGNING_ID: u32 = 256;

/// A datagram may hold a SETUP_SIGNING frame (cheap pre-check: a v2 marker followed, at the
/// message id's place, by id 256; [`without_setup_signing`] decides exactly).
fn carries_setup_signing(buf: &[u8]) -> bool {
    buf.windows(wire::V2_HEADER).any(|w| {
        w[0] == wire::STX_V2 && u32::from_le_bytes([w[7], w[8], w[9], 0]) == SETUP_SIGNING_ID
    })
}

/// The valid frames of `buf` except SETUP_SIGNING ones, concatenated (for the tlog).
fn without_setup_signing(buf: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(buf.len());
    wire::walk_frames(buf, &mut Counters::default(), |bytes, _, m| {
        if !matches!(m, MavMessage::SETUP_SIGNING(_)) {
            out.extend_from_slice(bytes);
        }
    });
    out
}

/// The receive path of the link without the socket: framing, then the signing verdict, then
/// SETUP_SIGNING. Pure apart from the clock stamp it is given; the fuzz tests drive it
/// directly.
#[derive(Debug, Clone, Default)]
pub struct RxPath {
    signer: Option<Signer>,
    /// The signer of a key turned off by SETUP_SIGNING: its stamp and replay table carry
    /// over to the next key (a key switched back on must not accept old frames again).
    parked: Option<Signer>,
    /// Never stamp below this (the persisted stamp on start).
    floor: u64,
    /// Which SETUP_SIGNING messages are taken.
    policy: signing::SetupPolicy,
    pub counters: LinkCounters,
    events: Vec<KeyEvent>,
}

impl RxPath {
    pub fn new(key: Option<SigningKey>) -> RxPath {
        RxPath {
            signer: key.map(Signer::new),
            ..RxPath::default()
        }
    }

    /// [`RxPath::new`] taking SETUP_SIGNING by `policy`.
    pub fn with_policy(key: Option<SigningKey>, policy: signing::SetupPolicy) -> RxPath {
        RxPath {
            policy,
            ..RxPath::new(key)
        }
    }

    /// Parse one datagram; every framed message, with its verdict, goes to `on_frame`.
    /// `now`: the local clock as a signing stamp ([`signing::now_timestamp`]).
    pub fn receive(
        &mut self,
        buf: &[u8],
        now: u64,
        mut on_frame: impl FnMut(MavHeader, MavMessage, Auth),
    ) {
        let RxPath {
            signer,
            parked,
            floor,
            policy,
            counters,
            events,
        } = self;
        let LinkCounters {
            rx,
            auth,
            setup_signing,
            ..
        } = counters;
        wire::walk_frames(buf, rx, |bytes, h, m| {
            let verdict = match signer.as_mut() {
                None => Auth::Unchecked,
                Some(s) => s.check(bytes, &m, now),
            };
            auth.count(verdict);
            if let MavMessage::SETUP_SIGNING(d) = &m {
                let (sys, comp) = (h.system_id as u8, h.component_id);
                match signing::setup_verdict(d, verdict, SYSTEM_ID, COMPONENT_ID, now, *policy) {
                    Setup::NotForUs => {}
                    Setup::Install { key, initial } => {
                        let mut s = match (signer.take(), parked.take()) {
                            (Some(mut s), _) | (None, Some(mut s)) => {
                                s.rekey(key);
                                s
                            }
                            (None, None) => Signer::new(key),
                        };
                        s.advance_to(initial.max(now).max(*floor));
                        *signer = Some(s);
                        setup_signing.installed += 1;
                        events.push(KeyEvent::Installed(sys, comp));
                    }
                    Setup::Disable => {
                        if let Some(s) = signer.take() {
                            *parked = Some(s);
                        }
                        setup_signing.disabled += 1;
                        events.push(KeyEvent::Disabled(sys, comp));
                    }
                    Setup::Refused(r) => {
                        setup_signing.refused += 1;
                        events.push(KeyEvent::Refused(r, sys, comp));
                    }
                }
            }
            on_frame(h, m, verdict);
        });
    }

    /// Key changes (and refusals) since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<KeyEvent> {
        std::mem::take(&mut self.events)
    }

    /// The key in use (None: signing off).
    pub fn key(&self) -> Option<&SigningKey> {
        self.signer.as_ref().map(|s| s.key())
    }

    /// The local stamp: the last sent or accepted (or the floor).
    pub fn timestamp(&self) -> u64 {
        self.signer
            .as_ref()
            .or(self.parked.as_ref())
            .map_or(0, |s| s.timestamp())
            .max(self.floor)
    }

    /// Never stamp below `ts` from now on (the persisted stamp on start).
    pub fn advance_to(&mut self, ts: u64) {
        self.floor = self.floor.max(ts.min(signing::MAX_TIMESTAMP));
        for s in [&mut self.signer, &mut self.parked].into_iter().flatten() {
            s.advance_to(ts);
        }
    }

    /// What the state file should hold now.
    pub fn state(&self) -> SigningState {
        SigningState {
            key: self.key().cloned(),
            timestamp: self.timestamp(),
        }
    }
}

// ----------------------------------------------------------------------------------------------
// The link
// ----------------------------------------------------------------------------------------------

/// The send side: sequence numbers (signatures use the receive path's [`Signer`]).
struct TxPath {
    sequence: u8,
}

struct Inner {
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
#[derive(Clone)]
pub struct GcsLink {
    inner: Arc<Inner>,
}

impl GcsLink {
    /// Bind every endpoint (errors surface here) and start one reader task per socket.
    /// Must be called inside a tokio runtime.
    pub async fn bind(
        endpoints: &[Endpoint],
    ) -> std::io::Result<(GcsLink, mpsc::Receiver<Inbound>)> {
        Self::bind_with(endpoints, LinkOptions::default()).await
    }

    /// [`GcsLink::bind`] with signing and/or a tlog.
    pub async fn bind_with(
        endpoints: &[Endpoint],
        opts: LinkOptions,
    ) -> std::io::Result<(GcsLink, mpsc::Receiver<Inbound>)> {
        let mut sockets = Vec::new();
        for ep in endpoints {
            let (local, fixed) = match *ep {
                Endpoint::UdpOut { local, remote } => (local, Some(remote)),
                Endpoint::UdpIn { local } => (local, None),
            };
            let std_sock = std::net::UdpSocket::bind(local).map_err(|e| {
                std::io::Error::new(e.kind(), format!("GCS link: cannot bind {local}: {e}"))
            })?;
            std_sock.set_nonblocking(true)?;
            // Sends go through a plain non-blocking clone: tokio's try_send_to refuses until
            // the reactor has seen the socket writable, which would drop the first datagrams.
            let tx = std_sock.try_clone()?;
            let sock = UdpSocket::from_std(std_sock)?;
            let mut peers = HashMap::new();
            if let Some(r) = fixed {
                peers.insert(
                    r,
                    PeerInfo {
                        last_heard: None,
                        fixed: true,
                    },
                );
            }
            sockets.push(Socket {
                sock: Arc::new(sock),
                tx,
                peers: Mutex::new(peers),
            });
        }
        let link = Self::from_sockets(sockets, opts)?;
        let (tx, rx) = mpsc::channel(1024);
        for i in 0..link.inner.sockets.len() {
            let l = link.clone();
            let tx = tx.clone();
            tokio::spawn(async move { l.read_loop(i, tx).await });
        }
        Ok((link, rx))
    }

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
            inner: Arc::new(Inner {
                sockets,
                tx: Mutex::new(TxPath { sequence: 0 }),
                rx: Mutex::new(RxPath::with_policy(opts.signing_key, opts.setup_signing)),
                counters: Mutex::new(LinkCounters::default()),
                tlog,
                state_file: Mutex::new(None),
                on_disk: AtomicU64::new(u64::MAX),
                write_now: tokio::sync::Notify::new(),
                last_setup_text: Mutex::new(None),
                outbox: None,
            }),
        })
    }

    /// Signing is on.
    pub fn signing(&self) -> bool {
        self.inner.rx.lock().expect("rx lock").signer.is_some()
    }

    /// The signing state now: key in use (None: off) and the local stamp.
    pub fn signing_state(&self) -> SigningState {
        self.inner.rx.lock().expect("rx lock").state()
    }

    /// Keep the signing state in `path` (PX4's key file layout, see [`SigningState`]).
    /// `stored`: what the file held at start — the local stamp is raised to
    /// [`signing::start_stamp`] of its stamp (plus [`signing::RESTART_MARGIN`]; one more than
    /// [`signing::FUTURE_WINDOW`] ahead of the clock is ignored under
    /// [`signing::FarAhead::Ignore`]). Writes the file now (errors surface here), then every
    /// [`signing::STATE_WRITE_PERIOD`] and at once when the local stamp rises more than
    /// [`signing::EARLY_WRITE_RISE`] above the written one (both when called inside a tokio
    /// runtime: a writer task, woken by the receive path), and on every key change; call
    /// [`GcsLink::save_signing_state`] at shutdown.
    pub fn persist_signing(
        &self,
        path: std::path::PathBuf,
        stored: Option<&SigningState>,
        far_ahead: signing::FarAhead,
    ) -> std::io::Result<()> {
        if let Some(st) = stored {
            let start = signing::start_stamp(st.timestamp, signing::now_timestamp(), far_ahead);
            self.inner.rx.lock().expect("rx lock").advance_to(start);
        }
        *self.inner.state_file.lock().expect("state lock") = Some(path);
        self.save_signing_state()?;
        if tokio::runtime::Handle::try_current().is_ok() {
            let l = self.clone();
            tokio::spawn(async move {
                let mut t = tokio::time::interval(signing::STATE_WRITE_PERIOD);
                t.tick().await; // the first tick is immediate: written above
                loop {
                    let early = tokio::select! {
                        _ = t.tick() => false,
                        _ = l.inner.write_now.notified() => true,
                    };
                    // A stale wake-up (a key change wrote the file meanwhile) writes nothing.
                    if early && !l.needs_early_write(l.signing_state().timestamp) {
                        continue;
                    }
                    match l.save_signing_state() {
                        Ok(()) if early => {
                            l.inner
                                .counters
                                .lock()
                                .expect("counters lock")
                                .state_writes_early += 1;
                        }
                        Ok(()) => {}
                        Err(e) => tracing::warn!(target: "gcs", "signing state not saved: {e}"),
                    }
                    // The next periodic write is a full period after this one, whatever
                    // caused it.
                    t.reset();
                }
            });
        }
        Ok(())
    }

    /// The local stamp `ts` is more than [`signing::EARLY_WRITE_RISE`] above the stored one.
    fn needs_early_write(&self, ts: u64) -> bool {
        ts > self
            .inner
            .on_disk
            .load(Ordering::Relaxed)
            .saturating_add(signing::EARLY_WRITE_RISE)
    }

    /// Write the signing state file now (no-op without [`GcsLink::persist_signing`]).
    pub fn save_signing_state(&self) -> std::io::Result<()> {
        let path = self.inner.state_file.lock().expect("state lock");
        let Some(p) = path.as_ref() else {
            return Ok(());
        };
        let st = self.signing_state();
        let r = st.save(p);
        let mut c = self.inner.counters.lock().expect("counters lock");
        match &r {
            Ok(()) => {
                c.state_writes += 1;
                self.inner.on_disk.store(st.timestamp, Ordering::Relaxed);
            }
            Err(_) => c.state_write_errors += 1,
        }
        r
    }

    /// Announce and persist what SETUP_SIGNING did (after the rx lock is released).
    fn on_key_events(&self, from: PeerId, events: Vec<KeyEvent>) {
        // Every GCS hears it; a detached link (no peer table) tells the sender.
        let announce = |m: &MavMessage| {
            if self.inner.sockets.is_empty() {
                self.send_to(from, m)
            } else {
                self.broadcast(m)
            }
        };
        use mavlink::dialects::common::MavSeverity as S;
        for e in events {
            let (sev, text) = match e {
                KeyEvent::Installed(s, c) => (
                    S::MAV_SEVERITY_NOTICE,
                    format!("signing key set by {s}/{c}"),
                ),
                KeyEvent::Disabled(s, c) => {
                    (S::MAV_SEVERITY_WARNING, format!("signing off, by {s}/{c}"))
                }
                KeyEvent::Refused(why, s, c) => {
                    let now = Instant::now();
                    let mut last = self.inner.last_setup_text.lock().expect("text lock");
                    if last.is_some_and(|t| now.duration_since(t) < Duration::from_secs(1)) {
                        continue;
                    }
                    *last = Some(now);
                    let n = self.counters().setup_signing.refused;
                    (S::MAV_SEVERITY_WARNING, setup_refusal_text(why, s, c, n))
                }
            };
            if !matches!(e, KeyEvent::Refused(..)) {
                tracing::info!(target: "gcs", "{text}");
                if let Err(err) = self.save_signing_state() {
                    tracing::warn!(target: "gcs", "signing state not saved: {err}");
                    announce(&MavMessage::STATUSTEXT(wire::statustext(
                        S::MAV_SEVERITY_CRITICAL,
                        "signing key not saved: see the vehicle's log",
                    )));
                }
            }
            announce(&MavMessage::STATUSTEXT(wire::statustext(sev, &text)));
        }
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

    /// Every peer known now (fixed remotes included), per socket.
    pub fn peers(&self) -> Vec<PeerId> {
        let mut out = Vec::new();
        for (i, s) in self.inner.sockets.iter().enumerate() {
            for a in s.peers.lock().expect("peers lock").keys() {
                out.push(PeerId {
                    socket: i,
                    addr: *a,
                });
            }
        }
        out
    }

    /// Forget peers not heard for [`PEER_TIMEOUT`].
    pub fn expire_peers(&self, now: Instant) {
        for s in &self.inner.sockets {
            s.peers.lock().expect("peers lock").retain(|_, p| {
                p.fixed
                    || p.last_heard
                        .is_some_and(|t| now.duration_since(t) < PEER_TIMEOUT)
            });
        }
    }

    /// Frame `msg` once per socket in `sockets` (same sequence number; the signature differs
    /// only by link id, which is the socket index).
    fn encode_for(&self, msg: &MavMessage, sockets: &[usize]) -> Vec<(usize, Vec<u8>)> {
        let mut tx = self.inner.tx.lock().expect("tx lock");
        let header = MavHeader {
            system_id: SYSTEM_ID as u32,
            component_id: COMPONENT_ID,
            sequence: tx.sequence,
        };
        tx.sequence = tx.sequence.wrapping_add(1);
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

    fn record(&self, bytes: &[u8]) {
        if let Some(t) = &self.inner.tlog {
            let r = t
                .lock()
                .expect("tlog lock")
                .record_datagram(unix_us(), bytes);
            if r.is_err() {
                self.inner
                    .counters
                    .lock()
                    .expect("counters lock")
                    .tlog_errors += 1;
            }
        }
    }

    fn send_bytes(&self, peer: PeerId, bytes: &[u8]) {
        let Some(s) = self.inner.sockets.get(peer.socket) else {
            if let Some(o) = &self.inner.outbox {
                let mut o = o.lock().expect("outbox lock");
                if o.len() >= OUTBOX_LEN {
                    o.pop_front();
                }
                o.push_back((peer, bytes.to_vec()));
                self.record(bytes);
                self.inner.counters.lock().expect("counters lock").sent += 1;
            }
            return;
        };
        let ok = s.tx.send_to(bytes, peer.addr).is_ok();
        if ok {
            self.record(bytes);
        }
        let mut c = self.inner.counters.lock().expect("counters lock");
        if ok {
            c.sent += 1;
        } else {
            c.send_errors += 1;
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
        let mut sockets: Vec<usize> = self.peers().iter().map(|p| p.socket).collect();
        sockets.dedup();
        sockets
    }

    fn broadcast_where(&self, msg: &MavMessage, on: impl Fn(usize) -> bool) {
        let peers: Vec<PeerId> = self.peers().into_iter().filter(|p| on(p.socket)).collect();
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
    /// log files: a datagram holding one is logged without it (its other frames kept).
    pub fn ingest(&self, socket: usize, src: SocketAddr, bytes: &[u8]) -> Vec<Inbound> {
        let secret = self.inner.tlog.is_some() && carries_setup_signing(bytes);
        if secret {
            self.record(&without_setup_signing(bytes));
        } else {
            self.record(bytes);
        }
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

    fn note_peer(&self, socket: usize, src: SocketAddr) {
        let Some(s) = self.inner.sockets.get(socket) else {
            return;
        };
        let new = {
            let mut peers = s.peers.lock().expect("peers lock");
            let e = peers.entry(src).or_insert(PeerInfo {
                last_heard: None,
                fixed: false,
            });
            let new = e.last_heard.is_none();
            e.last_heard = Some(Instant::now());
            new
        };
        if new {
            tracing::info!(target: "gcs", "GCS peer {src} on socket {socket}");
            self.inner
                .counters
                .lock()
                .expect("counters lock")
                .peers_seen += 1;
        }
    }

    async fn read_loop(self, i: usize, tx: mpsc::Sender<Inbound>) {
        let sock = self.inner.sockets[i].sock.clone();
        let mut buf = vec![0u8; 65536];
        loop {
            let (n, src) = match sock.recv_from(&mut buf).await {
                Ok(x) => x,
                // ICMP errors from earlier sends (nobody on 14550 yet) surface here: ignore.
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::ConnectionRefused
                            | std::io::ErrorKind::ConnectionReset
                            | std::io::ErrorKind::Interrupted
                            | std::io::ErrorKind::WouldBlock
                    ) =>
                {
                    continue
                }
                Err(e) => {
                    tracing::error!(target: "gcs", "GCS socket {i}: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            };
            for m in self.ingest(i, src, &buf[..n]) {
                if tx.send(m).await.is_err() {
                    return;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common as mav;
    use qp_sitl::wire::Encoder;

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA::default())
    }

    #[test]
    fn endpoints_parse() {
        assert_eq!(
            Endpoint::parse("udpin:127.0.0.1:14555").unwrap(),
            Endpoint::UdpIn {
                local: "127.0.0.1:14555".parse().unwrap()
            }
        );
        assert_eq!(
            Endpoint::parse("udpout:127.0.0.1:1->127.0.0.1:2").unwrap(),
            Endpoint::UdpOut {
                local: "127.0.0.1:1".parse().unwrap(),
                remote: "127.0.0.1:2".parse().unwrap()
            }
        );
        assert!(Endpoint::parse("udpin:nonsense").is_err());
    }

    #[tokio::test]
    async fn serves_several_peers_and_counts_garbage() {
        let (link, mut rx) = GcsLink::bind(&[Endpoint::UdpIn {
            local: "127.0.0.1:0".parse().unwrap(),
        }])
        .await
        .unwrap();
        let addr = link.local_addr(0).unwrap();
        let a = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let b = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let mut enc = Encoder::new(255, 190);
        a.send_to(&enc.frame(&hb()), addr).await.unwrap();
        b.send_to(b"\xfd\x09garbage\xfe", addr).await.unwrap();
        b.send_to(&enc.frame(&hb()), addr).await.unwrap();
        for _ in 0..2 {
            let m = tokio::time::timeout(Duration::from_secs(2), rx.recv())
                .await
                .unwrap()
                .unwrap();
            assert_eq!(m.header.system_id, 255);
        }
        assert_eq!(link.peers().len(), 2);
        link.broadcast(&hb());
        let mut buf = [0u8; 512];
        for s in [&a, &b] {
            let (n, _) = tokio::time::timeout(Duration::from_secs(2), s.recv_from(&mut buf))
                .await
                .unwrap()
                .unwrap();
            let mut c = Counters::default();
            let mut got = Vec::new();
            wire::parse_datagram(&buf[..n], &mut c, |h, m| got.push((h, m)));
            assert_eq!(got.len(), 1);
            assert_eq!(got[0].0.system_id, SYSTEM_ID as u32);
            assert_eq!(got[0].0.component_id, COMPONENT_ID);
        }
        let c = link.counters();
        assert!(c.rx.junk_bytes > 0 || c.rx.truncated > 0, "{c:?}");
        assert_eq!(c.peers_seen, 2);
    }

    #[tokio::test]
    async fn udpout_sends_before_anyone_talks() {
        let gcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let (link, _rx) = GcsLink::bind(&[Endpoint::UdpOut {
            local: "127.0.0.1:0".parse().unwrap(),
            remote: gcs.local_addr().unwrap(),
        }])
        .await
        .unwrap();
        link.broadcast(&hb());
        let mut buf = [0u8; 512];
        let (n, from) = tokio::time::timeout(Duration::from_secs(2), gcs.recv_from(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0);
        assert_eq!(from, link.local_addr(0).unwrap());
    }

    fn signed_frame(key: [u8; 32], link: u8, ts: u64, msg: &MavMessage) -> Vec<u8> {
        let s = Signer::new(SigningKey(key));
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        signing::serialise(h, msg, Some((&s, link, ts)))
            .raw_bytes()
            .to_vec()
    }

    #[test]
    fn receive_path_counts_signed_unsigned_wrong_key_and_replayed() {
        let key = [3u8; 32];
        let mut rx = RxPath::new(Some(SigningKey(key)));
        let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
        let now = signing::now_timestamp();
        let good = signed_frame(key, 0, now, &cmd);
        let wrong = signed_frame([4u8; 32], 0, now + 1, &cmd);
        let unsigned = Encoder::new(255, 190).frame(&cmd);
        let unsigned_hb = Encoder::new(255, 190).frame(&hb());
        let mut verdicts = Vec::new();
        for d in [&good, &wrong, &unsigned, &good, &unsigned_hb] {
            rx.receive(d, now, |_, _, a| verdicts.push(a));
        }
        // Two frames in one datagram, the second a fresh signed one.
        let mut two = signed_frame(key, 0, now + 2, &cmd);
        two.extend(signed_frame(key, 0, now + 3, &hb()));
        rx.receive(&two, now, |_, _, a| verdicts.push(a));
        use signing::Refusal as R;
        assert_eq!(
            verdicts,
            vec![
                Auth::Signed,
                Auth::Refused(R::BadSignature),
                Auth::Refused(R::Unsigned),
                Auth::Refused(R::Replayed),
                Auth::UnsignedAccepted,
                Auth::Signed,
                Auth::Signed,
            ]
        );
        let c = rx.counters;
        assert_eq!(c.rx.frames, 7);
        assert_eq!(c.auth.total(), 7);
        assert_eq!(
            (
                c.auth.signed,
                c.auth.bad_signature,
                c.auth.unsigned_refused,
                c.auth.replayed
            ),
            (3, 1, 1, 1)
        );
        assert_eq!(c.auth.unsigned_accepted, 1);
    }

    fn setup(key: [u8; 32], ts: u64, target: u8) -> MavMessage {
        MavMessage::SETUP_SIGNING(mav::SETUP_SIGNING_DATA {
            initial_timestamp: ts,
            target_system: target,
            target_component: 0,
            secret_key: key,
        })
    }

    fn verdicts(rx: &mut RxPath, d: &[u8], now: u64) -> Vec<Auth> {
        let mut v = Vec::new();
        rx.receive(d, now, |_, _, a| v.push(a));
        v
    }

    #[test]
    fn setup_signing_on_an_unsigned_link_installs_the_key_for_the_next_frames() {
        let key = [0x42u8; 32];
        let now = signing::now_timestamp();
        let mut rx = RxPath::new(None);
        let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
        let mut enc = Encoder::new(255, 190);
        // Not for us: nothing happens.
        assert_eq!(
            verdicts(&mut rx, &enc.frame(&setup(key, now, 2)), now),
            vec![Auth::Unchecked]
        );
        assert!(rx.key().is_none());
        assert_eq!(rx.counters.setup_signing, SetupCounters::default());
        // SETUP_SIGNING then an unsigned command in the same datagram: the key applies to
        // the command already.
        let mut d = enc.frame(&setup(key, now + 1_000_000, 1));
        d.extend(enc.frame(&cmd));
        assert_eq!(
            verdicts(&mut rx, &d, now),
            vec![Auth::Unchecked, Auth::Refused(Refusal::Unsigned)]
        );
        assert_eq!(rx.key(), Some(&SigningKey(key)));
        assert_eq!(rx.counters.setup_signing.installed, 1);
        assert_eq!(rx.take_events(), vec![KeyEvent::Installed(255, 190)]);
        // The initial timestamp (ahead of the clock) raised the local stamp.
        assert!(rx.timestamp() >= now + 1_000_000);
        let good = signed_frame(key, 0, now + 2_000_000, &cmd);
        assert_eq!(verdicts(&mut rx, &good, now), vec![Auth::Signed]);
    }

    #[test]
    fn setup_signing_with_a_key_set_must_be_signed_with_it() {
        let (k1, k2, k3) = ([1u8; 32], [2u8; 32], [3u8; 32]);
        let now = signing::now_timestamp();
        let mut rx = RxPath::new(Some(SigningKey(k1)));
        let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
        // Unsigned, and signed with a wrong key: refused, counted, key kept.
        let unsigned = Encoder::new(255, 190).frame(&setup(k2, now, 1));
        assert_eq!(
            verdicts(&mut rx, &unsigned, now),
            vec![Auth::Refused(Refusal::Unsigned)]
        );
        let wrong = signed_frame(k3, 0, now + 1, &setup(k2, now, 1));
        assert_eq!(
            verdicts(&mut rx, &wrong, now),
            vec![Auth::Refused(Refusal::BadSignature)]
        );
        assert_eq!(rx.counters.setup_signing.refused, 2);
        assert_eq!(
            rx.take_events(),
            vec![
                KeyEvent::Refused(SetupRefusal::NotSigned(Refusal::Unsigned), 255, 190),
                KeyEvent::Refused(SetupRefusal::NotSigned(Refusal::BadSignature), 255, 190),
            ]
        );
        assert_eq!(rx.key(), Some(&SigningKey(k1)));
        let old_cmd = signed_frame(k1, 0, now + 2, &cmd);
        assert_eq!(verdicts(&mut rx, &old_cmd, now), vec![Auth::Signed]);
        // Signed with the current key: k2 from the next frame on.
        let ok = signed_frame(k1, 0, now + 3, &setup(k2, 0, 1));
        assert_eq!(verdicts(&mut rx, &ok, now), vec![Auth::Signed]);
        assert_eq!(rx.key(), Some(&SigningKey(k2)));
        assert_eq!(
            verdicts(&mut rx, &signed_frame(k1, 0, now + 4, &cmd), now),
            vec![Auth::Refused(Refusal::BadSignature)]
        );
        assert_eq!(
            verdicts(&mut rx, &signed_frame(k2, 0, now + 5, &cmd), now),
            vec![Auth::Signed]
        );
        // A replay of the accepted SETUP_SIGNING (old key, old stamp) changes nothing.
        assert_eq!(
            verdicts(&mut rx, &ok, now),
            vec![Auth::Refused(Refusal::BadSignature)]
        );
        // All-zero key, signed with k2: signing off.
        let off = signed_frame(k2, 0, now + 6, &setup([0; 32], 0, 1));
        assert_eq!(verdicts(&mut rx, &off, now), vec![Auth::Signed]);
        assert!(rx.key().is_none());
        assert_eq!(rx.counters.setup_signing.disabled, 1);
        let unsigned_cmd = Encoder::new(255, 190).frame(&cmd);
        assert_eq!(verdicts(&mut rx, &unsigned_cmd, now), vec![Auth::Unchecked]);
        // Back on with k2 (unsigned: signing is off): the replay table survived, so the old
        // k2 command is still a replay.
        let on = Encoder::new(255, 190).frame(&setup(k2, 0, 1));
        verdicts(&mut rx, &on, now);
        assert_eq!(rx.key(), Some(&SigningKey(k2)));
        assert_eq!(
            verdicts(&mut rx, &signed_frame(k2, 0, now + 5, &cmd), now),
            vec![Auth::Refused(Refusal::Replayed)]
        );
        assert_eq!(rx.counters.setup_signing.installed, 2);
    }

    #[tokio::test]
    async fn setup_signing_is_persisted_and_a_restart_never_stamps_behind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("signing.bin");
        let key = [9u8; 32];
        let link = GcsLink::detached(LinkOptions::default()).unwrap();
        link.persist_signing(path.clone(), None, signing::FarAhead::Keep)
            .unwrap();
        assert_eq!(
            SigningState::load(&path).unwrap().unwrap().key,
            None,
            "written at once, signing off"
        );
        let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
        // A key 100 s ahead of the clock, set over the link.
        let ahead = signing::now_timestamp() + 10_000_000;
        let msgs = link.ingest(
            0,
            peer,
            &Encoder::new(255, 190).frame(&setup(key, ahead, 1)),
        );
        assert_eq!(msgs.len(), 1);
        assert!(link.signing());
        let st = SigningState::load(&path).unwrap().unwrap();
        assert_eq!(st.key, Some(SigningKey(key)));
        assert!(st.timestamp >= ahead);
        // Sends are signed with it, stamped ahead, and announced.
        link.send_to(
            PeerId {
                socket: 0,
                addr: peer,
            },
            &hb(),
        );
        let sent = link.take_outbox();
        assert_eq!(sent.len(), 2, "the announcement and the heartbeat");
        let mut check = RxPath::new(Some(SigningKey(key)));
        let mut last = 0;
        for (_, bytes) in &sent {
            assert_eq!(verdicts(&mut check, bytes, 0), vec![Auth::Signed]);
            let n = bytes.len();
            let mut ts = [0u8; 8];
            ts[..6].copy_from_slice(&bytes[n - 12..n - 6]);
            last = u64::from_le_bytes(ts);
            assert!(last >= ahead);
        }
        link.save_signing_state().unwrap();
        let stored = SigningState::load(&path).unwrap().unwrap();
        assert!(stored.timestamp >= last);
        // "Restart": a new link with the stored key and stamp.
        let again = GcsLink::detached(LinkOptions {
            signing_key: stored.key.clone(),
            tlog: None,
            ..LinkOptions::default()
        })
        .unwrap();
        again
            .persist_signing(path.clone(), Some(&stored), signing::FarAhead::Keep)
            .unwrap();
        assert!(again.signing_state().timestamp >= stored.timestamp + signing::RESTART_MARGIN);
        let c = again.counters();
        assert_eq!((c.state_writes, c.state_write_errors), (1, 0));
        // A refused SETUP_SIGNING is counted and said, and the key stays.
        let msgs = again.ingest(
            0,
            peer,
            &Encoder::new(255, 190).frame(&setup([7; 32], 0, 1)),
        );
        assert_eq!(msgs[0].auth, Auth::Refused(Refusal::Unsigned));
        assert_eq!(again.counters().setup_signing.refused, 1);
        assert_eq!(again.signing_state().key, Some(SigningKey(key)));
        let texts: Vec<String> = again
            .take_outbox()
            .iter()
            .filter_map(|(_, b)| {
                let mut c = Counters::default();
                let mut t = None;
                wire::parse_datagram(b, &mut c, |_, m| {
                    if let MavMessage::STATUSTEXT(s) = m {
                        t = Some(String::from_utf8_lossy(&s.text.to_vec()).to_string());
                    }
                });
                t
            })
            .collect();
        assert!(
            texts
                .iter()
                .any(|t| t.contains("SETUP_SIGNING refused (unsigned)")),
            "{texts:?}"
        );
    }

    #[tokio::test]
    async fn the_tlog_never_holds_a_setup_signing_key() {
        let dir = tempfile::tempdir().unwrap();
        let tlog = dir.path().join("gcs.tlog");
        let link = GcsLink::detached(LinkOptions {
            signing_key: None,
            tlog: Some(tlog.clone()),
            ..LinkOptions::default()
        })
        .unwrap();
        let secret = [0xC3u8; 32];
        let mut enc = Encoder::new(255, 190);
        let mut d = enc.frame(&hb());
        d.extend(enc.frame(&setup(secret, 0, 1)));
        d.extend(enc.frame(&hb()));
        // Also one for another system: a key is a key.
        let other = enc.frame(&setup(secret, 0, 7));
        let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
        assert_eq!(link.ingest(0, peer, &d).len(), 3);
        assert_eq!(link.ingest(0, peer, &other).len(), 1);
        assert!(link.signing());
        drop(link);
        let bytes = std::fs::read(&tlog).unwrap();
        assert!(
            !bytes.windows(32).any(|w| w == secret),
            "the secret key is in the tlog"
        );
        // The heartbeats around it are kept, and the file is a well-formed tlog record by
        // record (read as one datagram instead, a timestamp byte that looks like a frame
        // marker can swallow the rest: the test then failed on some wall-clock times).
        let records = crate::tlog::TlogReader::new(&bytes[..]).read_all().unwrap();
        let n = records
            .iter()
            .filter(|r| matches!(r.message, MavMessage::HEARTBEAT(_)))
            .count();
        assert_eq!(n, 2, "heartbeats in the tlog: {records:?}");
        assert!(records
            .iter()
            .all(|r| !matches!(r.message, MavMessage::SETUP_SIGNING(_))));
        assert!(carries_setup_signing(&other) && !carries_setup_signing(&enc.frame(&hb())));
    }

    #[tokio::test]
    async fn signed_link_sends_signed_frames_with_socket_link_id() {
        let gcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let key = [5u8; 32];
        let (link, _rx) = GcsLink::bind_with(
            &[Endpoint::UdpOut {
                local: "127.0.0.1:0".parse().unwrap(),
                remote: gcs.local_addr().unwrap(),
            }],
            LinkOptions {
                signing_key: Some(SigningKey(key)),
                tlog: None,
                ..LinkOptions::default()
            },
        )
        .await
        .unwrap();
        link.broadcast(&hb());
        link.broadcast(&hb());
        let mut check = RxPath::new(Some(SigningKey(key)));
        let mut buf = [0u8; 512];
        for _ in 0..2 {
            let (n, _) = tokio::time::timeout(Duration::from_secs(2), gcs.recv_from(&mut buf))
                .await
                .unwrap()
                .unwrap();
            assert_eq!(buf[2] & 1, 1, "signed flag");
            let mut v = Vec::new();
            check.receive(&buf[..n], signing::now_timestamp(), |_, _, a| v.push(a));
            assert_eq!(v, vec![Auth::Signed]);
        }
    }

    /// The STATUSTEXTs among `sent`.
    fn texts_of(sent: &[(PeerId, Vec<u8>)]) -> Vec<String> {
        let mut out = Vec::new();
        for (_, b) in sent {
            wire::parse_datagram(b, &mut Counters::default(), |_, m| {
                if let MavMessage::STATUSTEXT(s) = m {
                    out.push(wire::statustext_str(&s));
                }
            });
        }
        out
    }

    #[test]
    fn setup_refusal_texts_fit_a_statustext_with_reason_and_count_whole() {
        use signing::{Refusal, SetupRefusal as R};
        let all = [
            R::NotSigned(Refusal::Unsigned),
            R::NotSigned(Refusal::BadSignature),
            R::NotSigned(Refusal::Replayed),
            R::BadTimestamp,
            R::TooFarAhead,
            R::PolicyRefuse,
            R::PolicyNeedsKey,
        ];
        for why in all {
            // Whole for every count below 10^8 (a refusal a microsecond for 100 s).
            for n in [1, 99, 100, 123_456, 99_999_999] {
                let t = setup_refusal_text(why, 255, 255, n);
                assert!(t.len() <= wire::STATUSTEXT_LEN, "{t:?}");
                assert!(
                    t.contains(why.as_str()) && t.ends_with(&format!(" #{n}")),
                    "{t:?}"
                );
            }
        }
        assert_eq!(
            setup_refusal_text(R::NotSigned(Refusal::Unsigned), 255, 190, 3),
            "SETUP_SIGNING refused (unsigned) 255/190 #3"
        );
    }

    #[test]
    fn setup_signing_policies_decide_who_may_set_the_key() {
        use signing::SetupPolicy;
        let (k1, k2) = ([0x11u8; 32], [0x22u8; 32]);
        let now = signing::now_timestamp();
        let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let mut enc = Encoder::new(255, 190);
        let link = |key: Option<[u8; 32]>, p| {
            GcsLink::detached(LinkOptions {
                signing_key: key.map(SigningKey),
                setup_signing: p,
                ..LinkOptions::default()
            })
            .unwrap()
        };
        // Signed, no key: an unsigned SETUP_SIGNING (anyone on the network) is refused and
        // said; the vehicle stays unsigned and keeps taking unsigned commands.
        let l = link(None, SetupPolicy::Signed);
        l.ingest(0, peer, &enc.frame(&setup(k1, now, 1)));
        assert!(!l.signing());
        assert_eq!(l.counters().setup_signing.refused, 1);
        let texts = texts_of(&l.take_outbox());
        assert!(
            texts
                .iter()
                .any(|t| t == "SETUP_SIGNING refused (policy: signed) 255/190 #1"),
            "{texts:?}"
        );
        let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
        assert_eq!(l.ingest(0, peer, &enc.frame(&cmd))[0].auth, Auth::Unchecked);
        // Signed, a key set: the key holder rotates it; the new key is in force.
        let l = link(Some(k1), SetupPolicy::Signed);
        l.ingest(0, peer, &signed_frame(k1, 0, now + 1, &setup(k2, now, 1)));
        assert_eq!(l.signing_state().key, Some(SigningKey(k2)));
        assert_eq!(l.counters().setup_signing.installed, 1);
        // Refuse: not from anyone, not even the key holder, not even "off".
        let l = link(Some(k1), SetupPolicy::Refuse);
        l.ingest(0, peer, &signed_frame(k1, 0, now + 1, &setup(k2, now, 1)));
        l.ingest(
            0,
            peer,
            &signed_frame(k1, 0, now + 2, &setup([0; 32], 0, 1)),
        );
        assert_eq!(l.signing_state().key, Some(SigningKey(k1)));
        assert_eq!(l.counters().setup_signing.refused, 2);
        let l = link(None, SetupPolicy::Refuse);
        l.ingest(0, peer, &enc.frame(&setup(k1, now, 1)));
        assert!(!l.signing());
        // Open (the default): as before, an unsigned vehicle takes a key.
        let l = link(None, SetupPolicy::default());
        l.ingest(0, peer, &enc.frame(&setup(k1, now, 1)));
        assert_eq!(l.signing_state().key, Some(SigningKey(k1)));
    }

    #[test]
    fn setup_signing_far_ahead_of_the_clock_is_refused_even_unsigned_with_signing_off() {
        let key = [0x5Au8; 32];
        let now = signing::now_timestamp();
        let link = GcsLink::detached(LinkOptions::default()).unwrap();
        let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let mut enc = Encoder::new(255, 190);
        // The 48-bit ceiling, and just over a day ahead: refused, counted, said; signing stays
        // off and the local stamp is not raised.
        for ts in [
            signing::MAX_TIMESTAMP,
            now + signing::FUTURE_WINDOW + 100_000,
        ] {
            let msgs = link.ingest(0, peer, &enc.frame(&setup(key, ts, 1)));
            assert_eq!(msgs[0].auth, Auth::Unchecked);
            assert!(!link.signing());
            assert!(link.signing_state().timestamp < now + signing::FUTURE_WINDOW);
        }
        let c = link.counters().setup_signing;
        assert_eq!((c.installed, c.refused), (0, 2));
        let texts = texts_of(&link.take_outbox());
        assert!(
            texts
                .iter()
                .any(|t| t == "SETUP_SIGNING refused (stamp ahead) 255/190 #1"),
            "{texts:?}"
        );
        // A GCS sending "now" (MAVProxy, Mission Planner) still sets the key; an hour ahead too.
        link.ingest(0, peer, &enc.frame(&setup(key, now + 360_000_000, 1)));
        assert!(link.signing());
        assert!(link.signing_state().timestamp >= now + 360_000_000);
        // Signed with the key now, a far-ahead SETUP_SIGNING is refused all the same.
        let far = signed_frame(key, 0, now + 1, &setup([6; 32], signing::MAX_TIMESTAMP, 1));
        link.ingest(0, peer, &far);
        assert_eq!(link.counters().setup_signing.refused, 3);
        assert_eq!(link.signing_state().key, Some(SigningKey(key)));
        // Outgoing stamps are not at the ceiling.
        let hb_peer = PeerId {
            socket: 0,
            addr: peer,
        };
        link.take_outbox();
        link.send_to(hb_peer, &hb());
        let (_, bytes) = link.take_outbox().pop().unwrap();
        let n = bytes.len();
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&bytes[n - 12..n - 6]);
        assert!(u64::from_le_bytes(ts) < now + signing::FUTURE_WINDOW);
    }

    #[test]
    fn a_poisoned_stored_stamp_is_ignored_when_the_key_is_given_at_start() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("signing.bin");
        let key = SigningKey([0x21; 32]);
        let poisoned = SigningState {
            key: Some(key.clone()),
            timestamp: signing::MAX_TIMESTAMP,
        };
        let now = signing::now_timestamp();
        let opts = || LinkOptions {
            signing_key: Some(key.clone()),
            ..LinkOptions::default()
        };
        // Key given at start: the stamps start from the clock, and the file is repaired.
        let link = GcsLink::detached(opts()).unwrap();
        link.persist_signing(path.clone(), Some(&poisoned), signing::FarAhead::Ignore)
            .unwrap();
        let ts = link.signing_state().timestamp;
        assert!(ts < now + signing::FUTURE_WINDOW, "{ts}");
        assert!(SigningState::load(&path).unwrap().unwrap().timestamp < signing::MAX_TIMESTAMP);
        // A new GCS stream at the clock is accepted (it was "over a minute behind" before).
        let fresh = signed_frame(key.0, 0, signing::now_timestamp(), &hb());
        let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
        assert_eq!(link.ingest(0, peer, &fresh)[0].auth, Auth::Signed);
        // Key from the file: the file is the only authority, kept.
        let kept = GcsLink::detached(opts()).unwrap();
        kept.persist_signing(path, Some(&poisoned), signing::FarAhead::Keep)
            .unwrap();
        assert_eq!(kept.signing_state().timestamp, signing::MAX_TIMESTAMP);
    }

    #[tokio::test]
    async fn a_jump_ahead_is_written_at_once_not_at_the_next_period() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("signing.bin");
        let key = [0x77u8; 32];
        let link = GcsLink::detached(LinkOptions {
            signing_key: Some(SigningKey(key)),
            ..LinkOptions::default()
        })
        .unwrap();
        link.persist_signing(path.clone(), None, signing::FarAhead::Keep)
            .unwrap();
        let stored = || SigningState::load(&path).unwrap().unwrap().timestamp;
        let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
        // A small step (within half the margin) is left to the periodic writer.
        let now = signing::now_timestamp();
        let small = now + signing::EARLY_WRITE_RISE / 2;
        link.ingest(0, peer, &signed_frame(key, 0, small, &hb()));
        for _ in 0..50 {
            tokio::task::yield_now().await;
        }
        assert!(stored() < small);
        assert_eq!(link.counters().state_writes_early, 0);
        // A GCS an hour ahead pulls the local stamp up: the writer (woken, not the receive
        // path) stores it before the period is out. This test runs on one thread and the
        // period's first tick is 10 s away, so only the wake-up can have written it.
        let ahead = now + 3600 * 100_000;
        link.ingest(0, peer, &signed_frame(key, 0, ahead, &hb()));
        let mut yields = 0;
        while stored() < ahead {
            yields += 1;
            assert!(yields < 10_000, "the jump was never written");
            tokio::task::yield_now().await;
        }
        let c = link.counters();
        assert_eq!(c.state_writes_early, 1, "{c:?}");
        assert_eq!(c.state_write_errors, 0);
        // A restart after a SIGKILL now never stamps behind what was sent after the jump.
        assert!(signing::start_stamp(stored(), now, signing::FarAhead::Ignore) > ahead + 1000);
    }
}
