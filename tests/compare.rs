//! `quadpilot compare` (issue 13 item 2), through the real binary: every controller over the
//! steps, the figure-8, the maze at the lab and race profiles and the mismatch sweeps; the
//! issue's targets judged here from `compare.csv` (not from the command's own verdicts); the
//! campaign split as `--shard 0/3 … 2/3` and merged back into the unsharded files; bad input
//! refused with exit 2 before anything flies.

mod common;

use common::{arg as path, runs_without, Ran};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// compare.csv as one map (column → cell) per row, in file order.
fn rows(dir: &Path) -> Vec<BTreeMap<String, String>> {
    let mut r = csv::Reader::from_path(dir.join("compare.csv")).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    r.records()
        .map(|rec| {
            header
                .iter()
                .cloned()
                .zip(rec.unwrap().iter().map(String::from))
                .collect()
        })
        .collect()
}

/// The rows without their wall-clock column.
fn without_wall_clock(mut rows: Vec<BTreeMap<String, String>>) -> Vec<BTreeMap<String, String>> {
    for r in &mut rows {
        assert!(r.remove("wall_time_s").is_some(), "no wall_time_s column");
    }
    rows
}

fn quadpilot(args: &[&str]) -> Ran {
    common::run_unscheduled(args, &[])
}

/// runs.jsonl without the rows' wall-clock field.
fn runs_without_wall_clock(dir: &Path) -> Vec<Value> {
    runs_without(dir, &["wall_time_s"])
}

fn num(r: &BTreeMap<String, String>, col: &str) -> f64 {
    r[col]
        .parse()
        .unwrap_or_else(|e| panic!("{col} = {:?} in {r:?}: {e}", r[col]))
}

