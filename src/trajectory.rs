//! Minimum-jerk trajectories through waypoints: the smooth reference the position loop tracks.
//!
//! A trajectory is a chain of quintic pieces p_i(t), one per segment between consecutive
//! waypoints, meeting the seed report's 6m constraints (§III): position, velocity and
//! acceleration given at both ends (rest-to-rest by default), every waypoint hit at both ends of
//! its segments, and derivatives 1–4 continuous at interior knots. That C⁴ quintic spline is the
//! exact minimiser of ∫|p'''|² dt for the given waypoints and times.
//!
//! The seed solved this as a dense 6m×6m system. Here ([`solve`]) each piece is written as a
//! quintic Hermite interpolant of (position, velocity, acceleration) at its two ends, so
//! waypoints and continuity of derivatives 0–2 hold by construction; the unknowns are the
//! velocity and acceleration at the m−1 interior knots, and jerk/snap continuity gives a
//! block-tridiagonal system with 2×2 blocks. It is factored once and solved for x, y and z as
//! three right-hand sides in O(m) time and memory. Each piece uses a local, normalised time
//! s = t/T_i ∈ [0, 1], and each knot's unknowns are scaled by a local time scale, so the system
//! is as well conditioned for T_i = 0.01 s as for 100 s.
//!
//! Minimum snap (`--objective snap`, [`Objective::Snap`]) is the same construction one order up:
//! septic Hermite pieces of (p, v, a, j), the unknowns (v, a, j) at interior knots, continuity
//! of derivatives 4–6 as a 3×3 block-tridiagonal system; its optimum is the C⁶ septic spline.
//! A [`Segment`] is either degree (quintics skip the two zero coefficients when evaluated).
//!
//! The module is split by responsibility:
//! - this file: the [`Trajectory`] type, its pieces and sampling ([`FlatOutput`]);
//! - [`solve`]: the O(m) block-tridiagonal minimum-jerk and minimum-snap solves;
//! - [`timing`]: time allocation (the seed's rule, the limits heuristic and the time-optimal
//!   default, [`timing::optimize`]) and retiming;
//! - [`fit`](mod@fit): the pipeline the planner calls, with clearance repair against the exact [`World`];
//!   [`fit_zoned`] is the same with a speed limit per waypoint interval (a mission's
//!   DO_CHANGE_SPEED), fused into one trajectory that passes through each speed change.
//!
//! [`World`]: crate::world::World

use nalgebra::Vector3;

pub mod figure8;
pub mod fit;
pub mod solve;
pub mod timing;

pub use fit::{fit, fit_zoned, FitReport, Fitted, TrajectoryOptions};
pub use timing::{
    allocate, optimize, reference_peaks, seed_durations, trapezoid_durations,
    trapezoid_durations_zoned, AttitudeLimits, KinematicLimits, OptimizeReport, ReferencePeaks,
    RetimeReport, ThrustLimit, TimeAllocation,
};

/// The differentially flat output of a quadrotor at one instant: what the SE(3) controller
/// tracks. ENU metres and seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatOutput {
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub acc: Vector3<f64>,
    pub jerk: Vector3<f64>,
    pub snap: Vector3<f64>,
    /// Yaw (rad, ENU: 0 = facing +x, counter-clockwise positive).
    pub yaw: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate: f64,
}

impl FlatOutput {
    /// At rest at `pos` with the given yaw.
    pub fn hold(pos: Vector3<f64>, yaw: f64) -> Self {
        FlatOutput {
            pos,
            vel: Vector3::zeros(),
            acc: Vector3::zeros(),
            jerk: Vector3::zeros(),
            snap: Vector3::zeros(),
            yaw,
            yaw_rate: 0.0,
        }
    }
}

/// Why a trajectory could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    #[error("a trajectory needs at least 2 waypoints, got {got}")]
    TooFewWaypoints { got: usize },
    #[error("{waypoints} waypoints need {} durations, got {durations}", waypoints.saturating_sub(1))]
    DurationCount { waypoints: usize, durations: usize },
    #[error("segment {segment} has duration {value} s; durations must be finite and > 0")]
    InvalidDuration { segment: usize, value: f64 },
    #[error("{what} {index} is not finite")]
    NonFinite { what: &'static str, index: usize },
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption { name: &'static str, reason: String },
    #[error("the minimum-jerk system is singular at knot {knot}")]
    Singular { knot: usize },
    #[error(
        "clearance not repaired after {iterations} iterations: {min_clearance:.4} m < \
         {required:.4} m on segment {segment} near {at:?}"
    )]
    NotRepaired {
        iterations: usize,
        min_clearance: f64,
        required: f64,
        segment: usize,
        at: [f64; 3],
    },
}

