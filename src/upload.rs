//! `quadpilot upload` and `quadpilot export` (DESIGN §4, §5): mission files to a vehicle over
//! the mavlink.io mission protocol, and mission files to the formats a GCS user has.
//!
//! The uploader is the GCS side of the protocol ([`crate::gcs::mission_service`] is the vehicle
//! side): `MISSION_COUNT`, then each item the vehicle requests as `MISSION_ITEM_INT` (also when
//! asked with a legacy `MISSION_REQUEST`, as the spec now advises: float coordinates would cost
//! half a metre), until its `MISSION_ACK`. It speaks as system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER, as QGC
//! does). Whatever it last sent is resent after the spec's default timeout (1500 ms) when the
//! vehicle says nothing, at most 5 times; a vehicle that still says nothing, or answers with an
//! error `MISSION_ACK`, ends the upload with an error that names the result and the vehicle's
//! `STATUSTEXT` reason, and exit code 1 (2 for a bad file).

// The legacy MISSION_REQUEST is understood.
#![allow(deprecated)]

use crate::cli::{CliError, CliResult};
use crate::gcs::mission_service::{MissionItem, DEFAULT_TIMEOUT, MAX_RETRIES};
use crate::plan_formats::{self, ExportOptions, FileKind};
use clap::Args;
use mavlink::dialects::common::{MavMessage, MavMissionResult, MavMissionType, MISSION_COUNT_DATA};
use mavlink::MavHeader;
use qp_sitl::wire::{parse_datagram, Counters, Encoder};
use std::collections::BTreeMap;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Our identity as a GCS.
pub const GCS_SYSTEM: u8 = 255;
pub const GCS_COMPONENT: u8 = 190;

/// `quadpilot upload FILE --to udp:HOST:PORT`.
#[derive(Args, Debug, Clone)]
pub struct UploadArgs {
    /// A mission JSON (its start/waypoints/goal become takeoff + waypoints), a QGroundControl
    /// `.plan`, or a `QGC WPL 110` file (told apart by content).
    pub file: PathBuf,
    /// The vehicle's GCS link: udp:HOST:PORT (`serve` listens on 18570 by default).
    #[arg(long, default_value = "udp:127.0.0.1:18570")]
    pub to: String,
    /// For a mission JSON: end with NAV_LAND at the surface below the goal.
    #[arg(long)]
    pub land: bool,
    /// Seconds to wait for the vehicle before resending (the spec's default: 1.5).
    #[arg(long, default_value_t = DEFAULT_TIMEOUT.as_secs_f64())]
    pub timeout: f64,
    /// Resends before giving up (the spec's maximum: 5).
    #[arg(long, default_value_t = MAX_RETRIES)]
    pub retries: u32,
    /// Target system id of the vehicle.
    #[arg(long, default_value_t = 1)]
    pub target_system: u8,
    /// Target component id of the vehicle.
    #[arg(long, default_value_t = 1)]
    pub target_component: u8,
}

/// `quadpilot export MISSION.json --plan OUT.plan --wpl OUT.waypoints`.
#[derive(Args, Debug, Clone)]
pub struct ExportArgs {
    /// The mission file (JSON).
    pub mission: PathBuf,
    /// Write a QGroundControl .plan here.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Write a QGC WPL 110 file here.
    #[arg(long)]
    pub wpl: Option<PathBuf>,
    /// End with NAV_LAND at the surface below the goal.
    #[arg(long)]
    pub land: bool,
}

/// How an upload is done.
#[derive(Debug, Clone, Copy)]
pub struct UploadConfig {
    pub timeout: Duration,
    pub retries: u32,
    pub target_system: u8,
    pub target_component: u8,
}

impl Default for UploadConfig {
    fn default() -> Self {
        UploadConfig {
            timeout: DEFAULT_TIMEOUT,
            retries: MAX_RETRIES,
            target_system: 1,
            target_component: 1,
        }
    }
}

/// A completed upload.
#[derive(Debug, Clone, PartialEq)]
pub struct UploadOutcome {
    pub items: usize,
    /// The vehicle's plan id (`MISSION_ACK.opaque_id`; 0 if it has none).
    pub opaque_id: u32,
    /// Messages we resent after a timeout.
    pub resends: u32,
    pub elapsed: Duration,
}

