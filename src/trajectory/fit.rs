//! The planner-facing pipeline: waypoints → timed minimum-jerk trajectory that keeps its
//! clearance from the exact world.
//!
//! A minimum-jerk curve through a collision-free polyline can still bulge into a block at a
//! tight turn. [`fit`] samples the trajectory by arc length (≤ `sample_step` apart), and wherever
//! the clearance ([`World::clearance`]: blocks *and* bounds) drops below `min_clearance` it inserts
//! the midpoint of the offending segment's straight line, re-times and checks again. The input
//! polyline is collision-free with a larger inflation, so the curve converges towards it.
//! Near-duplicate waypoints are merged first so no segment gets a degenerate duration.

use nalgebra::Vector3;

use super::timing::{
    allocate, enforce_dense, optimize_sampled, retime_zoned, trapezoid_durations_zoned,
    validate_speeds, KinematicLimits, RetimeReport, TimeAllocation,
};
use super::{BoundaryConditions, Objective, Trajectory, TrajectoryError};
use crate::world::World;

/// Default minimum clearance (m): the course grader's robot radius 0.25 m plus a 2 cm tracking
/// budget. The planner's inflation must be larger for the repair to converge.
pub const DEFAULT_MIN_CLEARANCE: f64 = 0.27;

/// Options for [`fit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryOptions {
    /// Initial time allocation. With [`TimeAllocation::Limits`] the trajectory is then retimed
    /// against `max_speed`, `max_accel`, `max_jerk` and `thrust`.
    pub allocation: TimeAllocation,
    /// Jerk limit (m/s³) used when retiming under [`TimeAllocation::Limits`]; `None`: off.
    pub max_jerk: Option<f64>,
    /// Thrust-fraction limit used when retiming under [`TimeAllocation::Limits`]; `None`: off.
    pub thrust: Option<super::ThrustLimit>,
    /// Required clearance of every sampled point to the blocks and bounds (m).
    pub min_clearance: f64,
    /// Arc-length spacing of the clearance samples (m); DESIGN §5 asks for ≤ 0.01.
    pub sample_step: f64,
    /// Maximum number of repair rounds (each inserts midpoints and re-times).
    pub max_iterations: usize,
    /// Local retiming passes per round (see [`retime`](super::timing::retime)).
    pub retime_passes: usize,
    /// Interior waypoints closer than this to the previous kept one are dropped (m).
    pub min_segment_length: f64,
    /// Boundary velocity/acceleration (default rest-to-rest).
    pub boundary: BoundaryConditions,
    /// Constant yaw of the trajectory (rad).
    pub yaw: f64,
    /// What the spline minimises: jerk (default) or snap.
    pub objective: Objective,
}

impl Default for TrajectoryOptions {
    fn default() -> Self {
        TrajectoryOptions {
            allocation: TimeAllocation::default(),
            max_jerk: Some(super::timing::CRAZYFLIE_MAX_JERK),
            thrust: Some(super::ThrustLimit::crazyflie()),
            min_clearance: DEFAULT_MIN_CLEARANCE,
            sample_step: 0.01,
            max_iterations: 20,
            retime_passes: 6,
            min_segment_length: 0.01,
            boundary: BoundaryConditions::rest(),
            yaw: 0.0,
            objective: Objective::Jerk,
        }
    }
}

impl TrajectoryOptions {
    /// The retiming limits implied by these options (`None` under [`TimeAllocation::Seed`]).
    pub fn limits(&self) -> Option<KinematicLimits> {
        match self.allocation {
            TimeAllocation::Seed => None,
            TimeAllocation::Limits {
                max_speed,
                max_accel,
            } => Some(KinematicLimits {
                max_speed,
                max_accel,
                max_jerk: self.max_jerk,
                thrust: self.thrust,
                attitude: None,
            }),
            TimeAllocation::Optimal(l) => Some(l),
        }
    }

    fn validate(&self) -> Result<(), TrajectoryError> {
        let bad = |name, reason: String| Err(TrajectoryError::InvalidOption { name, reason });
        if !(self.min_clearance.is_finite() && self.min_clearance >= 0.0) {
            return bad(
                "min_clearance",
                format!("must be ≥ 0, got {}", self.min_clearance),
            );
        }
        if !(self.sample_step.is_finite() && self.sample_step > 0.0) {
            return bad(
                "sample_step",
                format!("must be > 0, got {}", self.sample_step),
            );
        }
        if !(self.min_segment_length.is_finite() && self.min_segment_length >= 0.0) {
            return bad(
                "min_segment_length",
                format!("must be ≥ 0, got {}", self.min_segment_length),
            );
        }
        if !self.yaw.is_finite() {
            return bad("yaw", "must be finite".into());
        }
        if let Some(l) = self.limits() {
            l.validate()?;
        }
        Ok(())
    }
}

/// What [`fit`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct FitReport {
    /// Repair rounds run (1 = the first trajectory was already clear).
    pub iterations: usize,
    /// Midpoints inserted, in insertion order.
    pub inserted: Vec<Vector3<f64>>,
    /// Input waypoints dropped as near-duplicates.
    pub merged: usize,
    /// Minimum sampled clearance of the final trajectory (m).
    pub min_clearance: f64,
    /// Time at which it occurs (s).
    pub min_clearance_time: f64,
    /// Number of clearance samples of the final trajectory.
    pub samples: usize,
    /// The last retiming (None under [`TimeAllocation::Seed`]).
    pub retime: Option<RetimeReport>,
    /// [`fit_zoned`] only: the speed limit of each segment of the final trajectory (its zone's,
    /// after merging and insertion). `None` for [`fit`].
    pub segment_speeds: Option<Vec<f64>>,
}

/// A trajectory together with how it was obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    pub trajectory: Trajectory,
    pub report: FitReport,
}

