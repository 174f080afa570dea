//! Integration tests for the voxel planner: optimality against an independent Dijkstra,
//! collision-freedom of the output against the exact map, error cases, and the eight course maps.

use nalgebra::Vector3;
use quadpilot::occupancy::OccupancyGrid;
use quadpilot::planner::{
    plan, plan_on_grid, plan_on_grid_using, plan_on_grid_with, prune, Obstacle, PlanError,
    PlanOptions, Search, SearchScratch,
};
use quadpilot::world::{polyline_length, Aabb, World};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::path::PathBuf;
use std::time::Instant;

const INFLATION: f64 = 0.25 + 0.1;

// ---- helpers -------------------------------------------------------------------------------

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// A plain Dijkstra over the grid's public API (no heuristic, no padding tricks, its own
/// neighbour loop with bounds checks), returning the optimal grid cost between two cells.
fn dijkstra(grid: &OccupancyGrid, s: [usize; 3], t: [usize; 3]) -> Option<f64> {
    let d = grid.dims();
    let r = grid.resolution();
    let lin = |c: [usize; 3]| c[0] + d[0] * (c[1] + d[1] * c[2]);
    let mut dist = vec![f64::INFINITY; d[0] * d[1] * d[2]];
    let mut done = vec![false; dist.len()];
    // Dist keys as ordered bits (all non-negative, so bit order = numeric order).
    let mut heap = BinaryHeap::new();
    dist[lin(s)] = 0.0;
    heap.push(Reverse((0f64.to_bits(), s)));
    while let Some(Reverse((kb, c))) = heap.pop() {
        let k = f64::from_bits(kb);
        if done[lin(c)] {
            continue;
        }
        done[lin(c)] = true;
        if c == t {
            return Some(k);
        }
        for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    if (dx, dy, dz) == (0, 0, 0) {
                        continue;
                    }
                    let n = [c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz];
                    if (0..3).any(|a| n[a] < 0 || n[a] >= d[a] as i64) {
                        continue;
                    }
                    let n = [n[0] as usize, n[1] as usize, n[2] as usize];
                    if !grid.is_free(n) {
                        continue;
                    }
                    let step = ((dx as f64 * r.x).powi(2)
                        + (dy as f64 * r.y).powi(2)
                        + (dz as f64 * r.z).powi(2))
                    .sqrt();
                    let nk = k + step;
                    if nk < dist[lin(n)] {
                        dist[lin(n)] = nk;
                        heap.push(Reverse((nk.to_bits(), n)));
                    }
                }
            }
        }
    }
    None
}

/// Minimum clearance along a polyline, sampled every 2 mm (clearance is 1-Lipschitz, so the true
/// minimum is at most 1 mm below the sampled one).
fn min_clearance(world: &World, path: &[Vector3<f64>]) -> f64 {
    path.windows(2)
        .map(|w| world.segment_clearance(&w[0], &w[1], 0.002))
        .fold(f64::INFINITY, f64::min)
}

fn assert_valid(
    world: &World,
    p: &quadpilot::planner::Plan,
    s: Vector3<f64>,
    g: Vector3<f64>,
    r: f64,
) {
    assert_eq!(p.waypoints[0], s, "start kept exactly");
    assert_eq!(*p.waypoints.last().unwrap(), g, "goal kept exactly");
    assert_eq!(p.dense_path[0], s);
    assert_eq!(*p.dense_path.last().unwrap(), g);
    let c = min_clearance(world, &p.waypoints);
    assert!(c >= r - 1e-3, "pruned path clearance {c} < {r}");
    let c = min_clearance(world, &p.dense_path);
    assert!(c >= r - 1e-3, "dense path clearance {c} < {r}");
    // Exact check too (no sampling slack).
    for w in p.waypoints.windows(2) {
        let e = quadpilot::planner::segment_clearance_exact(world, &w[0], &w[1]);
        assert!(e >= r - 1e-9, "exact segment clearance {e} < {r}");
    }
    let dense_len = polyline_length(&p.dense_path);
    assert!(
        p.path_length <= dense_len + 1e-9,
        "{} > {dense_len}",
        p.path_length
    );
    assert!((p.path_length - polyline_length(&p.waypoints)).abs() < 1e-9);
    // Never shorter than the straight line.
    assert!(p.path_length >= (g - s).norm() - 1e-9);
}