/// Why an upload failed.
#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    #[error("the vehicle rejected the mission: {result:?}{}", reason.as_ref().map(|r| format!(" — {r}")).unwrap_or_default())]
    Rejected {
        result: MavMissionResult,
        reason: Option<String>,
    },
    #[error("no answer from the vehicle at {to} while waiting for {waiting_for} ({tries} tries, {timeout:?} apart)")]
    Timeout {
        to: SocketAddr,
        waiting_for: String,
        tries: u32,
        timeout: Duration,
    },
    #[error("the vehicle asked for item {seq} of a mission of {count}")]
    BadRequest { seq: u16, count: usize },
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// Parse `udp:HOST:PORT`, `udpout:HOST:PORT` or `HOST:PORT`.
pub fn parse_address(to: &str) -> Result<SocketAddr, String> {
    let rest = to
        .strip_prefix("udpout:")
        .or_else(|| to.strip_prefix("udp:"))
        .unwrap_or(to);
    if to.starts_with("tcp:") || to.starts_with("serial:") || to.starts_with("udpin:") {
        return Err(format!(
            "\"{to}\": only udp:HOST:PORT is supported (we send to the vehicle)"
        ));
    }
    rest.to_socket_addrs()
        .map_err(|e| format!("\"{to}\": expected udp:HOST:PORT ({e})"))?
        .next()
        .ok_or_else(|| format!("\"{to}\": no address"))
}

/// What the uploader waits for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Waiting {
    FirstRequest,
    Next { last_sent: u16 },
}

