//! The upload client fed messages by hand and by a real `MissionService`, on a made-up clock:
//! the happy path, legacy requests, timeouts and retries, NACKs with and without a reason, and
//! messages that are not for it.

use super::*;
use crate::gcs::mission_service::{MissionRejection, MissionService};
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavSeverity, MISSION_ACK_DATA, MISSION_REQUEST_DATA,
    MISSION_REQUEST_INT_DATA, STATUSTEXT_DATA,
};

const VEHICLE: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

fn items(n: u16) -> Vec<MissionItem> {
    (0..n)
        .map(|i| MissionItem {
            seq: i,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            current: false,
            autocontinue: true,
            params: [0.0; 4],
            x: i as f64,
            y: 1.0,
            z: -1.0,
        })
        .collect()
}

fn cfg() -> UploadConfig {
    UploadConfig {
        timeout: Duration::from_millis(100),
        retries: 2,
        ..UploadConfig::default()
    }
}

fn request(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: GCS_SYSTEM,
        target_component: GCS_COMPONENT,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

fn ack(result: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: GCS_SYSTEM,
        target_component: GCS_COMPONENT,
        mavtype: result,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0x1234,
    })
}

fn text(id: u16, chunk: u8, s: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_ERROR,
        text: s.into(),
        id,
        chunk_seq: chunk,
    })
}

fn sent_item(next: Next) -> u16 {
    match next {
        Next::Send(MavMessage::MISSION_ITEM_INT(i)) => i.seq,
        n => panic!("expected an item, got {n:?}"),
    }
}

#[test]
fn answers_each_request_and_finishes_on_the_ack() {
    let t0 = Instant::now();
    let (mut c, first) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(3),
        cfg(),
        t0,
    );
    match first {
        MavMessage::MISSION_COUNT(m) => assert_eq!((m.count, m.target_system), (3, 1)),
        m => panic!("{m:?}"),
    }
    for seq in 0..3 {
        assert_eq!(sent_item(c.handle(t0, &VEHICLE, &request(seq))), seq);
    }
    let done = c.handle(
        t0 + Duration::from_millis(7),
        &VEHICLE,
        &ack(MavMissionResult::MAV_MISSION_ACCEPTED),
    );
    match done {
        Next::Done(o) => {
            assert_eq!((o.items, o.opaque_id, o.resends), (3, 0x1234, 0));
            assert_eq!(o.elapsed, Duration::from_millis(7));
        }
        n => panic!("{n:?}"),
    }
}

#[test]
fn a_legacy_request_gets_an_item_int() {
    let t0 = Instant::now();
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(2),
        cfg(),
        t0,
    );
    let legacy = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq: 1,
        target_system: GCS_SYSTEM,
        target_component: GCS_COMPONENT,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    assert_eq!(sent_item(c.handle(t0, &VEHICLE, &legacy)), 1);
}

#[test]
fn silence_resends_the_last_message_then_gives_up_saying_what_it_waited_for() {
    let t0 = Instant::now();
    let ms = |n| t0 + Duration::from_millis(n);
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(2),
        cfg(),
        t0,
    );
    assert!(matches!(c.poll(ms(99)), Next::Wait));
    assert!(matches!(
        c.poll(ms(100)),
        Next::Send(MavMessage::MISSION_COUNT(_))
    ));
    assert!(matches!(c.poll(ms(150)), Next::Wait));
    // An answer restarts the timer and the tries for the new message.
    assert_eq!(sent_item(c.handle(ms(150), &VEHICLE, &request(0))), 0);
    assert_eq!(c.tries(), 1);
    assert_eq!(sent_item(c.poll(ms(250))), 0);
    assert_eq!(sent_item(c.poll(ms(350))), 0);
    match c.poll(ms(450)) {
        Next::Failed(Failure::Timeout {
            waiting_for,
            tries,
            timeout,
        }) => {
            assert_eq!(waiting_for, "the request for item 1");
            assert_eq!((tries, timeout), (3, Duration::from_millis(100)));
        }
        n => panic!("{n:?}"),
    }
    // Waiting for the ACK after the last item, and for the first request.
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(1),
        cfg(),
        t0,
    );
    c.handle(t0, &VEHICLE, &request(0));
    let waited = (1..=3).map(|k| c.poll(ms(100 * k))).last().unwrap();
    assert!(
        matches!(waited, Next::Failed(Failure::Timeout { ref waiting_for, .. }) if waiting_for == "the MISSION_ACK"),
        "{waited:?}"
    );
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(1),
        cfg(),
        t0,
    );
    let waited = (1..=3).map(|k| c.poll(ms(100 * k))).last().unwrap();
    assert!(
        matches!(waited, Next::Failed(Failure::Timeout { ref waiting_for, tries: 3, .. }) if waiting_for == "the first item request"),
        "{waited:?}"
    );
}

