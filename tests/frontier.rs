//! Issue 11 item 5, `quadpilot frontier MISSION`: a small sweep on the maze writes the table,
//! the CSV and the plot, every point flies clean, and along the sweep from lab to race the
//! flight time falls strictly under each objective, with the seed and limits references slower
//! than the lab profile. In-process lockstep flights: the figures are exact, never wall time.

use std::collections::BTreeMap;

mod common;
use common::run;

#[test]
fn a_small_maze_frontier_writes_its_table_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frontier");
    let ran = run(&[
        "-q",
        "frontier",
        "missions/maze.json",
        "--steps",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    for f in [
        "frontier.csv",
        "frontier.md",
        "frontier.png",
        "frontier.svg",
    ] {
        let len = std::fs::metadata(out.join(f))
            .unwrap_or_else(|e| panic!("{f}: {e}"))
            .len();
        assert!(len > 100, "{f}: {len} bytes");
    }
    let mut csv = csv::Reader::from_path(out.join("frontier.csv")).unwrap();
    let head = csv.headers().unwrap().clone();
    let col = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (obj, point, scale, status, time) = (
        col("objective"),
        col("point"),
        col("scale"),
        col("status"),
        col("flight_time_s"),
    );
    for c in [
        "rms_error_m",
        "max_error_m",
        "min_clearance_m",
        "saturated_fraction",
    ] {
        col(c);
    }
    let rows: Vec<csv::StringRecord> = csv.records().map(Result::unwrap).collect();
    // Per objective: lab, 0.50, race, then the seed and limits references.
    assert_eq!(rows.len(), 10, "{rows:?}");
    let mut sweeps: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut refs: BTreeMap<(String, String), f64> = BTreeMap::new();
    for r in &rows {
        assert_eq!(&r[status], "ok", "{r:?}");
        let t: f64 = r[time].parse().unwrap();
        if r[scale].is_empty() {
            refs.insert((r[obj].to_string(), r[point].to_string()), t);
        } else {
            let s: f64 = r[scale].parse().unwrap();
            sweeps.entry(r[obj].to_string()).or_default().push((s, t));
        }
    }
    assert_eq!(sweeps.keys().collect::<Vec<_>>(), ["jerk", "snap"]);
    for (o, sweep) in &sweeps {
        let scales: Vec<f64> = sweep.iter().map(|p| p.0).collect();
        assert_eq!(scales, [0.0, 0.5, 1.0], "{o}");
        for w in sweep.windows(2) {
            assert!(w[1].1 < w[0].1, "{o}: flight time not falling: {sweep:?}");
        }
        // The lab profile (the default) is the figure `fly` reports; the references are slower.
        for reference in ["seed", "limits"] {
            let t = refs[&(o.clone(), reference.to_string())];
            assert!(t > sweep[0].1, "{o} {reference}: {t} s");
        }
    }
    assert_eq!(sweeps["jerk"][0].1, 8.08);
    assert_eq!(sweeps["jerk"][2].1, 4.52);
    let md = std::fs::read_to_string(out.join("frontier.md")).unwrap();
    assert!(md.contains("| snap | race | ok |"), "{md}");
}

#[test]
fn frontier_refuses_bad_input_with_exit_2() {
    let ran = run(&["frontier", "missions/no_such_mission.json", "--steps", "3"]);
    assert_eq!(ran.code, Some(2));
    let ran = run(&["frontier", "missions/maze.json", "--steps", "1"]);
    assert_eq!(ran.code, Some(2));
}
