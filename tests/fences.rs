//! Geofences through the real `quadpilot serve` and real MAVLink clients (issue 12, item 5):
//!
//! - `fence_flight.py` (pymavlink): malformed fences refused with their MISSION_ACK and a
//!   STATUSTEXT, the old fence kept; download round trip; clear; an exclusion polygon uploaded
//!   in flight across the planned path: the vehicle replans around it, never comes within its
//!   radius of it (LOCAL_POSITION_NED), reaches the goal and lands; an inclusion zone that
//!   leaves no path: a clear STATUSTEXT and the vehicle stays.
//! - `rally_points.py` (pymavlink): rally points (MAV_MISSION_TYPE_RALLY) stored and served
//!   like fences — upload in global and local frames, download as sent, refusals, clear.
//! - `rally_rtl.py` (pymavlink): RTL flies to the nearest of home and the rally points and lands
//!   there (PX4's multicopter default, RTL_TYPE 0).
//! - `fence_mavproxy.py`: MAVProxy's own `fence` module — `fence load` of a file, `fence save`
//!   of the vehicle's fence back, `fence clear`.

mod interop;

use interop::{free_udp_port, python_with, run_script, Server};
use std::time::Duration;

/// `script` (pymavlink) against `quadpilot serve` of the double-pillar mission at `speedup`,
/// connected as `udpin` on the serve's GCS port; its figures, logged.
fn pymavlink_against_serve(script: &str, speedup: &str, timeout: Duration) {
    let py = python_with("pymavlink", "pymavlink");
    let gcs = free_udp_port();
    let mut server = Server::start(
        "missions/double_pillar.json",
        gcs,
        free_udp_port(),
        &["--speedup", speedup],
    );
    let figures = run_script(
        &py,
        script,
        &[format!("udpin:127.0.0.1:{gcs}")],
        timeout,
        &mut server,
    );
    eprintln!("{script}: {figures}");
}

#[test]
fn pymavlink_fence_refusals_round_trip_clear_and_in_flight_avoidance() {
    pymavlink_against_serve("fence_flight.py", "2", Duration::from_secs(240));
}

#[test]
fn mavproxy_fence_module_loads_saves_and_clears_the_fence() {
    let py = python_with("MAVProxy", "MAVProxy");
    let gcs = free_udp_port();
    let mut server = Server::start(
        "missions/double_pillar.json",
        gcs,
        free_udp_port(),
        &["--speedup", "2"],
    );
    let dir = std::env::temp_dir().join(format!("quadpilot-fence-{}-{gcs}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let figures = run_script(
        &py,
        "fence_mavproxy.py",
        &[gcs.to_string(), dir.display().to_string()],
        Duration::from_secs(120),
        &mut server,
    );
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!("fence_mavproxy.py: {figures}");
}

#[test]
fn pymavlink_rally_points_upload_download_refusals_and_clear() {
    pymavlink_against_serve("rally_points.py", "1", Duration::from_secs(120));
}

#[test]
fn pymavlink_rtl_returns_to_the_nearest_rally_point() {
    pymavlink_against_serve("rally_rtl.py", "2", Duration::from_secs(240));
}
