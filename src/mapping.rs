//! The autopilot's map that learns: what it knew before take-off plus what its range sensor has
//! seen since, as an exact [`World`] (for the trajectory's clearance and pruning) and the planning
//! [`OccupancyGrid`] over it (for the incremental search, [`crate::mpgaa`]), kept in step.
//!
//! Why it exists: with an unknown or out-of-date map the autopilot plans through unknown space
//! optimistically (as D* Lite navigation does) and must learn obstacles as it meets them, from
//! measurements alone — the simulator's world is never read. Each range return is placed in the
//! world from the vehicle's *believed* pose (the mocap/estimator state the controller flies on),
//! and it becomes a learned obstacle as what it measured: the point itself, then per planning
//! cell the smallest box around the returns that fell in it (never a whole cell: a cell-sized
//! box thickened every surface by up to half a cell, and two of them closed gaps the known map
//! flies through). The box is added to (or grown in) the exact world and rasterised into the
//! grid with the robot's inflation ([`OccupancyGrid::mark_block`]) exactly as a known block
//! is, so the grid stays exactly the grid a from-scratch build of the learned world would give
//! (tests check it, and that a noiseless scan of a gap leaves every cell the true map frees
//! free). The changed cells are what the incremental planner hears about.
//!
//! Rays also tell where there is *nothing*: the cells a ray crossed before its return are
//! counted as seen free (for the plots of what the autopilot knew), and a learned obstacle that
//! rays see through is forgotten — a door that opens, a person who walks away, a dynamic block
//! past its `disappear_s`. Each learned cell keeps clamped evidence in the style of OctoMap's
//! log-odds (integers, so a flight stays a pure function of its inputs): a return in the cell
//! adds [`HIT`] (up to [`MAX_EVIDENCE`]); a ray that *sees through* its box takes [`MISS`] off.
//! Seeing through is judged against the box, not the cell (the box is what was measured): the
//! box is within [`SEE_THROUGH_RANGE`] of the sensor, the ray passes through the box grown by
//! [`SEE_THROUGH_WIDTH`] of a cell (a box of one return is a point), and what it measured — its
//! return, or its whole range when it had none, cut where it leaves the bounds — lies at least
//! [`SEE_THROUGH_BEYOND`] plus a cell beyond the box; a ray that would see through more than
//! [`MAX_SEEN_THROUGH`] boxes runs along a surface and counts for none. A box whose evidence is
//! gone is forgotten at the end of the batch unless a return landed within [`FRESH_RADIUS`] of
//! it in the last [`FRESH_RETURN_S`] (a fresh return is an obstacle there now): it leaves the
//! exact world and the planning cells its inflation occupied are decided again from the blocks
//! that remain ([`OccupancyGrid::unmark_block`]), so the grid is still exactly a from-scratch
//! build of the learned world, and the freed cells are what the replanner hears about (a cost
//! decrease: [`crate::flight::replan`] replans for them only when a path through them could be
//! shorter). Blocks known before take-off — the mission's map — and the boxes put in as known
//! ([`LearnedMap::insert_block`]: a geofence) are never forgotten: the map is the operator's
//! word, and a return that disagrees with it by the sensor's noise teaches nothing
//! ([`KNOWN_FACE_TOLERANCE`]); an out-of-date known block stays a ghost.
//!
//! This also forgets real obstacles: rays that pass a box's edge at a slant (its box reaches
//! past the surface by the noise, and the ray need only pass within a cell of it) see through
//! it while no neighbour's return is near enough to keep it. On the 200 static random forests
//! (`batch --random-forests 200 --seed 0 --unknown-map`) every forest forgot some, the course
//! maps 31–927. What that changed, measured against the same flights with a map that never
//! forgets ([`LearnedMap::set_forgetting`]): no collision and no miss (200 of 200 forests
//! reached either way), the lowest forest clearance 0.285 m either way (robot radius 0.25 m),
//! the mean flown / known-map path ratio 1.062 against 1.065; such a box is learned again when
//! the vehicle comes back to it (a return adds evidence, or a box anew). What it costs: little
//! — a freed cell lowers MPGAA*'s heuristic only where it shortens the way
//! ([`crate::mpgaa`]), so repairs stay incremental. `door_opens` (popup's wall, gone at 5 s)
//! flies 9.46 m through where the wall was, against 10.72 m round its ghost.

use crate::occupancy::OccupancyGrid;
use crate::world::{Aabb, World};
use nalgebra::Vector3;
use qp_wire::state::RangeReading;
use qp_wire::VehicleState;
use std::collections::{BTreeSet, HashMap, VecDeque};

/// Returns closer than this to a block the autopilot already knows add nothing (the sensor's
/// noise around a known face), m.
const KNOWN_FACE_TOLERANCE: f64 = 0.05;

/// Rays must see through a learned box within this much of it (the box grown by this; a box
/// of one return is a point), as a fraction of the smallest planning cell side.
const SEE_THROUGH_WIDTH: f64 = 1.0;

