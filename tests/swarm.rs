//! Swarm missions (issue 14 items 1–2): seeded random swarms in the course maps planned and
//! checked independently of the planner's own check — every pair at every 10 ms sample keeps
//! the downwash-aware separation, every trajectory starts at its start and ends at its goal at
//! rest and clears the map; a corridor swap that prioritised planning cannot solve is solved
//! by the CBS fallback; each invalid swarm is refused with exit 2 and its message.

mod common;

use nalgebra::Vector3;
use quadpilot::mission::{self, SwarmVehicle};
use quadpilot::swarm::{self, cbs, spacetime, Method, SwarmOptions, SwarmPlan};
use quadpilot::world::{Aabb, World};
use std::path::Path;

/// Downwash-aware distance, written out again here so the check does not trust the planner's.
fn ellipsoid(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let d = a - b;
    (d.x * d.x + d.y * d.y + (d.z / 2.5) * (d.z / 2.5)).sqrt()
}

/// Every property the plan promises, checked from its trajectories alone.
fn check_plan(world: &World, vehicles: &[SwarmVehicle], plan: &SwarmPlan, opts: &SwarmOptions) {
    assert_eq!(plan.vehicles.len(), vehicles.len());
    let end = plan
        .vehicles
        .iter()
        .map(|v| v.trajectory.duration())
        .fold(0.0, f64::max);
    let samples = (end / 0.01).ceil() as usize + 2;
    let mut min_sep = f64::INFINITY;
    for k in 0..=samples {
        let t = k as f64 * 0.01;
        let p: Vec<Vector3<f64>> = plan
            .vehicles
            .iter()
            .map(|v| v.trajectory.position(t))
            .collect();
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let d = ellipsoid(&p[i], &p[j]);
                min_sep = min_sep.min(d);
                assert!(
                    d >= opts.separation - 1e-9,
                    "vehicles {i} and {j} {d:.3} m apart at t = {t:.2} s"
                );
            }
        }
    }
    if vehicles.len() > 1 {
        assert!(
            (min_sep - plan.min_separation).abs() < 1e-6,
            "{min_sep} vs {}",
            plan.min_separation
        );
    }
    for (i, (v, p)) in vehicles.iter().zip(&plan.vehicles).enumerate() {
        let tr = &p.trajectory;
        let s0 = tr.sample(0.0);
        let s1 = tr.sample(tr.duration());
        assert!(
            (s0.pos - v.start).norm() < 1e-9,
            "vehicle {i} starts at {:?}",
            s0.pos
        );
        assert!(
            (s1.pos - v.goal).norm() < 1e-9,
            "vehicle {i} ends at {:?}",
            s1.pos
        );
        assert!(
            s0.vel.norm() < 1e-9 && s0.acc.norm() < 1e-9,
            "vehicle {i} not at rest at start"
        );
        assert!(
            s1.vel.norm() < 1e-9 && s1.acc.norm() < 1e-9,
            "vehicle {i} not at rest at goal"
        );
        let mut per = Vec::new();
        quadpilot::trajectory::fit::sampled_clearance(world, tr, 0.01, opts.robot_radius, &mut per);
        let c = per.iter().map(|m| m.0).fold(f64::INFINITY, f64::min);
        assert!(
            c >= opts.robot_radius,
            "vehicle {i} comes {c:.3} m from the map"
        );
        for w in &v.waypoints {
            let near = (0..=((tr.duration() / 0.01) as usize))
                .map(|k| (tr.position(k as f64 * 0.01) - w).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(near < 0.01, "vehicle {i} misses waypoint {w:?} by {near}");
        }
    }
}

/// A tiny deterministic generator (splitmix64).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// `n` random vehicles in `world`: starts and goals each with clearance for the inflation plus
/// 5 cm, starts (and goals) at least 0.6 m apart.
fn random_swarm(world: &World, n: usize, seed: u64, inflation: f64) -> Vec<SwarmVehicle> {
    let mut rng = Rng(seed);
    let b = world.bounds;
    let mut point = |taken: &[Vector3<f64>]| loop {
        let p = Vector3::new(
            b.min.x + rng.next() * (b.max.x - b.min.x),
            b.min.y + rng.next() * (b.max.y - b.min.y),
            b.min.z + rng.next() * (b.max.z - b.min.z),
        );
        if world.clearance(&p) >= inflation + 0.05 && taken.iter().all(|q| ellipsoid(&p, q) >= 0.6)
        {
            return p;
        }
    };
    let mut starts = Vec::new();
    let mut goals = Vec::new();
    for _ in 0..n {
        let s = point(&starts);
        starts.push(s);
        let g = point(&goals);
        goals.push(g);
    }
    starts
        .into_iter()
        .zip(goals)
        .map(|(start, goal)| SwarmVehicle {
            start,
            goal,
            waypoints: Vec::new(),
        })
        .collect()
}

