//! Interop: pymavlink (from the test venv) against the real `quadpilot serve`.
//!
//! Each test starts `quadpilot serve` on free ports, runs one script of `tests/py/` against it
//! and checks it exits 0. The python comes from `QUADPILOT_PYTHON` (exported by
//! `scripts/test.sh`) or `.venv/bin/python`; without one with pymavlink the tests FAIL and say
//! to run `scripts/test.sh` — they never skip silently.

mod pymavlink_harness;
use pymavlink_harness::*;
use std::time::Duration;

#[test]
fn pymavlink_connect_params_arm_takeoff_land_disarm() {
    let port = free_udp_port();
    let mut server = serve("missions/maze.json", port, &["--speedup", "4"]);
    run_script(
        "gcs_basic.py",
        &[format!("udpin:127.0.0.1:{port}")],
        Duration::from_secs(120),
        &mut server,
    );
}

#[test]
fn pymavlink_mission_upload_download_clear_fly_reach_every_item_land() {
    let port = free_udp_port();
    let mut server = serve("missions/maze.json", port, &["--speedup", "4"]);
    run_script(
        "gcs_mission.py",
        &[format!("udpin:127.0.0.1:{port}")],
        Duration::from_secs(180),
        &mut server,
    );
}

#[test]
fn pymavlink_offboard_two_gcss_udpin_loss_holds_then_lands() {
    let port = free_udp_port();
    let udpin = free_udp_port();
    let listen = format!("127.0.0.1:{udpin}");
    let mut server = serve(
        "missions/maze.json",
        port,
        &["--speedup", "4", "--udpin", &listen],
    );
    run_script(
        "gcs_offboard.py",
        &[
            format!("udpin:127.0.0.1:{port}"),
            format!("udpout:127.0.0.1:{udpin}"),
        ],
        Duration::from_secs(120),
        &mut server,
    );
}
