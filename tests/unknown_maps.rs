//! Issue 12: flights over unknown and changing maps, end to end through `quadpilot fly` — the
//! range sensor in the SITL, its readings over MAVLink (`DISTANCE_SENSOR`), the learned map, D*
//! Lite repairs in flight, and the honest ending when the goal is sealed off. Lockstep flights:
//! simulated figures are deterministic.

mod common;

use common::{distance_sensors, fly_json, num};

fn fixture(name: &str) -> String {
    format!("tests/fixtures/unknown/{name}.json")
}

/// What every flight over an unknown map must be: no collision (judged on the truth), and an
/// ending that says what happened.
fn assert_clean(what: &str, code: i32, v: &serde_json::Value) {
    assert!(!v["collided"].as_bool().unwrap(), "{what}: {v}");
    assert!(num(v, "min_clearance_m") >= 0.25, "{what}: {v}");
    assert_eq!(
        v["reached_goal"].as_bool().unwrap(),
        code == 0,
        "{what}: {v}"
    );
}

#[test]
fn the_course_maze_flies_with_no_map_at_all() {
    let (code, v) = fly_json(&["missions/maze.json", "--in-process", "--unknown-map"]);
    assert_clean("maze, unknown", code, &v);
    assert_eq!(code, 0, "{v}");
    assert_eq!(v["ending"], "reached_goal");
    // It learned the maze as it went: many repairs, a longer way than the known-map plan.
    assert!(num(&v, "replans") >= 10.0, "{v}");
    assert!(num(&v, "replan_ms_p95") >= num(&v, "replan_ms_p50"), "{v}");
    assert!(num(&v, "flown_path_m") > 11.6, "{v}");
    assert!(num(&v, "rms_error_m") <= 0.01, "{v}");
}

/// The course forest with no map: its narrowest gaps clear the 0.25 m inflation by centimetres,
/// so a learned return must occupy what it measured and no more (a return learned as a
/// cell-sized box closed a gap the known map flies through, and the flight ended `no_path`).
/// It reaches the goal without a collision, judged on the truth against its 0.15 m robot radius.
#[test]
fn the_course_forest_flies_with_no_map_at_all() {
    let (code, v) = fly_json(&["missions/forest.json", "--in-process", "--unknown-map"]);
    assert_eq!(code, 0, "{v}");
    assert_eq!(v["ending"], "reached_goal", "{v}");
    assert!(v["reached_goal"].as_bool().unwrap(), "{v}");
    assert!(!v["collided"].as_bool().unwrap(), "{v}");
    assert!(num(&v, "min_clearance_m") >= 0.15, "{v}");
    assert!(num(&v, "replans") >= 10.0, "{v}");
    // Longer than the known-map plan (23.4 m), and no tour of the whole forest.
    assert!(num(&v, "flown_path_m") > 23.0, "{v}");
    assert!(num(&v, "flown_path_m") < 60.0, "{v}");
}

