//! Voxel path planning through a block map (a jump point search by default, A* beside it as
//! the reference), with exact-geometry line-of-sight pruning.
//!
//! Why it exists: the trajectory generator needs a short, sparse, provably collision-free
//! polyline from start to goal. The pipeline is
//!
//! 1. [`OccupancyGrid::build`] — a conservative grid: a cell is free only if its whole box has
//!    clearance ≥ `inflation` (robot radius + margin) from every block and bound face.
//! 2. A* over the free cells, 26-connected, edge cost = Euclidean distance between cell centres
//!    (per-axis resolution), heuristic = the exact 26-connected ("octile-3D") distance, which is a
//!    norm on cell offsets and therefore admissible *and* consistent for any per-axis resolution.
//!    The result is an optimal path on the grid. Ties on `f` go to the larger `g`. The default
//!    search ([`Search::Jps`]) is a jump point search over the same graph with the same optimal
//!    cost, expanding only jump points.
//! 3. Pruning: greedy line-of-sight shortcutting of the dense path, then a farthest-visible pass
//!    over the surviving waypoints. A shortcut is accepted only if its **exact** clearance against
//!    the [`World`] (blocks and bounds) is ≥ `inflation` along its whole length
//!    ([`segment_is_clear`], built on the exact [`segment_box_distance`]).
//!
//! Safety argument: consecutive dense-path cell centres are 26-neighbours, and the segment
//! between two neighbouring centres lies in the union of the two closed cell boxes, which are
//! free, so it is clear by the grid invariant. The start/goal points are joined to their own cell
//! centre (inside that free cell) or, when the conservative grid marks their cell occupied even
//! though the exact point is legal, to the nearest free cell whose connecting segment passes the
//! exact check. Every other segment of the output passed the exact check. So every segment of
//! `dense_path` and `waypoints` has clearance ≥ `inflation` (up to floating-point rounding; the
//! grid adds 1e-9 m of slack to absorb it).
//!
//! Pure: no clock, no I/O — a [`Plan`] is a function of its inputs alone. Callers that want
//! timings measure around the calls (`flight::prepare` does, for `planning_ms`).

use crate::occupancy::{padded_coords, OccupancyGrid};
use crate::world::{polyline_length, Aabb, World};
use nalgebra::Vector3;
use std::cell::RefCell;
use std::fmt;

/// Planner settings. `inflation` is the robot radius plus the safety margin, computed by the
/// caller (the course's default is 0.25 + 0.1 = 0.35 m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    /// Cell size per axis, metres.
    pub resolution: Vector3<f64>,
    /// Minimum clearance of the robot's centre from every block and bound face, metres.
    pub inflation: f64,
}

impl PlanOptions {
    /// Same resolution on all three axes.
    pub fn uniform(resolution: f64, inflation: f64) -> Self {
        PlanOptions {
            resolution: Vector3::repeat(resolution),
            inflation,
        }
    }
}

impl Default for PlanOptions {
    /// 0.1 m cells, 0.25 m robot radius + 0.1 m margin.
    fn default() -> Self {
        PlanOptions::uniform(0.1, 0.35)
    }
}

/// A planned path. A [`straight_plan`] (no search: the segment is clear) has `expanded == 0`,
/// the segment as both `dense_path` and `waypoints`, and its length as `grid_cost`.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Start, the centres of the path's grid cells in order, goal (consecutive duplicates
    /// removed).
    pub dense_path: Vec<Vector3<f64>>,
    /// The pruned polyline; first is exactly the start, last exactly the goal.
    pub waypoints: Vec<Vector3<f64>>,
    /// Length of the `waypoints` polyline, metres.
    pub path_length: f64,
    /// Grid cost between the first and last grid cell (sum of centre-to-centre distances); the
    /// quantity both searches minimise.
    pub grid_cost: f64,
    /// Cells expanded (closed) by A*, or jump points expanded by the JPS; 0 for a
    /// [`straight_plan`].
    pub expanded: usize,
    /// Cells per axis of the grid used.
    pub grid_dims: [usize; 3],
    /// Peak bytes held while planning: the grid plus A*'s arrays and open list.
    pub memory_bytes: usize,
}

/// Which thing a point is too close to.
#[derive(Debug, Clone, PartialEq)]
pub enum Obstacle {
    /// Block number `index` (0-based, in map-file order) with its extents.
    Block { index: usize, extents: [f64; 6] },
    /// A face of the map bounds, e.g. `z = 0`.
    Bound { axis: char, value: f64 },
}

impl fmt::Display for Obstacle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Obstacle::Block { index, extents: e } => write!(
                f,
                "block #{index} (x {:.3}..{:.3}, y {:.3}..{:.3}, z {:.3}..{:.3})",
                e[0], e[1], e[2], e[3], e[4], e[5]
            ),
            Obstacle::Bound { axis, value } => write!(f, "the map bound {axis} = {value:.3}"),
        }
    }
}

/// Why no plan was produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("invalid planner options: {0}")]
    InvalidOptions(String),
    #[error(
        "start {} is outside the map bounds {}",
        fmt_point(point),
        fmt_box(bounds)
    )]
    StartOutOfBounds { point: [f64; 3], bounds: [f64; 6] },
    #[error(
        "goal {} is outside the map bounds {}",
        fmt_point(point),
        fmt_box(bounds)
    )]
    GoalOutOfBounds { point: [f64; 3], bounds: [f64; 6] },
    #[error(
        "start {} is too close to {obstacle}: clearance {clearance:.3} m, but the robot needs \
         {required:.3} m (radius + margin) — {:.3} m short",
        fmt_point(point), required - clearance
    )]
    StartInObstacle {
        point: [f64; 3],
        obstacle: Obstacle,
        clearance: f64,
        required: f64,
    },
    #[error(
        "goal {} is too close to {obstacle}: clearance {clearance:.3} m, but the robot needs \
         {required:.3} m (radius + margin) — {:.3} m short",
        fmt_point(point), required - clearance
    )]
    GoalInObstacle {
        point: [f64; 3],
        obstacle: Obstacle,
        clearance: f64,
        required: f64,
    },
    #[error(
        "start {} is clear, but no free grid cell can be reached from it in a straight line; \
         try a finer resolution",
        fmt_point(point)
    )]
    StartIsolated { point: [f64; 3] },
    #[error(
        "goal {} is clear, but no free grid cell can be reached from it in a straight line; \
         try a finer resolution",
        fmt_point(point)
    )]
    GoalIsolated { point: [f64; 3] },
    #[error(
        "no collision-free path from start to goal at this resolution and clearance \
         (searched every reachable cell; {expanded} cells or jump points expanded)"
    )]
    NoPath { expanded: usize },
}

fn fmt_point(p: &[f64; 3]) -> String {
    format!("({:.3}, {:.3}, {:.3})", p[0], p[1], p[2])
}

fn fmt_box(e: &[f64; 6]) -> String {
    format!(
        "x {:.3}..{:.3}, y {:.3}..{:.3}, z {:.3}..{:.3}",
        e[0], e[1], e[2], e[3], e[4], e[5]
    )
}

fn arr(p: &Vector3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// Build a grid for `world` and plan `start → goal` on it.
pub fn plan(
    world: &World,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    opts: &PlanOptions,
) -> Result<Plan, PlanError> {
    validate_options(world, opts)?;
    check_endpoints(world, &start, &goal, opts.inflation)?;
    let grid = OccupancyGrid::build(world, opts.resolution, opts.inflation);
    plan_on_grid(&grid, world, start, goal, opts)
}

/// The plan `[start, goal]` when the straight segment between them passes the exact clearance
/// check ([`segment_is_clear`] at `opts.inflation`), else `None` — without a search.
///
/// Why it exists: a leg with line of sight needs no A*, and on a large map even a search that
/// dives straight to the goal pays for the grid-sized parts of its working memory. The waypoints
/// are what [`plan_on_grid`] returns for such a leg anyway: [`prune`]'s second pass joins the
/// first and last point whenever that segment is clear (the differences: if the goal lies
/// within 1e-12 m of its cell centre, A*'s path ends at the centre, this one at the goal; and
/// where the grid cannot connect an endpoint — a coarse grid near a wall — A* fails and this
/// does not). The safety argument is the exact check itself. `grid_dims` and `memory_bytes` are those of the
/// grid the leg would have been searched on (it is held while planning).
pub fn straight_plan(
    grid: &OccupancyGrid,
    world: &World,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    opts: &PlanOptions,
) -> Option<Plan> {
    if !segment_is_clear(world, &start, &goal, opts.inflation) {
        return None;
    }
    let waypoints = vec![start, goal];
    let length = polyline_length(&waypoints);
    Some(Plan {
        dense_path: waypoints.clone(),
        waypoints,
        path_length: length,
        grid_cost: length,
        expanded: 0,
        grid_dims: grid.dims(),
        memory_bytes: grid.memory_bytes(),
    })
}

/// Plan `start → goal` on a grid built earlier (with the same `world`, resolution and
/// inflation as `opts`), so multi-leg missions rasterise the map once.
///
/// The search's working memory is a per-thread [`SearchScratch`], reused by every call on the
/// same thread (see [`plan_on_grid_with`] to manage it explicitly).
pub fn plan_on_grid(
    grid: &OccupancyGrid,
    world: &World,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    opts: &PlanOptions,
) -> Result<Plan, PlanError> {
    thread_local! {
        static SCRATCH: RefCell<SearchScratch> = RefCell::new(SearchScratch::new());
    }
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut scratch) => plan_on_grid_with(&mut scratch, grid, world, start, goal, opts),
        // Only reachable if a caller re-enters the planner from inside it; stay correct.
        Err(_) => plan_on_grid_with(&mut SearchScratch::new(), grid, world, start, goal, opts),
    })
}

