//! The exact geometry of a block map: axis-aligned boxes inside axis-aligned bounds, ENU metres.
//!
//! The voxel grid ([`crate::occupancy`]) is a conservative discretisation of this; every
//! collision verdict about a *flown* or *sampled* path is made here, against the exact boxes, and
//! so is the one "surface below a point" query ([`World::support_below`] and its measured-vehicle
//! form [`World::support_under`]). [`polyline_length`] is the one length of a path.

use nalgebra::Vector3;

/// An axis-aligned box `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Aabb {
    /// From the map files' `[xmin, xmax, ymin, ymax, zmin, zmax]`.
    pub fn from_extents(e: [f64; 6]) -> Self {
        Aabb {
            min: Vector3::new(e[0], e[2], e[4]),
            max: Vector3::new(e[1], e[3], e[5]),
        }
    }

    pub fn extents(&self) -> [f64; 6] {
        [
            self.min.x, self.max.x, self.min.y, self.max.y, self.min.z, self.max.z,
        ]
    }

    /// Grow by `r` on every side.
    pub fn inflated(&self, r: f64) -> Self {
        let d = Vector3::repeat(r);
        Aabb {
            min: self.min - d,
            max: self.max + d,
        }
    }

    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// Euclidean distance from `p` to the box (0 inside).
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        let mut s = 0.0;
        for i in 0..3 {
            let d = (self.min[i] - p[i]).max(0.0).max(p[i] - self.max[i]);
            s += d * d;
        }
        s.sqrt()
    }

    /// Distance from an interior point to the nearest face (0 outside).
    pub fn depth(&self, p: &Vector3<f64>) -> f64 {
        let mut d = f64::INFINITY;
        for i in 0..3 {
            d = d.min(p[i] - self.min[i]).min(self.max[i] - p[i]);
        }
        d.max(0.0)
    }

    pub fn intersects(&self, o: &Aabb) -> bool {
        (0..3).all(|i| self.min[i] <= o.max[i] && o.min[i] <= self.max[i])
    }

    pub fn size(&self) -> Vector3<f64> {
        self.max - self.min
    }
}

/// A block map: bounds and obstacles.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    pub bounds: Aabb,
    pub blocks: Vec<Aabb>,
}

impl World {
    /// Distance from `p` to the nearest obstacle surface *or* bound face: the clearance of
    /// DESIGN §5. Zero (or less meaningfully, 0) when `p` is inside a block or outside the bounds.
    pub fn clearance(&self, p: &Vector3<f64>) -> f64 {
        if !self.bounds.contains(p) {
            return 0.0;
        }
        let mut c = self.bounds.depth(p);
        for b in &self.blocks {
            c = c.min(b.distance(p));
            if c == 0.0 {
                break;
            }
        }
        c
    }

