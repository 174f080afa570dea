//! `fly` and `batch` as a user reads their verdicts: a flight that succeeds through the README's
//! two-process workflow (`quadpilot sitl` in one process, `quadpilot fly --sitl` in another),
//! and flights that must be scored as failures — a collision, a missed goal, a failed batch row
//! — with the exit codes the README gives (0 reached without collision, 1 failed, 2 bad input).
//!
//! Every flight here is a real one through the binary; none is simulated in time that matters,
//! so they run in lockstep at full speed.

mod common;

use common::{assert_near_golden, fly_json, num, run, Near, Proc};

/// The maze's measured figures (README: RMS 0.43 cm, max 1.21 cm) with room for a lockstep UDP
/// link's float32 and a loaded machine, far below the 2 cm of the seed report.
const MAZE: Near = Near {
    rms_m: 0.006,
    max_m: 0.015,
    rel: 0.02,
};

/// README "Two processes, as a user runs them": terminal 1 `quadpilot sitl --mission M
/// --in-air`, terminal 2 `quadpilot fly M --sitl 127.0.0.1:PORT`.
///
/// Fails if `fly --sitl` does not fly the external vehicle (the SITL's own tick count is the
/// evidence), if that vehicle does not start where the mission does, or if the flight over two
/// processes is any worse than the golden in-process one.
#[test]
fn two_processes_sitl_and_fly_sitl_fly_the_maze_like_one() {
    let (mut sitl, addr) = Proc::sitl(&["--mission", "missions/maze.json", "--in-air"]);
    let (code, v) = fly_json(&["missions/maze.json", "--sitl", &addr]);
    assert_eq!(code, 0, "{v}");
    assert_near_golden("maze", &v, MAZE);
    let log = sitl.stop_clean("INT");
    // "SITL stopped: 2088 ticks, 20.9 s simulated; …": the flight ticked this process.
    let ticks: f64 = log
        .split("SITL stopped: ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no tick count in the SITL's log:\n{log}"));
    let flight_ticks = num(&v, "sim_time_s") / 0.01;
    assert!(
        ticks >= flight_ticks - 1.0,
        "the external SITL ticked {ticks} times for a {flight_ticks}-tick flight:\n{log}"
    );
}

/// A vehicle that starts 0.2 m from the maze's west wall (inside the 0.25 m robot radius; the
/// SITL's `--start`) and flies the maze from there: the flight reaches the goal, but its
/// clearance is below the robot radius, so it collided and `fly` exits 1.
///
/// Fails if collisions are not scored from the flown path (clearance < robot radius), or if
/// `fly` reports a collided flight as a success.
#[test]
fn a_flight_from_inside_a_blocks_margin_is_scored_collided_and_exits_1() {
    let (mut sitl, addr) = Proc::sitl(&["--start", "0.3,5,1.5", "--in-air"]);
    let ran = run(&["fly", "missions/maze.json", "--sitl", &addr]);
    sitl.stop_clean("INT");
    assert_eq!(ran.code, Some(1), "{ran:?}");
    assert!(
        ran.stdout.contains("maze: reached the goal but COLLIDED"),
        "{}",
        ran.stdout
    );
    assert!(
        ran.stdout
            .contains("min clearance 0.200 m (robot radius 0.25 m)"),
        "{}",
        ran.stdout
    );
}

/// 25 % weaker motors than the controller believes and no integral action: the seed's
/// steady-state error (Δa / K_p = g (1/0.75 − 1) / 45 ≈ 7 cm) keeps the vehicle more than the 5 cm goal tolerance
/// below the goal, so the flight ends on its timeout (the trajectory's end + 10 s) without
/// reaching it, and `fly` exits 1. With motors too weak to lift the vehicle at all
/// (`--thrust-scale 0.4`) there is nothing to fly: bad input, exit 2, saying why.
///
/// Fails if a missed goal is scored as reached, or exits 0; or if an unflyable vehicle is
/// flown (or crashes the command) instead of being refused.
#[test]
fn weak_motors_without_integral_action_miss_the_goal_and_exit_1() {
    let (code, v) = fly_json(&[
        "missions/maze.json",
        "--in-process",
        "--thrust-scale",
        "0.75",
        "--ki",
        "0,0,0",
    ]);
    assert_eq!(code, 1, "{v}");
    assert_eq!(v["reached_goal"], false, "{v}");
    assert_eq!(v["collided"], false, "{v}");
    assert_eq!(v["ending"], "timeout", "{v}");
    let t_end = num(&common::golden("maze"), "flight_time_s");
    assert!(
        (num(&v, "sim_time_s") - (t_end + 10.0)).abs() < 0.05,
        "flown until the timeout: {v}"
    );
    // What kept it away: several centimetres of error all along (measured 7.5 cm RMS).
    assert!(num(&v, "rms_error_m") > 0.05, "{v}");

    let ran = run(&["fly", "missions/maze.json", "--thrust-scale", "0.4"]);
    assert_eq!(ran.code, Some(2), "{ran:?}");
    assert!(
        ran.stderr.contains("does not exceed the weight"),
        "{}",
        ran.stderr
    );
    assert!(!ran.stderr.contains("panicked"), "{}", ran.stderr);
}

