//! What the GCS link binds: a `udpout` endpoint (send first, from a fixed port to a fixed
//! remote, as PX4 SITL does) or a `udpin` one (listen, serve whoever talks).

use std::net::SocketAddr;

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
