//! The mission microservice's tests: every spec choice in the module doc, driven through
//! [`MissionService::handle`] and [`MissionService::poll`] with a fake clock.

use super::*;
use mavlink::dialects::common::*;
use MavMissionResult::*;

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};
const OTHER_GCS: MavHeader = MavHeader {
    system_id: 254,
    component_id: 190,
    sequence: 0,
};
const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

/// A validator like the vehicle's: local waypoints must stay within 100 m.
fn service() -> MissionService {
    MissionService::new(Box::new(|items: &[MissionItem]| {
        for it in items {
            if it.frame == MavFrame::MAV_FRAME_LOCAL_NED && it.x.abs() > 100.0 {
                return Err(MissionRejection::new(
                    MAV_MISSION_INVALID_PARAM5_X,
                    format!("item {}: outside the bounds", it.seq),
                ));
            }
        }
        Ok(())
    }))
}

fn wp(seq: u16, x: f64, y: f64, z: f32) -> MissionItem {
    MissionItem {
        seq,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        current: false,
        autocontinue: true,
        params: [0.0; 4],
        x,
        y,
        z,
    }
}

fn global(seq: u16, lat: f64, lon: f64, alt: f32) -> MissionItem {
    MissionItem {
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ..wp(seq, lat, lon, alt)
    }
}

fn mission_a() -> Vec<MissionItem> {
    vec![
        MissionItem {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            ..wp(0, 0.0, 0.0, -1.0)
        },
        wp(1, 2.0, 3.0, -1.5),
        wp(2, 4.0, 1.0, -1.0),
    ]
}

fn mission_b() -> Vec<MissionItem> {
    vec![wp(0, 5.0, 5.0, -2.0), wp(1, 6.0, 5.0, -2.0)]
}

fn count(n: u16) -> MavMessage {
    count_typed(n, MISSION)
}

fn count_typed(n: u16, mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: n,
        target_system: 1,
        target_component: 1,
        mission_type,
        opaque_id: 0,
    })
}

fn item_int(it: &MissionItem) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(it.to_item_int(1, 1))
}

fn item_legacy(it: &MissionItem) -> MavMessage {
    MavMessage::MISSION_ITEM(it.to_item(1, 1))
}

fn gcs_ack(result: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 1,
        mavtype: result,
        mission_type: MISSION,
        opaque_id: 0,
    })
}

fn request_list(mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
        mission_type,
    })
}

fn request_int(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: 1,
        target_component: 1,
        mission_type: MISSION,
    })
}

fn request_legacy(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq,
        target_system: 1,
        target_component: 1,
        mission_type: MISSION,
    })
}

fn clear_all(mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: 1,
        target_component: 1,
        mission_type,
    })
}

/// The one request in `replies`: (seq, legacy).
fn requested(replies: &[MavMessage]) -> (u16, bool) {
    assert_eq!(replies.len(), 1, "{replies:?}");
    match &replies[0] {
        MavMessage::MISSION_REQUEST_INT(r) => {
            assert_eq!((r.target_system, r.target_component), (255, 190));
            (r.seq, false)
        }
        MavMessage::MISSION_REQUEST(r) => (r.seq, true),
        m => panic!("expected a request, got {m:?}"),
    }
}

fn acked(replies: &[MavMessage]) -> MISSION_ACK_DATA {
    match replies.first() {
        Some(MavMessage::MISSION_ACK(a)) => a.clone(),
        m => panic!("expected MISSION_ACK, got {m:?}"),
    }
}

/// The STATUSTEXT chunks in `replies`, joined.
fn text(replies: &[MavMessage]) -> String {
    replies
        .iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_string()),
            _ => None,
        })
        .collect()
}

/// Upload `items` completely from `GCS` and return the final replies.
fn upload(s: &mut MissionService, t: Instant, items: &[MissionItem]) -> Vec<MavMessage> {
    let r = s.handle(t, GCS, &count(items.len() as u16));
    if items.is_empty() {
        return r;
    }
    assert_eq!(requested(&r).0, 0);
    let mut last = Vec::new();
    for it in items {
        last = s.handle(t, GCS, &item_int(it));
    }
    last
}

/// A service holding mission A (uploaded and taken).
fn with_a(t: Instant) -> MissionService {
    let mut s = service();
    let r = upload(&mut s, t, &mission_a());
    assert_eq!(acked(&r).mavtype, MAV_MISSION_ACCEPTED);
    s.take_new_mission().unwrap();
    s
}

fn same_positions(a: &[MissionItem], b: &[MissionItem]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            p.command == q.command && p.x == q.x && p.y == q.y && p.z == q.z && p.seq == q.seq
        })
}

#[test]
fn upload_with_int_items() {
    let t = Instant::now();
    let mut s = service();
    let r = s.handle(t, GCS, &count(3));
    assert_eq!(requested(&r), (0, false));
    let items = mission_a();
    assert_eq!(
        requested(&s.handle(t, GCS, &item_int(&items[0]))),
        (1, false)
    );
    assert_eq!(
        requested(&s.handle(t, GCS, &item_int(&items[1]))),
        (2, false)
    );
    let r = s.handle(t, GCS, &item_int(&items[2]));
    let ack = acked(&r);
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert_eq!((ack.target_system, ack.target_component), (255, 190));
    assert_ne!(ack.opaque_id, 0);
    assert_eq!(ack.opaque_id, s.opaque_id());
    assert!(same_positions(s.mission(), &items));
    let new = s.take_new_mission().unwrap();
    assert!(same_positions(&new, &items));
    assert!(s.take_new_mission().is_none());
    assert_eq!(s.counters().uploads_accepted, 1);
    assert_eq!(s.mission_current().mission_id, ack.opaque_id);
    assert_eq!(s.mission_current().total, 3);
}

#[test]
fn legacy_items_get_legacy_requests() {
    let t = Instant::now();
    let mut s = with_a(t);
    let mission_b = mission_b();
    assert_eq!(requested(&s.handle(t, GCS, &count(2))), (0, false));
    // Answered with MISSION_ITEM: the rest of the upload uses MISSION_REQUEST.
    assert_eq!(
        requested(&s.handle(t, GCS, &item_legacy(&mission_b[0]))),
        (1, true)
    );
    let ack = acked(&s.handle(t, GCS, &item_legacy(&mission_b[1])));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert!(same_positions(s.mission(), &mission_b));
    // The next upload from this GCS starts with MISSION_REQUEST.
    assert_eq!(requested(&s.handle(t, GCS, &count(2))), (0, true));
    // A GCS that answers with MISSION_ITEM_INT goes back to MISSION_REQUEST_INT.
    assert_eq!(
        requested(&s.handle(t, GCS, &item_int(&mission_b[0]))),
        (1, false)
    );
}

