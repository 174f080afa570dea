//! The position loop: track a trajectory against a [`VehicleLink`] one control tick at a time
//! (100 Hz by default), logging every tick, until the caller's stop rule or divergence ends it.
//!
//! Why it exists: the same loop flies a prepared mission ([`fly`]: hold the goal until the
//! vehicle has stopped there), the step and hover tests, over the in-process harness and the
//! MAVLink UDP vehicle alike. It owns the order of things per tick — state in, prediction over
//! known latency, the position controller, setpoint out — and decides nothing about transport. It reads
//! the wall clock only for the flight's `wall_time_s`.

use super::prepare::Prepared;
use crate::control::{Controller, ControllerKind, Gains, StatePredictor, VehicleBelief};
use crate::trajectory::{FlatOutput, Objective, TimeAllocation, Trajectory};
use crate::vehicle::VehicleLink;
use nalgebra::Vector3;
use qp_sitl::params::{FlightProfile, VehicleParams};
use qp_wire::state::RangeReading;
use qp_wire::units::GRAVITY;
use qp_wire::VehicleState;
use serde::Serialize;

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
    /// The position controller (`--controller`); its gains: `gains` for SE(3), the vehicle
    /// file's `controllers` for the others.
    pub controller: ControllerKind,
    pub gains: Gains,
    /// Position-loop rate, Hz.
    pub control_rate_hz: f64,
    /// `None`: respect the vehicle limits (mission `max_speed`/`max_accel` or defaults).
    pub allocation: Option<TimeAllocation>,
    /// How long to wait after the trajectory ends for the vehicle to settle at the goal, s.
    pub settle_timeout_s: f64,
    /// In a flight that discovers its map: how long to hold after the range sensor stops
    /// before descending onto what is below, s.
    pub sensor_lost_hold_s: f64,
    /// Known delays the position loop compensates by prediction (zero: off).
    pub latency: LatencyCompensation,
    /// The flight profile the default allocation times with (`lab`, `race`).
    pub profile: String,
    /// Its limits, when the command line changed them; `None`: the vehicle file's profile.
    pub profile_limits: Option<FlightProfile>,
    /// What the trajectory minimises (jerk by default, or snap), under any allocation.
    pub objective: Objective,
    /// Watches each tick as it is flown (`fly --view`); `None`: nobody does.
    pub observer: Option<TickObserver>,
    /// Keep a replanning flight's scene changes in [`Flight::scene`] (for `flight.mcap`).
    pub record_scene: bool,
    /// Whether a discovering flight's learned map forgets obstacles rays see through
    /// ([`crate::mapping`]); `false` keeps every ghost (what a flight did before forgetting:
    /// for comparisons).
    pub forget_learned: bool,
}

/// Something that watches each tick as it is flown (the live view, [`crate::view::live`]), and
/// if it asks, each change of what a replanning reference knows and flies
/// ([`super::scene::SceneChange`]). It is called in the loop, so it must only hand things on:
/// no I/O, no blocking.
#[derive(Clone)]
pub struct TickObserver {
    tick: std::sync::Arc<dyn Fn(&Tick) + Send + Sync>,
    scene: Option<SceneFn>,
}

/// What watches the scene changes.
type SceneFn = std::sync::Arc<dyn Fn(&super::scene::SceneChange) + Send + Sync>;

impl TickObserver {
    pub fn new(f: impl Fn(&Tick) + Send + Sync + 'static) -> Self {
        TickObserver {
            tick: std::sync::Arc::new(f),
            scene: None,
        }
    }

    /// Hand it a tick (what the loop does each tick).
    pub fn observe(&self, tick: &Tick) {
        (self.tick)(tick)
    }

    /// Also watch the scene changes of a replanning flight.
    pub fn with_scene(
        mut self,
        f: impl Fn(&super::scene::SceneChange) + Send + Sync + 'static,
    ) -> Self {
        self.scene = Some(std::sync::Arc::new(f));
        self
    }
}

impl std::fmt::Debug for TickObserver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TickObserver")
    }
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
            controller: ControllerKind::Se3,
            gains: Gains::tuned(),
            control_rate_hz: 100.0,
            allocation: None,
            settle_timeout_s: 10.0,
            sensor_lost_hold_s: 2.0,
            latency: LatencyCompensation::default(),
            profile: "lab".into(),
            profile_limits: None,
            objective: Objective::Jerk,
            observer: None,
            record_scene: false,
            forget_learned: true,
        }
    }
}

