//! Flying swarms (issue 14 item 3): every planned trajectory within the limits of the profile
//! the autopilot believes, every millisecond, and the team still apart every 10 ms after the
//! retiming (checked here from the trajectories alone); `quadpilot fly SWARM.json` end to end
//! through the binary (JSON aggregate and per-vehicle fields, one CSV with a `vehicle` column,
//! one tlog per vehicle, the map pictures); a plan that cannot be made flyable refused with
//! exit 2; and a seeded batch of random swarms in the course maps flown through
//! `batch --random-swarms` with no separation violation and no collision.

mod common;

use nalgebra::Vector3;
use quadpilot::flight::FlyConfig;
use quadpilot::mission;
use std::path::Path;

const SWARM3: &str = "tests/fixtures/swarm/window_swarm3.json";
const SWARM8: &str = "missions/swarm/window_swarm8.json";

fn ellipsoid(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let d = a - b;
    (d.x * d.x + d.y * d.y + (d.z / 2.5) * (d.z / 2.5)).sqrt()
}

#[test]
fn swarm_trajectories_are_within_the_believed_profile_and_apart() {
    for file in [SWARM3, SWARM8] {
        let m = mission::load(common::root().join(file)).unwrap();
        let mut scales = Vec::new();
        for profile in ["lab", "race"] {
            let cfg = FlyConfig {
                profile: profile.into(),
                ..FlyConfig::default()
            };
            let plan = quadpilot::swarm::plan_for_flight(&m, &cfg).unwrap();
            let belief = cfg.belief();
            let ttm = belief.max_thrust.0 / belief.mass;
            let p = cfg.flight_profile();
            for (i, v) in plan.vehicles.iter().enumerate() {
                common::assert_within(&v.trajectory, &p, ttm, &format!("{file} {profile} {i}"));
            }
            // Separation every 10 ms of the retimed plan, written out again here.
            let end = plan
                .vehicles
                .iter()
                .map(|v| v.trajectory.duration())
                .fold(0.0, f64::max);
            for k in 0..=((end / 0.01).ceil() as usize + 1) {
                let t = k as f64 * 0.01;
                let at: Vec<_> = plan
                    .vehicles
                    .iter()
                    .map(|v| v.trajectory.position(t))
                    .collect();
                for a in 0..at.len() {
                    for b in a + 1..at.len() {
                        let d = ellipsoid(&at[a], &at[b]);
                        assert!(
                            d >= m.separation_m - 1e-9,
                            "{file} {profile}: {a} and {b} {d:.3} m apart at {t:.2} s"
                        );
                    }
                }
            }
            println!(
                "{file} {profile}: time scale {:.3}, peak ratio {:.4}, {:.1} s",
                plan.time_scale, plan.peak_ratio, end
            );
            assert!(plan.peak_ratio <= 1.0);
            scales.push(plan.time_scale);
        }
        // The race profile's wider limits let the same plan fly faster.
        assert!(scales[1] < scales[0], "{file}: {scales:?}");
    }
}

