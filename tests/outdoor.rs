//! Outdoor scale (issue 16 item 4): maps hundreds of metres to kilometres across are normal
//! missions. Each leg is planned through the real pipeline (`flight::prepare`: the grid at the
//! resolution chosen for the map's size, the straight segment where it is clear, else A*, then
//! — for the 300 m field — the trajectory fit with clearance repair and a flight), and checked
//! for what it must guarantee:
//!
//! - clearance: every planned segment keeps the robot radius + margin from the exact map, and the
//!   fitted trajectory the robot radius;
//! - quality: a leg with line of sight is flown straight; a leg around a block is within 3 % of
//!   the shortest way around it;
//! - the grid stays within the rule's cell budget, and planning memory far below 200 MB.
//!
//! How long planning takes is measured by `benches/planner.rs` (group `field`), not here.
//!
//! The fixtures: `tests/fixtures/field/field.json` is issue 16's 300 m × 300 m × 40 m field under
//! QGroundControl's `simple_square.plan`, `field_6km.json` a 6.2 km field under its
//! `PX4SITL-PX4-MultiRotor.plan` (both plans in `tests/fixtures/qgc/`, PROVENANCE.md there); the
//! first test checks each field's route is its plan's items, projected.

use nalgebra::Vector3;
use quadpilot::flight::prepare::{
    check_fixed_resolution, grid_resolution, plan_route, Leg, PlanningGrid,
};
use quadpilot::flight::{self, FlyConfig, Prepared};
use quadpilot::geo::{global_to_enu, LatLonAlt};
use quadpilot::mission::{self, Mission};
use quadpilot::occupancy::{OccupancyGrid, AUTO_MAX_CELLS};
use quadpilot::planner::{segment_clearance_exact, segment_is_clear, Plan};
use quadpilot::vehicle::in_process::InProcessVehicle;
use quadpilot::world::{polyline_length, Aabb};
use std::path::{Path, PathBuf};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

fn load(rel: &str) -> Mission {
    mission::load(fixture(rel)).unwrap_or_else(|e| panic!("{e}"))
}

/// The positions of a QGroundControl plan's items that have one (takeoff, waypoint, loiter,
/// land), in the mission's local frame: `(x, y, Some(z))`, `z` `None` where the plan leaves the
/// altitude out (terrain mode without terrain data) or lands.
fn plan_points(rel: &str, m: &Mission) -> Vec<(Vector3<f64>, Option<f64>)> {
    let text = std::fs::read_to_string(fixture(rel)).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let home = doc["mission"]["plannedHomePosition"][2].as_f64().unwrap();
    let mut out = Vec::new();
    for it in doc["mission"]["items"].as_array().unwrap() {
        let cmd = it["command"].as_u64().unwrap();
        if ![16, 19, 21, 22].contains(&cmd) {
            continue;
        }
        let p = &it["params"];
        let (lat, lon) = (p[4].as_f64().unwrap(), p[5].as_f64().unwrap());
        // Frame 3: relative to home; frame 0: AMSL; null: no altitude.
        let alt = p[6]
            .as_f64()
            .filter(|_| cmd != 21)
            .map(|a| match it["frame"].as_u64() {
                Some(3) => home + a,
                Some(0) => a,
                f => panic!("frame {f:?}"),
            });
        let local = global_to_enu(
            &m.origin,
            &LatLonAlt {
                lat,
                lon,
                alt: alt.unwrap_or(m.origin.alt),
            },
        );
        out.push((local, alt.map(|_| local.z)));
    }
    out
}

fn assert_close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() < 1e-6, "{what}: {a} vs {b}");
}