#[test]
fn a_nack_fails_with_the_reason_sent_before_or_after_it() {
    let t0 = Instant::now();
    let nack = ack(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
    // Reason first (one whole text), then the ACK: at once.
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(2),
        cfg(),
        t0,
    );
    c.handle(t0, &VEHICLE, &text(0, 0, "item 1 is inside block 3"));
    match c.handle(t0, &VEHICLE, &nack) {
        Next::Failed(Failure::Rejected { result, reason }) => {
            assert_eq!(result, MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
            assert_eq!(reason.as_deref(), Some("item 1 is inside block 3"));
        }
        n => panic!("{n:?}"),
    }
    // ACK first: wait for the text, which may come in chunks (and from another component).
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(2),
        cfg(),
        t0,
    );
    assert!(matches!(c.handle(t0, &VEHICLE, &nack), Next::Wait));
    assert!(
        matches!(c.handle(t0, &VEHICLE, &request(0)), Next::Wait),
        "no more items"
    );
    let long = "a".repeat(50);
    assert!(matches!(
        c.handle(t0, &VEHICLE, &text(7, 0, &long)),
        Next::Wait
    ));
    match c.handle(t0, &VEHICLE, &text(7, 1, "bc")) {
        Next::Failed(Failure::Rejected { reason, .. }) => {
            assert_eq!(reason, Some(format!("{long}bc")))
        }
        n => panic!("{n:?}"),
    }
    // No text within REASON_WAIT: the result alone.
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(2),
        cfg(),
        t0,
    );
    c.handle(t0, &VEHICLE, &nack);
    assert!(matches!(c.poll(t0 + REASON_WAIT / 2), Next::Wait));
    match c.poll(t0 + REASON_WAIT) {
        Next::Failed(Failure::Rejected { reason: None, .. }) => {}
        n => panic!("{n:?}"),
    }
}

#[test]
fn ignores_what_is_not_for_this_upload() {
    let t0 = Instant::now();
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        &items(2),
        cfg(),
        t0,
    );
    let other = MavHeader {
        system_id: 2,
        ..VEHICLE
    };
    assert!(matches!(c.handle(t0, &other, &request(0)), Next::Wait));
    let mut to_qgc = request(0);
    if let MavMessage::MISSION_REQUEST_INT(r) = &mut to_qgc {
        r.target_component = 191;
    }
    assert!(matches!(c.handle(t0, &VEHICLE, &to_qgc), Next::Wait));
    let mut fence = request(0);
    if let MavMessage::MISSION_REQUEST_INT(r) = &mut fence {
        r.mission_type = MavMissionType::MAV_MISSION_TYPE_FENCE;
    }
    assert!(matches!(c.handle(t0, &VEHICLE, &fence), Next::Wait));
    // An accepted ACK before the last item went out is a previous upload's.
    assert!(matches!(
        c.handle(t0, &VEHICLE, &ack(MavMissionResult::MAV_MISSION_ACCEPTED)),
        Next::Wait
    ));
    assert_eq!(sent_item(c.handle(t0, &VEHICLE, &request(0))), 0);
    // A request beyond the mission ends the upload.
    match c.handle(t0, &VEHICLE, &request(5)) {
        Next::Failed(Failure::BadRequest { seq: 5, count: 2 }) => {}
        n => panic!("{n:?}"),
    }
    // An empty mission is done at the first accepted ACK.
    let (mut c, _) = MissionClient::start(MavMissionType::MAV_MISSION_TYPE_MISSION, &[], cfg(), t0);
    assert!(matches!(
        c.handle(t0, &VEHICLE, &ack(MavMissionResult::MAV_MISSION_ACCEPTED)),
        Next::Done(_)
    ));
}

/// Client and vehicle talking to each other on a made-up clock, losing what `lose` says.
fn converse(
    svc: &mut MissionService,
    mission_type: MavMissionType,
    items: &[MissionItem],
    cfg: UploadConfig,
    mut lose: impl FnMut(usize, &MavMessage) -> bool,
) -> Result<UploadOutcome, Failure> {
    let gcs = MavHeader {
        system_id: GCS_SYSTEM as u32,
        component_id: GCS_COMPONENT,
        sequence: 0,
    };
    let t0 = Instant::now();
    let (mut c, first) = MissionClient::start(mission_type, items, cfg, t0);
    let mut to_vehicle = vec![first];
    let mut n = 0;
    for tick in 0..10_000u64 {
        let now = t0 + Duration::from_millis(10 * tick);
        let mut to_gcs = Vec::new();
        for m in to_vehicle.drain(..) {
            n += 1;
            if !lose(n, &m) {
                to_gcs.extend(svc.handle(now, gcs, &m));
            }
        }
        to_gcs.extend(svc.poll(now).into_iter().map(|(_, m)| m));
        for m in &to_gcs {
            n += 1;
            if lose(n, m) {
                continue;
            }
            match c.handle(now, &VEHICLE, m) {
                Next::Send(m) => to_vehicle.push(m),
                Next::Wait => {}
                Next::Done(o) => return Ok(o),
                Next::Failed(f) => return Err(f),
            }
        }
        match c.poll(now) {
            Next::Send(m) => to_vehicle.push(m),
            Next::Wait => {}
            Next::Done(o) => return Ok(o),
            Next::Failed(f) => return Err(f),
        }
    }
    panic!("no end after 100 s");
}

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