/// Drop interior waypoints closer than `min_len` to the previous kept one; the endpoints are
/// kept exactly (the last interior point is dropped instead if it crowds the goal).
pub fn merge_short(waypoints: &[Vector3<f64>], min_len: f64) -> Vec<Vector3<f64>> {
    merge_impl(waypoints, min_len, None).0
}

/// [`merge_short`] that also carries one speed per segment (`speeds[i]` for `waypoints[i]` →
/// `waypoints[i + 1]`): a kept segment that absorbs dropped points takes the lowest speed of the
/// input segments it covers. Returns the kept points and their segments' speeds.
///
/// Panics if `speeds.len()` is not `waypoints.len() − 1` (for ≥ 1 waypoint).
pub fn merge_short_zoned(
    waypoints: &[Vector3<f64>],
    speeds: &[f64],
    min_len: f64,
) -> (Vec<Vector3<f64>>, Vec<f64>) {
    assert_eq!(
        speeds.len(),
        waypoints.len().saturating_sub(1),
        "one speed per segment"
    );
    merge_impl(waypoints, min_len, Some(speeds))
}

fn merge_impl(
    waypoints: &[Vector3<f64>],
    min_len: f64,
    speeds: Option<&[f64]>,
) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let mut out: Vec<Vector3<f64>> = Vec::with_capacity(waypoints.len());
    let mut out_speed: Vec<f64> = Vec::with_capacity(speeds.map_or(0, <[f64]>::len));
    let Some((&last, rest)) = waypoints.split_last() else {
        return (out, out_speed);
    };
    // Lowest speed of the input segments since the last kept point.
    let mut open = f64::INFINITY;
    for (j, &p) in rest.iter().enumerate() {
        if let (Some(s), true) = (speeds, j > 0) {
            open = open.min(s[j - 1]);
        }
        match out.last() {
            Some(q) if (p - q).norm() < min_len.max(1e-12) => {}
            _ => {
                if speeds.is_some() && j > 0 {
                    out_speed.push(open);
                    open = f64::INFINITY;
                }
                out.push(p);
            }
        }
    }
    if let Some(s) = speeds {
        if let Some(&v) = s.last() {
            open = open.min(v);
        }
    }
    while out.len() > 1 && (last - out.last().unwrap()).norm() < min_len.max(1e-12) {
        out.pop();
        if let Some(v) = out_speed.pop() {
            open = open.min(v);
        }
    }
    if out.len() == 1 && (last - out[0]).norm() < 1e-12 {
        return (out, Vec::new()); // start = goal
    }
    out.push(last);
    if speeds.is_some() && out.len() > 1 {
        out_speed.push(open);
    }
    (out, out_speed)
}

/// Knots inserted across the speed ramp on the faster side of a zone boundary by
/// [`refine_zone_boundaries`].
pub const ZONE_RAMP_KNOTS: usize = 4;
/// Fraction of a segment kept free of inserted knots at an end that is a corner.
pub const ZONE_CORNER_MARGIN: f64 = 0.25;
/// Beyond the ramp, each knot is this factor further (in time) from the previous one.
pub const ZONE_KNOT_GROWTH: f64 = 1.5;

/// Add knots along the polyline around every zone boundary (a waypoint where the speed of the
/// segments before and after differs), so the spline can change speed over a short stretch.
///
/// Why: a minimum-jerk spline is "soft" across long segments: jerk in a piece of duration T costs
/// ∝ T⁻⁵, so the solve parks any velocity mismatch in the longest neighbour (a slow zone's
/// segment is long), which then overshoots the zone's speed, and stretching it makes that worse.
/// With neighbouring durations within a factor [`ZONE_KNOT_GROWTH`] the spline follows the
/// allocated speed profile closely.
///
/// Knot times are those of the allocation's profile: on the faster side
/// [`ZONE_RAMP_KNOTS`] equal steps Δt across the ramp from the slow to the fast speed (constant
/// acceleration, the ramp lengthened by the jerk limit's a/j), then steps growing by
/// [`ZONE_KNOT_GROWTH`]; on the slower side growing steps from Δt at the slow speed. Knots
/// follow the polyline through its corners, stay inside their zone and keep ≥ 2·`min_len` from
/// every other point, so nothing is merged later. Every inserted knot inherits the zone of the
/// segment it splits. Zones without a speed change get nothing.
pub fn refine_zone_boundaries(
    pts: &[Vector3<f64>],
    speeds: &[f64],
    limits: &KinematicLimits,
    min_len: f64,
) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let m = speeds.len();
    let gap = (2.0 * min_len).max(1e-6);
    let len: Vec<f64> = pts.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    // Fractions along each segment where a knot goes.
    let mut cuts: Vec<Vec<f64>> = vec![Vec::new(); m];
    for b in 1..m {
        if speeds[b - 1] != speeds[b] {
            cut_around_boundary(b, speeds, &len, limits, gap, &mut cuts);
        }
    }
    insert_cuts(pts, speeds, &len, cuts, gap)
}

