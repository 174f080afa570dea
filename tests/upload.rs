//! `quadpilot upload` / `export` against the vehicle's own `MissionService`, served on a local
//! UDP socket in the test, with faults injected on the way in and out.

#![allow(deprecated)]

mod common;

use mavlink::dialects::common::{MavCmd, MavMessage, MavMissionResult, MavMissionType};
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

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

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
    let out = upload_items(v.addr, MISSION, &plan.items, &patient()).unwrap();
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
    let out = upload_items(v.addr, MISSION, &plan.items, &client).unwrap();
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
    let out = upload_items(v.addr, MISSION, &plan.items, &patient()).unwrap();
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
        MISSION,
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
    match upload_items(v.addr, MISSION, &plan.items, &fast()) {
        Err(UploadError::Rejected {
            part: "mission",
            result,
            reason,
        }) => {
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
    // A malformed fence is refused before anything is sent, naming where it is.
    let mut doc = fenced_square();
    doc["geoFence"]["polygons"][0]["polygon"]
        .as_array_mut()
        .unwrap()
        .truncate(2);
    std::fs::write(&bad, doc.to_string()).unwrap();
    let out = run(&["upload", bad.to_str().unwrap(), "--to", "udp:127.0.0.1:9"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("geoFence.polygons[0].polygon"), "{stderr}");
    assert!(stderr.contains("at least 3 vertices"), "{stderr}");
    let out = run(&["upload", "/nonexistent.plan", "--to", "udp:127.0.0.1:9"]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(&["export", mission_path("window.json").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
}

fn qgc_fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/qgc")
        .join(name)
}

/// QGC's simple square (tests/fixtures/qgc) with a geofence and rally points as QGroundControl
/// saves them: an inclusion polygon around the square, an exclusion triangle and an exclusion
/// circle inside it, two rally points.
fn fenced_square() -> serde_json::Value {
    let text = std::fs::read_to_string(qgc_fixture("simple_square.plan")).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    doc["geoFence"] = serde_json::json!({
        "circles": [
            {"circle": {"center": [47.3982, 8.5456], "radius": 15}, "inclusion": false, "version": 1}
        ],
        "polygons": [
            {"inclusion": true, "version": 1, "polygon": [
                [47.3960, 8.5440], [47.3995, 8.5440], [47.3995, 8.5472], [47.3960, 8.5472]]},
            {"inclusion": false, "version": 1, "polygon": [
                [47.3972, 8.5450], [47.3974, 8.5450], [47.3973, 8.5452]]}
        ],
        "version": 2
    });
    doc["rallyPoints"] = serde_json::json!({
        "points": [[47.3976, 8.5455, 10], [47.3979, 8.5458, 12.5]],
        "version": 2
    });
    doc
}

fn ok_validator() -> quadpilot::gcs::mission_service::Validator {
    Box::new(|_: &[MissionItem]| Ok(()))
}

/// The vehicle's items equal the file's within MISSION_ITEM_INT's 1e-7°.
fn assert_same_items(stored: &[MissionItem], sent: &[MissionItem]) {
    assert_eq!(stored.len(), sent.len());
    for (a, b) in stored.iter().zip(sent) {
        assert_eq!((a.seq, a.command, a.frame), (b.seq, b.command, b.frame));
        // Bitwise: an unset (NaN) param stays unset.
        assert_eq!(
            a.params.map(f32::to_bits),
            b.params.map(f32::to_bits),
            "{a:?}"
        );
        assert_eq!(a.z, b.z);
        assert!(
            (a.x - b.x).abs() < 1e-7 && (a.y - b.y).abs() < 1e-7,
            "{a:?} vs {b:?}"
        );
    }
}

#[test]
fn a_plans_geofence_and_rally_points_go_after_its_mission_and_arrive_as_sent() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fenced.plan");
    std::fs::write(&file, fenced_square().to_string()).unwrap();
    let plan = plan_formats::parse_plan(&fenced_square().to_string(), "f").unwrap();
    assert_eq!((plan.fence.len(), plan.rally.len()), (8, 2));
    // The order the vehicle sees: each part's MISSION_COUNT, by type.
    let order = Arc::new(std::sync::Mutex::new(Vec::new()));
    let seen = order.clone();
    let record: Fault = Box::new(move |_, m| {
        if let MavMessage::MISSION_COUNT(c) = m {
            seen.lock().unwrap().push((c.mission_type, c.count));
        }
        false
    });
    let v = Vehicle::start(
        service()
            .with_fence(ok_validator())
            .with_rally(ok_validator()),
        record,
        no_faults(),
    );
    let out = run(&["upload", file.to_str().unwrap(), "--to", &v.to()]);
    assert_eq!(out.status.code(), Some(0));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("uploaded 5 items from"), "{stdout}");
    assert!(
        stdout.contains("uploaded the geofence (8 items: 2 polygons and 1 circle;"),
        "{stdout}"
    );
    assert!(
        stdout.contains("uploaded 2 rally points (plan id"),
        "{stdout}"
    );
    let mut svc = v.finish();
    assert_eq!(
        *order.lock().unwrap(),
        [
            (MISSION, 5),
            (MavMissionType::MAV_MISSION_TYPE_FENCE, 8),
            (MavMissionType::MAV_MISSION_TYPE_RALLY, 2)
        ]
    );
    assert_same_items(svc.mission(), &plan.items);
    assert_same_items(svc.fence(), &plan.fence);
    assert_same_items(svc.rally(), &plan.rally);
    assert!(svc.take_new_fence().is_some() && svc.take_new_rally().is_some());
    assert_eq!(svc.counters().uploads_accepted, 3);
}

#[test]
fn a_plan_without_a_fence_clears_the_vehicles_as_qgc_does_and_a_mission_file_leaves_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fenced.plan");
    std::fs::write(&file, fenced_square().to_string()).unwrap();
    let v = Vehicle::start(
        service()
            .with_fence(ok_validator())
            .with_rally(ok_validator()),
        no_faults(),
        no_faults(),
    );
    assert!(run(&["upload", file.to_str().unwrap(), "--to", &v.to()])
        .status
        .success());
    // A mission JSON has no fence: the vehicle's stays.
    let out = run(&[
        "upload",
        mission_path("window.json").to_str().unwrap(),
        "--to",
        &v.to(),
    ]);
    assert!(out.status.success());
    assert!(!String::from_utf8_lossy(&out.stdout).contains("geofence"));
    // QGC's own plan with empty geoFence/rallyPoints: the vehicle's are cleared (count 0).
    let out = run(&[
        "upload",
        qgc_fixture("simple_square.plan").to_str().unwrap(),
        "--to",
        &v.to(),
    ]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("uploaded no geofence (the vehicle's cleared"),
        "{stdout}"
    );
    assert!(
        stdout.contains("uploaded no rally points (the vehicle's cleared"),
        "{stdout}"
    );
    let svc = v.finish();
    assert_eq!(svc.mission().len(), 5);
    assert!(svc.fence().is_empty() && svc.rally().is_empty());
}

#[test]
fn a_refused_fence_fails_with_exit_1_saying_the_mission_went_and_the_rally_did_not() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fenced.plan");
    std::fs::write(&file, fenced_square().to_string()).unwrap();
    let v = Vehicle::start(
        service()
            .with_fence(Box::new(|_: &[MissionItem]| {
                Err(MissionRejection::new(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
                    "fence: the vehicle's start is outside inclusion zone 0",
                ))
            }))
            .with_rally(ok_validator()),
        no_faults(),
        no_faults(),
    );
    let out = run(&["upload", file.to_str().unwrap(), "--to", &v.to()]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the vehicle rejected the geofence"),
        "{stderr}"
    );
    assert!(stderr.contains("MAV_MISSION_INVALID_PARAM5_X"), "{stderr}");
    assert!(stderr.contains("outside inclusion zone 0"), "{stderr}");
    assert!(
        stderr.contains("already uploaded: the mission (5 items"),
        "{stderr}"
    );
    assert!(stderr.contains("not sent: rally points"), "{stderr}");
    let svc = v.finish();
    assert_eq!(svc.mission().len(), 5, "the mission went, as reported");
    assert!(svc.fence().is_empty() && svc.rally().is_empty());
}