#[test]
fn silent_legacy_gcs_is_probed_with_mission_request() {
    let t = Instant::now();
    let mut s = service();
    assert_eq!(requested(&s.handle(t, GCS, &count(2))), (0, false));
    let mut kinds = Vec::new();
    for k in 1..=MAX_RETRIES {
        let out = s.poll(t + ITEM_TIMEOUT * k);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].0.system_id, 255);
        kinds.push(requested(&[out[0].1.clone()]));
    }
    assert_eq!(
        kinds,
        vec![(0, false), (0, true), (0, false), (0, true), (0, false)]
    );
}

#[test]
fn download_int_and_legacy() {
    let t = Instant::now();
    let mut s = with_a(t);
    s.set_current(1);
    let r = s.handle(t, GCS, &request_list(MISSION));
    let MavMessage::MISSION_COUNT(c) = &r[0] else {
        panic!("{r:?}")
    };
    assert_eq!((c.count, c.opaque_id), (3, s.opaque_id()));
    let a = mission_a();
    for (seq, want) in a.iter().enumerate() {
        let r = s.handle(t, GCS, &request_int(seq as u16));
        let MavMessage::MISSION_ITEM_INT(d) = &r[0] else {
            panic!("{r:?}")
        };
        let got = MissionItem::from_item_int(d);
        assert_eq!(got.seq, seq as u16);
        assert_eq!(got.current, seq == 1);
        assert!((got.x - want.x).abs() < 1e-4 && (got.y - want.y).abs() < 1e-4);
        // Legacy request → legacy item (common.xml's definition of MISSION_REQUEST).
        let r = s.handle(t, GCS, &request_legacy(seq as u16));
        let MavMessage::MISSION_ITEM(d) = &r[0] else {
            panic!("{r:?}")
        };
        assert_eq!(MissionItem::from_item(d).x, want.x);
    }
    let r = s.handle(t, GCS, &request_int(3));
    assert_eq!(acked(&r).mavtype, MAV_MISSION_INVALID_SEQUENCE);
    assert!(s.handle(t, GCS, &gcs_ack(MAV_MISSION_ACCEPTED)).is_empty());
    assert_eq!(s.counters().downloads_completed, 1);
}

#[test]
fn download_reads_a_snapshot_while_another_gcs_uploads() {
    let t = Instant::now();
    let mut s = with_a(t);
    let r = s.handle(t, OTHER_GCS, &request_list(MISSION));
    assert!(matches!(&r[0], MavMessage::MISSION_COUNT(c) if c.count == 3));
    assert_eq!(
        acked(&upload(&mut s, t, &mission_b())).mavtype,
        MAV_MISSION_ACCEPTED
    );
    // OTHER_GCS still reads mission A, consistently.
    let r = s.handle(t, OTHER_GCS, &request_int(2));
    let MavMessage::MISSION_ITEM_INT(d) = &r[0] else {
        panic!("{r:?}")
    };
    assert!((MissionItem::from_item_int(d).x - 4.0).abs() < 1e-9);
    // A fresh list shows mission B.
    let r = s.handle(t, OTHER_GCS, &request_list(MISSION));
    assert!(matches!(&r[0], MavMessage::MISSION_COUNT(c) if c.count == 2));
    // Idle sessions expire.
    s.poll(t + Duration::from_secs(60));
    assert_eq!(s.counters().download_timeouts, 1);
}

#[test]
fn out_of_order_and_duplicate_items() {
    let t = Instant::now();
    let mut s = with_a(t);
    let items = vec![
        wp(0, 1.0, 1.0, -1.0),
        wp(1, 2.0, 2.0, -1.0),
        wp(2, 3.0, 3.0, -1.0),
    ];
    s.handle(t, GCS, &count(3));
    assert_eq!(
        requested(&s.handle(t, GCS, &item_int(&items[0]))),
        (1, false)
    );
    // Item 2 arrives before item 1: dropped, item 1 re-requested.
    assert_eq!(
        requested(&s.handle(t, GCS, &item_int(&items[2]))),
        (1, false)
    );
    // A duplicate of item 0: dropped silently.
    assert!(s.handle(t, GCS, &item_int(&items[0])).is_empty());
    assert_eq!(
        requested(&s.handle(t, GCS, &item_int(&items[1]))),
        (2, false)
    );
    assert!(s.handle(t, GCS, &item_int(&items[1])).is_empty());
    assert!(
        same_positions(s.mission(), &mission_a()),
        "not yet replaced"
    );
    let ack = acked(&s.handle(t, GCS, &item_int(&items[2])));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert!(same_positions(s.mission(), &items));
    assert_eq!(s.counters().out_of_sequence, 1);
    assert_eq!(s.counters().duplicates, 2);
}

#[test]
fn impossible_sequence_number_ends_the_upload() {
    let t = Instant::now();
    let mut s = with_a(t);
    s.handle(t, GCS, &count(2));
    let r = s.handle(t, GCS, &item_int(&wp(7, 1.0, 1.0, -1.0)));
    assert_eq!(acked(&r).mavtype, MAV_MISSION_INVALID_SEQUENCE);
    assert!(!s.upload_in_progress());
    assert!(same_positions(s.mission(), &mission_a()));
    assert!(s.take_new_mission().is_none());
}

#[test]
fn unsupported_frame_and_command_keep_the_old_mission() {
    let t = Instant::now();
    let cases = [
        (
            MissionItem {
                frame: MavFrame::MAV_FRAME_BODY_FRD,
                ..wp(1, 1.0, 1.0, -1.0)
            },
            MAV_MISSION_UNSUPPORTED_FRAME,
            "frame",
        ),
        (
            MissionItem {
                command: MavCmd::MAV_CMD_DO_SET_SERVO,
                ..wp(1, 1.0, 1.0, -1.0)
            },
            MAV_MISSION_UNSUPPORTED,
            "command",
        ),
        (
            MissionItem {
                frame: MavFrame::MAV_FRAME_MISSION,
                ..wp(1, 1.0, 1.0, -1.0)
            },
            MAV_MISSION_UNSUPPORTED_FRAME,
            "position frame",
        ),
        (
            global(1, 91.0, 0.0, 1.0),
            MAV_MISSION_INVALID_PARAM5_X,
            "latitude",
        ),
        (
            wp(1, 1.0, 1.0, f32::NAN),
            MAV_MISSION_INVALID_PARAM7,
            "altitude",
        ),
    ];
    for (bad, result, needle) in cases {
        let mut s = with_a(t);
        s.handle(t, GCS, &count(3));
        s.handle(t, GCS, &item_int(&wp(0, 1.0, 1.0, -1.0)));
        // NaN does not survive MISSION_ITEM_INT's integers, so send floats as legacy.
        let r = s.handle(t, GCS, &item_legacy(&bad));
        assert_eq!(acked(&r).mavtype, result, "{needle}");
        assert!(text(&r).contains(needle), "{needle}: {}", text(&r));
        assert!(same_positions(s.mission(), &mission_a()));
        assert!(s.take_new_mission().is_none());
        assert!(!s.upload_in_progress());
        assert_eq!(s.counters().rejected, 1);
        // The next item from that GCS is answered with an error: no upload in progress.
        let r = s.handle(t, GCS, &item_int(&wp(2, 1.0, 1.0, -1.0)));
        assert_eq!(acked(&r).mavtype, MAV_MISSION_ERROR);
    }
}

