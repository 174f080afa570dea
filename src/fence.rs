//! Geofences in the map frame: inclusion and exclusion zones (polygons and circles, ENU metres,
//! from the floor to the ceiling), their validation, and their conservative rasterisation into
//! the planner's world.
//!
//! Why it exists: a GCS draws a no-fly zone or a flight boundary (MAVLink's
//! `MAV_MISSION_TYPE_FENCE`: `NAV_FENCE_POLYGON_VERTEX_*` and `NAV_FENCE_CIRCLE_*` items,
//! decoded into this by [`crate::gcs::mission_items::fence_from_items`]). The planner knows only
//! axis-aligned blocks ([`crate::world::World`]) and their voxel grid
//! ([`crate::occupancy::OccupancyGrid`]); rather than a second collision mechanism, the space a
//! fence forbids is covered by blocks ([`Fence::forbidden_boxes`]): every cell of an xy raster
//! that *touches* the forbidden space (closed tests, so rounding can only block more) becomes
//! part of a floor-to-ceiling box, and those boxes join the world's blocks — the grid marks them
//! with [`OccupancyGrid::mark_block`](crate::occupancy::OccupancyGrid::mark_block), inflated by
//! the robot radius + margin like any block, and every exact segment and clearance check sees
//! them. The cover contains the forbidden space, so a path clear of the cover is clear of the
//! fence; it over-approximates it by at most one raster cell.
//!
//! Semantics (PX4's `Geofence::isInsidePolygonOrCircle`): a point is allowed when it is outside
//! every exclusion zone and — if there is any inclusion zone — inside at least one of them.
//! Altitude is not fenced (zones are floor to ceiling).

use crate::world::{Aabb, World};
use nalgebra::Vector3;

/// Whether a zone keeps the vehicle in or out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZoneKind {
    /// The vehicle must stay inside (one of the inclusion zones).
    Inclusion,
    /// The vehicle must stay outside.
    Exclusion,
}

/// A zone's footprint, ENU metres (x east, y north).
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A simple polygon, vertices in order (either orientation), ≥ 3.
    Polygon(Vec<[f64; 2]>),
    Circle {
        center: [f64; 2],
        radius: f64,
    },
}

/// One fence zone.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    pub kind: ZoneKind,
    pub shape: Shape,
}

/// A whole fence (empty: no constraint).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Fence {
    pub zones: Vec<Zone>,
}

/// Why a zone is not a valid fence.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ZoneError {
    #[error("a polygon needs at least 3 vertices, this one has {0}")]
    TooFewVertices(usize),
    #[error("vertex {0} is not finite")]
    NotFinite(usize),
    #[error("vertex {0} repeats the vertex before it")]
    RepeatedVertex(usize),
    #[error("edges {0} and {1} cross: the polygon intersects itself (vertices out of order?)")]
    SelfIntersecting(usize, usize),
    #[error("the polygon has no area")]
    NoArea,
    #[error("circle radius {0} m is not positive and finite")]
    BadRadius(f64),
    #[error("circle centre is not finite")]
    CentreNotFinite,
}

/// The raster of [`Fence::forbidden_boxes`] has at most this many cells per axis (a coarser
/// cell on larger maps; the cover stays conservative).
pub const MAX_RASTER_CELLS: usize = 512;

/// Slack of the closed raster tests, m: rounding can only block more.
const EPS: f64 = 1e-9;

type P2 = [f64; 2];

fn sub(a: P2, b: P2) -> P2 {
    [a[0] - b[0], a[1] - b[1]]
}

