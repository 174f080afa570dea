//! Issue 16's scenario from outside, through the real binaries: QGroundControl's own test plan
//! `simple_square.plan` (tests/fixtures/qgc/, provenance in PROVENANCE.md) over the outdoor
//! field `tests/fixtures/field/field.json`, uploaded with `quadpilot upload` to a running
//! `quadpilot serve --speedup 50`, armed and started by pymavlink (tests/py/gcs_field_square.py).
//!
//! Fails if planning starves the vehicle (its watchdog acts), if the idle disarm fires between
//! the arm and the start, if the vehicle does not take off and fly the square around the block,
//! or if any MISSION_ITEM_REACHED comes out of order or when the vehicle is not at the item.

mod common;

use common::{free_udp_port, pymavlink, root, run, run_script, Proc};
use std::time::Duration;

#[test]
fn qgcs_simple_square_over_an_outdoor_field_is_flown_and_reached_honestly() {
    let field = "tests/fixtures/field/field.json";
    let plan = root().join("tests/fixtures/qgc/simple_square.plan");
    let listen = format!("127.0.0.1:{}", free_udp_port());
    let mut serve = Proc::serve(
        field,
        free_udp_port(),
        &["--no-udpout", "--udpin", &listen, "--speedup", "50"],
    );
    let ran = run(&[
        "upload",
        plan.to_str().unwrap(),
        "--to",
        &format!("udp:{listen}"),
    ]);
    assert_eq!(ran.code, Some(0), "{ran:?}\n{}", serve.log());
    let out = run_script(
        &pymavlink(),
        "gcs_field_square.py",
        &[
            format!("udpout:{listen}"),
            plan.display().to_string(),
            root().join(field).display().to_string(),
        ],
        Duration::from_secs(300),
        &mut [&mut serve],
    );
    println!("{out}");
    serve.stop_clean("TERM");
}