/// Distances from the zone boundary at knot `b` to the knots on each side (before, after): on
/// the faster side Δt steps across the ramp, then steps growing by [`ZONE_KNOT_GROWTH`]; on the
/// slower side growing steps from Δt at the slow speed. `extent` bounds each side (its zone's
/// length).
fn boundary_knot_distances(
    s0: f64,
    s1: f64,
    limits: &KinematicLimits,
    extent: (f64, f64),
) -> (Vec<f64>, Vec<f64>) {
    let a = limits.max_accel;
    let (lo, hi) = (s0.min(s1), s0.max(s1));
    let ramp_time = (hi - lo) / a + limits.max_jerk.map_or(0.0, |j| a / j);
    let dt = ramp_time / ZONE_RAMP_KNOTS as f64;
    // Distance from the boundary reached after time t on the faster side (ramp, then cruise).
    let ramp_a = (hi - lo) / ramp_time; // the ramp's mean deceleration
    let ramp_len = (hi * hi - lo * lo) / (2.0 * ramp_a);
    let fast_at = |t: f64| {
        if t <= ramp_time {
            lo * t + 0.5 * ramp_a * t * t
        } else {
            ramp_len + hi * (t - ramp_time)
        }
    };
    // Knot times: Δt steps over the ramp (fast side only), then growing steps.
    let targets = |fast: bool, extent: f64| -> Vec<f64> {
        let mut out = Vec::new();
        let (mut t, mut step, mut k) = (0.0, dt, 0);
        loop {
            t += step;
            k += 1;
            if !fast || k >= ZONE_RAMP_KNOTS {
                step *= ZONE_KNOT_GROWTH;
            }
            let x = if fast { fast_at(t) } else { lo * t };
            if x >= extent || out.len() > 10_000 {
                return out;
            }
            out.push(x);
        }
    };
    let (ext0, ext1) = extent;
    if s0 > s1 {
        (targets(true, ext0), targets(false, ext1))
    } else {
        (targets(false, ext0), targets(true, ext1))
    }
}

/// Cut fractions for the knots around the zone boundary at knot `b`, walked along the polyline
/// from the boundary through the zones on either side (never past them), each ≥ `gap` from a
/// segment's ends.
fn cut_around_boundary(
    b: usize,
    speeds: &[f64],
    len: &[f64],
    limits: &KinematicLimits,
    gap: f64,
    cuts: &mut [Vec<f64>],
) {
    let m = speeds.len();
    // Length of the zone each segment belongs to, split at that segment: (before, after).
    let zone_len = |b: usize, forward: bool| -> f64 {
        let v = speeds[b];
        if forward {
            (b..m).take_while(|&i| speeds[i] == v).map(|i| len[i]).sum()
        } else {
            (0..=b)
                .rev()
                .take_while(|&i| speeds[i] == v)
                .map(|i| len[i])
                .sum()
        }
    };
    let extent = (zone_len(b - 1, false), zone_len(b, true));
    let (before, after) = boundary_knot_distances(speeds[b - 1], speeds[b], limits, extent);
    // Walk backwards from knot b through the zone of segment b − 1.
    let mut seg = b - 1;
    let mut walked = 0.0; // distance from b to the end (knot seg + 1) of `seg`
    for x in before {
        while seg > 0 && x > walked + len[seg] - gap && speeds[seg - 1] == speeds[b - 1] {
            walked += len[seg];
            seg -= 1;
        }
        let into = x - walked; // distance back from knot seg + 1
        if into < gap || into > len[seg] - gap {
            continue;
        }
        cuts[seg].push(1.0 - into / len[seg]);
    }
    // Forwards through the zone of segment b.
    let mut seg = b;
    let mut walked = 0.0; // distance from b to the start (knot seg) of `seg`
    for x in after {
        while seg + 1 < m && x > walked + len[seg] - gap && speeds[seg + 1] == speeds[b] {
            walked += len[seg];
            seg += 1;
        }
        let into = x - walked;
        if into < gap || into > len[seg] - gap {
            continue;
        }
        cuts[seg].push(into / len[seg]);
    }
}

/// The polyline with a knot at every cut (in order along each segment, ≥ `gap` apart), each
/// inheriting its segment's speed.
fn insert_cuts(
    pts: &[Vector3<f64>],
    speeds: &[f64],
    len: &[f64],
    mut cuts: Vec<Vec<f64>>,
    gap: f64,
) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let m = speeds.len();
    let mut out = Vec::with_capacity(pts.len() + cuts.iter().map(Vec::len).sum::<usize>());
    let mut out_speed = Vec::with_capacity(out.capacity());
    // A knot next to a corner would let the curve hug the corner (a sharper turn, so a slower
    // one): keep ZONE_CORNER_MARGIN of the segment free at a corner end.
    let corner = |k: usize| -> bool {
        k > 0 && k < m && {
            let (u, w) = (pts[k] - pts[k - 1], pts[k + 1] - pts[k]);
            u.dot(&w) < 0.995 * u.norm() * w.norm()
        }
    };
    for i in 0..m {
        out.push(pts[i]);
        let c = &mut cuts[i];
        c.sort_by(f64::total_cmp);
        let lo_f = if corner(i) { ZONE_CORNER_MARGIN } else { 0.0 };
        let hi_f = if corner(i + 1) {
            1.0 - ZONE_CORNER_MARGIN
        } else {
            1.0
        };
        let mut last = 0.0;
        for &f in c.iter() {
            // Two boundaries' knots can crowd each other inside one segment.
            if (f - last) * len[i] < gap || (1.0 - f) * len[i] < gap || f < lo_f || f > hi_f {
                continue;
            }
            out.push(pts[i] + (pts[i + 1] - pts[i]) * f);
            out_speed.push(speeds[i]);
            last = f;
        }
        out_speed.push(speeds[i]);
    }
    out.push(pts[m]);
    (out, out_speed)
}

