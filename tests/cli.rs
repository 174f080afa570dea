//! The command line as users and scripts run it: the real binary, the real UDP SITL.

mod common;

use common::{assert_near_golden, bin, fly_json, Near};

/// The maze's measured figures over UDP (README: RMS 0.43 cm, max 1.21 cm; the golden ones in
/// tests/golden/missions/maze.json) with room for the link's float32, not the seed report's 2 cm.
const MAZE: Near = Near {
    rms_m: 0.006,
    max_m: 0.015,
    rel: 0.02,
};
use serde_json::Value;
use std::path::Path;

#[test]
fn fly_maze_over_udp_prints_the_design_fields() {
    let (code, v) = fly_json(&["missions/maze.json"]);
    assert_eq!(code, 0, "{v}");
    for f in [
        "mission",
        "reached_goal",
        "collided",
        "min_clearance_m",
        "rms_error_m",
        "max_error_m",
        "flight_time_s",
        "path_length_m",
        "planning_ms",
        "trajectory_ms",
        "sim_time_s",
        "wall_time_s",
        "real_time_factor",
    ] {
        assert!(v.get(f).is_some(), "missing {f} in {v}");
    }
    assert_eq!(v["mission"], "maze");
    assert_near_golden("maze", &v, MAZE);
    println!("maze over UDP: {v}");
}

#[test]
fn udp_and_in_process_give_the_same_flight() {
    // Tolerance: the wire carries float32; over a 20 s flight that moves the metrics by far less
    // than a millimetre, and the flight time by at most one control tick.
    let (c1, udp) = fly_json(&["missions/maze.json"]);
    let (c2, inproc) = fly_json(&["missions/maze.json", "--in-process"]);
    assert_eq!((c1, c2), (0, 0));
    for f in [
        "rms_error_m",
        "max_error_m",
        "min_clearance_m",
        "path_length_m",
    ] {
        let (a, b) = (udp[f].as_f64().unwrap(), inproc[f].as_f64().unwrap());
        assert!((a - b).abs() < 1e-4, "{f}: UDP {a} vs in-process {b}");
    }
    let (a, b) = (
        udp["flight_time_s"].as_f64().unwrap(),
        inproc["flight_time_s"].as_f64().unwrap(),
    );
    assert!(
        (a - b).abs() <= 0.0101,
        "flight time: UDP {a} vs in-process {b}"
    );
}

#[test]
fn human_summary_and_plan() {
    let out = bin()
        .args(["fly", "missions/double_pillar.json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        s.contains("double_pillar: reached the goal, no collision"),
        "{s}"
    );
    assert!(s.contains("tracking error RMS"), "{s}");

    let out = bin()
        .args(["plan", "missions/maze.json", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["path_length_m"].as_f64().unwrap() > 8.0);
    assert!(v["waypoints"].as_array().unwrap().len() >= 2);
}

#[test]
fn bad_input_exits_2_naming_file_field_and_problem() {
    let cases = [
        ("tests/fixtures/typo.json", "gaol", "did you mean \"goal\""),
        ("tests/fixtures/truncated.json", "(syntax)", "line 3"),
        (
            "tests/fixtures/negative_block.json",
            "blocks[0].extents",
            "negative size",
        ),
        (
            "tests/fixtures/goal_in_block.json",
            "goal",
            "inside blocks[0]",
        ),
        (
            "tests/fixtures/goal_in_margin.json",
            "goal",
            "too close to block",
        ),
        (
            "tests/fixtures/impossible.json",
            "planning leg 0",
            "no collision-free path",
        ),
        (
            "tests/fixtures/does_not_exist.json",
            "(file)",
            "cannot read",
        ),
        // The course's own saw map starts on a block corner: it loads, and planning says why not.
        (
            "missions/course/test_saw.json",
            "start (1.000, 1.000, 1.000)",
            "clearance 0.000 m",
        ),
    ];
    for (file, field, problem) in cases {
        let t = std::time::Instant::now();
        let out = bin().args(["fly", file]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{file}: {err}");
        assert!(
            err.contains(file),
            "{file}: message must name the file: {err}"
        );
        assert!(
            err.contains(field),
            "{file}: message must name {field}: {err}"
        );
        assert!(
            err.contains(problem),
            "{file}: message must say {problem}: {err}"
        );
        assert!(!err.contains("panicked"), "{file}: {err}");
        assert!(t.elapsed().as_secs() < 20, "{file}: took {:?}", t.elapsed());
    }
    let out = bin()
        .args(["fly", "missions/maze.json", "--kp", "1,2"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn course_maps_fly_unchanged() {
    // The hook and users fly the course's own files directly.
    let maze = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/course/test_maze.json");
    let (code, v) = fly_json(&[maze.to_str().unwrap(), "--in-process"]);
    assert_eq!(code, 0, "{v}");
    // The course's file is the maze mission's map: the same flight as the golden one (to the
    // 1e-9 that tests/missions.rs leaves for another CPU's libm).
    let golden = common::golden("maze");
    for f in [
        "rms_error_m",
        "max_error_m",
        "flight_time_s",
        "path_length_m",
    ] {
        let (got, want) = (common::num(&v, f), common::num(&golden, f));
        assert!(
            (got - want).abs() <= 1e-9 * want,
            "{f}: {got} vs golden {want}"
        );
    }
}

#[test]
fn maze_over_udp_with_link_faults_and_determinism() {
    // Issue #3: 20 ± 5 ms latency and 5 % loss on the vehicle link, over real UDP, still reaches
    // the goal without collision; and lockstep makes the flight a pure function of its inputs:
    // two runs give identical figures (all but the wall-clock ones).
    let args = [
        "missions/maze.json",
        "--latency-ms",
        "20",
        "--jitter-ms",
        "5",
        "--loss",
        "0.05",
        "--seed",
        "9",
    ];
    let (c1, a) = fly_json(&args);
    let (c2, b) = fly_json(&args);
    assert_eq!((c1, c2), (0, 0), "{a}");
    // Measured: RMS 0.52 cm, max 1.46 cm, the nominal flight time and path.
    assert_near_golden(
        "maze",
        &a,
        Near {
            rms_m: 0.006,
            max_m: 0.017,
            rel: 0.02,
        },
    );
    for f in [
        "rms_error_m",
        "max_error_m",
        "min_clearance_m",
        "flight_time_s",
        "sim_time_s",
        "flown_path_m",
    ] {
        assert_eq!(
            a[f], b[f],
            "{f} differs between two identical lockstep runs"
        );
    }
    println!("maze over UDP, 20±5 ms, 5 % loss: {a}");
}

#[test]
fn fly_out_keeps_the_real_vehicle_link_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["fly", "missions/grid_forest.json", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    let ticks = (summary["sim_time_s"].as_f64().unwrap() / 0.01).round() as usize;
    let mut r = quadpilot::tlog::TlogReader::open(dir.path().join("vehicle_wire.tlog")).unwrap();
    let (mut n, mut setpoints, mut last_t) = (0usize, 0usize, 0u64);
    while let Some(rec) = r.next_record().unwrap() {
        assert!(rec.time_us >= last_t, "tlog time stamps go backwards");
        last_t = rec.time_us;
        n += 1;
        if matches!(
            rec.message,
            mavlink::dialects::common::MavMessage::SET_ATTITUDE_TARGET(_)
        ) {
            setpoints += 1;
        }
    }
    assert!(n > 3 * ticks, "{n} records for {ticks} ticks");
    assert!(
        setpoints >= ticks,
        "{setpoints} setpoints for {ticks} ticks"
    );
}
