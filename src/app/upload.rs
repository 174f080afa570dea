//! `quadpilot upload` and `quadpilot export` (DESIGN §4, §5): mission files to a vehicle over
//! the mavlink.io mission protocol, and mission files to the formats a GCS user has.
//!
//! The protocol is [`MissionClient`](crate::gcs::mission_client), a pure state machine; this
//! file drives it over a UDP socket (what to send, when to poll) and turns its verdict into
//! the command's output: a vehicle that says nothing, or answers with an error `MISSION_ACK`,
//! ends the upload with an error that names the result and the vehicle's `STATUSTEXT` reason,
//! and exit code 1 (2 for a bad file).

use super::{parse_udp_addr, CliError, CliResult};
use crate::gcs::mission_client::{Failure, MissionClient, Next};
use crate::gcs::mission_service::{MissionItem, DEFAULT_TIMEOUT, MAX_RETRIES};
use crate::plan_formats::{self, ExportOptions, FileKind};
use clap::Args;
use mavlink::dialects::common::{MavMessage, MavMissionResult};
use mavlink::MavHeader;
use qp_wire::framing::{parse_datagram, Encoder};
use qp_wire::Counters;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

pub use crate::gcs::mission_client::{UploadConfig, UploadOutcome, GCS_COMPONENT, GCS_SYSTEM};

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
    /// For a `.plan`: the terrain's AMSL height, m (flat terrain, as under a mission's map: its
    /// origin's altitude). Items in QGroundControl's "calculated above terrain" mode that QGC
    /// saved without terrain data get terrain + their altitude, as QGC would have sent them;
    /// without this they have no altitude and are refused.
    #[arg(long, value_name = "METRES")]
    pub terrain_amsl: Option<f64>,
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

impl UploadError {
    fn from_failure(f: Failure, to: SocketAddr) -> Self {
        match f {
            Failure::Rejected { result, reason } => UploadError::Rejected { result, reason },
            Failure::Timeout {
                waiting_for,
                tries,
                timeout,
            } => UploadError::Timeout {
                to,
                waiting_for,
                tries,
                timeout,
            },
            Failure::BadRequest { seq, count } => UploadError::BadRequest { seq, count },
        }
    }
}

/// A UDP socket to the vehicle at `to`, speaking as the GCS.
struct Link {
    socket: UdpSocket,
    to: SocketAddr,
    enc: Encoder,
    counters: Counters,
}

impl Link {
    fn open(to: SocketAddr) -> std::io::Result<Link> {
        let bind: SocketAddr = if to.is_ipv4() {
            "0.0.0.0:0".parse().expect("literal")
        } else {
            "[::]:0".parse().expect("literal")
        };
        let socket = UdpSocket::bind(bind)?;
        socket.set_read_timeout(Some(Duration::from_millis(20)))?;
        Ok(Link {
            socket,
            to,
            enc: Encoder::new(GCS_SYSTEM, GCS_COMPONENT),
            counters: Counters::default(),
        })
    }

    fn send(&mut self, msg: &MavMessage) -> std::io::Result<()> {
        match self.socket.send_to(&self.enc.frame(msg), self.to) {
            // Nothing listening yet (ICMP port unreachable): the retry timer covers it.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            r => r.map(|_| ()),
        }
    }

    /// The frames of the next datagram from the vehicle's port (none after 20 ms of silence).
    fn recv(&mut self) -> std::io::Result<Vec<(MavHeader, MavMessage)>> {
        let mut buf = [0u8; 2048];
        let mut frames = Vec::new();
        match self.socket.recv_from(&mut buf) {
            Ok((n, from)) if from == self.to || from.port() == self.to.port() => {
                parse_datagram(&buf[..n], &mut self.counters, |h, m| frames.push((h, m)));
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
            Err(e) => return Err(e),
        }
        Ok(frames)
    }
}

/// Upload `items` (seq 0..) to the vehicle at `to` over UDP and wait for its ACK.
pub fn upload_items(
    to: SocketAddr,
    items: &[MissionItem],
    cfg: &UploadConfig,
) -> Result<UploadOutcome, UploadError> {
    let mut link = Link::open(to)?;
    let (mut client, count) = MissionClient::start(items, *cfg, Instant::now());
    link.send(&count)?;
    loop {
        for (h, msg) in link.recv()? {
            if let Some(end) = act(&mut link, client.handle(Instant::now(), &h, &msg))? {
                return end;
            }
        }
        let tries = client.tries();
        let next = client.poll(Instant::now());
        if matches!(next, Next::Send(_)) {
            tracing::info!("no answer from {to}; resending ({tries}/{})", cfg.retries);
        }
        if let Some(end) = act(&mut link, next)? {
            return end;
        }
    }
}

/// Do what the client says; `Some` when the upload is over.
fn act(
    link: &mut Link,
    next: Next,
) -> Result<Option<Result<UploadOutcome, UploadError>>, UploadError> {
    Ok(match next {
        Next::Send(m) => {
            link.send(&m)?;
            None
        }
        Next::Wait => None,
        Next::Done(outcome) => Some(Ok(outcome)),
        Next::Failed(f) => Some(Err(UploadError::from_failure(f, link.to))),
    })
}

/// `quadpilot upload`.
pub fn upload(a: &UploadArgs) -> CliResult {
    let to = parse_udp_addr(&a.to)?;
    if !(a.timeout.is_finite() && a.timeout > 0.0) {
        return Err(CliError::bad(
            "--timeout must be a positive number of seconds",
        ));
    }
    let opts = ExportOptions { land: a.land };
    let (kind, mut plan) =
        plan_formats::load_items(&a.file, &opts).map_err(|e| CliError::BadInput(e.into()))?;
    if let Some(t) = a.terrain_amsl {
        if !t.is_finite() {
            return Err(CliError::bad("--terrain-amsl must be a number of metres"));
        }
        plan.resolve_terrain(t);
    }
    // The vehicle would refuse these anyway; say so before sending anything.
    for it in &plan.items {
        crate::gcs::mission_service::check_item(it)
            .map_err(|e| CliError::bad(format!("{}: {}", a.file.display(), e.reason)))?;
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
        CliError::failed(format!("uploading {} to {}: {e}", a.file.display(), a.to))
    })?;
    outln!(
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
        return Err(CliError::bad(
            "nothing to write: give --plan OUT.plan and/or --wpl OUT.waypoints",
        ));
    }
    let m = crate::mission::load(&a.mission)?;
    super::refuse_swarm(&m)?;
    let opts = ExportOptions { land: a.land };
    let write = |path: &PathBuf, text: String| -> Result<(), CliError> {
        std::fs::write(path, text)
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", path.display())))?;
        outln!("wrote {}", path.display());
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
