//! Interop: MAVProxy (`MAVProxy` from tests/requirements.txt) against the real
//! `quadpilot serve`, as a GCS on the GCS link (free ports, so tests run in parallel).
//!
//! `mavproxy_fly.py` runs the real `mavproxy.py` non-interactively (commands on its stdin):
//! `wp load` of a `QGC WPL 110` file written by quadpilot's own exporter
//! ([`quadpilot::plan_formats::to_wpl`], home line + TAKEOFF + goal + LAND), `wp list`,
//! `arm throttle`, `mode MISSION`; a pymavlink watcher on MAVProxy's `--out` port sees the
//! mission flown (MISSION_CURRENT, MISSION_ITEM_REACHED up to the last item, the position
//! moving) and the vehicle land at the goal and disarm.

mod interop;

use interop::{free_udp_port, python_with, root, run_script, Server};
use quadpilot::plan_formats::{to_wpl, ExportOptions};
use std::time::Duration;

#[test]
fn mavproxy_wp_load_wpl_arm_mode_mission_flies_to_the_goal_and_lands() {
    let py = python_with("MAVProxy", "MAVProxy");
    let mission = quadpilot::mission::load(root().join("missions/maze.json")).unwrap();
    let gcs = free_udp_port();
    let api = free_udp_port();
    let wpl = std::env::temp_dir().join(format!(
        "quadpilot-mavproxy-{}-{gcs}.waypoints",
        std::process::id()
    ));
    std::fs::write(&wpl, to_wpl(&mission, &ExportOptions { land: true })).unwrap();
    // Speedup 2, half the other interop tests': everything checked comes through MAVProxy's
    // relay, whose delays then cost less simulated time. The armed-idle auto-disarm (10 s
    // simulated) the script turns off before arming: MAVProxy may need a second command to
    // change mode on PX4 (see the script).
    let mut server = Server::start("missions/maze.json", gcs, api, &["--speedup", "2"]);
    // Local NED of the goal: north = ENU y, east = ENU x.
    let (goal_n, goal_e) = (mission.goal.y, mission.goal.x);
    let figures = run_script(
        &py,
        "mavproxy_fly.py",
        &[
            gcs.to_string(),
            wpl.display().to_string(),
            goal_n.to_string(),
            goal_e.to_string(),
        ],
        Duration::from_secs(90),
        &mut server,
    );
    let _ = std::fs::remove_file(&wpl);
    // Say it when MAVProxy's own `mode MISSION` did not work and the script typed the
    // DO_SET_MODE by hand (see mavproxy_fly.py: MAVProxy's PX4 mode table bug) — on stderr
    // itself, not through eprintln!, so `cargo test` shows it although the test passes.
    let v: serde_json::Value = serde_json::from_str(&figures).expect("the script's JSON figures");
    let said = match v["mode_command"].as_str() {
        Some("mode MISSION") => "MAVProxy's `mode MISSION` switched the vehicle".to_string(),
        Some(other) => format!(
            "FALLBACK: MAVProxy's `mode MISSION` sent nothing ({}); the mission was started \
             with `{other}`",
            v["mavproxy_mode_bug"].as_str().unwrap_or("?").trim()
        ),
        None => panic!("no mode_command in {v}"),
    };
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "gcs_mavproxy: {said}");
}