#[test]
fn validator_rejection_is_acked_with_its_result_and_reason() {
    let t = Instant::now();
    let mut s = with_a(t);
    let bad = vec![wp(0, 1.0, 1.0, -1.0), wp(1, 500.0, 1.0, -1.0)];
    let r = upload(&mut s, t, &bad);
    assert_eq!(acked(&r).mavtype, MAV_MISSION_INVALID_PARAM5_X);
    assert!(
        text(&r).contains("item 1: outside the bounds"),
        "{}",
        text(&r)
    );
    assert!(same_positions(s.mission(), &mission_a()));
    assert!(s.take_new_mission().is_none());
    assert_eq!(s.counters().validator_rejections, 1);
    assert_eq!(
        s.last_rejection().unwrap().result,
        MAV_MISSION_INVALID_PARAM5_X
    );
}

#[test]
fn too_many_items_is_no_space() {
    let t = Instant::now();
    let mut s = with_a(t);
    let r = s.handle(t, GCS, &count(DEFAULT_MAX_ITEMS + 1));
    assert_eq!(acked(&r).mavtype, MAV_MISSION_NO_SPACE);
    assert!(!s.upload_in_progress());
    let mut s = service().with_max_items(2);
    assert_eq!(
        acked(&s.handle(t, GCS, &count(3))).mavtype,
        MAV_MISSION_NO_SPACE
    );
    assert_eq!(requested(&s.handle(t, GCS, &count(2))).0, 0);
}

#[test]
fn cancel_mid_transfer() {
    let t = Instant::now();
    let mut s = with_a(t);
    let mission_b = mission_b();
    s.handle(t, GCS, &count(2));
    s.handle(t, GCS, &item_int(&mission_b[0]));
    assert!(s
        .handle(t, GCS, &gcs_ack(MAV_MISSION_OPERATION_CANCELLED))
        .is_empty());
    assert!(!s.upload_in_progress());
    assert!(s.poll(t + Duration::from_secs(5)).is_empty(), "no retries");
    let r = s.handle(t, GCS, &item_int(&mission_b[1]));
    assert_eq!(acked(&r).mavtype, MAV_MISSION_ERROR);
    assert!(same_positions(s.mission(), &mission_a()));
    assert!(s.take_new_mission().is_none());
    assert_eq!(s.counters().cancelled, 1);
}

#[test]
fn second_gcs_is_denied_while_one_uploads() {
    let t = Instant::now();
    let mut s = with_a(t);
    let mission_b = mission_b();
    s.handle(t, GCS, &count(2));
    s.handle(t, GCS, &item_int(&mission_b[0]));
    for msg in [count(5), item_int(&mission_b[1]), clear_all(MISSION)] {
        let r = s.handle(t, OTHER_GCS, &msg);
        let ack = acked(&r);
        assert_eq!(ack.mavtype, MAV_MISSION_DENIED);
        assert_eq!(ack.target_system, 254);
    }
    assert_eq!(s.counters().denied, 3);
    // The first GCS finishes undisturbed.
    let ack = acked(&s.handle(t, GCS, &item_int(&mission_b[1])));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert!(same_positions(s.mission(), &mission_b));
}

#[test]
fn silent_gcs_is_re_requested_then_given_up() {
    let t = Instant::now();
    let mut s = with_a(t);
    s.handle(t, GCS, &count(3));
    s.handle(t, GCS, &item_int(&wp(0, 1.0, 1.0, -1.0)));
    assert!(s.poll(t + ITEM_TIMEOUT / 2).is_empty(), "not yet");
    for k in 1..=MAX_RETRIES {
        let out = s.poll(t + ITEM_TIMEOUT * k);
        assert_eq!(out.len(), 1, "retry {k}");
        // An item has arrived: the kind stays MISSION_REQUEST_INT.
        assert_eq!(requested(&[out[0].1.clone()]), (1, false));
    }
    let out = s.poll(t + ITEM_TIMEOUT * (MAX_RETRIES + 1));
    assert_eq!(out[0].0.system_id, 255);
    let MavMessage::MISSION_ACK(a) = &out[0].1 else {
        panic!("{out:?}")
    };
    assert_eq!(a.mavtype, MAV_MISSION_OPERATION_CANCELLED);
    assert!(!s.upload_in_progress());
    assert!(same_positions(s.mission(), &mission_a()));
    assert!(s.take_new_mission().is_none());
    assert_eq!(s.counters().timeouts, 1);
    assert_eq!(s.counters().retries, MAX_RETRIES as u64);
    assert!(s.poll(t + Duration::from_secs(10)).is_empty());
}

#[test]
fn dropped_request_is_retried_and_the_upload_completes() {
    let t = Instant::now();
    let mut s = service();
    let mission_b = mission_b();
    s.handle(t, GCS, &count(2));
    // Our request for item 1 is lost on the way.
    let _lost = s.handle(t, GCS, &item_int(&mission_b[0]));
    let out = s.poll(t + ITEM_TIMEOUT);
    assert_eq!(requested(&[out[0].1.clone()]), (1, false));
    let t2 = t + ITEM_TIMEOUT + Duration::from_millis(10);
    let ack = acked(&s.handle(t2, GCS, &item_int(&mission_b[1])));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert_eq!(s.counters().retries, 1);
}

#[test]
fn progress_resets_the_retry_budget() {
    let t = Instant::now();
    let mut s = service();
    let items: Vec<_> = (0..4).map(|i| wp(i, i as f64, 0.0, -1.0)).collect();
    s.handle(t, GCS, &count(4));
    let mut now = t;
    for it in &items[..3] {
        // Each item needs four retries, within the budget of five per item.
        for _ in 0..4 {
            now += ITEM_TIMEOUT;
            assert!(!s.poll(now).is_empty());
        }
        s.handle(now, GCS, &item_int(it));
    }
    let ack = acked(&s.handle(now, GCS, &item_int(&items[3])));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
}

#[test]
fn lost_final_ack_is_repeated() {
    let t = Instant::now();
    let mut s = service();
    let mission_b = mission_b();
    let first = acked(&upload(&mut s, t, &mission_b));
    let again = acked(&s.handle(t, GCS, &item_int(&mission_b[1])));
    assert_eq!(again.mavtype, MAV_MISSION_ACCEPTED);
    assert_eq!(again.opaque_id, first.opaque_id);
    assert_eq!(s.counters().uploads_accepted, 1);
}