/// A vehicle that stores no fences (PX4 without one, or an old quadpilot) refuses a plan's
/// zones with MAV_MISSION_UNSUPPORTED: the upload says so instead of dropping them.
#[test]
fn a_vehicle_without_fences_refuses_the_zones_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fenced.plan");
    std::fs::write(&file, fenced_square().to_string()).unwrap();
    let v = Vehicle::accepting();
    let out = run(&["upload", file.to_str().unwrap(), "--to", &v.to()]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("rejected the geofence: MAV_MISSION_UNSUPPORTED"),
        "{stderr}"
    );
    v.finish();
}

/// End to end through the real binaries: a `.plan` with an exclusion circle across the
/// SW–SE leg of QGC's simple square, uploaded by `quadpilot upload` to `quadpilot serve` of
/// the outdoor field, armed and started by pymavlink (tests/py/gcs_field_square.py): the fence
/// arrives with the mission and the square is flown around the circle (and the block).
#[test]
fn a_plans_exclusion_circle_is_flown_around_by_serve() {
    let plan = qgc_fixture("square_exclusion_circle.plan");
    let (stdout, flown) = common::fly_plan_over_field("tests/fixtures/field/field.json", &plan);
    assert!(
        stdout.contains("uploaded the geofence (1 item: 0 polygons and 1 circle;"),
        "{stdout}"
    );
    assert!(flown.contains("exclusion_circle_clearance_m"), "{flown}");
}