/// [`plan_on_grid`] with caller-owned search memory: `scratch` may be reused across calls, grids
/// and maps; it is reset (in time proportional to what the previous search touched, not to the
/// grid) at the start of every search.
pub fn plan_on_grid_with(
    scratch: &mut SearchScratch,
    grid: &OccupancyGrid,
    world: &World,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    opts: &PlanOptions,
) -> Result<Plan, PlanError> {
    plan_on_grid_using(scratch, grid, world, start, goal, opts, Search::default())
}

/// [`plan_on_grid_with`] with the grid search chosen explicitly: the jump point search
/// [`Search::Jps`] (what every other entry point uses) or the plain [`Search::AStar`]. Both return the optimal
/// `grid_cost`; endpoint handling and pruning are the same. `expanded` counts the cells A*
/// closed, or the jump points the JPS expanded.
pub fn plan_on_grid_using(
    scratch: &mut SearchScratch,
    grid: &OccupancyGrid,
    world: &World,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    opts: &PlanOptions,
    search: Search,
) -> Result<Plan, PlanError> {
    validate_options(world, opts)?;
    if grid.resolution() != opts.resolution
        || grid.inflation() != opts.inflation
        || grid.origin() != world.bounds.min
        || OccupancyGrid::dims_for(&world.bounds, &opts.resolution) != Some(grid.dims())
    {
        return Err(PlanError::InvalidOptions(
            "the occupancy grid was built for a different map, resolution or inflation".into(),
        ));
    }
    check_endpoints(world, &start, &goal, opts.inflation)?;

    let r = opts.inflation;
    let s_idx =
        connect(grid, world, &start, r).ok_or(PlanError::StartIsolated { point: arr(&start) })?;
    let g_idx =
        connect(grid, world, &goal, r).ok_or(PlanError::GoalIsolated { point: arr(&goal) })?;
    let (s_id, g_id) = (grid.plin(s_idx), grid.plin(g_idx));
    let result = match search {
        Search::Jps => scratch.run_jps(grid, s_id, g_id),
        Search::AStar => scratch.run(grid, s_id, g_id),
    };
    let memory_bytes = grid.memory_bytes() + scratch.search_bytes();
    let expanded = scratch.expanded;
    let (cells, grid_cost) = match result {
        Some(x) => x,
        None => return Err(PlanError::NoPath { expanded }),
    };

    let mut dense_path = Vec::with_capacity(cells.len() + 2);
    dense_path.push(start);
    for id in cells {
        push_dedup(&mut dense_path, grid.center(grid.unplin(id)));
    }
    push_dedup(&mut dense_path, goal);
    if dense_path.len() == 1 {
        dense_path.push(goal); // start == goal: keep a two-point path
    }

    let waypoints = prune(world, &dense_path, r);
    let path_length = polyline_length(&waypoints);

    Ok(Plan {
        dense_path,
        waypoints,
        path_length,
        grid_cost,
        expanded,
        grid_dims: grid.dims(),
        memory_bytes,
    })
}

fn push_dedup(v: &mut Vec<Vector3<f64>>, p: Vector3<f64>) {
    if v.last().is_none_or(|q| (q - p).norm() > 1e-12) {
        v.push(p);
    }
}

fn validate_options(world: &World, opts: &PlanOptions) -> Result<(), PlanError> {
    if !opts.resolution.iter().all(|r| r.is_finite() && *r > 0.0) {
        return Err(PlanError::InvalidOptions(format!(
            "resolution must be positive and finite, got [{}, {}, {}]",
            opts.resolution.x, opts.resolution.y, opts.resolution.z
        )));
    }
    if !(opts.inflation.is_finite() && opts.inflation >= 0.0) {
        return Err(PlanError::InvalidOptions(format!(
            "inflation (robot radius + margin) must be non-negative and finite, got {}",
            opts.inflation
        )));
    }
    if !(0..3).all(|a| world.bounds.size()[a] > 0.0) {
        return Err(PlanError::InvalidOptions(format!(
            "map bounds are empty: {}",
            fmt_box(&world.bounds.extents())
        )));
    }
    if OccupancyGrid::dims_for(&world.bounds, &opts.resolution).is_none() {
        return Err(PlanError::InvalidOptions(format!(
            "resolution [{}, {}, {}] gives more than 2^32 cells for bounds {}",
            opts.resolution.x,
            opts.resolution.y,
            opts.resolution.z,
            fmt_box(&world.bounds.extents())
        )));
    }
    Ok(())
}

/// The nearest obstacle (block or bound face) to `p` and its distance.
fn nearest_obstacle(world: &World, p: &Vector3<f64>) -> (Obstacle, f64) {
    let axes = ['x', 'y', 'z'];
    let mut best = (
        Obstacle::Bound {
            axis: 'x',
            value: world.bounds.min.x,
        },
        f64::INFINITY,
    );
    for a in 0..3 {
        for v in [world.bounds.min[a], world.bounds.max[a]] {
            let d = (p[a] - v).abs();
            if d < best.1 {
                best = (
                    Obstacle::Bound {
                        axis: axes[a],
                        value: v,
                    },
                    d,
                );
            }
        }
    }
    for (index, b) in world.blocks.iter().enumerate() {
        let d = b.distance(p);
        if d < best.1 {
            best = (
                Obstacle::Block {
                    index,
                    extents: b.extents(),
                },
                d,
            );
        }
    }
    best
}

fn check_endpoints(
    world: &World,
    start: &Vector3<f64>,
    goal: &Vector3<f64>,
    r: f64,
) -> Result<(), PlanError> {
    let bounds = world.bounds.extents();
    if !world.bounds.contains(start) {
        return Err(PlanError::StartOutOfBounds {
            point: arr(start),
            bounds,
        });
    }
    if !world.bounds.contains(goal) {
        return Err(PlanError::GoalOutOfBounds {
            point: arr(goal),
            bounds,
        });
    }
    for (p, is_start) in [(start, true), (goal, false)] {
        let (obstacle, clearance) = nearest_obstacle(world, p);
        if clearance < r {
            let point = arr(p);
            return Err(if is_start {
                PlanError::StartInObstacle {
                    point,
                    obstacle,
                    clearance,
                    required: r,
                }
            } else {
                PlanError::GoalInObstacle {
                    point,
                    obstacle,
                    clearance,
                    required: r,
                }
            });
        }
    }
    Ok(())
}

/// The grid cell a legal point `p` joins the search at: its own cell if free (the segment to the
/// centre then lies in the free cell), else the nearest free cell within 4 cells per axis whose
/// straight connection to `p` passes the exact clearance check.
pub(crate) fn connect(
    grid: &OccupancyGrid,
    world: &World,
    p: &Vector3<f64>,
    r: f64,
) -> Option<[usize; 3]> {
    let idx = grid.index_of(p)?;
    if grid.is_free(idx) {
        return Some(idx);
    }
    const K: usize = 4;
    let d = grid.dims();
    let mut cand: Vec<(f64, [usize; 3])> = Vec::new();
    for k in idx[2].saturating_sub(K)..(idx[2] + K + 1).min(d[2]) {
        for j in idx[1].saturating_sub(K)..(idx[1] + K + 1).min(d[1]) {
            for i in idx[0].saturating_sub(K)..(idx[0] + K + 1).min(d[0]) {
                if grid.is_free([i, j, k]) {
                    cand.push(((grid.center([i, j, k]) - p).norm(), [i, j, k]));
                }
            }
        }
    }
    cand.sort_by(|a, b| a.0.total_cmp(&b.0));
    cand.into_iter()
        .find(|(_, c)| segment_is_clear(world, p, &grid.center(*c), r))
        .map(|(_, c)| c)
}

// ---- A* ----------------------------------------------------------------------------------------

/// Quantum of `f` in the open-list order, metres. Equal-cost grid paths are everywhere on a
/// 26-connected grid (every cell of a whole parallelepiped between two points lies on one), and
/// their `f` values differ only by rounding noise (~1e-14 m); without quantising, that noise —
/// not the tie-break — would decide the order and A* would flood the whole region. With the
/// quantum, A* can only close a cell with a `g` at most `F_QUANTUM` per step above optimal, so
/// the returned cost is optimal to well under a micrometre.
pub(crate) const F_QUANTUM: f64 = 1e-10;

/// `f` in units of [`F_QUANTUM`], rounded to nearest (`f ≥ 0`).
#[inline]
pub(crate) fn quantize(f: f64) -> u64 {
    // Through i64: one conversion instruction instead of the unsigned one's range fix-up; the
    // same value for every `f` below 9e8 m (negative `f` would give 0 either way).
    ((f * (1.0 / F_QUANTUM) + 0.5) as i64).max(0) as u64
}

