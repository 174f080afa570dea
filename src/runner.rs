//! Fly a mission: plan → trajectory → position loop against a [`VehicleLink`], then score it.
//!
//! The runner owns the order of things and the metrics of DESIGN §5; it decides nothing about
//! transport. The same `fly` drives the in-process harness and the MAVLink UDP vehicle.

use crate::control::{Gains, PositionController, StatePredictor, VehicleBelief, GRAVITY};
use crate::mission::Mission;
use crate::occupancy::OccupancyGrid;
use crate::planner::{self, Plan, PlanError, PlanOptions};
use crate::trajectory::{self, FlatOutput, TimeAllocation, Trajectory, TrajectoryOptions};
use crate::vehicle::VehicleLink;
use nalgebra::Vector3;
use qp_sitl::params::VehicleParams;
use qp_sitl::VehicleState;
use serde::Serialize;
use std::time::Instant;

/// Speed at which a vehicle counts as stopped at the goal, m/s (DESIGN §5).
pub const STOPPED_SPEED: f64 = 0.03;
/// Distance within which the goal counts as reached, m (DESIGN §5).
pub const GOAL_TOLERANCE: f64 = 0.05;

/// Everything that shapes a flight besides the mission.
#[derive(Debug, Clone)]
pub struct FlyConfig {
    /// The simulated vehicle (truth).
    pub vehicle: VehicleParams,
    /// What the controller believes; `None` = the truth (no model mismatch).
    pub belief: Option<VehicleBelief>,
    pub gains: Gains,
    /// Position-loop rate, Hz.
    pub control_rate_hz: f64,
    /// `None`: respect the vehicle limits (mission `max_speed`/`max_accel` or defaults).
    pub allocation: Option<TimeAllocation>,
    /// How long to wait after the trajectory ends for the vehicle to settle at the goal, s.
    pub settle_timeout_s: f64,
    /// Known delays the position loop compensates by prediction (zero: off).
    pub latency: LatencyCompensation,
}

/// The delays the controller knows about and predicts over, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LatencyCompensation {
    /// Age of the state when it arrives (motion capture + network).
    pub mocap: f64,
    /// Delay from sending a setpoint to the vehicle acting on it (radio).
    pub radio: f64,
}

impl Default for FlyConfig {
    fn default() -> Self {
        FlyConfig {
            vehicle: VehicleParams::preset("crazyflie").expect("built-in preset"),
            belief: None,
            gains: Gains::tuned(),
            control_rate_hz: 100.0,
            allocation: None,
            settle_timeout_s: 10.0,
            latency: LatencyCompensation::default(),
        }
    }
}

impl FlyConfig {
    pub fn belief(&self) -> VehicleBelief {
        self.belief
            .unwrap_or_else(|| VehicleBelief::from_params(&self.vehicle))
    }

    pub fn control_period(&self) -> f64 {
        1.0 / self.control_rate_hz
    }
}

/// Why a mission could not be prepared: all of these are "bad input" (exit code 2).
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error("{file}: planning leg {leg} ({from:?} → {to:?})")]
    Plan {
        file: String,
        leg: usize,
        from: [f64; 3],
        to: [f64; 3],
        #[source]
        source: Box<PlanError>,
    },
    #[error("{file}: trajectory")]
    Trajectory {
        file: String,
        #[source]
        source: trajectory::TrajectoryError,
    },
}

/// A mission with its plan and trajectory, ready to fly.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub mission: Mission,
    /// One plan per leg (start → waypoints… → goal).
    pub legs: Vec<Plan>,
    /// Dense A* path of all legs, for plots.
    pub dense_path: Vec<Vector3<f64>>,
    /// Pruned waypoints of all legs.
    pub waypoints: Vec<Vector3<f64>>,
    pub trajectory: Trajectory,
    pub fit: trajectory::FitReport,
    pub planning_ms: f64,
    pub trajectory_ms: f64,
}

impl Prepared {
    /// Length of the pruned path, m.
    pub fn path_length(&self) -> f64 {
        polyline_length(&self.waypoints)
    }
}

/// The time allocation used when the config does not set one.
pub fn default_allocation(mission: &Mission) -> TimeAllocation {
    TimeAllocation::Limits {
        max_speed: mission
            .max_speed
            .unwrap_or(trajectory::timing::CRAZYFLIE_MAX_SPEED),
        max_accel: mission
            .max_accel
            .unwrap_or(trajectory::timing::CRAZYFLIE_MAX_ACCEL),
    }
}

