//! The GCS transport: MAVLink over UDP with a peer table per socket.
//!
//! Why it exists: the `mavlink` crate's `udpin` answers only the last peer heard and drops
//! sends until someone talks. A vehicle serves several GCSs at once (QGroundControl on 14550,
//! MAVSDK on 14540, a MAVProxy somewhere else), so every socket here keeps its own table of
//! peers and telemetry goes to all of them. Like PX4 SITL, the default links *send first*: from
//! a fixed local port to 127.0.0.1:14550 (GCS) and 127.0.0.1:14540 (API), so a GCS that only
//! listens sees the vehicle at once. A `udpin` endpoint listens on an address and serves
//! whoever talks to it. The crate does the framing (through `qp_sitl::wire::parse_datagram`,
//! which walks datagrams itself to count every garbage byte and never panics).
//!
//! Peers that stop talking are forgotten after [`PEER_TIMEOUT`] (the fixed remotes of `udpout`
//! endpoints never are).

use mavlink::MavHeader;
use qp_sitl::wire::{self, Counters, Encoder, MavMessage};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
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

/// Counters of the GCS link (framing ones from `wire`, plus sends).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    pub rx: Counters,
    pub sent: u64,
    /// Sends the kernel refused (buffer full, nobody listening).
    pub send_errors: u64,
    pub peers_seen: u64,
}

struct Inner {
    sockets: Vec<Socket>,
    enc: Mutex<Encoder>,
    counters: Mutex<LinkCounters>,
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
        let link = GcsLink {
            inner: Arc::new(Inner {
                sockets,
                enc: Mutex::new(Encoder::new(SYSTEM_ID, COMPONENT_ID)),
                counters: Mutex::new(LinkCounters::default()),
            }),
        };
        let (tx, rx) = mpsc::channel(1024);
        for i in 0..link.inner.sockets.len() {
            let l = link.clone();
            let tx = tx.clone();
            tokio::spawn(async move { l.read_loop(i, tx).await });
        }
        Ok((link, rx))
    }

    /// The local address of socket `i`.
    pub fn local_addr(&self, i: usize) -> Option<SocketAddr> {
        self.inner.sockets.get(i)?.sock.local_addr().ok()
    }

    pub fn counters(&self) -> LinkCounters {
        *self.inner.counters.lock().expect("counters lock")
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

    fn encode(&self, msg: &MavMessage) -> Vec<u8> {
        self.inner.enc.lock().expect("encoder lock").frame(msg)
    }

    fn send_bytes(&self, peer: PeerId, bytes: &[u8]) {
        let Some(s) = self.inner.sockets.get(peer.socket) else {
            return;
        };
        let ok = s.tx.send_to(bytes, peer.addr).is_ok();
        let mut c = self.inner.counters.lock().expect("counters lock");
        if ok {
            c.sent += 1;
        } else {
            c.send_errors += 1;
        }
    }

    /// Send to one peer.
    pub fn send_to(&self, peer: PeerId, msg: &MavMessage) {
        let bytes = self.encode(msg);
        self.send_bytes(peer, &bytes);
    }

    /// Send to every peer of every socket.
    pub fn broadcast(&self, msg: &MavMessage) {
        let bytes = self.encode(msg);
        for p in self.peers() {
            self.send_bytes(p, &bytes);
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
            let mut frames = Vec::new();
            {
                let mut c = self.inner.counters.lock().expect("counters lock");
                wire::parse_datagram(&buf[..n], &mut c.rx, |h, m| frames.push((h, m)));
            }
            if frames.is_empty() {
                continue;
            }
            let new = {
                let mut peers = self.inner.sockets[i].peers.lock().expect("peers lock");
                let e = peers.entry(src).or_insert(PeerInfo {
                    last_heard: None,
                    fixed: false,
                });
                let new = e.last_heard.is_none();
                e.last_heard = Some(Instant::now());
                new
            };
            if new {
                tracing::info!(target: "gcs", "GCS peer {src} on socket {i}");
                self.inner
                    .counters
                    .lock()
                    .expect("counters lock")
                    .peers_seen += 1;
            }
            for (header, msg) in frames {
                let from = PeerId {
                    socket: i,
                    addr: src,
                };
                if tx.send(Inbound { from, header, msg }).await.is_err() {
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
}