#[test]
fn each_field_flies_its_plans_items() {
    // The square: home is local (150, 150, 0); the route is the five items (takeoff at home).
    let m = load("field/field.json");
    let home = global_to_enu(
        &m.origin,
        &LatLonAlt {
            lat: 47.397742,
            lon: 8.545594,
            alt: 488.0,
        },
    );
    for (a, want) in [home.x, home.y, home.z]
        .into_iter()
        .zip([150.0, 150.0, 0.0])
    {
        assert_close(a, want, "home");
    }
    let items = plan_points("qgc/simple_square.plan", &m);
    let route = m.route();
    assert_eq!(items.len(), route.len());
    for (i, ((p, z), q)) in items.iter().zip(&route).enumerate() {
        assert_close(p.x, q.x, &format!("item {i} x"));
        assert_close(p.y, q.y, &format!("item {i} y"));
        assert_close(z.unwrap(), q.z, &format!("item {i} z"));
    }
    // The block stands across the north leg (items 1 → 2) and nothing else.
    let r = m.inflation();
    let clear: Vec<bool> = route
        .windows(2)
        .map(|w| segment_is_clear(&m.world, &w[0], &w[1], r))
        .collect();
    assert_eq!(clear, [true, false, true, true]);

    // The 6 km field: home is the origin; the route is home, then the plan's items in order.
    let m = load("field/field_6km.json");
    let items = plan_points("qgc/PX4SITL-PX4-MultiRotor.plan", &m);
    let route = m.route();
    assert_eq!(items.len() + 1, route.len());
    assert_eq!(route[0], Vector3::new(0.0, 0.0, 20.0));
    for (i, ((p, z), q)) in items.iter().zip(&route[1..]).enumerate() {
        assert_close(p.x, q.x, &format!("item {i} x"));
        assert_close(p.y, q.y, &format!("item {i} y"));
        if let Some(z) = z {
            assert_close(*z, q.z, &format!("item {i} z"));
        }
    }
    // Six legs cross a building (each a different one), three are clear.
    let crossed: Vec<usize> = route
        .windows(2)
        .filter(|w| !segment_is_clear(&m.world, &w[0], &w[1], m.inflation()))
        .map(|w| {
            let hit: Vec<usize> = (0..m.world.blocks.len())
                .filter(|&b| {
                    quadpilot::planner::segment_box_distance(&w[0], &w[1], &m.world.blocks[b])
                        < m.inflation()
                })
                .collect();
            assert_eq!(hit.len(), 1, "{w:?} crosses {hit:?}");
            hit[0]
        })
        .collect();
    let mut sorted = crossed.clone();
    sorted.sort();
    assert_eq!(sorted, [0, 1, 2, 3, 4, 5], "{crossed:?}");
}

/// What every planned leg must satisfy; `shortest(leg)` is the length of the shortest way around
/// for a blocked leg (up to the rounding of the inflated block's edges).
fn check_legs(m: &Mission, legs: &[Plan], shortest: impl Fn(usize) -> f64) {
    let r = m.inflation();
    let route = m.route();
    assert_eq!(legs.len(), route.len() - 1);
    for (i, (leg, w)) in legs.iter().zip(route.windows(2)).enumerate() {
        let (from, to) = (w[0], w[1]);
        let straight = (to - from).norm();
        println!(
            "{} leg {i}: {:.1} m straight, planned {:.3} m, {} waypoints, expanded {}, grid {:?}, \
             {:.1} MB",
            m.name,
            straight,
            leg.path_length,
            leg.waypoints.len(),
            leg.expanded,
            leg.grid_dims,
            leg.memory_bytes as f64 / 1e6
        );
        assert_eq!(leg.waypoints.first(), Some(&from));
        assert_eq!(leg.waypoints.last(), Some(&to));
        for s in leg.waypoints.windows(2) {
            let c = segment_clearance_exact(&m.world, &s[0], &s[1]);
            assert!(c >= r - 1e-9, "leg {i}: segment {s:?} clearance {c} < {r}");
        }
        let cells: usize = leg.grid_dims.iter().product();
        assert!(cells as u64 <= AUTO_MAX_CELLS, "leg {i}: {cells} cells");
        assert!(
            leg.memory_bytes < 50_000_000,
            "leg {i}: {} B",
            leg.memory_bytes
        );
        assert!((leg.path_length - polyline_length(&leg.waypoints)).abs() < 1e-9);
        if segment_is_clear(&m.world, &from, &to, r) {
            assert_eq!(leg.waypoints, [from, to], "leg {i} has line of sight");
            assert_eq!(leg.path_length, straight);
        } else {
            let best = shortest(i);
            assert!(leg.expanded > 0, "leg {i} is blocked: searched");
            assert!(
                leg.path_length >= best - 0.1 && leg.path_length <= 1.03 * best,
                "leg {i}: planned {:.3} m, the shortest way around is {best:.3} m",
                leg.path_length
            );
        }
    }
}