/// A ray sees through a learned box only when what it measured (its return, or its full range
/// when it had none) is at least this far beyond the box, m, plus the largest cell side: far
/// beyond the sensor's noise (0.01 m by default) and the thickness of a box of noisy returns,
/// so a ray that grazes a surface it then hits a little farther on does not count (a ray at
/// angle θ to a surface passing within `w` of it meets it `w / sin θ` on: only rays within a
/// few degrees of the surface could, and the returns of the rest outweigh them).
const SEE_THROUGH_BEYOND: f64 = 1.5;

/// A ray that would see through more learned boxes than this sees through none: it runs along
/// a surface (within [`SEE_THROUGH_WIDTH`] of its boxes, never meeting it: rays nearly parallel
/// to a face, from a vehicle rounding its corner), where a ray that crosses the place of a
/// gone obstacle — a door's face, a person — passes a few (a face of one layer of boxes,
/// crossed at 20° or more: its boxes, each grown by a cell, overlap).
const MAX_SEEN_THROUGH: usize = 4;

/// The evidence a learned cell's obstacle is there, in the clamped log-odds style of OctoMap
/// (integers, so deterministic): a return in the cell adds [`HIT`] up to [`MAX_EVIDENCE`], a
/// ray that sees through its box takes [`MISS`] off; at zero the box is forgotten. A box made
/// by one return goes after two rays see through it; a box seen four times needs eight.
const HIT: i32 = 2;
const MISS: i32 = 2;
const MAX_EVIDENCE: i32 = 6;

/// A learned box that had a return within [`FRESH_RADIUS`] this recently is never forgotten,
/// whatever rays saw through it since (a fresh return is an obstacle there now), s: three scans
/// at the sensor's 10 scans/s.
const FRESH_RETURN_S: f64 = 0.3;
const FRESH_RADIUS: f64 = 0.5;

/// Rays see through learned boxes only this near the sensor, m: farther on, the rays of a
/// scan are too far apart (15° at 3 m: 0.8 m, 0.4 m with the next scan's turn) for a ray that
/// passes an obstacle's edge to have a neighbour that hits it within [`FRESH_RADIUS`].
const SEE_THROUGH_RANGE: f64 = 3.0;

/// What one batch of readings taught the map.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Learned {
    /// Obstacle boxes added to the exact world.
    pub boxes: Vec<Aabb>,
    /// Padded ids of planning cells that were free and are now occupied.
    pub changed: Vec<usize>,
    /// Learned obstacle boxes that rays saw through and that left the exact world.
    pub forgotten: Vec<Aabb>,
    /// Padded ids of planning cells that were occupied and are now free (every one was
    /// occupied before the batch: nothing the batch marked is freed by it).
    pub freed: Vec<usize>,
}

impl Learned {
    /// Whether the map changed at all.
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty() && self.forgotten.is_empty()
    }
}

/// A planning cell that holds a learned obstacle box.
#[derive(Debug, Clone, Copy)]
struct LearnedCell {
    /// The box's index in `world.blocks`.
    block: usize,
    /// The clamped evidence ([`HIT`], [`MISS`]).
    evidence: i32,
}

/// The autopilot's learned map. See the module doc.
#[derive(Debug, Clone)]
pub struct LearnedMap {
    world: World,
    grid: OccupancyGrid,
    /// How many of `world.blocks` were known before take-off.
    known_blocks: usize,
    /// Cells (unpadded linear index) that hold a learned obstacle box: the box and its
    /// evidence; and the same cells as a bit set (what a ray's every step asks).
    occupied: HashMap<usize, LearnedCell>,
    occupied_bits: CellBits,
    /// Per block of `world.blocks`, the cell whose learned box it is (`None`: known before
    /// take-off or put in by [`Self::insert_block`]: never forgotten).
    cell_of: Vec<Option<usize>>,
    /// The learned cells by coarse bucket ([`bucket_of`]), in the order they were learned:
    /// what a ray looks at to see through boxes.
    buckets: HashMap<[usize; 3], Vec<usize>>,
    /// Learned cells whose evidence is gone, waiting to be forgotten until no return near
    /// them is fresh.
    doubtful: BTreeSet<usize>,
    /// The returns of the last [`FRESH_RETURN_S`] (sensor time, point).
    recent: VecDeque<(f64, Vector3<f64>)>,
    /// Learned boxes forgotten so far, and whether rays take evidence off learned boxes at all.
    pub forgotten: u64,
    forgets: bool,
    /// Cells rays have crossed with nothing in them.
    seen_free: CellBits,
    pub rays: u64,
    pub returns: u64,
}

impl LearnedMap {
    /// A map that knows `known` (bounds and blocks), planned at `resolution` with `inflation`.
    pub fn new(known: World, resolution: Vector3<f64>, inflation: f64) -> Self {
        let grid = OccupancyGrid::build(&known, resolution, inflation);
        let cells = grid.cell_count();
        LearnedMap {
            known_blocks: known.blocks.len(),
            cell_of: vec![None; known.blocks.len()],
            recent: VecDeque::new(),
            buckets: HashMap::new(),
            doubtful: BTreeSet::new(),
            forgotten: 0,
            forgets: true,
            world: known,
            grid,
            occupied: HashMap::new(),
            occupied_bits: CellBits::new(cells),
            seen_free: CellBits::new(cells),
            rays: 0,
            returns: 0,
        }
    }

