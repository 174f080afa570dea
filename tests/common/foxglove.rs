//! A Foxglove WebSocket client of our own, for the tests (`tests/view.rs`) and the view's CPU
//! bench (`benches/view_cpu.rs`, which includes this file by path): [`FoxgloveClient`], its
//! frames, and [`ws_url`], the address a view's start line announces.

use serde_json::Value;
use std::collections::BTreeMap;
use std::time::Duration;

/// The `ws://HOST:PORT` address in a view's start line (`Foxglove view on ws://… (Open
/// connection → Foxglove WebSocket)`, what `fly --view` and `serve --view` print).
pub fn ws_url(line: &str) -> String {
    line.split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap_or_else(|| panic!("no ws:// address in {line:?}"))
        .to_string()
}

/// A minimal Foxglove WebSocket client over a plain TCP stream (RFC 6455, subprotocol
/// `foxglove.sdk.v1`): enough to read serverInfo and the advertised channels, subscribe, and
/// read binary message frames — or, as a hostile client, to subscribe and never read again.
pub struct FoxgloveClient {
    tcp: std::net::TcpStream,
    buf: Vec<u8>,
    /// topic → (channel id, schema name)
    pub channels: BTreeMap<String, (u64, String)>,
    /// The serverInfo message.
    pub server: Option<Value>,
}

/// A frame from the server: text (JSON) or binary.
pub enum Frame {
    Text(String),
    Binary(Vec<u8>),
    Closed,
}

impl FoxgloveClient {
    /// Connect to `ws://HOST:PORT` and read until serverInfo and an advertise of every topic of
    /// `want` (each within `timeout`).
    pub fn connect(url: &str, want: &[&str], timeout: Duration) -> FoxgloveClient {
        FoxgloveClient::connect_with(url, want, timeout, None)
    }

