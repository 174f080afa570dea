//! The autopilot's map that learns: what it knew before take-off plus what its range sensor has
//! seen since, as an exact [`World`] (for the trajectory's clearance and pruning) and the planning
//! [`OccupancyGrid`] over it (for D* Lite), kept in step.
//!
//! Why it exists: with an unknown or out-of-date map the autopilot plans through unknown space
//! optimistically (as D* Lite navigation does) and must learn obstacles as it meets them, from
//! measurements alone — the simulator's world is never read. Each range return is placed in the
//! world from the vehicle's *believed* pose (the mocap/estimator state the controller flies on),
//! and a cell-sized box centred on it becomes a learned obstacle: added to the exact world,
//! and rasterised into the grid with the robot's inflation ([`OccupancyGrid::mark_block`]), so
//! the grid stays exactly the grid a from-scratch build of the learned world would give (a
//! test checks it). The changed cells are what the incremental planner hears about.
//!
//! Rays also tell where there is *nothing*: the cells a ray crossed before its return are
//! counted as seen free (for the plots of what the autopilot knew), and a learned obstacle the
//! rays keep passing through is forgotten — a block that disappears (a door opens, a person
//! leaves) must not stay a ghost the planner detours around for the rest of the flight. The
//! evidence is kept as in occupancy mapping (OctoMap's clamped log-odds, here in whole numbers):
//! learned returns are grouped into evidence voxels of [`EVIDENCE_M`] (the sensor's rays are
//! sparse — 15° apart — so a single 0.1 m cell is seldom crossed twice, while a voxel is); a
//! return in a voxel adds [`HIT`] to its score (clamped at [`SCORE_MAX`]), a ray that crosses it
//! and goes on adds a miss (−1), and a voxel whose score reaches 0 is forgotten: its boxes leave
//! the exact world and its cells are freed in the grid ([`OccupancyGrid::unmark_blocks`], so the
//! grid is still exactly a fresh build of the world), and the freed cells are reported like the
//! blocked ones. A miss counts only well short of the ray's own return ([`MISS_MARGIN_M`]) and
//! at most once per ray and voxel, so the sensor's noise about a real surface and a ray grazing
//! the surface it ends on do not erode it; hits outweigh misses three to one, so a real surface
//! seen again keeps its voxels, and a voxel seen once goes after three rays through it, never
//! after one. What the map knew before take-off is never forgotten: only learned boxes are in
//! voxels.

use crate::occupancy::OccupancyGrid;
use crate::world::{Aabb, World};
use nalgebra::Vector3;
use qp_wire::state::RangeReading;
use qp_wire::VehicleState;
use std::collections::{HashMap, HashSet};

/// Returns closer than this to a block the autopilot already knows add nothing (the sensor's
/// noise around a known face), m.
const KNOWN_FACE_TOLERANCE: f64 = 0.05;

/// Edge of the evidence voxels learned returns are grouped into (at least one planning cell), m.
pub const EVIDENCE_M: f64 = 0.3;

/// What a return adds to its voxel's score (a ray through it takes 1 off).
pub const HIT: i32 = 3;

/// The score a voxel's hits are clamped at: the misses that forget the best-seen voxel.
pub const SCORE_MAX: i32 = 9;

/// A ray's crossing of a voxel within this of the ray's own return is not a miss (the noise
/// about the surface the ray ends on, and rays grazing it), m.
pub const MISS_MARGIN_M: f64 = 0.5;

/// What one batch of readings taught the map.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Learned {
    /// Obstacle boxes added to the exact world.
    pub boxes: Vec<Aabb>,
    /// Padded ids of planning cells that were free and are now occupied.
    pub changed: Vec<usize>,
    /// Learned boxes forgotten (the rays passed through them), removed from the exact world.
    pub forgotten: Vec<Aabb>,
    /// Padded ids of planning cells that were occupied and are now free.
    pub freed: Vec<usize>,
}

