//! Issue 16's scenario from outside, through the real binaries: QGroundControl's own test plan
//! `simple_square.plan` (tests/fixtures/qgc/, provenance in PROVENANCE.md) over the outdoor
//! field `tests/fixtures/field/field.json`, uploaded with `quadpilot upload` to a running
//! `quadpilot serve --speedup 50`, armed and started by pymavlink (tests/py/gcs_field_square.py).
//!
//! Fails if planning starves the vehicle (its watchdog acts), if the idle disarm fires between
//! the arm and the start, if the vehicle does not take off and fly the square around the block,
//! or if any MISSION_ITEM_REACHED comes out of order or when the vehicle is not at the item.

mod common;

use common::{fly_plan_over_field, root, run, upload_and_fly, Proc};
use std::time::Duration;

#[test]
fn qgcs_simple_square_over_an_outdoor_field_is_flown_and_reached_honestly() {
    let field = "tests/fixtures/field/field.json";
    let plan = root().join("tests/fixtures/qgc/simple_square.plan");
    fly_plan_over_field(field, &plan);
}

/// Issue 16 item 7: QGroundControl's PX4 multicopter test plan `PX4SITL-PX4-MultiRotor.plan`
/// (takeoff, waypoints 2–3 km out in relative, AMSL and terrain-mode altitudes,
/// DO_CHANGE_SPEED, DO_SET_ROI_LOCATION, a 30 s NAV_LOITER_TIME, land) over the 6.2 km field
/// made for it (`tests/fixtures/field/field_6km.json`). As QGC saved it without terrain data,
/// two items have no altitude: `quadpilot upload` refuses it naming item 5; with
/// `--terrain-amsl` (the field is flat at its origin's altitude) it uploads, and pymavlink
/// (tests/py/gcs_field_multirotor.py) flies it to the landing: every item reached in order and
/// there, the loiter held, the heading on the ROI, the buildings avoided. The 30 s of the
/// loiter and the heading at every tick are checked in simulated time by the commander's
/// lockstep test of the same plan (`qgcs_multirotor_plan_flies_end_to_end_over_its_field`).
#[test]
fn qgcs_multirotor_plan_uploads_and_flies_end_to_end_over_a_6km_field() {
    let field = "tests/fixtures/field/field_6km.json";
    let plan = root().join("tests/fixtures/qgc/PX4SITL-PX4-MultiRotor.plan");
    let (serve, listen) = Proc::serve_listening(field, "100");
    let to = format!("udp:{listen}");
    let refused = run(&["upload", plan.to_str().unwrap(), "--to", &to]);
    assert_eq!(refused.code, Some(2), "{refused:?}");
    assert!(
        refused.stderr.contains("item 5: no altitude"),
        "the refusal names the item and why: {refused:?}"
    );
    // The field's terrain: flat at its origin's altitude (488.056 m; its floor is z = 0).
    upload_and_fly(
        serve,
        &listen,
        field,
        &plan,
        &["--terrain-amsl", "488.056"],
        "gcs_field_multirotor.py",
        Duration::from_secs(600),
    );
}
