//! Downwash-aware separation, as Crazyswarm's ellipsoids measure it: the distance between two
//! vehicles' centres with the vertical difference divided by [`VERTICAL_SCALE`] (a CrazyFlie's
//! downwash reaches further below it than its rotors reach sideways).
//!
//! Why it exists: the mission check (starts and goals apart), the planner's conflict test
//! (moves of two vehicles over one time step) and the final check of the fitted trajectories
//! (every 10 ms sample) must measure separation the same way; this is that one way.

use crate::trajectory::Trajectory;
use nalgebra::Vector3;

/// Vertical differences count divided by this (Crazyswarm's ellipsoid radii 0.12 m / 0.3 m).
pub const VERTICAL_SCALE: f64 = 2.5;

/// The sampling step of the final separation check of planned trajectories (s).
pub const SAMPLE_S: f64 = 0.01;

/// The downwash-aware length of a difference vector `d` (m).
#[inline]
pub fn scaled_norm(d: &Vector3<f64>) -> f64 {
    let z = d.z / VERTICAL_SCALE;
    (d.x * d.x + d.y * d.y + z * z).sqrt()
}

/// The downwash-aware separation of two vehicles at `a` and `b` (m).
#[inline]
pub fn separation(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    scaled_norm(&(a - b))
}

/// Two vehicles moving at constant velocity over one step, `a0 → a1` and `b0 → b1`: their
/// separation at the step's start and its minimum over the step (exact: the relative position
/// is linear in time, so its scaled squared length is a quadratic).
pub fn step_separation(
    a0: &Vector3<f64>,
    a1: &Vector3<f64>,
    b0: &Vector3<f64>,
    b1: &Vector3<f64>,
) -> (f64, f64) {
    let s = |v: Vector3<f64>| Vector3::new(v.x, v.y, v.z / VERTICAL_SCALE);
    let r0 = s(a0 - b0);
    let dr = s((a1 - a0) - (b1 - b0));
    let d0 = r0.norm();
    let q = dr.norm_squared();
    let u = if q > 0.0 {
        (-r0.dot(&dr) / q).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (d0, (r0 + dr * u).norm().min(d0))
}

/// The planner's conflict test for two moves over one step: they conflict when the vehicles
/// come closer than `required` at any instant of the step — except that two vehicles already
/// closer than `required` at the step's start (starts may be as close as the mission's
/// separation) only conflict if they come closer still, and two vehicles both arriving at their
/// own goals may end as close as those goals are (checked ≥ the separation when the mission
/// loads). So every plan keeps each pair at least min(`required`, its starts' and goals'
/// separations) apart at every instant of the piecewise-linear motion.
pub fn moves_conflict(
    a: (&Vector3<f64>, &Vector3<f64>),
    b: (&Vector3<f64>, &Vector3<f64>),
    goals: (&Vector3<f64>, &Vector3<f64>),
    required: f64,
) -> bool {
    let (d0, dmin) = step_separation(a.0, a.1, b.0, b.1);
    let mut thr = required.min(d0);
    if a.1 == goals.0 && b.1 == goals.1 {
        thr = thr.min(separation(goals.0, goals.1));
    }
    dmin < thr - 1e-9
}

/// The closest approach of two planned trajectories over their common span and after it (each
/// holds its end): (separation, time), sampled every [`SAMPLE_S`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    pub separation: f64,
    pub time: f64,
    /// The pair (indices into the trajectories checked).
    pub pair: (usize, usize),
}

/// The positions of `traj` at every sample `k · SAMPLE_S`, k = 0..=samples: exactly
/// [`Trajectory::position`] at each (the same piece and the same local time), found by walking
/// the pieces in order instead of a search per sample.
pub fn sample_positions(traj: &Trajectory, samples: usize) -> Vec<Vector3<f64>> {
    let segs = traj.segments();
    let knots = traj.knot_times();
    let end = traj.duration();
    let last = traj.waypoints().last().copied();
    let mut i = 0;
    (0..=samples)
        .map(|k| {
            let t = k as f64 * SAMPLE_S;
            if segs.is_empty() || t <= 0.0 {
                return traj.waypoints()[0];
            }
            if t > end {
                return last.expect("a trajectory has a waypoint");
            }
            // `Trajectory::segment_index`: the first piece whose end knot is after t (the last
            // piece at its end time); t only grows, so i only moves forward.
            while i + 1 < segs.len() && knots[i + 1] <= t {
                i += 1;
            }
            segs[i].position(t - segs[i].start_time())
        })
        .collect()
}