/// The evidence for the learned boxes of one voxel. See the module doc.
#[derive(Debug, Clone, Default)]
struct Voxel {
    score: i32,
    /// The cells (unpadded linear index) whose learned box is in this voxel.
    cells: Vec<usize>,
}

/// The autopilot's learned map. See the module doc.
#[derive(Debug, Clone)]
pub struct LearnedMap {
    world: World,
    grid: OccupancyGrid,
    /// How many of `world.blocks` were known before take-off.
    known_blocks: usize,
    /// Cells (unpadded linear index) that hold a learned obstacle box, and the box.
    occupied: HashMap<usize, Aabb>,
    /// Evidence voxels holding learned boxes, by integer coordinates.
    voxels: HashMap<[i64; 3], Voxel>,
    /// Edge of the voxels, m.
    evidence_m: f64,
    /// Cells rays have crossed with nothing in them.
    seen_free: HashSet<usize>,
    pub rays: u64,
    pub returns: u64,
}

impl LearnedMap {
    /// A map that knows `known` (bounds and blocks), planned at `resolution` with `inflation`.
    pub fn new(known: World, resolution: Vector3<f64>, inflation: f64) -> Self {
        let grid = OccupancyGrid::build(&known, resolution, inflation);
        LearnedMap {
            known_blocks: known.blocks.len(),
            world: known,
            evidence_m: EVIDENCE_M.max(grid.resolution().max()),
            grid,
            occupied: HashMap::new(),
            voxels: HashMap::new(),
            seen_free: HashSet::new(),
            rays: 0,
            returns: 0,
        }
    }

    /// The exact world as the autopilot knows it now (its known blocks, then learned boxes).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The planning grid over [`Self::world`].
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The obstacle boxes learned in flight.
    pub fn learned_boxes(&self) -> &[Aabb] {
        &self.world.blocks[self.known_blocks..]
    }

    /// Centres of the cells rays crossed and found empty.
    pub fn seen_free_cells(&self) -> Vec<Vector3<f64>> {
        let d = self.grid.dims();
        let mut v: Vec<usize> = self.seen_free.iter().copied().collect();
        v.sort_unstable();
        v.into_iter()
            .map(|i| {
                self.grid
                    .center([i % d[0], (i / d[0]) % d[1], i / (d[0] * d[1])])
            })
            .collect()
    }

    /// Place `readings` in the world from the believed `state` and learn from them.
    pub fn integrate(&mut self, state: &VehicleState, readings: &[RangeReading]) -> Learned {
        let mut out = Learned::default();
        let mut forget = Vec::new();
        for r in readings {
            let dir = state.attitude * r.body_direction();
            if !dir.iter().all(|c| c.is_finite()) || !state.position.iter().all(|c| c.is_finite()) {
                continue;
            }
            self.rays += 1;
            let returned = r
                .distance
                .filter(|d| d.is_finite() && *d >= r.min_range && *d <= r.max_range);
            let reach = r.distance.unwrap_or(r.max_range).min(r.max_range);
            // Misses only where the ray certainly went on: short of a return by the margin.
            let miss_reach = match returned {
                Some(d) => d - MISS_MARGIN_M,
                None if r.distance.is_none() => r.max_range,
                None => 0.0, // garbage: no evidence of emptiness
            };
            self.mark_free_along(&state.position, &dir, reach, miss_reach, &mut forget);
            let Some(d) = returned else { continue };
            self.returns += 1;
            let hit = state.position + dir * d;
            if !self.world.bounds.contains(&hit) {
                continue;
            }
            let key = self.voxel_of(&hit);
            if let Some(v) = self.voxels.get_mut(&key) {
                v.score = (v.score + HIT).min(SCORE_MAX);
            }
            if let Some(b) = self.learn_point(&hit) {
                let lin = self.lin(self.grid.index_of(&hit).expect("learned in the grid"));
                let v = self.voxels.entry(key).or_insert(Voxel {
                    score: HIT,
                    cells: Vec::new(),
                });
                v.cells.push(lin);
                out.changed.extend(self.grid.mark_block(&b));
                out.boxes.push(b);
            }
        }
        self.forget(&forget, &mut out);
        out
    }