/// Minimum clearance of each segment, sampled by arc length ≤ `step` apart; returns the
/// per-segment minima (value, time) and the number of clearance evaluations.
///
/// The samples are the dense grid (≤ `step` of arc apart), but a sample whose value cannot
/// matter is not evaluated: clearance is 1-Lipschitz in position, so from a sample of
/// clearance `c` the next `⌊(c − floor)/Δs⌋` grid samples (Δs: the arc bound between two) are
/// all ≥ `floor`. A first pass with `floor` = `threshold` finds every segment's minimum below
/// `threshold` exactly (bit for bit the dense grid's); if none is, a second pass with `floor`
/// = the lowest value the first found (an upper bound of the dense minimum, so nothing that
/// could be the minimum is skipped) finds the trajectory's minimum exactly too. A segment
/// whose minimum is neither reports the lowest value evaluated, ≥ its dense minimum and ≥
/// `threshold`. A long leg far from everything costs a handful of evaluations instead of one
/// per centimetre; a segment stops at its first sample of zero clearance (in a block or out of
/// the bounds: nothing can be lower). O(evaluations · blocks).
pub fn sampled_clearance(
    world: &World,
    traj: &Trajectory,
    step: f64,
    threshold: f64,
    per_segment: &mut Vec<(f64, f64)>,
) -> usize {
    let mut samples = scan_clearance(world, traj, step, threshold, per_segment);
    let found = per_segment
        .iter()
        .map(|m| m.0)
        .fold(f64::INFINITY, f64::min);
    if found > threshold && found.is_finite() {
        samples += scan_clearance(world, traj, step, found, per_segment);
    }
    samples
}

/// One pass of [`sampled_clearance`]: grid samples provably ≥ `floor` are skipped.
///
/// Each piece is checked against the blocks near it only: a certified box around the piece
/// (its position polynomial's Taylor bound over the whole piece) selects the blocks within
/// [`NEAR_BLOCKS_M`] of it; every other block is at least `far` (the nearest of them to the
/// box) from every point of the piece, so min(clearance among the near ones and the bounds,
/// `far`) is the exact clearance wherever it is below `far` (the same minimum over the same
/// distances, bit for bit) and a lower bound elsewhere (which only skips fewer samples). A
/// piece whose minimum is not below `far` is scanned again against the whole world, so its
/// figure is exactly the all-blocks one. On the 30 m hall (160 blocks) a piece has a handful
/// of near blocks.
fn scan_clearance(
    world: &World,
    traj: &Trajectory,
    step: f64,
    floor: f64,
    per_segment: &mut Vec<(f64, f64)>,
) -> usize {
    per_segment.clear();
    let mut samples = 0;
    let mut near: Vec<&crate::world::Aabb> = Vec::with_capacity(world.blocks.len());
    for seg in traj.segments() {
        let (lo, hi) = position_box(seg);
        near.clear();
        let mut far = f64::INFINITY;
        for b in &world.blocks {
            let d = box_gap(&lo, &hi, b);
            if d <= NEAR_BLOCKS_M {
                near.push(b);
            } else {
                far = far.min(d);
            }
        }
        let local = |p: &Vector3<f64>| {
            if !world.bounds.contains(p) {
                return 0.0;
            }
            let mut c = world.bounds.depth(p);
            for b in &near {
                c = c.min(b.distance(p));
                if c == 0.0 {
                    break;
                }
            }
            c.min(far)
        };
        let (mut best, n) = scan_segment(seg, step, floor, local);
        samples += n;
        if best.0 >= far {
            let (b, n) = scan_segment(seg, step, floor, |p| world.clearance(p));
            best = b;
            samples += n;
        }
        per_segment.push(best);
    }
    samples
}

/// Blocks within this distance of a piece's bounding box are the ones its clearance samples
/// are measured against (m); see [`scan_clearance`].
pub const NEAR_BLOCKS_M: f64 = 1.0;

/// The clearance scan of one piece with `clearance`: (minimum, its time) and the evaluations.
fn scan_segment(
    seg: &super::Segment,
    step: f64,
    floor: f64,
    clearance: impl Fn(&Vector3<f64>) -> f64,
) -> ((f64, f64), usize) {
    // Bound the arc length by peak speed × duration from a coarse pass (speed is smooth;
    // 1.25 covers the peak falling between coarse samples).
    let coarse = 16;
    let mut vmax: f64 = 0.0;
    for k in 0..=coarse {
        vmax = vmax.max(seg.eval(seg.duration() * k as f64 / coarse as f64)[1].norm());
    }
    let bound = 1.25 * vmax * seg.duration();
    let n = ((bound / step).ceil() as usize).max(1);
    // Arc length between two grid samples, at most.
    let ds = bound / n as f64;
    let mut best = (f64::INFINITY, seg.start_time());
    let mut samples = 0;
    let mut k = 0;
    while k <= n {
        let tau = seg.duration() * (k as f64 / n as f64);
        let c = clearance(&seg.position(tau));
        samples += 1;
        if c < best.0 {
            best = (c, seg.start_time() + tau);
            if c <= 0.0 {
                // Clearance is never negative: nothing later can be lower.
                break;
            }
        }
        let skip = if ds > 0.0 && c > floor {
            ((c - floor) / ds).floor().min(n as f64) as usize
        } else {
            0
        };
        k += skip.max(1);
    }
    (best, samples)
}

/// A box containing every position of `seg` (s ∈ [0, 1], widened by 1 nm for rounding): the
/// Taylor expansion of its polynomial at s = ½, |p(½ + δ) − q₀| ≤ Σ |q_m| (½)^m componentwise.
fn position_box(seg: &super::Segment) -> (Vector3<f64>, Vector3<f64>) {
    let c = seg.normalized_coefficients();
    let deg = c.len() - 1;
    let mut centre = Vector3::zeros();
    let mut rad = Vector3::repeat(1e-9);
    let mut binom = [1.0f64; 8]; // C(k, m) for the current m, k = m..=deg
    let mut hp = 1.0;
    for m in 0..=deg {
        // q_m = Σ_{k ≥ m} C(k, m) c_k (½)^(k − m).
        let mut q = Vector3::zeros();
        for k in (m..=deg).rev() {
            q = q * 0.5 + c[k] * binom[k];
        }
        if m == 0 {
            centre = q;
        } else {
            rad += q.abs() * hp;
        }
        hp *= 0.5;
        // C(k, m + 1) = C(k, m) (k − m) / (m + 1).
        for (k, b) in binom.iter_mut().enumerate() {
            *b = if k > m {
                *b * (k - m) as f64 / (m + 1) as f64
            } else {
                0.0
            };
        }
    }
    (centre - rad, centre + rad)
}

