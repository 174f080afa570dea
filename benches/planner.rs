//! Planner benchmarks: A* on the course maze at 0.1 m (grid + search, search alone, grid alone),
//! the no-path answer for a walled-off goal at 0.1 m right after it (so its cost reads as a
//! multiple of a maze plan from the same run), and a large map (test_window.json at 0.05 m, 12M
//! voxels) with its peak planning memory; and the outdoor fields (group `field`, issue 16 item 4):
//! the 300 m field of `tests/fixtures/field/field.json` and the 6.2 km one of `field_6km.json`,
//! planned through the pipeline's own rule (`PlanningGrid::for_mission`: the resolution chosen
//! for the map's size, the straight segment where it is clear, else A*), with a sweep of the
//! north leg over resolutions (the measurement behind the rule's cell budget).
//!
//! Group `jps_vs_astar` (issue 12 item 8) times the jump point search against the plain A* (the
//! reference; the JPS is the default) on the same prebuilt grids in the same run: the maze at 0.1 m,
//! the window at 0.05 m (12M voxels) and every other course map at its own resolution, each
//! printed once with both searches' expansions and costs (which must agree). What it counts:
//! the JPS's per-direction stop bits are built once per grid (`OccupancyGrid::prepare_jps`, or
//! the first JPS search on the grid), so `jps+prune_on_prebuilt_grid` is the search and prune
//! on a grid whose stop bits exist (every leg and replan of a flight after its first), and
//! `jps_stop_bits_build` is that one-off build alone; the printed line gives the first search
//! (build included) beside the later ones.
//!
//! Group `whole_plan` times what a flight's planning costs on a prebuilt grid (stop bits built)
//! — the pipeline's `plan_route` + `fit_route` (the JPS from each end, four pruned candidates,
//! a fit of each, the fastest kept; the default lab profile, minimum jerk) — against what it
//! was before (A*, the forward prune, one fit) and the JPS with one fit, same run, on the
//! course maze at 0.1 m and window at 0.05 m.
//!
//! Run with `cargo bench --bench planner` (`-- field` for the fields alone, `-- jps_vs_astar`
//! for the comparison, `-- whole_plan` for the whole plan).

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, SamplingMode};
use nalgebra::Vector3;
use quadpilot::flight::prepare::{self, fit_route, plan_route, Leg, PlanningGrid};
use quadpilot::flight::FlyConfig;
use quadpilot::mission::{self, Mission};
use quadpilot::occupancy::OccupancyGrid;
use quadpilot::planner::{
    plan, plan_on_grid, plan_on_grid_using, plan_on_grid_with, prune, Plan, PlanError, PlanOptions,
    Search, SearchScratch,
};
use quadpilot::trajectory::{self, TrajectoryOptions};
use quadpilot::world::{Aabb, World};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn load(name: &str) -> (World, Vector3<f64>, Vector3<f64>) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("missions/course")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let ext = |v: &serde_json::Value| -> [f64; 6] {
        let a: Vec<f64> = v["extents"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        a.try_into().unwrap()
    };
    let v3 = |v: &serde_json::Value| {
        Vector3::new(
            v[0].as_f64().unwrap(),
            v[1].as_f64().unwrap(),
            v[2].as_f64().unwrap(),
        )
    };
    let world = World {
        bounds: Aabb::from_extents(ext(&v["bounds"])),
        blocks: v["blocks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| Aabb::from_extents(ext(b)))
            .collect(),
    };
    (world, v3(&v["start"]), v3(&v["goal"]))
}

/// Peak resident set of this process so far (includes criterion's own memory).
fn vm_hwm_kb() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn report(label: &str, world: &World, s: Vector3<f64>, g: Vector3<f64>, opts: &PlanOptions) {
    // The planner reads no clock: its phases are timed here, one call each.
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let t0 = Instant::now();
    let grid = OccupancyGrid::build(world, opts.resolution, opts.inflation);
    let grid_ms = ms(t0);
    let t1 = Instant::now();
    let p = plan_on_grid(&grid, world, s, g, opts).expect("plan");
    let search_ms = ms(t1);
    let t2 = Instant::now();
    black_box(prune(world, &p.dense_path, opts.inflation));
    let prune_ms = ms(t2);
    let d = p.grid_dims;
    println!(
        "{label}: {}x{}x{} = {} voxels, expanded {}, dense {} pts, {} waypoints, length {:.3} m; \
         grid {:.2} ms, A* + prune {:.2} ms (prune alone {:.3} ms); planning memory {:.1} MB \
         (grid + A* arrays + open list); process VmHWM {:.1} MB",
        d[0],
        d[1],
        d[2],
        d[0] * d[1] * d[2],
        p.expanded,
        p.dense_path.len(),
        p.waypoints.len(),
        p.path_length,
        grid_ms,
        search_ms,
        prune_ms,
        p.memory_bytes as f64 / 1e6,
        vm_hwm_kb().unwrap_or(0) as f64 / 1e3
    );
}

fn maze(c: &mut Criterion) {
    let (world, s, g) = load("test_maze.json");
    let opts = PlanOptions::uniform(0.1, 0.35);
    report("maze 0.1 m", &world, s, g, &opts);
    let mut group = c.benchmark_group("maze_0.1m");
    group.bench_function("grid+astar+prune", |b| {
        b.iter(|| plan(black_box(&world), s, g, &opts).unwrap())
    });
    let grid = OccupancyGrid::build(&world, opts.resolution, opts.inflation);
    group.bench_function("astar+prune_on_prebuilt_grid", |b| {
        b.iter(|| plan_on_grid(black_box(&grid), &world, s, g, &opts).unwrap())
    });
    group.bench_function("grid_build", |b| {
        b.iter(|| OccupancyGrid::build(black_box(&world), opts.resolution, opts.inflation))
    });
    group.finish();
}

/// The walled-off-goal case of `tests/planner.rs`: a sealed room (walls 0.2 m thick) around the
/// goal in a 20 x 20 x 3 m map; A* must exhaust the start's component (most of the free space)
/// before it can answer `NoPath`.
fn walled_off() -> (World, Vector3<f64>, Vector3<f64>) {
    let mut world = World {
        bounds: Aabb::from_extents([0.0, 20.0, 0.0, 20.0, 0.0, 3.0]),
        blocks: vec![],
    };
    for e in [
        [14.0, 18.0, 14.0, 14.2, 0.0, 3.0],
        [14.0, 18.0, 17.8, 18.0, 0.0, 3.0],
        [14.0, 14.2, 14.0, 18.0, 0.0, 3.0],
        [17.8, 18.0, 14.0, 18.0, 0.0, 3.0],
    ] {
        world.blocks.push(Aabb::from_extents(e));
    }
    (
        world,
        Vector3::new(1.0, 1.0, 1.5),
        Vector3::new(16.0, 16.0, 1.5),
    )
}

/// The answer must be `NoPath` (else the bench would time something else).
fn no_path(r: Result<Plan, PlanError>) -> usize {
    match r {
        Err(PlanError::NoPath { expanded }) => expanded,
        other => panic!("walled-off goal: expected NoPath, got {other:?}"),
    }
}

/// Back-to-back rounds of a maze plan and the walled-off no-path answer (grid + A* each), so
/// that load changes on the machine hit both alike: the median of the per-round ratios. Only
/// with `--bench` (not when `cargo test` runs this binary).
fn no_path_vs_maze() {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let (maze, ms, mg) = load("test_maze.json");
    let (walled, ws, wg) = walled_off();
    let opts = PlanOptions::uniform(0.1, 0.35);
    let time = |f: &dyn Fn()| {
        let t = Instant::now();
        f();
        t.elapsed().as_secs_f64()
    };
    let (mut maze_s, mut walled_s, mut ratio) = (vec![], vec![], vec![]);
    for _ in 0..9 {
        let m = time(&|| {
            for _ in 0..10 {
                black_box(plan(&maze, ms, mg, &opts).unwrap());
            }
        }) / 10.0;
        let w = time(&|| {
            black_box(no_path(plan(&walled, ws, wg, &opts)));
        });
        maze_s.push(m);
        walled_s.push(w);
        ratio.push(w / m);
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "walled-off no-path vs maze plan (grid + search), median of 9 interleaved rounds: maze \
         {:.2} ms, no-path {:.1} ms, no-path / maze = {:.0}x",
        median(maze_s) * 1e3,
        median(walled_s) * 1e3,
        median(ratio)
    );
}

fn walled_off_goal(c: &mut Criterion) {
    no_path_vs_maze();
    // Same resolution and inflation as the maze, so the two groups compare.
    let (world, s, g) = walled_off();
    let opts = PlanOptions::uniform(0.1, 0.35);
    let grid = OccupancyGrid::build(&world, opts.resolution, opts.inflation);
    let d = grid.dims();
    let expanded = no_path(plan_on_grid(&grid, &world, s, g, &opts));
    println!(
        "walled-off goal 0.1 m: {}x{}x{} = {} voxels, {} free, NoPath after expanding {expanded}",
        d[0],
        d[1],
        d[2],
        d[0] * d[1] * d[2],
        grid.free_count()
    );
    let mut group = c.benchmark_group("walled_off_0.1m");
    // A search expands most of 1.2M voxels: flat sampling (the same few iterations per sample)
    // and 20 samples keep the group to seconds.
    group.sampling_mode(SamplingMode::Flat);
    group.sample_size(20);
    group.bench_function("grid+astar_no_path", |b| {
        b.iter(|| no_path(plan(black_box(&world), s, g, &opts)))
    });
    group.bench_function("astar_no_path_on_prebuilt_grid", |b| {
        b.iter(|| no_path(plan_on_grid(black_box(&grid), &world, s, g, &opts)))
    });
    group.bench_function("grid_build", |b| {
        b.iter(|| OccupancyGrid::build(black_box(&world), opts.resolution, opts.inflation))
    });
    group.finish();
}

fn large(c: &mut Criterion) {
    let (world, s, g) = load("test_window.json");
    let opts = PlanOptions::uniform(0.05, 0.35);
    report("window 0.05 m", &world, s, g, &opts);
    let mut group = c.benchmark_group("window_0.05m");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    group.bench_function("grid+astar+prune", |b| {
        b.iter(|| plan(black_box(&world), s, g, &opts).unwrap())
    });
    let grid = OccupancyGrid::build(&world, opts.resolution, opts.inflation);
    group.bench_function("astar+prune_on_prebuilt_grid", |b| {
        b.iter(|| plan_on_grid(black_box(&grid), &world, s, g, &opts).unwrap())
    });
    group.finish();
}

fn field_mission(name: &str) -> Mission {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/field")
        .join(format!("{name}.json"));
    mission::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn route_legs(m: &Mission) -> Vec<Leg> {
    m.route()[1..]
        .iter()
        .map(|&to| Leg { to, speed: None })
        .collect()
}

/// One line per leg of a field through the pipeline (`PlanningGrid::plan`): the leg planned on
/// a fresh thread (cold: its search memory is allocated and faulted in, as a planning thread's
/// first leg is) and again warm (the thread's scratch reused), with what it expanded and held.
fn field_report(m: &Mission) {
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let t0 = Instant::now();
    let grid = PlanningGrid::for_mission(m, None, m.inflation());
    let grid_ms = ms(t0);
    let d = grid.grid.dims();
    let r = grid.opts.resolution;
    println!(
        "{}: grid at {} m, {}x{}x{} = {} cells, {:.2} MB, built in {grid_ms:.2} ms",
        m.name,
        r.x,
        d[0],
        d[1],
        d[2],
        d[0] * d[1] * d[2],
        grid.grid.memory_bytes() as f64 / 1e6
    );
    let route = m.route();
    for (i, w) in route.windows(2).enumerate() {
        let (from, to) = (w[0], w[1]);
        let (cold_ms, plan) = std::thread::scope(|s| {
            s.spawn(|| {
                let t = Instant::now();
                let p = grid.plan(&m.world, from, to).expect("plan");
                (ms(t), p)
            })
            .join()
            .unwrap()
        });
        let warm_ms = (0..5)
            .map(|_| {
                let t = Instant::now();
                black_box(grid.plan(&m.world, from, to).expect("plan"));
                ms(t)
            })
            .fold(f64::INFINITY, f64::min);
        println!(
            "  leg {i}: {:.1} m straight, planned {:.2} m ({} waypoints), expanded {}, \
             {:.2} ms cold / {:.2} ms warm (best of 5), planning memory {:.1} MB, process \
             VmHWM {:.1} MB",
            (to - from).norm(),
            plan.path_length,
            plan.waypoints.len(),
            plan.expanded,
            cold_ms,
            warm_ms,
            plan.memory_bytes as f64 / 1e6,
            vm_hwm_kb().unwrap_or(0) as f64 / 1e3
        );
    }
}

/// The 300 m field's north leg (around its block) at several resolutions, each with a fresh
/// search scratch: grid size, cells expanded, time, memory and path length. Only with `--bench`.
fn field_resolution_sweep(m: &Mission) {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let route = m.route();
    let (from, to) = (route[1], route[2]);
    for res in [2.0, 0.96, 0.76, 0.6, 0.3] {
        let opts = PlanOptions::uniform(res, m.inflation());
        let t0 = Instant::now();
        let grid = OccupancyGrid::build(&m.world, opts.resolution, opts.inflation);
        let grid_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut best = f64::INFINITY;
        let mut plan = None;
        for _ in 0..3 {
            let mut scratch = SearchScratch::new();
            let t = Instant::now();
            let p = plan_on_grid_with(&mut scratch, &grid, &m.world, from, to, &opts).unwrap();
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
            plan = Some(p);
        }
        let p = plan.unwrap();
        println!(
            "  north leg at {res} m: {:.1}M cells (grid {grid_ms:.1} ms), expanded {}, A* + prune \
             {best:.1} ms (best of 3, cold scratch), planning memory {:.1} MB, path {:.2} m",
            grid.cell_count() as f64 / 1e6,
            p.expanded,
            p.memory_bytes as f64 / 1e6,
            p.path_length
        );
    }
}

fn field(c: &mut Criterion) {
    let square = field_mission("field");
    let big = field_mission("field_6km");
    field_report(&square);
    field_resolution_sweep(&square);
    field_report(&big);
    let mut group = c.benchmark_group("field");
    group.sample_size(20);
    for m in [&square, &big] {
        let grid = PlanningGrid::for_mission(m, None, m.inflation());
        let route = m.route();
        let legs = route_legs(m);
        group.bench_function(format!("{}/grid_build", m.name), |b| {
            b.iter(|| PlanningGrid::for_mission(black_box(m), None, m.inflation()))
        });
        // The slowest leg of each field (the A* one with the most expansions).
        let slowest = (0..legs.len())
            .max_by_key(|&i| {
                grid.plan(&m.world, route[i], route[i + 1])
                    .unwrap()
                    .expanded
            })
            .unwrap();
        group.bench_function(format!("{}/leg_{slowest}", m.name), |b| {
            b.iter(|| {
                grid.plan(&m.world, route[slowest], route[slowest + 1])
                    .unwrap()
            })
        });
        group.bench_function(format!("{}/grid+all_legs", m.name), |b| {
            b.iter(|| {
                let g = PlanningGrid::for_mission(black_box(m), None, m.inflation());
                plan_route(&m.world, &g, route[0], &legs).unwrap()
            })
        });
    }
    group.finish();
}

/// One line per map: both searches on the same grid (one scratch, best of `n`), their
/// expansions and the equal optimal cost; for the JPS also its first call, which builds the
/// grid's stop bits, and that build alone on a fresh copy of the grid.
fn compare_line(
    label: &str,
    world: &World,
    s: Vector3<f64>,
    g: Vector3<f64>,
    opts: &PlanOptions,
    n: usize,
) {
    let grid = OccupancyGrid::build(world, opts.resolution, opts.inflation);
    let build_ms = {
        let fresh = grid.clone();
        let t = Instant::now();
        assert!(fresh.prepare_jps());
        t.elapsed().as_secs_f64() * 1e3
    };
    let mut scratch = SearchScratch::new();
    let mut run = |search| {
        let mut best = f64::INFINITY;
        let mut first = None;
        let mut plan = None;
        for _ in 0..n {
            let t = Instant::now();
            let p = plan_on_grid_using(&mut scratch, &grid, world, s, g, opts, search);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            first.get_or_insert(ms);
            best = best.min(ms);
            plan = Some(p);
        }
        (best, first.unwrap(), plan.unwrap())
    };
    let (ta, _, a) = run(Search::AStar);
    let (tj, tj_first, j) = run(Search::Jps);
    match (a, j) {
        (Ok(a), Ok(j)) => {
            assert!((a.grid_cost - j.grid_cost).abs() <= 1e-9 * (1.0 + a.grid_cost));
            println!(
                "{label}: A* {ta:.2} ms ({} expanded) vs JPS {tj:.2} ms ({} jump points) = \
                 {:.1}x (JPS first call, building the stop bits: {tj_first:.2} ms; the build \
                 alone {build_ms:.2} ms); grid cost {:.4} m both; pruned path {:.3} m (A*) / \
                 {:.3} m (JPS)",
                a.expanded,
                j.expanded,
                ta / tj,
                a.grid_cost,
                a.path_length,
                j.path_length
            );
        }
        (a, j) => println!("{label}: A* {a:?} / JPS {j:?}"),
    }
}

/// A labelled planning problem: world, start, goal, options.
type Case = (String, World, Vector3<f64>, Vector3<f64>, PlanOptions);

/// The JPS against the A* it replaced, same grids, same run: the course maze at 0.1 m and
/// window at 0.05 m (the two targets), then every mission of `missions/` as `fly` plans
/// it (its own resolution and inflation, start to goal).
fn jps_vs_astar(c: &mut Criterion) {
    let mut cases: Vec<Case> = vec![];
    for (name, res) in [("test_maze.json", 0.1), ("test_window.json", 0.05)] {
        let (world, s, g) = load(name);
        let label = format!("{} {res} m", name.trim_end_matches(".json"));
        cases.push((label, world, s, g, PlanOptions::uniform(res, 0.35)));
    }
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("missions");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    for path in files {
        let m = mission::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let opts = PlanOptions {
            resolution: m.resolution,
            inflation: m.inflation(),
        };
        let label = format!("mission {} {} m", m.name, m.resolution.x);
        cases.push((label, m.world.clone(), m.start, m.goal, opts));
    }
    let mut group = c.benchmark_group("jps_vs_astar");
    group.sample_size(10);
    for (label, world, s, g, opts) in &cases {
        let (world, s, g, opts) = (world, *s, *g, *opts);
        let n = if opts.resolution.x < 0.1 { 3 } else { 10 };
        compare_line(label, world, s, g, &opts, n);
        let grid = OccupancyGrid::build(world, opts.resolution, opts.inflation);
        if plan_on_grid(&grid, world, s, g, &opts).is_err() {
            continue; // the line above says why
        }
        grid.prepare_jps();
        group.bench_function(format!("{label}/jps_stop_bits_build"), |b| {
            b.iter_batched(
                || OccupancyGrid::build(world, opts.resolution, opts.inflation),
                |fresh| {
                    fresh.prepare_jps();
                    fresh
                },
                BatchSize::LargeInput,
            )
        });
        for (search, tag) in [(Search::AStar, "astar"), (Search::Jps, "jps")] {
            let mut scratch = SearchScratch::new();
            group.bench_function(format!("{label}/{tag}+prune_on_prebuilt_grid"), |b| {
                b.iter(|| {
                    plan_on_grid_using(&mut scratch, black_box(&grid), world, s, g, &opts, search)
                        .unwrap()
                })
            });
        }
    }
    group.finish();
}

/// Search + prune + choice + fit on a prebuilt grid (see the module doc), same run: before the
/// choice, the pipeline now, and the pipeline with the JPS. Prints each one's trajectory
/// duration once.
fn whole_plan(c: &mut Criterion) {
    let mut group = c.benchmark_group("whole_plan");
    group.sample_size(10);
    for (name, res) in [("test_maze.json", 0.1), ("test_window.json", 0.05)] {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("missions/course")
            .join(name);
        let m = mission::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let cfg = FlyConfig::default();
        let belief = cfg.belief();
        let opts: TrajectoryOptions = prepare::trajectory_options_for(
            prepare::default_allocation(&m, &cfg),
            belief.max_thrust.0 / belief.mass,
            m.robot_radius,
            m.margin,
        );
        let pgrid = PlanningGrid::build(&m.world, PlanOptions::uniform(res, m.inflation()));
        pgrid.grid.prepare_jps();
        let (world, s, g, popts) = (&m.world, m.start, m.goal, pgrid.opts);
        let legs = [Leg { to: g, speed: None }];
        let label = format!("{} {res} m", name.trim_end_matches(".json"));
        let mut scratch = SearchScratch::new();
        let mut before = || {
            let p = plan_on_grid_using(
                &mut scratch,
                &pgrid.grid,
                world,
                s,
                g,
                &popts,
                Search::AStar,
            )
            .unwrap();
            trajectory::fit(world, &p.waypoints, &opts).unwrap()
        };
        let now = || {
            let mut route = plan_route(world, &pgrid, s, &legs).unwrap();
            fit_route(world, &mut route, &opts).unwrap()
        };
        let mut jps_scratch = SearchScratch::new();
        let mut jps = || {
            let p = plan_on_grid_using(
                &mut jps_scratch,
                &pgrid.grid,
                world,
                s,
                g,
                &popts,
                Search::Jps,
            )
            .unwrap();
            trajectory::fit(world, &p.waypoints, &opts).unwrap()
        };
        println!(
            "{label}: trajectory {:.3} s (A*, forward prune: before) / {:.3} s (JPS, forward \
             prune) / {:.3} s (the pipeline: JPS both ways, four candidates, the fastest)",
            before().trajectory.duration(),
            jps().trajectory.duration(),
            now().trajectory.duration()
        );
        group.bench_function(format!("{label}/astar+prune+fit"), |b| b.iter(&mut before));
        group.bench_function(format!("{label}/jps+prune+fit"), |b| b.iter(&mut jps));
        group.bench_function(format!("{label}/pipeline_jps_both_ways+choice+fits"), |b| {
            b.iter(now)
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    // No plots: the plotters backend needs system fonts this machine may not have.
    config = Criterion::default().without_plots();
    targets = maze, walled_off_goal, large, field, jps_vs_astar, whole_plan
}
criterion_main!(benches);
