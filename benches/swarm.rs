//! Swarm planning benchmarks (issue 14 item 2): the 30 m × 30 m hall (160 blocks) crossed by 20
//! and by 50 vehicles (`tests/fixtures/hall/hall_swarm{20,50}.json`), planned deconflicted —
//! grid, prioritised space-time A*, smoothing and the 10 ms separation check
//! (`quadpilot::swarm::plan`, `deconflicted_N`) — and planned to be flown
//! (`swarm::plan_for_flight` under the default `lab` profile, `flyable_N`: the same, plus the
//! common retiming checked every millisecond on every vehicle and the 10 ms check and delay
//! repair of the retimed trajectories: what `quadpilot plan`, `fly` and `batch` run), against
//! the same-run baseline of the same vehicles planned independently by the single-vehicle
//! pipeline (`flight::prepare` per vehicle: grid, A*, min-jerk fit; no deconfliction). Each
//! case prints its figures and ratios once before timing.
//!
//! Targets: 20 vehicles ≤ 1 s, 50 ≤ 10 s (the flyable plan is the one that counts). Run with
//! `nice -n 10 cargo bench --bench swarm`.

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode};
use quadpilot::flight::{self, FlyConfig};
use quadpilot::mission::{self, Mission};
use quadpilot::swarm::{self, SwarmOptions};
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

fn load(n: usize) -> Mission {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("tests/fixtures/hall/hall_swarm{n}.json"));
    mission::load(&p).unwrap_or_else(|e| panic!("{e}"))
}

fn flyable(m: &Mission) -> swarm::SwarmPlan {
    swarm::plan_for_flight(m, &FlyConfig::default()).unwrap()
}

fn deconflicted(m: &Mission) -> swarm::SwarmPlan {
    swarm::plan(
        &m.known_world(),
        &m.resolution,
        &m.vehicles,
        &SwarmOptions::for_mission(m),
    )
    .unwrap()
}

/// Every vehicle planned alone through the single-vehicle pipeline.
fn independent(m: &Mission) -> f64 {
    let cfg = FlyConfig::default();
    let mut total = 0.0;
    for v in &m.vehicles {
        let mut one = m.clone();
        one.vehicles.clear();
        one.start = v.start;
        one.goal = v.goal;
        one.waypoints = v.waypoints.clone();
        total += flight::prepare(&one, &cfg).unwrap().trajectory.duration();
    }
    total
}

fn hall(c: &mut Criterion) {
    let mut g = c.benchmark_group("swarm_hall");
    g.sampling_mode(SamplingMode::Flat)
        .sample_size(10)
        .measurement_time(Duration::from_secs(20));
    for n in [20, 50] {
        let m = load(n);
        let t0 = Instant::now();
        let plan = deconflicted(&m);
        let ds = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        independent(&m);
        let is = t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        let fly = flyable(&m);
        let fs = t2.elapsed().as_secs_f64();
        println!(
            "hall, {n} vehicles: deconflicted {:.0} ms ({}, {} states, {} delayed, min separation {:.3} m), independent {:.0} ms: ratio {:.2}",
            ds * 1e3,
            plan.method.name(),
            plan.expanded,
            plan.delayed,
            plan.min_separation,
            is * 1e3,
            ds / is
        );
        println!(
            "hall, {n} vehicles: flyable {:.0} ms (time scale {:.2}, peak ratio {:.4}, {} delayed, min separation {:.3} m): {:.2}x deconflicted, {:.2}x independent",
            fs * 1e3,
            fly.time_scale,
            fly.peak_ratio,
            fly.delayed,
            fly.min_separation,
            fs / ds,
            fs / is
        );
        g.bench_function(format!("deconflicted_{n}"), |b| {
            b.iter(|| black_box(deconflicted(&m)))
        });
        g.bench_function(format!("independent_{n}"), |b| {
            b.iter(|| black_box(independent(&m)))
        });
        g.bench_function(format!("flyable_{n}"), |b| {
            b.iter(|| black_box(flyable(&m)))
        });
    }
    g.finish();
}

criterion_group!(benches, hall);
criterion_main!(benches);
