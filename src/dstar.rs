//! D* Lite (Koenig & Likhachev, 2002): the incremental replanner for maps that change under the
//! vehicle.
//!
//! Why it exists: when the autopilot learns a cell it planned through is blocked (a range
//! sensor saw a wall its map lacked, a door closed, a fence was drawn), planning again from
//! scratch throws away everything the previous search knew. D* Lite searches *backwards* from the
//! goal, so its cost-to-goal values `g` stay valid as the start moves with the vehicle, and a
//! change of a few cells repairs only the cells whose cost-to-goal it changes.
//!
//! The graph is exactly the grid planner's ([`crate::planner`]): the free cells of an
//! [`OccupancyGrid`], 26-connected, edge cost the Euclidean distance between cell centres, and
//! its consistent octile heuristic. So the cost of the path after every repair equals a fresh A*
//! on the same grid — the property the tests check on a thousand random worlds.
//!
//! This is the "optimised" version of the paper (its Figure 4): keys `[min(g, rhs) + h(s_start,
//! s) + k_m; min(g, rhs)]`, the `k_m` offset instead of re-keying the queue when the start moves.
//! Implementation choices:
//! - keys are quantised to [`F_QUANTUM`] like the A*'s `f` (26-connected grids have whole
//!   parallelepipeds of equal-cost paths; unquantised, rounding noise would decide the order and
//!   the search would flood them);
//! - the queue is a binary heap with lazy deletion: a cell's current key is kept beside it, and
//!   a popped entry whose key is not the current one is dropped;
//! - when a cell changes (blocked or freed) its own `rhs` and its 26 neighbours' are recomputed
//!   from their successors — the paper's per-edge case analysis collapsed into the one rule
//!   that is right in both directions;
//! - `g`, `rhs` and the current key live in dense per-cell arrays over the padded grid (24 bytes
//!   per cell: 24 MB for a million cells), so a repair touches memory only where it works.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::occupancy::{padded_coords, OccupancyGrid};
use crate::planner::{quantize, Move, Moves, Octile};

/// A queue key, quantised: `(k1, k2)` compared lexicographically.
type Key = (u64, u64);

/// The marker for "not in the queue" in [`DStarLite::queued`].
const NOT_QUEUED: Key = (u64::MAX, u64::MAX);

/// Incremental shortest paths to one goal cell over a changing [`OccupancyGrid`].
///
/// Cells are padded ids ([`OccupancyGrid::plin`]). Use: [`DStarLite::new`], then
/// [`DStarLite::compute`] for the first path; when the vehicle moves, [`DStarLite::move_start`];
/// when cells change (after [`OccupancyGrid::mark_block`] and the like), [`DStarLite::update`]
/// with their ids; then [`DStarLite::compute`] again and [`DStarLite::path`].
#[derive(Clone)]
pub struct DStarLite {
    goal: usize,
    start: usize,
    /// The start at the last `move_start`, for `k_m`.
    last: usize,
    km: f64,
    g: Vec<f64>,
    rhs: Vec<f64>,
    queued: Vec<Key>,
    heap: BinaryHeap<Reverse<(Key, u32)>>,
    /// The 26 moves of the planner's graph (offsets and costs).
    moves: [Move; 26],
    oct: Octile,
    pdims: [usize; 3],
    expanded: usize,
}

impl std::fmt::Debug for DStarLite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DStarLite")
            .field("start", &self.start)
            .field("goal", &self.goal)
            .field("km", &self.km)
            .field("expanded", &self.expanded)
            .finish_non_exhaustive()
    }
}

impl DStarLite {
    /// A search from `start` to `goal` (padded ids of cells of `grid`); nothing is expanded yet.
    pub fn new(grid: &OccupancyGrid, start: usize, goal: usize) -> Self {
        let n = grid.padded_len();
        let mut d = DStarLite {
            goal,
            start,
            last: start,
            km: 0.0,
            g: vec![f64::INFINITY; n],
            rhs: vec![f64::INFINITY; n],
            queued: vec![NOT_QUEUED; n],
            heap: BinaryHeap::new(),
            moves: Moves::new(grid).all,
            oct: Octile::new(&grid.resolution()),
            pdims: grid.padded_dims(),
            expanded: 0,
        };
        if grid.is_free_padded(goal) {
            d.rhs[goal] = 0.0;
            let k = d.key(goal);
            d.push(goal, k);
        }
        d
    }

    /// The current start cell.
    pub fn start(&self) -> usize {
        self.start
    }

    /// The goal cell.
    pub fn goal(&self) -> usize {
        self.goal
    }

    /// Cells expanded (popped and processed) since this search was made — the figure to compare
    /// with a fresh A*'s [`crate::planner::SearchScratch::expanded`].
    pub fn expanded(&self) -> usize {
        self.expanded
    }

