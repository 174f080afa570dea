//! `quadpilot upload` / `export` against the vehicle's own `MissionService`, served on a local
//! UDP socket in the test, with faults injected on the way in and out.

#![allow(deprecated)]

use mavlink::dialects::common::{MavCmd, MavMessage, MavMissionResult};
use qp_wire::framing::{parse_datagram, Encoder};
use qp_wire::Counters;
use quadpilot::app::upload::{upload_items, UploadConfig, UploadError};
use quadpilot::gcs::mission_service::{
    MissionItem, MissionRejection, MissionService, ITEM_TIMEOUT,
};
use quadpilot::plan_formats::{self, item_positions, ExportOptions};
use std::collections::HashMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

type Fault = Box<dyn FnMut(usize, &MavMessage) -> bool + Send>;

/// A vehicle: a `MissionService` on a UDP socket, answering whoever talks to it.
struct Vehicle {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<MissionService>>,
}

impl Vehicle {
    /// `drop_in(n, msg)` / `drop_out(n, msg)`: lose the n-th incoming / outgoing message.
    fn start(service: MissionService, mut drop_in: Fault, mut drop_out: Fault) -> Vehicle {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        let addr = socket.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut svc = service;
            let mut enc = Encoder::new(1, 1);
            let mut counters = Counters::default();
            let mut peers: HashMap<(u32, u8), SocketAddr> = HashMap::new();
            let (mut n_in, mut n_out) = (0usize, 0usize);
            let mut buf = [0u8; 2048];
            while !flag.load(Ordering::Relaxed) {
                let mut out: Vec<(SocketAddr, MavMessage)> = Vec::new();
                if let Ok((n, from)) = socket.recv_from(&mut buf) {
                    let mut frames = Vec::new();
                    parse_datagram(&buf[..n], &mut counters, |h, m| frames.push((h, m)));
                    for (h, m) in frames {
                        n_in += 1;
                        if drop_in(n_in, &m) {
                            continue;
                        }
                        peers.insert((h.system_id, h.component_id), from);
                        for r in svc.handle(Instant::now(), h, &m) {
                            out.push((from, r));
                        }
                    }
                }
                for (h, m) in svc.poll(Instant::now()) {
                    if let Some(a) = peers.get(&(h.system_id, h.component_id)) {
                        out.push((*a, m));
                    }
                }
                for (a, m) in out {
                    n_out += 1;
                    if !drop_out(n_out, &m) {
                        let _ = socket.send_to(&enc.frame(&m), a);
                    }
                }
            }
            svc
        });
        Vehicle {
            addr,
            stop,
            thread: Some(thread),
        }
    }

    fn accepting() -> Vehicle {
        Self::start(service(), no_faults(), no_faults())
    }

    fn to(&self) -> String {
        format!("udp:{}", self.addr)
    }

    fn finish(mut self) -> MissionService {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

fn service() -> MissionService {
    MissionService::new(Box::new(|_: &[MissionItem]| Ok(())))
}

fn no_faults() -> Fault {
    Box::new(|_, _| false)
}

fn exe() -> Command {
    Command::new(env!("CARGO_BIN_EXE_quadpilot"))
}

fn run(args: &[&str]) -> Output {
    let out = exe().args(args).output().unwrap();
    eprintln!(
        "quadpilot {args:?} → {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn mission_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("missions")
        .join(name)
}

fn fast() -> UploadConfig {
    UploadConfig {
        timeout: Duration::from_millis(300),
        ..UploadConfig::default()
    }
}

/// For tests that count retries exactly: a retry timer fires on silence, and a loaded machine
/// can keep either end silent for a while, which would add a retry the test did not provoke.
/// So the timer that is *not* under test waits far longer than any stall we expect, and the one
/// under test long enough that a stall does not fire it twice; the test waits it out once.
const PATIENT: Duration = Duration::from_secs(2);

/// The client, resending after [`PATIENT`].
fn patient() -> UploadConfig {
    UploadConfig {
        timeout: PATIENT,
        ..UploadConfig::default()
    }
}

/// A vehicle that re-requests an item only after `item_timeout`.
fn service_retrying_after(item_timeout: Duration) -> MissionService {
    service().with_timeouts(item_timeout, 5)
}

/// A vehicle whose own item re-requests (250 ms by the spec) would need a 10 s stall: tests of
/// the client's resends, where a vehicle retry answered twice would change what is counted.
fn patient_service() -> MissionService {
    service_retrying_after(Duration::from_secs(10))
}

/// The uploaded mission's positions equal the mission's route within MISSION_ITEM_INT's
/// resolution (1e-7° ≈ 1.1 cm).
fn assert_route(svc: &MissionService, mission: &Path, land: bool) {
    let m = quadpilot::mission::load(mission).unwrap();
    let pos = item_positions(svc.mission(), &m.origin, None);
    let route = m.route();
    assert_eq!(pos.len(), route.len() + usize::from(land));
    assert_eq!(pos[0].0, MavCmd::MAV_CMD_NAV_TAKEOFF);
    for (k, want) in route.iter().enumerate() {
        let err = (pos[k].1 - want).norm();
        assert!(err < 0.015, "point {k}: off by {err} m");
    }
}

#[test]
fn uploads_a_mission_file_a_plan_and_a_wpl() {
    let dir = tempfile::tempdir().unwrap();
    let mission = mission_path("window.json");
    let plan = dir.path().join("window.plan");
    let wpl = dir.path().join("window.waypoints");
    let out = run(&[
        "export",
        mission.to_str().unwrap(),
        "--plan",
        plan.to_str().unwrap(),
        "--wpl",
        wpl.to_str().unwrap(),
        "--land",
    ]);
    assert!(out.status.success());
    assert!(std::fs::read_to_string(&wpl)
        .unwrap()
        .starts_with("QGC WPL 110\n"));
    for (file, land) in [(&mission, false), (&plan, true), (&wpl, true)] {
        let v = Vehicle::accepting();
        let out = run(&["upload", file.to_str().unwrap(), "--to", &v.to()]);
        assert!(out.status.success());
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(stdout.contains("uploaded"), "{stdout}");
        let mut svc = v.finish();
        assert!(svc.take_new_mission().is_some());
        assert_route(&svc, &mission, land);
        if land {
            assert_eq!(
                svc.mission().last().unwrap().command,
                MavCmd::MAV_CMD_NAV_LAND
            );
        }
        assert_eq!(svc.counters().uploads_accepted, 1);
    }
}

#[test]
fn client_resends_when_the_vehicle_loses_the_count() {
    let drop_first_count: Fault =
        Box::new(|n, m| n == 1 && matches!(m, MavMessage::MISSION_COUNT(_)));
    let v = Vehicle::start(patient_service(), drop_first_count, no_faults());
    let (_, plan) =
        plan_formats::load_items(&mission_path("maze.json"), &ExportOptions::default()).unwrap();
    let out = upload_items(v.addr, &plan.items, &patient()).unwrap();
    assert_eq!(out.resends, 1);
    assert_eq!(out.items, plan.items.len());
    let svc = v.finish();
    assert_eq!(
        svc.counters().retries,
        0,
        "the client's resend, not the vehicle's"
    );
    assert_eq!(svc.opaque_id(), out.opaque_id);
    assert_ne!(out.opaque_id, 0);
}

#[test]
fn a_lost_request_is_re_requested_by_the_vehicle() {
    // The vehicle's request for item 1 never arrives; its retry timer asks again, well before
    // the client's would resend item 0 (the spec's 250 ms and 1.5 s, stretched so that no
    // stall fires either one more time than the loss does).
    let item_timeout = Duration::from_secs(3);
    let client = UploadConfig {
        timeout: item_timeout + 2 * PATIENT,
        ..UploadConfig::default()
    };
    let mut dropped = false;
    let drop_request_1: Fault = Box::new(move |_, m| {
        let hit = !dropped && matches!(m, MavMessage::MISSION_REQUEST_INT(r) if r.seq == 1);
        dropped |= hit;
        hit
    });
    let v = Vehicle::start(
        service_retrying_after(item_timeout),
        no_faults(),
        drop_request_1,
    );
    let (_, plan) =
        plan_formats::load_items(&mission_path("window.json"), &ExportOptions { land: true })
            .unwrap();
    let out = upload_items(v.addr, &plan.items, &client).unwrap();
    assert_eq!(out.resends, 0);
    let svc = v.finish();
    assert_eq!(svc.counters().retries, 1);
    assert_eq!(svc.mission().len(), plan.items.len());
}

#[test]
fn a_lost_final_ack_is_recovered_by_resending_the_last_item() {
    let drop_first_ack: Fault = Box::new({
        let mut dropped = false;
        move |_, m| {
            let hit = !dropped && matches!(m, MavMessage::MISSION_ACK(_));
            dropped |= hit;
            hit
        }
    });
    // Patient vehicle: a re-request of the last item, answered twice, would bring the ACK
    // again without the client's resend.
    let v = Vehicle::start(patient_service(), no_faults(), drop_first_ack);
    let (_, plan) =
        plan_formats::load_items(&mission_path("maze.json"), &ExportOptions::default()).unwrap();
    let out = upload_items(v.addr, &plan.items, &patient()).unwrap();
    assert_eq!(out.resends, 1);
    let svc = v.finish();
    assert_eq!(svc.counters().uploads_accepted, 1);
    assert_eq!(svc.counters().retries, 0);
}

#[test]
fn lossy_link_in_both_directions_still_uploads() {
    // The spec's timers, but more retries on both ends: which messages the count-based faults
    // hit depends on who times out first, and a stall on a loaded machine must not turn a few
    // consecutive losses into giving up.
    let v = Vehicle::start(
        service().with_timeouts(ITEM_TIMEOUT, 20),
        Box::new(|n, _| n % 4 == 0),
        Box::new(|n, _| n % 3 == 0),
    );
    let items: Vec<MissionItem> = (0..12u16)
        .map(|i| MissionItem {
            seq: i,
            frame: mavlink::dialects::common::MavFrame::MAV_FRAME_LOCAL_NED,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            current: false,
            autocontinue: true,
            params: [0.0; 4],
            x: i as f64 * 0.5,
            y: 1.0,
            z: -1.0,
        })
        .collect();
    let out = upload_items(
        v.addr,
        &items,
        &UploadConfig {
            retries: 20,
            ..fast()
        },
    )
    .unwrap();
    let svc = v.finish();
    // Every loss was made good by a retry: the client's resend or the vehicle's re-request,
    // whichever timer fired first (that race is the scheduler's; the exact counts are the
    // business of the tests above).
    assert!(
        out.resends + svc.counters().retries as u32 > 0,
        "{out:?} {:?}",
        svc.counters()
    );
    assert_eq!(svc.mission().len(), 12);
    for (a, b) in svc.mission().iter().zip(&items) {
        assert!(
            (a.x - b.x).abs() < 1e-4 && (a.y - b.y).abs() < 1e-4,
            "{a:?}"
        );
    }
}

#[test]
fn a_rejecting_vehicle_fails_with_its_reason_and_exit_code_1() {
    // The vehicle takes the first mission (the maze's) and refuses every one after it: the
    // refused upload must leave the maze's mission in place, not an empty one or the refused.
    let validated = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let seen = validated.clone();
    let v = Vehicle::start(
        MissionService::new(Box::new(move |_: &[MissionItem]| {
            if seen.fetch_add(1, Ordering::SeqCst) == 0 {
                return Ok(());
            }
            Err(MissionRejection::new(
                MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
                "item 2 is inside block 3 of the map",
            ))
        })),
        no_faults(),
        no_faults(),
    );
    let maze = mission_path("maze.json");
    let out = run(&["upload", maze.to_str().unwrap(), "--to", &v.to()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "the first (old) mission is taken"
    );
    let out = run(&[
        "upload",
        mission_path("window.json").to_str().unwrap(),
        "--to",
        &v.to(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("rejected"), "{stderr}");
    assert!(stderr.contains("MAV_MISSION_INVALID_PARAM5_X"), "{stderr}");
    assert!(stderr.contains("item 2 is inside block 3"), "{stderr}");
    let svc = v.finish();
    assert_eq!(
        validated.load(Ordering::SeqCst),
        2,
        "both uploads were validated"
    );
    assert_eq!(svc.counters().uploads_accepted, 1);
    // The old mission kept: the maze's route, point by point (not the window's, not empty).
    assert_route(&svc, &maze, false);
}

#[test]
fn a_vehicle_that_refuses_the_size_fails_with_no_space() {
    let v = Vehicle::start(service().with_max_items(1), no_faults(), no_faults());
    let (_, plan) =
        plan_formats::load_items(&mission_path("window.json"), &ExportOptions::default()).unwrap();
    match upload_items(v.addr, &plan.items, &fast()) {
        Err(UploadError::Rejected { result, reason }) => {
            assert_eq!(result, MavMissionResult::MAV_MISSION_NO_SPACE);
            assert!(reason.unwrap_or_default().contains("capacity"));
        }
        r => panic!("{r:?}"),
    }
    v.finish();
}

#[test]
fn a_silent_vehicle_times_out_with_a_clear_error() {
    let silent = UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = format!("udp:{}", silent.local_addr().unwrap());
    let started = Instant::now();
    let out = run(&[
        "upload",
        mission_path("window.json").to_str().unwrap(),
        "--to",
        &to,
        "--timeout",
        "0.1",
        "--retries",
        "2",
    ]);
    let waited = started.elapsed();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("no answer from the vehicle"), "{stderr}");
    assert!(stderr.contains("first item request"), "{stderr}");
    // It gave up after the tries and timeout asked for (the defaults would take 6 × 1.5 s);
    // the wall clock only guards against a hang, as a loaded machine may stall the process.
    assert!(stderr.contains("3 tries, 100ms apart"), "{stderr}");
    assert!(waited >= Duration::from_millis(300), "{waited:?}");
    assert!(waited < Duration::from_secs(30), "{waited:?}");
    drop(silent);
}

#[test]
fn bad_files_exit_2_before_sending() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.plan");
    std::fs::write(
        &bad,
        r#"{"fileType": "Plan", "version": 1, "mission": {"items": [
            {"type": "SimpleItem", "command": 183, "frame": 2, "params": [0,0,0,0,0,0,0],
             "autoContinue": true}]}}"#,
    )
    .unwrap();
    let out = run(&["upload", bad.to_str().unwrap(), "--to", "udp:127.0.0.1:9"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("mission.items[0]"), "{stderr}");
    assert!(stderr.contains("MAV_CMD_DO_SET_SERVO"), "{stderr}");
    let out = run(&["upload", "/nonexistent.plan", "--to", "udp:127.0.0.1:9"]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(&["export", mission_path("window.json").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
}