impl FlyConfig {
    pub fn belief(&self) -> VehicleBelief {
        self.belief
            .unwrap_or_else(|| VehicleBelief::from_params(&self.vehicle))
    }

    /// The limits of [`FlyConfig::profile`]: the command line's, else the vehicle file's (the
    /// model-mismatch flags never change a profile), else `lab`.
    pub fn flight_profile(&self) -> FlightProfile {
        self.profile_limits.unwrap_or_else(|| {
            self.vehicle
                .profiles
                .get(&self.profile)
                .copied()
                .unwrap_or(self.vehicle.profiles.lab)
        })
    }

    /// What `--json` reports as `profile`: the profile, or the allocation that replaced it.
    pub fn profile_name(&self) -> String {
        match self.allocation {
            Some(TimeAllocation::Seed) => "seed".into(),
            Some(TimeAllocation::Limits { .. }) => "limits".into(),
            _ => self.profile.clone(),
        }
    }

    pub fn control_period(&self) -> f64 {
        1.0 / self.control_rate_hz
    }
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
    /// The map learned in flight leaves no way to the goal; the vehicle held where it was.
    NoPath,
    /// A failsafe ended the flight short of the goal: the range sensor of a discovering flight
    /// stopped, and the vehicle held, then landed; or a path was found but no trajectory along
    /// it could be flown, even from rest, and the vehicle held.
    Failsafe,
    /// The vehicle came within the robot radius of a block or a bound (or, in a swarm, in
    /// contact with another vehicle) at some instant: judged on the truth after the flight
    /// ([`super::metrics`]), never what ended the loop.
    Collision,
}

/// A flown mission: the log and how it ended.
#[derive(Debug, Clone)]
pub struct Flight {
    pub ticks: Vec<Tick>,
    pub ending: Ending,
    /// Time at which the vehicle first stood still within tolerance of the goal.
    pub reached_at: Option<f64>,
    pub wall_time_s: f64,
    /// What a flight over an unknown or changing map learned and replanned (`None`: the map
    /// was known and the prepared trajectory was flown).
    pub discovery: Option<super::replan::Discovery>,
    /// The position controller that flew it.
    pub controller: ControllerKind,
    /// A replanning flight's scene changes (learned map, repairs), when
    /// [`FlyConfig::record_scene`] asked for them.
    pub scene: Vec<super::scene::SceneChange>,
}

impl Flight {
    /// Flight time at which the (last) reference trajectory ends.
    pub fn reference_end(&self, prep: &Prepared) -> f64 {
        self.discovery
            .as_ref()
            .map_or(prep.trajectory.duration(), |d| d.reference_end)
    }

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
    let mut reached_at = None;
    let mut stop = |tick: &Tick, t_end: f64, no_path: bool, failsafe: bool| {
        let e = goal_ending(&prep.mission, cfg, tick, t_end, no_path, failsafe);
        if e == Some(Ending::ReachedGoal) {
            reached_at = Some(tick.t);
        }
        e
    };
    let mut flight = if prep.mission.discovers() {
        let mut r = super::replan::Replanner::new(prep, cfg.sensor_lost_hold_s);
        r.set_forgetting(cfg.forget_learned);
        let mut flight = track_with(&mut r, vehicle, cfg, |tick, r| {
            stop(tick, r.end(), r.no_path(), r.failsafe())
        })?;
        flight.discovery = Some(r.into_discovery());
        flight
    } else {
        let t_end = prep.trajectory.duration();
        track(&prep.trajectory, vehicle, cfg, |tick| {
            stop(tick, t_end, false, false)
        })?
    };
    flight.reached_at = reached_at;
    Ok(flight)
}