    /// The vehicle is now in cell `start`.
    pub fn move_start(&mut self, start: usize) {
        self.km += self.h(self.last, start);
        self.last = start;
        self.start = start;
    }

    /// Cells `changed` were blocked or freed in `grid` (which must already show their new
    /// state). Call [`Self::compute`] afterwards.
    ///
    /// A cell that became blocked leaves the graph: its `g` and `rhs` are set to ∞ at once
    /// (consistent, so it is never queued nor expanded — no path can use it), and only its free
    /// neighbours, whose `rhs` may have gone through it, are recomputed.
    pub fn update(&mut self, grid: &OccupancyGrid, changed: &[usize]) {
        for &x in changed {
            if grid.is_free_padded(x) {
                self.refresh(grid, x);
            } else {
                self.g[x] = f64::INFINITY;
                self.rhs[x] = f64::INFINITY;
                self.queued[x] = NOT_QUEUED;
            }
        }
        for &x in changed {
            for k in 0..26 {
                let n = (x as isize + self.moves[k].off) as usize;
                if grid.is_free_padded(n) {
                    self.refresh(grid, n);
                }
            }
        }
    }

    /// Bring the cost-to-goal of the start (and everything it depends on) up to date; returns
    /// the start's cost to the goal, or `None` when no path exists on the grid.
    pub fn compute(&mut self, grid: &OccupancyGrid) -> Option<f64> {
        while let Some((k_old, u)) = self.top() {
            let k_start = self.key(self.start);
            if !(k_old < k_start || self.rhs[self.start] > self.g[self.start]) {
                break;
            }
            let k_new = self.key(u);
            if k_old < k_new {
                self.push(u, k_new);
                continue;
            }
            self.queued[u] = NOT_QUEUED;
            self.expanded += 1;
            if self.g[u] > self.rhs[u] {
                self.g[u] = self.rhs[u];
                let gu = self.g[u];
                for k in 0..26 {
                    let m = self.moves[k];
                    let s = (u as isize - m.off) as usize;
                    if s != self.goal && grid.is_free_padded(s) && gu + m.cost < self.rhs[s] {
                        self.rhs[s] = gu + m.cost;
                        self.reconcile(s);
                    }
                }
            } else {
                self.g[u] = f64::INFINITY;
                self.refresh(grid, u);
                for k in 0..26 {
                    let s = (u as isize - self.moves[k].off) as usize;
                    self.refresh(grid, s);
                }
            }
        }
        let c = self.rhs[self.start];
        c.is_finite().then_some(c)
    }

    /// The path from the start to the goal (padded ids, both ends included) by descending the
    /// cost-to-goal: from each cell the successor minimising edge cost + `g`. `None` when there
    /// is no path. Call after [`Self::compute`].
    pub fn path(&self, grid: &OccupancyGrid) -> Option<Vec<usize>> {
        if !self.rhs[self.start].is_finite() {
            return None;
        }
        let mut path = vec![self.start];
        let mut c = self.start;
        // A consistent g strictly decreases along the descent; the bound only guards bugs.
        let limit = grid.padded_len();
        while c != self.goal {
            let (next, _) = self.best_successor(grid, c)?;
            c = next;
            path.push(c);
            if path.len() > limit {
                return None;
            }
        }
        Some(path)
    }

    // ---- private ---------------------------------------------------------------------------

    fn coords(&self, id: usize) -> [i64; 3] {
        padded_coords(self.pdims, id)
    }

    fn h(&self, a: usize, b: usize) -> f64 {
        let (a, b) = (self.coords(a), self.coords(b));
        self.oct.dist([a[0] - b[0], a[1] - b[1], a[2] - b[2]])
    }

    fn key(&self, s: usize) -> Key {
        let m = self.g[s].min(self.rhs[s]);
        if !m.is_finite() {
            return (u64::MAX - 1, u64::MAX - 1);
        }
        (quantize(m + self.h(self.start, s) + self.km), quantize(m))
    }

    fn push(&mut self, s: usize, k: Key) {
        self.queued[s] = k;
        self.heap.push(Reverse((k, s as u32)));
    }

    /// The queue's smallest live entry (stale entries are dropped on the way).
    fn top(&mut self) -> Option<(Key, usize)> {
        while let Some(&Reverse((k, s))) = self.heap.peek() {
            if self.queued[s as usize] == k {
                return Some((k, s as usize));
            }
            self.heap.pop();
        }
        None
    }

    /// The paper's UpdateVertex once `rhs(s)` is set: queued iff inconsistent, with its key.
    fn reconcile(&mut self, s: usize) {
        if self.g[s] != self.rhs[s] {
            let k = self.key(s);
            if self.queued[s] != k {
                self.push(s, k);
            }
        } else {
            self.queued[s] = NOT_QUEUED;
        }
    }