    /// Forget learned obstacles that rays see through (`true`, the default), or never (every
    /// ghost stays, as before forgetting: for comparisons).
    pub fn set_forgetting(&mut self, on: bool) {
        self.forgets = on;
    }

    /// The exact world as the autopilot knows it now (its known blocks, then learned boxes).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The planning grid over [`Self::world`].
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The obstacle boxes learned in flight (and the boxes put in by [`Self::insert_block`]);
    /// a forgotten box leaves the list (the last one takes its place).
    pub fn learned_boxes(&self) -> &[Aabb] {
        &self.world.blocks[self.known_blocks..]
    }

    /// The planning cells that hold a learned obstacle, as their boxes, in no particular
    /// order (for the plots: one box per cell, on the grid's lattice).
    pub fn learned_cells(&self) -> Vec<Aabb> {
        let d = self.grid.dims();
        let mut v: Vec<usize> = self.occupied.keys().copied().collect();
        v.sort_unstable();
        v.into_iter()
            .map(|i| {
                self.grid
                    .cell_box([i % d[0], (i / d[0]) % d[1], i / (d[0] * d[1])])
            })
            .collect()
    }

    /// Centres of the cells rays crossed and found empty.
    pub fn seen_free_cells(&self) -> Vec<Vector3<f64>> {
        let d = self.grid.dims();
        self.seen_free
            .ones()
            .map(|i| {
                self.grid
                    .center([i % d[0], (i / d[0]) % d[1], i / (d[0] * d[1])])
            })
            .collect()
    }

    /// Put `block` into the map as if it had been known (a geofence's box): added to the exact
    /// world and marked on the grid; returns the padded ids of the cells it newly occupies.
    pub fn insert_block(&mut self, block: &Aabb) -> Vec<usize> {
        self.world.blocks.push(*block);
        self.cell_of.push(None);
        self.grid.mark_block(block)
    }

    /// Place `readings` in the world from the believed `state` and learn from them: each ray
    /// counts the cells it crossed as seen free and takes evidence off the learned boxes it
    /// saw through; each return adds (or grows) the box of its cell, or adds evidence to it.
    /// After the batch, every learned box whose evidence is gone and that had no return for
    /// [`FRESH_RETURN_S`] is forgotten: removed from the exact world, and the planning cells
    /// its inflation occupied decided again from what remains
    /// ([`OccupancyGrid::unmark_block`]), so the grid stays a rebuild of the learned world.
    /// Blocks known before take-off (and [`Self::insert_block`]'s) are never forgotten.
    pub fn integrate(&mut self, state: &VehicleState, readings: &[RangeReading]) -> Learned {
        let mut out = Learned::default();
        let mut doubted = Vec::new();
        let mut now = f64::NEG_INFINITY;
        for r in readings {
            let dir = state.attitude * r.body_direction();
            if !dir.iter().all(|c| c.is_finite()) || !state.position.iter().all(|c| c.is_finite()) {
                continue;
            }
            self.rays += 1;
            let t = r.time.0;
            now = now.max(t);
            let distance = r
                .distance
                .filter(|d| d.is_finite() && *d >= r.min_range && *d <= r.max_range);
            let reach = match (r.distance, distance) {
                // No return: nothing up to the range. A return: nothing up to it.
                (None, _) => r.max_range,
                (Some(_), Some(d)) => d,
                (Some(d), None) => {
                    // Garbage (NaN, out of range): seen free for the plots as before, but it
                    // takes no evidence off anything.
                    self.mark_free_along(&state.position, &dir, d.min(r.max_range));
                    continue;
                }
            };
            self.mark_free_along(&state.position, &dir, reach);
            if self.forgets {
                self.see_through(&state.position, &dir, reach, &mut doubted);
            }
            let Some(d) = distance else { continue };
            self.returns += 1;
            let hit = state.position + dir * d;
            self.recent.push_back((t, hit));
            if let Some(b) = self.learn_point(&hit) {
                out.changed.extend(self.grid.mark_block(&b));
                out.boxes.push(b);
            }
        }
        // Boxes whose evidence is gone wait (in order) until no return near them is fresh.
        self.doubtful.extend(doubted);
        while self
            .recent
            .front()
            .is_some_and(|(t, _)| now - t >= FRESH_RETURN_S)
        {
            self.recent.pop_front();
        }
        let doubtful: Vec<usize> = self.doubtful.iter().copied().collect();
        for lin in doubtful {
            let c = self.occupied.get(&lin).filter(|c| c.evidence <= 0);
            let Some(c) = c else {
                // A return gave it evidence again.
                self.doubtful.remove(&lin);
                continue;
            };
            if !self.fresh_near(&self.world.blocks[c.block], now) {
                self.doubtful.remove(&lin);
                let (gone, freed) = self.forget(lin);
                out.forgotten.push(gone);
                out.freed.extend(freed);
            }
        }
        out
    }