/// Upload `items` (seq 0..) to the vehicle at `to` over UDP and wait for its ACK.
pub fn upload_items(
    to: SocketAddr,
    items: &[MissionItem],
    cfg: &UploadConfig,
) -> Result<UploadOutcome, UploadError> {
    let bind: SocketAddr = if to.is_ipv4() {
        "0.0.0.0:0".parse().expect("literal")
    } else {
        "[::]:0".parse().expect("literal")
    };
    let socket = UdpSocket::bind(bind)?;
    socket.set_read_timeout(Some(Duration::from_millis(20)))?;
    let started = Instant::now();
    let mut enc = Encoder::new(GCS_SYSTEM, GCS_COMPONENT);
    let mut counters = Counters::default();
    let mut texts = Texts::default();
    let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: items.len() as u16,
        target_system: cfg.target_system,
        target_component: cfg.target_component,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    let send = |msg: &MavMessage, enc: &mut Encoder| -> std::io::Result<()> {
        match socket.send_to(&enc.frame(msg), to) {
            // Nothing listening yet (ICMP port unreachable): the retry timer covers it.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            r => r.map(|_| ()),
        }
    };
    send(&count, &mut enc)?;
    let mut last_msg = count;
    let mut waiting = Waiting::FirstRequest;
    let mut deadline = Instant::now() + cfg.timeout;
    let mut tries = 1u32;
    let mut resends = 0u32;
    let mut buf = [0u8; 2048];
    loop {
        let mut frames: Vec<(MavHeader, MavMessage)> = Vec::new();
        match socket.recv_from(&mut buf) {
            Ok((n, from)) if from == to || from.port() == to.port() => {
                parse_datagram(&buf[..n], &mut counters, |h, m| frames.push((h, m)));
            }
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::ConnectionRefused
                        | std::io::ErrorKind::ConnectionReset
                ) => {}
            Err(e) => return Err(e.into()),
        }
        for (h, msg) in frames {
            if h.system_id != cfg.target_system as u32 {
                continue;
            }
            let for_us =
                |ts: u8, tc: u8| (ts == GCS_SYSTEM || ts == 0) && (tc == GCS_COMPONENT || tc == 0);
            let (seq, legacy) = match &msg {
                MavMessage::STATUSTEXT(s) => {
                    texts.push(s.id, s.chunk_seq, s.text.to_str().unwrap_or(""));
                    continue;
                }
                MavMessage::MISSION_REQUEST_INT(r)
                    if for_us(r.target_system, r.target_component)
                        && r.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                {
                    (r.seq, false)
                }
                MavMessage::MISSION_REQUEST(r)
                    if for_us(r.target_system, r.target_component)
                        && r.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                {
                    (r.seq, true)
                }
                MavMessage::MISSION_ACK(a)
                    if for_us(a.target_system, a.target_component)
                        && a.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                {
                    if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                        let complete = match waiting {
                            Waiting::Next { last_sent } => last_sent as usize + 1 >= items.len(),
                            Waiting::FirstRequest => items.is_empty(),
                        };
                        if !complete {
                            // An ACK for something else (e.g. a previous upload): not ours.
                            continue;
                        }
                        return Ok(UploadOutcome {
                            items: items.len(),
                            opaque_id: a.opaque_id,
                            resends,
                            elapsed: started.elapsed(),
                        });
                    }
                    // Let a STATUSTEXT sent right after the ACK arrive.
                    let reason = texts.take().or_else(|| {
                        linger_for_text(&socket, to, &mut counters, Duration::from_millis(200))
                    });
                    return Err(UploadError::Rejected {
                        result: a.mavtype,
                        reason,
                    });
                }
                _ => continue,
            };
            let Some(item) = items.get(seq as usize) else {
                return Err(UploadError::BadRequest {
                    seq,
                    count: items.len(),
                });
            };
            let mut item = *item;
            item.seq = seq;
            if legacy {
                tracing::debug!("answering MISSION_REQUEST {seq} with MISSION_ITEM_INT");
            }
            // Always MISSION_ITEM_INT, also for a legacy MISSION_REQUEST (the mavlink.io page:
            // "If MISSION_REQUEST is received the system should instead respond with
            // MISSION_ITEM_INT"): MISSION_ITEM's float latitude would cost ~0.5 m.
            let reply = MavMessage::MISSION_ITEM_INT(
                item.to_item_int(cfg.target_system, cfg.target_component),
            );
            send(&reply, &mut enc)?;
            last_msg = reply;
            waiting = Waiting::Next { last_sent: seq };
            deadline = Instant::now() + cfg.timeout;
            tries = 1;
        }
        if Instant::now() >= deadline {
            if tries > cfg.retries {
                let waiting_for = match waiting {
                    Waiting::FirstRequest => "the first item request".to_string(),
                    Waiting::Next { last_sent } if last_sent as usize + 1 >= items.len() => {
                        "the MISSION_ACK".to_string()
                    }
                    Waiting::Next { last_sent } => {
                        format!("the request for item {}", last_sent + 1)
                    }
                };
                return Err(UploadError::Timeout {
                    to,
                    waiting_for,
                    tries,
                    timeout: cfg.timeout,
                });
            }
            tracing::info!("no answer from {to}; resending ({tries}/{})", cfg.retries);
            send(&last_msg, &mut enc)?;
            tries += 1;
            resends += 1;
            deadline = Instant::now() + cfg.timeout;
        }
    }
}

/// Wait briefly for a STATUSTEXT from the vehicle (the reason after a rejection).
fn linger_for_text(
    socket: &UdpSocket,
    to: SocketAddr,
    counters: &mut Counters,
    wait: Duration,
) -> Option<String> {
    let end = Instant::now() + wait;
    let mut texts = Texts::default();
    let mut buf = [0u8; 2048];
    while Instant::now() < end {
        if let Ok((n, from)) = socket.recv_from(&mut buf) {
            if from.port() != to.port() {
                continue;
            }
            parse_datagram(&buf[..n], counters, |_, m| {
                if let MavMessage::STATUSTEXT(s) = m {
                    texts.push(s.id, s.chunk_seq, s.text.to_str().unwrap_or(""));
                }
            });
            if let Some(t) = texts.complete() {
                return Some(t);
            }
        }
    }
    texts.take()
}

/// STATUSTEXT reassembly (MAVLink 2 chunks share an id; id 0 is a whole text).
#[derive(Default)]
struct Texts {
    chunks: BTreeMap<(u16, u8), String>,
    last: Option<u16>,
    done: Option<String>,
}

impl Texts {
    fn push(&mut self, id: u16, chunk: u8, text: &str) {
        let text = text.trim_end_matches('\0');
        if id == 0 {
            self.done = Some(text.to_string());
            return;
        }
        self.chunks.insert((id, chunk), text.to_string());
        self.last = Some(id);
        if text.len() < 50 {
            self.done = Some(self.joined(id));
        }
    }