/// The open list: a monotone radix heap on quantised `f`, popping equal keys last-in first-out.
///
/// Why a monotone queue is enough: the heuristic is consistent, so a cell pushed while
/// expanding `c` has `f ≥ f(c)`, and `f(c)` is the last key popped — the keys popped are
/// non-decreasing. Floating-point rounding can put a child's key one quantum *below* its
/// parent's; [`RadixHeap::push`] clamps it up to the last popped key, which changes the order by
/// at most that one quantum (within the tolerance [`F_QUANTUM`] already grants).
///
/// How it works: keys are read as 16 hexadecimal digits (levels). Bucket `(l, d)` holds keys
/// whose highest digit differing from `last` (the last popped key) is digit `l`, and is `d`
/// there (above `last`'s); bucket 0 holds keys equal to `last`. Popping from an empty bucket 0
/// takes the lowest non-empty bucket (lowest level, then digit: two bit masks say which are
/// non-empty), makes its minimum the new `last` and redistributes it — each entry then lands on
/// a lower level, so an entry moves at most 16 times (with bits: 64): push is O(1),
/// pop amortised O(log of the key spread), with no comparisons of whole keys. Why digits and
/// not bits (one bucket a bit, the textbook radix heap): with keys in 1e-10 m quanta a grid
/// search's open list spans ~30 bits, and its entries moved 3–5 times each; a move is most of
/// a pop's cost.
///
/// Why LIFO among equal keys: on the plateaus of equal `f` (every cell of an equal-cost
/// parallelepiped), popping the newest entry first continues from the cell just expanded — a
/// depth-first run towards the goal instead of a breadth-first flood of the plateau. Only the
/// order among equal `f` is affected, so optimality is not.
///
/// Both the LIFO ties and the key clamp are deliberate, and the reason this heap is hand-written
/// rather than taken from a crate. LIFO is exact, not approximate: equal keys always share a
/// bucket, a bucket keeps push order (redistribution moves a whole bucket, in order, into
/// buckets that are empty at that moment), and [`RadixHeap::pop`] takes the *last* entry of
/// bucket 0. `std`'s `BinaryHeap` orders ties arbitrarily, and the expanded-cell counts (and the
/// path A* returns among equal-cost ones) depend on this order. The clamp keeps the heap
/// monotone: the bucket index assumes every key ≥ `last`, and a rounding-low child key (below
/// `last`) has no correct bucket — popped later, it would lower `last` under entries filed
/// against the old one and break the order. The `radix-heap` crate panics on such a key.
/// Changing either changes which of the equal-cost paths is returned — and every flight.
#[derive(Clone)]
pub(crate) struct RadixHeap {
    /// Bucket 0, then bucket `(l, d)` at `1 + 16 l + d`.
    buckets: Box<[Vec<(u64, u32)>; 257]>,
    /// Bit `l`: some bucket of level `l` is non-empty.
    levels: u16,
    /// Bit `d` of `digits[l]`: bucket `(l, d)` is non-empty.
    digits: [u16; 16],
    last: u64,
    len: usize,
    /// Largest simultaneous number of entries (for memory reporting), as seen by the pops (a
    /// search ends on a pop, so that is every push's too; one update a pop instead of a push).
    peak: usize,
}

impl RadixHeap {
    pub(crate) fn new() -> Self {
        RadixHeap {
            buckets: Box::new(std::array::from_fn(|_| Vec::new())),
            levels: 0,
            digits: [0; 16],
            last: 0,
            len: 0,
            peak: 0,
        }
    }

    /// Empty the heap, keeping its allocations.
    pub(crate) fn reset(&mut self) {
        for b in self.buckets.iter_mut() {
            b.clear();
        }
        self.levels = 0;
        self.digits = [0; 16];
        self.last = 0;
        self.len = 0;
        self.peak = 0;
    }

    #[inline]
    fn file(&mut self, e: (u64, u32)) {
        let x = e.0 ^ self.last;
        if x == 0 {
            self.buckets[0].push(e);
        } else {
            let l = (63 - x.leading_zeros()) / 4;
            let d = (e.0 >> (4 * l)) & 15;
            self.levels |= 1 << l;
            self.digits[l as usize] |= 1 << d;
            self.buckets[1 + 16 * l as usize + d as usize].push(e);
        }
    }

    #[inline]
    pub(crate) fn push(&mut self, key: u64, id: u32) {
        self.file((key.max(self.last), id));
        self.len += 1;
    }

    #[inline]
    pub(crate) fn pop(&mut self) -> Option<(u64, u32)> {
        self.pop_live(|_| true)
    }

    /// [`Self::pop`], dropping on the way entries whose id is no longer `live` (a cell closed
    /// since it was pushed: the caller would skip it). Entries are only dropped from a bucket
    /// being redistributed, so a stale entry may still be returned; the order of the others
    /// is exactly [`Self::pop`]'s (a dropped entry is no minimum, so `last` after each returned
    /// entry is that entry's key, as without dropping). Why: about half the entries of an A*
    /// over the grid are superseded duplicates, and each redistribution would move them again.
    #[inline]
    pub(crate) fn pop_live(&mut self, live: impl Fn(u32) -> bool) -> Option<(u64, u32)> {
        self.peak = self.peak.max(self.len);
        while self.buckets[0].is_empty() {
            if self.levels == 0 {
                return None;
            }
            let l = self.levels.trailing_zeros() as usize;
            let d = self.digits[l].trailing_zeros() as usize;
            self.digits[l] &= !(1 << d);
            if self.digits[l] == 0 {
                self.levels &= !(1 << l);
            }
            let i = 1 + 16 * l + d;
            let mut from = std::mem::take(&mut self.buckets[i]);
            let before = from.len();
            let mut last = u64::MAX;
            from.retain(|e| {
                let keep = live(e.1);
                if keep {
                    last = last.min(e.0);
                }
                keep
            });
            self.len -= before - from.len();
            if !from.is_empty() {
                self.last = last;
                for &e in &from {
                    self.file(e);
                }
            }
            from.clear();
            self.buckets[i] = from; // keep the allocation
        }
        self.len -= 1;
        self.buckets[0].pop()
    }

    /// Bytes of the largest live entry set of the last search plus the bucket headers.
    fn memory_bytes(&self) -> usize {
        // Entries move between buckets, so count the peak live set once; the buckets' spare
        // capacity is bounded by the same peak.
        self.peak * std::mem::size_of::<(u64, u32)>()
            + std::mem::size_of::<Self>()
            + std::mem::size_of::<[Vec<(u64, u32)>; 257]>()
    }
}

/// Per-cell search state (`g` and how the cell was entered), stored in pages of [`PAGE`]
/// consecutive padded ids that are handed out on first touch.
///
/// Why paged: an A* search touches a region around the optimal path, usually a small part of
/// the grid (17 % of the 12M-voxel window map), so dense `g`/`parent` arrays over the whole grid
/// wasted most of their bytes and had to be re-initialised on every call. Here a search costs
/// memory for the pages it touches only, and resetting is clearing the page table (one `u32` per
/// page) — no per-cell clearing, because a recycled page's `via` bytes are zeroed when it is
/// handed out again and `g` is only read where `via != 0`.
///
/// Why `via` instead of a parent id: a cell's parent is `id − offset[via − 1]`, so one byte
/// replaces a 4-byte parent index, and `via == 0` doubles as "not reached in this search".
struct CellStore {
    /// Page number of each page of padded ids, or [`NO_PAGE`].
    table: Vec<u32>,
    /// `g` (metres) by slot; valid only where `via != 0`.
    g: Vec<f64>,
    /// 0 = not reached; `k + 1` = entered by move `k` (of [`Moves::all`]); [`VIA_ROOT`] = start.
    via: Vec<u8>,
    /// Parent padded id by slot (the JPS only: its parents are jump points, not neighbours);
    /// kept as long as `g` while `parents` is set, else empty.
    parent: Vec<u32>,
    parents: bool,
    /// Pages handed out in the current search.
    used: usize,
}

const PAGE_SHIFT: usize = 12;
/// Cells per page: 4096 (36 KB of state), a few x-rows of a typical grid.
const PAGE: usize = 1 << PAGE_SHIFT;
const NO_PAGE: u32 = u32::MAX;
/// `via` of the start cell.
pub(crate) const VIA_ROOT: u8 = 27;

impl CellStore {
    fn new() -> Self {
        CellStore {
            table: Vec::new(),
            g: Vec::new(),
            via: Vec::new(),
            parent: Vec::new(),
            parents: false,
            used: 0,
        }
    }

    /// Forget every cell (keeping the pages for reuse) and cover `cells` padded ids.
    fn reset(&mut self, cells: usize) {
        self.table.clear();
        self.table.resize(cells.div_ceil(PAGE), NO_PAGE);
        self.used = 0;
        self.parents = false;
    }

    /// [`Self::reset`], and keep a parent id per cell from now on.
    fn reset_with_parents(&mut self, cells: usize) {
        self.reset(cells);
        self.parents = true;
        self.parent.resize(self.g.len(), 0);
    }

    /// Slot of a cell whose page exists.
    #[inline]
    fn slot(&self, id: usize) -> Option<usize> {
        let p = self.table[id >> PAGE_SHIFT];
        (p != NO_PAGE).then_some(((p as usize) << PAGE_SHIFT) | (id & (PAGE - 1)))
    }

    /// Slot of a cell, handing out (and clearing the `via` bytes of) its page if needed.
    #[inline]
    fn slot_or_alloc(&mut self, id: usize) -> usize {
        let t = id >> PAGE_SHIFT;
        let mut p = self.table[t];
        if p == NO_PAGE {
            p = self.used as u32;
            self.used += 1;
            let end = self.used * PAGE;
            if self.via.len() < end {
                self.via.resize(end, 0);
                self.g.resize(end, 0.0);
            } else {
                self.via[end - PAGE..end].fill(0);
            }
            if self.parents && self.parent.len() < end {
                self.parent.resize(end, 0);
            }
            self.table[t] = p;
        }
        ((p as usize) << PAGE_SHIFT) | (id & (PAGE - 1))
    }

    /// Bytes of the current search's working set (pages handed out plus the page table).
    fn memory_bytes(&self) -> usize {
        let per_cell = std::mem::size_of::<f64>() + 1 + if self.parents { 4 } else { 0 };
        self.used * PAGE * per_cell + self.table.len() * 4
    }
}

/// One of the 26 moves: padded-id offset, cell delta, edge cost (metres).
#[derive(Clone, Copy)]
pub(crate) struct Move {
    pub(crate) off: isize,
    pub(crate) d: [i64; 3],
    pub(crate) cost: f64,
}