    /// Whether a return landed within [`FRESH_RADIUS`] of `b` in the last [`FRESH_RETURN_S`]
    /// before `now`. Nearby returns count, not only the box's own: the box of a cell at an
    /// obstacle's edge or corner reaches up to half a cell past it (the sensor's noise, and
    /// the width a ray must pass within), so rays that pass the edge see through it while
    /// their neighbours, a ray spacing away, hit the obstacle — what is there now.
    fn fresh_near(&self, b: &Aabb, now: f64) -> bool {
        self.recent
            .iter()
            .any(|(t, p)| now - t < FRESH_RETURN_S && b.distance(p) < FRESH_RADIUS)
    }

    /// Remove the learned box of cell `lin` from the world and the grid: the box, and the
    /// planning cells that are free now.
    fn forget(&mut self, lin: usize) -> (Aabb, Vec<usize>) {
        let c = self.occupied.remove(&lin).expect("a learned cell");
        self.occupied_bits.set(lin, false);
        let d = self.grid.dims();
        for key in buckets_near([lin % d[0], (lin / d[0]) % d[1], lin / (d[0] * d[1])]) {
            if let Some(v) = self.buckets.get_mut(&key) {
                v.retain(|&x| x != lin);
                if v.is_empty() {
                    self.buckets.remove(&key);
                }
            }
        }
        let gone = self.world.blocks.swap_remove(c.block);
        self.cell_of.swap_remove(c.block);
        if let Some(Some(moved)) = self.cell_of.get(c.block) {
            self.occupied.get_mut(moved).expect("its cell").block = c.block;
        }
        self.forgotten += 1;
        let freed = self.grid.unmark_block(&gone, &self.world.blocks);
        (gone, freed)
    }

    /// The obstacle box a return at `p` adds or grows, if it is news: inside the bounds, not on
    /// (within the noise of) a block the map already has, not inside the box already learned
    /// in its cell.
    ///
    /// A cell's learned obstacle is the bounding box of the returns measured in it — what was
    /// measured, nothing more: a point on a surface, then the smallest box around the points
    /// of that cell. The planning grid inflates it by the robot's inflation exactly as it
    /// inflates a known block, so a learned surface closes no gap the known map flies through
    /// (the points lie on the true surface, up to the sensor's noise; the box of points on one
    /// face or edge of a block lies inside that block). A box only grows while it is kept, so
    /// the cells it occupied stay occupied and the grid stays a rebuild of the learned world.
    /// Every return in a learned cell adds to the cell's evidence.
    fn learn_point(&mut self, p: &Vector3<f64>) -> Option<Aabb> {
        if !self.world.bounds.contains(p) {
            return None;
        }
        let idx = self.grid.index_of(p)?;
        let lin = self.lin(idx);
        if let Some(c) = self.occupied.get_mut(&lin) {
            c.evidence = (c.evidence + HIT).min(MAX_EVIDENCE);
            let b = &mut self.world.blocks[c.block];
            if b.contains(p) {
                return None;
            }
            b.min = b.min.inf(p);
            b.max = b.max.sup(p);
            return Some(*b);
        }
        let near_known = self.world.blocks[..self.known_blocks]
            .iter()
            .any(|b| b.distance(p) <= KNOWN_FACE_TOLERANCE);
        if near_known {
            return None;
        }
        self.occupied.insert(
            lin,
            LearnedCell {
                block: self.world.blocks.len(),
                evidence: HIT,
            },
        );
        self.occupied_bits.set(lin, true);
        self.seen_free.set(lin, false);
        for key in buckets_near(idx) {
            self.buckets.entry(key).or_default().push(lin);
        }
        let b = Aabb { min: *p, max: *p };
        self.world.blocks.push(b);
        self.cell_of.push(Some(lin));
        Some(b)
    }

    /// Count the cells from `o` along `dir` up to `reach` (exclusive of the last cell) as seen
    /// free, sampling at half a cell (a cell the sample before was in is not asked again).
    fn mark_free_along(&mut self, o: &Vector3<f64>, dir: &Vector3<f64>, reach: f64) {
        let step = 0.5 * self.grid.resolution().min();
        let n = ((reach - step) / step).floor().max(0.0) as usize;
        let mut last = usize::MAX;
        for k in 0..n {
            let p = o + dir * (k as f64 * step);
            let Some(idx) = self.grid.index_of(&p) else {
                continue;
            };
            let lin = self.lin(idx);
            if lin != last && !self.occupied_bits.get(lin) {
                self.seen_free.set(lin, true);
            }
            last = lin;
        }
    }