#[test]
fn seeded_random_swarms_in_the_course_maps_keep_separation() {
    let maps = [
        "maze",
        "forest",
        "window",
        "over_under",
        "grid_forest",
        "custom_pillars",
    ];
    let mut planned = 0;
    let mut tried = 0;
    let mut methods = std::collections::BTreeMap::new();
    for (m, name) in maps.iter().enumerate() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("missions/{name}.json"));
        let mission = mission::load(&path).unwrap();
        let world = mission.known_world();
        let opts = SwarmOptions::for_mission(&mission);
        for seed in 0..8u64 {
            let n = 3 + (seed as usize % 4);
            let vehicles = random_swarm(&world, n, 1000 * m as u64 + seed, opts.inflation);
            tried += 1;
            match swarm::plan(&world, &mission.resolution, &vehicles, &opts) {
                Ok(plan) => {
                    check_plan(&world, &vehicles, &plan, &opts);
                    *methods.entry(plan.method.name()).or_insert(0) += 1;
                    planned += 1;
                }
                // A random point can sit where the swarm grid has no cell or no path (a gap
                // narrower than about two cells plus the inflation): refused, never mis-planned.
                // The single-vehicle pipeline must then find no path for it either.
                Err(
                    e @ (swarm::SwarmError::Isolated { vehicle, .. }
                    | swarm::SwarmError::NoPath { vehicle, .. }),
                ) => {
                    let mut one = mission.clone();
                    one.start = vehicles[vehicle].start;
                    one.goal = vehicles[vehicle].goal;
                    let alone =
                        quadpilot::flight::prepare(&one, &quadpilot::flight::FlyConfig::default());
                    println!("{name} seed {seed}: refused: {e}");
                    assert!(
                        alone.is_err(),
                        "{name} seed {seed}: the swarm refused vehicle {vehicle}, which plans alone"
                    );
                }
                Err(e) => panic!("{name} seed {seed} ({n} vehicles): {e}"),
            }
        }
    }
    println!("planned {planned} of {tried} random swarms: {methods:?}");
    assert!(
        planned * 10 >= tried * 8,
        "only {planned} of {tried} planned"
    );
}

/// A corridor one vehicle wide with a niche beside it, on a 0.5 m grid (inflation 14 cm,
/// the walls 15 cm from the free cells): the row
/// y ∈ [0.5, 1.0], x ∈ [0.5, 4.5] (cells 1–8), one layer z ∈ [0.5, 1.0], and the niche beside
/// row cell 5 (x ∈ [2.5, 3.0], y ∈ [1.0, 1.5]). A starts in cell 4 bound east for cell 7, B in
/// cell 5 bound west for cell 1. B, the longer trip, is planned first and runs straight at A
/// (its only shortest path), who can neither outrun it to the dead end nor slip into the niche
/// (that diagonal move passes within 0.22 m of B), so prioritised planning fails; the team's
/// plan is for B to step into the niche first and A to pass beside it.
fn corridor() -> (World, Vec<SwarmVehicle>, SwarmOptions) {
    let wall = |e: [f64; 6]| Aabb::from_extents(e);
    let world = World {
        bounds: Aabb::from_extents([0.0, 5.0, 0.0, 2.0, 0.0, 1.5]),
        blocks: vec![
            wall([0.0, 5.0, 0.0, 0.35, 0.0, 1.5]),
            wall([0.0, 2.35, 1.15, 2.0, 0.0, 1.5]),
            wall([3.15, 5.0, 1.15, 2.0, 0.0, 1.5]),
            wall([2.5, 3.0, 1.65, 2.0, 0.0, 1.5]),
            wall([0.0, 5.0, 0.0, 2.0, 0.0, 0.35]),
            wall([0.0, 5.0, 0.0, 2.0, 1.15, 1.5]),
        ],
    };
    let opts = SwarmOptions {
        cell: Some(0.5),
        inflation: 0.14,
        robot_radius: 0.03,
        separation: 0.3,
        smoothing_margin: 0.05,
        reorder_attempts: 0,
        ..SwarmOptions::default()
    };
    let at = |i: f64, j: f64| Vector3::new(0.25 + 0.5 * i, 0.25 + 0.5 * j, 0.75);
    let vehicles = vec![
        SwarmVehicle {
            start: at(4.0, 1.0),
            goal: at(7.0, 1.0),
            waypoints: Vec::new(),
        },
        SwarmVehicle {
            start: at(5.0, 1.0),
            goal: at(1.0, 1.0),
            waypoints: Vec::new(),
        },
    ];
    (world, vehicles, opts)
}

