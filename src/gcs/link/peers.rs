//! The peer table of each socket of the GCS link: who talks to it, and the fixed remotes of
//! `udpout` endpoints. Telemetry goes to every peer; one not heard from for [`PEER_TIMEOUT`] is
//! forgotten (fixed remotes never are).

use super::{GcsLink, PEER_TIMEOUT};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::net::UdpSocket;

/// A peer: which socket it talks to and from where.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PeerId {
    pub socket: usize,
    pub addr: SocketAddr,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct PeerInfo {
    pub(super) last_heard: Option<Instant>,
    /// Fixed remote of a udpout endpoint: never expires.
    pub(super) fixed: bool,
}

/// One bound socket: the async one its reader task waits on, a plain clone for sends, and its
/// peers.
pub(super) struct Socket {
    pub(super) sock: Arc<UdpSocket>,
    pub(super) tx: std::net::UdpSocket,
    pub(super) peers: Mutex<HashMap<SocketAddr, PeerInfo>>,
}

impl GcsLink {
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

    pub(super) fn note_peer(&self, socket: usize, src: SocketAddr) {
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
}