#[test]
fn same_gcs_count_restarts_its_upload() {
    let t = Instant::now();
    let mut s = with_a(t);
    let mission_b = mission_b();
    s.handle(t, GCS, &count(3));
    s.handle(t, GCS, &item_int(&wp(0, 9.0, 9.0, -1.0)));
    assert_eq!(requested(&s.handle(t, GCS, &count(2))), (0, false));
    assert_eq!(
        requested(&s.handle(t, GCS, &item_int(&mission_b[0]))),
        (1, false)
    );
    let r = s.handle(t, GCS, &item_int(&mission_b[1]));
    assert_eq!(acked(&r).mavtype, MAV_MISSION_ACCEPTED);
    assert!(same_positions(s.mission(), &mission_b));
    assert_eq!(s.counters().restarts, 1);
}

#[test]
fn wrong_target_is_ignored_and_broadcast_accepted() {
    let t = Instant::now();
    let mut s = with_a(t);
    let mut c = MISSION_COUNT_DATA {
        count: 2,
        target_system: 7,
        target_component: 1,
        mission_type: MISSION,
        opaque_id: 0,
    };
    assert!(s
        .handle(t, GCS, &MavMessage::MISSION_COUNT(c.clone()))
        .is_empty());
    c.target_system = 1;
    c.target_component = 42;
    assert!(s
        .handle(t, GCS, &MavMessage::MISSION_COUNT(c.clone()))
        .is_empty());
    assert!(s.handle(t, GCS, &clear_all_to(9)).is_empty());
    assert_eq!(s.counters().wrong_target, 3);
    assert!(same_positions(s.mission(), &mission_a()));
    c.target_system = 0;
    c.target_component = 0;
    assert_eq!(
        requested(&s.handle(t, GCS, &MavMessage::MISSION_COUNT(c))).0,
        0
    );
    // Non-mission messages are not ours to answer.
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    assert!(s.handle(t, GCS, &hb).is_empty());
}

fn clear_all_to(system: u8) -> MavMessage {
    MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: system,
        target_component: 1,
        mission_type: MISSION,
    })
}

#[test]
fn clear_and_empty_upload() {
    let t = Instant::now();
    let mut s = with_a(t);
    let ack = acked(&s.handle(t, GCS, &clear_all(MISSION)));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert!(s.mission().is_empty());
    assert_eq!(s.take_new_mission(), Some(Vec::new()));
    assert_eq!(s.opaque_id(), 0);
    assert_eq!(s.mission_current().total, u16::MAX);
    assert_eq!(
        s.mission_current().mission_state,
        MissionState::MISSION_STATE_NO_MISSION
    );
    let mut s = with_a(t);
    let ack = acked(&s.handle(t, GCS, &count(0)));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert!(s.mission().is_empty());
    let mut s = with_a(t);
    acked(&s.handle(t, GCS, &clear_all(MavMissionType::MAV_MISSION_TYPE_ALL)));
    assert!(s.mission().is_empty());
    assert_eq!(s.counters().clears, 1);
}

#[test]
fn fence_and_rally_are_empty_and_unsupported() {
    let t = Instant::now();
    let mut s = with_a(t);
    for ty in [
        MavMissionType::MAV_MISSION_TYPE_FENCE,
        MavMissionType::MAV_MISSION_TYPE_RALLY,
    ] {
        let r = s.handle(t, GCS, &request_list(ty));
        let MavMessage::MISSION_COUNT(c) = &r[0] else {
            panic!("{r:?}")
        };
        assert_eq!((c.count, c.mission_type), (0, ty));
        let ack = acked(&s.handle(t, GCS, &count_typed(2, ty)));
        assert_eq!(
            (ack.mavtype, ack.mission_type),
            (MAV_MISSION_UNSUPPORTED, ty)
        );
        let ack = acked(&s.handle(t, GCS, &count_typed(0, ty)));
        assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
        let ack = acked(&s.handle(t, GCS, &clear_all(ty)));
        assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    }
    assert!(same_positions(s.mission(), &mission_a()));
    assert!(s.take_new_mission().is_none());
}

#[test]
fn partial_lists_and_requests_past_the_end_or_of_other_types_are_refused() {
    let t = Instant::now();
    let mut s = with_a(t);
    let n = mission_a().len() as u16;
    let partial = [
        MavMessage::MISSION_REQUEST_PARTIAL_LIST(MISSION_REQUEST_PARTIAL_LIST_DATA {
            start_index: 0,
            end_index: 1,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        }),
        MavMessage::MISSION_WRITE_PARTIAL_LIST(MISSION_WRITE_PARTIAL_LIST_DATA {
            start_index: 0,
            end_index: 1,
            target_system: 1,
            target_component: 1,
            mission_type: MISSION,
        }),
    ];
    for (m, ty) in partial
        .iter()
        .zip([MavMissionType::MAV_MISSION_TYPE_FENCE, MISSION])
    {
        let ack = acked(&s.handle(t, GCS, m));
        assert_eq!(
            (ack.mavtype, ack.mission_type),
            (MAV_MISSION_UNSUPPORTED, ty)
        );
    }
    let fence_item = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 0,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
    });
    for m in [fence_item, request_int(n), request_legacy(n)] {
        let ack = acked(&s.handle(t, GCS, &m));
        assert_eq!(ack.mavtype, MAV_MISSION_INVALID_SEQUENCE, "{m:?}");
    }
    assert_eq!(s.counters().ignored, 5);
    // The stored mission is still there to read.
    assert!(matches!(
        s.handle(t, GCS, &request_int(n - 1))[..],
        [MavMessage::MISSION_ITEM_INT(_)]
    ));
    assert_eq!(s.counters().ignored, 5);
}

#[test]
fn set_current() {
    let t = Instant::now();
    let mut s = with_a(t);
    let msg = MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
        seq: 2,
        target_system: 1,
        target_component: 1,
    });
    let r = s.handle(t, GCS, &msg);
    let MavMessage::MISSION_CURRENT(c) = &r[0] else {
        panic!("{r:?}")
    };
    assert_eq!((c.seq, c.total), (2, 3));
    assert_eq!(c.mission_state, MissionState::MISSION_STATE_NOT_STARTED);
    assert_eq!(s.current(), 2);
    let msg = MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
        seq: 3,
        target_system: 1,
        target_component: 1,
    });
    let r = s.handle(t, GCS, &msg);
    assert!(text(&r).contains("mission has 3 items"), "{r:?}");
    assert_eq!(s.current(), 2);
    s.set_current(1);
    s.set_mission_state(MissionState::MISSION_STATE_ACTIVE, 1);
    assert_eq!(s.mission_current().seq, 1);
    assert_eq!(
        s.mission_current().mission_state,
        MissionState::MISSION_STATE_ACTIVE
    );
    s.set_current(99);
    assert_eq!(s.current(), 1);
}