fn random_world(rng: &mut Rng) -> World {
    let size = Vector3::new(
        rng.uniform(1.5, 3.5),
        rng.uniform(1.5, 3.5),
        rng.uniform(0.8, 2.0),
    );
    let bounds = Aabb {
        min: Vector3::zeros(),
        max: size,
    };
    let nb = (rng.next() % 9) as usize;
    let blocks = (0..nb)
        .map(|_| {
            let c = Vector3::new(
                rng.uniform(0.0, size.x),
                rng.uniform(0.0, size.y),
                rng.uniform(0.0, size.z),
            );
            let h = Vector3::new(
                rng.uniform(0.05, 0.8),
                rng.uniform(0.05, 0.8),
                rng.uniform(0.05, 1.0),
            );
            Aabb {
                min: c - h,
                max: c + h,
            }
        })
        .collect();
    World { bounds, blocks }
}

fn random_free_cell(rng: &mut Rng, grid: &OccupancyGrid) -> Option<[usize; 3]> {
    let d = grid.dims();
    (0..200).find_map(|_| {
        let c = [
            (rng.next() % d[0] as u64) as usize,
            (rng.next() % d[1] as u64) as usize,
            (rng.next() % d[2] as u64) as usize,
        ];
        grid.is_free(c).then_some(c)
    })
}

fn random_legal_point(rng: &mut Rng, world: &World, r: f64) -> Option<Vector3<f64>> {
    (0..500).find_map(|_| {
        let p = Vector3::new(
            rng.uniform(world.bounds.min.x, world.bounds.max.x),
            rng.uniform(world.bounds.min.y, world.bounds.max.y),
            rng.uniform(world.bounds.min.z, world.bounds.max.z),
        );
        (world.clearance(&p) >= r).then_some(p)
    })
}

// ---- optimality and safety on random maps --------------------------------------------------

#[test]
fn astar_cost_equals_dijkstra_on_random_maps() {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let (mut compared, mut no_path) = (0, 0);
    for map in 0..150 {
        let world = random_world(&mut rng);
        // Anisotropic in most cases.
        let res = Vector3::new(
            rng.uniform(0.08, 0.3),
            rng.uniform(0.08, 0.3),
            rng.uniform(0.08, 0.4),
        );
        let infl = rng.uniform(0.0, 0.3);
        let opts = PlanOptions {
            resolution: res,
            inflation: infl,
        };
        let grid = OccupancyGrid::build(&world, res, infl);
        for _ in 0..3 {
            let (Some(sc), Some(gc)) = (
                random_free_cell(&mut rng, &grid),
                random_free_cell(&mut rng, &grid),
            ) else {
                continue;
            };
            let (s, g) = (grid.center(sc), grid.center(gc));
            let reference = dijkstra(&grid, sc, gc);
            match (plan_on_grid(&grid, &world, s, g, &opts), reference) {
                (Ok(p), Some(d)) => {
                    assert!(
                        (p.grid_cost - d).abs() <= 1e-9 * (1.0 + d),
                        "map {map}: A* {} vs Dijkstra {d} (res {res:?})",
                        p.grid_cost
                    );
                    // The dense path between the end cells has exactly that cost.
                    assert!((polyline_length(&p.dense_path) - d).abs() <= 1e-9 * (1.0 + d));
                    assert_valid(&world, &p, s, g, infl);
                    compared += 1;
                }
                (Err(PlanError::NoPath { expanded }), None) => {
                    assert!(expanded <= grid.free_count());
                    no_path += 1;
                }
                (a, b) => panic!("map {map}: planner {a:?} vs Dijkstra {b:?}"),
            }
        }
    }
    println!("compared {compared} optimal costs, {no_path} agreed no-path cases");
    assert!(compared > 200, "too few comparisons: {compared}");
    assert!(no_path > 0, "no disconnected cases exercised");
}