/// Velocity and acceleration imposed at the two ends of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryConditions {
    pub start_vel: Vector3<f64>,
    pub start_acc: Vector3<f64>,
    pub end_vel: Vector3<f64>,
    pub end_acc: Vector3<f64>,
}

impl BoundaryConditions {
    /// Rest-to-rest: zero velocity and acceleration at both ends.
    pub fn rest() -> Self {
        BoundaryConditions {
            start_vel: Vector3::zeros(),
            start_acc: Vector3::zeros(),
            end_vel: Vector3::zeros(),
            end_acc: Vector3::zeros(),
        }
    }

    pub fn is_rest(&self) -> bool {
        *self == Self::rest()
    }
}

impl Default for BoundaryConditions {
    fn default() -> Self {
        Self::rest()
    }
}

/// What the spline through the waypoints minimises: the [`Objective::Jerk`] integral ∫|p⁽³⁾|² dt
/// (piecewise quintic, C⁴; the default) or the [`Objective::Snap`] integral ∫|p⁽⁴⁾|² dt
/// (piecewise septic, C⁶; Mellinger and Kumar's minimum snap). Both are solved by the same O(m)
/// block-tridiagonal elimination ([`solve`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub enum Objective {
    #[default]
    Jerk,
    Snap,
}

impl Objective {
    /// Both, in the order the command line lists them.
    pub const ALL: [Objective; 2] = [Objective::Jerk, Objective::Snap];

    /// The command-line and JSON name: `jerk` or `snap`.
    pub fn name(self) -> &'static str {
        match self {
            Objective::Jerk => "jerk",
            Objective::Snap => "snap",
        }
    }

    /// The inverse of [`Objective::name`].
    pub fn parse(name: &str) -> Option<Objective> {
        Objective::ALL.into_iter().find(|o| o.name() == name)
    }
}

impl std::fmt::Display for Objective {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One quintic or septic piece, stored in its normalised local time
/// s = (t − start) / duration ∈ [0, 1]: p(s) = Σ c_k s^k (c_6 = c_7 = 0 for a quintic, whose
/// evaluation skips them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    start: f64,
    duration: f64,
    inv_duration: f64,
    c: [Vector3<f64>; 8],
    septic: bool,
}

impl Segment {
    /// A quintic Hermite piece from (position, velocity, acceleration) at both ends.
    /// `from` and `to` are `[position, velocity, acceleration]` in physical units.
    pub fn hermite(
        start: f64,
        duration: f64,
        from: [Vector3<f64>; 3],
        to: [Vector3<f64>; 3],
    ) -> Self {
        let [p0, v0, a0] = from;
        let [p1, v1, a1] = to;
        let t = duration;
        let (vv0, vv1) = (v0 * t, v1 * t);
        let (aa0, aa1) = (a0 * (t * t), a1 * (t * t));
        let d = p1 - p0;
        let c3 = d * 10.0 - vv0 * 6.0 - vv1 * 4.0 - aa0 * 1.5 + aa1 * 0.5;
        let c4 = d * -15.0 + vv0 * 8.0 + vv1 * 7.0 + aa0 * 1.5 - aa1;
        let c5 = d * 6.0 - vv0 * 3.0 - vv1 * 3.0 - aa0 * 0.5 + aa1 * 0.5;
        let z = Vector3::zeros();
        Segment {
            start,
            duration,
            inv_duration: 1.0 / duration,
            c: [p0, vv0, aa0 * 0.5, c3, c4, c5, z, z],
            septic: false,
        }
    }