#[test]
fn wire_encoding_of_coordinates() {
    // Global frames: degE7; local frames: metres × 1e4; MAV_FRAME_MISSION: as-is.
    let global_item = global(0, 39.952_021_3, -75.190_412_7, 12.5);
    let wire = global_item.to_item_int(1, 1);
    assert_eq!((wire.x, wire.y), (399_520_213, -751_904_127));
    let back = MissionItem::from_item_int(&wire);
    assert!((back.x - global_item.x).abs() < 1e-9 && (back.y - global_item.y).abs() < 1e-9);
    let local_item = wp(0, 1.2345, -6.789, -1.5);
    let wire = local_item.to_item_int(1, 1);
    assert_eq!((wire.x, wire.y), (12_345, -67_890));
    let speed_item = MissionItem {
        frame: MavFrame::MAV_FRAME_MISSION,
        command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
        ..wp(0, 3.0, 4.0, 0.0)
    };
    assert_eq!(speed_item.to_item_int(1, 1).x, 3);
}

#[test]
fn long_texts_are_chunked() {
    let long = "x".repeat(120);
    let c = statustext_chunks(MavSeverity::MAV_SEVERITY_WARNING, &long, 7);
    assert_eq!(c.len(), 3);
    assert_eq!(text(&c), long);
    let exact = "y".repeat(100);
    let c = statustext_chunks(MavSeverity::MAV_SEVERITY_WARNING, &exact, 7);
    assert_eq!(c.len(), 3, "an empty chunk ends a text of whole chunks");
    let MavMessage::STATUSTEXT(last) = &c[2] else {
        panic!()
    };
    assert_eq!((last.id, last.chunk_seq), (7, 2));
    let short = statustext_chunks(MavSeverity::MAV_SEVERITY_INFO, "ok", 7);
    assert!(matches!(&short[0], MavMessage::STATUSTEXT(s) if s.id == 0));
    // Multi-byte characters are never split.
    let wide = "é".repeat(40);
    assert_eq!(
        text(&statustext_chunks(MavSeverity::MAV_SEVERITY_INFO, &wide, 1)),
        wide
    );
}

#[test]
fn plan_id_tracks_content() {
    let a = mission_a();
    let mut b = mission_a();
    b[1].x += 0.001;
    assert_ne!(plan_id(&a), plan_id(&b));
    assert_eq!(plan_id(&a), plan_id(&mission_a()));
    assert_eq!(plan_id(&[]), 0);
    assert_ne!(plan_id(&a), 0);
}

mod prop {
    use super::*;
    use proptest::prelude::*;

    #[derive(Debug, Clone)]
    enum Ev {
        Count(bool, u16, u8),
        Item(bool, u16, bool, u8),
        Ack(bool, u8),
        Clear(bool, u8),
        List(bool, u8),
        Request(bool, u16, bool),
        SetCurrent(u16),
        WrongTarget(u16),
        Wait(u16),
    }

    fn ev() -> impl Strategy<Value = Ev> {
        prop_oneof![
            1 => (any::<bool>(), 0u16..6, 0u8..4).prop_map(|(p, n, t)| Ev::Count(p, n, t)),
            4 => (any::<bool>(), 0u16..7, any::<bool>(), 0u8..8)
                .prop_map(|(p, s, l, k)| Ev::Item(p, s, l, k)),
            1 => (any::<bool>(), 0u8..16).prop_map(|(p, r)| Ev::Ack(p, r)),
            1 => (any::<bool>(), 0u8..4).prop_map(|(p, t)| Ev::Clear(p, t)),
            1 => (any::<bool>(), 0u8..4).prop_map(|(p, t)| Ev::List(p, t)),
            1 => (any::<bool>(), 0u16..7, any::<bool>()).prop_map(|(p, s, l)| Ev::Request(p, s, l)),
            1 => (0u16..5).prop_map(Ev::SetCurrent),
            1 => (0u16..5).prop_map(Ev::WrongTarget),
            2 => (0u16..2000).prop_map(Ev::Wait),
        ]
    }

    const RESULTS: [MavMissionResult; 5] = [
        MAV_MISSION_ACCEPTED,
        MAV_MISSION_ERROR,
        MAV_MISSION_OPERATION_CANCELLED,
        MAV_MISSION_DENIED,
        MAV_MISSION_INVALID_SEQUENCE,
    ];

    fn mission_type(t: u8) -> MavMissionType {
        match t {
            0 => MavMissionType::MAV_MISSION_TYPE_MISSION,
            1 => MavMissionType::MAV_MISSION_TYPE_FENCE,
            2 => MavMissionType::MAV_MISSION_TYPE_RALLY,
            _ => MavMissionType::MAV_MISSION_TYPE_ALL,
        }
    }

    fn item(seq: u16, kind: u8) -> MissionItem {
        match kind {
            0 => MissionItem {
                command: MavCmd::MAV_CMD_DO_SET_SERVO,
                ..wp(seq, 1.0, 1.0, -1.0)
            },
            1 => MissionItem {
                frame: MavFrame::MAV_FRAME_BODY_FRD,
                ..wp(seq, 1.0, 1.0, -1.0)
            },
            2 => wp(seq, 500.0, 1.0, -1.0), // the validator refuses it
            3 => global(seq, 39.95, -75.19, 2.0),
            _ => wp(seq, seq as f64, kind as f64, -1.0),
        }
    }