    fn joined(&self, id: u16) -> String {
        self.chunks
            .range((id, 0)..=(id, u8::MAX))
            .map(|(_, t)| t.as_str())
            .collect()
    }

    fn complete(&mut self) -> Option<String> {
        self.done.take()
    }

    fn take(&mut self) -> Option<String> {
        self.done
            .take()
            .or_else(|| self.last.map(|id| self.joined(id)))
    }
}

/// `quadpilot upload`.
pub fn upload(a: &UploadArgs) -> CliResult {
    let to = parse_address(&a.to).map_err(|e| CliError::BadInput(anyhow::anyhow!(e)))?;
    if !(a.timeout.is_finite() && a.timeout > 0.0) {
        return Err(CliError::BadInput(anyhow::anyhow!(
            "--timeout must be a positive number of seconds"
        )));
    }
    let opts = ExportOptions { land: a.land };
    let (kind, plan) =
        plan_formats::load_items(&a.file, &opts).map_err(|e| CliError::BadInput(e.into()))?;
    // The vehicle would refuse these anyway; say so before sending anything.
    for it in &plan.items {
        crate::gcs::mission_service::check_item(it).map_err(|e| {
            CliError::BadInput(anyhow::anyhow!("{}: {}", a.file.display(), e.reason))
        })?;
    }
    let cfg = UploadConfig {
        timeout: Duration::from_secs_f64(a.timeout),
        retries: a.retries,
        target_system: a.target_system,
        target_component: a.target_component,
    };
    let kind = match kind {
        FileKind::Mission => "mission file",
        FileKind::Plan => "QGroundControl plan",
        FileKind::Wpl => "WPL file",
    };
    let out = upload_items(to, &plan.items, &cfg).map_err(|e| {
        CliError::Failed(anyhow::anyhow!(
            "uploading {} to {}: {e}",
            a.file.display(),
            a.to
        ))
    })?;
    println!(
        "uploaded {} items from {} ({kind}) to {} in {:.2} s; plan id {:#010x}; {} resend{}",
        out.items,
        a.file.display(),
        a.to,
        out.elapsed.as_secs_f64(),
        out.opaque_id,
        out.resends,
        if out.resends == 1 { "" } else { "s" }
    );
    Ok(ExitCode::SUCCESS)
}

/// `quadpilot export`.
pub fn export(a: &ExportArgs) -> CliResult {
    if a.plan.is_none() && a.wpl.is_none() {
        return Err(CliError::BadInput(anyhow::anyhow!(
            "nothing to write: give --plan OUT.plan and/or --wpl OUT.waypoints"
        )));
    }
    let m = crate::mission::load(&a.mission)?;
    let opts = ExportOptions { land: a.land };
    let write = |path: &PathBuf, text: String| -> Result<(), CliError> {
        std::fs::write(path, text).map_err(|e| {
            CliError::Failed(anyhow::anyhow!("cannot write {}: {e}", path.display()))
        })?;
        println!("wrote {}", path.display());
        Ok(())
    };
    if let Some(p) = &a.plan {
        write(p, plan_formats::to_plan(&m, &opts))?;
    }
    if let Some(p) = &a.wpl {
        write(p, plan_formats::to_wpl(&m, &opts))?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses() {
        assert_eq!(
            parse_address("udp:127.0.0.1:18570").unwrap(),
            "127.0.0.1:18570".parse().unwrap()
        );
        assert_eq!(parse_address("udpout:127.0.0.1:1").unwrap().port(), 1);
        assert_eq!(parse_address("127.0.0.1:9").unwrap().port(), 9);
        assert!(parse_address("tcp:127.0.0.1:5760").is_err());
        assert!(parse_address("udp:nowhere").is_err());
    }

    #[test]
    fn statustext_chunks_reassemble() {
        let mut t = Texts::default();
        t.push(3, 0, &"a".repeat(50));
        assert!(t.complete().is_none());
        t.push(3, 1, "bc");
        assert_eq!(t.complete().unwrap(), format!("{}bc", "a".repeat(50)));
        t.push(0, 0, "whole");
        assert_eq!(t.take().unwrap(), "whole");
    }
}