    /// [`FoxgloveClient::connect`] with the socket's receive buffer set to `rcvbuf` bytes (a
    /// small one fills in moments when the client stops reading).
    pub fn connect_with(
        url: &str,
        want: &[&str],
        timeout: Duration,
        rcvbuf: Option<usize>,
    ) -> FoxgloveClient {
        use std::io::Write;
        let addr = url.trim_start_matches("ws://").trim_end_matches('/');
        let sock =
            socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
        if let Some(n) = rcvbuf {
            sock.set_recv_buffer_size(n).unwrap();
        }
        let sa: std::net::SocketAddr = addr.parse().unwrap();
        sock.connect(&sa.into()).unwrap();
        let mut tcp: std::net::TcpStream = sock.into();
        tcp.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        write!(
            tcp,
            "GET / HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        )
        .unwrap();
        let mut c = FoxgloveClient {
            tcp,
            buf: Vec::new(),
            channels: BTreeMap::new(),
            server: None,
        };
        let t0 = std::time::Instant::now();
        let end = loop {
            if let Some(i) = c.buf.windows(4).position(|w| w == b"\r\n\r\n") {
                break i + 4;
            }
            assert!(t0.elapsed() < timeout, "no handshake answer");
            c.fill();
        };
        let head = String::from_utf8_lossy(&c.buf[..end]).to_string();
        assert!(head.starts_with("HTTP/1.1 101"), "{head}");
        assert!(head.contains("foxglove.sdk.v1"), "{head}");
        c.buf.drain(..end);
        while c.server.is_none() || !want.iter().all(|t| c.channels.contains_key(*t)) {
            assert!(
                t0.elapsed() < timeout,
                "serverInfo {:?}, advertised {:?}",
                c.server.is_some(),
                c.channels.keys()
            );
            if let Some(Frame::Text(t)) = c.frame() {
                c.on_text(&t);
            }
        }
        c
    }

    /// Read what the socket has (up to the read timeout).
    fn fill(&mut self) -> bool {
        use std::io::Read;
        let mut chunk = [0u8; 65536];
        match self.tcp.read(&mut chunk) {
            Ok(0) => false,
            Ok(n) => {
                self.buf.extend_from_slice(&chunk[..n]);
                true
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                true
            }
            Err(_) => false,
        }
    }

    /// The next whole frame, `None` if none came within the read timeout.
    pub fn frame(&mut self) -> Option<Frame> {
        loop {
            if let Some((op, payload, used)) = parse_frame(&self.buf) {
                self.buf.drain(..used);
                return Some(match op {
                    1 => Frame::Text(String::from_utf8(payload).unwrap()),
                    2 => Frame::Binary(payload),
                    8 => Frame::Closed,
                    _ => continue, // ping, pong
                });
            }
            let before = self.buf.len();
            if !self.fill() {
                return Some(Frame::Closed);
            }
            if self.buf.len() == before {
                return None;
            }
        }
    }

    fn on_text(&mut self, t: &str) {
        let v: Value = serde_json::from_str(t).unwrap();
        match v["op"].as_str() {
            Some("serverInfo") => self.server = Some(v),
            Some("advertise") => {
                for ch in v["channels"].as_array().unwrap() {
                    self.channels.insert(
                        ch["topic"].as_str().unwrap().to_string(),
                        (
                            ch["id"].as_u64().unwrap(),
                            ch["schemaName"].as_str().unwrap().to_string(),
                        ),
                    );
                }
            }
            _ => {}
        }
    }

    /// Subscribe to `topics`, subscription ids 1, 2, … in order.
    pub fn subscribe(&mut self, topics: &[&str]) {
        let msg = self.subscribe_op(topics);
        self.send_text(&msg).unwrap();
    }

    fn subscribe_op(&self, topics: &[&str]) -> String {
        let subs: Vec<Value> = topics
            .iter()
            .enumerate()
            .map(|(i, t)| serde_json::json!({"id": i + 1, "channelId": self.channels[*t].0}))
            .collect();
        serde_json::json!({"op": "subscribe", "subscriptions": subs}).to_string()
    }

    /// Unsubscribe from `topics` (subscribed by [`FoxgloveClient::subscribe`]) and subscribe
    /// to them again: the server replays each latched topic's scene to a client as it
    /// subscribes, so a client that does this and never reads piles up data the server must
    /// queue for it (a hostile client's way to fill its queue, whatever the flight streams).
    /// An error: the server is gone.
    pub fn resubscribe(&mut self, topics: &[&str]) -> std::io::Result<()> {
        let ids: Vec<usize> = (1..=topics.len()).collect();
        let msg = serde_json::json!({"op": "unsubscribe", "subscriptionIds": ids}).to_string();
        self.send_text(&msg)?;
        let msg = self.subscribe_op(topics);
        self.send_text(&msg)
    }

    /// This end's address (what the server's log calls the client).
    pub fn local_addr(&self) -> std::net::SocketAddr {
        self.tcp.local_addr().unwrap()
    }

    /// One masked text frame.
    fn send_text(&mut self, text: &str) -> std::io::Result<()> {
        use std::io::Write;
        let p = text.as_bytes();
        let mut f = vec![0x81u8];
        if p.len() < 126 {
            f.push(0x80 | p.len() as u8);
        } else {
            f.push(0x80 | 126);
            f.extend_from_slice(&(p.len() as u16).to_be_bytes());
        }
        let mask = [0x12u8, 0x34, 0x56, 0x78];
        f.extend_from_slice(&mask);
        f.extend(p.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
        self.tcp.write_all(&f)
    }
}

/// A whole unmasked server frame at the start of `b`: opcode, payload, bytes used.
pub fn parse_frame(b: &[u8]) -> Option<(u8, Vec<u8>, usize)> {
    if b.len() < 2 {
        return None;
    }
    let op = b[0] & 0x0f;
    let (len, head) = match b[1] & 0x7f {
        126 if b.len() >= 4 => (u16::from_be_bytes([b[2], b[3]]) as usize, 4),
        127 if b.len() >= 10 => (
            u64::from_be_bytes(b[2..10].try_into().unwrap()) as usize,
            10,
        ),
        126 | 127 => return None,
        n => (n as usize, 2),
    };
    (b.len() >= head + len).then(|| (op, b[head..head + len].to_vec(), head + len))
}

/// A binary message frame (opcode 1): subscription id, log time, payload.
pub fn message(frame: &[u8]) -> Option<(u32, u64, &[u8])> {
    if frame.len() < 13 || frame[0] != 1 {
        return None;
    }
    let sub = u32::from_le_bytes(frame[1..5].try_into().unwrap());
    let ns = u64::from_le_bytes(frame[5..13].try_into().unwrap());
    Some((sub, ns, &frame[13..]))
}