    /// A GCS that answers every request, over a channel that drops, duplicates and
    /// reorders messages in both directions as `fates` says.
    fn lossy_upload(
        n: u16,
        fates: &[u8],
        noise: &[u8],
    ) -> (bool, MissionService, Vec<MissionItem>) {
        let mut now = Instant::now();
        let mut s = with_a(now);
        let items: Vec<_> = (0..n)
            .map(|i| wp(i, i as f64 + 0.25, -(i as f64), -1.0))
            .collect();
        let mut fate = fates.iter().cycle();
        let mut noise = noise.iter().cycle();
        // Returns the messages that survive the channel, in delivery order.
        let mut channel = |msgs: Vec<MavMessage>| -> Vec<MavMessage> {
            let mut out = Vec::new();
            for m in msgs {
                match fate.next().copied().unwrap_or(0) % 8 {
                    0 => {} // dropped
                    1 => {
                        out.push(m.clone());
                        out.push(m)
                    } // duplicated
                    2 => out.insert(0, m), // reordered
                    _ => out.push(m),
                }
            }
            out
        };
        let mut to_vehicle = vec![count(n)];
        let mut gcs_done = None;
        let mut last_sent = count(n);
        let mut quiet = 0;
        let mut gcs_retries = 0;
        for _ in 0..400 {
            let mut to_gcs = Vec::new();
            for m in channel(std::mem::take(&mut to_vehicle)) {
                to_gcs.extend(s.handle(now, GCS, &m));
            }
            // The other GCS chatters meanwhile.
            let k = *noise.next().unwrap_or(&0);
            let other = match k % 6 {
                0 => Some(item_int(&wp(k as u16 % 4, 1.0, 1.0, -1.0))),
                1 => Some(request_list(MISSION)),
                2 => Some(request_int(k as u16 % 4)),
                3 => Some(gcs_ack(MAV_MISSION_OPERATION_CANCELLED)),
                _ => None,
            };
            if let Some(m) = other {
                s.handle(now, OTHER_GCS, &m);
            }
            now += Duration::from_millis(50);
            to_gcs.extend(s.poll(now).into_iter().map(|(h, m)| {
                assert_eq!(h.system_id, 255);
                m
            }));
            let mut heard = false;
            for m in channel(to_gcs) {
                heard = true;
                match m {
                    MavMessage::MISSION_REQUEST_INT(r) if gcs_done.is_none() => {
                        if let Some(it) = items.get(r.seq as usize) {
                            last_sent = item_int(it);
                            to_vehicle.push(last_sent.clone());
                        }
                    }
                    MavMessage::MISSION_ACK(a) if gcs_done.is_none() => gcs_done = Some(a.mavtype),
                    _ => {}
                }
            }
            if gcs_done.is_some() {
                break;
            }
            quiet = if heard { 0 } else { quiet + 1 };
            if quiet * 50 >= 1500 {
                if gcs_retries == 5 {
                    break;
                }
                gcs_retries += 1;
                quiet = 0;
                to_vehicle.push(last_sent.clone());
            }
        }
        let accepted = s.counters().uploads_accepted == 2;
        (accepted, s, items)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn random_traffic_never_panics_and_keeps_the_old_mission(
            events in proptest::collection::vec(ev(), 0..80)
        ) {
            let mut now = Instant::now();
            let mut s = with_a(now);
            for e in events {
                let before: Vec<MissionItem> = s.mission().to_vec();
                let peer = |p: bool| if p { GCS } else { OTHER_GCS };
                let (replies, is_item) = match e {
                    Ev::Count(p, n, t) => (s.handle(now, peer(p), &count_typed(n, mission_type(t))), false),
                    Ev::Item(p, seq, legacy, kind) => {
                        let it = item(seq, kind);
                        let m = if legacy { item_legacy(&it) } else { item_int(&it) };
                        (s.handle(now, peer(p), &m), true)
                    }
                    Ev::Ack(p, r) => {
                        let mavtype = RESULTS[r as usize % RESULTS.len()];
                        let m = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                            target_system: 1, target_component: 1, mavtype,
                            mission_type: MISSION, opaque_id: 0,
                        });
                        (s.handle(now, peer(p), &m), false)
                    }
                    Ev::Clear(p, t) => (s.handle(now, peer(p), &clear_all(mission_type(t))), false),
                    Ev::List(p, t) => (s.handle(now, peer(p), &request_list(mission_type(t))), false),
                    Ev::Request(p, seq, legacy) => {
                        let m = if legacy { request_legacy(seq) } else { request_int(seq) };
                        (s.handle(now, peer(p), &m), false)
                    }
                    Ev::SetCurrent(seq) => {
                        let m = MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
                            seq, target_system: 1, target_component: 1,
                        });
                        (s.handle(now, GCS, &m), false)
                    }
                    Ev::WrongTarget(n) => {
                        let r = s.handle(now, GCS, &MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                            count: n, target_system: 2, target_component: 1,
                            mission_type: MISSION, opaque_id: 0,
                        }));
                        prop_assert!(r.is_empty());
                        (r, false)
                    }
                    Ev::Wait(ms) => {
                        now += Duration::from_millis(ms as u64);
                        (s.poll(now).into_iter().map(|(_, m)| m).collect(), false)
                    }
                };
                let accepted = replies.iter().any(|m| matches!(m,
                    MavMessage::MISSION_ACK(a) if a.mavtype == MAV_MISSION_ACCEPTED));
                let changed = !same_positions(&before, s.mission()) ;
                if changed {
                    // Only a completed, validated upload or a clear replaces the mission.
                    prop_assert!(accepted, "mission changed without ACCEPTED: {replies:?}");
                    let new = s.take_new_mission();
                    prop_assert!(new.is_some());
                    prop_assert!(same_positions(&new.unwrap(), s.mission()));
                    if is_item {
                        prop_assert!(!s.mission().is_empty());
                    }
                }
                for it in s.mission() {
                    prop_assert!(check_item(it).is_ok());
                    prop_assert!(it.x.abs() <= 100.0);
                }
                for (i, it) in s.mission().iter().enumerate() {
                    prop_assert_eq!(it.seq as usize, i);
                }
                prop_assert!(s.current() as usize <= s.mission().len().max(1));
            }
        }

        #[test]
        fn lossy_reordering_link_uploads_whole_or_not_at_all(
            n in 1u16..8,
            fates in proptest::collection::vec(any::<u8>(), 1..64),
            noise in proptest::collection::vec(any::<u8>(), 1..16),
        ) {
            let (accepted, s, items) = lossy_upload(n, &fates, &noise);
            if accepted {
                prop_assert!(same_positions(s.mission(), &items));
            } else {
                prop_assert!(same_positions(s.mission(), &mission_a()));
            }
        }

        #[test]
        fn clean_link_always_uploads(n in 1u16..20, noise in proptest::collection::vec(any::<u8>(), 1..16)) {
            let (accepted, s, items) = lossy_upload(n, &[7], &noise);
            prop_assert!(accepted);
            prop_assert!(same_positions(s.mission(), &items));
        }
    }
}

// ---- geofences (MAV_MISSION_TYPE_FENCE) --------------------------------------------------------

const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
const POLY_EXCL: MavCmd = MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION;
const POLY_INCL: MavCmd = MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION;
const CIRCLE_EXCL: MavCmd = MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION;

fn context() -> super::super::mission_items::ItemContext {
    super::super::mission_items::ItemContext {
        world: crate::world::World {
            bounds: crate::world::Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]),
            blocks: Vec::new(),
        },
        origin: crate::geo::GeoOrigin {
            lat: 47.0,
            lon: 8.0,
            alt: 400.0,
        },
        home: nalgebra::Vector3::new(1.0, 1.0, 0.0),
        inflation: 0.3,
        default_speed: 1.0,
    }
}

/// The vehicle's service: missions as in [`service`], fences checked as `serve` checks them.
fn fence_service() -> MissionService {
    let ctx = context();
    service().with_fence(Box::new(move |items: &[MissionItem]| {
        super::super::mission_items::fence_from_items(items, &ctx)
            .map(|_| ())
            .map_err(|e| MissionRejection::new(e.result(), e.to_string()))
    }))
}

fn fence_item(seq: u16, command: MavCmd, frame: MavFrame, p1: f32, x: f64, y: f64) -> MissionItem {
    MissionItem {
        seq,
        frame,
        command,
        current: false,
        autocontinue: false,
        params: [p1, 0.0, 0.0, 0.0],
        x,
        y,
        z: 0.0,
    }
}