/// `batch` over two missions, one of which flies a vehicle whose pack dies in flight (the
/// mission's `vehicle` is a file: 4 s of hover, then 40 % of the thrust, below the weight):
/// that run falls to the floor — a collision, goal missed — and its row says `failed`, the
/// other's `ok`; the batch exits 1 and says 1 of 2 runs were ok.
///
/// Fails if a failed run is tabulated as ok (or the whole batch as failed for one run), or if
/// `batch` exits 0 with a failed run.
#[test]
fn a_batch_with_a_failed_run_exits_1_and_its_row_says_failed() {
    let dir = tempfile::tempdir().unwrap();
    let vehicle = dir.path().join("dying_pack.json");
    std::fs::write(
        &vehicle,
        r#"{"preset": "crazyflie", "name": "crazyflie_dying_pack",
            "battery": {"enabled": true, "endurance_s": 4.0, "empty_factor": 0.4,
                        "voltage_full": 4.2, "voltage_empty": 3.0}}"#,
    )
    .unwrap();
    let mut mission: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(common::root().join("missions/double_pillar.json")).unwrap(),
    )
    .unwrap();
    mission["name"] = "double_pillar_dying_pack".into();
    mission["vehicle"] = vehicle.to_str().unwrap().into();
    let dying = dir.path().join("double_pillar_dying_pack.json");
    std::fs::write(&dying, mission.to_string()).unwrap();
    let out = dir.path().join("out");
    let ran = run(&[
        "batch",
        "missions/double_pillar.json",
        dying.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(ran.code, Some(1), "{ran:?}");
    assert!(ran.stdout.contains("1/2 runs ok"), "{}", ran.stdout);

    let csv = std::fs::read_to_string(out.join("batch.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |row: &[&str], name: &str| -> String {
        let i = header.iter().position(|h| *h == name).unwrap();
        row[i].to_string()
    };
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2, "{csv}");
    let by_name = |name: &str| {
        rows.iter()
            .find(|r| col(r, "mission") == name)
            .unwrap_or_else(|| panic!("no row {name}: {csv}"))
    };
    let ok = by_name("double_pillar");
    assert_eq!(
        (
            col(ok, "status"),
            col(ok, "reached_goal"),
            col(ok, "collided")
        ),
        ("ok".into(), "true".into(), "false".into()),
        "{csv}"
    );
    let failed = by_name("double_pillar_dying_pack");
    assert_eq!(
        (
            col(failed, "status"),
            col(failed, "reached_goal"),
            col(failed, "collided")
        ),
        ("failed".into(), "false".into(), "true".into()),
        "{csv}"
    );
    let md = std::fs::read_to_string(out.join("batch.md")).unwrap();
    assert!(
        md.lines()
            .any(|l| l.contains("double_pillar_dying_pack") && l.contains("failed")),
        "{md}"
    );
}

/// README: "A vehicle file can carry the lab as a `realism` section; flags override it" — for
/// `fly` and friends. `batch` with the lab vehicle must fly the lab (its latency and noise), as
/// `fly` does: the same run, the same figures.
///
/// Found by this test: `batch` used to fly the nominal vehicle (RMS 0.582 cm on grid_forest, the
/// same as without the lab) while `fly` flew the lab (0.778 cm).
#[test]
fn batch_flies_a_vehicle_files_realism_like_fly() {
    let lab = "sitl/vehicles/crazyflie_lab.json";
    let (code, fly) = fly_json(&[
        "missions/grid_forest.json",
        "--in-process",
        "--vehicle",
        lab,
    ]);
    assert_eq!(code, 0, "{fly}");
    let dir = tempfile::tempdir().unwrap();
    let ran = run(&[
        "batch",
        "missions/grid_forest.json",
        "--vehicle",
        lab,
        "--json",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(ran.code, Some(0), "{ran:?}");
    let row: serde_json::Value = serde_json::from_str(ran.stdout.lines().last().unwrap()).unwrap();
    for f in ["rms_error_m", "max_error_m", "min_clearance_m"] {
        assert_eq!(row[f], fly[f], "{f}: batch {row} vs fly {fly}");
    }
}
