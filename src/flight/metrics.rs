//! The figures of DESIGN §5 for a flown mission: goal reached, collision, clearance, tracking
//! error, flight time, path lengths, timings — scored on ground truth where the link has it.

use super::prepare::Prepared;
use super::track::{Ending, Flight, Tick};
use crate::world::{point_segment_distance, polyline_length, World};
use nalgebra::Vector3;
use serde::Serialize;

/// The figures of DESIGN §5, as `fly --json` prints them.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Metrics {
    pub mission: String,
    pub reached_goal: bool,
    pub collided: bool,
    pub min_clearance_m: f64,
    pub rms_error_m: f64,
    pub max_error_m: f64,
    /// Time from the start until the vehicle stood still at the goal (or the flight's end).
    pub flight_time_s: f64,
    /// Length of the planned (pruned) path.
    pub path_length_m: f64,
    /// Length of the path actually flown.
    pub flown_path_m: f64,
    pub planning_ms: f64,
    pub trajectory_ms: f64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub real_time_factor: f64,
    /// Fraction of control ticks whose command saturated (thrust clamp or tilt limit).
    pub saturated_fraction: f64,
    pub ending: Ending,
    /// The position controller (`se3`, `pid`, `mellinger`, `indi`).
    pub controller: crate::control::ControllerKind,
    /// The profile the trajectory was timed with (`lab`, `race`, or `limits`/`seed`).
    pub profile: String,
    /// What the trajectory minimised (`jerk`, `snap`).
    pub objective: String,
    /// Peaks of the reference, sampled every millisecond: thrust |a + g e3| over the believed
    /// maximum, tilt of it from vertical, body rate |j_⊥| / |a + g e3|, speed.
    pub peak_thrust_fraction: f64,
    pub peak_tilt_deg: f64,
    pub peak_body_rate_rad_s: f64,
    pub peak_speed_m_s: f64,
    /// Peaks of the flight (ground truth where known): the commanded normalised thrust, the
    /// vehicle's tilt, |body rate| (roll and pitch), speed.
    pub flown_peak_thrust_fraction: f64,
    pub flown_peak_tilt_deg: f64,
    pub flown_peak_body_rate_rad_s: f64,
    pub flown_peak_speed_m_s: f64,
    /// Repairs of the plan in flight (unknown or changing maps; 0 otherwise), and the wall time
    /// they took, median and 95th percentile, ms (0 without repairs).
    pub replans: usize,
    pub replan_ms_p50: f64,
    pub replan_ms_p95: f64,
    /// Of `replans`, those whose search started afresh (MPGAA* seeded its heuristic over the
    /// whole grid: a leg searched for the first time in flight, a grid of another resolution)
    /// rather than from what earlier searches learned. Freed cells do not: they lower it.
    pub full_replans: usize,
    /// Of `replans`, those whose trajectory could be fitted only from rest: no trajectory from
    /// the moving reference along the path found kept the clearance, so the vehicle braked to
    /// a hold first.
    pub refits_from_rest: usize,
    /// Learned obstacle boxes the map forgot (rays passed through them and measured far
    /// beyond: a door that opened); 0 on a map that only learns. On a static world every one
    /// would be a real obstacle forgotten.
    pub forgotten_boxes: u64,
    /// Why a failsafe ended a replanning flight (the range sensor stopped; a path found that no
    /// trajectory could fly, even from rest; no free cell to search from); `null` otherwise.
    pub failsafe_reason: Option<String>,
    /// How far the flown path (ground truth where known) passed from the mission's waypoint it
    /// came least close to, m: each waypoint's closest approach, the largest of them; `null`
    /// for a mission without waypoints.
    pub waypoint_miss_m: Option<f64>,
}

/// RMS and maximum of tracking errors, and how many (both 0 for none): the one definition
/// of the tracking figures, for flights and for `compare`'s steps.
pub fn rms_and_max(errors: impl IntoIterator<Item = f64>) -> (f64, f64, usize) {
    let (mut sq, mut max, mut n) = (0.0, 0.0f64, 0usize);
    for e in errors {
        sq += e * e;
        max = max.max(e);
        n += 1;
    }
    (if n > 0 { (sq / n as f64).sqrt() } else { 0.0 }, max, n)
}