    /// Clearance to the blocks only (ignoring the bounds).
    pub fn block_clearance(&self, p: &Vector3<f64>) -> f64 {
        self.blocks
            .iter()
            .map(|b| b.distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// The surface a body at `p` would come to rest on: the highest block top under `p` (x, y
    /// within the block's footprint) that is not above `p`, or the floor of the bounds; with the
    /// index of that block (`None`: the floor).
    pub fn support_below(&self, p: &Vector3<f64>) -> (f64, Option<usize>) {
        let mut z = self.bounds.min.z;
        let mut which = None;
        for (i, b) in self.blocks.iter().enumerate() {
            let over = p.x >= b.min.x && p.x <= b.max.x && p.y >= b.min.y && p.y <= b.max.y;
            if over && b.max.z <= p.z && b.max.z > z {
                z = b.max.z;
                which = Some(i);
            }
        }
        (z, which)
    }

    /// z of [`World::support_below`].
    pub fn surface_below(&self, p: &Vector3<f64>) -> f64 {
        self.support_below(p).0
    }

    /// What a vehicle *measured* at `p` stands on or would land on: [`World::support_below`]
    /// probed `probe` metres above `p`, never below `floor`; with the supporting block's index
    /// (`None`: the floor).
    ///
    /// Why the probe: a vehicle resting on a block top is measured (mocap noise) a millimetre
    /// below the top as often as above it, and [`World::support_below`] of a point just under a
    /// top is the surface under the block. Why `floor`: the ground where no block is may lie above
    /// the bounds' bottom (a floor the vehicle was placed on); a block top lower than it is
    /// buried and supports nothing.
    pub fn support_under(&self, p: &Vector3<f64>, floor: f64, probe: f64) -> (f64, Option<usize>) {
        let (z, block) = self.support_below(&(p + Vector3::new(0.0, 0.0, probe)));
        if z >= floor {
            (z, block)
        } else {
            (floor, None)
        }
    }

    /// Clearance to the blocks other than `skip`.
    pub fn block_clearance_except(&self, p: &Vector3<f64>, skip: Option<usize>) -> f64 {
        self.blocks
            .iter()
            .enumerate()
            .filter(|(i, _)| Some(*i) != skip)
            .map(|(_, b)| b.distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// The block tops above the floor as resting surfaces for the simulator, so that landing
    /// on a block and on the floor beside it are both modelled.
    pub fn platforms(&self) -> Vec<qp_sitl::dynamics::Platform> {
        self.blocks
            .iter()
            .filter(|b| b.max.z > self.bounds.min.z)
            .map(|b| qp_sitl::dynamics::Platform {
                min: [b.min.x, b.min.y],
                max: [b.max.x, b.max.y],
                z: b.max.z,
            })
            .collect()
    }

    /// True when `p` is inside the bounds and at least `r` from every block and bound face.
    pub fn is_free(&self, p: &Vector3<f64>, r: f64) -> bool {
        self.clearance(p) >= r
    }

    /// Minimum clearance along the segment `a → b`, sampled at most `step` apart.
    pub fn segment_clearance(&self, a: &Vector3<f64>, b: &Vector3<f64>, step: f64) -> f64 {
        let n = (((b - a).norm() / step).ceil() as usize).max(1);
        (0..=n)
            .map(|i| self.clearance(&(a + (b - a) * (i as f64 / n as f64))))
            .fold(f64::INFINITY, f64::min)
    }
}

/// Distance from `p` to the segment `a`–`b`, m (to `a` when the segment has no length).
pub fn point_segment_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let s = if l2 > 0.0 {
        ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * s)).norm()
}

/// Length of the polyline through `points`, m (0 for fewer than two points).
pub fn polyline_length(points: &[Vector3<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances() {
        let b = Aabb::from_extents([0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        assert_eq!(b.distance(&Vector3::new(0.5, 0.5, 0.5)), 0.0);
        assert!((b.distance(&Vector3::new(2.0, 0.5, 0.5)) - 1.0).abs() < 1e-12);
        assert!((b.distance(&Vector3::new(2.0, 2.0, 0.5)) - 2f64.sqrt()).abs() < 1e-12);
        assert!((b.depth(&Vector3::new(0.2, 0.5, 0.5)) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn support_is_the_highest_top_not_above() {
        let w = World {
            bounds: Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 5.0]),
            blocks: vec![
                Aabb::from_extents([2.0, 4.0, 2.0, 4.0, 0.0, 1.0]),
                Aabb::from_extents([2.0, 4.0, 2.0, 4.0, 3.0, 5.0]),
            ],
        };
        assert_eq!(
            w.support_below(&Vector3::new(3.0, 3.0, 2.0)),
            (1.0, Some(0))
        );
        assert_eq!(w.support_below(&Vector3::new(3.0, 3.0, 0.5)), (0.0, None));
        assert_eq!(w.support_below(&Vector3::new(8.0, 8.0, 2.0)), (0.0, None));
        assert!(w.block_clearance_except(&Vector3::new(3.0, 3.0, 1.0), Some(0)) >= 2.0);
        // Measured a millimetre under the top, a vehicle still stands on it; a floor above the
        // bottom of the bounds buries lower tops.
        let on_top = Vector3::new(3.0, 3.0, 0.999);
        assert_eq!(w.support_below(&on_top), (0.0, None));
        assert_eq!(w.support_under(&on_top, 0.0, 0.03), (1.0, Some(0)));
        assert_eq!(w.support_under(&on_top, 1.5, 0.03), (1.5, None));
        assert_eq!(w.platforms().len(), 2);
    }

    #[test]
    fn clearance_counts_bounds_and_blocks() {
        let w = World {
            bounds: Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]),
            blocks: vec![Aabb::from_extents([4.0, 5.0, 0.0, 10.0, 0.0, 3.0])],
        };
        assert!((w.clearance(&Vector3::new(3.0, 5.0, 1.5)) - 1.0).abs() < 1e-12);
        assert!((w.clearance(&Vector3::new(1.0, 5.0, 0.2)) - 0.2).abs() < 1e-12);
        assert_eq!(w.clearance(&Vector3::new(-1.0, 5.0, 1.5)), 0.0);
        assert_eq!(w.clearance(&Vector3::new(4.5, 5.0, 1.5)), 0.0);
    }
}
