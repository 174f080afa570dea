//! `quadpilot upload` and `quadpilot export` (DESIGN §4, §5): mission files to a vehicle over
//! the mavlink.io mission protocol, and mission files to the formats a GCS user has.
//!
//! The protocol is [`MissionClient`](crate::gcs::mission_client), a pure state machine; this
//! file drives it over a UDP socket (what to send, when to poll) and turns its verdict into
//! the command's output: a vehicle that says nothing, or answers with an error `MISSION_ACK`,
//! ends the upload with an error that names the result and the vehicle's `STATUSTEXT` reason,
//! and exit code 1 (2 for a bad file).
//!
//! A QGroundControl `.plan` is a whole plan: its mission, then its geofence, then its rally
//! points go, in the order of QGC's `PlanMasterController::sendToVehicle`, each its own upload
//! of its own `MAV_MISSION_TYPE` with its own ACK. As QGC does, the fence and the rally points
//! are sent also when the plan has none (`MISSION_COUNT` 0: the vehicle's are cleared), so the
//! vehicle holds what the file says. Unlike QGC, which goes on to the next part after a failed
//! one, the first refused part ends the upload: the error names it, what went before it and
//! what was not sent. A mission JSON or WPL file has no fence or rally points: only its mission
//! goes and the vehicle's fence and rally points are left as they are.

use super::{parse_udp_addr, CliError, CliResult};
use crate::gcs::mission_client::{Failure, MissionClient, Next};
use crate::gcs::mission_service::{MissionItem, DEFAULT_TIMEOUT, MAX_RETRIES};
use crate::plan_formats::{self, ExportOptions, FileKind};
use clap::Args;
use mavlink::dialects::common::{MavMessage, MavMissionResult, MavMissionType};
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

/// What a plan type is called in messages: "mission", "geofence", "rally points".
pub fn part_name(t: MavMissionType) -> &'static str {
    match t {
        MavMissionType::MAV_MISSION_TYPE_FENCE => "geofence",
        MavMissionType::MAV_MISSION_TYPE_RALLY => "rally points",
        _ => "mission",
    }
}

/// Why an upload failed; `part` is the plan type's [`part_name`].
#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    #[error("the vehicle rejected the {part}: {result:?}{}", reason.as_ref().map(|r| format!(" — {r}")).unwrap_or_default())]
    Rejected {
        part: &'static str,
        result: MavMissionResult,
        reason: Option<String>,
    },
    #[error("no answer from the vehicle at {to} while waiting for {waiting_for} of the {part} ({tries} tries, {timeout:?} apart)")]
    Timeout {
        part: &'static str,
        to: SocketAddr,
        waiting_for: String,
        tries: u32,
        timeout: Duration,
    },
    #[error("the vehicle asked for item {seq} of a {part} of {count}")]
    BadRequest {
        part: &'static str,
        seq: u16,
        count: usize,
    },
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