/// A cluttered random world: many small blocks (pillars, slabs, specks) so that jump point
/// search meets forced neighbours of every kind, in a box of a few metres.
fn cluttered_world(rng: &mut Rng) -> World {
    let size = Vector3::new(
        rng.uniform(1.0, 3.0),
        rng.uniform(1.0, 3.0),
        rng.uniform(0.6, 2.0),
    );
    let bounds = Aabb {
        min: Vector3::zeros(),
        max: size,
    };
    let nb = 4 + (rng.next() % 30) as usize;
    let blocks = (0..nb)
        .map(|_| {
            let c = Vector3::new(
                rng.uniform(0.0, size.x),
                rng.uniform(0.0, size.y),
                rng.uniform(0.0, size.z),
            );
            // Mostly thin in one or two axes: walls, posts and beams.
            let mut h = Vector3::new(
                rng.uniform(0.02, 0.5),
                rng.uniform(0.02, 0.5),
                rng.uniform(0.02, 0.6),
            );
            h[(rng.next() % 3) as usize] = rng.uniform(0.01, 0.08);
            Aabb {
                min: c - h,
                max: c + h,
            }
        })
        .collect();
    World { bounds, blocks }
}

/// Jump point search against the reference A* on the same grids: ≥ 200 seeded random worlds,
/// anisotropic resolutions, random free cell pairs. Equal optimal `grid_cost`, equal no-path
/// answers, a dense path of 26-neighbour free cells whose length is that cost, and the same
/// endpoint handling and pruning contract (`assert_valid`).
#[test]
fn jps_cost_equals_astar_on_random_worlds() {
    let mut rng = Rng(0x5DEE_CE66_D1CE_4E5B);
    let (mut worlds, mut compared, mut no_path, mut fewer) = (0, 0, 0, 0);
    let mut scratch = SearchScratch::new();
    for map in 0..240 {
        let world = if map % 2 == 0 {
            cluttered_world(&mut rng)
        } else {
            random_world(&mut rng)
        };
        let res = if map % 3 == 0 {
            Vector3::repeat(rng.uniform(0.04, 0.15))
        } else {
            Vector3::new(
                rng.uniform(0.04, 0.2),
                rng.uniform(0.04, 0.2),
                rng.uniform(0.04, 0.3),
            )
        };
        let infl = rng.uniform(0.0, 0.2);
        let opts = PlanOptions {
            resolution: res,
            inflation: infl,
        };
        let grid = OccupancyGrid::build(&world, res, infl);
        worlds += 1;
        for _ in 0..3 {
            let (Some(sc), Some(gc)) = (
                random_free_cell(&mut rng, &grid),
                random_free_cell(&mut rng, &grid),
            ) else {
                continue;
            };
            let (s, g) = (grid.center(sc), grid.center(gc));
            let run = |scratch: &mut SearchScratch, search| {
                plan_on_grid_using(scratch, &grid, &world, s, g, &opts, search)
            };
            let astar = run(&mut scratch, Search::AStar);
            let jps = run(&mut scratch, Search::Jps);
            match (jps, astar) {
                (Ok(j), Ok(a)) => {
                    assert!(
                        (j.grid_cost - a.grid_cost).abs() <= 1e-9 * (1.0 + a.grid_cost),
                        "map {map}: JPS {} vs A* {} (res {res:?}, {s:?} -> {g:?})",
                        j.grid_cost,
                        a.grid_cost
                    );
                    let cost = polyline_length(&j.dense_path);
                    assert!((cost - a.grid_cost).abs() <= 1e-9 * (1.0 + cost));
                    for w in j.dense_path.windows(2) {
                        let (ca, cb) =
                            (grid.index_of(&w[0]).unwrap(), grid.index_of(&w[1]).unwrap());
                        assert!(grid.is_free(ca) && grid.is_free(cb));
                        assert!(
                            (0..3).all(|k| ca[k].abs_diff(cb[k]) <= 1),
                            "map {map}: jump in the dense path"
                        );
                    }
                    assert_valid(&world, &j, s, g, infl);
                    if j.expanded < a.expanded {
                        fewer += 1;
                    }
                    compared += 1;
                }
                (Err(PlanError::NoPath { .. }), Err(PlanError::NoPath { .. })) => no_path += 1,
                (j, a) => panic!("map {map}: JPS {j:?} vs A* {a:?}"),
            }
        }
    }
    println!("{worlds} worlds: {compared} equal costs ({fewer} with fewer expansions), {no_path} agreed no-path cases");
    assert!(worlds >= 200);
    assert!(compared >= 400, "too few comparisons: {compared}");
    assert!(no_path > 0, "no disconnected cases exercised");
    assert!(
        fewer > compared / 2,
        "JPS expanded fewer nodes in only {fewer} of {compared}"
    );
}