/// Distance between the box [`lo`, `hi`] and the block `b` (0 if they overlap): no point of
/// the box is nearer to `b`.
fn box_gap(lo: &Vector3<f64>, hi: &Vector3<f64>, b: &crate::world::Aabb) -> f64 {
    let mut s = 0.0;
    for i in 0..3 {
        let d = (b.min[i] - hi[i]).max(lo[i] - b.max[i]).max(0.0);
        s += d * d;
    }
    s.sqrt()
}

/// Fit a timed minimum-jerk trajectory through `waypoints` that keeps `opts.min_clearance` from
/// the blocks and bounds of `world`, inserting midpoints where it does not.
pub fn fit(
    world: &World,
    waypoints: &[Vector3<f64>],
    opts: &TrajectoryOptions,
) -> Result<Fitted, TrajectoryError> {
    fit_impl(world, waypoints, None, opts)
}

/// [`fit`] with speed zones: ONE trajectory through all `waypoints` (C⁴ at every interior knot,
/// no stop at a zone boundary) in which the segment `waypoints[i]` → `waypoints[i + 1]` is flown at
/// most at `zone_speed[i]` (m/s; `zone_speed.len()` = `waypoints.len() − 1`). The zone speeds
/// replace the `max_speed` of `opts.allocation`, which must be [`TimeAllocation::Limits`];
/// acceleration, jerk and thrust limits stay global.
///
/// Time allocation caps the speed at a zone boundary at the lower of the two zones' speeds (the
/// vehicle has slowed down before it enters a slow zone and speeds up only after leaving it),
/// and retiming checks every segment against its own zone's speed, so the sampled speed
/// respects each zone's limit up to the retiming's sampling ([`super::timing::RETIME_MARGIN`]);
/// the whole speed change happens inside the faster zone. A midpoint inserted by the clearance
/// repair inherits its segment's zone; segments merged by [`merge_short_zoned`] take the lowest
/// speed. With all zone speeds equal to `max_speed` the result equals [`fit`]'s bit for bit.
pub fn fit_zoned(
    world: &World,
    waypoints: &[Vector3<f64>],
    zone_speed: &[f64],
    opts: &TrajectoryOptions,
) -> Result<Fitted, TrajectoryError> {
    if opts.allocation == TimeAllocation::Seed {
        return Err(TrajectoryError::InvalidOption {
            name: "allocation",
            reason: "speed zones need TimeAllocation::Limits (the seed rule ignores limits)".into(),
        });
    }
    validate_speeds(zone_speed, waypoints.len().saturating_sub(1))?;
    fit_impl(world, waypoints, Some(zone_speed), opts)
}

fn fit_impl(
    world: &World,
    waypoints: &[Vector3<f64>],
    zone_speed: Option<&[f64]>,
    opts: &TrajectoryOptions,
) -> Result<Fitted, TrajectoryError> {
    opts.validate()?;
    check_waypoints(waypoints)?;
    let (mut pts, mut speeds) = merge_impl(waypoints, opts.min_segment_length, zone_speed);
    let merged = waypoints.len() - pts.len();
    if let (Some(_), Some(l)) = (zone_speed, opts.limits()) {
        (pts, speeds) = refine_zone_boundaries(&pts, &speeds, &l, opts.min_segment_length);
    }
    let zoned = zone_speed.is_some();
    if pts.len() == 1 {
        return Ok(hold_fit(world, pts[0], merged, zoned, opts));
    }
    if let Some(l) = opts.limits() {
        (pts, speeds) = split_long_legs(&pts, &speeds, zoned, &l);
    }
    let rounds = opts.max_iterations.max(1);
    let mut inserted = Vec::new();
    let mut per_segment = Vec::new();
    let mut worst = Worst::none(pts[0]);
    for iteration in 1..=rounds {
        let speeds_now = zoned.then_some(&speeds[..]);
        let (mut traj, retime) = timed(&pts, speeds_now, opts)?;
        let samples = sampled_clearance(
            world,
            &traj,
            opts.sample_step,
            opts.min_clearance,
            &mut per_segment,
        );
        worst = Worst::of(&per_segment, &traj);
        if worst.clearance >= opts.min_clearance {
            if let TimeAllocation::Optimal(l) = opts.allocation {
                // The millisecond check, once: a uniform stretch keeps a rest-to-rest curve's
                // shape; other boundaries are checked again.
                let before = traj.duration();
                traj = enforce_dense(&pts, traj, &opts.boundary, &l, speeds_now)?.0;
                if traj.duration() != before && !opts.boundary.is_rest() {
                    sampled_clearance(
                        world,
                        &traj,
                        opts.sample_step,
                        opts.min_clearance,
                        &mut per_segment,
                    );
                    worst = Worst::of(&per_segment, &traj);
                    if worst.clearance < opts.min_clearance {
                        break;
                    }
                }
            }
            return Ok(Fitted {
                trajectory: traj.with_yaw(opts.yaw),
                report: FitReport {
                    iterations: iteration,
                    inserted,
                    merged,
                    min_clearance: worst.clearance,
                    min_clearance_time: worst.time,
                    samples,
                    retime,
                    segment_speeds: speeds_now.map(<[f64]>::to_vec),
                },
            });
        }
        if iteration == rounds
            || !split_offending(
                &mut pts,
                &mut speeds,
                zoned,
                &per_segment,
                &mut inserted,
                opts,
            )
        {
            break;
        }
    }
    Err(TrajectoryError::NotRepaired {
        iterations: opts.max_iterations,
        min_clearance: worst.clearance,
        required: opts.min_clearance,
        segment: worst.segment,
        at: [worst.at.x, worst.at.y, worst.at.z],
    })
}