/// The stop rule of a mission flight at `tick` (DESIGN §5, on the truth where the link has
/// it): the goal is reached once the reference has ended (`t_end`) and the vehicle stands
/// still within tolerance of it; a flight with no path ends when it has stopped; a failsafe
/// once it has stopped after `t_end`; a timeout past the mission's `timeout` (or `t_end` plus
/// the config's settle time). `None`: fly on. [`fly`] and each vehicle of a swarm use it.
pub fn goal_ending(
    mission: &crate::mission::Mission,
    cfg: &FlyConfig,
    tick: &Tick,
    t_end: f64,
    no_path: bool,
    failsafe: bool,
) -> Option<Ending> {
    let settle = mission
        .timeout
        .map(|t| t.max(t_end))
        .unwrap_or(t_end + cfg.settle_timeout_s);
    let real = tick.truth.as_ref().unwrap_or(&tick.state);
    if tick.t >= t_end
        && (real.position - mission.goal).norm() <= GOAL_TOLERANCE
        && real.velocity.norm() <= STOPPED_SPEED
    {
        Some(Ending::ReachedGoal)
    } else if no_path && real.velocity.norm() <= STOPPED_SPEED {
        Some(Ending::NoPath)
    } else if failsafe && tick.t >= t_end && real.velocity.norm() <= STOPPED_SPEED {
        Some(Ending::Failsafe)
    } else if tick.t > settle {
        Some(Ending::Timeout)
    } else {
        None
    }
}

/// What the position loop tracks: a fixed trajectory, or one that changes in flight.
pub trait Reference {
    /// The reference at flight time `t`.
    fn sample(&self, t: f64) -> FlatOutput;
    /// Learn from the tick's believed state and the range readings that arrived with it
    /// (before the tick's reference is sampled). A fixed trajectory ignores them.
    fn observe(&mut self, t: f64, state: &VehicleState, ranges: &[RangeReading]) {
        let _ = (t, state, ranges);
    }
    /// What a reference that changes in flight knows and flies now, for the view; `None`: a
    /// fixed trajectory.
    fn picture(&self) -> Option<super::scene::Picture<'_>> {
        None
    }
}

impl Reference for Trajectory {
    fn sample(&self, t: f64) -> FlatOutput {
        Trajectory::sample(self, t)
    }
}

impl Reference for super::replan::Replanner {
    fn sample(&self, t: f64) -> FlatOutput {
        super::replan::Replanner::sample(self, t)
    }
    fn observe(&mut self, t: f64, state: &VehicleState, ranges: &[RangeReading]) {
        super::replan::Replanner::observe(self, t, state, ranges)
    }
    fn picture(&self) -> Option<super::scene::Picture<'_>> {
        let (dense, waypoints, trajectory, t0) = self.current_plan();
        Some(super::scene::Picture {
            revision: self.revision(),
            learned: self.learned_boxes(),
            replans: self.replans(),
            dense,
            waypoints,
            trajectory,
            t0,
            hold: self.held(),
        })
    }
}

/// The position loop: track `traj` one control tick at a time until `stop` returns an ending
/// (or the vehicle diverges). Shared by [`fly`], step tests and hover tests.
pub fn track(
    traj: &Trajectory,
    vehicle: &mut dyn VehicleLink,
    cfg: &FlyConfig,
    mut stop: impl FnMut(&Tick) -> Option<Ending>,
) -> anyhow::Result<Flight> {
    let mut traj = traj.clone();
    track_with(&mut traj, vehicle, cfg, |tick, _| stop(tick))
}

/// [`track`] with any [`Reference`]: each tick, the reference first observes the believed state
/// and the range readings, then is sampled; `stop` sees the tick and the reference.
pub fn track_with<R: Reference>(
    traj: &mut R,
    vehicle: &mut dyn VehicleLink,
    cfg: &FlyConfig,
    mut stop: impl FnMut(&Tick, &R) -> Option<Ending>,
) -> anyhow::Result<Flight> {
    let mut tracker = Tracker::start(vehicle, cfg)?;
    let ending = loop {
        let (tick, diverged) = tracker.step(traj, vehicle)?;
        if diverged {
            break Ending::Diverged;
        }
        let ending = stop(&tick, traj);
        tracker.scene(traj, &tick, ending.is_some());
        if let Some(e) = ending {
            break e;
        }
    };
    Ok(tracker.finish(ending))
}

