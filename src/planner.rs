//! Voxel A* path planning through a block map, with exact-geometry line-of-sight pruning.
//!
//! Why it exists: the trajectory generator needs a short, sparse, provably collision-free
//! polyline from start to goal. The pipeline is
//!
//! 1. [`OccupancyGrid::build`] — a conservative grid: a cell is free only if its whole box has
//!    clearance ≥ `inflation` (robot radius + margin) from every block and bound face.
//! 2. A* over the free cells, 26-connected, edge cost = Euclidean distance between cell centres
//!    (per-axis resolution), heuristic = the exact 26-connected ("octile-3D") distance, which is a
//!    norm on cell offsets and therefore admissible *and* consistent for any per-axis resolution.
//!    The result is an optimal path on the grid. Ties on `f` go to the larger `g`.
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

use crate::occupancy::OccupancyGrid;
use crate::world::{Aabb, World};
use nalgebra::Vector3;
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::fmt;
use std::time::Instant;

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

/// A planned path.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Start, the centres of the A* cells in order, goal (consecutive duplicates removed).
    pub dense_path: Vec<Vector3<f64>>,
    /// The pruned polyline; first is exactly the start, last exactly the goal.
    pub waypoints: Vec<Vector3<f64>>,
    /// Length of the `waypoints` polyline, metres.
    pub path_length: f64,
    /// A* cost between the first and last grid cell (sum of centre-to-centre distances); the
    /// quantity A* minimises.
    pub grid_cost: f64,
    /// Cells expanded (closed) by A*.
    pub expanded: usize,
    /// Time to build the occupancy grid (0 for [`plan_on_grid`]).
    pub grid_ms: f64,
    /// Time in A* (including start/goal connection).
    pub search_ms: f64,
    /// Time in pruning.
    pub prune_ms: f64,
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
         (searched all {expanded} reachable cells)"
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
    let t0 = Instant::now();
    let grid = OccupancyGrid::build(world, opts.resolution, opts.inflation);
    let grid_ms = ms_since(t0);
    let mut p = plan_on_grid(&grid, world, start, goal, opts)?;
    p.grid_ms = grid_ms;
    Ok(p)
}

/// Plan `start → goal` on a grid built earlier (with the same `world`, resolution and
/// inflation as `opts`), so multi-leg missions rasterise the map once.
pub fn plan_on_grid(
    grid: &OccupancyGrid,
    world: &World,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    opts: &PlanOptions,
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

    let t0 = Instant::now();
    let r = opts.inflation;
    let s_idx =
        connect(grid, world, &start, r).ok_or(PlanError::StartIsolated { point: arr(&start) })?;
    let g_idx =
        connect(grid, world, &goal, r).ok_or(PlanError::GoalIsolated { point: arr(&goal) })?;
    let mut search = AStar::new(grid);
    let result = search.run(grid.plin(s_idx), grid.plin(g_idx));
    let search_ms = ms_since(t0);
    let memory_bytes = grid.memory_bytes() + search.memory_bytes();
    let (cells, grid_cost) = match result {
        Some(x) => x,
        None => {
            return Err(PlanError::NoPath {
                expanded: search.expanded,
            })
        }
    };
    let expanded = search.expanded;
    drop(search);

    let mut dense_path = Vec::with_capacity(cells.len() + 2);
    dense_path.push(start);
    for id in cells {
        push_dedup(&mut dense_path, grid.center(grid.unplin(id)));
    }
    push_dedup(&mut dense_path, goal);
    if dense_path.len() == 1 {
        dense_path.push(goal); // start == goal: keep a two-point path
    }

    let t1 = Instant::now();
    let waypoints = prune(world, &dense_path, r);
    let prune_ms = ms_since(t1);
    let path_length = polyline_length(&waypoints);

    Ok(Plan {
        dense_path,
        waypoints,
        path_length,
        grid_cost,
        expanded,
        grid_ms: 0.0,
        search_ms,
        prune_ms,
        grid_dims: grid.dims(),
        memory_bytes,
    })
}