fn cross(a: P2, b: P2) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn dist(a: P2, b: P2) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Distance from `p` to the segment `a → b`.
fn point_segment(p: P2, a: P2, b: P2) -> f64 {
    let ab = sub(b, a);
    let l2 = ab[0] * ab[0] + ab[1] * ab[1];
    let s = if l2 > 0.0 {
        (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, [a[0] + ab[0] * s, a[1] + ab[1] * s])
}

/// Whether the closed segments `a–b` and `c–d` share a point.
fn segments_intersect(a: P2, b: P2, c: P2, d: P2) -> bool {
    let d1 = cross(sub(b, a), sub(c, a));
    let d2 = cross(sub(b, a), sub(d, a));
    let d3 = cross(sub(d, c), sub(a, c));
    let d4 = cross(sub(d, c), sub(b, c));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    let on = |p: P2, q: P2, r: P2| {
        // r on segment p–q, given collinear.
        r[0] >= p[0].min(q[0])
            && r[0] <= p[0].max(q[0])
            && r[1] >= p[1].min(q[1])
            && r[1] <= p[1].max(q[1])
    };
    (d1 == 0.0 && on(a, b, c))
        || (d2 == 0.0 && on(a, b, d))
        || (d3 == 0.0 && on(c, d, a))
        || (d4 == 0.0 && on(c, d, b))
}

/// Whether the closed segment `a → b` meets the closed rectangle `[lo, hi]` (Liang–Barsky).
fn segment_meets_rect(a: P2, b: P2, lo: P2, hi: P2) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let d = sub(b, a);
    for i in 0..2 {
        if d[i] == 0.0 {
            if a[i] < lo[i] || a[i] > hi[i] {
                return false;
            }
        } else {
            let (mut ta, mut tb) = ((lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

/// Even-odd point in polygon (points on an edge may go either way; callers that need a closed
/// answer test the edges too).
fn in_polygon(p: P2, v: &[P2]) -> bool {
    let mut inside = false;
    let mut j = v.len() - 1;
    for i in 0..v.len() {
        let (a, b) = (v[i], v[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

fn edges(v: &[P2]) -> impl Iterator<Item = (P2, P2)> + '_ {
    (0..v.len()).map(move |i| (v[i], v[(i + 1) % v.len()]))
}

impl Zone {
    /// A zone as it is drawn, checked: a polygon of ≥ 3 finite, distinct consecutive
    /// vertices that does not intersect itself and has an area; a circle with a finite centre
    /// and a positive finite radius.
    pub fn new(kind: ZoneKind, shape: Shape) -> Result<Zone, ZoneError> {
        match &shape {
            Shape::Polygon(v) => check_polygon(v)?,
            Shape::Circle { center, radius } => {
                if !center.iter().all(|x| x.is_finite()) {
                    return Err(ZoneError::CentreNotFinite);
                }
                if !(radius.is_finite() && *radius > 0.0) {
                    return Err(ZoneError::BadRadius(*radius));
                }
            }
        }
        Ok(Zone { kind, shape })
    }

    /// Whether `p` is inside the zone's footprint (the boundary counts as inside).
    pub fn contains(&self, p: P2) -> bool {
        match &self.shape {
            Shape::Polygon(v) => {
                in_polygon(p, v) || edges(v).any(|(a, b)| point_segment(p, a, b) == 0.0)
            }
            Shape::Circle { center, radius } => dist(p, *center) <= *radius,
        }
    }

    /// Distance from `p` to the zone's boundary.
    pub fn boundary_distance(&self, p: P2) -> f64 {
        match &self.shape {
            Shape::Polygon(v) => edges(v)
                .map(|(a, b)| point_segment(p, a, b))
                .fold(f64::INFINITY, f64::min),
            Shape::Circle { center, radius } => (dist(p, *center) - radius).abs(),
        }
    }

    /// Distance from `p` to the footprint (0 inside).
    pub fn distance(&self, p: P2) -> f64 {
        if self.contains(p) {
            0.0
        } else {
            self.boundary_distance(p)
        }
    }

    /// How deep `p` is inside the footprint (0 outside).
    pub fn depth(&self, p: P2) -> f64 {
        if self.contains(p) {
            self.boundary_distance(p)
        } else {
            0.0
        }
    }

    /// Whether the closed rectangle `[lo, hi]` meets the footprint.
    fn meets_rect(&self, lo: P2, hi: P2) -> bool {
        let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        match &self.shape {
            Shape::Polygon(v) => {
                in_polygon(c, v) || edges(v).any(|(a, b)| segment_meets_rect(a, b, lo, hi))
            }
            Shape::Circle { center, radius } => {
                let q = [center[0].clamp(lo[0], hi[0]), center[1].clamp(lo[1], hi[1])];
                dist(q, *center) <= *radius
            }
        }
    }

    /// Whether the closed rectangle `[lo, hi]` lies inside the footprint, away from its
    /// boundary (touching the boundary counts as not inside: conservative for inclusions).
    fn holds_rect(&self, lo: P2, hi: P2) -> bool {
        let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        match &self.shape {
            Shape::Polygon(v) => {
                in_polygon(c, v) && !edges(v).any(|(a, b)| segment_meets_rect(a, b, lo, hi))
            }
            Shape::Circle { center, radius } => {
                let far = [
                    (center[0] - lo[0]).abs().max((center[0] - hi[0]).abs()),
                    (center[1] - lo[1]).abs().max((center[1] - hi[1]).abs()),
                ];
                far[0].hypot(far[1]) < *radius
            }
        }
    }

    /// The footprint's bounding rectangle.
    fn bbox(&self) -> (P2, P2) {
        match &self.shape {
            Shape::Polygon(v) => {
                let mut lo = [f64::INFINITY; 2];
                let mut hi = [f64::NEG_INFINITY; 2];
                for p in v {
                    for i in 0..2 {
                        lo[i] = lo[i].min(p[i]);
                        hi[i] = hi[i].max(p[i]);
                    }
                }
                (lo, hi)
            }
            Shape::Circle { center, radius } => (
                [center[0] - radius, center[1] - radius],
                [center[0] + radius, center[1] + radius],
            ),
        }
    }
}

fn check_polygon(v: &[P2]) -> Result<(), ZoneError> {
    let n = v.len();
    if n < 3 {
        return Err(ZoneError::TooFewVertices(n));
    }
    if let Some(i) = v.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
        return Err(ZoneError::NotFinite(i));
    }
    for i in 0..n {
        if dist(v[i], v[(i + n - 1) % n]) < 1e-6 {
            return Err(ZoneError::RepeatedVertex(i));
        }
    }
    // Non-adjacent edges must not meet (adjacent ones share exactly their common vertex,
    // unless they fold back onto each other, which makes the polygon degenerate).
    for i in 0..n {
        for j in i + 1..n {
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            let (a, b) = (v[i], v[(i + 1) % n]);
            let (c, d) = (v[j], v[(j + 1) % n]);
            if adjacent {
                // Folding back: collinear and overlapping beyond the shared vertex.
                let (shared, p, q) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                let (u, w) = (sub(p, shared), sub(q, shared));
                if cross(u, w).abs() < 1e-12 && u[0] * w[0] + u[1] * w[1] > 0.0 {
                    return Err(ZoneError::SelfIntersecting(i, j));
                }
                continue;
            }
            if segments_intersect(a, b, c, d) {
                return Err(ZoneError::SelfIntersecting(i, j));
            }
        }
    }
    let area2: f64 = edges(v).map(|(a, b)| cross(a, b)).sum();
    if area2.abs() < 1e-9 {
        return Err(ZoneError::NoArea);
    }
    Ok(())
}

impl Fence {
    pub fn is_empty(&self) -> bool {
        self.zones.is_empty()
    }

    fn has_inclusion(&self) -> bool {
        self.zones.iter().any(|z| z.kind == ZoneKind::Inclusion)
    }

    /// Whether the fence allows `p` (PX4's rule, module doc).
    pub fn allows(&self, p: P2) -> bool {
        let outside_exclusions = self
            .zones
            .iter()
            .filter(|z| z.kind == ZoneKind::Exclusion)
            .all(|z| !z.contains(p));
        let inside_inclusion = !self.has_inclusion()
            || self
                .zones
                .iter()
                .filter(|z| z.kind == ZoneKind::Inclusion)
                .any(|z| z.contains(p));
        outside_exclusions && inside_inclusion
    }

    /// A lower bound of the horizontal distance from `p` to the space the fence forbids (0
    /// inside it; ∞ for an empty fence): the nearest exclusion, and how deep `p` is in the
    /// inclusion it is deepest in.
    pub fn clearance(&self, p: P2) -> f64 {
        let mut c = f64::INFINITY;
        let mut deepest: Option<f64> = None;
        for z in &self.zones {
            match z.kind {
                ZoneKind::Exclusion => c = c.min(z.distance(p)),
                ZoneKind::Inclusion => {
                    let d = z.depth(p);
                    deepest = Some(deepest.map_or(d, |x: f64| x.max(d)));
                }
            }
        }
        deepest.map_or(c, |d| c.min(d))
    }

    /// Whether `p` keeps `need` horizontally from what the fence forbids (`clearance(p) ≥
    /// need`), a zone's bounding rectangle ruling it in or out before its edges are visited —
    /// the check the control loop runs on every sample of what is still to be flown.
    pub fn keeps(&self, p: P2, need: f64) -> bool {
        let gap = |lo: P2, hi: P2| {
            let dx = (lo[0] - p[0]).max(p[0] - hi[0]).max(0.0);
            let dy = (lo[1] - p[1]).max(p[1] - hi[1]).max(0.0);
            dx.hypot(dy)
        };
        for z in self.zones.iter().filter(|z| z.kind == ZoneKind::Exclusion) {
            let (lo, hi) = z.bbox();
            if gap(lo, hi) < need && z.distance(p) < need {
                return false;
            }
        }
        if !self.has_inclusion() {
            return true;
        }
        // Deep enough in an inclusion means at least as deep in its bounding rectangle.
        self.zones
            .iter()
            .filter(|z| z.kind == ZoneKind::Inclusion)
            .any(|z| {
                let (lo, hi) = z.bbox();
                let inner = (p[0] - lo[0])
                    .min(hi[0] - p[0])
                    .min(p[1] - lo[1])
                    .min(hi[1] - p[1]);
                inner >= need && z.depth(p) >= need
            })
    }

    /// Whether the closed rectangle `[lo, hi]` meets the space the fence forbids.
    fn forbids_rect(&self, lo: P2, hi: P2) -> bool {
        let (lo, hi) = ([lo[0] - EPS, lo[1] - EPS], [hi[0] + EPS, hi[1] + EPS]);
        let excluded = self
            .zones
            .iter()
            .filter(|z| z.kind == ZoneKind::Exclusion)
            .any(|z| {
                let (zl, zh) = z.bbox();
                zl[0] <= hi[0]
                    && lo[0] <= zh[0]
                    && zl[1] <= hi[1]
                    && lo[1] <= zh[1]
                    && z.meets_rect(lo, hi)
            });
        excluded
            || (self.has_inclusion()
                && !self
                    .zones
                    .iter()
                    .filter(|z| z.kind == ZoneKind::Inclusion)
                    .any(|z| z.holds_rect(lo, hi)))
    }

    /// Floor-to-ceiling boxes inside `bounds` that cover every point the fence forbids there:
    /// the cells of an xy raster over `bounds` (cells of `cell` metres, aligned to the bounds'
    /// minimum corner — pass the planning grid's resolution — and at most
    /// [`MAX_RASTER_CELLS`] per axis) that touch the forbidden space, merged along x into
    /// runs and along y into boxes. Empty for an empty fence.
    pub fn forbidden_boxes(&self, bounds: &Aabb, cell: [f64; 2]) -> Vec<Aabb> {
        if self.is_empty() {
            return Vec::new();
        }
        let size = bounds.size();
        let mut h = [0.0; 2];
        let mut n = [0usize; 2];
        for a in 0..2 {
            let c = if cell[a].is_finite() && cell[a] > 0.0 {
                cell[a]
            } else {
                size[a]
            };
            h[a] = c.max(size[a] / MAX_RASTER_CELLS as f64);
            n[a] = ((size[a] / h[a] - 1e-9).ceil().max(1.0)) as usize;
        }
        let (z0, z1) = (bounds.min.z - 1.0, bounds.max.z + 1.0);
        let x_at = |i: usize| bounds.min.x + i as f64 * h[0];
        let y_at = |j: usize| bounds.min.y + j as f64 * h[1];
        let mut out = Vec::new();
        // Boxes still growing along y: (run start, run end, first row).
        let mut open: Vec<(usize, usize, usize)> = Vec::new();
        for j in 0..=n[1] {
            let mut runs = Vec::new();
            if j < n[1] {
                let mut i = 0;
                while i < n[0] {
                    let forbidden = |i: usize| {
                        self.forbids_rect([x_at(i), y_at(j)], [x_at(i + 1), y_at(j + 1)])
                    };
                    if forbidden(i) {
                        let start = i;
                        while i < n[0] && forbidden(i) {
                            i += 1;
                        }
                        runs.push((start, i));
                    } else {
                        i += 1;
                    }
                }
            }
            let mut still = Vec::new();
            for (a, b, first) in open.drain(..) {
                if let Some(k) = runs.iter().position(|r| *r == (a, b)) {
                    runs.remove(k);
                    still.push((a, b, first));
                } else {
                    out.push(Aabb {
                        min: Vector3::new(x_at(a), y_at(first), z0),
                        max: Vector3::new(x_at(b), y_at(j), z1),
                    });
                }
            }
            still.extend(runs.into_iter().map(|(a, b)| (a, b, j)));
            open = still;
        }
        out
    }

    /// `world` with the fence's cover ([`Fence::forbidden_boxes`] at `cell`) added to its
    /// blocks; returns the boxes added.
    pub fn apply(&self, world: &mut World, cell: [f64; 2]) -> Vec<Aabb> {
        let boxes = self.forbidden_boxes(&world.bounds, cell);
        world.blocks.extend(boxes.iter().copied());
        boxes
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::occupancy::OccupancyGrid;

    fn square(kind: ZoneKind, lo: P2, hi: P2) -> Zone {
        Zone::new(
            kind,
            Shape::Polygon(vec![lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]]),
        )
        .unwrap()
    }

    fn bounds() -> Aabb {
        Aabb::from_extents([0.0, 10.0, 0.0, 8.0, 0.0, 3.0])
    }

    #[test]
    fn point_in_polygon_and_circle() {
        // A concave "L": the notch is outside.
        let l = Zone::new(
            ZoneKind::Exclusion,
            Shape::Polygon(vec![
                [0.0, 0.0],
                [4.0, 0.0],
                [4.0, 1.0],
                [1.0, 1.0],
                [1.0, 4.0],
                [0.0, 4.0],
            ]),
        )
        .unwrap();
        assert!(l.contains([0.5, 3.0]));
        assert!(l.contains([3.0, 0.5]));
        assert!(!l.contains([3.0, 3.0]));
        assert!(l.contains([4.0, 0.5]), "the boundary is inside");
        assert!((l.distance([3.0, 3.0]) - 2.0).abs() < 1e-12);
        assert!((l.depth([0.5, 3.0]) - 0.5).abs() < 1e-12);
        let c = Zone::new(
            ZoneKind::Inclusion,
            Shape::Circle {
                center: [5.0, 5.0],
                radius: 2.0,
            },
        )
        .unwrap();
        assert!(c.contains([6.0, 6.0]));
        assert!(!c.contains([7.5, 5.0]));
        assert!((c.depth([5.5, 5.0]) - 1.5).abs() < 1e-12);
    }

    #[test]
    fn invalid_zones_are_refused() {
        let poly = |v: Vec<P2>| Zone::new(ZoneKind::Exclusion, Shape::Polygon(v));
        assert_eq!(
            poly(vec![[0.0, 0.0], [1.0, 0.0]]),
            Err(ZoneError::TooFewVertices(2))
        );
        // A bow tie: the same four corners out of order.
        assert!(matches!(
            poly(vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]),
            Err(ZoneError::SelfIntersecting(..))
        ));
        assert_eq!(
            poly(vec![[0.0, 0.0], [f64::NAN, 0.0], [0.0, 1.0]]),
            Err(ZoneError::NotFinite(1))
        );
        assert_eq!(
            poly(vec![[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
            Err(ZoneError::RepeatedVertex(1))
        );
        assert!(poly(vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]).is_err());
        for r in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(Zone::new(
                ZoneKind::Exclusion,
                Shape::Circle {
                    center: [0.0, 0.0],
                    radius: r
                }
            )
            .is_err());
        }
        // Both orientations are fine.
        assert!(poly(vec![[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]).is_ok());
    }

    #[test]
    fn px4_rule_for_inclusions_and_exclusions() {
        let f = Fence {
            zones: vec![
                square(ZoneKind::Inclusion, [1.0, 1.0], [5.0, 5.0]),
                square(ZoneKind::Inclusion, [4.0, 1.0], [9.0, 3.0]),
                square(ZoneKind::Exclusion, [2.0, 2.0], [3.0, 3.0]),
            ],
        };
        assert!(f.allows([1.5, 1.5]));
        assert!(f.allows([8.0, 2.0]), "inside the second inclusion");
        assert!(!f.allows([8.0, 4.0]), "outside both inclusions");
        assert!(!f.allows([2.5, 2.5]), "in the exclusion");
        assert!((f.clearance([1.5, 4.0]) - 0.5).abs() < 1e-12);
        assert_eq!(f.clearance([8.0, 4.0]), 0.0);
        assert_eq!(Fence::default().clearance([0.0, 0.0]), f64::INFINITY);
        assert!(Fence::default().allows([0.0, 0.0]));
    }

    /// [`Fence::keeps`] (the loop's pruned check) agrees with [`Fence::clearance`] everywhere.
    #[test]
    fn keeps_agrees_with_clearance() {
        let tri = Zone::new(
            ZoneKind::Exclusion,
            Shape::Polygon(vec![[2.0, 6.0], [7.0, 7.5], [3.5, 9.0]]),
        )
        .unwrap();
        let ring = Zone::new(
            ZoneKind::Exclusion,
            Shape::Circle {
                center: [7.0, 3.0],
                radius: 1.2,
            },
        )
        .unwrap();
        let keep_in = Zone::new(
            ZoneKind::Inclusion,
            Shape::Circle {
                center: [5.0, 5.0],
                radius: 4.5,
            },
        )
        .unwrap();
        let fences = [
            Fence {
                zones: vec![tri.clone(), ring.clone()],
            },
            Fence {
                zones: vec![
                    tri,
                    ring,
                    keep_in,
                    square(ZoneKind::Inclusion, [0.0, 0.0], [3.0, 3.0]),
                ],
            },
        ];
        let mut s = 99u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 100_000) as f64 / 100_000.0 * 12.0 - 1.0
        };
        for f in &fences {
            for _ in 0..20_000 {
                let p = [rnd(), rnd()];
                let need = (rnd() + 1.0) / 6.0;
                assert_eq!(f.keeps(p, need), f.clearance(p) >= need, "{p:?} {need}");
            }
        }
    }

    /// Every point closer than the inflation to the forbidden space lies in a cell the grid
    /// does not give as free: the grid built from the world plus the cover is conservative.
    fn assert_conservative(fence: &Fence, res: f64, inflation: f64) {
        let mut world = World {
            bounds: bounds(),
            blocks: Vec::new(),
        };
        let boxes = fence.apply(&mut world, [res, res]);
        assert!(!boxes.is_empty());
        // The cover contains the forbidden space...
        let built = OccupancyGrid::build(&world, Vector3::repeat(res), inflation);
        // ... and marking the boxes on a grid of the bare map gives the same grid.
        let mut marked = OccupancyGrid::build(
            &World {
                bounds: bounds(),
                blocks: Vec::new(),
            },
            Vector3::repeat(res),
            inflation,
        );
        for b in &boxes {
            marked.mark_block(b);
        }
        assert_eq!(marked.free_count(), built.free_count());
        let mut s = 7u64;
        let mut rnd = |scale: f64| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 1_000_000) as f64 / 1_000_000.0 * scale
        };
        let mut near = 0;
        for _ in 0..40_000 {
            let p = Vector3::new(rnd(10.0), rnd(8.0), rnd(3.0));
            let c = fence.clearance([p.x, p.y]);
            if c < inflation {
                near += 1;
                let idx = built.index_of(&p).unwrap();
                assert!(
                    !built.is_free(idx),
                    "{p:?} is {c} m from the fence, in a free cell"
                );
                if c == 0.0 {
                    assert!(
                        boxes.iter().any(|b| b.contains(&p)),
                        "{p:?} forbidden, not covered"
                    );
                }
            }
        }
        assert!(near > 1000, "the test must sample near the fence ({near})");
        // And the cover is tight: a point two cells plus the inflation away stays free.
        let far_free = (0..20_000).any(|_| {
            let p = Vector3::new(rnd(10.0), rnd(8.0), 0.5 + rnd(2.0));
            fence.clearance([p.x, p.y]) > inflation + 2.0 * res * 2f64.sqrt()
                && built.index_of(&p).is_some_and(|i| built.is_free(i))
        });
        assert!(far_free);
    }

    #[test]
    fn rasterisation_is_conservative_for_polygons_circles_and_inclusions() {
        let tri = Zone::new(
            ZoneKind::Exclusion,
            Shape::Polygon(vec![[2.0, 1.0], [7.3, 2.2], [3.1, 6.7]]),
        )
        .unwrap();
        assert_conservative(
            &Fence {
                zones: vec![tri.clone()],
            },
            0.1,
            0.25,
        );
        assert_conservative(&Fence { zones: vec![tri] }, 0.37, 0.2);
        let circle = Zone::new(
            ZoneKind::Exclusion,
            Shape::Circle {
                center: [6.0, 4.0],
                radius: 1.3,
            },
        )
        .unwrap();
        assert_conservative(
            &Fence {
                zones: vec![circle],
            },
            0.1,
            0.3,
        );
        let incl = Zone::new(
            ZoneKind::Inclusion,
            Shape::Polygon(vec![
                [1.0, 1.0],
                [9.0, 1.5],
                [8.0, 7.0],
                [5.0, 4.0],
                [1.5, 7.0],
            ]),
        )
        .unwrap();
        let circle_in = Zone::new(
            ZoneKind::Inclusion,
            Shape::Circle {
                center: [5.0, 6.0],
                radius: 1.5,
            },
        )
        .unwrap();
        assert_conservative(
            &Fence {
                zones: vec![incl, circle_in],
            },
            0.1,
            0.25,
        );
    }

    #[test]
    fn a_rectangle_on_the_raster_is_one_box() {
        let f = Fence {
            zones: vec![square(ZoneKind::Exclusion, [2.05, 3.05], [4.95, 5.95])],
        };
        let boxes = f.forbidden_boxes(&bounds(), [0.1, 0.1]);
        assert_eq!(boxes.len(), 1);
        let b = boxes[0];
        assert!((b.min.x - 2.0).abs() < 1e-9 && (b.max.x - 5.0).abs() < 1e-9);
        assert!((b.min.y - 3.0).abs() < 1e-9 && (b.max.y - 6.0).abs() < 1e-9);
        assert!(b.min.z < 0.0 && b.max.z > 3.0, "floor to ceiling");
    }
}
