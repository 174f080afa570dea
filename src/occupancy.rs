//! A conservative voxel discretisation of a [`World`] for the grid planner.
//!
//! Why it exists: A* needs a constant-time "may the robot's centre be anywhere in this cell?"
//! query. The answer is computed once per map (and per inflation) and reused by every leg.
//!
//! Invariant (the whole point of the module): a cell is marked **free only if every point of its
//! closed box has clearance ≥ `inflation`** — it is at least `inflation` (Euclidean) from every
//! block and at least `inflation` from every bound face (the bounds count as walls). So any path
//! that stays inside the union of free cell boxes is collision-free against the exact map. Cells
//! that stick out of the bounds (the last cell of an axis whose size is not a multiple of the
//! resolution) are therefore never free.
//!
//! Construction is by rasterisation: every cell starts free unless it is too close to a bound
//! face (a few index slabs); then for each block only the index range overlapping the block
//! inflated as a box is visited, and a cell of that range is marked occupied when its exact
//! box-to-box Euclidean distance to the block is `< inflation` (so cells near the rounded edges
//! and corners of the Minkowski sum stay free). Cost is O(cells + Σ block footprints), not
//! O(cells × blocks).
//!
//! Storage is one bit per cell in a grid padded by one occupied cell on every side, so a planner
//! can step to any of the 26 neighbours of an interior cell by adding a constant offset, without
//! bounds checks.

use crate::planner::FaceStops;
use crate::world::{Aabb, World};
use nalgebra::Vector3;
use std::sync::OnceLock;

/// Slack added to `inflation` when marking cells free, so floating-point rounding in cell
/// coordinates can only make the grid more conservative, never less.
const FREE_EPS: f64 = 1e-9;

/// The largest grid [`OccupancyGrid::auto_resolution`] chooses: 2^22 = 4.2M cells (0.5 MB of
/// bits), 2.8× the largest course map (`test_window` at 0.1 m, 1.5M cells). Measured (release,
/// 2-core machine shared with other builds; `benches/planner.rs`, group `field`): the 300 m
/// field's north leg around its block plans at 0.96 m in ~21k expanded cells, 15–30 ms and
/// 4 MB; at 2^24 cells (0.60 m) it took 77k cells and 60–86 ms — too close to a 100 ms budget
/// on a loaded machine. A search that floods every free cell (a goal with no path) stays
/// bounded too: at most 4.2M expansions.
pub const AUTO_MAX_CELLS: u64 = 1 << 22;

/// A bit-packed, padded, conservative occupancy grid. See the module doc for the invariant.
#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    origin: Vector3<f64>,
    resolution: Vector3<f64>,
    inflation: f64,
    dims: [usize; 3],
    /// `dims + 2` per axis (one occupied layer of padding each side).
    pdims: [usize; 3],
    /// Bit set: 1 = free. Indexed by the padded linear id.
    bits: Vec<u64>,
    free_count: usize,
    /// Per axis, the index range `[free_lo, free_hi)` whose cells clear both bound faces: only
    /// there can a cell be free (empty when nothing is).
    free_lo: [usize; 3],
    free_hi: [usize; 3],
    /// The jump point search's per-direction stop bits of `bits`, built by the first JPS search
    /// on this grid and shared by every later one; dropped by [`Self::mark_block`] (the only
    /// change of `bits` after [`Self::build`]), so they are never stale.
    jps_stops: OnceLock<FaceStops>,
}