    /// Forget the voxels of `keys` whose score is still down to 0 after the batch (a later hit
    /// in the batch keeps one): their boxes leave the world, their cells are freed.
    fn forget(&mut self, keys: &[[i64; 3]], out: &mut Learned) {
        let mut removed = Vec::new();
        for key in keys {
            if self.voxels.get(key).is_some_and(|v| v.score <= 0) {
                let v = self.voxels.remove(key).expect("checked");
                removed.extend(v.cells.iter().filter_map(|c| self.occupied.remove(c)));
            }
        }
        if removed.is_empty() {
            return;
        }
        let known = self.known_blocks;
        let mut k = 0;
        self.world.blocks.retain(|b| {
            k += 1;
            k <= known || !removed.contains(b)
        });
        out.freed
            .extend(self.grid.unmark_blocks(&removed, &self.world));
        out.forgotten.extend(removed);
    }

    /// The evidence voxel a point is in.
    fn voxel_of(&self, p: &Vector3<f64>) -> [i64; 3] {
        let q = (p - self.world.bounds.min) / self.evidence_m;
        [q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64]
    }

    /// The obstacle box a return at `p` adds, if it is news: inside the bounds, not in a cell
    /// already learned, not on (within the noise of) a block the map already has.
    fn learn_point(&mut self, p: &Vector3<f64>) -> Option<Aabb> {
        if !self.world.bounds.contains(p) {
            return None;
        }
        let idx = self.grid.index_of(p)?;
        let lin = self.lin(idx);
        if self.occupied.contains_key(&lin) {
            return None;
        }
        let near_known = self.world.blocks[..self.known_blocks]
            .iter()
            .any(|b| b.distance(p) <= KNOWN_FACE_TOLERANCE);
        if near_known {
            return None;
        }
        self.seen_free.remove(&lin);
        // A cube of one cell's size centred on the return: the surface it lies on is thickened
        // by half a cell (a whole cell box would thicken it by up to a cell, closing gaps the
        // known map can fly through).
        let h = 0.5 * self.grid.resolution().min();
        let b = Aabb {
            min: p - Vector3::repeat(h),
            max: p + Vector3::repeat(h),
        };
        self.world.blocks.push(b);
        self.occupied.insert(lin, b);
        Some(b)
    }

    /// Count the cells from `o` along `dir` up to `reach` (exclusive of the last cell) as seen
    /// free, sampling at half a cell; and a miss for each voxel of learned boxes the ray
    /// crosses before `miss_reach` (once per voxel), noting in `forget` those whose score it
    /// brings to 0.
    fn mark_free_along(
        &mut self,
        o: &Vector3<f64>,
        dir: &Vector3<f64>,
        reach: f64,
        miss_reach: f64,
        forget: &mut Vec<[i64; 3]>,
    ) {
        let step = 0.5 * self.grid.resolution().min();
        let n = ((reach - step) / step).floor().max(0.0) as usize;
        let mut last: Option<[i64; 3]> = None;
        let mut missed: Vec<[i64; 3]> = Vec::new();
        for k in 0..n {
            let s = k as f64 * step;
            let p = o + dir * s;
            if let Some(idx) = self.grid.index_of(&p) {
                let lin = self.lin(idx);
                if !self.occupied.contains_key(&lin) {
                    self.seen_free.insert(lin);
                }
            }
            if s >= miss_reach || self.voxels.is_empty() {
                continue;
            }
            let key = self.voxel_of(&p);
            if last == Some(key) {
                continue;
            }
            last = Some(key);
            if missed.contains(&key) {
                continue;
            }
            if let Some(v) = self.voxels.get_mut(&key) {
                missed.push(key);
                v.score -= 1;
                if v.score <= 0 && !forget.contains(&key) {
                    forget.push(key);
                }
            }
        }
    }