/// [`check_legs`] for a prepared mission, and its trajectory's clearance.
fn check_prepared(m: &Mission, prep: &Prepared, shortest: impl Fn(usize) -> f64) {
    check_legs(m, &prep.legs, shortest);
    println!(
        "{}: planning {:.1} ms, trajectory {:.1} ms ({} segments, {:.0} s, fit {:?} rounds)",
        m.name,
        prep.planning_ms,
        prep.trajectory_ms,
        prep.trajectory.segments().len(),
        prep.trajectory.duration(),
        prep.fit.iterations
    );
    assert_eq!(prep.waypoints.first(), Some(&m.start));
    assert_eq!(prep.waypoints.last(), Some(&m.goal));
    // The trajectory: the fit's own clearance target (radius + half the margin), and a denser
    // sampling here that it keeps the robot radius from the exact map.
    assert!(
        prep.fit.min_clearance >= m.robot_radius + 0.5 * m.margin - 1e-9,
        "{:?}",
        prep.fit
    );
    let (t0, t1) = (
        prep.trajectory.knot_times()[0],
        *prep.trajectory.knot_times().last().unwrap(),
    );
    let n = ((t1 - t0) / 0.02).ceil() as usize;
    let worst = (0..=n)
        .map(|k| {
            m.world.clearance(
                &prep
                    .trajectory
                    .position(t0 + (t1 - t0) * k as f64 / n as f64),
            )
        })
        .fold(f64::INFINITY, f64::min);
    assert!(worst >= m.robot_radius, "trajectory clearance {worst}");
}