/// Score a flight. Tracking error is sampled every control tick over the trajectory's duration;
/// clearance along the flown path sampled ≤ 1 cm apart; collided = clearance < robot radius.
/// Both use ground truth where the flight has it (the observed state otherwise).
pub fn metrics(prep: &Prepared, flight: &Flight) -> Metrics {
    let t_end = flight.reference_end(prep);
    let (rms, max_err, _) = rms_and_max(
        flight
            .ticks
            .iter()
            .filter(|k| k.t <= t_end + 1e-9)
            .map(|tick| (tick.position() - tick.reference.pos).norm()),
    );
    let positions: Vec<Vector3<f64>> = flight.ticks.iter().map(Tick::position).collect();
    let min_clearance = truth_clearance(&prep.mission, flight);
    let saturated = flight.ticks.iter().filter(|k| k.output.saturated).count();
    let sim_time = flight.sim_time_s();
    let reached = flight.ending == Ending::ReachedGoal;
    let collided = min_clearance < prep.mission.robot_radius;
    let flown = flown_peaks(flight);
    let replan_ms: Vec<f64> = flight
        .discovery
        .iter()
        .flat_map(|d| d.replans.iter().map(|r| r.ms))
        .collect();
    Metrics {
        mission: prep.mission.name.clone(),
        reached_goal: reached,
        collided,
        min_clearance_m: min_clearance,
        rms_error_m: rms,
        max_error_m: max_err,
        flight_time_s: flight.reached_at.unwrap_or(sim_time),
        path_length_m: prep.path_length(),
        flown_path_m: polyline_length(&positions),
        planning_ms: prep.planning_ms,
        trajectory_ms: prep.trajectory_ms,
        sim_time_s: sim_time,
        wall_time_s: flight.wall_time_s,
        real_time_factor: if flight.wall_time_s > 0.0 {
            sim_time / flight.wall_time_s
        } else {
            f64::INFINITY
        },
        saturated_fraction: if flight.ticks.is_empty() {
            0.0
        } else {
            saturated as f64 / flight.ticks.len() as f64
        },
        // A collision is the verdict that matters most, whatever ended the loop.
        ending: if collided {
            Ending::Collision
        } else {
            flight.ending
        },
        controller: flight.controller,
        profile: prep.profile.clone(),
        objective: prep.objective.name().into(),
        peak_thrust_fraction: prep.peaks.thrust_fraction,
        peak_tilt_deg: prep.peaks.tilt_deg,
        peak_body_rate_rad_s: prep.peaks.body_rate_rad_s,
        peak_speed_m_s: prep.peaks.speed_m_s,
        flown_peak_thrust_fraction: flown.thrust_fraction,
        flown_peak_tilt_deg: flown.tilt_deg,
        flown_peak_body_rate_rad_s: flown.body_rate_rad_s,
        flown_peak_speed_m_s: flown.speed_m_s,
        replans: replan_ms.len(),
        replan_ms_p50: percentile(&replan_ms, 0.5),
        replan_ms_p95: percentile(&replan_ms, 0.95),
        full_replans: flight
            .discovery
            .iter()
            .flat_map(|d| d.replans.iter().filter(|r| r.full))
            .count(),
        refits_from_rest: flight.discovery.as_ref().map_or(0, |d| d.refits_from_rest),
        forgotten_boxes: flight.discovery.as_ref().map_or(0, |d| d.forgotten),
        failsafe_reason: flight.discovery.as_ref().and_then(|d| {
            d.sensor_lost_at
                .map(|t| format!("the range sensor stopped at t = {t:.2} s"))
                .or_else(|| d.stuck.clone())
        }),
        waypoint_miss_m: waypoint_miss(&prep.mission.waypoints, &positions),
    }
}

/// The largest over `waypoints` of the closest approach of the polyline `path` (`None`
/// without waypoints).
fn waypoint_miss(waypoints: &[Vector3<f64>], path: &[Vector3<f64>]) -> Option<f64> {
    let closest = |w: &Vector3<f64>| match path {
        [] => f64::INFINITY,
        [p] => (p - w).norm(),
        _ => path
            .windows(2)
            .map(|s| point_segment_distance(w, &s[0], &s[1]))
            .fold(f64::INFINITY, f64::min),
    };
    waypoints.iter().map(closest).reduce(f64::max)
}

/// The `q` quantile of `v` (nearest rank; 0 when empty).
fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1;
    s[k]
}

/// Clearance of the flown path from the truth: the map's blocks and those the autopilot's map
/// lacked (sampled ≤ 1 cm apart), and each dynamic block while it exists (judged at each tick's
/// time, between consecutive positions).
pub fn truth_clearance(mission: &crate::mission::Mission, flight: &Flight) -> f64 {
    let positions: Vec<Vector3<f64>> = flight.ticks.iter().map(Tick::position).collect();
    let mut c = path_clearance(&mission.truth_world(), &positions, 0.01);
    for d in &mission.dynamic_blocks {
        let present = World {
            bounds: mission.world.bounds,
            blocks: vec![d.block],
        };
        for w in flight.ticks.windows(2) {
            if d.present(w[0].t) || d.present(w[1].t) {
                let s = present.segment_clearance(&w[0].position(), &w[1].position(), 0.01);
                c = c.min(s);
            }
        }
    }
    c
}

/// The peaks of a flight over its ticks (ground truth where known).
pub fn flown_peaks(flight: &Flight) -> crate::trajectory::ReferencePeaks {
    let mut p = crate::trajectory::ReferencePeaks::default();
    for tick in &flight.ticks {
        let s = tick.truth.as_ref().unwrap_or(&tick.state);
        let b3 = s.attitude * Vector3::z();
        p.thrust_fraction = p.thrust_fraction.max(tick.output.target.thrust.0);
        p.tilt_deg = p.tilt_deg.max(b3.z.clamp(-1.0, 1.0).acos().to_degrees());
        p.body_rate_rad_s = p.body_rate_rad_s.max(s.body_rates.xy().norm());
        p.speed_m_s = p.speed_m_s.max(s.velocity.norm());
    }
    p
}

/// Minimum clearance along a polyline, sampled at most `step` apart.
pub fn path_clearance(world: &World, points: &[Vector3<f64>], step: f64) -> f64 {
    match points {
        [] => f64::INFINITY,
        [p] => world.clearance(p),
        _ => points
            .windows(2)
            .map(|w| world.segment_clearance(&w[0], &w[1], step))
            .fold(f64::INFINITY, f64::min),
    }
}