/// The 26 moves of a grid and, for each way a cell can have been entered, the moves worth
/// trying out of it.
///
/// Why the pruning is exact: let cell `c` be expanded with final parent `p` (closed earlier)
/// and let `n = c + e` be adjacent to `p` (or `p` itself). When `p` was expanded, `n` got
/// `g(n) ≤ g(p) + |pn|` (by induction: `p` either relaxed `n`, or pruned it by this same rule
/// via its own parent, or `n` was already closed with its optimal `g`). The cell centres `p, c, n`
/// are never collinear for such `n ≠ p` (that would need `e = d`, i.e. `n = p + 2d`, which is not
/// adjacent to `p`), so the triangle inequality is strict: `g(p) + |pn| < g(p) + |pc| + |cn| =
/// g(c) + |cn|`, and relaxing `n` from `c` could never lower its `g`. Hence the invariant A*'s
/// optimality proof needs — every free neighbour `n` of a closed cell `c` has
/// `g(n) ≤ g(c) + |cn|` — still holds, and the closed `g` values are unchanged. What remains
/// is the moves with `‖d + e‖∞ = 2`: 9 after a face move, 15 after an edge move, 19 after a
/// corner move (26 from the start), about 15 on average instead of 26.
#[derive(Clone)]
pub(crate) struct Moves {
    pub(crate) all: [Move; 26],
    /// `succ[via − 1][..succ_len[via − 1]]`: indices into `all`.
    succ: [[u8; 26]; 27],
    succ_len: [u8; 27],
}

impl Moves {
    pub(crate) fn new(grid: &OccupancyGrid) -> Self {
        let pd = grid.padded_dims();
        let res = grid.resolution();
        let mut all = [Move {
            off: 0,
            d: [0; 3],
            cost: 0.0,
        }; 26];
        let mut k = 0;
        for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    if dx == 0 && dy == 0 && dz == 0 {
                        continue;
                    }
                    let off = dx + pd[0] as i64 * (dy + pd[1] as i64 * dz);
                    let cost =
                        Vector3::new(dx as f64 * res.x, dy as f64 * res.y, dz as f64 * res.z)
                            .norm();
                    all[k] = Move {
                        off: off as isize,
                        d: [dx, dy, dz],
                        cost,
                    };
                    k += 1;
                }
            }
        }
        let mut succ = [[0u8; 26]; 27];
        let mut succ_len = [0u8; 27];
        for v in 0..27 {
            for (j, e) in all.iter().enumerate() {
                let keep = v == 26 || {
                    let d = all[v].d;
                    (0..3).any(|a| (d[a] + e.d[a]).abs() > 1)
                };
                if keep {
                    succ[v][succ_len[v] as usize] = j as u8;
                    succ_len[v] += 1;
                }
            }
        }
        Moves {
            all,
            succ,
            succ_len,
        }
    }

    /// Moves to try out of a cell entered with `via` (see [`CellStore::via`]).
    #[inline]
    pub(crate) fn after(&self, via: u8) -> &[u8] {
        let v = via as usize - 1;
        &self.succ[v][..self.succ_len[v] as usize]
    }
}

/// Reusable A* working memory: the open-able bit set, the paged per-cell state
/// (`CellStore`) and the open list. Keep one per thread (as [`plan_on_grid`] does) or pass
/// your own to [`plan_on_grid_with`]; it grows to the largest search it has served and is
/// never shrunk, so drop it to give the memory back.
pub struct SearchScratch {
    /// 1 = free and not yet closed: one bit test rejects both obstacles and closed cells.
    openable: Vec<u64>,
    cells: CellStore,
    open: RadixHeap,
    /// Cells expanded (closed) by the last search.
    expanded: usize,
}

impl Default for SearchScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for SearchScratch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SearchScratch")
            .field("pages", &(self.cells.via.len() / PAGE))
            .field("expanded", &self.expanded)
            .finish_non_exhaustive()
    }
}

/// The exact 26-connected grid distance for per-axis cell sizes `r`. For a cell offset with
/// absolute counts sorted `n1 ≥ n2 ≥ n3` on axes `a1, a2, a3` it is
/// `n3·|r| + (n2−n3)·|(r_a1, r_a2)| + (n1−n2)·r_a1`: the Lovász extension of the (submodular)
/// move-cost function, hence the cheapest move decomposition and a norm — so it is admissible
/// and consistent.
#[derive(Clone, Copy)]
pub(crate) struct Octile {
    r: [f64; 3],
    d2: [[f64; 3]; 3],
    d3: f64,
}

impl Octile {
    pub(crate) fn new(res: &Vector3<f64>) -> Self {
        let r = [res.x, res.y, res.z];
        let mut d2 = [[0.0; 3]; 3];
        for (i, row) in d2.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (r[i] * r[i] + r[j] * r[j]).sqrt();
            }
        }
        Octile {
            r,
            d2,
            d3: res.norm(),
        }
    }

    #[inline]
    pub(crate) fn dist(&self, n: [i64; 3]) -> f64 {
        let n = [
            n[0].unsigned_abs(),
            n[1].unsigned_abs(),
            n[2].unsigned_abs(),
        ];
        let (mut a, mut b, mut c) = (0usize, 1usize, 2usize);
        if n[a] < n[b] {
            std::mem::swap(&mut a, &mut b);
        }
        if n[b] < n[c] {
            std::mem::swap(&mut b, &mut c);
        }
        if n[a] < n[b] {
            std::mem::swap(&mut a, &mut b);
        }
        n[c] as f64 * self.d3
            + (n[b] - n[c]) as f64 * self.d2[a][b]
            + (n[a] - n[b]) as f64 * self.r[a]
    }
}

impl SearchScratch {
    /// Empty scratch; it allocates on first use.
    pub fn new() -> Self {
        SearchScratch {
            openable: Vec::new(),
            cells: CellStore::new(),
            open: RadixHeap::new(),
            expanded: 0,
        }
    }

    /// Cells the last search expanded (closed).
    pub fn expanded(&self) -> usize {
        self.expanded
    }

    /// Bytes the last search used: open-able bits, touched pages, page table, open list.
    fn search_bytes(&self) -> usize {
        self.openable.len() * 8 + self.cells.memory_bytes() + self.open.memory_bytes()
    }

    /// Search `grid` from padded id `s` to `t`; returns the cell ids `s..=t` and the cost, or
    /// `None` once the component of `s` is exhausted. Ties on `f` go to the newest entry.
    pub(crate) fn run(
        &mut self,
        grid: &OccupancyGrid,
        s: usize,
        t: usize,
    ) -> Option<(Vec<usize>, f64)> {
        let coords = |id: usize| grid.padded_coords(id);
        let moves = Moves::new(grid);
        let res = grid.resolution();
        let oct = Octile::new(&res);
        let tc = coords(t);
        let h0 = {
            let c = coords(s);
            oct.dist([c[0] - tc[0], c[1] - tc[1], c[2] - tc[2]])
        };

        let SearchScratch {
            openable,
            cells,
            open,
            expanded,
        } = self;
        openable.clear();
        openable.extend_from_slice(grid.free_bits());
        cells.reset(grid.padded_len());
        open.reset();
        *expanded = 0;

        let slot = cells.slot_or_alloc(s);
        cells.g[slot] = 0.0;
        cells.via[slot] = VIA_ROOT;
        open.push(quantize(h0), s as u32);
        // Entries of cells closed since are dropped when their bucket is redistributed.
        let live = |openable: &[u64], id: u32| openable[id as usize >> 6] & (1 << (id & 63)) != 0;
        while let Some((_, id)) = open.pop_live(|id| live(openable, id)) {
            let id = id as usize;
            let (w, bit) = (id >> 6, 1u64 << (id & 63));
            if openable[w] & bit == 0 {
                continue; // stale entry (lazy deletion)
            }
            openable[w] &= !bit;
            *expanded += 1;
            // The first (non-stale) pop of a cell carries its smallest f = g + h(cell), i.e.
            // its current g.
            let slot = cells.slot(id).expect("an open cell has been reached");
            let (g, via) = (cells.g[slot], cells.via[slot]);
            if id == t {
                let mut path = vec![t];
                let mut c = t;
                loop {
                    let v = cells.via[cells.slot(c).expect("path cells are reached")];
                    if v == VIA_ROOT {
                        break;
                    }
                    c = (c as isize - moves.all[v as usize - 1].off) as usize;
                    path.push(c);
                }
                path.reverse();
                return Some((path, g));
            }
            let c = coords(id);
            let dc = [c[0] - tc[0], c[1] - tc[1], c[2] - tc[2]];
            for &k in moves.after(via) {
                let m = &moves.all[k as usize];
                let n = (id as isize + m.off) as usize;
                if openable[n >> 6] & (1u64 << (n & 63)) == 0 {
                    continue;
                }
                let ng = g + m.cost;
                let ns = cells.slot_or_alloc(n);
                if cells.via[ns] != 0 && ng >= cells.g[ns] {
                    continue;
                }
                cells.g[ns] = ng;
                cells.via[ns] = k + 1;
                let f = ng + oct.dist([dc[0] + m.d[0], dc[1] + m.d[1], dc[2] + m.d[2]]);
                open.push(quantize(f), n as u32);
            }
        }
        None
    }
}

// ---- JPS-3D ------------------------------------------------------------------------------------

/// Which grid search [`plan_on_grid_using`] runs. Both return a path of the same (optimal)
/// `grid_cost`; they may return different paths among equal-cost ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Search {
    /// Jump point search over the 26-connected grid (its optimality argument is on the private
    /// `Jumps` tables in this file): the default. 3–28× faster than A* on the course maps, same
    /// cost (its stop bits are built once per grid, [`OccupancyGrid::prepare_jps`]). Its paths
    /// alone flew up to 6.6 % slower than A*'s (window, forest): not the search but the greedy
    /// prune, whose corners depend on which equal-cost grid path it is given. The flight
    /// pipeline therefore searches each leg both ways and flies whichever of the pruned
    /// candidates fits the shortest trajectory (`flight::prepare::fit_route`); so chosen, no
    /// mission flies more than 0.13 % slower than with A*'s path, most faster (README
    /// "Planning").
    #[default]
    Jps,
    /// The plain A* (the reference the JPS is tested against).
    AStar,
}