/// The shortest of the three ways past `block` for a leg that runs mostly along x through it —
/// over the top, around its north side, around its south side — as polylines through the
/// corners of the block inflated by `r` as a box. Each is checked clear against the exact map;
/// the true shortest path rounds those corners, a few centimetres shorter.
fn shortest_past(m: &Mission, from: Vector3<f64>, to: Vector3<f64>, block: &Aabb) -> f64 {
    let r = m.inflation();
    let (x_in, x_out) = if from.x > to.x {
        (block.max.x + r, block.min.x - r)
    } else {
        (block.min.x - r, block.max.x + r)
    };
    let at = |x: f64, y: f64, z: f64| Vector3::new(x, y, z);
    let candidates = [
        // over
        [
            from,
            at(x_in, from.y, block.max.z + r),
            at(x_out, to.y, block.max.z + r),
            to,
        ],
        // north, south
        [
            from,
            at(x_in, block.max.y + r, from.z),
            at(x_out, block.max.y + r, to.z),
            to,
        ],
        [
            from,
            at(x_in, block.min.y - r, from.z),
            at(x_out, block.min.y - r, to.z),
            to,
        ],
    ];
    candidates
        .iter()
        .filter(|c| {
            c.windows(2)
                .all(|s| segment_is_clear(&m.world, &s[0], &s[1], r))
        })
        .map(|c| polyline_length(c))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn the_300m_field_plans_every_leg_clear_and_near_shortest() {
    let m = load("field/field.json");
    // The mission asks for nothing (0.1 m, the default); the rule coarsens it to its budget.
    assert_eq!(m.resolution, Vector3::repeat(0.1));
    let res = grid_resolution(&m.world, &m.resolution, None);
    assert_eq!(res, Vector3::repeat(0.96));
    let prep = flight::prepare(&m, &FlyConfig::default()).unwrap_or_else(|e| panic!("{e:#}"));
    let route = m.route();
    let block = m.world.blocks[0];
    let north = shortest_past(&m, route[1], route[2], &block);
    assert!(north.is_finite() && north < 153.0, "{north}");
    check_prepared(&m, &prep, |i| {
        assert_eq!(i, 1, "only the north leg is blocked");
        north
    });
}

#[test]
fn the_6km_field_plans_every_leg_clear_and_near_shortest() {
    let m = load("field/field_6km.json");
    let res = grid_resolution(&m.world, &m.resolution, None);
    assert_eq!(res, Vector3::repeat(12.5));
    // The planning steps of `flight::prepare`, without its trajectory fit: on this 27 km route
    // the fit's clearance sampling (every 0.01 m of arc, each repair round) takes ~30 s, which
    // is the trajectory's business, not the planner's (the 300 m field above is prepared whole).
    let grid = PlanningGrid::for_mission(&m, None, m.inflation());
    let route = m.route();
    let legs: Vec<Leg> = route[1..]
        .iter()
        .map(|&to| Leg { to, speed: None })
        .collect();
    let planned = plan_route(&m.world, &grid, route[0], &legs).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(planned.waypoints.first(), Some(&m.start));
    assert_eq!(planned.waypoints.last(), Some(&m.goal));
    // Around a 60–200 m building on a 2–3 km leg, the shortest way is within 0.2 % of the
    // straight segment; 3 % of that is the bound.
    check_legs(&m, &planned.legs, |i| (route[i + 1] - route[i]).norm());
}

#[test]
fn course_maps_keep_their_resolution() {
    // The rule must leave every mission of `missions/` at its own resolution (their golden
    // flights in tests/missions.rs depend on it), and the navigator's grid
    // (`PlanningGrid::for_mission`) is `fly`'s.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions");
    let json_in = |dir: &Path| {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        v.sort();
        v
    };
    let missions = json_in(&root);
    assert_eq!(missions.len(), 8);
    for p in &missions {
        let m = mission::load(p).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            grid_resolution(&m.world, &m.resolution, None),
            m.resolution,
            "{p:?}"
        );
        let g = PlanningGrid::for_mission(&m, None, m.inflation());
        assert_eq!(g.opts.resolution, m.resolution, "{p:?}");
        assert_eq!(g.grid.resolution(), m.resolution, "{p:?}");
    }
    // The course's raw maps (some have no start or goal): their bounds at their resolution.
    let course = json_in(&root.join("course"));
    assert_eq!(course.len(), 8);
    for p in &course {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        let e: Vec<f64> = v["bounds"]["extents"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let bounds = Aabb::from_extents(e.try_into().unwrap());
        let res = match &v["resolution"] {
            serde_json::Value::Array(a) => {
                Vector3::from_iterator(a.iter().map(|x| x.as_f64().unwrap()))
            }
            serde_json::Value::Null => Vector3::repeat(0.1),
            x => Vector3::repeat(x.as_f64().unwrap()),
        };
        assert_eq!(OccupancyGrid::auto_resolution(&bounds, &res), res, "{p:?}");
    }
}

#[test]
fn a_fixed_resolution_overrides_the_rule_within_its_cap() {
    let m = load("field/field.json");
    let w = &m.world;
    assert_eq!(
        grid_resolution(w, &m.resolution, Some(0.5)),
        Vector3::repeat(0.5)
    );
    // 0.3 m: 134M cells, within the cap; 0.1 m (the 3.6G-cell grid) is refused and the
    // pipeline falls back to the rule.
    assert!(check_fixed_resolution(w, 0.3).is_ok());
    let e = check_fixed_resolution(w, 0.1).unwrap_err();
    assert!(e.contains("3.600e9"), "{e}");
    assert_eq!(
        grid_resolution(w, &m.resolution, Some(0.1)),
        Vector3::repeat(0.96)
    );
    assert!(check_fixed_resolution(w, 0.0).is_err());
    assert!(check_fixed_resolution(w, f64::NAN).is_err());
    // A fixed resolution is what the grid is built at (the rule does not touch it).
    let g = PlanningGrid::for_mission(&m, Some(2.0), m.inflation());
    assert_eq!(g.grid.dims(), [150, 150, 20]);
    assert_eq!(
        OccupancyGrid::cell_count_for(&w.bounds, &Vector3::repeat(2.0)),
        450_000.0
    );
}

#[test]
fn the_300m_field_is_flown_end_to_end() {
    let m = load("field/field.json");
    let cfg = FlyConfig::default();
    let prep = flight::prepare(&m, &cfg).unwrap_or_else(|e| panic!("{e:#}"));
    let harness = quadpilot::app::SimArgs::default()
        .harness(cfg.control_period())
        .unwrap();
    let sc = quadpilot::app::orchestrate::sitl_config_for(&m, &cfg, harness, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let fl = flight::fly(&prep, &mut v, &cfg).unwrap();
    let met = flight::metrics(&prep, &fl);
    println!(
        "field: reached {} collided {} clearance {:.3} m  RMS {:.2} cm  max {:.2} cm  flight \
         {:.1} s  path {:.1} m  flown {:.1} m",
        met.reached_goal,
        met.collided,
        met.min_clearance_m,
        met.rms_error_m * 100.0,
        met.max_error_m * 100.0,
        met.flight_time_s,
        met.path_length_m,
        met.flown_path_m
    );
    assert!(met.reached_goal && !met.collided, "{met:?}");
    assert!(met.min_clearance_m >= m.robot_radius, "{met:?}");
    assert!(met.rms_error_m <= 0.02, "{met:?}");
    assert!(met.flown_path_m >= 0.99 * met.path_length_m, "{met:?}");
}