    fn lin(&self, idx: [usize; 3]) -> usize {
        let d = self.grid.dims();
        idx[0] + d[0] * (idx[1] + d[1] * idx[2])
    }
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

    #[test]
    fn returns_on_known_blocks_and_garbage_teach_nothing() {
        let bounds = Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]);
        let wall = Aabb::from_extents([5.0, 5.2, 0.0, 10.0, 0.0, 3.0]);
        let (mut map, mut sensor) = map_and_sensor(bounds, vec![wall]);
        let state = VehicleState::at_rest(Vector3::new(3.0, 5.0, 1.5));
        let mut readings = sensor.sample(
            200,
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

    /// A ray along +x from `from` with `distance` (None: no return within 5 m).
    fn ray(distance: Option<f64>) -> RangeReading {
        RangeReading {
            time: Default::default(),
            id: 0,
            direction: UnitQuaternion::identity(),
            distance,
            min_range: 0.05,
            max_range: 5.0,
        }
    }

    /// A learned box is forgotten after [`SCORE_MAX`] rays pass through it when well seen, not
    /// after one; noisy returns about it are no misses, the grid stays a fresh build of the
    /// world after forgetting, and a known block is never forgotten.
    #[test]
    fn a_learned_box_is_forgotten_after_rays_pass_through_it_but_not_after_one_miss() {
        let bounds = Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]);
        let known = Aabb::from_extents([8.0, 8.2, 4.0, 6.0, 0.0, 3.0]);
        let (mut map, _) = map_and_sensor(bounds, vec![known]);
        let state = VehicleState::at_rest(Vector3::new(2.05, 5.05, 1.55));
        let free0 = map.grid().free_bits().to_vec();
        let l = map.integrate(&state, &[ray(Some(3.0))]);
        assert_eq!(l.boxes.len(), 1);
        assert_eq!(map.learned_boxes().len(), 1);
        // One ray through it: still there (one noisy miss forgets nothing).
        let l = map.integrate(&state, &[ray(None)]);
        assert!(l.forgotten.is_empty() && l.freed.is_empty());
        assert_eq!(map.learned_boxes().len(), 1);
        // Returns about the surface (the sensor's noise): hits, and no misses of the voxel
        // they end in, however many.
        for k in 0..10 {
            let d = if k % 2 == 0 { 2.97 } else { 3.03 };
            let l = map.integrate(&state, &[ray(Some(d))]);
            assert!(l.forgotten.is_empty() && l.boxes.is_empty());
        }
        // Rays keep passing through: forgotten at the SCORE_MAX-th (the clamp), not before;
        // the cells freed and reported.
        let mut forgotten = Vec::new();
        let mut freed = Vec::new();
        for k in 1..=SCORE_MAX {
            let l = map.integrate(&state, &[ray(None)]);
            assert_eq!(l.forgotten.is_empty(), k < SCORE_MAX, "ray {k}");
            forgotten.extend(l.forgotten);
            freed.extend(l.freed);
        }
        assert_eq!(forgotten.len(), 1);
        assert!(map.learned_boxes().is_empty());
        assert!(!freed.is_empty());
        assert!(freed.iter().all(|&id| map.grid().is_free_padded(id)));
        assert_eq!(map.grid().free_bits(), &free0[..]);
        let rebuilt = OccupancyGrid::build(map.world(), Vector3::repeat(0.1), 0.35);
        assert_eq!(rebuilt.free_bits(), map.grid().free_bits());
        assert_eq!(rebuilt.free_count(), map.grid().free_count());
        // Rays through the known block (no return: as if it were gone) never forget it.
        let beside = VehicleState::at_rest(Vector3::new(4.05, 5.05, 1.55));
        for _ in 0..20 {
            map.integrate(&beside, &[ray(None)]);
        }
        assert_eq!(map.world().blocks, vec![known]);
    }
}