/// Per-direction tables of the jump point search: the natural successors of a cell entered by
/// each direction, and the conditions under which a non-natural successor is *forced*.
///
/// Why it is optimal (the argument the tables implement; costs are the Euclidean per-axis
/// lengths of the moves, any move into a free cell is allowed). Call a search that expands a
/// cell `c` entered by the move `d` from `p = c − d` (with `g(c) = g(p) + |d|`) only into some
/// successors `e` *canonical*. It still finds every optimal `g` if, for every `e` it skips, `n =
/// c + e` has an optimal predecessor with a larger optimal `g` than `c`, or `c` is no optimal
/// predecessor of `n` at all (induction on the optimal `g` of `n`: take its optimal predecessor
/// with the smallest optimal `g`; it was expanded with its optimal `g`, and would otherwise have
/// skipped `n`). With `v = d + e`:
/// - `‖v‖∞ ≤ 1`: `n = p + v` directly, `|v| < |d| + |e|` (no collinear pair): skip always.
/// - else `v` splits into exactly two moves `m1 = sign(v)·[|v_i| ≥ 1]`, `m2 = sign(v)·[|v_i| =
///   2]` with nested supports; the move cost is strictly submodular (a square root of a sum), so
///   `|m1| + |m2| ≤ |d| + |e|` with equality only for `{d, e} = {m1, m2}`. If an intermediate
///   cell `p + m1` or `p + m2` (a neighbour of `c`, or `c` itself) other than `c` is free, the
///   path `p → m → n` is strictly shorter (then `c` is no optimal predecessor of `n`), or — the
///   equal case, `e = m1` with `d = m2` inside it — it reaches `n` at the same cost through
///   `m = p + e`, whose optimal `g` is larger than `c`'s (`|e| > |d|`). So the induction is on
///   `g(n)` with the optimal predecessor of `n` of **largest** optimal `g` (the one entering `n`
///   by its cheapest move), which therefore has `n` as a natural or forced successor.
///
///   The natural successors are the `e = m1 ⊆ d` (same signs, support inside `d`'s): never
///   skippable. Every other `e` with `‖v‖∞ = 2` is *forced* exactly when `n` is free and every
///   intermediate cell other than `c` is blocked; otherwise it is skipped.
///
/// Jumping (Harabor & Grastien's JPS, in 3-D as in Liu et al.'s jps3d): a cell with only
/// natural successors needs no open-list entry — a face move continues, an edge or corner move
/// continues after scanning its natural sub-directions. A cell becomes a jump point when it is
/// the goal, has a forced successor, or (edge/corner moves) one of its sub-direction scans
/// finds a jump point. Every canonical path is followed exactly as the canonical search would,
/// with each intermediate `g` the sum of its move costs, so the search returns the same
/// optimal `grid_cost` as A* (tested against A* and an independent Dijkstra on random maps).
pub(crate) struct Jumps {
    moves: [Move; 26],
    /// Natural sub-directions of each direction (excluding itself): 0, 2 or 6 entries.
    sub: [[u8; 6]; 26],
    sub_len: [u8; 26],
    /// Forced-successor checks: `(e, [m offsets], m count)` per direction.
    forced: [Vec<Forced>; 26],
    /// For face moves, the [`FaceStops`] index (`2·axis + (0 for −, 1 for +)`).
    face: [Option<u8>; 26],
}

#[derive(Clone, Copy)]
struct Forced {
    /// Move index of the successor `e`.
    e: u8,
    /// Padded-id offsets (from `c`) of the intermediate cells that must all be blocked.
    m: [isize; 2],
    nm: u8,
}

impl Jumps {
    pub(crate) fn new(grid: &OccupancyGrid) -> Self {
        let base = Moves::new(grid);
        let moves = base.all;
        let pd = grid.padded_dims();
        let off = |v: [i64; 3]| (v[0] + pd[0] as i64 * (v[1] + pd[1] as i64 * v[2])) as isize;
        let index = |v: [i64; 3]| moves.iter().position(|m| m.d == v);
        let mut sub = [[0u8; 6]; 26];
        let mut sub_len = [0u8; 26];
        let mut forced: [Vec<Forced>; 26] = std::array::from_fn(|_| Vec::new());
        for (k, mk) in moves.iter().enumerate() {
            let d = mk.d;
            // Natural sub-directions: faces first, then edges (the order jps3d scans them).
            let mut subs: Vec<(usize, u8)> = moves
                .iter()
                .enumerate()
                .filter(|(j, e)| *j != k && (0..3).all(|a| e.d[a] == 0 || e.d[a] == d[a]))
                .map(|(j, e)| (e.d.iter().filter(|x| **x != 0).count(), j as u8))
                .collect();
            subs.sort();
            for (i, (_, j)) in subs.iter().enumerate() {
                sub[k][i] = *j;
            }
            sub_len[k] = subs.len() as u8;
            for (j, e) in moves.iter().enumerate() {
                let natural = j == k || subs.iter().any(|s| s.1 as usize == j);
                let v = [d[0] + e.d[0], d[1] + e.d[1], d[2] + e.d[2]];
                if natural || v.iter().all(|x| x.abs() <= 1) {
                    continue;
                }
                let m1 = v.map(|x| x.signum());
                let m2 = v.map(|x| if x.abs() == 2 { x.signum() } else { 0 });
                let mut f = Forced {
                    e: j as u8,
                    m: [0; 2],
                    nm: 0,
                };
                for mv in [m1, m2] {
                    let rel = [mv[0] - d[0], mv[1] - d[1], mv[2] - d[2]];
                    if rel != [0, 0, 0] {
                        debug_assert!(index(rel).is_some());
                        f.m[f.nm as usize] = off(rel);
                        f.nm += 1;
                    }
                }
                forced[k].push(f);
            }
        }
        let face = std::array::from_fn(|k| {
            let d = moves[k].d;
            let nz: Vec<usize> = (0..3).filter(|&a| d[a] != 0).collect();
            (nz.len() == 1).then(|| (2 * nz[0] + usize::from(d[nz[0]] > 0)) as u8)
        });
        Jumps {
            moves,
            sub,
            sub_len,
            forced,
            face,
        }
    }

    #[inline]
    fn subs(&self, k: usize) -> &[u8] {
        &self.sub[k][..self.sub_len[k] as usize]
    }

    /// True when `c`, entered by move `k`, has a forced successor.
    #[inline]
    fn has_forced(&self, bits: &[u64], c: usize, k: usize) -> bool {
        self.forced[k].iter().any(|f| {
            f.m[..f.nm as usize]
                .iter()
                .all(|&o| !free_at(bits, (c as isize + o) as usize))
                && free_at(bits, (c as isize + self.moves[f.e as usize].off) as usize)
        })
    }

    /// Scan from `c0` along move `k`: the first jump point and the number of steps to it.
    fn jump(&self, ctx: &Ctx, c0: usize, k: usize) -> Option<(usize, u32)> {
        if let Some(f) = self.face[k] {
            return ctx.face_jump(c0, f as usize);
        }
        let off = self.moves[k].off;
        let subs = self.subs(k);
        let mut c = c0;
        let mut steps = 0u32;
        loop {
            c = (c as isize + off) as usize;
            steps += 1;
            if !free_at(ctx.bits, c) {
                return None;
            }
            if c == ctx.t || self.has_forced(ctx.bits, c, k) || steps >= DIAGONAL_JUMP_LIMIT {
                return Some((c, steps));
            }
            if subs
                .iter()
                .any(|&s| self.jump(ctx, c, s as usize).is_some())
            {
                return Some((c, steps));
            }
        }
    }
}

/// Edge and corner scans stop after this many steps, making the cell a jump point.
///
/// Why: a diagonal scan runs its natural sub-direction scans at every step (a corner move three
/// face and three edge scans, each edge scan two face scans per step), so an unbounded corner
/// jump costs the cube of its length. Stopping early keeps the search optimal: a jump point is
/// expanded with exactly the natural and forced successors the canonical search would give the
/// cell for its entering move, so any cell may be made one (it costs an open-list entry, not a
/// path). Measured on the window map at 0.05 m (12 M voxels; instructions per plan,
/// cachegrind, face scans already word scans): unbounded 0.89 G (6 701 jump points); 8 steps
/// 0.43 G; 4 steps 0.42 G (60 246); 2 steps 0.44 G — 4 is the knee. (With y and z face scans
/// cell by cell, as before [`FaceStops`] kept transposed layouts, unbounded was 3.5 G.) Face
/// scans are not bounded: they are word scans and cost a few words per jump.
const DIAGONAL_JUMP_LIMIT: u32 = 4;

/// What a scan needs: the free bits, the face stop bits, the goal.
struct Ctx<'a> {
    bits: &'a [u64],
    stops: &'a FaceStops,
    t: usize,
    /// Padded dims x, y.
    pd: [i64; 2],
    /// The goal's padded coordinates.
    tc: [i64; 3],
}

impl Ctx<'_> {
    /// A face scan (direction `f` = 2·axis + (0 for −, 1 for +)) from `c0`: the first cell that is
    /// blocked (`None`) or has a forced successor, or the goal if that comes first. Every axis is
    /// a word scan: the stop bits of the y and z directions are kept in layouts where that axis
    /// is the fastest ([`FaceStops`]), so a ray is 64 cells per step on any axis.
    #[inline]
    fn face_jump(&self, c0: usize, f: usize) -> Option<(usize, u32)> {
        let stop = &self.stops.masks[f];
        let (axis, plus) = (f / 2, f % 2 == 1);
        let layout = &self.stops.layouts[axis];
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let c = padded_coords(self.stops.pdims, c0);
        // The ray's row in the axis's layout: `c[axis]` along it, `(c[u], c[v])` across.
        let from =
            c[axis] as usize + layout.row_bits * (c[u] as usize + layout.n[1] * c[v] as usize);
        // The stop cell (the padding is blocked, so every ray has one in its row).
        let end = if plus {
            let from = from + 1;
            let mut w = from >> 6;
            let mut word = stop[w] & (u64::MAX << (from & 63));
            while word == 0 {
                w += 1;
                word = stop[w];
            }
            (w << 6) | word.trailing_zeros() as usize
        } else {
            let from = from - 1;
            let mut w = from >> 6;
            let mut word = stop[w] & (u64::MAX >> (63 - (from & 63)));
            while word == 0 {
                w -= 1;
                word = stop[w];
            }
            (w << 6) | (63 - word.leading_zeros() as usize)
        };
        let steps = end.abs_diff(from);
        // The goal on the ray before the stop (the word scan skips it).
        let tc = self.tc;
        if tc[u] == c[u] && tc[v] == c[v] {
            let along = tc[axis] - c[axis];
            if along != 0 && (along > 0) == plus && along.unsigned_abs() as usize <= steps {
                return Some((self.t, along.unsigned_abs() as u32));
            }
        }
        let stride = [1, self.pd[0] as usize, (self.pd[0] * self.pd[1]) as usize][axis];
        let end = if plus {
            c0 + steps * stride
        } else {
            c0 - steps * stride
        };
        if free_at(self.bits, end) {
            Some((end, steps as u32))
        } else {
            None
        }
    }
}

