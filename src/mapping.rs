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
//! counted as seen free (for the plots of what the autopilot knew). A learned obstacle is never
//! forgotten: a block that disappears leaves its cells occupied in the autopilot's map, which is
//! safe (it plans around a ghost) and stays that way.

use crate::occupancy::OccupancyGrid;
use crate::world::{Aabb, World};
use nalgebra::Vector3;
use qp_wire::state::RangeReading;
use qp_wire::VehicleState;
use std::collections::HashMap;

/// Returns closer than this to a block the autopilot already knows add nothing (the sensor's
/// noise around a known face), m.
const KNOWN_FACE_TOLERANCE: f64 = 0.05;

/// What one batch of readings taught the map.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Learned {
    /// Obstacle boxes added to the exact world.
    pub boxes: Vec<Aabb>,
    /// Padded ids of planning cells that were free and are now occupied.
    pub changed: Vec<usize>,
}

/// The autopilot's learned map. See the module doc.
#[derive(Debug, Clone)]
pub struct LearnedMap {
    world: World,
    grid: OccupancyGrid,
    /// How many of `world.blocks` were known before take-off.
    known_blocks: usize,
    /// Cells (unpadded linear index) that hold a learned obstacle box, and that box's index in
    /// `world.blocks`; and the same cells as a bit set (what a ray's every step asks).
    occupied: HashMap<usize, usize>,
    occupied_bits: CellBits,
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
            world: known,
            grid,
            occupied: HashMap::new(),
            occupied_bits: CellBits::new(cells),
            seen_free: CellBits::new(cells),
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
        self.grid.mark_block(block)
    }

    /// Place `readings` in the world from the believed `state` and learn from them.
    pub fn integrate(&mut self, state: &VehicleState, readings: &[RangeReading]) -> Learned {
        let mut out = Learned::default();
        for r in readings {
            let dir = state.attitude * r.body_direction();
            if !dir.iter().all(|c| c.is_finite()) || !state.position.iter().all(|c| c.is_finite()) {
                continue;
            }
            self.rays += 1;
            let reach = r.distance.unwrap_or(r.max_range).min(r.max_range);
            self.mark_free_along(&state.position, &dir, reach);
            let Some(d) = r.distance else { continue };
            if !(d.is_finite() && d >= r.min_range && d <= r.max_range) {
                continue;
            }
            self.returns += 1;
            let hit = state.position + dir * d;
            if let Some(b) = self.learn_point(&hit) {
                out.changed.extend(self.grid.mark_block(&b));
                out.boxes.push(b);
            }
        }
        out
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
    /// face or edge of a block lies inside that block). A box only ever grows, so the cells it
    /// occupied stay occupied and the grid stays a rebuild of the learned world.
    fn learn_point(&mut self, p: &Vector3<f64>) -> Option<Aabb> {
        if !self.world.bounds.contains(p) {
            return None;
        }
        let idx = self.grid.index_of(p)?;
        let lin = self.lin(idx);
        if let Some(&i) = self.occupied.get(&lin) {
            let b = &mut self.world.blocks[i];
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
        self.occupied.insert(lin, self.world.blocks.len());
        self.occupied_bits.set(lin, true);
        self.seen_free.set(lin, false);
        let b = Aabb { min: *p, max: *p };
        self.world.blocks.push(b);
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
            if let Some(idx) = self.grid.index_of(&p) {
                let lin = self.lin(idx);
                if lin != last && !self.occupied_bits.get(lin) {
                    self.seen_free.set(lin, true);
                }
                last = lin;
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