/// How many samples cover all of `trajs` (the longest, then one more so the holds are seen).
pub fn sample_count(trajs: &[&Trajectory]) -> usize {
    let t = trajs.iter().map(|t| t.duration()).fold(0.0, f64::max);
    (t / SAMPLE_S).ceil() as usize + 1
}

/// Samples per window of a [`Track`]'s bounding boxes (0.64 s).
pub const WINDOW: usize = 64;

/// One vehicle's 10 ms samples ([`sample_positions`]) and the bounding box of each run of
/// [`WINDOW`] of them: the broad phase of the pair check. Two vehicles whose boxes over a
/// window are at least `d` apart (downwash-aware) are at least `d` apart at each of its
/// samples, so the pair check skips that window unless `d` could beat what it looks for.
#[derive(Debug, Clone)]
pub struct Track {
    pub samples: Vec<Vector3<f64>>,
    boxes: Vec<(Vector3<f64>, Vector3<f64>)>,
}

impl Track {
    pub fn new(samples: Vec<Vector3<f64>>) -> Self {
        let boxes = samples
            .chunks(WINDOW)
            .map(|w| {
                w.iter()
                    .fold((w[0], w[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)))
            })
            .collect();
        Track { samples, boxes }
    }

    /// [`sample_positions`] of `traj`, with its boxes.
    pub fn of(traj: &Trajectory, samples: usize) -> Self {
        Track::new(sample_positions(traj, samples))
    }
}

/// A lower bound of [`separation`] between any point of box `a` and any point of box `b`, in
/// floating point too: each axis gap g = max(0, a.lo − b.hi, b.lo − a.hi) is at most the
/// rounded |p − q| on that axis for p in `a`, q in `b` (the rounded subtraction is monotone),
/// and [`scaled_norm`] is built of monotone rounded operations (squares of non-negative
/// numbers, a division by a constant, sums, a square root), so scaled_norm(g) ≤
/// separation(p, q) as computed.
#[inline]
fn box_separation(a: &(Vector3<f64>, Vector3<f64>), b: &(Vector3<f64>, Vector3<f64>)) -> f64 {
    let gap = |alo: f64, ahi: f64, blo: f64, bhi: f64| (alo - bhi).max(blo - ahi).max(0.0);
    scaled_norm(&Vector3::new(
        gap(a.0.x, a.1.x, b.0.x, b.1.x),
        gap(a.0.y, a.1.y, b.0.y, b.1.y),
        gap(a.0.z, a.1.z, b.0.z, b.1.z),
    ))
}

/// Whether vehicle `i` keeps at least `required` from every other at every sample of `tracks`
/// (all the same length): the repair's verdict, stopping at the first sample closer than
/// `required` and skipping every window whose boxes are already `required` apart.
pub fn clear_of(tracks: &[Track], i: usize, required: f64) -> bool {
    let a = &tracks[i];
    tracks.iter().enumerate().all(|(j, b)| {
        j == i
            || a.boxes
                .iter()
                .zip(&b.boxes)
                .enumerate()
                .all(|(w, (ba, bb))| {
                    box_separation(ba, bb) >= required || {
                        let k0 = w * WINDOW;
                        a.samples[k0..]
                            .iter()
                            .zip(&b.samples[k0..])
                            .take(WINDOW)
                            .all(|(p, q)| separation(p, q) >= required)
                    }
                })
    })
}