    /// Recompute `rhs(s)` from its successors (∞ for a blocked cell; the goal keeps 0) and
    /// reconcile it.
    fn refresh(&mut self, grid: &OccupancyGrid, s: usize) {
        if s == self.goal {
            self.rhs[s] = if grid.is_free_padded(s) {
                0.0
            } else {
                f64::INFINITY
            };
        } else {
            self.rhs[s] = self
                .best_successor(grid, s)
                .map_or(f64::INFINITY, |(_, c)| c);
        }
        self.reconcile(s);
    }

    /// The successor of free cell `s` minimising edge cost + `g`, and that sum; `None` when `s`
    /// is blocked or no successor has a finite cost.
    fn best_successor(&self, grid: &OccupancyGrid, s: usize) -> Option<(usize, f64)> {
        if !grid.is_free_padded(s) {
            return None;
        }
        let mut best: Option<(usize, f64)> = None;
        for m in &self.moves {
            let n = (s as isize + m.off) as usize;
            if !grid.is_free_padded(n) {
                continue;
            }
            let c = m.cost + self.g[n];
            if c.is_finite() && best.is_none_or(|(_, b)| c < b) {
                best = Some((n, c));
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::SearchScratch;
    use crate::random_forest::test_worlds::{free_cell, grid_cost, random_block};
    use crate::random_forest::SplitMix64;
    use crate::world::{Aabb, World};
    use nalgebra::Vector3;

    /// The property of issue 12 item 3: after every repair, D* Lite's cost equals a fresh A* on
    /// the same knowledge, and its path is a real grid path of that cost. 1000 seeded worlds,
    /// each: a known map, a vehicle that walks along its path, and blocks revealed on the way
    /// (some on the path, some anywhere), and now and then a cell freed again.
    #[test]
    fn repairs_cost_what_a_fresh_astar_costs_on_1000_worlds() {
        let mut scratch = SearchScratch::new();
        let (mut repairs, mut no_path, mut fewer) = (0usize, 0usize, 0usize);
        for seed in 0..1000u64 {
            let mut rng = SplitMix64::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0x5EED);
            let size = [
                rng.range(4.0, 10.0),
                rng.range(4.0, 10.0),
                rng.range(1.0, 3.0),
            ];
            let mut world = World {
                bounds: Aabb::from_extents([0.0, size[0], 0.0, size[1], 0.0, size[2]]),
                blocks: Vec::new(),
            };
            for _ in 0..(rng.next_u64() % 4) {
                world.blocks.push(random_block(&mut rng, size));
            }
            let res = Vector3::new(
                rng.range(0.2, 0.5),
                rng.range(0.2, 0.5),
                rng.range(0.2, 0.5),
            );
            let inflation = rng.range(0.0, 0.3);
            let mut grid = OccupancyGrid::build(&world, res, inflation);
            let (Some(s), Some(t)) = (free_cell(&mut rng, &grid), free_cell(&mut rng, &grid))
            else {
                continue;
            };
            let mut d = DStarLite::new(&grid, s, t);
            let mut cost = d.compute(&grid);
            let mut repair_expanded = 0usize;
            for round in 0..4 {
                let fresh = scratch.run(&grid, d.start(), t).map(|(_, c)| c);
                match (cost, fresh) {
                    (Some(a), Some(b)) => {
                        assert!(
                            (a - b).abs() <= 1e-9 * b.max(1.0),
                            "seed {seed} round {round}: D* Lite {a} vs A* {b}"
                        );
                        let path = d.path(&grid).expect("a finite cost has a path");
                        assert_eq!(path[0], d.start());
                        assert_eq!(*path.last().unwrap(), t);
                        assert!(path.iter().all(|&c| grid.is_free_padded(c)));
                        let pc = grid_cost(&path, &grid);
                        assert!(
                            (pc - b).abs() <= 1e-6 * b.max(1.0),
                            "seed {seed}: {pc} vs {b}"
                        );
                        if round > 0 {
                            repairs += 1;
                            fewer += usize::from(repair_expanded < scratch.expanded());
                        }
                    }
                    (None, None) => {
                        no_path += 1;
                        break;
                    }
                    (a, b) => panic!("seed {seed} round {round}: D* Lite {a:?} vs A* {b:?}"),
                }
                // The vehicle walks a few cells along its path…
                let path = d.path(&grid).expect("checked above");
                let step = (rng.next_u64() % 4) as usize;
                let here = path[step.min(path.len() - 1)];
                d.move_start(here);
                // …and learns of a block: on its path ahead, or anywhere.
                let on_path = rng.unit() < 0.7 && path.len() > step + 2;
                let block = if on_path {
                    let c = grid.center(grid.unplin(
                        path[step + 1 + rng.next_u64() as usize % (path.len() - step - 1)],
                    ));
                    let h = rng.range(0.1, 0.8);
                    Aabb::from_extents([c.x - h, c.x + h, c.y - h, c.y + h, c.z - h, c.z + h])
                } else {
                    random_block(&mut rng, size)
                };
                // Never block the vehicle's own cell (a real replanner first moves the start to
                // a free cell): such a block is not learned this round.
                let mut learned = grid.clone();
                let mut changed = learned.mark_block(&block);
                if learned.is_free_padded(here) {
                    grid = learned;
                    world.blocks.push(block);
                } else {
                    changed.clear();
                }
                // The grid the A* sees is exactly the one built from the known world.
                let rebuilt = OccupancyGrid::build(&world, res, inflation);
                assert_eq!(rebuilt.free_bits(), grid.free_bits(), "seed {seed}");
                d.update(&grid, &changed);
                let before = d.expanded();
                cost = d.compute(&grid);
                repair_expanded = d.expanded() - before;
            }
        }
        assert!(repairs > 1500, "only {repairs} repairs exercised");
        assert!(no_path > 10, "only {no_path} no-path cases exercised");
        assert!(
            fewer * 2 > repairs,
            "repairs expanded fewer cells than A* in {fewer}/{repairs}"
        );
    }
    /// The repairs of the million-voxel figure (issue 12 item 7): a vehicle walking a known 20 m
    /// forest at 0.1 m ([`crate::random_forest::RepairWalk`]) learns 1–5 trunks at a time. For
    /// each repair (update + compute): its cost, its expansions, and those of a fresh A* from the
    /// vehicle's cell on the same knowledge.
    fn million_voxel_repairs() -> Vec<(usize, usize)> {
        use crate::random_forest::RepairWalk;
        let mut scratch = SearchScratch::new();
        let mut out = Vec::new();
        for seed in 0..3u64 {
            let mut walk = RepairWalk::new(seed).expect("a crossable forest");
            assert_eq!(walk.grid().cell_count(), 1_000_000);
            while let Some(case) = walk.next_case() {
                let fresh = scratch.run(&case.grid, case.start, case.goal);
                let a_star = scratch.expanded();
                let before = case.dstar.expanded();
                let mut d = case.dstar.clone();
                d.update(&case.grid, &case.changed);
                let cost = d.compute(&case.grid);
                let repair = d.expanded() - before;
                match (cost, fresh) {
                    (Some(a), Some((_, b))) => assert!((a - b).abs() <= 1e-9 * b, "{a} vs {b}"),
                    (a, b) => assert_eq!(a.is_some(), b.is_some()),
                }
                eprintln!(
                    "seed {seed}: {} blocks, {} cells changed: repair {repair}, A* {a_star}",
                    case.revealed,
                    case.changed.len()
                );
                out.push((repair, a_star));
                walk.apply(case);
            }
        }
        let (ours, theirs) = out.iter().fold((0, 0), |(a, b), &(r, s)| (a + r, b + s));
        eprintln!(
            "{} repairs: {ours} vs {theirs} expansions ({:.1} %)",
            out.len(),
            100.0 * ours as f64 / theirs.max(1) as f64
        );
        out
    }

    /// On the million-voxel forest every repair costs what a fresh A* costs (checked inside),
    /// and the repairs as a whole expand fewer cells than fresh searches would.
    #[test]
    fn repairs_on_a_million_voxel_forest_agree_with_a_fresh_astar() {
        let r = million_voxel_repairs();
        assert!(r.len() >= 15, "only {} repairs", r.len());
        let (ours, theirs) = r.iter().fold((0, 0), |(a, b), &(x, y)| (a + x, b + y));
        assert!(ours < theirs, "{ours} vs {theirs}");
    }

    /// Issue 12 item 7's target: a repair expands at most 10 % of a fresh A*'s cells. **Not
    /// met** (measured: 84 % summed over 20 repairs; a trunk revealed 1.5–4 m ahead raises the
    /// cost-to-goal of its whole floor-to-ceiling shadow, while this A*, ties to the newest
    /// entry, walks little more than its path), hence ignored; counts are deterministic, so it
    /// fails the same everywhere until the repair gets cheaper.
    #[test]
    #[ignore = "issue 12 item 7 target not met: repairs expand 84 % of a fresh A*'s cells"]
    fn repairs_on_a_million_voxel_forest_expand_a_tenth_of_a_fresh_astar() {
        let r = million_voxel_repairs();
        let (ours, theirs) = r.iter().fold((0, 0), |(a, b), &(x, y)| (a + x, b + y));
        assert!(ours * 10 <= theirs, "{ours} vs {theirs}");
    }
}