impl OccupancyGrid {
    /// Rasterise `world` at `resolution` (per axis, metres) with every block and bound face
    /// inflated by `inflation` metres (robot radius + margin).
    ///
    /// # Panics
    /// If a resolution component is not finite and positive, `inflation` is negative or not
    /// finite, or the grid would exceed `u32::MAX` cells. [`crate::planner::plan`] validates these
    /// first and returns an error instead.
    pub fn build(world: &World, resolution: Vector3<f64>, inflation: f64) -> OccupancyGrid {
        assert!(
            resolution.iter().all(|r| r.is_finite() && *r > 0.0),
            "resolution must be finite and positive, got {resolution:?}"
        );
        assert!(
            inflation.is_finite() && inflation >= 0.0,
            "inflation must be finite and non-negative, got {inflation}"
        );
        let dims = Self::dims_for(&world.bounds, &resolution)
            .expect("occupancy grid too large (more than u32::MAX cells)");
        let pdims = [dims[0] + 2, dims[1] + 2, dims[2] + 2];
        let ncells = pdims[0] * pdims[1] * pdims[2];
        let mut grid = OccupancyGrid {
            origin: world.bounds.min,
            resolution,
            inflation,
            dims,
            pdims,
            bits: vec![0u64; ncells.div_ceil(64)],
            free_count: 0,
            free_lo: [0; 3],
            free_hi: [0; 3],
            jps_stops: OnceLock::new(),
        };
        let need = inflation + FREE_EPS;

        // 1. Bounds as walls: along each axis, the index range whose whole cell lies at least
        //    `need` inside both faces. The free set starts as the product of the three ranges.
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3]; // exclusive
        for a in 0..3 {
            let (bmin, bmax) = (world.bounds.min[a], world.bounds.max[a]);
            let free_axis =
                |i: usize| grid.cell_min(a, i) - bmin >= need && bmax - grid.cell_max(a, i) >= need;
            let first = (0..dims[a]).find(|&i| free_axis(i));
            match first {
                None => return grid, // nothing free at all
                Some(f) => {
                    let mut l = f;
                    while l < dims[a] && free_axis(l) {
                        l += 1;
                    }
                    lo[a] = f;
                    hi[a] = l;
                }
            }
        }
        let mut rows = Vec::new();
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                let row = grid.plin([lo[0], j, k]);
                grid.fill_range(row, row + (hi[0] - lo[0]), true);
            }
        }

        // 2. Blocks: clear the cells whose exact box-to-box distance to a block is below `need`.
        grid.free_lo = lo;
        grid.free_hi = hi;
        for block in &world.blocks {
            grid.block_rows(block, |from, to| rows.push((from, to)));
            for (from, to) in rows.drain(..) {
                grid.fill_range(from, to, false);
            }
        }
        grid.free_count = grid.bits.iter().map(|w| w.count_ones() as usize).sum();
        grid
    }

    /// Mark everything within the inflation of `block` occupied, as [`Self::build`] would have
    /// had `block` been one of the world's blocks; returns the padded ids of the cells that were
    /// free and are not any more (what an incremental planner must hear about). This is how the
    /// autopilot's map learns an obstacle it did not know.
    pub fn mark_block(&mut self, block: &Aabb) -> Vec<usize> {
        let mut rows = Vec::new();
        self.block_rows(block, |from, to| rows.push((from, to)));
        // The bits change: the JPS's stop bits are rebuilt by the next JPS search.
        self.jps_stops.take();
        let mut changed = Vec::new();
        for (from, to) in rows {
            changed.extend((from..to).filter(|&id| self.is_free_padded(id)));
            self.fill_range(from, to, false);
        }
        self.free_count -= changed.len();
        changed
    }

    /// The inverse of [`Self::mark_block`]: `removed` is no longer one of the world's blocks,
    /// whose blocks are now `remaining`. Every cell `removed` occupied is decided again from
    /// `remaining` alone (the cells it never occupied cannot change), so the grid is exactly
    /// what [`Self::build`] of the remaining world gives. Returns the padded ids of the cells
    /// that were occupied and are free now (what an incremental planner must hear about: a
    /// cost decrease). Only the blocks whose inflation can reach `removed`'s footprint are
    /// rasterised.
    pub fn unmark_block(&mut self, removed: &Aabb, remaining: &[Aabb]) -> Vec<usize> {
        // The occupied cells of the footprint, in increasing id order (rows come that way).
        let mut cand = Vec::new();
        self.block_rows(removed, |from, to| {
            cand.extend(from..to);
        });
        if cand.is_empty() {
            return cand;
        }
        cand.retain(|&id| !self.is_free_padded(id));
        let mut keep = vec![false; cand.len()];
        // A cell of the footprint a remaining block occupies is within the inflation of
        // both: the two boxes, each grown by the inflation and a cell, then overlap.
        let reach = self.inflation + FREE_EPS + self.resolution.max();
        let near = removed.inflated(reach);
        for b in remaining
            .iter()
            .filter(|b| b.inflated(reach).intersects(&near))
        {
            self.block_rows(b, |from, to| {
                let lo = cand.partition_point(|&id| id < from);
                let hi = cand.partition_point(|&id| id < to);
                keep[lo..hi].fill(true);
            });
        }
        let freed: Vec<usize> = cand
            .iter()
            .zip(&keep)
            .filter(|(_, &k)| !k)
            .map(|(&id, _)| id)
            .collect();
        if !freed.is_empty() {
            // The bits change: the JPS's stop bits are rebuilt by the next JPS search.
            self.jps_stops.take();
        }
        for &id in &freed {
            self.bits[id >> 6] |= 1u64 << (id & 63);
        }
        self.free_count += freed.len();
        freed
    }

    /// The padded-id row intervals `[from, to)` of the cells inside the bound-free ranges whose
    /// exact box-to-box distance to `block` is below the inflation: the cells `block` occupies.
    /// Only the index range of the box-inflated block is visited.
    fn block_rows(&self, block: &Aabb, mut row: impl FnMut(usize, usize)) {
        let need = self.inflation + FREE_EPS;
        let (lo, hi) = (self.free_lo, self.free_hi);
        let inflated = block.inflated(need);
        let mut r = [(0usize, 0usize); 3];
        let mut gap: [Vec<f64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        for a in 0..3 {
            // Cells whose closed box overlaps the closed inflated interval.
            let l = ((inflated.min[a] - self.origin[a]) / self.resolution[a]).floor() - 1.0;
            let h = ((inflated.max[a] - self.origin[a]) / self.resolution[a]).floor() + 1.0;
            let l = l.max(lo[a] as f64) as usize;
            let h = (h.min(hi[a] as f64 - 1.0)).max(-1.0);
            if h < l as f64 {
                return;
            }
            r[a] = (l, h as usize + 1);
            // Squared per-axis gaps between each cell and the block (separable).
            gap[a].extend((r[a].0..r[a].1).map(|i| {
                let g = (block.min[a] - self.cell_max(a, i))
                    .max(self.cell_min(a, i) - block.max[a])
                    .max(0.0);
                g * g
            }));
        }
        let need2 = need * need;
        for (kk, gz) in gap[2].iter().enumerate() {
            if *gz >= need2 {
                continue;
            }
            for (jj, gy) in gap[1].iter().enumerate() {
                let gyz = gz + gy;
                if gyz >= need2 {
                    continue;
                }
                // `gyz + gx` is quasi-convex in the x index (the gap shrinks towards the
                // block, is 0 across it, then grows; adding `gyz` and rounding are monotone),
                // so the occupied cells of the row are one interval: find its ends from both
                // sides.
                let inside = |gx: &f64| gyz + gx < need2;
                let Some(first) = gap[0].iter().position(inside) else {
                    continue;
                };
                let last = gap[0].iter().rposition(inside).expect("first exists");
                let base = self.plin([r[0].0, r[1].0 + jj, r[2].0 + kk]);
                row(base + first, base + last + 1);
            }
        }
    }

    /// Cells per axis for `bounds` at `resolution`: `ceil(size / res)` (at least 1), or `None`
    /// when the padded grid would not fit `u32` ids.
    pub fn dims_for(bounds: &Aabb, resolution: &Vector3<f64>) -> Option<[usize; 3]> {
        let mut d = [0usize; 3];
        let mut total: u128 = 1;
        for a in 0..3 {
            let n = (bounds.size()[a] / resolution[a] - 1e-9).ceil().max(1.0);
            if !n.is_finite() || n > 1e9 {
                return None;
            }
            d[a] = n as usize;
            total *= (d[a] + 2) as u128;
        }
        (total < u32::MAX as u128).then_some(d)
    }

    /// The resolution the planning pipeline uses for a map whose caller asked for `requested`
    /// (the mission's `resolution`): `requested` itself when the grid has at most
    /// [`AUTO_MAX_CELLS`] cells — every course map, by two orders of magnitude — else `requested`
    /// scaled on every axis by the smallest factor `n / 100` (`n` a whole number) that brings the
    /// grid within [`AUTO_MAX_CELLS`], each axis rounded up to the centimetre.
    ///
    /// Why a cell budget: an A* leg around one obstacle expands a region whose size in cells
    /// grows with the cube of (map size / resolution), so a resolution fixed in metres that is
    /// right for a 10 m room (0.1 m: 0.3M cells) is hopeless for a 300 m field (3.6G cells; one
    /// 150 m leg around a block expanded 15.4M cells in 6 s and held 1.6 GB). Keeping the cell
    /// count bounded keeps a leg's cost in cells roughly the same at every map size: the 300 m ×
    /// 300 m × 40 m field plans at 0.96 m (313 × 313 × 42), a 6.2 km × 6.2 km × 200 m field at
    /// 12.5 m (496 × 496 × 16). The guarantee does not change with the resolution: a cell is free
    /// only if its whole box clears the inflated blocks. What a coarser grid loses is gaps
    /// narrower than about two cells plus twice the inflation; the planner then answers
    /// "no path", and a finer resolution has to be asked for explicitly.
    ///
    /// Deterministic (integer search over `n`, no transcendental functions) and monotone: the
    /// answer is never finer than `requested` on any axis.
    pub fn auto_resolution(bounds: &Aabb, requested: &Vector3<f64>) -> Vector3<f64> {
        let fits = |r: &Vector3<f64>| Self::cell_count_for(bounds, r) <= AUTO_MAX_CELLS as f64;
        if fits(requested) {
            return *requested;
        }
        // `requested` × n/100 in whole centimetres (≥ 1 cm). `x · n` is that in centimetres;
        // the 1e-6 keeps a product such as 0.1 × 600 = 60.000000000000004 at 60 cm.
        let at = |n: u64| requested.map(|x| (x * n as f64 - 1e-6).ceil().max(1.0) / 100.0);
        // The cell count never grows with `n`; far enough out every axis is one cell.
        if fits(&at(100)) {
            return at(100);
        }
        let (mut lo, mut hi) = (100u64, 200u64);
        while !fits(&at(hi)) {
            (lo, hi) = (hi, hi.saturating_mul(2));
        }
        // Invariant: `at(lo)` has too many cells, `at(hi)` fits.
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if fits(&at(mid)) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        at(hi)
    }

    /// Cells of a grid over `bounds` at `resolution` (unpadded, as [`Self::dims_for`] counts
    /// them per axis, without its `u32` limit), as a float so it never overflows.
    pub fn cell_count_for(bounds: &Aabb, resolution: &Vector3<f64>) -> f64 {
        (0..3)
            .map(|a| (bounds.size()[a] / resolution[a] - 1e-9).ceil().max(1.0))
            .product()
    }

    /// Cells per axis (unpadded).
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Cell size per axis, metres.
    pub fn resolution(&self) -> Vector3<f64> {
        self.resolution
    }

    /// The inflation (robot radius + margin) this grid was built with.
    pub fn inflation(&self) -> f64 {
        self.inflation
    }

    /// Minimum corner of cell `[0,0,0]` (= the bounds' minimum corner).
    pub fn origin(&self) -> Vector3<f64> {
        self.origin
    }

    /// Total number of cells (unpadded).
    pub fn cell_count(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// The cell containing `p`, or `None` when `p` is outside the grid (or not finite). Points on
    /// an interior cell face belong to the higher cell.
    pub fn index_of(&self, p: &Vector3<f64>) -> Option<[usize; 3]> {
        let mut idx = [0usize; 3];
        for a in 0..3 {
            let t = (p[a] - self.origin[a]) / self.resolution[a];
            if t.is_nan() || t < 0.0 {
                return None;
            }
            let i = t.floor() as usize;
            if t > self.dims[a] as f64 {
                return None;
            }
            idx[a] = i.min(self.dims[a] - 1);
        }
        Some(idx)
    }

    /// Centre of cell `idx`.
    pub fn center(&self, idx: [usize; 3]) -> Vector3<f64> {
        Vector3::new(
            self.origin.x + (idx[0] as f64 + 0.5) * self.resolution.x,
            self.origin.y + (idx[1] as f64 + 0.5) * self.resolution.y,
            self.origin.z + (idx[2] as f64 + 0.5) * self.resolution.z,
        )
    }

    /// The closed box of cell `idx`.
    pub fn cell_box(&self, idx: [usize; 3]) -> Aabb {
        Aabb {
            min: Vector3::new(
                self.cell_min(0, idx[0]),
                self.cell_min(1, idx[1]),
                self.cell_min(2, idx[2]),
            ),
            max: Vector3::new(
                self.cell_max(0, idx[0]),
                self.cell_max(1, idx[1]),
                self.cell_max(2, idx[2]),
            ),
        }
    }

    /// True when the whole cell has clearance ≥ inflation. Out-of-range indices are not free.
    pub fn is_free(&self, idx: [usize; 3]) -> bool {
        if (0..3).any(|a| idx[a] >= self.dims[a]) {
            return false;
        }
        self.is_free_padded(self.plin(idx))
    }

    /// Number of free cells.
    pub fn free_count(&self) -> usize {
        self.free_count
    }

    /// Heap and inline bytes held by the grid (with the JPS's stop bits once they are built:
    /// six bit sets about the grid's size).
    pub fn memory_bytes(&self) -> usize {
        std::mem::size_of::<Self>()
            + self.bits.capacity() * std::mem::size_of::<u64>()
            + self.jps_stops.get().map_or(0, FaceStops::memory_bytes)
    }

    /// Build the jump point search's per-direction stop bits now, if they are not built yet
    /// (otherwise the first [`crate::planner::Search::Jps`] search on this grid builds them).
    /// They depend on the free bits only, so every later JPS search on this grid reuses them
    /// until [`Self::mark_block`] changes the grid. Returns whether this call built them.
    pub fn prepare_jps(&self) -> bool {
        let mut built = false;
        self.jps_stops.get_or_init(|| {
            built = true;
            FaceStops::build(self)
        });
        built
    }

    /// The JPS's stop bits of the current free bits (built on first use).
    pub(crate) fn jps_stops(&self) -> &FaceStops {
        self.jps_stops.get_or_init(|| FaceStops::build(self))
    }

    // ---- padded-id interface for the planner's hot loop -------------------------------------

    /// Dimensions of the padded grid (`dims + 2`).
    pub(crate) fn padded_dims(&self) -> [usize; 3] {
        self.pdims
    }

    /// Number of padded cells (the length search arrays must have).
    pub(crate) fn padded_len(&self) -> usize {
        self.pdims[0] * self.pdims[1] * self.pdims[2]
    }

    /// Padded linear id of unpadded index `idx`.
    #[inline]
    pub(crate) fn plin(&self, idx: [usize; 3]) -> usize {
        (idx[0] + 1) + self.pdims[0] * ((idx[1] + 1) + self.pdims[1] * (idx[2] + 1))
    }

    /// Padded-grid coordinates of padded id `id` (the searches' integer cell positions).
    #[inline]
    pub(crate) fn padded_coords(&self, id: usize) -> [i64; 3] {
        padded_coords(self.pdims, id)
    }

    /// Unpadded index of an interior padded id.
    #[inline]
    pub(crate) fn unplin(&self, id: usize) -> [usize; 3] {
        let x = id % self.pdims[0];
        let yz = id / self.pdims[0];
        [x - 1, yz % self.pdims[1] - 1, yz / self.pdims[1] - 1]
    }

    /// The free bits by padded id (bit `id & 63` of word `id >> 6`; 1 = free).
    pub(crate) fn free_bits(&self) -> &[u64] {
        &self.bits
    }

    /// Free test by padded id (padding cells are never free).
    #[inline]
    pub(crate) fn is_free_padded(&self, id: usize) -> bool {
        (self.bits[id >> 6] >> (id & 63)) & 1 == 1
    }

    // ---- private -----------------------------------------------------------------------------

    fn cell_min(&self, axis: usize, i: usize) -> f64 {
        self.origin[axis] + i as f64 * self.resolution[axis]
    }

    fn cell_max(&self, axis: usize, i: usize) -> f64 {
        self.origin[axis] + (i + 1) as f64 * self.resolution[axis]
    }

    /// Set (`value`) or clear (`!value`) bits `[from, to)`, a whole word at a time.
    fn fill_range(&mut self, from: usize, to: usize, value: bool) {
        if from >= to {
            return;
        }
        let (fw, lw) = (from >> 6, (to - 1) >> 6);
        let head = u64::MAX << (from & 63);
        let tail = u64::MAX >> (63 - ((to - 1) & 63));
        let bits = &mut self.bits;
        let mut apply = |w: usize, m: u64| {
            if value {
                bits[w] |= m;
            } else {
                bits[w] &= !m;
            }
        };
        if fw == lw {
            apply(fw, head & tail);
        } else {
            apply(fw, head);
            for w in fw + 1..lw {
                apply(w, u64::MAX);
            }
            apply(lw, tail);
        }
    }
}

/// Coordinates in a padded grid of dimensions `pdims` of padded id `id`.
#[inline]
pub(crate) fn padded_coords(pdims: [usize; 3], id: usize) -> [i64; 3] {
    let x = id % pdims[0];
    let yz = id / pdims[0];
    [x as i64, (yz % pdims[1]) as i64, (yz / pdims[1]) as i64]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(blocks: &[[f64; 6]]) -> World {
        World {
            bounds: Aabb::from_extents([0.0, 4.0, 0.0, 3.0, 0.0, 2.0]),
            blocks: blocks.iter().map(|e| Aabb::from_extents(*e)).collect(),
        }
    }

    /// Reference: test every cell box against every block and the bounds, exactly.
    fn brute_free(w: &World, g: &OccupancyGrid, idx: [usize; 3]) -> bool {
        let b = g.cell_box(idx);
        let r = g.inflation() + FREE_EPS;
        for a in 0..3 {
            if b.min[a] - w.bounds.min[a] < r || w.bounds.max[a] - b.max[a] < r {
                return false;
            }
        }
        w.blocks.iter().all(|blk| {
            let mut s = 0.0;
            for a in 0..3 {
                let gap = (blk.min[a] - b.max[a]).max(b.min[a] - blk.max[a]).max(0.0);
                s += gap * gap;
            }
            s >= r * r
        })
    }

    #[test]
    fn rasterisation_matches_brute_force() {
        let w = world(&[
            [1.0, 1.5, 0.0, 3.0, 0.0, 1.2],
            [2.2, 2.3, 1.0, 1.7, 0.5, 2.0],
            [3.9, 5.0, -1.0, 0.5, -1.0, 0.7], // sticks out of the bounds
        ]);
        for (res, infl) in [
            (Vector3::new(0.1, 0.1, 0.1), 0.25),
            (Vector3::new(0.13, 0.07, 0.3), 0.2),
            (Vector3::new(0.3, 0.3, 0.5), 0.0),
            (Vector3::new(0.25, 0.5, 0.11), 0.35),
        ] {
            let g = OccupancyGrid::build(&w, res, infl);
            let d = g.dims();
            let mut n = 0;
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let f = brute_free(&w, &g, [i, j, k]);
                        assert_eq!(g.is_free([i, j, k]), f, "cell {:?} res {res:?}", [i, j, k]);
                        n += f as usize;
                    }
                }
            }
            assert_eq!(n, g.free_count());
        }
    }

    #[test]
    fn free_cells_are_clear_everywhere() {
        let w = world(&[[1.0, 1.5, 0.0, 3.0, 0.0, 1.2]]);
        let g = OccupancyGrid::build(&w, Vector3::new(0.1, 0.2, 0.15), 0.3);
        let d = g.dims();
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    if !g.is_free([i, j, k]) {
                        continue;
                    }
                    let b = g.cell_box([i, j, k]);
                    for c in 0..8 {
                        let p = Vector3::new(
                            if c & 1 == 0 { b.min.x } else { b.max.x },
                            if c & 2 == 0 { b.min.y } else { b.max.y },
                            if c & 4 == 0 { b.min.z } else { b.max.z },
                        );
                        assert!(w.clearance(&p) >= 0.3, "corner {p:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn indexing_round_trips() {
        let w = world(&[]);
        let g = OccupancyGrid::build(&w, Vector3::new(0.3, 0.3, 0.5), 0.1);
        assert_eq!(g.dims(), [14, 10, 4]);
        assert_eq!(g.index_of(&Vector3::new(0.0, 0.0, 0.0)), Some([0, 0, 0]));
        assert_eq!(g.index_of(&Vector3::new(4.0, 3.0, 2.0)), Some([13, 9, 3]));
        assert_eq!(g.index_of(&Vector3::new(-0.01, 0.0, 0.0)), None);
        assert_eq!(g.index_of(&Vector3::new(f64::NAN, 0.0, 0.0)), None);
        assert_eq!(g.index_of(&Vector3::new(4.3, 0.0, 0.0)), None);
        for idx in [[0, 0, 0], [5, 7, 2], [13, 9, 3]] {
            assert_eq!(g.index_of(&g.center(idx)), Some(idx));
            assert_eq!(g.unplin(g.plin(idx)), idx);
        }
        // The last x cell [3.9, 4.2] sticks out of the bounds: never free.
        assert!(!g.is_free([13, 5, 2]));
        assert!(g.is_free([11, 5, 2]));
    }

    #[test]
    fn fill_range_matches_bit_by_bit() {
        let w = world(&[]);
        let mut g = OccupancyGrid::build(&w, Vector3::new(0.3, 0.3, 0.5), 0.1);
        let n = g.bits.len() * 64;
        let mut reference: Vec<bool> = (0..n).map(|i| g.is_free_padded(i)).collect();
        let mut s = 7u64;
        for _ in 0..500 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let a = (s >> 33) as usize % n;
            let len = [0, 1, 2, 63, 64, 65, 130, (s >> 20) as usize % 300][(s >> 8) as usize % 8];
            let b = (a + len).min(n);
            let value = s & 1 == 1;
            g.fill_range(a, b, value);
            reference[a..b].fill(value);
            assert!(
                (0..n).all(|i| g.is_free_padded(i) == reference[i]),
                "[{a}, {b}) {value}"
            );
        }
    }

    #[test]
    fn auto_resolution_keeps_small_maps_and_bounds_large_ones() {
        let b = |e: [f64; 6]| Aabb::from_extents(e);
        let fits = |bb: &Aabb, r: &Vector3<f64>| {
            OccupancyGrid::cell_count_for(bb, r) <= AUTO_MAX_CELLS as f64
        };
        // The largest course map (test_window, 10 x 25 x 6 m) at 0.1 m (1.5M cells) and an
        // anisotropic request: unchanged, bit for bit. At 0.05 m (12M cells) it is over budget
        // and coarsened to the centimetre (0.07 m: 143 x 358 x 86 = 4.4M cells does not fit).
        let window = b([0.0, 10.0, -5.0, 20.0, 0.0, 6.0]);
        for r in [Vector3::repeat(0.1), Vector3::new(0.1, 0.1, 5.0)] {
            assert_eq!(OccupancyGrid::auto_resolution(&window, &r), r);
        }
        assert_eq!(
            OccupancyGrid::auto_resolution(&window, &Vector3::repeat(0.05)),
            Vector3::repeat(0.08)
        );
        // Issue 16's field and a 6.2 km field, asking for 0.1 m.
        let field = b([0.0, 300.0, 0.0, 300.0, 0.0, 40.0]);
        let big = b([-3100.0, 3100.0, -3100.0, 3100.0, 0.0, 200.0]);
        for (bb, want, dims) in [(field, 0.96, [313, 313, 42]), (big, 12.5, [496, 496, 16])] {
            let r = OccupancyGrid::auto_resolution(&bb, &Vector3::repeat(0.1));
            assert_eq!(r, Vector3::repeat(want), "{bb:?}");
            assert!(fits(&bb, &r));
            assert_eq!(OccupancyGrid::dims_for(&bb, &r), Some(dims));
            // Minimal: one centimetre finer does not fit.
            assert!(!fits(&bb, &Vector3::repeat(want - 0.01)));
        }
        // Anisotropic: every axis scaled alike (then whole centimetres), never finer.
        let req = Vector3::new(0.1, 0.2, 0.5);
        let r = OccupancyGrid::auto_resolution(&field, &req);
        assert!(fits(&field, &r) && (0..3).all(|a| r[a] >= req[a]), "{r:?}");
        let s = r.x / req.x;
        assert!(
            (r.y / req.y - s).abs() < 0.1 && (r.z / req.z - s).abs() < 0.05,
            "{r:?}"
        );
        // Far too fine for u32 ids: still an answer within the budget.
        let r = OccupancyGrid::auto_resolution(&big, &Vector3::repeat(1e-4));
        assert!(fits(&big, &r) && r.x >= 0.01);
    }

    /// `unmark_block` is `mark_block`'s exact inverse: on seeded random worlds (overlapping
    /// blocks, blocks out of the bounds, point boxes) at several resolutions and inflations,
    /// removing blocks one by one in random order leaves the grid bit for bit a build of the
    /// blocks that remain; the ids returned are exactly the cells freed; the free count
    /// follows; and the JPS's stop bits built before are dropped (rebuilt by the next use).
    #[test]
    fn unmark_block_leaves_exactly_a_build_of_the_remaining_blocks() {
        let mut s = 11u64;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut freed_total = 0;
        for case in 0..40 {
            let (res, infl) = [
                (Vector3::new(0.1, 0.1, 0.1), 0.25),
                (Vector3::new(0.13, 0.07, 0.3), 0.2),
                (Vector3::new(0.3, 0.3, 0.5), 0.0),
                (Vector3::new(0.25, 0.5, 0.11), 0.35),
            ][case % 4];
            let mut blocks: Vec<Aabb> = (0..8)
                .map(|k| {
                    let c = Vector3::new(rnd() * 4.4 - 0.2, rnd() * 3.4 - 0.2, rnd() * 2.4 - 0.2);
                    // Every third a point (a single range return), the rest up to 0.6 m.
                    let h = if k % 3 == 0 {
                        Vector3::zeros()
                    } else {
                        Vector3::new(rnd(), rnd(), rnd()) * 0.3
                    };
                    Aabb {
                        min: c - h,
                        max: c + h,
                    }
                })
                .collect();
            let mut w = World {
                bounds: Aabb::from_extents([0.0, 4.0, 0.0, 3.0, 0.0, 2.0]),
                blocks: blocks.clone(),
            };
            let mut g = OccupancyGrid::build(&w, res, infl);
            while !blocks.is_empty() {
                let k = (rnd() * blocks.len() as f64) as usize % blocks.len();
                let gone = blocks.swap_remove(k);
                w.blocks = blocks.clone();
                let before: Vec<bool> = (0..g.padded_len()).map(|i| g.is_free_padded(i)).collect();
                g.prepare_jps();
                let freed = g.unmark_block(&gone, &blocks);
                let want = OccupancyGrid::build(&w, res, infl);
                assert_eq!(g.free_bits(), want.free_bits(), "case {case}");
                assert_eq!(g.free_count(), want.free_count(), "case {case}");
                let really: Vec<usize> = (0..g.padded_len())
                    .filter(|&i| !before[i] && g.is_free_padded(i))
                    .collect();
                assert_eq!(freed, really, "case {case}");
                assert_eq!(g.prepare_jps(), !freed.is_empty(), "case {case}");
                freed_total += freed.len();
            }
        }
        assert!(freed_total > 10_000, "{freed_total} cells freed");
    }

    #[test]
    fn everything_occupied_when_bounds_too_thin() {
        let w = world(&[]);
        let g = OccupancyGrid::build(&w, Vector3::new(0.1, 0.1, 5.0), 0.35);
        assert_eq!(g.free_count(), 0);
    }
}