/// A layout of the padded grid with one axis fastest: `n` are the padded sizes in the order
/// (that axis, the first other, the second other); each row along the fast axis starts on a
/// word, `row_bits` (a multiple of 64, ≥ `n[0]`) apart, so the rows next to a row are whole
/// words away and the stop bits are built by word-aligned passes.
#[derive(Debug, Clone, Copy, Default)]
struct Layout {
    n: [usize; 3],
    row_bits: usize,
}

impl Layout {
    fn new(pd: [usize; 3], axis: usize) -> Self {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        Layout {
            n: [pd[axis], pd[u], pd[v]],
            row_bits: pd[axis].div_ceil(64) * 64,
        }
    }

    fn words(&self) -> usize {
        self.row_bits / 64 * self.n[1] * self.n[2]
    }
}

/// Per face direction, the cells where a face scan stops: blocked cells, and free cells with a
/// forced successor for that direction (a blocked side neighbour `c + o` whose cell ahead
/// `c + o + a` is free, `o` one of the 8 offsets across the axis). Computed a word (64 cells
/// along the layout's fast axis) at a time: `Q = ¬F ∧ F(· + a)` dilated by one cell along both
/// cross axes, or'ed with `¬F`. The masks of axis `a` are kept in the layout where `a` is the
/// fastest axis (x: the grid's rows copied; y and z: the free bits transposed), rows starting
/// on words, so every face scan is a word scan and the cross-axis dilations are whole-word
/// offsets.
///
/// A function of the grid's free bits alone, so it is built once per grid
/// ([`OccupancyGrid::jps_stops`], on the first JPS search) and shared by every search on it;
/// [`OccupancyGrid::mark_block`], the one way a grid changes, drops it.
#[derive(Clone)]
pub(crate) struct FaceStops {
    /// Index `2·axis + (0 for −, 1 for +)`, one bit per cell of `layouts[axis]` (1 = stop).
    masks: [Vec<u64>; 6],
    /// Per axis, the layout its masks use.
    layouts: [Layout; 3],
    /// The grid's padded dims.
    pdims: [usize; 3],
}

impl fmt::Debug for FaceStops {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FaceStops")
            .field("bytes", &self.memory_bytes())
            .finish_non_exhaustive()
    }
}

impl FaceStops {
    pub(crate) fn memory_bytes(&self) -> usize {
        self.masks.iter().map(|m| m.capacity() * 8).sum::<usize>()
    }

    /// The stop bits of `grid`'s current free bits.
    pub(crate) fn build(grid: &OccupancyGrid) -> FaceStops {
        let pd = grid.padded_dims();
        let mut masks: [Vec<u64>; 6] = std::array::from_fn(|_| Vec::new());
        let mut layouts = [Layout::default(); 3];
        let [mut xs, mut t, mut q, mut d]: [Vec<u64>; 4] = std::array::from_fn(|_| Vec::new());
        layout_into(grid.free_bits(), pd, 0, &mut xs);
        for axis in 0..3 {
            let layout = Layout::new(pd, axis);
            layouts[axis] = layout;
            let bits: &[u64] = if axis == 0 {
                &xs
            } else {
                transpose_rows(&xs, pd, axis, &mut t);
                &t
            };
            let n = bits.len();
            // Word offsets of the rows next to a row, across the first and second other axis.
            let (su, sv) = (layout.row_bits / 64, layout.row_bits / 64 * layout.n[1]);
            for m in 0..2 {
                // Q = ¬F ∧ F(· + a): the next cell along the row (bits past a row's end, and
                // the one word past the last, read as blocked: they are padding or unused).
                q.clear();
                if m == 1 {
                    q.extend((0..n).map(|w| {
                        let next = bits.get(w + 1).map_or(0, |x| x << 63);
                        !bits[w] & ((bits[w] >> 1) | next)
                    }));
                } else {
                    q.extend((0..n).map(|w| {
                        let prev = if w > 0 { bits[w - 1] >> 63 } else { 0 };
                        !bits[w] & ((bits[w] << 1) | prev)
                    }));
                }
                dilate(&q, su, &mut d);
                let mask = &mut masks[2 * axis + m];
                dilate(&d, sv, mask);
                for (m, b) in mask.iter_mut().zip(bits) {
                    *m |= !b;
                }
                mask.shrink_to_fit();
            }
        }
        FaceStops {
            masks,
            layouts,
            pdims: pd,
        }
    }
}

/// `out[w] = src[w − step] | src[w] | src[w + step]` (missing words read as 0).
fn dilate(src: &[u64], step: usize, out: &mut Vec<u64>) {
    out.clear();
    out.extend_from_slice(src);
    if step < src.len() {
        for (o, s) in out[step..].iter_mut().zip(src) {
            *o |= s;
        }
        for (o, s) in out.iter_mut().zip(&src[step..]) {
            *o |= s;
        }
    }
}

/// The free bits of a grid with padded dims `pd` (x fastest) in the layout where `axis` is
/// fastest, the others following in cyclic order (x: x, y, z; y: y, z, x; z: z, x, y), each
/// row starting on a word ([`Layout`]; the bits past a row's end are 0), into `out`.
fn layout_into(src: &[u64], pd: [usize; 3], axis: usize, out: &mut Vec<u64>) {
    if axis == 0 {
        let rw = pd[0].div_ceil(64);
        out.clear();
        out.resize(Layout::new(pd, 0).words(), 0);
        for row in 0..pd[1] * pd[2] {
            for i in 0..rw {
                let len = (pd[0] - 64 * i).min(64);
                out[row * rw + i] = read_bits(src, row * pd[0] + 64 * i, len);
            }
        }
    } else {
        let mut xs = Vec::new();
        layout_into(src, pd, 0, &mut xs);
        transpose_rows(&xs, pd, axis, out);
    }
}

/// The x layout `xs` (from [`layout_into`]) turned into the layout where `axis` (1: y, 2: z)
/// is fastest, into `out`. In blocks of 64 × 64 cells of an (x, `axis`) plane: 64 source
/// words, transposed in registers, written as 64 words.
fn transpose_rows(xs: &[u64], pd: [usize; 3], axis: usize, out: &mut Vec<u64>) {
    let (rwx, rw) = (pd[0].div_ceil(64), pd[axis].div_ceil(64));
    out.clear();
    out.resize(Layout::new(pd, axis).words(), 0);
    // The coordinate that is neither x nor `axis` (z for y, y for z) is fixed in a plane.
    let other = 3 - axis;
    let mut block = [0u64; 64];
    for o in 0..pd[other] {
        for a0 in (0..pd[axis]).step_by(64) {
            let na = (pd[axis] - a0).min(64);
            for x0 in (0..pd[0]).step_by(64) {
                let nx = (pd[0] - x0).min(64);
                for (r, w) in block.iter_mut().enumerate() {
                    *w = if r < na {
                        let a = a0 + r;
                        // The x row at (`axis` = a, `other` = o): rows are indexed (y, z).
                        let row = if axis == 1 {
                            a + pd[1] * o
                        } else {
                            o + pd[1] * a
                        };
                        xs[row * rwx + x0 / 64]
                    } else {
                        0
                    };
                }
                transpose64(&mut block);
                for (xi, w) in block.iter().enumerate().take(nx) {
                    let x = x0 + xi;
                    // The destination row of (x, o): y rows are indexed (z, x), z rows (x, y).
                    let row = if axis == 1 {
                        o + pd[2] * x
                    } else {
                        x + pd[0] * o
                    };
                    out[row * rw + a0 / 64] = *w;
                }
            }
        }
    }
}

/// Transpose a 64 × 64 bit matrix in place (row `r` = word `r`, column `c` = bit `c`): after it
/// bit `c` of word `r` is the old bit `r` of word `c`.
fn transpose64(a: &mut [u64; 64]) {
    let mut j = 32;
    let mut m: u64 = 0x0000_0000_FFFF_FFFF;
    while j != 0 {
        let mut k = 0;
        while k < 64 {
            let t = ((a[k] >> j) ^ a[k + j]) & m;
            a[k] ^= t << j;
            a[k + j] ^= t;
            k = (k + j + 1) & !j;
        }
        j >>= 1;
        m ^= m << j;
    }
}

/// `len` (≤ 64) bits of `bits` starting at bit `at`, in the low bits.
#[inline]
fn read_bits(bits: &[u64], at: usize, len: usize) -> u64 {
    let (w, s) = (at >> 6, at & 63);
    let mut v = bits[w] >> s;
    if s != 0 && w + 1 < bits.len() {
        v |= bits[w + 1] << (64 - s);
    }
    if len < 64 {
        v &= (1u64 << len) - 1;
    }
    v
}

#[inline]
fn free_at(bits: &[u64], id: usize) -> bool {
    (bits[id >> 6] >> (id & 63)) & 1 == 1
}

/// `via` flag of a closed cell in the JPS (the low bits keep the entering move + 1).
const CLOSED: u8 = 0x80;