/// Plan every leg and fit one trajectory through all of them.
pub fn prepare(mission: &Mission, cfg: &FlyConfig) -> Result<Prepared, PrepareError> {
    let file = mission.source.display().to_string();
    let t0 = Instant::now();
    let opts = PlanOptions {
        resolution: mission.resolution,
        inflation: mission.inflation(),
    };
    let grid = OccupancyGrid::build(&mission.world, opts.resolution, opts.inflation);
    let route = mission.route();
    let mut legs = Vec::new();
    let mut dense: Vec<Vector3<f64>> = Vec::new();
    let mut waypoints: Vec<Vector3<f64>> = Vec::new();
    for (i, pair) in route.windows(2).enumerate() {
        let plan = planner::plan_on_grid(&grid, &mission.world, pair[0], pair[1], &opts).map_err(
            |source| PrepareError::Plan {
                file: file.clone(),
                leg: i,
                from: pair[0].into(),
                to: pair[1].into(),
                source: Box::new(source),
            },
        )?;
        let skip = usize::from(!waypoints.is_empty());
        dense.extend(plan.dense_path.iter().skip(skip).copied());
        waypoints.extend(plan.waypoints.iter().skip(skip).copied());
        legs.push(plan);
    }
    let planning_ms = t0.elapsed().as_secs_f64() * 1e3;

    let t1 = Instant::now();
    let allocation = cfg
        .allocation
        .unwrap_or_else(|| default_allocation(mission));
    let topts = TrajectoryOptions {
        allocation,
        thrust: Some(trajectory::ThrustLimit {
            thrust_to_mass: cfg.vehicle.max_thrust().0 / cfg.vehicle.mass,
            fraction: trajectory::timing::CRAZYFLIE_THRUST_FRACTION,
        }),
        min_clearance: mission.robot_radius + 0.5 * mission.margin,
        ..TrajectoryOptions::default()
    };
    let fitted = trajectory::fit(&mission.world, &waypoints, &topts)
        .map_err(|source| PrepareError::Trajectory { file, source })?;
    let trajectory_ms = t1.elapsed().as_secs_f64() * 1e3;

    Ok(Prepared {
        mission: mission.clone(),
        legs,
        dense_path: dense,
        waypoints,
        trajectory: fitted.trajectory,
        fit: fitted.report,
        planning_ms,
        trajectory_ms,
    })
}

/// One control tick as flown.
#[derive(Debug, Clone, Copy)]
pub struct Tick {
    /// Time since the flight started, s (simulated).
    pub t: f64,
    /// What the controller was told (the observed state: delayed and noisy with mocap faults).
    pub state: VehicleState,
    /// The simulator's ground truth at this tick, where the link exposes it.
    pub truth: Option<VehicleState>,
    /// The reference at this tick's time (what tracking error is measured against).
    pub reference: FlatOutput,
    pub output: crate::control::ControlOutput,
}

/// How a flight ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    ReachedGoal,
    /// A fixed-duration run (step or hover test) ran its course.
    Completed,
    /// The vehicle did not settle at the goal within the timeout.
    Timeout,
    /// Tracking error grew beyond any recovery (or the state went non-finite).
    Diverged,
}

/// A flown mission: the log and how it ended.
#[derive(Debug, Clone)]
pub struct Flight {
    pub ticks: Vec<Tick>,
    pub ending: Ending,
    /// Time at which the vehicle first stood still within tolerance of the goal.
    pub reached_at: Option<f64>,
    pub wall_time_s: f64,
}

impl Flight {
    pub fn sim_time_s(&self) -> f64 {
        self.ticks.last().map(|t| t.t).unwrap_or(0.0)
    }

    /// Fill in ground truth from a log of true states (e.g. the UDP SITL's), matched by time
    /// stamp to the millisecond.
    pub fn attach_truth(&mut self, truth_log: &[VehicleState]) {
        let by_ms: std::collections::HashMap<u64, &VehicleState> = truth_log
            .iter()
            .map(|s| (s.time.micros() / 1000, s))
            .collect();
        for tick in &mut self.ticks {
            if let Some(s) = by_ms.get(&(tick.state.time.micros() / 1000)) {
                tick.truth = Some(**s);
            }
        }
    }
}

impl Tick {
    /// Where the vehicle really was: ground truth if known, else the observation.
    pub fn position(&self) -> Vector3<f64> {
        self.truth.as_ref().unwrap_or(&self.state).position
    }
}

/// Fly the prepared trajectory: start at rest at the start point (the course convention), track
/// the trajectory, and hold the goal until the vehicle has stopped there.
pub fn fly(
    prep: &Prepared,
    vehicle: &mut dyn VehicleLink,
    cfg: &FlyConfig,
) -> anyhow::Result<Flight> {
    let traj = &prep.trajectory;
    let goal = prep.mission.goal;
    let t_end = traj.duration();
    let timeout = prep
        .mission
        .timeout
        .map(|t| t.max(t_end))
        .unwrap_or(t_end + cfg.settle_timeout_s);
    let mut reached_at = None;
    let mut flight = track(traj, vehicle, cfg, |tick| {
        let real = tick.truth.as_ref().unwrap_or(&tick.state);
        if tick.t >= t_end
            && (real.position - goal).norm() <= GOAL_TOLERANCE
            && real.velocity.norm() <= STOPPED_SPEED
        {
            reached_at = Some(tick.t);
            Some(Ending::ReachedGoal)
        } else if tick.t > timeout {
            Some(Ending::Timeout)
        } else {
            None
        }
    })?;
    flight.reached_at = reached_at;
    Ok(flight)
}

