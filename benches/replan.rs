//! Repair figures (issue 12 item 7) on three maps of a million voxels or more, each an
//! out-of-date known map a vehicle walks ([`RepairWalk`], [`RepairWorld`]): the sparse forest
//! (20 m × 20 m × 2.5 m at 0.1 m, [`quadpilot::random_forest::million_voxel_spec`]; 1–5 trunks
//! learned at a time), the course window map (`missions/window.json` at 0.1 m, 1.5M voxels;
//! pillars, boxes, half the window closed) and a seeded office floor of 5 × 5 rooms
//! ([`quadpilot::random_forest::office_floor`], 1M voxels; doors closed, pillars, boxes). Each
//! repair (`update` + `compute`) of MPGAA* (what the autopilot flies with) and of D* Lite is
//! timed against a fresh A* from the vehicle's cell on the same knowledge (`plan_on_grid_using`
//! with `Search::AStar`: connect, search and prune), the same-run baseline, and both repairs'
//! costs are checked equal to the A*'s grid cost.
//!
//! Printed once before the criterion groups, per map: every repair's wall time (best of 5) and
//! expansions beside the fresh A*'s, and the p50/p95 of all three. The criterion groups time the
//! first 8 repairs of each map's seed-0 walk in sequence (each search), and their fresh searches.
//!
//! Run with `nice -n 10 cargo bench --bench replan`. To measure part of it: `REPLAN_MAPS=office`
//! (comma-separated map names) keeps those maps' tables and groups only, `REPLAN_DSTAR=0` leaves
//! D* Lite out of the tables (its columns print 0), and criterion's own filter argument picks
//! groups (`cargo bench --bench replan -- mpgaa`). Unset, everything runs.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use quadpilot::dstar::DStarLite;
use quadpilot::mpgaa::Mpgaa;
use quadpilot::occupancy::OccupancyGrid;
use quadpilot::planner::{plan_on_grid_using, PlanOptions, Search, SearchScratch};
use quadpilot::random_forest::{RepairCase, RepairWalk, RepairWorld};
use std::hint::black_box;
use std::time::{Duration, Instant};

const SEEDS: u64 = 3;

/// The first `max` repairs of the walk of `seed` on `world` (each holds two searches' state:
/// ~80 MB at a million voxels).
fn cases(world: RepairWorld, seed: u64, max: usize) -> Vec<RepairCase> {
    let mut walk = RepairWalk::on(world, seed).expect("a crossable map");
    let mut out = Vec::new();
    while let Some(case) = walk.next_case().filter(|_| out.len() < max) {
        // Keep the search before the change and move the walk on with a copy.
        let copy = RepairCase {
            dstar: case.dstar.clone(),
            mpgaa: case.mpgaa.clone(),
            grid: case.grid.clone(),
            world: case.world.clone(),
            changed: case.changed.clone(),
            ..case
        };
        walk.apply(copy);
        out.push(case);
    }
    out
}

fn repair(d: &mut DStarLite, grid: &OccupancyGrid, changed: &[usize]) -> Option<f64> {
    d.update(grid, changed);
    d.compute(grid)
}

fn repair_mpgaa(m: &mut Mpgaa, grid: &OccupancyGrid, changed: &[usize]) -> Option<f64> {
    m.update(grid, changed);
    m.compute(grid)
}

/// A fresh A* from the vehicle's cell: its expansions and grid cost (`None`: no path).
fn fresh(scratch: &mut SearchScratch, case: &RepairCase) -> (usize, Option<f64>) {
    let grid = &case.grid;
    let opts = PlanOptions {
        resolution: grid.resolution(),
        inflation: grid.inflation(),
    };
    plan_on_grid_using(
        scratch,
        grid,
        &case.world,
        case.start_pos,
        case.goal_pos,
        &opts,
        Search::AStar,
    )
    .map(|p| (p.expanded, Some(p.grid_cost)))
    .unwrap_or((scratch.expanded(), None))
}

fn best_of<T>(n: usize, mut f: impl FnMut() -> T) -> (Duration, T) {
    let mut best = Duration::MAX;
    let mut out = None;
    for _ in 0..n {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed());
        out = Some(r);
    }
    (best, out.expect("n > 0"))
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

/// The maps `REPLAN_MAPS` names (all when unset).
fn worlds() -> Vec<RepairWorld> {
    let only = std::env::var("REPLAN_MAPS").ok();
    RepairWorld::ALL
        .into_iter()
        .filter(|w| {
            only.as_deref()
                .is_none_or(|o| o.split(',').any(|n| n.trim() == w.name()))
        })
        .collect()
}

