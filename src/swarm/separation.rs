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

/// The positions of `traj` at every sample `k · SAMPLE_S`, k = 0..=samples.
pub fn sample_positions(traj: &Trajectory, samples: usize) -> Vec<Vector3<f64>> {
    (0..=samples)
        .map(|k| traj.position(k as f64 * SAMPLE_S))
        .collect()
}

/// How many samples cover all of `trajs` (the longest, then one more so the holds are seen).
pub fn sample_count(trajs: &[&Trajectory]) -> usize {
    let t = trajs.iter().map(|t| t.duration()).fold(0.0, f64::max);
    (t / SAMPLE_S).ceil() as usize + 1
}

/// The closest approach of vehicle `i` to every other over `samples` (from
/// [`sample_positions`], all the same length). `None` with fewer than two vehicles.
pub fn closest_to(samples: &[Vec<Vector3<f64>>], i: usize) -> Option<Closest> {
    let mut best: Option<Closest> = None;
    for j in 0..samples.len() {
        if j == i {
            continue;
        }
        let c = closest_pair(&samples[i], &samples[j], (i.min(j), i.max(j)));
        if best.is_none_or(|b| c.separation < b.separation) {
            best = Some(c);
        }
    }
    best
}

/// The closest approach over all pairs of `samples`.
pub fn closest(samples: &[Vec<Vector3<f64>>]) -> Option<Closest> {
    let mut best: Option<Closest> = None;
    for i in 0..samples.len() {
        for j in i + 1..samples.len() {
            let c = closest_pair(&samples[i], &samples[j], (i, j));
            if best.is_none_or(|b| c.separation < b.separation) {
                best = Some(c);
            }
        }
    }
    best
}

fn closest_pair(a: &[Vector3<f64>], b: &[Vector3<f64>], pair: (usize, usize)) -> Closest {
    let mut best = Closest {
        separation: f64::INFINITY,
        time: 0.0,
        pair,
    };
    for (k, (p, q)) in a.iter().zip(b).enumerate() {
        let d = separation(p, q);
        if d < best.separation {
            best.separation = d;
            best.time = k as f64 * SAMPLE_S;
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