/// A global exclusion square (lat/lon about the origin) and a local NED circle.
fn fence_a() -> Vec<MissionItem> {
    let ll = |e: f64, n: f64| {
        let g = crate::geo::enu_to_global(&context().origin, &nalgebra::Vector3::new(e, n, 0.0));
        // As MISSION_ITEM_INT carries them (degE7).
        let e7 = |d: f64| crate::geo::from_e7(crate::geo::to_e7(d));
        (e7(g.lat), e7(g.lon))
    };
    let g = MavFrame::MAV_FRAME_GLOBAL_INT;
    let mut v: Vec<MissionItem> = [(4.0, 4.0), (6.0, 4.0), (6.0, 6.0), (4.0, 6.0)]
        .iter()
        .enumerate()
        .map(|(i, &(e, n))| {
            let (lat, lon) = ll(e, n);
            fence_item(i as u16, POLY_EXCL, g, 4.0, lat, lon)
        })
        .collect();
    // NED: x north 8, y east 2 → ENU (2, 8).
    v.push(fence_item(
        4,
        CIRCLE_EXCL,
        MavFrame::MAV_FRAME_LOCAL_NED,
        0.5,
        8.0,
        2.0,
    ));
    v
}

fn typed(mut m: MavMessage, ty: MavMissionType) -> MavMessage {
    match &mut m {
        MavMessage::MISSION_ITEM_INT(d) => d.mission_type = ty,
        MavMessage::MISSION_ITEM(d) => d.mission_type = ty,
        MavMessage::MISSION_REQUEST_INT(d) => d.mission_type = ty,
        MavMessage::MISSION_ACK(d) => d.mission_type = ty,
        _ => {}
    }
    m
}

/// Upload `items` as a fence from `GCS`; every request must be for the fence. The final
/// replies.
fn upload_fence(s: &mut MissionService, t: Instant, items: &[MissionItem]) -> Vec<MavMessage> {
    let mut r = s.handle(t, GCS, &count_typed(items.len() as u16, FENCE));
    for it in items {
        match r.first() {
            Some(MavMessage::MISSION_REQUEST_INT(q)) => {
                assert_eq!((q.seq, q.mission_type), (it.seq, FENCE));
            }
            _ => return r,
        }
        r = s.handle(t, GCS, &typed(item_int(it), FENCE));
    }
    r
}

fn with_fence_a(t: Instant) -> MissionService {
    let mut s = fence_service();
    let r = upload(&mut s, t, &mission_a());
    assert_eq!(acked(&r).mavtype, MAV_MISSION_ACCEPTED);
    s.take_new_mission().unwrap();
    let r = upload_fence(&mut s, t, &fence_a());
    let ack = acked(&r);
    assert_eq!(
        (ack.mavtype, ack.mission_type),
        (MAV_MISSION_ACCEPTED, FENCE)
    );
    assert_eq!(ack.opaque_id, s.fence_id());
    s
}

#[test]
fn fence_upload_is_stored_apart_from_the_mission_and_downloads_back() {
    let t = Instant::now();
    let mut s = with_fence_a(t);
    assert_ne!(s.fence_id(), 0);
    assert!(same_positions(s.fence(), &fence_a()));
    assert!(
        same_positions(s.mission(), &mission_a()),
        "the mission is untouched"
    );
    assert!(s.take_new_mission().is_none());
    let new = s.take_new_fence().unwrap();
    assert!(same_positions(&new, &fence_a()));
    assert!(s.take_new_fence().is_none());
    let mc = s.mission_current();
    assert_eq!((mc.fence_id, mc.mission_id), (s.fence_id(), s.opaque_id()));
    // The zones as `serve` turns them into the map frame (lat/lon through the origin).
    let fence = super::super::mission_items::fence_from_items(&new, &context()).unwrap();
    assert_eq!(fence.zones.len(), 2);
    assert!(!fence.allows([5.0, 5.0]) && fence.allows([3.0, 5.0]));
    assert!(
        !fence.allows([2.0, 8.2]) && fence.allows([2.0, 8.6]),
        "NED circle at E2 N8"
    );
    // Download: the fence's count and id, its items tagged as fence items.
    let r = s.handle(t, GCS, &request_list(FENCE));
    let MavMessage::MISSION_COUNT(c) = &r[0] else {
        panic!("{r:?}")
    };
    assert_eq!(
        (c.count, c.mission_type, c.opaque_id),
        (5, FENCE, s.fence_id())
    );
    let mut back = Vec::new();
    for seq in 0..5 {
        let r = s.handle(t, GCS, &typed(request_int(seq), FENCE));
        let MavMessage::MISSION_ITEM_INT(d) = &r[0] else {
            panic!("{r:?}")
        };
        assert_eq!(d.mission_type, FENCE);
        assert_eq!(d.current, 0);
        back.push(MissionItem::from_item_int(d));
    }
    assert!(same_positions(&back, &fence_a()));
    assert!(s
        .handle(t, GCS, &typed(gcs_ack(MAV_MISSION_ACCEPTED), FENCE))
        .is_empty());
    assert_eq!(s.counters().downloads_completed, 1);
    // The mission still downloads as the mission.
    let r = s.handle(t, GCS, &request_list(MISSION));
    let MavMessage::MISSION_COUNT(c) = &r[0] else {
        panic!("{r:?}")
    };
    assert_eq!((c.count, c.mission_type), (3, MISSION));
}

#[test]
fn fence_clear_and_clear_all() {
    let t = Instant::now();
    let mut s = with_fence_a(t);
    s.take_new_fence();
    let ack = acked(&s.handle(t, GCS, &clear_all(FENCE)));
    assert_eq!(
        (ack.mavtype, ack.mission_type),
        (MAV_MISSION_ACCEPTED, FENCE)
    );
    assert!(s.fence().is_empty());
    assert_eq!(s.fence_id(), 0);
    assert_eq!(s.take_new_fence(), Some(Vec::new()));
    assert!(
        same_positions(s.mission(), &mission_a()),
        "a fence clear keeps the mission"
    );
    assert!(s.take_new_mission().is_none());
    // MAV_MISSION_TYPE_ALL clears both.
    upload_fence(&mut s, t, &fence_a());
    s.take_new_fence();
    let ack = acked(&s.handle(t, GCS, &clear_all(MavMissionType::MAV_MISSION_TYPE_ALL)));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert!(s.fence().is_empty() && s.mission().is_empty());
    assert_eq!(s.take_new_fence(), Some(Vec::new()));
    assert_eq!(s.take_new_mission(), Some(Vec::new()));
    // An upload of zero fence items is a clear too.
    upload_fence(&mut s, t, &fence_a());
    let ack = acked(&s.handle(t, GCS, &count_typed(0, FENCE)));
    assert_eq!(ack.mavtype, MAV_MISSION_ACCEPTED);
    assert!(s.fence().is_empty());
}