impl SearchScratch {
    /// Jump point search on `grid` from padded id `s` to `t`; the same contract as
    /// [`SearchScratch::run`] (every cell of the path, `s..=t`, and its cost). `expanded`
    /// counts the jump points expanded.
    fn run_jps(&mut self, grid: &OccupancyGrid, s: usize, t: usize) -> Option<(Vec<usize>, f64)> {
        let pd = grid.padded_dims();
        let coords = |id: usize| grid.padded_coords(id);
        let jumps = Jumps::new(grid);
        let oct = Octile::new(&grid.resolution());
        let tc = coords(t);
        let h = |id: usize| {
            let c = coords(id);
            oct.dist([c[0] - tc[0], c[1] - tc[1], c[2] - tc[2]])
        };
        let bits = grid.free_bits();
        let SearchScratch {
            openable,
            cells,
            open,
            expanded,
        } = self;
        openable.clear(); // unused by the JPS (closed cells are flagged in `via`)
                          // Built once per grid (and again after the grid is mutated), not per search.
        let stops = grid.jps_stops();
        let ctx = Ctx {
            bits,
            stops,
            t,
            pd: [pd[0] as i64, pd[1] as i64],
            tc: grid.padded_coords(t),
        };
        cells.reset_with_parents(grid.padded_len());
        open.reset();
        *expanded = 0;

        let slot = cells.slot_or_alloc(s);
        cells.g[slot] = 0.0;
        cells.via[slot] = VIA_ROOT;
        cells.parent[slot] = s as u32;
        open.push(quantize(h(s)), s as u32);
        let all: Vec<u8> = (0..26).collect();
        let mut succ: Vec<u8> = Vec::with_capacity(26);
        while let Some((_, id)) = open.pop() {
            let id = id as usize;
            let slot = cells.slot(id).expect("an open cell has been reached");
            let via = cells.via[slot];
            if via & CLOSED != 0 {
                continue; // stale entry
            }
            cells.via[slot] = via | CLOSED;
            *expanded += 1;
            let g = cells.g[slot];
            if id == t {
                let mut jp = vec![t];
                let mut c = t;
                while c != s {
                    c = cells.parent[cells.slot(c).expect("path cells are reached")] as usize;
                    jp.push(c);
                }
                jp.reverse();
                let mut path = vec![s];
                for w in jp.windows(2) {
                    let (a, b) = (w[0], w[1]);
                    let k = (cells.via[cells.slot(b).expect("reached")] & !CLOSED) as usize - 1;
                    let off = jumps.moves[k].off;
                    let mut c = a;
                    while c != b {
                        c = (c as isize + off) as usize;
                        path.push(c);
                    }
                }
                return Some((path, g));
            }
            succ.clear();
            if via == VIA_ROOT {
                succ.extend_from_slice(&all);
            } else {
                let k = via as usize - 1;
                succ.extend_from_slice(jumps.subs(k));
                succ.push(k as u8);
                for f in &jumps.forced[k] {
                    let blocked = f.m[..f.nm as usize]
                        .iter()
                        .all(|&o| !free_at(bits, (id as isize + o) as usize));
                    if blocked {
                        succ.push(f.e);
                    }
                }
            }
            for &e in &succ {
                let Some((n, steps)) = jumps.jump(&ctx, id, e as usize) else {
                    continue;
                };
                let ng = g + steps as f64 * jumps.moves[e as usize].cost;
                let ns = cells.slot_or_alloc(n);
                let v = cells.via[ns];
                if v != 0 && (v & CLOSED != 0 || ng >= cells.g[ns]) {
                    continue;
                }
                cells.g[ns] = ng;
                cells.via[ns] = e + 1;
                cells.parent[ns] = id as u32;
                open.push(quantize(ng + h(n)), n as u32);
            }
        }
        None
    }
}

// ---- exact geometry and pruning ----------------------------------------------------------------

/// Exact Euclidean distance between the segment `a → b` and the box `bx` (0 if they meet).
///
/// The squared distance from `a + t(b − a)` to the box is, per axis, 0 inside the slab and a
/// quadratic outside; it is piecewise quadratic in `t` with breakpoints where the point crosses a
/// slab plane (at most six). On each piece the quadratic is minimised in closed form. No sampling:
/// the result is exact up to floating-point rounding.
pub fn segment_box_distance(a: &Vector3<f64>, b: &Vector3<f64>, bx: &Aabb) -> f64 {
    let d = b - a;
    let mut ts = [0.0f64; 8];
    let mut nt = 0;
    ts[nt] = 0.0;
    nt += 1;
    for i in 0..3 {
        if d[i] != 0.0 {
            for plane in [bx.min[i], bx.max[i]] {
                let t = (plane - a[i]) / d[i];
                if t > 0.0 && t < 1.0 {
                    ts[nt] = t;
                    nt += 1;
                }
            }
        }
    }
    ts[nt] = 1.0;
    nt += 1;
    let ts = &mut ts[..nt];
    ts.sort_by(|x, y| x.total_cmp(y));
    let sq = |t: f64| {
        let p = a + d * t;
        let mut s = 0.0;
        for i in 0..3 {
            let g = (bx.min[i] - p[i]).max(p[i] - bx.max[i]).max(0.0);
            s += g * g;
        }
        s
    };
    let mut best = sq(0.0).min(sq(1.0));
    for w in ts.windows(2) {
        let (lo, hi) = (w[0], w[1]);
        if hi <= lo {
            continue;
        }
        let tm = 0.5 * (lo + hi);
        // Quadratic A t² + B t + C on this piece.
        let (mut qa, mut qb) = (0.0, 0.0);
        for i in 0..3 {
            let pi = a[i] + d[i] * tm;
            let e = if pi < bx.min[i] {
                a[i] - bx.min[i]
            } else if pi > bx.max[i] {
                a[i] - bx.max[i]
            } else {
                continue;
            };
            qa += d[i] * d[i];
            qb += 2.0 * e * d[i];
        }
        let t = if qa > 0.0 {
            (-qb / (2.0 * qa)).clamp(lo, hi)
        } else {
            lo
        };
        best = best.min(sq(t)).min(sq(lo)).min(sq(hi));
    }
    best.max(0.0).sqrt()
}

/// True when every point of the segment `a → b` is inside the bounds with clearance ≥ `r` from
/// every block and bound face — an exact test (see [`segment_box_distance`]). Bound-face depth is
/// concave along a segment, so checking the two endpoints is exact for the bounds.
pub fn segment_is_clear(world: &World, a: &Vector3<f64>, b: &Vector3<f64>, r: f64) -> bool {
    if world.bounds.depth(a) < r
        || world.bounds.depth(b) < r
        || !world.bounds.contains(a)
        || !world.bounds.contains(b)
    {
        return false;
    }
    let lo = a.inf(b);
    let hi = a.sup(b);
    world.blocks.iter().all(|blk| {
        // Cheap reject: if the segment's box misses the box-inflated block, distance > r.
        let disjoint = (0..3).any(|i| lo[i] > blk.max[i] + r || hi[i] < blk.min[i] - r);
        disjoint || segment_box_distance(a, b, blk) >= r
    })
}

/// Exact minimum clearance (to blocks and bound faces) along `a → b`; 0 if it leaves the bounds.
pub fn segment_clearance_exact(world: &World, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    if !world.bounds.contains(a) || !world.bounds.contains(b) {
        return 0.0;
    }
    let mut c = world.bounds.depth(a).min(world.bounds.depth(b));
    for blk in &world.blocks {
        c = c.min(segment_box_distance(a, b, blk));
    }
    c
}

/// Shortcut the dense path. Pass 1: from each anchor, walk forward while the straight segment
/// stays clear (consecutive dense points are always kept: they are clear by construction).
/// Pass 2: over the pass-1 waypoints, jump from each to the farthest later one that is visible.
/// Both ends are kept exactly. Every segment of the result has exact clearance ≥ `r` if every
/// segment of `dense` has (as [`plan_on_grid`]'s dense path does).
pub fn prune(world: &World, dense: &[Vector3<f64>], r: f64) -> Vec<Vector3<f64>> {
    let n = dense.len();
    if n <= 2 {
        return dense.to_vec();
    }
    let mut wp = vec![dense[0]];
    let mut i = 0;
    while i < n - 1 {
        let mut j = i + 1;
        while j + 1 < n && segment_is_clear(world, &dense[i], &dense[j + 1], r) {
            j += 1;
        }
        wp.push(dense[j]);
        i = j;
    }
    let m = wp.len();
    let mut out = vec![wp[0]];
    let mut i = 0;
    while i < m - 1 {
        let mut j = m - 1;
        while j > i + 1 && !segment_is_clear(world, &wp[i], &wp[j], r) {
            j -= 1;
        }
        out.push(wp[j]);
        i = j;
    }
    out
}