/// The JPS's per-direction stop bits are built once per grid (by its first JPS search) and
/// reused by every later one; a grid changed afterwards (`mark_block`: in-flight learning,
/// fences) must never be searched with stale ones. On seeded random worlds: a JPS plan (which
/// builds the stop bits), then a block dropped on the middle of that path, then the JPS again on
/// the changed grid: the same optimal cost as A* on it, a dense path of cells free in the
/// changed grid, the exact-clearance contract against the changed world — and a clone taken
/// before the change (its stop bits copied) still plans exactly as before.
#[test]
fn jps_on_a_grid_changed_after_its_stop_bits_were_built_equals_astar() {
    let mut rng = Rng(0x0BAD_5EED_1234_5678);
    let (mut compared, mut longer, mut no_path) = (0, 0, 0);
    let mut scratch = SearchScratch::new();
    for map in 0..160 {
        let world = if map % 2 == 0 {
            cluttered_world(&mut rng)
        } else {
            random_world(&mut rng)
        };
        let res = Vector3::repeat(rng.uniform(0.05, 0.15));
        let infl = rng.uniform(0.0, 0.2);
        let opts = PlanOptions {
            resolution: res,
            inflation: infl,
        };
        let mut grid = OccupancyGrid::build(&world, res, infl);
        let (Some(sc), Some(gc)) = (
            random_free_cell(&mut rng, &grid),
            random_free_cell(&mut rng, &grid),
        ) else {
            continue;
        };
        let (s, g) = (grid.center(sc), grid.center(gc));
        let Ok(before) = plan_on_grid_using(&mut scratch, &grid, &world, s, g, &opts, Search::Jps)
        else {
            continue;
        };
        assert!(
            !grid.prepare_jps(),
            "map {map}: the JPS search built the stop bits"
        );
        let kept = grid.clone();
        let mid = before.dense_path[before.dense_path.len() / 2];
        let h = Vector3::new(
            rng.uniform(0.02, 0.4),
            rng.uniform(0.02, 0.4),
            rng.uniform(0.02, 0.4),
        );
        let block = Aabb {
            min: mid - h,
            max: mid + h,
        };
        let mut changed = world.clone();
        changed.blocks.push(block);
        grid.mark_block(&block);
        if changed.clearance(&s) < infl
            || changed.clearance(&g) < infl
            || !grid.is_free(sc)
            || !grid.is_free(gc)
        {
            continue; // the block swallowed an endpoint
        }
        let jps = plan_on_grid_using(&mut scratch, &grid, &changed, s, g, &opts, Search::Jps);
        let astar = plan_on_grid_using(&mut scratch, &grid, &changed, s, g, &opts, Search::AStar);
        match (jps, astar) {
            (Ok(j), Ok(a)) => {
                assert!(
                    (j.grid_cost - a.grid_cost).abs() <= 1e-9 * (1.0 + a.grid_cost),
                    "map {map}: JPS {} vs A* {} on the changed grid",
                    j.grid_cost,
                    a.grid_cost
                );
                for p in &j.dense_path[1..j.dense_path.len() - 1] {
                    assert!(
                        grid.is_free(grid.index_of(p).unwrap()),
                        "map {map}: the JPS path crosses a cell the change occupied"
                    );
                }
                assert_valid(&changed, &j, s, g, infl);
                if j.grid_cost > before.grid_cost + 1e-9 {
                    longer += 1;
                }
                compared += 1;
            }
            (Err(PlanError::NoPath { .. }), Err(PlanError::NoPath { .. })) => no_path += 1,
            (j, a) => panic!("map {map}: JPS {j:?} vs A* {a:?} on the changed grid"),
        }
        let again = plan_on_grid_using(&mut scratch, &kept, &world, s, g, &opts, Search::Jps)
            .expect("the clone kept the old grid");
        assert_eq!(
            again.dense_path, before.dense_path,
            "map {map}: the clone changed"
        );
    }
    println!("{compared} changed grids with equal costs ({longer} longer than before), {no_path} agreed no-path cases");
    assert!(compared >= 60, "too few comparisons: {compared}");
    assert!(longer >= 30, "too few changes that mattered: {longer}");
}