#[test]
fn a_corridor_swap_prioritised_planning_cannot_solve_is_solved_by_cbs() {
    let (world, vehicles, opts) = corridor();
    let cell = opts.cell.unwrap();
    let grid = spacetime::SwarmGrid::new(quadpilot::occupancy::OccupancyGrid::build(
        &world,
        Vector3::repeat(cell),
        opts.inflation,
    ));
    let free = (0..grid.len() as u32).filter(|&c| grid.is_free(c)).count();
    assert_eq!(free, 9, "the corridor's 8 cells and the niche");
    let tasks = swarm::tasks(&world, &grid, &vehicles, cell, opts.inflation).unwrap();
    let required = opts.separation + 2.0 * opts.smoothing_margin;
    // The planner's order (longest trip first) is B then A: B goes straight through A.
    let r = swarm::prioritized(&grid, &tasks, &[1, 0], required, 1.0, 40, 1.0);
    assert_eq!(r.err().map(|e| e.0), Some(0), "A found no path behind B");
    let out = cbs::solve(&grid, &tasks, required, 40, 2000, 1.0).expect("CBS solves the swap");
    assert!(cbs::first_conflict(&tasks, &out.paths, required).is_none());
    let plan = swarm::plan(&world, &Vector3::repeat(cell), &vehicles, &opts).unwrap();
    assert!(
        matches!(plan.method, Method::Cbs { .. }),
        "{:?}: {:?}",
        plan.method,
        plan.vehicles
            .iter()
            .map(|v| v
                .steps
                .iter()
                .map(|p| ((p.x * 2.0) as i32, (p.y * 2.0) as i32))
                .collect::<Vec<_>>())
            .collect::<Vec<_>>()
    );
    check_plan(&world, &vehicles, &plan, &opts);
}

