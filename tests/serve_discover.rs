//! `quadpilot serve` discovers its map (issue 12 in serve): pymavlink (`serve_discover.py`)
//! against the real server, flying the file's own mission of a map the autopilot does not fully
//! know. The SITL simulates the truth and its range sensor; the commander plans on what it
//! knows and learns, and repairs its path in flight.
//!
//! - an out-of-date map (a wall across the gap between the pillars that the map lacks) and the
//!   course maze with `"map_known": false`: every item reached, landed at the goal, at least one
//!   replan STATUSTEXT, never within the robot radius of a block of the truth; and the
//!   out-of-date map with a waypoint before the wall, flown through (moving when reached);
//! - a sealed goal on an unknown map: the "no path to the goal" STATUSTEXT, then the vehicle
//!   holds in the air, never within the robot radius of a block.

mod interop;

use interop::{free_udp_port, python_with, root, run_script, Server};
use std::path::Path;
use std::time::Duration;

/// `serve_discover.py MODE` against `quadpilot serve MISSION`; its figures, logged.
fn discover_against_serve(mission: &Path, mode: &str) {
    let py = python_with("pymavlink", "pymavlink");
    let gcs = free_udp_port();
    let mission = mission.display().to_string();
    let mut server = Server::start(&mission, gcs, free_udp_port(), &["--speedup", "4"]);
    let figures = run_script(
        &py,
        "serve_discover.py",
        &[format!("udpin:127.0.0.1:{gcs}"), mission, mode.into()],
        Duration::from_secs(300),
        &mut server,
    );
    eprintln!("{mode}: {figures}");
}

#[test]
fn serve_repairs_around_a_wall_its_map_lacks_and_lands_at_the_goal() {
    discover_against_serve(
        &root().join("tests/fixtures/unknown/double_pillar_outdated.json"),
        "goal",
    );
}

/// The same with a waypoint in front of the wall: flown through (still moving when it is
/// reported reached), the repair keeping it, then around the pillars to the goal.
#[test]
fn serve_flies_through_a_waypoint_of_a_map_it_discovers() {
    discover_against_serve(
        &root().join("tests/fixtures/unknown/double_pillar_outdated_via.json"),
        "goal",
    );
}

#[test]
fn serve_flies_the_course_maze_unknown_to_the_goal() {
    // The course maze, its map unknown: the autopilot knows only the bounds.
    let text = std::fs::read_to_string(root().join("missions/course/test_maze.json")).unwrap();
    let mut m: serde_json::Value = serde_json::from_str(&text).unwrap();
    m["map_known"] = serde_json::Value::Bool(false);
    let path = std::env::temp_dir().join(format!(
        "quadpilot-serve-maze-unknown-{}.json",
        std::process::id()
    ));
    std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
    discover_against_serve(&path, "goal");
    let _ = std::fs::remove_file(&path);
}

#[test]
fn serve_says_no_path_to_a_sealed_goal_and_holds() {
    discover_against_serve(
        &root().join("tests/fixtures/unknown/sealed_goal.json"),
        "sealed",
    );
}
