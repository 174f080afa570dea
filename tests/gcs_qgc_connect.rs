//! Interop: QGroundControl's initial connect sequence, replayed by pymavlink
//! (`tests/py/qgc_connect.py`) against the real `quadpilot serve` (issue 16 item 8).
//!
//! The script walks QGC's order (AUTOPILOT_VERSION, AVAILABLE_MODES 1…N, COMPONENT_METADATA /
//! COMPONENT_INFORMATION, parameters, SYSTEM_TIME from the GCS, mission / fence / rally
//! downloads, then the older builds' PROTOCOL_VERSION requests, CURRENT_MODE and SYSTEM_TIME)
//! and checks every answer as PX4 SITL gives it (`src/gcs/connect.rs` says where and why
//! quadpilot differs), each within QGC's first-try timeout, all of it MAVLink 2. Here: it
//! passes, and `serve` took the GCS's SYSTEM_TIME (its log says so, once for four identical
//! clocks) without touching the host clock.
//!
//! Python as in `gcs_pymavlink.rs` (`QUADPILOT_PYTHON` or `.venv`); without a python with
//! pymavlink the test FAILS and says to run `scripts/test.sh`.

mod common;
use common::*;
use std::time::Duration;

#[test]
fn qgc_connect_sequence_is_answered_as_px4_sitl_answers_it() {
    let port = free_udp_port();
    // --speedup 4: the script checks that time_boot_ms follows UTC (wall time), not sim time.
    // -v: the GCS link's info lines, where the GCS's SYSTEM_TIME is logged.
    let mut serve = Proc::serve("missions/maze.json", port, &["--speedup", "4", "-v"]);
    let figures = run_script(
        &pymavlink(),
        "qgc_connect.py",
        &[format!("udpin:127.0.0.1:{port}")],
        Duration::from_secs(120),
        &mut [&mut serve],
    );
    // The script's last requests came after its SYSTEM_TIMEs on the same socket and were
    // answered, so serve had handled (and logged) them by then.
    let log = serve.log();
    let taken: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("SYSTEM_TIME from 255/190"))
        .collect();
    assert!(
        !taken.is_empty() && taken.iter().all(|l| l.contains("host clock not changed")),
        "serve did not log the GCS's SYSTEM_TIME\n--- figures\n{figures}\n--- serve log\n{log}"
    );
    // QGC sends it four times with the same clock: news once.
    assert_eq!(taken.len(), 1, "{taken:?}");
}