/// Length of a polyline.
pub fn polyline_length(p: &[Vector3<f64>]) -> f64 {
    p.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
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
fn connect(grid: &OccupancyGrid, world: &World, p: &Vector3<f64>, r: f64) -> Option<[usize; 3]> {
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
/// not the `g` tie-break — would decide the order and A* would flood the whole region. With
/// the quantum, A* can only close a cell with a `g` at most `F_QUANTUM` per step above optimal,
/// so the returned cost is optimal to well under a micrometre.
const F_QUANTUM: f64 = 1e-10;

/// An open-list entry packed in a `u128` so heap comparisons are one integer compare:
/// bits 64..128 = `f` in units of [`F_QUANTUM`], bits 32..64 = the complement of `g` as `f32`
/// bits (ties on `f` go to the larger `g`, i.e. deeper), bits 0..32 = the padded cell id.
/// Wrapped in `Reverse` for a min-heap.
#[inline]
fn pack(f: f64, g: f64, id: usize) -> Reverse<u128> {
    let fq = (f * (1.0 / F_QUANTUM) + 0.5) as u64; // f ≥ 0: rounds to nearest
    let tie = !(g as f32).to_bits();
    Reverse(((fq as u128) << 64) | ((tie as u128) << 32) | id as u128)
}

#[inline]
fn unpack_id(k: Reverse<u128>) -> usize {
    (k.0 as u32) as usize
}

/// The open list: an exact two-level bucket queue. Keys are bucketed by `f` in windows of
/// `width` quanta; the lowest non-empty bucket lives in a small binary heap, later buckets
/// (up to `RING` ahead) are unsorted vectors in a ring, and anything farther waits in an
/// overflow vector that is redistributed when the ring runs dry. Every entry outside the heap
/// has a strictly larger `f` than every entry in it, so `pop` returns the global minimum (same
/// order as one big heap) while heap operations touch only a cache-sized working set.
struct OpenList {
    heap: BinaryHeap<Reverse<u128>>,
    ring: Vec<Vec<Reverse<u128>>>,
    overflow: Vec<Reverse<u128>>,
    /// Absolute bucket number held in `heap`.
    cur: u64,
    /// `f` quantum count of bucket 0's lower edge.
    base: u64,
    /// Bucket width in `f` quanta.
    width: u64,
    /// Largest simultaneous number of entries (for memory reporting).
    peak: usize,
    len: usize,
}

const RING: u64 = 1024;

impl OpenList {
    fn new(f0: f64, width_m: f64) -> Self {
        OpenList {
            heap: BinaryHeap::new(),
            ring: (0..RING).map(|_| Vec::new()).collect(),
            overflow: Vec::new(),
            cur: 0,
            base: (f0 / F_QUANTUM).round() as u64,
            width: ((width_m / F_QUANTUM) as u64).max(1),
            peak: 0,
            len: 0,
        }
    }

    #[inline]
    fn bucket(&self, key: Reverse<u128>) -> u64 {
        ((key.0 >> 64) as u64).saturating_sub(self.base) / self.width
    }

    #[inline]
    fn push(&mut self, key: Reverse<u128>) {
        self.len += 1;
        self.peak = self.peak.max(self.len);
        let b = self.bucket(key);
        if b <= self.cur {
            self.heap.push(key);
        } else if b < self.cur + RING {
            self.ring[(b % RING) as usize].push(key);
        } else {
            self.overflow.push(key);
        }
    }

    #[inline]
    fn pop(&mut self) -> Option<Reverse<u128>> {
        loop {
            if let Some(k) = self.heap.pop() {
                self.len -= 1;
                return Some(k);
            }
            if self.len == 0 {
                return None;
            }
            // Advance to the next non-empty ring bucket, or re-base from the overflow.
            let mut found = false;
            for _ in 1..RING {
                self.cur += 1;
                let slot = (self.cur % RING) as usize;
                if !self.ring[slot].is_empty() {
                    let v = std::mem::take(&mut self.ring[slot]);
                    let spare = std::mem::replace(&mut self.heap, BinaryHeap::from(v));
                    self.ring[slot] = spare.into_vec(); // empty, keeps its allocation
                    found = true;
                    break;
                }
            }
            if !found {
                let min_b = self.overflow.iter().map(|k| self.bucket(*k)).min()?;
                self.cur = min_b;
                let ov = std::mem::take(&mut self.overflow);
                self.len -= ov.len();
                for k in ov {
                    self.push(k);
                }
            }
        }
    }

    fn memory_bytes(&self) -> usize {
        // Entries are moved between containers, so count the peak live set once plus the
        // container headers; the containers' spare capacity is bounded by the same peak.
        self.peak * std::mem::size_of::<Reverse<u128>>()
            + self.ring.capacity() * std::mem::size_of::<Vec<Reverse<u128>>>()
    }
}

const NO_PARENT: u32 = u32::MAX;

/// A* state over the padded ids of one grid: flat `g`, `parent` and open-able-bit arrays, a
/// bucketed heap ([`OpenList`]) with lazy deletion. No hashing in the loop; neighbour ids are `id + offset`.
struct AStar<'g> {
    grid: &'g OccupancyGrid,
    g: Vec<f64>,
    parent: Vec<u32>,
    /// 1 = free and not yet closed: one bit test rejects both obstacles and closed cells.
    openable: Vec<u64>,
    open: OpenList,
    expanded: usize,
    /// Neighbour (padded-id offset, (dx,dy,dz), edge cost).
    nbrs: Vec<(isize, [i64; 3], f64)>,
    octile: Octile,
}

/// The exact 26-connected grid distance for per-axis cell sizes `r`. For a cell offset with
/// absolute counts sorted `n1 ≥ n2 ≥ n3` on axes `a1, a2, a3` it is
/// `n3·|r| + (n2−n3)·|(r_a1, r_a2)| + (n1−n2)·r_a1`: the Lovász extension of the (submodular)
/// move-cost function, hence the cheapest move decomposition and a norm — so it is admissible
/// and consistent.
#[derive(Clone, Copy)]
struct Octile {
    r: [f64; 3],
    d2: [[f64; 3]; 3],
    d3: f64,
}

impl Octile {
    fn new(res: &Vector3<f64>) -> Self {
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
    fn dist(&self, n: [i64; 3]) -> f64 {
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

impl<'g> AStar<'g> {
    fn new(grid: &'g OccupancyGrid) -> Self {
        let n = grid.padded_len();
        let pd = grid.padded_dims();
        let res = grid.resolution();
        let mut nbrs = Vec::with_capacity(26);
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
                    nbrs.push((off as isize, [dx, dy, dz], cost));
                }
            }
        }
        AStar {
            grid,
            g: vec![f64::INFINITY; n],
            parent: vec![NO_PARENT; n],
            openable: grid.free_bits().to_vec(),
            open: OpenList::new(0.0, 1.0),
            expanded: 0,
            nbrs,
            octile: Octile::new(&res),
        }
    }

    fn memory_bytes(&self) -> usize {
        self.g.capacity() * 8
            + self.parent.capacity() * 4
            + self.openable.capacity() * 8
            + self.open.memory_bytes()
            + self.nbrs.capacity() * std::mem::size_of::<(isize, [i64; 3], f64)>()
    }

    #[inline]
    fn coords(&self, id: usize) -> [i64; 3] {
        let pd = self.grid.padded_dims();
        let x = id % pd[0];
        let yz = id / pd[0];
        [x as i64, (yz % pd[1]) as i64, (yz / pd[1]) as i64]
    }

    /// Search from padded id `s` to `t`; returns the cell ids `s..=t` and the cost, or `None`
    /// once the component of `s` is exhausted.
    fn run(&mut self, s: usize, t: usize) -> Option<(Vec<usize>, f64)> {
        let tc = self.coords(t);
        let oct = self.octile;
        let h = |c: [i64; 3]| oct.dist([c[0] - tc[0], c[1] - tc[1], c[2] - tc[2]]);
        self.g[s] = 0.0;
        let h0 = h(self.coords(s));
        let res = self.grid.resolution();
        self.open = OpenList::new(h0, res.min() / 4.0);
        self.open.push(pack(h0, 0.0, s));
        while let Some(key) = self.open.pop() {
            let id = unpack_id(key);
            let (w, bit) = (id >> 6, 1u64 << (id & 63));
            if self.openable[w] & bit == 0 {
                continue; // stale entry (lazy deletion)
            }
            self.openable[w] &= !bit;
            self.expanded += 1;
            // The first (non-stale) pop of a cell carries its smallest f = g + h(cell), i.e.
            // its current g.
            let g = self.g[id];
            if id == t {
                let mut path = vec![t];
                let mut c = t;
                while self.parent[c] != NO_PARENT {
                    c = self.parent[c] as usize;
                    path.push(c);
                }
                path.reverse();
                return Some((path, g));
            }
            let c = self.coords(id);
            for &(off, d, cost) in &self.nbrs {
                let n = (id as isize + off) as usize;
                if self.openable[n >> 6] & (1u64 << (n & 63)) == 0 {
                    continue;
                }
                let ng = g + cost;
                if ng < self.g[n] {
                    self.g[n] = ng;
                    self.parent[n] = id as u32;
                    let f = ng + h([c[0] + d[0], c[1] + d[1], c[2] + d[2]]);
                    self.open.push(pack(f, ng, n));
                }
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
/// Both ends are kept exactly.
fn prune(world: &World, dense: &[Vector3<f64>], r: f64) -> Vec<Vector3<f64>> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
        heap.push(pack(0.0, 0.0, idx([0, 0, 0])));
        let mut done = vec![false; size];
        while let Some(key) = heap.pop() {
            let id = unpack_id(key);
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
                            heap.push(pack(g + cost, g + cost, k));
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