#[test]
fn uploads_to_a_mission_service_through_losses() {
    let mut svc = MissionService::new(Box::new(|_: &[MissionItem]| Ok(())));
    let out = converse(&mut svc, MISSION, &items(6), cfg(), |_, _| false).unwrap();
    assert_eq!((out.items, out.resends), (6, 0));
    assert_eq!(svc.mission().len(), 6);
    assert_eq!(svc.opaque_id(), out.opaque_id);
    // The count lost: the client resends it.
    let mut svc = MissionService::new(Box::new(|_: &[MissionItem]| Ok(())));
    let out = converse(&mut svc, MISSION, &items(4), cfg(), |n, _| n == 1).unwrap();
    assert_eq!(out.resends, 1);
    assert_eq!(svc.mission().len(), 4);
    // Every third message lost, both ways.
    let mut svc = MissionService::new(Box::new(|_: &[MissionItem]| Ok(())))
        .with_timeouts(Duration::from_millis(250), 20);
    let lossy = UploadConfig {
        retries: 20,
        ..cfg()
    };
    let out = converse(&mut svc, MISSION, &items(5), lossy, |n, _| n % 3 == 0);
    assert!(out.is_ok(), "{out:?}");
    assert_eq!(svc.mission().len(), 5);
    // A validator's refusal reaches the client with its reason.
    let mut svc = MissionService::new(Box::new(|_: &[MissionItem]| {
        Err(MissionRejection::new(
            MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
            "item 2 is inside block 3 of the map",
        ))
    }));
    match converse(&mut svc, MISSION, &items(3), cfg(), |_, _| false) {
        Err(Failure::Rejected { result, reason }) => {
            assert_eq!(result, MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
            assert!(reason.unwrap().contains("inside block 3"));
        }
        r => panic!("{r:?}"),
    }
    assert!(svc.mission().is_empty());
}

/// The same machinery uploads a fence and rally points: each in its own plan slot, with its own
/// ACK, the items carrying their type; the mission is left alone.
#[test]
fn uploads_a_fence_and_rally_points_in_their_own_slots() {
    let ok = || Box::new(|_: &[MissionItem]| Ok(())) as crate::gcs::mission_service::Validator;
    let mut svc = MissionService::new(ok()).with_fence(ok()).with_rally(ok());
    let fence: Vec<MissionItem> = (0..3)
        .map(|i| MissionItem {
            seq: i,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            command: MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
            current: false,
            autocontinue: false,
            params: [3.0, 0.0, 0.0, 0.0],
            x: 47.0 + 1e-4 * f64::from(i % 2),
            y: 8.0 + 1e-4 * f64::from(i / 2),
            z: 0.0,
        })
        .collect();
    let rally = [MissionItem {
        seq: 0,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        command: MavCmd::MAV_CMD_NAV_RALLY_POINT,
        current: false,
        autocontinue: false,
        params: [0.0; 4],
        x: 47.0,
        y: 8.0,
        z: 5.0,
    }];
    let out = converse(
        &mut svc,
        MavMissionType::MAV_MISSION_TYPE_FENCE,
        &fence,
        cfg(),
        |_, m| {
            if let MavMessage::MISSION_ITEM_INT(d) = m {
                assert_eq!(d.mission_type, MavMissionType::MAV_MISSION_TYPE_FENCE);
            }
            false
        },
    )
    .unwrap();
    assert_eq!(out.mission_type, MavMissionType::MAV_MISSION_TYPE_FENCE);
    assert_eq!(out.items, 3);
    assert_eq!(svc.fence().len(), 3);
    for (got, sent) in svc.fence().iter().zip(&fence) {
        assert_eq!((got.command, got.params[0]), (sent.command, 3.0));
        assert!((got.x - sent.x).abs() < 1e-7 && (got.y - sent.y).abs() < 1e-7);
    }
    let out = converse(
        &mut svc,
        MavMissionType::MAV_MISSION_TYPE_RALLY,
        &rally,
        cfg(),
        |_, _| false,
    )
    .unwrap();
    assert_eq!(out.mission_type, MavMissionType::MAV_MISSION_TYPE_RALLY);
    assert_eq!(svc.rally(), &rally[..]);
    assert!(svc.mission().is_empty());
    assert_eq!(svc.fence().len(), 3);
    // A fence upload ignores the ACK of another type (a mission's): it is not its own.
    let (mut c, _) = MissionClient::start(
        MavMissionType::MAV_MISSION_TYPE_FENCE,
        &[],
        cfg(),
        Instant::now(),
    );
    assert!(matches!(
        c.handle(
            Instant::now(),
            &VEHICLE,
            &ack(MavMissionResult::MAV_MISSION_ACCEPTED)
        ),
        Next::Wait
    ));
}