#[test]
fn an_out_of_date_map_is_repaired_in_flight_over_mavlink() {
    // Over the UDP SITL (lockstep): the readings cross the vehicle link as DISTANCE_SENSOR and
    // are in its tlog.
    let out = std::env::temp_dir().join(format!("qp-unknown-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let (code, v) = fly_json(&[
        &fixture("double_pillar_outdated"),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_clean("outdated double pillar", code, &v);
    assert_eq!(code, 0, "{v}");
    assert!(num(&v, "replans") >= 1.0, "{v}");
    // The straight route through the gap is 6.0 m; the wall sends it around a pillar.
    assert!(num(&v, "flown_path_m") > 7.0, "{v}");
    let ranges = distance_sensors(&out.join("vehicle_wire.tlog"));
    assert!(
        ranges.len() > 1000,
        "{} DISTANCE_SENSOR in the tlog",
        ranges.len()
    );
    let returns = ranges
        .iter()
        .filter(|d| d.current_distance <= d.max_distance)
        .count();
    assert!(returns > 100, "{returns} returns");
    let _ = std::fs::remove_dir_all(&out);
}

/// A mission's waypoints are kept by the repairs: the out-of-date double pillar with a waypoint
/// 1.2 m in front of the wall the map lacks. The repair goes through the waypoint, then around a
/// pillar (it used to search from the vehicle to the goal only, and the flight missed the
/// waypoint by 0.55 m).
#[test]
fn repairs_in_flight_keep_the_missions_waypoints() {
    let out = std::env::temp_dir().join(format!("qp-unknown-via-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let (code, v) = fly_json(&[
        &fixture("double_pillar_outdated_via"),
        "--in-process",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_clean("outdated double pillar via a waypoint", code, &v);
    assert_eq!(code, 0, "{v}");
    assert!(num(&v, "replans") >= 1.0, "{v}");
    assert!(num(&v, "waypoint_miss_m") < 0.05, "{v}");
    // The flown track (the truth, every tick) passes the waypoint.
    let csv = std::fs::read_to_string(out.join("flight.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (x, y, z) = (col("x_m"), col("y_m"), col("z_m"));
    let via = [0.0, -1.2, 1.2];
    let closest = lines
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|c| c.parse().unwrap_or(f64::NAN))
                .collect();
            ((f[x] - via[0]).powi(2) + (f[y] - via[1]).powi(2) + (f[z] - via[2]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min);
    assert!(
        closest < 0.05,
        "the flight passed the waypoint {closest:.3} m away"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_sealed_goal_ends_as_no_path_without_a_collision() {
    let (code, v) = fly_json(&[&fixture("sealed_goal"), "--in-process"]);
    assert_clean("sealed goal", code, &v);
    assert_eq!(code, 1, "{v}");
    assert_eq!(v["ending"], "no_path");
}

#[test]
fn a_wall_that_pops_up_in_flight_is_flown_around() {
    let (code, v) = fly_json(&[&fixture("popup"), "--in-process"]);
    assert_clean("pop-up wall", code, &v);
    assert_eq!(code, 0, "{v}");
    assert!(num(&v, "replans") >= 1.0, "{v}");
    // Around the wall's end at y = 4.5, not straight along y = 2 (8 m).
    assert!(num(&v, "flown_path_m") > 9.0, "{v}");
}

/// Issue 12 item 7 on a deterministic sample: 20 seeded random forests (`batch
/// --random-forests`), each flown with no map at all through the real pipeline (in-process
/// lockstep, the batch runner): ≥ 19 reach the goal (the 99 % target, on 20), none collides, and
/// the flown path is at most 1.3× the known-map plan length (the generator's
/// `expected_path_length`: the planner's pruned path on the known map) on the median forest
/// and on average (not on every forest: the full 200-forest run in the README has a tail).
#[test]
fn random_forests_fly_with_no_map_within_the_targets() {
    let out = std::env::temp_dir().join(format!("qp-forests-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let ran = common::run(&[
        "batch",
        "--random-forests",
        "20",
        "--seed",
        "1000",
        "--unknown-map",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    let rows: Vec<serde_json::Value> = ran
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(rows.len(), 20, "{}", ran.stderr);
    // The mission files are there for a user to fly again.
    assert!(out.join("forests/forest_1000.json").is_file());
    let reached = rows.iter().filter(|r| r["reached_goal"] == true).count();
    let collided = rows.iter().filter(|r| r["collided"] == true).count();
    let mut ratios: Vec<f64> = rows
        .iter()
        .filter(|r| r["reached_goal"] == true)
        .map(|r| num(r, "path_ratio"))
        .collect();
    ratios.sort_by(f64::total_cmp);
    eprintln!("reached {reached}/20, collided {collided}, ratios {ratios:?}");
    assert_eq!(collided, 0);
    assert!(reached >= 19, "{reached}/20 reached");
    assert!(ratios.iter().all(|&r| r >= 0.95), "{ratios:?}");
    assert!(ratios[ratios.len() / 2] <= 1.3, "{ratios:?}");
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    assert!(mean <= 1.3, "mean {mean}: {ratios:?}");
    let _ = std::fs::remove_dir_all(&out);
}

/// Issue 12 item 10: the range sensor stops 3 s into a flight over an unknown maze (a fault in
/// the vehicle file: `range_sensor.stops_after_s`). The vehicle does not fly on blind into what
/// it has not seen: it holds, then descends after `sensor_lost_hold_s` (2 s) to one inflation above the floor, and the flight ends
/// honestly as `failsafe`, exit 1, without a collision.
#[test]
fn a_sensor_that_stops_makes_the_vehicle_hold_then_land() {
    let (code, v) = fly_json(&[
        "missions/maze.json",
        "--in-process",
        "--unknown-map",
        "--vehicle",
        &fixture("sensor_stops_vehicle"),
    ]);
    assert_eq!(code, 1, "{v}");
    assert_eq!(v["ending"], "failsafe", "{v}");
    assert!(!v["collided"].as_bool().unwrap(), "{v}");
    assert!(!v["reached_goal"].as_bool().unwrap(), "{v}");
    // Three seconds at ≤ 1 m/s, a brake, a descent of ≤ 1.5 m: far short of the 18 m the maze
    // takes with no map.
    assert!(num(&v, "flown_path_m") < 6.0, "{v}");
    // It held and landed after the stop (3 s + 0.5 s silence + 2 s hold), not at once.
    assert!(num(&v, "sim_time_s") > 5.5, "{v}");
    // The same fault from the command line (`--sensor-stops-at`) ends the same way.
    let (code, w) = fly_json(&[
        "missions/maze.json",
        "--in-process",
        "--unknown-map",
        "--sensor-stops-at",
        "3",
    ]);
    assert_eq!(code, 1, "{w}");
    assert_eq!(w["ending"], "failsafe", "{w}");
    assert_eq!(w["sim_time_s"], v["sim_time_s"], "{w} against {v}");
}

/// Random forests on which MPGAA* finds a repaired path in flight but no trajectory from the
/// moving reference along it keeps the clearance (`forest_177` at noise seed 0, as the
/// 200-forest batch flies it; the only one of the 200 since the learned map forgets what rays
/// see through): the flight used to hold and end `no_path`, a label that claimed no path where one
/// existed. Now the vehicle brakes to a hold, fits the path it found again from rest and flies
/// it to the goal. (`forest_1010` at seed 1000, the 20-forest test's case before forgetting,
/// flies another way since and no longer needs the refit: it must still reach the goal clean.)
#[test]
fn a_path_found_whose_fit_fails_in_motion_is_flown_from_rest_not_called_no_path() {
    for (name, seed, refits) in [("forest_177", "0", true), ("forest_1010", "1000", false)] {
        let (code, v) = fly_json(&[
            &fixture(name),
            "--in-process",
            "--unknown-map",
            "--seed",
            seed,
        ]);
        assert_clean(name, code, &v);
        assert_eq!(v["ending"], "reached_goal", "{name}: {v}");
        if refits {
            assert!(num(&v, "refits_from_rest") >= 1.0, "{name}: {v}");
        }
        assert!(
            num(&v, "refits_from_rest") <= num(&v, "replans"),
            "{name}: {v}"
        );
    }
}

/// A wall that pops up across the route and is gone again later, like a door that opens
/// (`door_opens`: it appears at 1 s and disappears at 5 s, while the vehicle flies round its
/// end). With forgetting, rays see through where it was, the learned map forgets it where they
/// crossed it (nothing of it is left there in what the vehicle knew at the end) and the vehicle
/// takes the shorter way through the opened door; the same flight with a map that never
/// forgets (`FlyConfig::forget_learned`, what flew before) goes round the wall's ghost. Both
/// are clean on the truth at every instant and reach the goal. And the same wall staying
/// (`popup`) is still flown round, as a ghost or not.
#[test]
fn a_wall_that_disappears_is_forgotten_and_the_vehicle_takes_the_shorter_way() {
    let (code, ghost) = fly_json(&[&fixture("popup"), "--in-process"]);
    assert_clean("the wall stays", code, &ghost);
    assert_eq!(code, 0, "{ghost}");
    let (code, open) = fly_json(&[&fixture("door_opens"), "--in-process"]);
    assert_clean("the wall goes", code, &open);
    assert_eq!(code, 0, "{open}");
    assert!(num(&open, "replans") >= 1.0, "{open}");
    assert!(num(&open, "forgotten_boxes") > 50.0, "{open}");
    // The straight route is 8 m: it did turn for the wall before it went.
    assert!(num(&open, "flown_path_m") > 8.3, "{open}");

    // Through the library's flight, with forgetting and without: what the vehicle knew at the
    // end, and the way it flew.
    use quadpilot::flight::{self, FlyConfig};
    let m = quadpilot::mission::load(fixture("door_opens")).unwrap();
    let fly = |forget: bool| {
        let cfg = FlyConfig {
            forget_learned: forget,
            ..FlyConfig::default()
        };
        let prep = flight::prepare(&m, &cfg).unwrap();
        let h = quadpilot::app::SimArgs::default()
            .harness(cfg.control_period())
            .unwrap();
        let sc = quadpilot::app::orchestrate::sitl_config_for(&prep.mission, &cfg, h, false);
        let mut v = quadpilot::vehicle::in_process::InProcessVehicle::from_config(&sc).unwrap();
        let f = flight::fly(&prep, &mut v, &cfg).unwrap();
        let metrics = flight::metrics(&prep, &f);
        assert_eq!(f.ending, flight::Ending::ReachedGoal, "forget = {forget}");
        assert!(!metrics.collided, "forget = {forget}: {metrics:?}");
        assert!(
            metrics.min_clearance_m >= m.robot_radius,
            "forget = {forget}: {metrics:?}"
        );
        // Where the flown path crosses the wall's plane (x = 5.1).
        let at = |k: &flight::Tick| k.truth.unwrap_or(k.state).position;
        let y_at_wall = f
            .ticks
            .windows(2)
            .find(|w| at(&w[0]).x < 5.1 && at(&w[1]).x >= 5.1)
            .map(|w| at(&w[1]).y)
            .expect("it crosses the wall's plane");
        (f, metrics, y_at_wall)
    };
    let (f, open, y_open) = fly(true);
    let (_, kept, y_kept) = fly(false);
    eprintln!(
        "flown path: {:.2} m forgetting (through the wall's plane at y = {y_open:.2}), {:.2} m with the ghost kept (y = {y_kept:.2}); popup's {:.2} m",
        open.flown_path_m,
        kept.flown_path_m,
        num(&ghost, "flown_path_m")
    );
    assert_eq!(kept.forgotten_boxes, 0);
    // Forgetting flies through the opened door (the wall spanned y 0-4.5), the ghost round
    // its end, and farther.
    let wall = m.dynamic_blocks[0].block;
    assert!(y_open < wall.max.y - 0.5, "{y_open}");
    assert!(y_kept > wall.max.y, "{y_kept}");
    assert!(
        open.flown_path_m + 0.5 < kept.flown_path_m,
        "{} m against the ghost's {} m",
        open.flown_path_m,
        kept.flown_path_m
    );
    assert!(open.flight_time_s < kept.flight_time_s, "{open:?} {kept:?}");

    let d = f.discovery.expect("a discovering flight");
    let ghosts = d
        .learned_boxes
        .iter()
        .filter(|c| c.intersects(&wall))
        .count();
    // Where rays from the detour crossed the wall's place — its end, 2 m of it, at the
    // heights the vehicle flew — nothing is left. (Not yet all of it: rays that leave through
    // the floor or the ceiling right after it, or meet it more than 3 m away, see through
    // nothing, so its top and bottom bands and its far end stay ghosts; they do not block the
    // way flown.)
    let crossed = quadpilot::world::Aabb::from_extents([4.9, 5.3, 2.5, 4.6, 1.0, 2.0]);
    let left = d
        .learned_boxes
        .iter()
        .filter(|c| c.intersects(&wall) && c.intersects(&crossed))
        .count();
    eprintln!(
        "{} cells learned, {} boxes forgotten, {} shortcut replans ({} flown); {ghosts} cells on the wall, {left} where the rays crossed",
        d.learned_boxes.len(),
        d.forgotten,
        d.shortcut_tries,
        d.shortcuts
    );
    assert!(d.shortcuts >= 1, "{} shortcuts", d.shortcuts);
    assert_eq!(
        left, 0,
        "the learned map still holds {left} cells of the wall where rays crossed it"
    );
}