/// The position loop of one vehicle, one control tick per [`Tracker::step`]: what
/// [`track_with`] loops over, and what a swarm flight ([`super::swarm`]) steps for every
/// vehicle at the same ticks, each with its own controller on its own link's state.
pub struct Tracker<'c> {
    cfg: &'c FlyConfig,
    ctrl: Controller,
    predictor: StatePredictor,
    mass: f64,
    ticks: Vec<Tick>,
    t0: Option<f64>,
    last_t: Option<f64>,
    wall: std::time::Instant,
    scene_observer: Option<SceneFn>,
    scene: super::scene::SceneTracker,
}

impl<'c> Tracker<'c> {
    /// Arm `vehicle` and set up the controller `cfg` describes, on the vehicle it believes.
    pub fn start(vehicle: &mut dyn VehicleLink, cfg: &'c FlyConfig) -> anyhow::Result<Self> {
        let wall = std::time::Instant::now();
        let dt = cfg.control_period();
        let ctrl = Controller::new(
            cfg.controller,
            cfg.gains,
            &cfg.vehicle.controllers,
            cfg.belief(),
        );
        let predictor = StatePredictor::new(cfg.latency.mocap + cfg.latency.radio, dt);
        let mass = ctrl.belief().mass;
        vehicle.arm()?;
        let scene_observer = cfg.observer.as_ref().and_then(|o| o.scene.clone());
        let scene = super::scene::SceneTracker::new(scene_observer.is_some(), cfg.record_scene);
        Ok(Tracker {
            cfg,
            ctrl,
            predictor,
            mass,
            ticks: Vec::with_capacity(4096),
            t0: None,
            last_t: None,
            wall,
            scene_observer,
            scene,
        })
    }

    /// One control tick: state in, the reference observes and is sampled, prediction over the
    /// known latency, the controller, setpoint out; the tick is logged. Also whether the
    /// vehicle diverged (a non-finite state or 5 m from the reference).
    pub fn step<R: Reference>(
        &mut self,
        traj: &mut R,
        vehicle: &mut dyn VehicleLink,
    ) -> anyhow::Result<(Tick, bool)> {
        let cfg = self.cfg;
        let state = vehicle.next_state()?;
        let t_abs = state.time.secs();
        let t = t_abs - *self.t0.get_or_insert(t_abs);
        let step = self.last_t.map(|lt| t - lt).unwrap_or(0.0);
        self.last_t = Some(t);
        let truth = vehicle.truth();
        let ranges = vehicle.take_ranges();
        traj.observe(t, &state, &ranges);
        let reference = traj.sample(t);
        // Act on where the vehicle will be when the command takes effect.
        let predicted = self.predictor.predict(&state);
        let command_ref = if cfg.latency.radio > 0.0 {
            traj.sample(t + cfg.latency.radio)
        } else {
            reference
        };
        if let Some(imu) = vehicle.imu() {
            self.ctrl.observe_imu(&imu);
        }
        let output = self.ctrl.update(&predicted, &command_ref, step);
        self.predictor
            .record(output.force / self.mass - Vector3::z() * GRAVITY);
        vehicle.send_target(&output.target, state.time)?;
        let tick = Tick {
            t,
            state,
            truth,
            reference,
            output,
        };
        self.ticks.push(tick);
        if let Some(o) = &cfg.observer {
            o.observe(&tick);
        }
        let finite = state
            .position
            .iter()
            .chain(state.velocity.iter())
            .all(|c| c.is_finite());
        let diverged = !finite || (state.position - reference.pos).norm() > 5.0;
        Ok((tick, diverged))
    }

    /// The flight so far, ended by `ending`.
    pub fn finish(self, ending: Ending) -> Flight {
        Flight {
            ticks: self.ticks,
            ending,
            reached_at: None,
            wall_time_s: self.wall.elapsed().as_secs_f64(),
            discovery: None,
            controller: self.ctrl.kind(),
            scene: self.scene.into_log(),
        }
    }

    /// After `tick`, what the flight hands the observer and keeps for its log when the
    /// reference's picture changed (a replanning flight's learned map and repairs); `last`:
    /// the flight's final tick.
    pub fn scene<R: Reference>(&mut self, traj: &R, tick: &Tick, last: bool) {
        if let Some(c) = self.scene.poll(traj.picture(), tick, last) {
            if let Some(f) = &self.scene_observer {
                f(c);
            }
        }
    }
}