/// The closest approach over all pairs of `tracks` (all the same length): every pair, every
/// sample, as a scan of the pairs in order (i < j) and of each pair's samples in time order
/// keeping the first strictly smaller separation would find it — the same value, pair and
/// time — except that a window whose boxes are at least the best found so far apart cannot
/// hold a strictly smaller one and is skipped. `None` with fewer than two vehicles.
pub fn closest(tracks: &[Track]) -> Option<Closest> {
    let mut best: Option<Closest> = None;
    let mut d_best = f64::INFINITY;
    for i in 0..tracks.len() {
        for j in i + 1..tracks.len() {
            let (a, b) = (&tracks[i], &tracks[j]);
            if best.is_none() {
                best = Some(Closest {
                    separation: f64::INFINITY,
                    time: 0.0,
                    pair: (i, j),
                });
            }
            for (w, (ba, bb)) in a.boxes.iter().zip(&b.boxes).enumerate() {
                if box_separation(ba, bb) >= d_best {
                    continue;
                }
                let k0 = w * WINDOW;
                for (k, (p, q)) in a.samples[k0..]
                    .iter()
                    .zip(&b.samples[k0..])
                    .take(WINDOW)
                    .enumerate()
                {
                    let d = separation(p, q);
                    if d < d_best {
                        d_best = d;
                        best = Some(Closest {
                            separation: d,
                            time: (k0 + k) as f64 * SAMPLE_S,
                            pair: (i, j),
                        });
                    }
                }
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertical_counts_divided_by_2_5() {
        let a = Vector3::new(0.0, 0.0, 0.0);
        assert!((separation(&a, &Vector3::new(0.0, 0.0, 0.75)) - 0.3).abs() < 1e-12);
        assert!((separation(&a, &Vector3::new(0.3, 0.0, 0.0)) - 0.3).abs() < 1e-12);
        assert!((separation(&a, &Vector3::new(0.3, 0.4, 0.0)) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn step_minimum_is_exact() {
        // A swap along x: they meet halfway.
        let (a0, a1) = (Vector3::new(0.0, 0.0, 1.0), Vector3::new(1.0, 0.0, 1.0));
        let (d0, dmin) = step_separation(&a0, &a1, &a1, &a0);
        assert!((d0 - 1.0).abs() < 1e-12 && dmin.abs() < 1e-12);
        // Crossing diagonals, one 0.5 m above the other: closest at the middle, 0.2 scaled.
        let (a0, a1) = (Vector3::new(0.0, -1.0, 1.0), Vector3::new(1.0, 1.0, 1.0));
        let (b0, b1) = (Vector3::new(0.0, 1.0, 1.5), Vector3::new(1.0, -1.0, 1.5));
        let (_, dmin) = step_separation(&a0, &a1, &b0, &b1);
        assert!((dmin - 0.2).abs() < 1e-12, "{dmin}");
        // Sampled brute force agrees on a generic pair.
        let (p0, p1) = (Vector3::new(0.1, 0.3, 1.0), Vector3::new(0.9, -0.2, 1.4));
        let (q0, q1) = (Vector3::new(0.7, -0.1, 1.2), Vector3::new(0.0, 0.4, 0.9));
        let brute = (0..=10000)
            .map(|k| {
                let s = k as f64 / 10000.0;
                separation(&(p0 + (p1 - p0) * s), &(q0 + (q1 - q0) * s))
            })
            .fold(f64::INFINITY, f64::min);
        let (_, dmin) = step_separation(&p0, &p1, &q0, &q1);
        assert!(
            dmin <= brute + 1e-12 && brute - dmin < 1e-6,
            "{dmin} {brute}"
        );
    }

    #[test]
    fn conflict_test_uses_the_ellipsoid_not_the_cell() {
        let g = Vector3::new(100.0, 0.0, 0.0);
        let a = Vector3::new(0.0, 0.0, 1.0);
        // 0.5 m apart vertically is 0.2 m downwash-aware: a conflict at 0.3 m...
        let above = Vector3::new(0.0, 0.0, 1.5);
        // (already that close: only coming closer would conflict)
        assert!(!moves_conflict((&a, &a), (&above, &above), (&g, &g), 0.3));
        let b = Vector3::new(0.0, 0.0, 2.5);
        assert!(moves_conflict((&a, &a), (&b, &above), (&g, &g), 0.3));
        // ...but 0.5 m apart sideways is not.
        let side = Vector3::new(0.5, 0.0, 1.0);
        let far = Vector3::new(1.5, 0.0, 1.0);
        assert!(!moves_conflict((&a, &a), (&far, &side), (&g, &g), 0.3));
        // Two vehicles arriving at goals 0.35 m apart may end there under a 0.5 m requirement.
        let (ga, gb) = (Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.35, 0.0, 1.0));
        let from = Vector3::new(1.0, 0.0, 1.0);
        assert!(!moves_conflict((&ga, &ga), (&from, &gb), (&ga, &gb), 0.5));
        assert!(moves_conflict((&ga, &ga), (&from, &gb), (&ga, &g), 0.5));
    }
}