#[test]
fn arbitrary_legal_endpoints_give_safe_paths() {
    let mut rng = Rng(42);
    let mut ok = 0;
    for _ in 0..150 {
        let world = random_world(&mut rng);
        let res = Vector3::new(
            rng.uniform(0.08, 0.25),
            rng.uniform(0.08, 0.25),
            rng.uniform(0.08, 0.3),
        );
        let infl = rng.uniform(0.05, 0.3);
        let opts = PlanOptions {
            resolution: res,
            inflation: infl,
        };
        let (Some(s), Some(g)) = (
            random_legal_point(&mut rng, &world, infl),
            random_legal_point(&mut rng, &world, infl),
        ) else {
            continue;
        };
        match plan(&world, s, g, &opts) {
            Ok(p) => {
                assert_valid(&world, &p, s, g, infl);
                ok += 1;
            }
            Err(
                PlanError::NoPath { .. }
                | PlanError::StartIsolated { .. }
                | PlanError::GoalIsolated { .. },
            ) => {}
            Err(e) => panic!("unexpected error for legal endpoints: {e}"),
        }
    }
    assert!(ok > 50, "only {ok} successful plans");
}

// ---- errors --------------------------------------------------------------------------------

fn box_world() -> World {
    World {
        bounds: Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]),
        blocks: vec![Aabb::from_extents([4.0, 5.0, 0.0, 10.0, 0.0, 2.0])],
    }
}