impl UploadError {
    fn from_failure(f: Failure, part: &'static str, to: SocketAddr) -> Self {
        match f {
            Failure::Rejected { result, reason } => UploadError::Rejected {
                part,
                result,
                reason,
            },
            Failure::Timeout {
                waiting_for,
                tries,
                timeout,
            } => UploadError::Timeout {
                part,
                to,
                waiting_for,
                tries,
                timeout,
            },
            Failure::BadRequest { seq, count } => UploadError::BadRequest { part, seq, count },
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

/// Upload `items` (seq 0..) as plan type `mission_type` to the vehicle at `to` over UDP and
/// wait for its ACK. No items: the vehicle's plan of that type is cleared.
pub fn upload_items(
    to: SocketAddr,
    mission_type: MavMissionType,
    items: &[MissionItem],
    cfg: &UploadConfig,
) -> Result<UploadOutcome, UploadError> {
    let mut link = Link::open(to)?;
    let part = part_name(mission_type);
    let (mut client, count) = MissionClient::start(mission_type, items, *cfg, Instant::now());
    link.send(&count)?;
    loop {
        for (h, msg) in link.recv()? {
            if let Some(end) = act(&mut link, part, client.handle(Instant::now(), &h, &msg))? {
                return end;
            }
        }
        let tries = client.tries();
        let next = client.poll(Instant::now());
        if matches!(next, Next::Send(_)) {
            tracing::info!(
                "no answer from {to} ({part}); resending ({tries}/{})",
                cfg.retries
            );
        }
        if let Some(end) = act(&mut link, part, next)? {
            return end;
        }
    }
}

/// Do what the client says; `Some` when the upload is over.
fn act(
    link: &mut Link,
    part: &'static str,
    next: Next,
) -> Result<Option<Result<UploadOutcome, UploadError>>, UploadError> {
    Ok(match next {
        Next::Send(m) => {
            link.send(&m)?;
            None
        }
        Next::Wait => None,
        Next::Done(outcome) => Some(Ok(outcome)),
        Next::Failed(f) => Some(Err(UploadError::from_failure(f, part, link.to))),
    })
}

/// A fence's zones as words: "2 polygons and 1 circle" (a return point, if any, too).
fn zones(fence: &[MissionItem]) -> String {
    use mavlink::dialects::common::MavCmd::*;
    let (mut polygons, mut circles, mut returns, mut i) = (0, 0, 0, 0);
    while let Some(it) = fence.get(i) {
        match it.command {
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            | MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                polygons += 1;
                i += (it.params[0] as usize).max(1);
                continue;
            }
            MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION | MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => circles += 1,
            _ => returns += 1,
        }
        i += 1;
    }
    let n = |k: usize, one: &str, many: &str| format!("{k} {}", if k == 1 { one } else { many });
    let mut s = format!(
        "{} and {}",
        n(polygons, "polygon", "polygons"),
        n(circles, "circle", "circles")
    );
    if returns > 0 {
        s.push_str(" and a breach return point");
    }
    s
}

/// What an accepted part was, for the output: "the mission (5 items, plan id 0x…)".
fn accepted(out: &UploadOutcome, items: &[MissionItem]) -> String {
    let items_word = |n: usize| format!("{n} item{}", if n == 1 { "" } else { "s" });
    let id = out.opaque_id;
    match out.mission_type {
        MavMissionType::MAV_MISSION_TYPE_FENCE if items.is_empty() => {
            "no geofence (the vehicle's cleared: the plan has none)".into()
        }
        MavMissionType::MAV_MISSION_TYPE_RALLY if items.is_empty() => {
            "no rally points (the vehicle's cleared: the plan has none)".into()
        }
        MavMissionType::MAV_MISSION_TYPE_FENCE => format!(
            "the geofence ({}: {}; plan id {id:#010x})",
            items_word(out.items),
            zones(items)
        ),
        MavMissionType::MAV_MISSION_TYPE_RALLY => format!(
            "{} rally point{} (plan id {id:#010x})",
            out.items,
            if out.items == 1 { "" } else { "s" }
        ),
        _ => format!(
            "the mission ({}, plan id {id:#010x})",
            items_word(out.items)
        ),
    }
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
    use crate::gcs::mission_service::{check_fence_item, check_item, check_rally_item};
    let checks = [
        (&plan.items, check_item as fn(&MissionItem) -> _),
        (&plan.fence, check_fence_item),
        (&plan.rally, check_rally_item),
    ];
    for (items, check) in checks {
        for it in items {
            check(it).map_err(|e: crate::gcs::mission_service::MissionRejection| {
                CliError::bad(format!("{}: {}", a.file.display(), e.reason))
            })?;
        }
    }
    let cfg = UploadConfig {
        timeout: Duration::from_secs_f64(a.timeout),
        retries: a.retries,
        target_system: a.target_system,
        target_component: a.target_component,
    };
    // A .plan is the whole plan: its fence and rally points go too, also when empty (module docs).
    let mut parts = vec![(MavMissionType::MAV_MISSION_TYPE_MISSION, &plan.items)];
    if kind == FileKind::Plan {
        parts.push((MavMissionType::MAV_MISSION_TYPE_FENCE, &plan.fence));
        parts.push((MavMissionType::MAV_MISSION_TYPE_RALLY, &plan.rally));
    }
    let kind = match kind {
        FileKind::Mission => "mission file",
        FileKind::Plan => "QGroundControl plan",
        FileKind::Wpl => "WPL file",
    };
    let mut done: Vec<String> = Vec::new();
    for (k, (mission_type, items)) in parts.iter().enumerate() {
        let out = upload_items(to, *mission_type, items, &cfg).map_err(|e| {
            let mut msg = format!("uploading {} to {}: {e}", a.file.display(), a.to);
            if !done.is_empty() {
                msg.push_str(&format!("; already uploaded: {}", done.join(", ")));
            }
            let rest: Vec<&str> = parts[k + 1..].iter().map(|(t, _)| part_name(*t)).collect();
            if !rest.is_empty() {
                msg.push_str(&format!("; not sent: {}", rest.join(", ")));
            }
            CliError::failed(msg)
        })?;
        if k == 0 {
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
        } else {
            outln!(
                "uploaded {} in {:.2} s; {} resend{}",
                accepted(&out, items),
                out.elapsed.as_secs_f64(),
                out.resends,
                if out.resends == 1 { "" } else { "s" }
            );
        }
        done.push(accepted(&out, items));
    }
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