fn print_figures() {
    let mut scratch = SearchScratch::new();
    let dstar = std::env::var("REPLAN_DSTAR").map_or(true, |v| v != "0");
    for world in worlds() {
        let (mut mp_ms, mut rep_ms, mut ast_ms) = (Vec::new(), Vec::new(), Vec::new());
        let (mut mp_x, mut rep_x, mut ast_x) = (0usize, 0usize, 0usize);
        let mut voxels = 0;
        println!(
            "{:6} seed blocks changed | MPGAA* ms expanded | D* Lite ms expanded | fresh A* ms expanded | MPGAA*/A* D*/A*",
            world.name()
        );
        for seed in 0..SEEDS {
            let mut walk = RepairWalk::on(world, seed).expect("a crossable map");
            voxels = walk.grid().cell_count();
            while let Some(case) = walk.next_case() {
                // The clone is not the repair: time update + compute alone, best of 5.
                let (mut dtr, mut xr, mut cr) = (Duration::MAX, 0, None);
                if !dstar {
                    dtr = Duration::ZERO;
                }
                for _ in 0..if dstar { 5 } else { 0 } {
                    let mut d = case.dstar.clone();
                    let before = d.expanded();
                    let t = Instant::now();
                    cr = black_box(repair(&mut d, &case.grid, &case.changed));
                    dtr = dtr.min(t.elapsed());
                    xr = d.expanded() - before;
                }
                let (mut dtm, mut xm, mut cm) = (Duration::MAX, 0, None);
                for _ in 0..5 {
                    let mut m = case.mpgaa.clone();
                    let before = m.expanded();
                    let t = Instant::now();
                    cm = black_box(repair_mpgaa(&mut m, &case.grid, &case.changed));
                    dtm = dtm.min(t.elapsed());
                    xm = m.expanded() - before;
                }
                let (ta, (xa, ca)) = best_of(5, || fresh(&mut scratch, &case));
                // The existing property, on every repair measured: the same cost as the A*
                // (its grid cost, before the pruning).
                let checked = if dstar { 2 } else { 1 };
                for (name, c) in [("MPGAA*", cm), ("D* Lite", cr)].into_iter().take(checked) {
                    match (c, ca) {
                        (Some(a), Some(b)) => assert!(
                            (a - b).abs() <= 1e-9 * b.max(1.0),
                            "{} seed {seed}: {name} {a} vs A* {b}",
                            world.name()
                        ),
                        (a, b) => assert_eq!(a.is_some(), b.is_some(), "{name}"),
                    }
                }
                println!(
                    "{:6} {seed:4} {:6} {:7} | {:9.3} {:8} | {:10.3} {:8} | {:11.3} {:8} | {:5.1} % {:5.1} %",
                    world.name(),
                    case.revealed,
                    case.changed.len(),
                    dtm.as_secs_f64() * 1e3,
                    xm,
                    dtr.as_secs_f64() * 1e3,
                    xr,
                    ta.as_secs_f64() * 1e3,
                    xa,
                    100.0 * xm as f64 / xa.max(1) as f64,
                    100.0 * xr as f64 / xa.max(1) as f64
                );
                mp_ms.push(dtm.as_secs_f64() * 1e3);
                rep_ms.push(dtr.as_secs_f64() * 1e3);
                ast_ms.push(ta.as_secs_f64() * 1e3);
                mp_x += xm;
                rep_x += xr;
                ast_x += xa;
                walk.apply(case);
            }
        }
        println!(
            "{} ({voxels} voxels), {} repairs: MPGAA* p50 {:.2} ms p95 {:.2} ms, expansions {mp_x} ({:.1} % of A*); D* Lite p50 {:.2} ms p95 {:.2} ms, expansions {rep_x} ({:.1} %); fresh A* p50 {:.2} ms p95 {:.2} ms, expansions {ast_x}",
            world.name(),
            mp_ms.len(),
            pct(&mut mp_ms.clone(), 0.5),
            pct(&mut mp_ms, 0.95),
            100.0 * mp_x as f64 / ast_x.max(1) as f64,
            pct(&mut rep_ms.clone(), 0.5),
            pct(&mut rep_ms, 0.95),
            100.0 * rep_x as f64 / ast_x.max(1) as f64,
            pct(&mut ast_ms.clone(), 0.5),
            pct(&mut ast_ms, 0.95),
        );
    }
}

fn bench(c: &mut Criterion) {
    print_figures();
    let mut g = c.benchmark_group("replan_1e6");
    g.sample_size(10);
    for world in worlds() {
        // The forest's names are the ones its history has.
        let prefix = match world {
            RepairWorld::Forest => String::new(),
            w => format!("{}_", w.name()),
        };
        let walk = cases(world, 0, 8);
        g.bench_function(format!("{prefix}dstar_repairs_seed0"), |b| {
            b.iter_batched(
                || walk.iter().map(|k| k.dstar.clone()).collect::<Vec<_>>(),
                |mut ds| {
                    for (d, k) in ds.iter_mut().zip(&walk) {
                        black_box(repair(d, &k.grid, &k.changed));
                    }
                    ds // dropped (hundreds of MB) outside the timing
                },
                BatchSize::PerIteration,
            )
        });
        g.bench_function(format!("{prefix}mpgaa_repairs_seed0"), |b| {
            b.iter_batched(
                || walk.iter().map(|k| k.mpgaa.clone()).collect::<Vec<_>>(),
                |mut ms| {
                    for (m, k) in ms.iter_mut().zip(&walk) {
                        black_box(repair_mpgaa(m, &k.grid, &k.changed));
                    }
                    ms // dropped outside the timing
                },
                BatchSize::PerIteration,
            )
        });
        let mut scratch = SearchScratch::new();
        g.bench_function(format!("{prefix}fresh_astar_seed0"), |b| {
            b.iter(|| {
                for k in &walk {
                    black_box(fresh(&mut scratch, k));
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