/// At least one waypoint, all finite.
fn check_waypoints(waypoints: &[Vector3<f64>]) -> Result<(), TrajectoryError> {
    if waypoints.is_empty() {
        return Err(TrajectoryError::TooFewWaypoints { got: 0 });
    }
    if let Some(i) = waypoints
        .iter()
        .position(|p| !p.iter().all(|x| x.is_finite()))
    {
        return Err(TrajectoryError::NonFinite {
            what: "waypoint",
            index: i,
        });
    }
    Ok(())
}

/// Everything merged into one point: hold it.
fn hold_fit(
    world: &World,
    p: Vector3<f64>,
    merged: usize,
    zoned: bool,
    opts: &TrajectoryOptions,
) -> Fitted {
    Fitted {
        trajectory: Trajectory::hold(p).with_yaw(opts.yaw),
        report: FitReport {
            iterations: 1,
            inserted: Vec::new(),
            merged,
            min_clearance: world.clearance(&p),
            min_clearance_time: 0.0,
            samples: 1,
            retime: None,
            segment_speeds: zoned.then(Vec::new),
        },
    }
}

/// The timed trajectory through `pts`: initial durations (trapezoidal per zone when zoned),
/// then retiming against the limits (none under the seed rule).
fn timed(
    pts: &[Vector3<f64>],
    zoned: Option<&[f64]>,
    opts: &TrajectoryOptions,
) -> Result<(Trajectory, Option<RetimeReport>), TrajectoryError> {
    let limits = opts.limits();
    let durations = match (zoned, limits) {
        (Some(s), Some(l)) => {
            let level = if l.attitude.is_some() {
                l.level_accel()
            } else {
                f64::INFINITY
            };
            trapezoid_durations_zoned(pts, s, l.max_accel.min(level))
        }
        _ => allocate(pts, &opts.allocation),
    };
    match limits {
        Some(l) if matches!(opts.allocation, TimeAllocation::Optimal(_)) => {
            let (t, r) =
                optimize_sampled(pts, &durations, &opts.boundary, &l, zoned, opts.objective)?;
            Ok((t, Some(r.retime)))
        }
        Some(l) => {
            let (t, r) = retime_zoned(
                pts,
                &durations,
                &opts.boundary,
                &l,
                zoned,
                opts.retime_passes,
                opts.objective,
            )?;
            Ok((t, Some(r)))
        }
        None => Ok((
            Trajectory::solve(pts, &durations, &opts.boundary, opts.objective)?,
            None,
        )),
    }
}

/// A leg longer than this many ramp lengths (v²/a at the leg's speed limit and the level
/// acceleration) is cut into equal pieces before timing.
pub const LONG_LEG_RAMPS: f64 = 4.0;
/// At most this many pieces per leg.
pub const LONG_LEG_PIECES: usize = 4;

/// Cut long straight legs into up to [`LONG_LEG_PIECES`] equal pieces on the leg (so the
/// polyline, and its clearance, is unchanged); each piece keeps the leg's zone speed.
///
/// Why: one quintic cannot cruise — a lone rest-to-rest one peaks at 15/8 of its mean speed —
/// so a long leg as one segment is flown far below the speed limit, and it is the segment whose
/// knots its short neighbours pin (see [`super::timing::stretch_caps`]). On field_6km's 2–3 km
/// legs this took the optimal allocation from 13 000 s to 12 180 s and `limits` from 34 200 s
/// to 24 600 s, with fewer repair rounds.
fn split_long_legs(
    pts: &[Vector3<f64>],
    speeds: &[f64],
    zoned: bool,
    l: &KinematicLimits,
) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let accel = l.max_accel.min(l.level_accel());
    let mut out = Vec::with_capacity(pts.len());
    let mut out_speed = Vec::with_capacity(speeds.len());
    for (i, w) in pts.windows(2).enumerate() {
        let v = if zoned { speeds[i] } else { l.max_speed };
        let leg = LONG_LEG_RAMPS * v * v / accel;
        let d = (w[1] - w[0]).norm();
        let n = ((d / leg).ceil() as usize).clamp(1, LONG_LEG_PIECES);
        for k in 0..n {
            out.push(w[0] + (w[1] - w[0]) * (k as f64 / n as f64));
            if zoned {
                out_speed.push(speeds[i]);
            }
        }
    }
    out.push(*pts.last().unwrap());
    (out, out_speed)
}

/// The lowest sampled clearance of a trajectory: where, when, on which segment.
struct Worst {
    clearance: f64,
    time: f64,
    segment: usize,
    at: Vector3<f64>,
}

impl Worst {
    fn none(at: Vector3<f64>) -> Self {
        Worst {
            clearance: f64::INFINITY,
            time: 0.0,
            segment: 0,
            at,
        }
    }

    /// From the per-segment minima (value, time) of [`sampled_clearance`]; the first of equal
    /// minima.
    fn of(per_segment: &[(f64, f64)], traj: &Trajectory) -> Self {
        let (clearance, time, segment) =
            per_segment
                .iter()
                .enumerate()
                .fold(
                    (f64::INFINITY, 0.0, 0),
                    |w, (i, &(c, t))| {
                        if c < w.0 {
                            (c, t, i)
                        } else {
                            w
                        }
                    },
                );
        Worst {
            clearance,
            time,
            segment,
            at: traj.position(time),
        }
    }
}

