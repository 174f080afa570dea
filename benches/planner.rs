//! Planner benchmarks: A* on the course maze at 0.1 m (grid + search, search alone, grid alone)
//! and on a large map (test_window.json at 0.05 m, 12M voxels) with its peak planning memory.
//!
//! Run with `cargo bench --bench planner`.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use quadpilot::occupancy::OccupancyGrid;
use quadpilot::planner::{plan, plan_on_grid, PlanOptions};
use quadpilot::world::{Aabb, World};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

fn load(name: &str) -> (World, Vector3<f64>, Vector3<f64>) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/maps")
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
    let p = plan(world, s, g, opts).expect("plan");
    let d = p.grid_dims;
    println!(
        "{label}: {}x{}x{} = {} voxels, expanded {}, dense {} pts, {} waypoints, length {:.3} m; \
         grid {:.2} ms, A* {:.2} ms, prune {:.3} ms; planning memory {:.1} MB (grid + A* arrays \
         + open list); process VmHWM {:.1} MB",
        d[0],
        d[1],
        d[2],
        d[0] * d[1] * d[2],
        p.expanded,
        p.dense_path.len(),
        p.waypoints.len(),
        p.path_length,
        p.grid_ms,
        p.search_ms,
        p.prune_ms,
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

criterion_group! {
    name = benches;
    // No plots: the plotters backend needs system fonts this machine may not have.
    config = Criterion::default().without_plots();
    targets = maze, large
}
criterion_main!(benches);