/// The position loop: track `traj` one control tick at a time until `stop` returns an ending
/// (or the vehicle diverges). Shared by [`fly`], step tests and hover tests.
pub fn track(
    traj: &Trajectory,
    vehicle: &mut dyn VehicleLink,
    cfg: &FlyConfig,
    mut stop: impl FnMut(&Tick) -> Option<Ending>,
) -> anyhow::Result<Flight> {
    let wall = Instant::now();
    let dt = cfg.control_period();
    let mut ctrl = PositionController::new(cfg.gains, cfg.belief());
    let mut predictor = StatePredictor::new(cfg.latency.mocap + cfg.latency.radio, dt);
    let mass = ctrl.belief.mass;

    vehicle.arm()?;
    let mut ticks = Vec::with_capacity(((traj.duration() / dt) as usize + 1024).min(1 << 22));
    let mut t0 = None;
    let mut last_t = None;
    let ending = loop {
        let state = vehicle.next_state()?;
        let t_abs = state.time.secs();
        let t = t_abs - *t0.get_or_insert(t_abs);
        let step = last_t.map(|lt| t - lt).unwrap_or(0.0);
        last_t = Some(t);
        let truth = vehicle.truth();
        let reference = traj.sample(t);
        // Act on where the vehicle will be when the command takes effect.
        let predicted = predictor.predict(&state);
        let command_ref = if cfg.latency.radio > 0.0 {
            traj.sample(t + cfg.latency.radio)
        } else {
            reference
        };
        let output = ctrl.update(&predicted, &command_ref, step);
        predictor.record(output.force / mass - Vector3::z() * GRAVITY);
        vehicle.send_target(&output.target, state.time)?;
        let tick = Tick {
            t,
            state,
            truth,
            reference,
            output,
        };
        ticks.push(tick);
        let finite = state
            .position
            .iter()
            .chain(state.velocity.iter())
            .all(|c| c.is_finite());
        if !finite || (state.position - reference.pos).norm() > 5.0 {
            break Ending::Diverged;
        }
        if let Some(e) = stop(&tick) {
            break e;
        }
    };
    Ok(Flight {
        ticks,
        ending,
        reached_at: None,
        wall_time_s: wall.elapsed().as_secs_f64(),
    })
}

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
}

/// Score a flight. Tracking error is sampled every control tick over the trajectory's duration;
/// clearance along the flown path sampled ≤ 1 cm apart; collided = clearance < robot radius.
/// Both use ground truth where the flight has it (the observed state otherwise).
pub fn metrics(prep: &Prepared, flight: &Flight) -> Metrics {
    let t_end = prep.trajectory.duration();
    let mut sq = 0.0;
    let mut n = 0usize;
    let mut max_err: f64 = 0.0;
    for tick in flight.ticks.iter().filter(|k| k.t <= t_end + 1e-9) {
        let e = (tick.position() - tick.reference.pos).norm();
        sq += e * e;
        n += 1;
        max_err = max_err.max(e);
    }
    let positions: Vec<Vector3<f64>> = flight.ticks.iter().map(Tick::position).collect();
    let min_clearance = path_clearance(&prep.mission.world, &positions, 0.01);
    let saturated = flight.ticks.iter().filter(|k| k.output.saturated).count();
    let sim_time = flight.sim_time_s();
    let reached = flight.ending == Ending::ReachedGoal;
    Metrics {
        mission: prep.mission.name.clone(),
        reached_goal: reached,
        collided: min_clearance < prep.mission.robot_radius,
        min_clearance_m: min_clearance,
        rms_error_m: if n > 0 { (sq / n as f64).sqrt() } else { 0.0 },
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
        ending: flight.ending,
    }
}

/// Minimum clearance along a polyline, sampled at most `step` apart.
pub fn path_clearance(world: &crate::world::World, points: &[Vector3<f64>], step: f64) -> f64 {
    match points {
        [] => f64::INFINITY,
        [p] => world.clearance(p),
        _ => points
            .windows(2)
            .map(|w| world.segment_clearance(&w[0], &w[1], step))
            .fold(f64::INFINITY, f64::min),
    }
}

pub fn polyline_length(points: &[Vector3<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}