#[test]
fn start_or_goal_in_obstacle_says_which_and_by_how_much() {
    let w = box_world();
    let opts = PlanOptions::uniform(0.1, INFLATION);
    let free = Vector3::new(1.0, 5.0, 1.5);
    let e = plan(&w, Vector3::new(3.8, 5.0, 1.0), free, &opts).unwrap_err();
    match &e {
        PlanError::StartInObstacle {
            obstacle: Obstacle::Block { index: 0, .. },
            clearance,
            required,
            ..
        } => {
            assert!((clearance - 0.2).abs() < 1e-9);
            assert_eq!(*required, INFLATION);
        }
        other => panic!("{other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("start") && msg.contains("block #0") && msg.contains("0.150 m short"),
        "{msg}"
    );

    let e = plan(&w, free, Vector3::new(1.0, 5.0, 2.9), &opts).unwrap_err();
    assert!(
        matches!(
            e,
            PlanError::GoalInObstacle {
                obstacle: Obstacle::Bound { axis: 'z', .. },
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("map bound z = 3.000"), "{e}");
    let e = plan(&w, free, Vector3::new(4.5, 5.0, 1.0), &opts).unwrap_err();
    assert!(matches!(e, PlanError::GoalInObstacle { clearance, .. } if clearance == 0.0));

    // The errors are immediate: they come from the endpoint check, before any search. Shown on
    // the search's own memory (not the wall clock): after a real search has left its mark on a
    // scratch, the same scratch comes back from all three errors exactly as it was.
    let grid = OccupancyGrid::build(&w, opts.resolution, opts.inflation);
    let mut scratch = SearchScratch::new();
    let fresh = format!("{scratch:?}");
    let p = plan_on_grid_with(
        &mut scratch,
        &grid,
        &w,
        free,
        Vector3::new(8.0, 5.0, 1.0),
        &opts,
    )
    .unwrap();
    assert!(p.expanded > 0);
    let searched = format!("{scratch:?}");
    assert_ne!(searched, fresh, "a search shows in the scratch");
    for (s, g) in [
        (Vector3::new(3.8, 5.0, 1.0), free),
        (free, Vector3::new(1.0, 5.0, 2.9)),
        (free, Vector3::new(4.5, 5.0, 1.0)),
    ] {
        let e = plan_on_grid_with(&mut scratch, &grid, &w, s, g, &opts).unwrap_err();
        assert!(
            matches!(
                e,
                PlanError::StartInObstacle { .. } | PlanError::GoalInObstacle { .. }
            ),
            "{e:?}"
        );
        assert_eq!(format!("{scratch:?}"), searched, "no search for {e}");
    }
}

#[test]
fn out_of_bounds_and_bad_options() {
    let w = box_world();
    let opts = PlanOptions::uniform(0.1, INFLATION);
    let free = Vector3::new(1.0, 5.0, 1.5);
    let e = plan(&w, Vector3::new(-1.0, 5.0, 1.5), free, &opts).unwrap_err();
    assert!(matches!(e, PlanError::StartOutOfBounds { .. }), "{e:?}");
    assert!(e.to_string().contains("outside the map bounds"));
    let e = plan(&w, free, Vector3::new(1.0, 5.0, f64::NAN), &opts).unwrap_err();
    assert!(matches!(e, PlanError::GoalOutOfBounds { .. }), "{e:?}");
    let e = plan(&w, free, free, &PlanOptions::uniform(0.0, 0.3)).unwrap_err();
    assert!(matches!(e, PlanError::InvalidOptions(_)), "{e:?}");
    let e = plan(&w, free, free, &PlanOptions::uniform(0.1, -1.0)).unwrap_err();
    assert!(matches!(e, PlanError::InvalidOptions(_)), "{e:?}");
    // A grid built with other options is refused.
    let grid = OccupancyGrid::build(&w, Vector3::repeat(0.2), INFLATION);
    let e = plan_on_grid(&grid, &w, free, free, &opts).unwrap_err();
    assert!(matches!(e, PlanError::InvalidOptions(_)), "{e:?}");
    // Start == goal is a trivial plan.
    let p = plan(&w, free, free, &opts).unwrap();
    assert_eq!(p.waypoints, vec![free, free]);
    assert_eq!(p.path_length, 0.0);
}

#[test]
fn walled_off_goal_is_no_path() {
    // A sealed room (walls 0.2 m thick) around the goal in a 20 x 20 x 3 m map.
    let mut w = World {
        bounds: Aabb::from_extents([0.0, 20.0, 0.0, 20.0, 0.0, 3.0]),
        blocks: vec![],
    };
    for e in [
        [14.0, 18.0, 14.0, 14.2, 0.0, 3.0],
        [14.0, 18.0, 17.8, 18.0, 0.0, 3.0],
        [14.0, 14.2, 14.0, 18.0, 0.0, 3.0],
        [17.8, 18.0, 14.0, 18.0, 0.0, 3.0],
    ] {
        w.blocks.push(Aabb::from_extents(e));
    }
    let opts = PlanOptions::uniform(0.1, INFLATION);
    let t = Instant::now();
    let e = plan(
        &w,
        Vector3::new(1.0, 1.0, 1.5),
        Vector3::new(16.0, 16.0, 1.5),
        &opts,
    )
    .unwrap_err();
    let dt = t.elapsed();
    let grid = OccupancyGrid::build(&w, opts.resolution, opts.inflation);
    match e {
        // The JPS expands jump points only: far fewer than the free cells.
        PlanError::NoPath { expanded } => assert!(expanded <= grid.free_count()),
        other => panic!("{other:?}"),
    }
    // A* closes every cell it can reach: it exhausted the outside component, most of the
    // free space.
    let astar = plan_on_grid_using(
        &mut SearchScratch::new(),
        &grid,
        &w,
        Vector3::new(1.0, 1.0, 1.5),
        Vector3::new(16.0, 16.0, 1.5),
        &opts,
        Search::AStar,
    );
    match astar {
        Err(PlanError::NoPath { expanded }) => {
            assert!(expanded <= grid.free_count());
            assert!(expanded > grid.free_count() / 2);
        }
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains("no collision-free path"));
    // "Fast" is the structural bound above (it stops once the start's component is exhausted);
    // its speed is a benchmark's business, so the wall time is printed, not asserted.
    println!(
        "walled-off goal: NoPath after {dt:?} ({} free cells)",
        grid.free_count()
    );
}

// ---- the course maps -----------------------------------------------------------------------

struct MapFile {
    name: String,
    world: World,
    start: Option<Vector3<f64>>,
    goal: Option<Vector3<f64>>,
    resolution: Option<Vector3<f64>>,
    expected_path_length: Option<f64>,
}

fn maps_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("missions/course")
}

fn load_map(name: &str) -> MapFile {
    let text = std::fs::read_to_string(maps_dir().join(name)).unwrap();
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
    let vec3 = |v: &serde_json::Value| -> Option<Vector3<f64>> {
        let a = v.as_array()?;
        Some(Vector3::new(a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?))
    };
    MapFile {
        name: name.to_string(),
        world: World {
            bounds: Aabb::from_extents(ext(&v["bounds"])),
            blocks: v["blocks"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| Aabb::from_extents(ext(b)))
                .collect(),
        },
        start: vec3(&v["start"]),
        goal: vec3(&v["goal"]),
        resolution: vec3(&v["resolution"]),
        expected_path_length: v["expected_path_length"].as_f64(),
    }
}

/// Start/goal for each map, with notes where the file's own could not be used.
fn endpoints(m: &MapFile) -> (Vector3<f64>, Vector3<f64>) {
    match m.name.as_str() {
        // No start/goal in the file: chosen in free space on opposite sides of the pillars.
        "custom_pillars.json" => (Vector3::new(0.0, -5.0, 1.25), Vector3::new(0.0, 5.0, 1.25)),
        "double_pillar.json" => (Vector3::new(0.0, -3.0, 1.25), Vector3::new(0.0, 3.0, 1.25)),
        "grid_forest.json" => (Vector3::new(1.25, 0.75, 1.5), Vector3::new(3.25, 5.75, 1.5)),
        // The file's start (1, 1, 1) lies on the edge of block #0 (x ≥ 1, y ≥ 1): clearance 0.
        // Nudged diagonally away to (0.75, 0.75, 1), clearance 0.354 m.
        "test_saw.json" => (Vector3::new(0.75, 0.75, 1.0), m.goal.unwrap()),
        _ => (m.start.unwrap(), m.goal.unwrap()),
    }
}

/// Resolution per map: 0.1 m. (The files' own: test_forest's [0.1, 0.1, 5] has a single 5 m
/// z-layer spanning the whole height, so with the bounds as walls no cell can be free;
/// test_saw's [0.3, 0.3, 0.5] cannot pass the 1 m corridor beside block #0 at 0.35 m
/// inflation — its legal band is exactly 0.3 m wide and no aligned 0.3 m cell fits inside.)
fn resolution(_m: &MapFile) -> Vector3<f64> {
    Vector3::repeat(0.1)
}

const MAPS: [&str; 8] = [
    "custom_pillars.json",
    "double_pillar.json",
    "grid_forest.json",
    "test_forest.json",
    "test_maze.json",
    "test_over_under.json",
    "test_saw.json",
    "test_window.json",
];

/// Inflation per map: 0.25 + 0.1 everywhere except test_forest, which has no route at 0.35 m
/// (see `forest_is_impassable_at_035`); it is flown at the robot radius alone, 0.25 m.
fn inflation(m: &MapFile) -> f64 {
    if m.name == "test_forest.json" {
        0.25
    } else {
        INFLATION
    }
}

#[test]
fn all_course_maps_plan() {
    println!(
        "{:<22} {:>5} {:>16} {:>9} {:>9} {:>9} {:>5} {:>9} {:>8} {:>8} {:>8}",
        "map",
        "infl",
        "dims",
        "free",
        "dense m",
        "pruned m",
        "wps",
        "expanded",
        "grid ms",
        "A*+pr ms",
        "prune ms"
    );
    for name in MAPS {
        let m = load_map(name);
        let (s, g) = endpoints(&m);
        let opts = PlanOptions {
            resolution: resolution(&m),
            inflation: inflation(&m),
        };
        let p = plan(&m.world, s, g, &opts).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_valid(&m.world, &p, s, g, opts.inflation);
        let d = p.grid_dims;
        // The planner reads no clock: time its phases here.
        let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
        let t0 = Instant::now();
        let grid = OccupancyGrid::build(&m.world, opts.resolution, opts.inflation);
        let grid_ms = ms(t0);
        let t1 = Instant::now();
        let again = plan_on_grid(&grid, &m.world, s, g, &opts).unwrap();
        let search_ms = ms(t1);
        assert_eq!(again, p, "{name}: a plan is a function of its inputs");
        let t2 = Instant::now();
        assert_eq!(prune(&m.world, &p.dense_path, opts.inflation), p.waypoints);
        let prune_ms = ms(t2);
        println!(
            "{:<22} {:>5.2} {:>16} {:>9} {:>9.3} {:>9.3} {:>5} {:>9} {:>8.2} {:>8.2} {:>8.2}",
            name,
            opts.inflation,
            format!("{}x{}x{}", d[0], d[1], d[2]),
            grid.free_count(),
            polyline_length(&p.dense_path),
            p.path_length,
            p.waypoints.len(),
            p.expanded,
            grid_ms,
            search_ms,
            prune_ms
        );
    }
}

/// test_forest.json has no route for a 0.35 m clearance: every gap between the trees along the
/// way is too narrow. Not a discretisation artefact — it holds at 0.05 m cells too (and at
/// 0.025 m, checked by hand: passable up to 0.30 m, blocked from 0.32 m).
#[test]
fn forest_is_impassable_at_035() {
    let m = load_map("test_forest.json");
    let (s, g) = endpoints(&m);
    for res in [0.1, 0.05] {
        let t = Instant::now();
        let e = plan(&m.world, s, g, &PlanOptions::uniform(res, INFLATION)).unwrap_err();
        assert!(matches!(e, PlanError::NoPath { .. }), "{e:?}");
        println!("forest at {res} m, inflation 0.35: {e} ({:?})", t.elapsed());
    }
}

#[test]
fn saw_file_start_is_rejected_as_in_obstacle() {
    let m = load_map("test_saw.json");
    let opts = PlanOptions {
        resolution: m.resolution.unwrap(),
        inflation: INFLATION,
    };
    let e = plan(&m.world, m.start.unwrap(), m.goal.unwrap(), &opts).unwrap_err();
    assert!(
        matches!(e, PlanError::StartInObstacle { obstacle: Obstacle::Block { index: 0, .. }, clearance, .. } if clearance == 0.0),
        "{e:?}"
    );
}

#[test]
fn forest_file_resolution_leaves_no_free_cell() {
    let m = load_map("test_forest.json");
    let grid = OccupancyGrid::build(&m.world, m.resolution.unwrap(), INFLATION);
    assert_eq!(grid.free_count(), 0);
}

/// Compare with the graders' `expected_path_length`. The graders used their own occupancy rules
/// (margin 0.1, no robot radius, the file's resolution) and measured their dense A* polyline, so
/// we report our figures at our inflation and at theirs, at 0.1 m and at the file's resolution.
#[test]
fn compare_with_expected_path_lengths() {
    let mut compared = 0;
    for name in ["test_forest.json", "test_saw.json"] {
        let m = load_map(name);
        let expected = m.expected_path_length.unwrap();
        let (s, g) = endpoints(&m);
        for (res, infl) in [
            (Vector3::repeat(0.1), inflation(&m)),
            (Vector3::repeat(0.1), 0.1),
            (m.resolution.unwrap(), 0.1),
        ] {
            let opts = PlanOptions {
                resolution: res,
                inflation: infl,
            };
            // Like for like (the graders' margin, the file's x/y resolution in all three axes,
            // their start and goal): the forest's dense A* length must agree closely — so it
            // must plan at all. At the file's own resolution (z 5 m: one layer of voxels, each
            // touching the floor and the ceiling of the 5 m map) no cell is 0.1 m clear
            // (`forest_file_resolution_leaves_no_free_cell`): that one must fail, and say so.
            let forest = name == "test_forest.json";
            let like_for_like = forest && infl == 0.1 && res == Vector3::repeat(0.1);
            let at_file_resolution = forest && res == m.resolution.unwrap();
            let p = match plan(&m.world, s, g, &opts) {
                Ok(p) => {
                    assert!(
                        !at_file_resolution,
                        "{name} planned at the file's resolution {:?}, where no cell is free",
                        res.as_slice()
                    );
                    p
                }
                Err(e) => {
                    println!("{name} res {:?} inflation {infl:.2}: {e}", res.as_slice());
                    assert!(
                        !like_for_like,
                        "{name} res {:?} inflation {infl:.2}: {e}: the like-for-like case must \
                         plan (its length is compared with the graders')",
                        res.as_slice()
                    );
                    if at_file_resolution {
                        assert!(matches!(e, PlanError::StartIsolated { .. }), "{e:?}");
                    }
                    continue;
                }
            };
            let dense = polyline_length(&p.dense_path);
            println!(
                "{name} res {:?} inflation {infl:.2}: dense {dense:.3} m ({:+.3} vs expected \
                 {expected}), pruned {:.3} m ({:+.3})",
                res.as_slice(),
                dense - expected,
                p.path_length,
                p.path_length - expected
            );
            // The saw's start had to be moved (see `endpoints`), so it is only reported.
            if like_for_like {
                assert!(
                    (dense - expected).abs() / expected < 0.02,
                    "forest dense length {dense} vs graders' {expected}"
                );
                compared += 1;
            }
        }
    }
    assert!(compared >= 1, "no like-for-like forest comparison was made");
}