/// [`prune`] run from the goal end: the dense path reversed, pruned, and the result reversed
/// back (so it still starts exactly at `dense[0]` and ends at its last point). Same guarantee as
/// [`prune`]: every segment has exact clearance ≥ `r` if every segment of `dense` has.
///
/// Why it exists: the greedy prune's corners depend on which end of the grid path it starts
/// from (and on which of several equal-cost grid paths the search returned), and the time
/// allocation flies those corners differently: the two ends of the same A* path differ by up to
/// 13 % in flight time (saw, race). The flight pipeline fits both and keeps the faster
/// (`flight::prepare::fit_route`).
pub fn prune_backward(world: &World, dense: &[Vector3<f64>], r: f64) -> Vec<Vector3<f64>> {
    let reversed: Vec<Vector3<f64>> = dense.iter().rev().copied().collect();
    let mut out = prune(world, &reversed, r);
    out.reverse();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;

    fn xorshift(seed: u64) -> impl FnMut() -> u64 {
        let mut s = seed;
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        }
    }

    /// The open list's order, exactly: smallest (clamped) key first, the newest among equal
    /// keys, and entries `pop_live` drops are only dead ones — against a binary heap on (key,
    /// push number), used the way the searches use it (pop until a live entry, push children
    /// at or above its key, a rounding-low one now and then; kill some ids). Keys spread over
    /// every digit level, with many ties.
    #[test]
    fn radix_heap_pops_in_key_then_newest_order_like_a_binary_heap() {
        let mut rnd = xorshift(0x5EED);
        let mut total = 0;
        for round in 0..200 {
            let mut heap = RadixHeap::new();
            // (key clamped to the last popped one, push number, id): the max is the next pop.
            let mut reference = BinaryHeap::new();
            let mut dead = vec![false; 4000];
            let mut ids = 0u32;
            let first = rnd() % 1000;
            heap.push(first, ids);
            reference.push((Reverse(first), ids, ids));
            ids += 1;
            let mut popped = 0;
            loop {
                let ours = loop {
                    match heap.pop_live(|id| !dead[id as usize]) {
                        Some((_, id)) if dead[id as usize] => continue,
                        e => break e,
                    }
                };
                let theirs = loop {
                    match reference.pop() {
                        Some((_, _, id)) if dead[id as usize] => continue,
                        Some((Reverse(k), _, id)) => break Some((k, id)),
                        None => break None,
                    }
                };
                assert_eq!(ours, theirs, "round {round}, pop {popped}");
                let Some((last, _)) = ours else { break };
                popped += 1;
                if ids as usize + 8 > dead.len() {
                    continue;
                }
                for _ in 0..rnd() % 4 + u64::from(popped < 100) {
                    let r = rnd();
                    let key = match r % 8 {
                        0 => last.saturating_sub(1),            // rounding-low: clamped
                        1 | 2 => last,                          // a tie
                        3 => last + (r >> 8) % 16,              // the same high digits
                        _ => last + (r >> 8) % (1 << (r % 44)), // any level
                    };
                    heap.push(key, ids);
                    reference.push((Reverse(key.max(last)), ids, ids));
                    ids += 1;
                }
                for _ in 0..rnd() % 3 {
                    dead[(rnd() % u64::from(ids)) as usize] = true;
                }
            }
            total += popped;
        }
        assert!(total > 100_000, "only {total} pops");
    }

    #[test]
    fn transpose64_swaps_rows_and_columns() {
        let mut rnd = xorshift(7);
        let a: [u64; 64] = std::array::from_fn(|_| rnd());
        let mut t = a;
        transpose64(&mut t);
        for (r, row) in t.iter().enumerate() {
            for (c, col) in a.iter().enumerate() {
                assert_eq!((row >> c) & 1, (col >> r) & 1, "({r}, {c})");
            }
        }
    }

    /// The x-, y- and z-fastest layouts of the JPS's face stops hold exactly the grid's bits,
    /// on sizes that are not multiples of 64 (source rows straddle words, blocks are partial).
    #[test]
    fn transposed_layouts_hold_every_bit_where_they_should() {
        let cases: [([usize; 3], u64); 4] = [
            ([3, 5, 7], 1),
            ([70, 3, 130], 2),
            ([129, 65, 2], 3),
            ([64, 64, 64], 4),
        ];
        for (pd, seed) in cases {
            let len = pd[0] * pd[1] * pd[2];
            let mut rnd = xorshift(seed);
            let src: Vec<u64> = (0..len.div_ceil(64))
                .map(|w| {
                    let v = rnd();
                    let valid = len - 64 * w;
                    if valid >= 64 {
                        v
                    } else {
                        v & ((1u64 << valid) - 1)
                    }
                })
                .collect();
            for axis in [0, 1, 2] {
                let mut out = Vec::new();
                layout_into(&src, pd, axis, &mut out);
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let layout = Layout::new(pd, axis);
                let n = layout.n;
                let mut ones = 0;
                for z in 0..pd[2] {
                    for y in 0..pd[1] {
                        for x in 0..pd[0] {
                            let c = [x, y, z];
                            let a = x + pd[0] * (y + pd[1] * z);
                            let b = c[axis] + layout.row_bits * (c[u] + n[1] * c[v]);
                            assert_eq!(
                                free_at(&src, a),
                                free_at(&out, b),
                                "{pd:?} axis {axis} {c:?}"
                            );
                            ones += usize::from(free_at(&src, a));
                        }
                    }
                }
                let out_ones: u32 = out.iter().map(|w| w.count_ones()).sum();
                assert_eq!(out_ones as usize, ones, "{pd:?} axis {axis}: no stray bits");
            }
        }
    }

    fn sampled_box_distance(a: &Vector3<f64>, b: &Vector3<f64>, bx: &Aabb) -> f64 {
        (0..=20000)
            .map(|i| bx.distance(&(a + (b - a) * (i as f64 / 20000.0))))
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn segment_box_distance_matches_dense_sampling() {
        let bx = Aabb::from_extents([0.0, 1.0, 0.0, 2.0, 0.0, 0.5]);
        let mut s = 12345u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 10_000) as f64 / 10_000.0 * 6.0 - 2.5
        };
        for _ in 0..2000 {
            let a = Vector3::new(rnd(), rnd(), rnd());
            let b = Vector3::new(rnd(), rnd(), rnd());
            let exact = segment_box_distance(&a, &b, &bx);
            let sampled = sampled_box_distance(&a, &b, &bx);
            // Sampling can only overestimate; by at most half a step times the Lipschitz const 1.
            assert!(exact <= sampled + 1e-12, "{a:?} {b:?}: {exact} > {sampled}");
            assert!(sampled - exact <= (b - a).norm() / 20000.0 + 1e-9);
        }
        // Degenerate segment = point distance.
        let p = Vector3::new(2.0, 3.0, 1.0);
        assert!((segment_box_distance(&p, &p, &bx) - bx.distance(&p)).abs() < 1e-12);
    }

    #[test]
    fn octile_is_the_true_grid_distance() {
        // Compare with a tiny Dijkstra over 26-neighbour moves on an open lattice.
        let res = Vector3::new(0.1, 0.25, 0.4);
        let o = Octile::new(&res);
        let n = 7i64;
        let idx = |c: [i64; 3]| {
            ((c[0] + n) + (2 * n + 1) * ((c[1] + n) + (2 * n + 1) * (c[2] + n))) as usize
        };
        let size = ((2 * n + 1).pow(3)) as usize;
        let mut dist = vec![f64::INFINITY; size];
        let mut heap = BinaryHeap::new();
        dist[idx([0, 0, 0])] = 0.0;
        heap.push(Reverse((0u64, idx([0, 0, 0]))));
        let mut done = vec![false; size];
        while let Some(Reverse((_, id))) = heap.pop() {
            let g = dist[id];
            if done[id] {
                continue;
            }
            done[id] = true;
            let id = id as i64;
            let w = 2 * n + 1;
            let c = [id % w - n, (id / w) % w - n, id / (w * w) - n];
            for dz in -1..=1i64 {
                for dy in -1..=1i64 {
                    for dx in -1..=1i64 {
                        let m = [c[0] + dx, c[1] + dy, c[2] + dz];
                        if m.iter().any(|v| v.abs() > n) || (dx, dy, dz) == (0, 0, 0) {
                            continue;
                        }
                        let cost =
                            Vector3::new(dx as f64 * res.x, dy as f64 * res.y, dz as f64 * res.z)
                                .norm();
                        let k = idx(m);
                        if g + cost < dist[k] {
                            dist[k] = g + cost;
                            heap.push(Reverse(((g + cost).to_bits(), k)));
                        }
                    }
                }
            }
        }
        for z in -n..=n {
            for y in -n..=n {
                for x in -n..=n {
                    let d = dist[idx([x, y, z])];
                    assert!(
                        (o.dist([x, y, z]) - d).abs() < 1e-9,
                        "{x} {y} {z}: {} vs {d}",
                        o.dist([x, y, z])
                    );
                }
            }
        }
    }

    fn corridor() -> World {
        World {
            bounds: Aabb::from_extents([0.0, 6.0, 0.0, 4.0, 0.0, 2.0]),
            blocks: vec![Aabb::from_extents([2.5, 3.0, 0.0, 3.0, 0.0, 2.0])],
        }
    }

    #[test]
    fn plans_around_a_wall() {
        let w = corridor();
        let s = Vector3::new(1.0, 1.0, 1.0);
        let g = Vector3::new(5.0, 1.0, 1.0);
        let p = plan(&w, s, g, &PlanOptions::uniform(0.1, 0.35)).unwrap();
        assert_eq!(p.waypoints.first(), Some(&s));
        assert_eq!(p.waypoints.last(), Some(&g));
        for seg in p.waypoints.windows(2) {
            assert!(segment_clearance_exact(&w, &seg[0], &seg[1]) >= 0.35 - 1e-9);
        }
        assert!(p.path_length <= polyline_length(&p.dense_path) + 1e-9);
        // Must go over y = 3.35 at least.
        assert!(p.waypoints.iter().any(|q| q.y >= 3.3));
    }

    #[test]
    fn legal_point_in_occupied_cell_is_connected() {
        let w = corridor();
        // Clearance exactly 0.36 from the block face x = 2.5; cell [2.1, 2.2] touches the
        // inflated zone (2.5 - 2.2 = 0.3 < 0.35) so it is occupied.
        let s = Vector3::new(2.14, 1.0, 1.0);
        let res = Vector3::repeat(0.1);
        let grid = OccupancyGrid::build(&w, res, 0.35);
        assert!(!grid.is_free(grid.index_of(&s).unwrap()));
        let p = plan(
            &w,
            s,
            Vector3::new(1.0, 1.0, 1.0),
            &PlanOptions::uniform(0.1, 0.35),
        )
        .unwrap();
        assert_eq!(p.dense_path[0], s);
        assert!(segment_clearance_exact(&w, &p.dense_path[0], &p.dense_path[1]) >= 0.35);
    }
}
