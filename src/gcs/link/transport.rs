//! The sockets of the GCS link: binding the endpoints, one reader task per socket, sends
//! (through a plain non-blocking clone, never blocking) and the tlog of both directions.

use super::endpoint::Endpoint;
use super::peers::{PeerId, PeerInfo, Socket};
use super::{unix_us, GcsLink, Inbound, LinkOptions, OUTBOX_LEN};
use qp_wire::codec::MavMessage;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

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

    /// Record the frames of `bytes` whose message `keep` takes in the tlog, if there is one.
    pub(super) fn record_where(&self, bytes: &[u8], keep: impl Fn(&MavMessage) -> bool) {
        if let Some(t) = &self.inner.tlog {
            let r = t
                .lock()
                .expect("tlog lock")
                .record_datagram_where(unix_us(), bytes, keep);
            if r.is_err() {
                self.inner
                    .counters
                    .lock()
                    .expect("counters lock")
                    .tlog_errors += 1;
            }
        }
    }

    pub(super) fn send_bytes(&self, peer: PeerId, bytes: &[u8]) {
        let Some(s) = self.inner.sockets.get(peer.socket) else {
            if let Some(o) = &self.inner.outbox {
                let mut o = o.lock().expect("outbox lock");
                if o.len() >= OUTBOX_LEN {
                    o.pop_front();
                }
                o.push_back((peer, bytes.to_vec()));
                self.record_where(bytes, |_| true);
                self.inner.counters.lock().expect("counters lock").sent += 1;
            }
            return;
        };
        let ok = s.tx.send_to(bytes, peer.addr).is_ok();
        if ok {
            self.record_where(bytes, |_| true);
        }
        let mut c = self.inner.counters.lock().expect("counters lock");
        if ok {
            c.sent += 1;
        } else {
            c.send_errors += 1;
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