    /// The ray from `o` along `dir` measured `reach` (its return, or its range when it had
    /// none; cut where it leaves the bounds): every learned box it saw through loses [`MISS`]
    /// evidence (one whose evidence is gone goes into `doubted`). Seeing through means: the box is within [`SEE_THROUGH_RANGE`] of the sensor,
    /// the ray passes through the box grown by [`SEE_THROUGH_WIDTH`] of a cell, and it ends at
    /// least [`SEE_THROUGH_BEYOND`] (plus a cell) beyond the box. The boxes looked at are those
    /// of the coarse buckets ([`BUCKET`] cells a side, [`buckets_near`]) the ray passes. A ray
    /// that would see through more than [`MAX_SEEN_THROUGH`] boxes sees through none.
    fn see_through(
        &mut self,
        o: &Vector3<f64>,
        dir: &Vector3<f64>,
        reach: f64,
        doubted: &mut Vec<usize>,
    ) {
        let res = self.grid.resolution();
        let width = SEE_THROUGH_WIDTH * res.min();
        let beyond = SEE_THROUGH_BEYOND + res.max();
        // What the ray says beyond the bounds says nothing of the map (a ray with no return
        // that leaves through the floor): it sees only up to where it leaves them.
        let reach = reach.min(exit_distance(o, dir, &self.world.bounds));
        let until = (reach - beyond).min(SEE_THROUGH_RANGE + res.max() * BUCKET as f64);
        if until.is_nan() || until <= 0.0 || self.buckets.is_empty() {
            return;
        }
        let end = o + dir * reach;
        let step = 0.5 * res.min() * BUCKET as f64;
        let n = (until / step).ceil() as usize;
        let mut last = None;
        // The learned cells of the buckets the ray passes (a cell is in up to eight: each once).
        let mut near: Vec<usize> = Vec::new();
        for k in 0..=n {
            let p = o + dir * (k as f64 * step).min(until);
            let Some(idx) = self.grid.index_of(&p) else {
                continue;
            };
            let key = bucket_of(idx);
            if last == Some(key) {
                continue;
            }
            last = Some(key);
            if let Some(cells) = self.buckets.get(&key) {
                near.extend_from_slice(cells);
            }
        }
        near.sort_unstable();
        near.dedup();
        let through: Vec<usize> = near
            .into_iter()
            .filter(|lin| {
                let b = &self.world.blocks[self.occupied[lin].block];
                b.distance(o) <= SEE_THROUGH_RANGE
                    && b.distance(&end) >= beyond
                    && ray_crosses(o, dir, reach, &b.inflated(width))
            })
            .collect();
        // A ray that runs along a surface passes within the width of many of its boxes and
        // need never meet it; one that crosses where an obstacle was passes a few.
        if through.len() > MAX_SEEN_THROUGH {
            return;
        }
        for lin in through {
            let c = self.occupied.get_mut(&lin).expect("a learned cell");
            c.evidence = (c.evidence - MISS).max(0);
            if c.evidence == 0 {
                doubted.push(lin);
            }
        }
    }

    fn lin(&self, idx: [usize; 3]) -> usize {
        let d = self.grid.dims();
        idx[0] + d[0] * (idx[1] + d[1] * idx[2])
    }
}

/// One bit per grid cell (unpadded linear index).
#[derive(Debug, Clone)]
struct CellBits(Vec<u64>);

impl CellBits {
    fn new(cells: usize) -> Self {
        CellBits(vec![0; cells.div_ceil(64)])
    }

    fn get(&self, i: usize) -> bool {
        self.0[i / 64] >> (i % 64) & 1 == 1
    }

    fn set(&mut self, i: usize, on: bool) {
        let (w, b) = (i / 64, 1u64 << (i % 64));
        if on {
            self.0[w] |= b;
        } else {
            self.0[w] &= !b;
        }
    }

    /// The cells whose bit is set, in increasing order.
    fn ones(&self) -> impl Iterator<Item = usize> + '_ {
        self.0.iter().enumerate().flat_map(|(w, &x)| {
            let mut x = x;
            std::iter::from_fn(move || {
                (x != 0).then(|| {
                    let b = x.trailing_zeros() as usize;
                    x &= x - 1;
                    w * 64 + b
                })
            })
        })
    }
}

/// Planning cells per side of the coarse buckets rays look up learned boxes in.
const BUCKET: usize = 4;

/// The coarse bucket of cell `idx`.
fn bucket_of(idx: [usize; 3]) -> [usize; 3] {
    [idx[0] / BUCKET, idx[1] / BUCKET, idx[2] / BUCKET]
}

/// The buckets the cell `idx` grown by a cell each way touches (one to eight, in order): a
/// learned box is listed in each, so a ray that passes within [`SEE_THROUGH_WIDTH`] of it
/// looks at it whichever bucket it crosses there.
fn buckets_near(idx: [usize; 3]) -> Vec<[usize; 3]> {
    let span = |i: usize| {
        let (a, b) = (i.saturating_sub(1) / BUCKET, (i + 1) / BUCKET);
        if a == b {
            vec![a]
        } else {
            vec![a, b]
        }
    };
    let mut v = Vec::new();
    for z in span(idx[2]) {
        for y in span(idx[1]) {
            for x in span(idx[0]) {
                v.push([x, y, z]);
            }
        }
    }
    v
}