#[test]
fn a_swarm_flies_end_to_end_on_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out_s = out.to_str().unwrap();
    let (code, v) = common::fly_json(&[SWARM3, "--out", out_s]);
    assert_eq!(code, 0, "{v}");
    assert_eq!(v["reached_goal"], true, "{v}");
    assert_eq!(v["collided"], false, "{v}");
    assert_eq!(v["vehicle_contact"], false, "{v}");
    assert_eq!(v["separation_violated"], false, "{v}");
    assert_eq!(v["ending"], "reached_goal", "{v}");
    let sep = common::num(&v, "min_separation_m");
    assert!((0.3..10.0).contains(&sep), "{v}");
    let vehicles = v["vehicles"].as_array().unwrap();
    assert_eq!(vehicles.len(), 3);
    let mut worst = 0.0f64;
    for (i, x) in vehicles.iter().enumerate() {
        assert_eq!(x["vehicle"], i + 1);
        assert_eq!(x["reached_goal"], true, "{x}");
        assert_eq!(x["collided"], false, "{x}");
        for f in [
            "rms_error_m",
            "max_error_m",
            "flight_time_s",
            "min_clearance_m",
            "peak_tilt_deg",
            "flown_path_m",
        ] {
            assert!(common::num(x, f).is_finite(), "{f} of {x}");
        }
        assert!(common::num(x, "rms_error_m") < 0.05, "{x}");
        worst = worst.max(common::num(x, "flight_time_s"));
    }
    assert!((common::num(&v, "flight_time_s") - worst).abs() < 1e-9);
    // One CSV, the vehicle column first, every vehicle's ticks.
    let csv = std::fs::read_to_string(out.join("flight.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "vehicle");
    assert_eq!(&header[1..], quadpilot::report::csv::COLUMNS);
    let mut ids = std::collections::BTreeSet::new();
    for l in lines {
        let cells: Vec<&str> = l.split(',').collect();
        assert_eq!(cells.len(), header.len(), "{l}");
        ids.insert(cells[0].to_string());
    }
    assert_eq!(ids.into_iter().collect::<Vec<_>>(), ["1", "2", "3"]);
    // One tlog per vehicle, each a readable vehicle link under the vehicle's own system id
    // (vehicle i + 1 as `serve SWARM.json` numbers them), its setpoints addressed to it.
    for i in 1..=3u8 {
        let p = out.join(format!("vehicle_{i}.tlog"));
        let records = quadpilot::tlog::TlogReader::open(&p)
            .unwrap()
            .read_all()
            .unwrap();
        assert!(
            records.len() > 100,
            "{}: {} records",
            p.display(),
            records.len()
        );
        for r in &records {
            assert_eq!(
                r.header.system_id,
                u32::from(i),
                "{}: {:?}",
                p.display(),
                r.header
            );
            if let qp_wire::codec::MavMessage::SET_ATTITUDE_TARGET(sp) = &r.message {
                assert_eq!(sp.target_system, i);
            }
        }
    }
    assert!(!out.join("vehicle.tlog").exists());
    for f in ["map_top.png", "map_side.png", "summary.json"] {
        assert!(out.join(f).exists(), "{f}");
    }
    // The human summary names every vehicle.
    let r = common::run(&["fly", SWARM3]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    for i in 1..=3 {
        assert!(
            r.stdout.contains(&format!("vehicle {i}: reached")),
            "{}",
            r.stdout
        );
    }
}

#[test]
fn a_swarm_that_cannot_be_made_flyable_is_refused() {
    // A body-rate limit so low that meeting it would slow the whole team beyond the allowed
    // factor: refused before anything flies.
    let r = common::run(&["fly", SWARM3, "--max-body-rate", "0.001"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("not flyable"), "{}", r.stderr);
    let r = common::run(&["plan", SWARM3, "--max-body-rate", "0.001"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("not flyable"), "{}", r.stderr);
}

#[test]
fn a_swarm_with_sitl_is_refused_before_a_view_binds() {
    // A swarm flies in process: --sitl is refused with exit 2, and no server was started.
    let r = common::run(&["fly", SWARM3, "--view=127.0.0.1:0", "--sitl", "127.0.0.1:9"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("no --sitl"), "{}", r.stderr);
    assert!(!r.stderr.contains("Foxglove view on"), "{}", r.stderr);
}

#[test]
fn seeded_random_swarms_fly_without_separation_violations_or_collisions() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("batch");
    // The course maps where every random team of the 1000-swarm batch planned (the maze's
    // closed pockets and the fine grids of forest, saw and double_pillar refuse some teams
    // before flight, which this test allows but would not exercise).
    let maps = [
        "missions/window.json",
        "missions/over_under.json",
        "missions/grid_forest.json",
        "missions/custom_pillars.json",
    ];
    let mut args = vec!["batch"];
    args.extend(maps);
    args.extend([
        "--random-swarms",
        "24",
        "--seed",
        "0",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    let r = common::run(&args);
    let rows: Vec<serde_json::Value> = r
        .stdout
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .filter(|v: &serde_json::Value| v.get("file").is_some())
        .collect();
    assert_eq!(rows.len(), 24, "{}", r.stderr);
    let mut flown = 0;
    for row in &rows {
        assert!(
            row["file"].as_str().unwrap().starts_with("swarms/"),
            "{row}"
        );
        if row["status"] == "error" {
            // Refused before flight (no deconflicted or flyable plan): never flown.
            assert!(row["vehicle_count"].is_null(), "{row}");
            continue;
        }
        flown += 1;
        assert_eq!(row["collided"], false, "{row}");
        assert_eq!(row["separation_violated"], false, "{row}");
        assert!(common::num(row, "vehicle_count") >= 2.0, "{row}");
        assert!(common::num(row, "min_separation_m") >= 0.3, "{row}");
        assert_eq!(row["reached_goal"], true, "{row}");
        assert_eq!(row["status"], "ok", "{row}");
    }
    assert!(
        flown * 10 >= rows.len() * 8,
        "only {flown} of {} flown",
        rows.len()
    );
    assert_eq!(r.code, Some(if flown == rows.len() { 0 } else { 1 }));
    let md = std::fs::read_to_string(out.join("batch.md")).unwrap();
    assert!(md.contains("Swarms: "), "{md}");
    assert!(Path::new(&out.join("swarms/swarm_0.json")).exists());
}