/// The default comparison — all four controllers, the maze — meets the targets as read
/// from compare.csv: every controller's nominal maze (lab profile) clean at RMS ≤ 2 cm; the best
/// controller ≤ 3 cm RMS with 20 ms latency and +20 % mass; at least two controllers at 100 %
/// success on every mass case within ±20 %. The figure-8's error grows with speed for every
/// controller, and the plots are written. Then the same campaign flown as three shards (on one
/// thread each) and merged writes the same compare.csv, compare.md and runs.jsonl apart from
/// the wall-clock column.
///
/// Fails if a controller misses a target, if a case or controller is missing from the table, if
/// a shard takes another share, or if the merge loses, repeats or reorders a run.
#[test]
fn every_controller_meets_the_targets_and_shards_merge_to_the_unsharded_tables() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let ran = quadpilot(&["compare", "-q", "--out", path(&whole)]);
    assert_eq!(ran.code, Some(0), "{ran:?}");
    let table = rows(&whole);
    let controllers = ["se3", "pid", "mellinger", "indi"];
    // 3 steps + 4 figure-8 speeds + 2 profiles + 7 mass + 5 latency + 5 motor + 4 wind + 1
    // target, each by every controller.
    assert_eq!(table.len(), 31 * controllers.len());
    let of = |family: &str, controller: &str| -> Vec<&BTreeMap<String, String>> {
        table
            .iter()
            .filter(|r| r["family"] == family && r["controller"] == controller)
            .collect()
    };
    assert!(
        table.iter().all(|r| r["status"] != "error"),
        "a run did not fly"
    );

    let mut best_target = f64::INFINITY;
    let mut perfect_within_20 = BTreeSet::new();
    for c in controllers {
        let lab: Vec<_> = of("profile", c)
            .into_iter()
            .filter(|r| r["case"] == "lab")
            .collect();
        assert_eq!(lab.len(), 1, "{c}");
        let (ok, collided, rms) = (
            &lab[0]["status"],
            &lab[0]["collided"],
            num(lab[0], "rms_error_m"),
        );
        assert!(
            ok == "ok" && collided == "false" && rms <= 0.02,
            "{c}: nominal maze {ok}, collided {collided}, RMS {rms} m"
        );
        for t in of("target", c) {
            if t["status"] == "ok" {
                best_target = best_target.min(num(t, "rms_error_m"));
            }
        }
        let mass: Vec<_> = of("mass", c)
            .into_iter()
            .filter(|r| (num(r, "parameter") - 1.0).abs() <= 0.2 + 1e-9)
            .collect();
        assert_eq!(mass.len(), 5, "{c}: mass ×0.8 … ×1.2");
        if mass.iter().all(|r| r["status"] == "ok") {
            perfect_within_20.insert(c);
        }
        // Error vs speed: the figure-8 at 2 m/s is flown worse than at Crazyswarm's 0.76 m/s.
        let f8 = of("figure8", c);
        assert_eq!(f8.len(), 4, "{c}");
        let at = |v: f64| {
            f8.iter()
                .find(|r| (num(r, "parameter") - v).abs() < 1e-9)
                .map(|r| num(r, "rms_error_m"))
                .unwrap()
        };
        assert!(
            at(2.0) > at(0.76),
            "{c}: figure-8 {} vs {}",
            at(2.0),
            at(0.76)
        );
        // The steps carry Table I figures.
        for axis in ["step_x", "step_y", "step_z"] {
            let s = of(axis, c);
            assert_eq!(s.len(), 1, "{c} {axis}");
            assert!(num(s[0], "rise_time_s") > 0.0 && num(s[0], "settling_time_s") > 0.0);
        }
    }
    assert!(
        best_target <= 0.03,
        "best RMS at 20 ms + ×1.2 mass: {best_target} m"
    );
    assert!(
        perfect_within_20.len() >= 2,
        "100 % within ±20 % mass: only {perfect_within_20:?}"
    );
    let md = std::fs::read_to_string(whole.join("compare.md")).unwrap();
    assert_eq!(md.matches("**met**").count(), 3, "{md}");
    for plot in ["error_vs_speed", "success_vs_mismatch"] {
        for ext in ["png", "svg"] {
            let p = whole.join(format!("{plot}.{ext}"));
            assert!(
                std::fs::metadata(&p).unwrap().len() > 1000,
                "{}",
                p.display()
            );
        }
    }

    // Three shards on one thread each, merged in another order.
    let mut dirs = Vec::new();
    for i in 0..3 {
        let d = dir.path().join(format!("shard-{i}"));
        let shard = format!("{i}/3");
        let r = quadpilot(&[
            "compare",
            "-q",
            "--shard",
            &shard,
            "--jobs",
            "1",
            "--out",
            path(&d),
        ]);
        assert_eq!(r.code, Some(0), "{r:?}");
        let indices: Vec<u64> = runs_without_wall_clock(&d)
            .iter()
            .map(|l| l["index"].as_u64().unwrap())
            .collect();
        let expected: Vec<u64> = (0..table.len() as u64).filter(|k| k % 3 == i).collect();
        assert_eq!(indices, expected, "shard {shard}");
        dirs.push(d);
    }
    let merged = dir.path().join("merged");
    let r = quadpilot(&[
        "merge",
        path(&dirs[2]),
        path(&dirs[0]),
        path(&dirs[1]),
        "--out",
        path(&merged),
    ]);
    assert_eq!(r.code, Some(0), "{r:?}");
    assert_eq!(without_wall_clock(rows(&merged)), without_wall_clock(table));
    assert_eq!(
        std::fs::read_to_string(merged.join("compare.md")).unwrap(),
        md
    );
    assert_eq!(
        runs_without_wall_clock(&merged),
        runs_without_wall_clock(&whole)
    );
    assert!(merged.join("success_vs_mismatch.svg").exists());

    // A compare shard does not merge with a batch shard.
    let batch = dir.path().join("batch");
    let r = quadpilot(&["batch", "missions/saw.json", "-q", "--out", path(&batch)]);
    assert_eq!(r.code, Some(0), "{r:?}");
    let r = quadpilot(&[
        "merge",
        path(&dirs[0]),
        path(&batch),
        "--out",
        path(&dir.path().join("mixed")),
    ]);
    assert_eq!(r.code, Some(2), "{r:?}");
    assert!(r.stderr.contains("different campaigns"), "{}", r.stderr);
}

/// An unknown controller, a shard out of range, a missing mission, `--controller` instead of
/// `--controllers`, a nonsense speed: exit 2 with a message naming it, and nothing written.
///
/// Fails if any of them flies, writes a table or exits otherwise.
#[test]
fn bad_input_is_refused_before_anything_flies() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    for (args, says) in [
        (
            &["--controllers", "pid,nmpc"][..],
            "unknown controller \"nmpc\"",
        ),
        (&["--controllers", "pid,pid"][..], "pid is given twice"),
        (&["--shard", "3/3"][..], "out of range"),
        (&["missions/nope.json"][..], "nope.json"),
        (&["--controller", "pid"][..], "--controllers"),
        (&["--speeds", "0.76,-1"][..], "--speeds"),
        (&["--profile", "race"][..], "--profile is not for compare"),
        (&["--mass-scale", "9"][..], "--mass-scale"),
    ] {
        let r = quadpilot(&[&["compare", "-q", "--out", path(&out)], args].concat());
        assert_eq!(r.code, Some(2), "{args:?}: {r:?}");
        assert!(
            r.stderr.contains(says),
            "{args:?}: expected {says:?} in {}",
            r.stderr
        );
        assert!(!out.join("compare.csv").exists(), "{args:?}: it flew");
    }
}