    /// A septic Hermite piece from (position, velocity, acceleration, jerk) at both ends, in
    /// physical units: the piece of a minimum-snap spline. With D = p1 − p0, V = vT, A = aT²,
    /// J = jT³ (the derivatives in s), the coefficients are the septic Hermite basis (solved
    /// symbolically from the 8 end conditions; checked against a dense solve in `solve`'s tests).
    pub fn hermite7(
        start: f64,
        duration: f64,
        from: [Vector3<f64>; 4],
        to: [Vector3<f64>; 4],
    ) -> Self {
        let [p0, v0, a0, j0] = from;
        let [p1, v1, a1, j1] = to;
        let t = duration;
        let t2 = t * t;
        let (vv0, vv1) = (v0 * t, v1 * t);
        let (aa0, aa1) = (a0 * t2, a1 * t2);
        let (jj0, jj1) = (j0 * (t2 * t), j1 * (t2 * t));
        let d = p1 - p0;
        let c4 = d * 35.0 - vv0 * 20.0 - vv1 * 15.0 - aa0 * 5.0 + aa1 * 2.5
            - jj0 * (2.0 / 3.0)
            - jj1 * (1.0 / 6.0);
        let c5 = d * -84.0 + vv0 * 45.0 + vv1 * 39.0 + aa0 * 10.0 - aa1 * 7.0 + jj0 + jj1 * 0.5;
        let c6 = d * 70.0 - vv0 * 36.0 - vv1 * 34.0 - aa0 * 7.5 + aa1 * 6.5
            - jj0 * (2.0 / 3.0)
            - jj1 * 0.5;
        let c7 = d * -20.0 + vv0 * 10.0 + vv1 * 10.0 + aa0 * 2.0 - aa1 * 2.0
            + jj0 * (1.0 / 6.0)
            + jj1 * (1.0 / 6.0);
        Segment {
            start,
            duration,
            inv_duration: 1.0 / duration,
            c: [p0, vv0, aa0 * 0.5, jj0 * (1.0 / 6.0), c4, c5, c6, c7],
            septic: true,
        }
    }

    /// Trajectory time at which this piece starts.
    pub fn start_time(&self) -> f64 {
        self.start
    }

    pub fn duration(&self) -> f64 {
        self.duration
    }

    pub fn end_time(&self) -> f64 {
        self.start + self.duration
    }

    /// Polynomial degree: 5 (minimum jerk) or 7 (minimum snap).
    pub fn degree(&self) -> usize {
        if self.septic {
            7
        } else {
            5
        }
    }

    /// Coefficients in normalised time: p(s) = Σ c_k s^k with s = τ / T, τ the local time
    /// (degree + 1 of them).
    pub fn normalized_coefficients(&self) -> &[Vector3<f64>] {
        &self.c[..=self.degree()]
    }

    /// Coefficients in local time τ ∈ [0, T] (seconds): p(τ) = Σ a_k τ^k (degree + 1 of them).
    /// Poorly scaled for long pieces; prefer [`Segment::eval`].
    pub fn coefficients(&self) -> Vec<Vector3<f64>> {
        let mut out = self.normalized_coefficients().to_vec();
        let mut f = 1.0;
        for c in out.iter_mut() {
            *c *= f;
            f *= self.inv_duration;
        }
        out
    }