#[test]
fn the_hall_swarm_plans_on_the_command_line() {
    let r = common::run(&["plan", "tests/fixtures/hall/hall_swarm20.json", "--json"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(v["vehicles"].as_array().unwrap().len(), 20);
    assert!(common::num(&v, "min_separation_m") >= 0.3, "{v}");
    let text = common::run(&["plan", "tests/fixtures/hall/hall_swarm20.json"]);
    assert_eq!(text.code, Some(0));
    assert!(
        text.stdout.contains("minimum separation"),
        "{}",
        text.stdout
    );
    assert!(text.stdout.contains("vehicle 19:"), "{}", text.stdout);
    // Commands that fly one vehicle refuse it rather than fly its first vehicle.
    let swarm = "tests/fixtures/hall/hall_swarm20.json";
    for args in [
        vec!["compare", swarm, "--out", "target/swarm_refused_compare"],
        vec!["sitl", "--mission", swarm],
    ] {
        let r = common::run(&args);
        assert_eq!(r.code, Some(2), "{args:?}: {}", r.stderr);
        assert!(
            r.stderr.contains("not by this command"),
            "{args:?}: {}",
            r.stderr
        );
    }
    // `serve` serves a swarm (tests/serve_swarm.rs), on SITLs of its own only.
    let r = common::run(&["serve", swarm, "--sitl", "127.0.0.1:9"]);
    assert_eq!(r.code, Some(2), "serve --sitl: {}", r.stderr);
    assert!(
        r.stderr.contains("--sitl ADDR names one vehicle"),
        "serve --sitl: {}",
        r.stderr
    );
    let r = common::run(&["upload", swarm, "--to", "udp:127.0.0.1:9"]);
    assert_eq!(r.code, Some(2), "upload: {}", r.stderr);
    assert!(
        r.stderr.contains("no single mission to upload"),
        "upload: {}",
        r.stderr
    );
    let r = common::run(&["export", swarm, "--plan", "target/swarm_refused.plan"]);
    assert_eq!(r.code, Some(2), "export: {}", r.stderr);
    assert!(r.stderr.contains("a swarm mission"), "export: {}", r.stderr);
}

#[test]
fn invalid_swarms_are_refused_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let base = r#"{"bounds": {"extents": [0, 10, 0, 10, 0, 3]},
        "blocks": [{"extents": [4, 5, 0, 8, 0, 3]}], VEHICLES}"#;
    let vehicles = |v: &str| base.replace("VEHICLES", v);
    let many: Vec<String> = (0..255)
        .map(|k| {
            format!(
                r#"{{"start": [{}, {}, 1], "goal": [{}, {}, 2]}}"#,
                0.5 + 0.3 * (k % 10) as f64,
                0.5 + 0.35 * (k / 10) as f64,
                6.0 + 0.3 * (k % 10) as f64,
                0.5 + 0.35 * (k / 10) as f64
            )
        })
        .collect();
    let many = format!(r#""vehicles": [{}]"#, many.join(","));
    let cases = [
        (
            r#""vehicles": [{"start": [1, 1, 1], "goal": [9, 1, 1]}, {"start": [1.2, 1, 1], "goal": [9, 3, 1]}]"#.to_string(),
            "vehicles[1].start: 0.200 m from vehicles[0].start",
        ),
        (
            // 0.6 m apart vertically is 0.24 m downwash-aware: too close.
            r#""vehicles": [{"start": [1, 1, 1], "goal": [9, 1, 1]}, {"start": [1, 3, 1], "goal": [9, 1, 1.6]}]"#.to_string(),
            "vehicles[1].goal: 0.240 m from vehicles[0].goal",
        ),
        (
            r#""vehicles": [{"start": [1, 1, 1], "goal": [9, 1, 1]}, {"start": [4.5, 3, 1], "goal": [9, 3, 1]}]"#.to_string(),
            "vehicles[1].start: [4.5, 3, 1] is inside blocks[0]",
        ),
        (many, "more than the 254 MAVLink system ids"),
        (
            r#""start": [1, 1, 1], "vehicles": [{"start": [1, 1, 1], "goal": [9, 1, 1]}]"#.to_string(),
            "start: a swarm mission gives each vehicle its own",
        ),
        (
            r#""vehicles": [{"start": [1, 1, 1], "goal": [9, 1, 1], "speed": 2}]"#.to_string(),
            "vehicles[0].speed: unknown field",
        ),
        (
            r#""separation_m": -1, "vehicles": [{"start": [1, 1, 1], "goal": [9, 1, 1]}]"#.to_string(),
            "separation_m: must be a positive",
        ),
    ];
    for (k, (v, needle)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("swarm{k}.json"));
        std::fs::write(&path, vehicles(v)).unwrap();
        let r = common::run(&["plan", path.to_str().unwrap()]);
        assert_eq!(r.code, Some(2), "case {k}: {}", r.stderr);
        assert!(
            r.stderr.contains(needle),
            "case {k}: expected {needle:?} in {}",
            r.stderr
        );
    }
}

#[test]
fn swarm_vehicles_visit_their_waypoints() {
    // Four random vehicles in the forest, each through a random waypoint of its own.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/forest.json");
    let mission = mission::load(&path).unwrap();
    let world = mission.known_world();
    let opts = SwarmOptions::for_mission(&mission);
    let mut vehicles = random_swarm(&world, 4, 77, opts.inflation);
    let extra = random_swarm(&world, 4, 78, opts.inflation);
    for (v, e) in vehicles.iter_mut().zip(&extra) {
        v.waypoints.push(e.start);
    }
    let plan = swarm::plan(&world, &mission.resolution, &vehicles, &opts).unwrap();
    check_plan(&world, &vehicles, &plan, &opts);

    // Waypoints closer than a swarm cell: 2 cm from the start, 2 cm further, and 3 cm from the
    // goal (the random points keep 5 cm more than the inflation from every block) — each is
    // flown through, none counted as reached because its cell was.
    let mut close = random_swarm(&world, 2, 79, opts.inflation);
    for v in close.iter_mut() {
        let nudge = Vector3::new(0.02, 0.0, 0.0);
        v.waypoints = vec![v.start + nudge, v.start + 2.0 * nudge, v.goal - 1.5 * nudge];
    }
    let plan = swarm::plan(&world, &mission.resolution, &close, &opts).unwrap();
    check_plan(&world, &close, &plan, &opts);
}