/// Insert the midpoint of every segment whose clearance is short and that is still long enough
/// to split; both halves keep the segment's zone speed. Returns whether anything was split.
fn split_offending(
    pts: &mut Vec<Vector3<f64>>,
    speeds: &mut Vec<f64>,
    zoned: bool,
    per_segment: &[(f64, f64)],
    inserted: &mut Vec<Vector3<f64>>,
    opts: &TrajectoryOptions,
) -> bool {
    let mut next = Vec::with_capacity(pts.len() * 2);
    let mut next_speeds = Vec::with_capacity(speeds.len() * 2);
    let mut split_any = false;
    for (i, &(c, _)) in per_segment.iter().enumerate() {
        next.push(pts[i]);
        let (a, b) = (pts[i], pts[i + 1]);
        if c < opts.min_clearance && (b - a).norm() >= 2.0 * opts.min_segment_length {
            let mid = (a + b) * 0.5;
            next.push(mid);
            inserted.push(mid);
            split_any = true;
            if zoned {
                next_speeds.push(speeds[i]);
            }
        }
        if zoned {
            next_speeds.push(speeds[i]);
        }
    }
    next.push(*pts.last().unwrap());
    if split_any {
        *pts = next;
        *speeds = next_speeds;
    }
    split_any
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clearance scan against the blocks near each piece finds what the scan against
    /// every block finds: the same per-piece minimum wherever it is below the threshold, and
    /// the same trajectory minimum, on a tour through a field of 120 blocks.
    ///
    /// Fails if any of those minima differs from the all-blocks scan's.
    #[test]
    fn near_block_clearance_equals_the_all_blocks_scan() {
        let mut blocks = Vec::new();
        for i in 0..12 {
            for j in 0..10 {
                let (x, y) = (1.5 * i as f64 + 0.3 * (j as f64).sin(), 1.7 * j as f64);
                blocks.push(crate::world::Aabb::from_extents([
                    x,
                    x + 0.4,
                    y,
                    y + 0.5,
                    0.0,
                    2.0,
                ]));
            }
        }
        let world = World {
            bounds: crate::world::Aabb::from_extents([-2.0, 20.0, -2.0, 18.0, 0.0, 3.0]),
            blocks,
        };
        let w: Vec<Vector3<f64>> = (0..14)
            .map(|k| {
                let f = k as f64;
                Vector3::new(
                    1.2 * f - 0.5,
                    8.0 + 6.0 * (0.6 * f).sin(),
                    1.0 + 0.4 * (f * 1.7).cos(),
                )
            })
            .collect();
        let t: Vec<f64> = (0..13)
            .map(|k| 0.8 + 0.3 * (k as f64).cos().abs())
            .collect();
        let traj = Trajectory::min_jerk(&w, &t).unwrap();
        for threshold in [0.0, 0.25, 0.6] {
            let mut fast = Vec::new();
            sampled_clearance(&world, &traj, 0.01, threshold, &mut fast);
            let reference = |floor: f64| -> Vec<(f64, f64)> {
                traj.segments()
                    .iter()
                    .map(|seg| scan_segment(seg, 0.01, floor, |p| world.clearance(p)).0)
                    .collect()
            };
            let first = reference(threshold);
            let found = first.iter().map(|m| m.0).fold(f64::INFINITY, f64::min);
            for (i, (a, b)) in fast.iter().zip(&first).enumerate() {
                if b.0 < threshold {
                    assert_eq!(a.0, b.0, "threshold {threshold}, piece {i}");
                }
            }
            let min_fast = fast.iter().map(|m| m.0).fold(f64::INFINITY, f64::min);
            let exact = if found > threshold {
                reference(found)
                    .iter()
                    .map(|m| m.0)
                    .fold(f64::INFINITY, f64::min)
            } else {
                found
            };
            assert_eq!(min_fast, exact, "threshold {threshold}");
        }
    }

    /// The skipping sampler finds what the dense grid finds: every segment's minimum below
    /// the threshold and the trajectory's minimum, bit for bit, in far fewer evaluations.
    #[test]
    fn skipping_sampler_agrees_with_the_dense_grid() {
        use crate::world::Aabb;
        let world = World {
            bounds: Aabb::from_extents([-5.0, 205.0, -5.0, 25.0, 0.0, 30.0]),
            blocks: vec![
                Aabb::from_extents([50.0, 52.0, 0.0, 9.7, 0.0, 30.0]),
                Aabb::from_extents([120.0, 125.0, 10.3, 25.0, 0.0, 12.0]),
            ],
        };
        let w = [
            Vector3::new(0.0, 0.0, 2.0),
            Vector3::new(51.0, 10.0, 3.0),
            Vector3::new(100.0, 5.0, 20.0),
            Vector3::new(122.0, 10.0, 12.6),
            // Through a block: zero clearance, where a segment's scan stops.
            Vector3::new(122.0, 15.0, 6.0),
            Vector3::new(200.0, 20.0, 5.0),
        ];
        let t = crate::trajectory::allocate(&w, &TimeAllocation::default());
        let traj = Trajectory::min_jerk(&w, &t).unwrap();
        let step = 0.01;
        // The dense grid, as the sampler defines it.
        let dense: Vec<(f64, f64)> = traj
            .segments()
            .iter()
            .map(|seg| {
                let vmax = (0..=16)
                    .map(|k| seg.eval(seg.duration() * k as f64 / 16.0)[1].norm())
                    .fold(0.0, f64::max);
                let n = ((1.25 * vmax * seg.duration() / step).ceil() as usize).max(1);
                let mut best = (f64::INFINITY, seg.start_time());
                for k in 0..=n {
                    let tau = seg.duration() * (k as f64 / n as f64);
                    let c = world.clearance(&seg.position(tau));
                    if c < best.0 {
                        best = (c, seg.start_time() + tau);
                    }
                }
                best
            })
            .collect();
        for threshold in [0.0, 0.35, 1.0, 5.0] {
            let mut sparse = Vec::new();
            let evaluated = sampled_clearance(&world, &traj, step, threshold, &mut sparse);
            assert_eq!(sparse.len(), dense.len());
            let min = |v: &[(f64, f64)]| v.iter().map(|x| x.0).fold(f64::INFINITY, f64::min);
            assert_eq!(min(&sparse), min(&dense), "threshold {threshold}");
            for (s, d) in sparse.iter().zip(&dense) {
                assert!(s.0 >= d.0, "never below the dense minimum");
                if d.0 < threshold {
                    assert_eq!(s, d, "a minimum below the threshold is exact");
                } else {
                    assert!(s.0 >= threshold, "above the threshold stays above it");
                }
            }
            let dense_evaluations: usize = traj
                .segments()
                .iter()
                .map(|seg| {
                    let vmax = (0..=16)
                        .map(|k| seg.eval(seg.duration() * k as f64 / 16.0)[1].norm())
                        .fold(0.0, f64::max);
                    ((1.25 * vmax * seg.duration() / step).ceil() as usize).max(1) + 1
                })
                .sum();
            assert!(
                threshold > 1.0 || evaluated * 4 < dense_evaluations,
                "{evaluated} of {dense_evaluations} evaluated"
            );
        }
    }

    #[test]
    fn merge_keeps_endpoints() {
        let a = Vector3::zeros();
        let b = Vector3::new(1.0, 0.0, 0.0);
        let w = [
            a,
            a,
            Vector3::new(0.5, 0.0, 0.0),
            b - Vector3::new(1e-4, 0.0, 0.0),
            b,
        ];
        let m = merge_short(&w, 0.01);
        assert_eq!(m, vec![a, Vector3::new(0.5, 0.0, 0.0), b]);
        assert_eq!(merge_short(&[a, a], 0.01), vec![a]);
    }

    #[test]
    fn refinement_adds_knots_on_the_polyline_inside_their_zones() {
        let x = |v: f64, y: f64| Vector3::new(v, y, 1.0);
        let pts = [x(0.0, 0.0), x(4.0, 0.0), x(4.0, 3.0), x(9.0, 3.0)];
        let limits = KinematicLimits::crazyflie();
        // No speed change: nothing to do.
        let same = refine_zone_boundaries(&pts, &[1.0; 3], &limits, 0.01);
        assert_eq!(same, (pts.to_vec(), vec![1.0; 3]));
        let (p, s) = refine_zone_boundaries(&pts, &[1.0, 0.3, 0.3], &limits, 0.01);
        assert_eq!(s.len() + 1, p.len());
        assert!(p.len() > pts.len() + 4, "{p:?}");
        for q in &pts {
            assert!(p.contains(q));
        }
        // Each new point is on its input segment and carries that segment's speed; knots stay
        // clear of the corner at (4, 3) and are ordered along the path.
        let mut arc = 0.0;
        for (k, w) in p.windows(2).enumerate() {
            let on = pts.windows(2).position(|seg| {
                let d = seg[1] - seg[0];
                let u0 = (w[0] - seg[0]).dot(&d) / d.norm_squared();
                let u1 = (w[1] - seg[0]).dot(&d) / d.norm_squared();
                (0.0..=1.0).contains(&u0)
                    && (0.0..=1.0).contains(&u1)
                    && u1 > u0
                    && (w[0] - (seg[0] + d * u0)).norm() < 1e-12
                    && (w[1] - (seg[0] + d * u1)).norm() < 1e-12
            });
            let i = on.expect("sub-segment of an input segment");
            assert_eq!(s[k], [1.0, 0.3, 0.3][i]);
            arc += (w[1] - w[0]).norm();
            if w[1] != x(4.0, 3.0) && w[0] != x(4.0, 3.0) {
                continue;
            }
            assert!((w[1] - w[0]).norm() >= 0.25 * 3.0 - 1e-12 || pts.contains(&w[0]));
        }
        assert!((arc - 12.0).abs() < 1e-9);
    }

    #[test]
    fn merge_zoned_keeps_the_lowest_speed_of_merged_segments() {
        let x = |v: f64| Vector3::new(v, 0.0, 0.0);
        // 0 → 0.5 (2.0), 0.5 → 0.505 (0.5, dropped point), 0.505 → 1.0 (3.0), 1.0 → 1.0001 (1.0,
        // crowds the goal: the last interior point goes), 1.0001 → 2.0 (4.0).
        let w = [x(0.0), x(0.5), x(0.505), x(1.0), x(1.0001), x(2.0)];
        let s = [2.0, 0.5, 3.0, 1.0, 4.0];
        let (p, v) = merge_short_zoned(&w, &s, 0.01);
        assert_eq!(p, vec![x(0.0), x(0.5), x(1.0), x(2.0)]);
        assert_eq!(v, vec![2.0, 0.5, 1.0]);
        assert_eq!(p, merge_short(&w, 0.01));
        // Crowding the goal: the popped segment's speed joins the last one.
        let w = [x(0.0), x(1.0), x(1.005)];
        let (p, v) = merge_short_zoned(&w, &[2.0, 0.7], 0.01);
        assert_eq!((p, v), (vec![x(0.0), x(1.005)], vec![0.7]));
        let (p, v) = merge_short_zoned(&[x(0.0), x(1.0), x(1.005)], &[0.6, 2.0], 0.01);
        assert_eq!((p, v), (vec![x(0.0), x(1.005)], vec![0.6]));
        // Nothing to merge: unchanged; degenerate inputs.
        let w = [x(0.0), x(1.0), x(2.0)];
        assert_eq!(
            merge_short_zoned(&w, &[1.0, 2.0], 0.01),
            (w.to_vec(), vec![1.0, 2.0])
        );
        assert!(merge_short_zoned(&[x(0.0), x(0.0)], &[1.0], 0.01)
            .1
            .is_empty());
        assert_eq!(
            merge_short_zoned(&[x(3.0)], &[], 0.01),
            (vec![x(3.0)], vec![])
        );
    }
}