    /// Position and derivatives 1–4 at local time `tau` (seconds from the piece's start; not
    /// clamped, so left/right limits at knots can be taken).
    #[inline]
    pub fn eval(&self, tau: f64) -> [Vector3<f64>; 5] {
        let s = tau * self.inv_duration;
        let c = &self.c;
        let (p, d1, d2, d3, d4) = if self.septic {
            let p = ((((((c[7] * s + c[6]) * s + c[5]) * s + c[4]) * s + c[3]) * s + c[2]) * s
                + c[1])
                * s
                + c[0];
            let d1 = (((((c[7] * (7.0 * s) + c[6] * 6.0) * s + c[5] * 5.0) * s + c[4] * 4.0) * s
                + c[3] * 3.0)
                * s
                + c[2] * 2.0)
                * s
                + c[1];
            let d2 = ((((c[7] * (42.0 * s) + c[6] * 30.0) * s + c[5] * 20.0) * s + c[4] * 12.0)
                * s
                + c[3] * 6.0)
                * s
                + c[2] * 2.0;
            let d3 = (((c[7] * (210.0 * s) + c[6] * 120.0) * s + c[5] * 60.0) * s + c[4] * 24.0)
                * s
                + c[3] * 6.0;
            let d4 = ((c[7] * (840.0 * s) + c[6] * 360.0) * s + c[5] * 120.0) * s + c[4] * 24.0;
            (p, d1, d2, d3, d4)
        } else {
            let p = ((((c[5] * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s + c[0];
            let d1 =
                (((c[5] * (5.0 * s) + c[4] * 4.0) * s + c[3] * 3.0) * s + c[2] * 2.0) * s + c[1];
            let d2 = ((c[5] * (20.0 * s) + c[4] * 12.0) * s + c[3] * 6.0) * s + c[2] * 2.0;
            let d3 = (c[5] * (60.0 * s) + c[4] * 24.0) * s + c[3] * 6.0;
            let d4 = c[5] * (120.0 * s) + c[4] * 24.0;
            (p, d1, d2, d3, d4)
        };
        let k = self.inv_duration;
        let k2 = k * k;
        [p, d1 * k, d2 * k2, d3 * (k2 * k), d4 * (k2 * k2)]
    }

    /// Velocity, acceleration and jerk at local time `tau`: [`Segment::eval`]'s, bit for bit
    /// (the same expressions), without the position and snap the limit checks do not need.
    #[inline]
    pub fn eval_vaj(&self, tau: f64) -> [Vector3<f64>; 3] {
        let s = tau * self.inv_duration;
        let c = &self.c;
        let (d1, d2, d3) = if self.septic {
            let d1 = (((((c[7] * (7.0 * s) + c[6] * 6.0) * s + c[5] * 5.0) * s + c[4] * 4.0) * s
                + c[3] * 3.0)
                * s
                + c[2] * 2.0)
                * s
                + c[1];
            let d2 = ((((c[7] * (42.0 * s) + c[6] * 30.0) * s + c[5] * 20.0) * s + c[4] * 12.0)
                * s
                + c[3] * 6.0)
                * s
                + c[2] * 2.0;
            let d3 = (((c[7] * (210.0 * s) + c[6] * 120.0) * s + c[5] * 60.0) * s + c[4] * 24.0)
                * s
                + c[3] * 6.0;
            (d1, d2, d3)
        } else {
            let d1 =
                (((c[5] * (5.0 * s) + c[4] * 4.0) * s + c[3] * 3.0) * s + c[2] * 2.0) * s + c[1];
            let d2 = ((c[5] * (20.0 * s) + c[4] * 12.0) * s + c[3] * 6.0) * s + c[2] * 2.0;
            let d3 = (c[5] * (60.0 * s) + c[4] * 24.0) * s + c[3] * 6.0;
            (d1, d2, d3)
        };
        let k = self.inv_duration;
        let k2 = k * k;
        [d1 * k, d2 * k2, d3 * (k2 * k)]
    }

    /// The `order`-th time derivative at local time `tau`, any order: a plain power sum, for
    /// checks beyond [`Segment::eval`]'s four (the snap spline's derivatives 5 and 6).
    pub fn derivative(&self, tau: f64, order: usize) -> Vector3<f64> {
        let s = tau * self.inv_duration;
        let mut out = Vector3::zeros();
        for (k, c) in self
            .normalized_coefficients()
            .iter()
            .enumerate()
            .skip(order)
        {
            let falling: f64 = (k - order + 1..=k).map(|x| x as f64).product();
            out += c * (falling * s.powi((k - order) as i32));
        }
        out * self.inv_duration.powi(order as i32)
    }

    /// Position only, at local time `tau`.
    #[inline]
    pub fn position(&self, tau: f64) -> Vector3<f64> {
        let s = tau * self.inv_duration;
        let c = &self.c;
        if self.septic {
            ((((((c[7] * s + c[6]) * s + c[5]) * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s
                + c[0]
        } else {
            ((((c[5] * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s + c[0]
        }
    }
}

/// A piecewise-quintic (minimum-jerk) or piecewise-septic (minimum-snap) trajectory over
/// [0, duration()].
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    waypoints: Vec<Vector3<f64>>,
    knots: Vec<f64>,
    segments: Vec<Segment>,
    yaw: f64,
    objective: Objective,
}

impl Trajectory {
    /// Rest-to-rest minimum-jerk trajectory through `waypoints` (m + 1 of them) with segment
    /// durations `durations` (m of them, seconds).
    pub fn min_jerk(
        waypoints: &[Vector3<f64>],
        durations: &[f64],
    ) -> Result<Trajectory, TrajectoryError> {
        Self::min_jerk_with_boundary(waypoints, durations, &BoundaryConditions::rest())
    }

    /// Minimum-jerk trajectory with explicit boundary velocity and acceleration.
    pub fn min_jerk_with_boundary(
        waypoints: &[Vector3<f64>],
        durations: &[f64],
        bc: &BoundaryConditions,
    ) -> Result<Trajectory, TrajectoryError> {
        Self::solve(waypoints, durations, bc, Objective::Jerk)
    }

    /// Rest-to-rest minimum-snap trajectory (velocity, acceleration and jerk zero at both ends).
    pub fn min_snap(
        waypoints: &[Vector3<f64>],
        durations: &[f64],
    ) -> Result<Trajectory, TrajectoryError> {
        Self::solve(
            waypoints,
            durations,
            &BoundaryConditions::rest(),
            Objective::Snap,
        )
    }

    /// The trajectory through `waypoints` with `durations` that minimises `objective`, with the
    /// boundary velocity and acceleration of `bc` (and, for minimum snap, zero jerk at both
    /// ends).
    pub fn solve(
        waypoints: &[Vector3<f64>],
        durations: &[f64],
        bc: &BoundaryConditions,
        objective: Objective,
    ) -> Result<Trajectory, TrajectoryError> {
        let segments = match objective {
            Objective::Jerk => solve::min_jerk_segments(waypoints, durations, bc)?,
            Objective::Snap => solve::min_snap_segments(waypoints, durations, bc)?,
        };
        let mut knots = Vec::with_capacity(segments.len() + 1);
        knots.push(0.0);
        knots.extend(segments.iter().map(Segment::end_time));
        Ok(Trajectory {
            waypoints: waypoints.to_vec(),
            knots,
            segments,
            yaw: 0.0,
            objective,
        })
    }

    /// Rest-to-rest `pieces`, each starting at its time (non-decreasing, none before the end of
    /// the one before, each starting where the one before ends), joined into one trajectory
    /// that holds at rest at `start` until the first piece and between pieces: a vehicle that
    /// waits (a swarm's deconfliction, `crate::swarm`) is one trajectory, still at rest at
    /// both ends. The holds are constant quintic pieces; the objective is the first piece's.
    pub fn chain(start: Vector3<f64>, pieces: &[(f64, Trajectory)]) -> Trajectory {
        let mut waypoints = vec![start];
        let mut knots = vec![0.0];
        let mut segments = Vec::new();
        let mut now = 0.0;
        let mut at = start;
        let rest = |p: Vector3<f64>| [p, Vector3::zeros(), Vector3::zeros()];
        for (t0, piece) in pieces {
            if piece.segments.is_empty() {
                continue;
            }
            debug_assert!((piece.waypoints[0] - at).norm() < 1e-9, "pieces must join");
            if *t0 > now {
                segments.push(Segment::hermite(now, t0 - now, rest(at), rest(at)));
                knots.push(*t0);
                waypoints.push(at);
                now = *t0;
            }
            for seg in &piece.segments {
                let mut s = *seg;
                s.start += now;
                segments.push(s);
                knots.push(s.end_time());
            }
            waypoints.extend(piece.waypoints.iter().skip(1).copied());
            now = *knots.last().unwrap();
            at = *piece.waypoints.last().unwrap();
        }
        Trajectory {
            waypoints,
            knots,
            segments,
            yaw: 0.0,
            objective: pieces.first().map_or(Objective::Jerk, |p| p.1.objective),
        }
    }

    /// What the spline minimises.
    pub fn objective(&self) -> Objective {
        self.objective
    }

    /// A zero-length trajectory that holds `p` (start = goal).
    pub fn hold(p: Vector3<f64>) -> Trajectory {
        Trajectory {
            waypoints: vec![p],
            knots: vec![0.0],
            segments: Vec::new(),
            yaw: 0.0,
            objective: Objective::Jerk,
        }
    }

    /// The same trajectory with a constant yaw (rad). Default 0.
    pub fn with_yaw(mut self, yaw: f64) -> Self {
        self.yaw = yaw;
        self
    }

    pub fn yaw(&self) -> f64 {
        self.yaw
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        *self.knots.last().expect("at least one knot")
    }

    pub fn waypoints(&self) -> &[Vector3<f64>] {
        &self.waypoints
    }

    /// Times at which the waypoints are reached: 0, T_0, T_0 + T_1, …, duration().
    pub fn knot_times(&self) -> &[f64] {
        &self.knots
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The times at which this trajectory passes `points`, in order: a point that is a waypoint
    /// (within 1 µm) at or after the previous one's is passed at its knot; one that is not (a
    /// fit merged it away) at the closest approach after the previous point, sampled every
    /// 10 ms. A route's leg ends are waypoints of the trajectory fitted through them, so
    /// their items are marked at their knots.
    pub fn pass_times(&self, points: &[Vector3<f64>]) -> Vec<f64> {
        let mut out = Vec::with_capacity(points.len());
        let mut k = 0usize;
        for p in points {
            let found = (k..self.waypoints.len()).find(|&i| (self.waypoints[i] - p).norm() < 1e-6);
            let t = match found {
                Some(i) => {
                    k = i;
                    self.knots[i]
                }
                None => {
                    let from = self.knots.get(k).copied().unwrap_or(0.0);
                    self.closest_time(p, from)
                }
            };
            out.push(t);
        }
        out
    }

    /// The time in `[from, duration]` (sampled every 10 ms) at which the trajectory comes
    /// closest to `p`.
    fn closest_time(&self, p: &Vector3<f64>, from: f64) -> f64 {
        let end = self.duration();
        let n = (((end - from) / 0.01).ceil().max(0.0) as usize).max(1);
        (0..=n)
            .map(|i| from + (end - from) * i as f64 / n as f64)
            .min_by(|a, b| {
                (self.sample(*a).pos - p)
                    .norm()
                    .total_cmp(&(self.sample(*b).pos - p).norm())
            })
            .unwrap_or(end)
    }

    /// Segment durations T_i.
    pub fn durations(&self) -> Vec<f64> {
        self.segments.iter().map(Segment::duration).collect()
    }

    /// Index of the piece that covers time `t` (clamped to the valid range). Panics on a
    /// zero-length trajectory.
    #[inline]
    pub fn segment_index(&self, t: f64) -> usize {
        let m = self.segments.len();
        // knots[0] = 0 ≤ t: the first knot strictly greater than t ends the piece.
        let i = self.knots[1..m].partition_point(|&k| k <= t);
        i.min(m - 1)
    }

    /// The flat output at time `t`. On [0, duration()] it is the polynomial (at the end time the
    /// last piece's value, derivatives included); before 0 and after the end it holds the
    /// endpoint with zero derivatives.
    #[inline]
    pub fn sample(&self, t: f64) -> FlatOutput {
        if self.segments.is_empty() || t <= 0.0 || t.is_nan() {
            if !self.segments.is_empty() && t == 0.0 {
                return self.sample_in(0, 0.0);
            }
            return FlatOutput::hold(self.waypoints[0], self.yaw);
        }
        if t > self.duration() {
            return FlatOutput::hold(*self.waypoints.last().unwrap(), self.yaw);
        }
        let i = self.segment_index(t);
        self.sample_in(i, t - self.segments[i].start)
    }

    #[inline]
    fn sample_in(&self, i: usize, tau: f64) -> FlatOutput {
        let [pos, vel, acc, jerk, snap] = self.segments[i].eval(tau);
        FlatOutput {
            pos,
            vel,
            acc,
            jerk,
            snap,
            yaw: self.yaw,
            yaw_rate: 0.0,
        }
    }

    /// Position only at time `t` (same clamping as [`Trajectory::sample`]).
    pub fn position(&self, t: f64) -> Vector3<f64> {
        if self.segments.is_empty() || t <= 0.0 || t.is_nan() {
            return self.waypoints[0];
        }
        if t > self.duration() {
            return *self.waypoints.last().unwrap();
        }
        let i = self.segment_index(t);
        self.segments[i].position(t - self.segments[i].start)
    }

    /// Length of the straight polyline through the waypoints (m).
    pub fn polyline_length(&self) -> f64 {
        crate::world::polyline_length(&self.waypoints)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `chain`: holds at rest before and between the pieces, each piece shifted to its start
    /// time unchanged, continuous through every join, at rest at both ends.
    #[test]
    fn chain_holds_between_rest_to_rest_pieces() {
        let a = Vector3::new(0.0, 0.0, 1.0);
        let b = Vector3::new(1.0, 0.5, 1.0);
        let c = Vector3::new(1.0, 2.0, 1.5);
        let p1 = Trajectory::min_jerk(&[a, Vector3::new(0.5, 0.0, 1.0), b], &[0.5, 0.5]).unwrap();
        let p2 = Trajectory::min_jerk(&[b, c], &[1.0]).unwrap();
        let t = Trajectory::chain(a, &[(0.4, p1.clone()), (2.0, p2.clone())]);
        assert!((t.duration() - 3.0).abs() < 1e-12);
        assert_eq!(t.position(0.2), a);
        assert_eq!(t.sample(0.2).vel, Vector3::zeros());
        assert!(
            (t.position(1.7) - b).norm() < 1e-12,
            "holds at b between the pieces"
        );
        for k in 0..=100 {
            let s = k as f64 * 0.01;
            assert!((t.position(0.4 + s) - p1.position(s)).norm() < 1e-12);
            assert!((t.position(2.0 + s) - p2.position(s)).norm() < 1e-12);
        }
        for knot in [0.4, 1.4, 2.0] {
            let (l, r) = (t.sample(knot - 1e-9), t.sample(knot + 1e-9));
            assert!((l.pos - r.pos).norm() < 1e-6 && (l.vel - r.vel).norm() < 1e-6);
        }
        let end = t.sample(t.duration());
        assert!((end.pos - c).norm() < 1e-12 && end.vel.norm() < 1e-9);
    }

    /// The limit checks' evaluation is [`Segment::eval`]'s, bit for bit, for both degrees.
    #[test]
    fn eval_vaj_is_eval_bit_for_bit() {
        let from = [
            Vector3::new(0.1, -0.4, 1.0),
            Vector3::new(0.7, 0.2, -0.1),
            Vector3::new(-1.0, 2.0, 0.3),
        ];
        let to = [
            Vector3::new(2.0, 1.0, 1.5),
            Vector3::new(-0.3, 0.9, 0.0),
            Vector3::new(0.5, -0.2, 0.1),
        ];
        let j0 = Vector3::new(3.0, -1.0, 0.5);
        let j1 = Vector3::new(-2.0, 0.4, 1.0);
        let five = Segment::hermite(0.3, 1.7, from, to);
        let seven = Segment::hermite7(
            0.3,
            1.7,
            [from[0], from[1], from[2], j0],
            [to[0], to[1], to[2], j1],
        );
        for seg in [five, seven] {
            for k in 0..=100 {
                let tau = seg.duration() * (k as f64 / 100.0);
                let [_, v, a, j, _] = seg.eval(tau);
                assert_eq!(seg.eval_vaj(tau), [v, a, j]);
            }
        }
    }

    #[test]
    fn rest_to_rest_single_segment_is_the_closed_form() {
        let a = Vector3::new(1.0, -2.0, 0.5);
        let b = Vector3::new(3.0, 1.0, 1.5);
        let t = 2.5;
        let traj = Trajectory::min_jerk(&[a, b], &[t]).unwrap();
        for k in 0..=20 {
            let tt = t * k as f64 / 20.0;
            let s = tt / t;
            let f = 10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5);
            let expect = a + (b - a) * f;
            assert!((traj.sample(tt).pos - expect).norm() < 1e-12);
        }
    }

    #[test]
    fn hold_outside_the_time_range() {
        let w = [Vector3::zeros(), Vector3::x(), Vector3::new(1.0, 1.0, 0.0)];
        let traj = Trajectory::min_jerk(&w, &[1.0, 1.0]).unwrap();
        let before = traj.sample(-1.0);
        let after = traj.sample(5.0);
        assert_eq!(before.pos, w[0]);
        assert_eq!(after.pos, w[2]);
        assert_eq!(after.vel, Vector3::zeros());
        assert_eq!(traj.segment_index(1.0), 1);
        assert_eq!(traj.segment_index(0.5), 0);
        assert_eq!(traj.segment_index(2.0), 1);
    }

    #[test]
    fn hold_trajectory_has_zero_length() {
        let p = Vector3::new(1.0, 2.0, 3.0);
        let t = Trajectory::hold(p);
        assert_eq!(t.duration(), 0.0);
        assert_eq!(t.sample(0.3).pos, p);
    }
}