#[test]
fn malformed_fences_are_refused_with_a_reason_and_the_old_fence_kept() {
    let t = Instant::now();
    let g = MavFrame::MAV_FRAME_LOCAL_ENU;
    let square = |cmd: MavCmd, n: f32| -> Vec<MissionItem> {
        [(1.0, 1.0), (3.0, 1.0), (3.0, 3.0), (1.0, 3.0)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| fence_item(i as u16, cmd, g, n, x, y))
            .collect()
    };
    let renumber = |mut v: Vec<MissionItem>| {
        for (i, it) in v.iter_mut().enumerate() {
            it.seq = i as u16;
        }
        v
    };
    let mut two = square(POLY_EXCL, 2.0);
    two.truncate(2);
    let mut short = square(POLY_EXCL, 4.0);
    short.truncate(3);
    short.push(fence_item(3, CIRCLE_EXCL, g, 1.0, 5.0, 5.0));
    let mut mixed_count = square(POLY_EXCL, 4.0);
    mixed_count[2].params[0] = 3.0;
    let mut mixed_kind = square(POLY_EXCL, 4.0);
    mixed_kind[3].command = POLY_INCL;
    let mut bow_tie = square(POLY_INCL, 4.0);
    bow_tie.swap(1, 2);
    let bow_tie = renumber(bow_tie);
    let mut body = square(POLY_EXCL, 4.0);
    body[1].frame = MavFrame::MAV_FRAME_BODY_FRD;
    let mut mission_frame = square(POLY_EXCL, 4.0);
    mission_frame[0].frame = MavFrame::MAV_FRAME_MISSION;
    let mut nan = square(POLY_EXCL, 4.0);
    nan[2].y = f64::NAN;
    let zero_radius = vec![fence_item(0, CIRCLE_EXCL, g, 0.0, 5.0, 5.0)];
    let negative_radius = vec![fence_item(0, CIRCLE_EXCL, g, -2.0, 5.0, 5.0)];
    let waypoint = vec![wp(0, 1.0, 1.0, -1.0)];
    let cases: Vec<(&str, Vec<MissionItem>, MavMissionResult, &str)> = vec![
        (
            "2 vertices",
            two,
            MAV_MISSION_INVALID_PARAM1,
            "vertex count >= 3",
        ),
        (
            "cut short",
            short,
            MAV_MISSION_INVALID_PARAM1,
            "consecutive",
        ),
        (
            "counts differ",
            mixed_count,
            MAV_MISSION_INVALID_PARAM1,
            "one count",
        ),
        (
            "kinds differ",
            mixed_kind,
            MAV_MISSION_INVALID_PARAM1,
            "consecutive",
        ),
        (
            "out of order",
            bow_tie,
            MAV_MISSION_INVALID,
            "intersects itself",
        ),
        (
            "body frame",
            body,
            MAV_MISSION_UNSUPPORTED_FRAME,
            "not supported",
        ),
        (
            "mission frame",
            mission_frame,
            MAV_MISSION_UNSUPPORTED_FRAME,
            "not supported",
        ),
        ("NaN", nan, MAV_MISSION_INVALID_PARAM6_Y, "not valid"),
        (
            "zero radius",
            zero_radius,
            MAV_MISSION_INVALID_PARAM1,
            "radius",
        ),
        (
            "negative radius",
            negative_radius,
            MAV_MISSION_INVALID_PARAM1,
            "radius",
        ),
        (
            "a waypoint",
            waypoint,
            MAV_MISSION_UNSUPPORTED,
            "not a fence item",
        ),
    ];
    let mut s = with_fence_a(t);
    s.take_new_fence();
    let id = s.fence_id();
    for (name, items, result, why) in cases {
        // NaN survives only the float message; the others go as MISSION_ITEM_INT.
        let legacy = items
            .iter()
            .any(|it| !it.x.is_finite() || !it.y.is_finite());
        let mut r = s.handle(t, GCS, &count_typed(items.len() as u16, FENCE));
        for it in &items {
            if !matches!(
                r.first(),
                Some(MavMessage::MISSION_REQUEST_INT(_) | MavMessage::MISSION_REQUEST(_))
            ) {
                break;
            }
            let m = if legacy {
                item_legacy(it)
            } else {
                item_int(it)
            };
            r = s.handle(t, GCS, &typed(m, FENCE));
        }
        let ack = acked(&r);
        assert_eq!(
            (ack.mavtype, ack.mission_type),
            (result, FENCE),
            "{name}: {r:?}"
        );
        let said = text(&r);
        assert!(said.starts_with("Fence rejected"), "{name}: {said}");
        assert!(said.contains(why), "{name}: {said:?} does not say {why:?}");
        assert!(
            same_positions(s.fence(), &fence_a()),
            "{name}: the old fence is kept"
        );
        assert_eq!(s.fence_id(), id);
        assert!(s.take_new_fence().is_none(), "{name}");
        assert!(!s.upload_in_progress(), "{name}");
    }
    assert!(same_positions(s.mission(), &mission_a()));
}

#[test]
fn fence_uploads_share_the_retries_timeouts_and_one_upload_rule() {
    let t = Instant::now();
    let mut s = with_fence_a(t);
    s.take_new_fence();
    let mut items = fence_a();
    items[4].params[0] = 0.7; // a different fence
    assert_eq!(
        requested(&s.handle(t, GCS, &count_typed(5, FENCE))),
        (0, false)
    );
    s.handle(t, GCS, &typed(item_int(&items[0]), FENCE));
    // Another GCS is denied meanwhile, whatever the plan type.
    let ack = acked(&s.handle(t, OTHER_GCS, &count(2)));
    assert_eq!(ack.mavtype, MAV_MISSION_DENIED);
    // A mission item in the middle of a fence upload is not part of it.
    assert!(s.handle(t, GCS, &item_int(&mission_a()[1])).is_empty());
    // Silent: re-requested as fence items, then given up with a fence ACK.
    for k in 1..=MAX_RETRIES {
        let out = s.poll(t + ITEM_TIMEOUT * k);
        assert_eq!(out.len(), 1, "{out:?}");
        let MavMessage::MISSION_REQUEST_INT(q) = &out[0].1 else {
            panic!("{out:?}")
        };
        assert_eq!((q.seq, q.mission_type), (1, FENCE));
    }
    let out = s.poll(t + ITEM_TIMEOUT * (MAX_RETRIES + 1));
    let MavMessage::MISSION_ACK(a) = &out[0].1 else {
        panic!("{out:?}")
    };
    assert_eq!(
        (a.mavtype, a.mission_type),
        (MAV_MISSION_OPERATION_CANCELLED, FENCE)
    );
    assert!(text(&out.iter().map(|o| o.1.clone()).collect::<Vec<_>>()).contains("fence upload"));
    assert!(
        same_positions(s.fence(), &fence_a()),
        "partial upload: nothing lost"
    );
    assert!(s.take_new_fence().is_none());
    // A complete upload after that replaces it.
    let r = upload_fence(&mut s, t, &items);
    assert_eq!(acked(&r).mavtype, MAV_MISSION_ACCEPTED);
    assert_ne!(s.fence_id(), 0);
    assert!(same_positions(s.fence(), &items));
    // A GCS cancel mid-fence-upload keeps it too.
    s.handle(t, GCS, &count_typed(5, FENCE));
    s.handle(
        t,
        GCS,
        &typed(gcs_ack(MAV_MISSION_OPERATION_CANCELLED), FENCE),
    );
    assert!(!s.upload_in_progress());
    assert!(same_positions(s.fence(), &items));
}
