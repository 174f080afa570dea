//! Interop: MAVSDK-Python (`mavsdk` from tests/requirements.txt; its wheel ships
//! `mavsdk_server`) against the real `quadpilot serve`, on the API link as PX4 SITL serves
//! MAVSDK on 14540 — here on free ports so the tests run in parallel.
//!
//! - `mavsdk_mission.py`: connect; telemetry position/home/health/flight mode/GPS origin;
//!   MissionPlan upload through the maze (TAKEOFF, speed change, waypoints, LAND) and download;
//!   arm; start_mission; mission_progress to the end and is_mission_finished; lands at the goal
//!   and disarms.
//! - `mavsdk_offboard.py`: arm; action.takeoff; offboard.set_position_ned then offboard.start
//!   at once (as the MAVSDK examples do); two setpoints tracked to < 5 cm; offboard.stop holds
//!   in the air; action.land; disarmed.

mod interop;

use interop::{free_udp_port, python_with, run_script, Server};
use std::time::Duration;

fn mavsdk_python() -> std::path::PathBuf {
    python_with("mavsdk", "mavsdk==3.17.*")
}

fn run(script: &str) {
    let py = mavsdk_python();
    let api = free_udp_port();
    let gcs = free_udp_port();
    let mut server = Server::start("missions/maze.json", gcs, api, &["--speedup", "4"]);
    run_script(
        &py,
        script,
        &[format!("udpin://127.0.0.1:{api}")],
        Duration::from_secs(90),
        &mut server,
    );
}

#[test]
fn mavsdk_connect_telemetry_mission_upload_start_finished_lands() {
    run("mavsdk_mission.py");
}

#[test]
fn mavsdk_offboard_position_setpoints_start_track_stop_land() {
    run("mavsdk_offboard.py");
}