/// How far from `o` (inside `b`) along the unit `dir` the ray leaves the box `b`.
fn exit_distance(o: &Vector3<f64>, dir: &Vector3<f64>, b: &Aabb) -> f64 {
    (0..3)
        .filter(|&a| dir[a].abs() >= 1e-12)
        .map(|a| {
            let face = if dir[a] > 0.0 { b.max[a] } else { b.min[a] };
            ((face - o[a]) / dir[a]).max(0.0)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Whether the segment from `o` along the unit `dir` to `reach` meets the closed box `b`
/// (slab method).
fn ray_crosses(o: &Vector3<f64>, dir: &Vector3<f64>, reach: f64, b: &Aabb) -> bool {
    let (mut lo, mut hi) = (0.0f64, reach);
    for a in 0..3 {
        if dir[a].abs() < 1e-12 {
            if o[a] < b.min[a] || o[a] > b.max[a] {
                return false;
            }
            continue;
        }
        let (t1, t2) = ((b.min[a] - o[a]) / dir[a], (b.max[a] - o[a]) / dir[a]);
        lo = lo.max(t1.min(t2));
        hi = hi.min(t1.max(t2));
        if lo > hi {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use qp_sitl::sensor::{RangeSensor, RangeSensorParams, TrueObstacle};

    /// A map knowing `blocks` at 0.1 m with 0.35 m inflation, and the default sensor (seed 3).
    fn map_and_sensor(bounds: Aabb, blocks: Vec<Aabb>) -> (LearnedMap, RangeSensor) {
        let map = LearnedMap::new(World { bounds, blocks }, Vector3::repeat(0.1), 0.35);
        let sensor = RangeSensor::new(
            RangeSensorParams {
                enabled: true,
                ..RangeSensorParams::default()
            },
            3,
        );
        (map, sensor)
    }

    /// Scans of a true wall from a few poses: the learned map marks boxes only where the wall
    /// is, its grid equals a fresh build of its world, and every changed cell was free before.
    #[test]
    fn a_wall_seen_by_the_sensor_is_learned_where_it_is_and_the_grid_stays_exact() {
        let bounds = Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]);
        let wall = Aabb::from_extents([5.0, 5.2, 2.0, 8.0, 0.0, 3.0]);
        let truth = [TrueObstacle::fixed(wall.extents())];
        let (mut map, mut sensor) = map_and_sensor(bounds, Vec::new());
        let free_before = map.grid().free_count();
        let mut changed = 0;
        for (k, y) in [3.0, 5.0, 7.0].iter().enumerate() {
            let state = VehicleState::at_rest(Vector3::new(2.5, *y, 1.5));
            let readings = sensor.sample(
                (k as u64 + 1) * 200,
                (k as f64 + 1.0) * 0.2,
                &state.position,
                &UnitQuaternion::identity(),
                &truth,
            );
            let before: Vec<bool> = (0..map.grid().padded_len())
                .map(|id| map.grid().is_free_padded(id))
                .collect();
            let l = map.integrate(&state, &readings);
            assert!(l.changed.iter().all(|&id| before[id]));
            changed += l.changed.len();
        }
        assert!(!map.learned_boxes().is_empty());
        for b in map.learned_boxes() {
            // Every learned box touches the wall (within a cell of noise).
            let gap = (0..3)
                .map(|a| {
                    (wall.min[a] - b.max[a])
                        .max(b.min[a] - wall.max[a])
                        .max(0.0)
                })
                .fold(0.0f64, |m, g| m.max(g));
            assert!(gap <= 0.1 + 1e-9, "{b:?}");
        }
        let rebuilt = OccupancyGrid::build(map.world(), Vector3::repeat(0.1), 0.35);
        assert_eq!(rebuilt.free_bits(), map.grid().free_bits());
        assert_eq!(free_before - map.grid().free_count(), changed);
        assert!(!map.seen_free_cells().is_empty());
        // Nothing the sensor saw free is inside the wall.
        assert!(map.seen_free_cells().iter().all(|c| wall.distance(c) > 0.0));
    }

    /// Two trunks with a gap the known map just flies through (0.62 m: one free cell row
    /// between the 0.25 m inflations at 0.1 m, with 1 cm to spare), scanned from both sides and from inside the
    /// gap by a noiseless sensor: what the returns teach occupies no cell that a grid of the
    /// true trunks leaves free, so the gap stays open — and the learned grid is still exactly a
    /// rebuild of the learned world. (A return learned as a cell-sized box thickened each face
    /// by half a cell and closed it.)
    #[test]
    fn learned_returns_close_no_gap_the_known_map_flies_through() {
        let bounds = Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]);
        let trunks = [
            Aabb::from_extents([4.0, 4.5, 2.0, 4.64, 0.0, 3.0]),
            Aabb::from_extents([4.0, 4.5, 5.26, 8.0, 0.0, 3.0]),
        ];
        let truth: Vec<TrueObstacle> = trunks
            .iter()
            .map(|t| TrueObstacle::fixed(t.extents()))
            .collect();
        let res = Vector3::repeat(0.1);
        let known = OccupancyGrid::build(
            &World {
                bounds,
                blocks: trunks.to_vec(),
            },
            res,
            0.25,
        );
        let gap = known.plin(known.index_of(&Vector3::new(4.25, 4.95, 1.5)).unwrap());
        assert!(known.is_free_padded(gap), "the known map flies the gap");
        let empty = World {
            bounds,
            blocks: Vec::new(),
        };
        let mut map = LearnedMap::new(empty, res, 0.25);
        let mut sensor = RangeSensor::new(
            RangeSensorParams {
                enabled: true,
                noise_sd_m: 0.0,
                ..RangeSensorParams::default()
            },
            5,
        );
        let mut n = 0;
        for x in [2.0, 3.0, 3.6, 4.25, 4.9, 5.5, 7.0] {
            for yaw in [0.0f64, 1.0, 2.0, 3.0, 4.0, 5.0] {
                n += 1;
                let state = VehicleState::at_rest(Vector3::new(x, 4.95, 1.5));
                let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
                let readings = sensor.sample(n * 200, n as f64 * 0.2, &state.position, &q, &truth);
                let mut s = state;
                s.attitude = q;
                map.integrate(&s, &readings);
            }
        }
        assert!(
            map.learned_boxes().len() > 50,
            "{}",
            map.learned_boxes().len()
        );
        let learned = map.grid();
        for id in 0..known.padded_len() {
            assert!(
                !known.is_free_padded(id) || learned.is_free_padded(id),
                "cell {:?} is free on the true map but not on the learned one",
                known.unplin(id)
            );
        }
        let rebuilt = OccupancyGrid::build(map.world(), res, 0.25);
        assert_eq!(rebuilt.free_bits(), learned.free_bits());
    }

    /// One scan (`sample` at 10 ms steps until a whole scan is out) from `state` at flight
    /// time `t` s against `truth`, integrated; what it taught.
    fn scan(
        map: &mut LearnedMap,
        sensor: &mut RangeSensor,
        state: &VehicleState,
        t: f64,
        truth: &[TrueObstacle],
    ) -> Learned {
        let ms = (t * 1000.0).round() as u64;
        let r = sensor.sample(ms, t, &state.position, &state.attitude, truth);
        map.integrate(state, &r)
    }

    /// Whether the learned grid is exactly a from-scratch build of the learned world.
    fn assert_exact(map: &LearnedMap) {
        let g = map.grid();
        let rebuilt = OccupancyGrid::build(map.world(), g.resolution(), g.inflation());
        assert_eq!(rebuilt.free_bits(), g.free_bits());
        assert_eq!(rebuilt.free_count(), g.free_count());
    }

    /// A door-like block in front of a far wall, seen from a vehicle drifting about, then
    /// gone (a dynamic block's `disappear_s`, 2 s): while it is there it is learned and kept;
    /// once rays see through where it was (returns on the far wall, 2.5 m behind) its boxes lose
    /// their evidence and are forgotten — most of them within 6 s — and the freed cells are the
    /// ones a rebuild frees: the grid stays a from-scratch build of the learned world after
    /// every scan. The far wall's boxes stay.
    #[test]
    fn a_learned_block_that_rays_see_through_is_forgotten_and_the_grid_stays_exact() {
        let bounds = Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]);
        let door = Aabb::from_extents([5.0, 5.2, 3.5, 6.5, 0.5, 2.5]);
        let far = Aabb::from_extents([7.5, 7.7, 0.0, 10.0, 0.0, 3.0]);
        let truth = [
            TrueObstacle {
                extents: door.extents(),
                appear_s: None,
                disappear_s: Some(2.0),
            },
            TrueObstacle::fixed(far.extents()),
        ];
        let (mut map, mut sensor) = map_and_sensor(bounds, Vec::new());
        let near_door = |b: &Aabb| door.inflated(0.05).intersects(b);
        let (mut freed, mut forgotten) = (0usize, 0usize);
        let mut learned_door = 0;
        for k in 1..=160 {
            let t = k as f64 * 0.05;
            let (x, y) = (3.6 + 0.4 * (t * 0.9).sin(), 5.0 + 0.5 * (t * 1.3).sin());
            let state = VehicleState::at_rest(Vector3::new(x, y, 1.5));
            let free_before: Vec<bool> = (0..map.grid().padded_len())
                .map(|id| map.grid().is_free_padded(id))
                .collect();
            let l = scan(&mut map, &mut sensor, &state, t, &truth);
            assert_exact(&map);
            // Freed: occupied before, free now; marked: the other way.
            assert!(l.freed.iter().all(|&id| !free_before[id]));
            assert!(l.freed.iter().all(|&id| map.grid().is_free_padded(id)));
            assert!(l.changed.iter().all(|&id| free_before[id]));
            freed += l.freed.len();
            forgotten += l.forgotten.len();
            if t < 2.0 {
                // While the door is there nothing of it is forgotten.
                assert!(
                    l.forgotten.iter().all(|b| !near_door(b)),
                    "t = {t}: {:?}",
                    l.forgotten
                );
                learned_door = map.learned_boxes().iter().filter(|b| near_door(b)).count();
            }
        }
        assert!(learned_door > 20, "{learned_door} boxes on the door");
        let left: Vec<&Aabb> = map
            .learned_boxes()
            .iter()
            .filter(|b| near_door(b))
            .collect();
        eprintln!(
            "{learned_door} boxes on the door, {} left, {forgotten} forgotten",
            left.len()
        );
        // Most of it (measured 183 of 298): rays that cross the door's place at a slant pass
        // within a cell of more than MAX_SEEN_THROUGH of its boxes and count for none, so
        // from this vehicle's few poses some stay.
        assert!(left.len() * 2 <= learned_door, "{} ghost boxes", left.len());
        assert!(forgotten * 2 >= learned_door, "{forgotten} forgotten");
        assert_eq!(map.forgotten, forgotten as u64);
        assert!(freed > 1000, "{freed} cells freed");
        // The far wall is still known, and the door's cells are free again.
        assert!(map
            .learned_boxes()
            .iter()
            .any(|b| far.inflated(0.05).intersects(b)));
        let g = map.grid();
        assert!(g.is_free(g.index_of(&Vector3::new(5.1, 5.0, 1.5)).unwrap()));
    }

    /// A known wall scanned with a noisy sensor (5 cm, five times the default) from close in
    /// and at grazing angles, a second of scans, from a vehicle flying along it: the known
    /// block is never forgotten and its cells never freed (returns off its face teach
    /// nothing, or boxes that come and go in front of it), and a learned wall beside it,
    /// flown along as closely, keeps every box that had a return in the last scans.
    #[test]
    fn noisy_returns_near_a_known_face_never_free_a_known_block() {
        let bounds = Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]);
        let known = Aabb::from_extents([5.0, 5.2, 0.0, 5.0, 0.0, 3.0]);
        let unknown = Aabb::from_extents([5.0, 5.2, 5.0, 10.0, 0.0, 3.0]);
        let truth = [
            TrueObstacle::fixed(known.extents()),
            TrueObstacle::fixed(unknown.extents()),
        ];
        let res = Vector3::repeat(0.1);
        let mut map = LearnedMap::new(
            World {
                bounds,
                blocks: vec![known],
            },
            res,
            0.35,
        );
        let base = OccupancyGrid::build(map.world(), res, 0.35);
        let mut sensor = RangeSensor::new(
            RangeSensorParams {
                enabled: true,
                noise_sd_m: 0.05,
                ..RangeSensorParams::default()
            },
            9,
        );
        let mut last_return: HashMap<usize, f64> = HashMap::new();
        let mut forgotten_unknown = 0;
        for k in 1..=200 {
            let t = k as f64 * 0.02;
            // Along both walls, 0.5 m off their face.
            let y = 1.0 + 8.0 * (t / 4.0);
            let state = VehicleState::at_rest(Vector3::new(4.5, y, 1.5));
            let ms = (t * 1000.0).round() as u64;
            let readings = sensor.sample(ms, t, &state.position, &state.attitude, &truth);
            for r in &readings {
                if let Some(d) = r.distance {
                    let p = state.position + state.attitude * r.body_direction() * d;
                    if let Some(idx) = map.grid().index_of(&p) {
                        last_return.insert(map.lin(idx), t);
                    }
                }
            }
            let l = map.integrate(&state, &readings);
            assert_eq!(map.world().blocks[0], known);
            for id in 0..base.padded_len() {
                assert!(
                    base.is_free_padded(id) || !map.grid().is_free_padded(id),
                    "t = {t}: a cell of the known wall was freed"
                );
            }
            // Nothing forgotten had a fresh return.
            for b in &l.forgotten {
                let lin = map.lin(map.grid().index_of(&b.min).unwrap());
                let at = last_return[&lin];
                assert!(
                    t - at >= FRESH_RETURN_S,
                    "t = {t}: {b:?} had a return at {at}"
                );
                forgotten_unknown += usize::from(unknown.distance(&b.min) < 0.2);
            }
        }
        assert_exact(&map);
        eprintln!(
            "{} learned, {} forgotten ({forgotten_unknown} on the real wall)",
            map.learned_boxes().len(),
            map.forgotten
        );
    }

    #[test]
    fn returns_on_known_blocks_and_garbage_teach_nothing() {
        let bounds = Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]);
        let wall = Aabb::from_extents([5.0, 5.2, 0.0, 10.0, 0.0, 3.0]);
        let (mut map, mut sensor) = map_and_sensor(bounds, vec![wall]);
        let state = VehicleState::at_rest(Vector3::new(3.0, 5.0, 1.5));
        let mut readings = sensor.sample(
            200,
            0.2,
            &state.position,
            &UnitQuaternion::identity(),
            &[TrueObstacle::fixed(wall.extents())],
        );
        // Hostile values the codec would not pass, in case another source does.
        let mut nan = readings[0];
        nan.distance = Some(f64::NAN);
        let mut huge = readings[0];
        huge.distance = Some(1e9);
        readings.extend([nan, huge]);
        let l = map.integrate(&state, &readings);
        assert!(l.boxes.is_empty() && l.changed.is_empty(), "{:?}", l.boxes);
        assert!(map.returns > 0);
    }
}
