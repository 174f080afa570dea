//! The commander: arming, flight modes, failsafes and the navigator, as PX4's commander +
//! navigator + mc_pos_control would be for an offboard lab computer.
//!
//! Why it exists: every decision about the flight lives here, so the MAVLink layer
//! (`crate::gcs`) only translates wire messages into [`Request`]s and snapshots back into wire
//! messages. [`Commander`] is a pure state machine — no sockets, no clock of its own: it is fed
//! requests ([`Commander::handle`]) and vehicle states ([`Commander::step`]) with the wall time,
//! and answers with the setpoint to send and the arm/disarm action to take. [`run`] is the
//! 100 Hz loop that drives a [`VehicleLink`] with it, on its own thread.
//!
//! Flight phases: landed (disarmed or armed idle) → takeoff (vertical climb) → mission /
//! offboard / loiter / reposition → land (vertical descent, touchdown detection, disarm) or RTL
//! (planned flight to above home, then land). Every planned flight goes leg by leg through the
//! voxel A* on the mission's map (never a straight line through a wall), and all legs of a
//! stage are fused into one smooth minimum-jerk trajectory by [`trajectory::fit`]. Vertical
//! climbs and descents (next to the floor, where the planner's inflation forbids points) are
//! checked against the blocks with the robot radius.
//!
//! Failsafes: offboard setpoint loss (no setpoint for `offboard_loss_s` → hold, then land after
//! `offboard_hold_s`), vehicle link loss (no state → no arming; in flight the SITL's own
//! watchdog levels and lands), auto-disarm after landing and when armed idle on the ground.

use crate::control::{Gains, PositionController, VehicleBelief};
use crate::mission::{GeoOrigin, Mission};
use crate::occupancy::OccupancyGrid;
use crate::planner::{self, PlanOptions};
use crate::trajectory::{self, FlatOutput, TimeAllocation, Trajectory, TrajectoryOptions};
use crate::vehicle::VehicleLink;
use nalgebra::{UnitQuaternion, Vector3};
use qp_sitl::params::{AttitudeGains, VehicleParams};
use qp_sitl::{AttitudeTarget, NormThrust, VehicleState};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Flight modes, named as PX4 names them (the GCS link encodes them as PX4 custom modes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// AUTO.TAKEOFF: climb vertically to the takeoff altitude, then loiter.
    Takeoff,
    /// AUTO.MISSION: fly the mission.
    Mission,
    /// AUTO.LOITER (Hold): hold position (on the ground: stay landed).
    Loiter,
    /// AUTO.LAND: descend vertically, touch down, disarm.
    Land,
    /// AUTO.RTL: fly to above home through the map, then land.
    Rtl,
    /// OFFBOARD: track setpoints streamed by a GCS / API.
    Offboard,
}

/// What the vehicle is physically doing (MAV_LANDED_STATE).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandedState {
    OnGround,
    TakingOff,
    InAir,
    Landing,
}

/// Severity of a status message (mapped to MAV_SEVERITY by the GCS link).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    Info,
    Notice,
    Warning,
    Critical,
}

/// Something the GCS link should tell the ground.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Text(Severity, String),
    /// A mission item was reached (MISSION_ITEM_REACHED).
    ItemReached(u16),
    /// The onboard attitude gains changed other than by the GCS's own set (the vehicle refused
    /// a set or reported different gains): the GCS re-sends their PARAM_VALUEs.
    AttitudeGains(AttitudeGains),
}

/// One navigation item of a mission, already in the map frame (ENU metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NavItem {
    /// Climb vertically to this height (ENU z); `None`: the default takeoff altitude.
    Takeoff { z: Option<f64> },
    /// Fly (planned) to this point and hold it `hold_s` seconds.
    Waypoint { pos: Vector3<f64>, hold_s: f64 },
    /// Land at this x, y (`None`: where the vehicle is).
    Land { xy: Option<[f64; 2]> },
    /// Return to launch and land.
    ReturnToLaunch,
    /// Speed limit for the following legs, m/s.
    ChangeSpeed { speed: f64 },
    /// The home slot: a seq-0 waypoint on the surface at home, as ArduPilot-style GCSs
    /// (MAVProxy, Mission Planner, WPL files) upload it. Reached at once, never flown.
    Home { pos: Vector3<f64> },
}

/// A mission item with its sequence number on the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionStep {
    pub seq: u16,
    pub item: NavItem,
}

/// An offboard setpoint in the map frame. Fields that are `None` were ignored by the type_mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffboardSetpoint {
    pub pos: Option<Vector3<f64>>,
    pub vel: Option<Vector3<f64>>,
    pub acc: Option<Vector3<f64>>,
    /// ENU yaw, rad.
    pub yaw: Option<f64>,
}

/// Requests from the ground. Everything except `Offboard` is answered with `Result`.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    Arm {
        force: bool,
    },
    Disarm {
        force: bool,
    },
    /// Take off to this ENU z (`None`: default altitude).
    Takeoff {
        z: Option<f64>,
    },
    Land,
    ReturnToLaunch,
    /// Start (or resume) the mission at `first` (`None`: the current item).
    MissionStart {
        first: Option<u16>,
    },
    SetMode(FlightMode),
    /// Fly to a new goal through the map and hold there. `None` components: keep the current.
    Reposition {
        target: [Option<f64>; 3],
    },
    Offboard(OffboardSetpoint),
    /// Replace the mission (already validated).
    SetMission(Vec<MissionStep>),
    SetCurrent(u16),
    Tune(Tuning),
}

/// Why a request was refused, in terms the GCS link maps to MAV_RESULT.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// Not now, maybe later (MAV_RESULT_TEMPORARILY_REJECTED).
    #[error("temporarily rejected: {0}")]
    Temporarily(String),
    /// Never in this state / with these parameters (MAV_RESULT_DENIED).
    #[error("denied: {0}")]
    Denied(String),
    /// Accepted but could not be carried out (MAV_RESULT_FAILED).
    #[error("failed: {0}")]
    Failed(String),
}

/// Everything a GCS may tune live (the parameter protocol's table maps onto this).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuning {
    pub gains: Gains,
    /// Largest commanded tilt, rad.
    pub max_tilt: f64,
    /// Trajectory speed limit, m/s.
    pub max_speed: f64,
    /// Trajectory acceleration limit, m/s².
    pub max_accel: f64,
    /// Vertical speed of takeoff and landing, m/s.
    pub climb_speed: f64,
    pub land_speed: f64,
    /// Planner voxel size, m (all axes).
    pub plan_resolution: f64,
    /// Planner margin beyond the robot radius, m.
    pub plan_margin: f64,
    /// Offboard: no setpoint for this long → failsafe, s (PX4 COM_OF_LOSS_T).
    pub offboard_loss_s: f64,
    /// Offboard failsafe: hold this long, then land, s.
    pub offboard_hold_s: f64,
    /// Offboard loss action: 0 = land at once, 1 = hold then land (PX4 COM_OBL_ACT-like).
    pub offboard_loss_action: i32,
    /// Disarm when armed idle on the ground this long, s (0: never).
    pub disarm_preflight_s: f64,
    /// Disarm this long after touchdown, s.
    pub disarm_land_s: f64,
    /// Mission item acceptance radius, m.
    pub acceptance_radius: f64,
    /// Default takeoff height above home, m.
    pub takeoff_height: f64,
    /// The onboard attitude/rate gains (they live on the vehicle: a change is sent over the
    /// vehicle link's parameter service; the vehicle's confirmed values win).
    pub attitude: AttitudeGains,
}

impl Tuning {
    /// Defaults for a mission: speed/accel from the mission file or the CrazyFlie limits.
    pub fn for_mission(mission: &Mission, gains: Gains, home: &Vector3<f64>) -> Self {
        Tuning {
            gains,
            max_tilt: crate::control::ControlLimits::default().max_tilt,
            max_speed: mission
                .max_speed
                .unwrap_or(trajectory::timing::CRAZYFLIE_MAX_SPEED),
            max_accel: mission
                .max_accel
                .unwrap_or(trajectory::timing::CRAZYFLIE_MAX_ACCEL),
            climb_speed: 0.5,
            land_speed: 0.4,
            plan_resolution: mission.resolution.min(),
            plan_margin: mission.margin,
            offboard_loss_s: 1.0,
            offboard_hold_s: 3.0,
            offboard_loss_action: 1,
            disarm_preflight_s: 10.0,
            disarm_land_s: 0.5,
            acceptance_radius: 0.2,
            takeoff_height: (mission.start.z - home.z).max(0.5),
            attitude: AttitudeGains::default(),
        }
    }

    /// Check every value is usable; the parameter service also range-checks per parameter.
    pub fn validate(&self) -> Result<(), String> {
        let g = &self.gains;
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite() && *x >= 0.0);
        if !(finite(&g.kp) && finite(&g.kd) && finite(&g.ki) && finite(&g.integral_limit)) {
            return Err("gains must be finite and non-negative".into());
        }
        for (name, v) in [
            ("max_tilt", self.max_tilt),
            ("max_speed", self.max_speed),
            ("max_accel", self.max_accel),
            ("climb_speed", self.climb_speed),
            ("land_speed", self.land_speed),
            ("plan_resolution", self.plan_resolution),
            ("offboard_loss_s", self.offboard_loss_s),
            ("acceptance_radius", self.acceptance_radius),
            ("takeoff_height", self.takeoff_height),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be positive, got {v}"));
            }
        }
        for (name, v) in [
            ("plan_margin", self.plan_margin),
            ("offboard_hold_s", self.offboard_hold_s),
            ("disarm_preflight_s", self.disarm_preflight_s),
            ("disarm_land_s", self.disarm_land_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be non-negative, got {v}"));
            }
        }
        if self.max_tilt >= std::f64::consts::FRAC_PI_2 {
            return Err("max_tilt must be below 90°".into());
        }
        if !(0..=1).contains(&self.offboard_loss_action) {
            return Err("offboard_loss_action must be 0 or 1".into());
        }
        Ok(())
    }
}

/// What the commander tells the loop to do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// The setpoint to send (`None`: let the tick pass without one).
    pub target: Option<AttitudeTarget>,
    /// The reference being tracked (for POSITION_TARGET_LOCAL_NED).
    pub reference: Option<FlatOutput>,
}

/// Arm/disarm actions the loop carries out on the vehicle link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    Arm,
    Disarm,
    /// Send these attitude gains to the vehicle (only the changed parameters travel).
    SetAttitudeGains(AttitudeGains),
}

/// A published view of the commander, for telemetry.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub state: Option<VehicleState>,
    pub armed: bool,
    pub mode: FlightMode,
    pub landed: LandedState,
    pub reference: Option<FlatOutput>,
    pub home: Vector3<f64>,
    pub origin: GeoOrigin,
    pub mission_current: u16,
    pub mission_total: u16,
    pub mission_active: bool,
    pub mission_finished: bool,
    pub link_alive: bool,
    pub prearm_ok: bool,
    pub failsafe: bool,
    pub tuning: Tuning,
    /// Mission steps as the commander holds them.
    pub mission: Vec<MissionStep>,
    /// The vehicle's latest battery report.
    pub battery: Option<crate::vehicle::Battery>,
}

/// A trajectory being flown, with the mission items it reaches.
#[derive(Debug, Clone)]
struct Stage {
    kind: StageKind,
    traj: Trajectory,
    /// Sim time the stage started (set when it becomes active).
    t0: Option<f64>,
    /// (seq, time along traj, position) of mission items reached in this stage.
    marks: Vec<(u16, f64, Vector3<f64>)>,
    /// Hold at the end this long, s.
    hold_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StageKind {
    Climb,
    Fly,
    /// Vertical descent ending in touchdown; the mark (if any) is the LAND item.
    Descend,
}

/// The navigator's current job.
#[derive(Debug, Clone)]
enum Nav {
    /// On the ground: no thrust (armed idle) or nothing (disarmed).
    Ground,
    /// Hold a point.
    Hold(FlatOutput),
    /// Fly stages in order.
    Stages(Vec<Stage>),
    /// Track offboard setpoints (rate-limited reference).
    Offboard(FlatOutput),
    /// Touched down: thrust off, disarm after `disarm_land_s`.
    TouchedDown { since: f64 },
}

/// The map context the navigator plans in.
#[derive(Debug, Clone)]
struct MapContext {
    mission: Mission,
    grid: OccupancyGrid,
    opts: PlanOptions,
}

impl MapContext {
    fn new(mission: &Mission, tuning: &Tuning) -> Self {
        let opts = PlanOptions {
            resolution: Vector3::repeat(tuning.plan_resolution),
            inflation: mission.robot_radius + tuning.plan_margin,
        };
        let grid = OccupancyGrid::build(&mission.world, opts.resolution, opts.inflation);
        MapContext {
            mission: mission.clone(),
            grid,
            opts,
        }
    }
}

/// The commander state machine. See the module doc.
pub struct Commander {
    /// The vehicle's latest battery report (telemetry only).
    pub battery: Option<crate::vehicle::Battery>,
    map: MapContext,
    vehicle: VehicleParams,
    tuning: Tuning,
    ctrl: PositionController,
    home: Vector3<f64>,
    /// The floor where no block is under the vehicle (block tops are floors too:
    /// [`Commander::surface_below`]).
    ground_z: f64,
    armed: bool,
    mode: FlightMode,
    nav: Nav,
    mission: Vec<MissionStep>,
    mission_current: u16,
    mission_finished: bool,
    last_state: Option<VehicleState>,
    last_state_wall: Option<Instant>,
    last_step_sim: Option<f64>,
    armed_idle_since: Option<f64>,
    /// Offboard setpoint arrival times (wall) and the last setpoint.
    offboard_times: Vec<Instant>,
    offboard_sp: Option<OffboardSetpoint>,
    /// Offboard loss failsafe: when the hold started (sim time).
    failsafe_hold_since: Option<f64>,
    failsafe: bool,
    events: Vec<Event>,
    actions: Vec<Action>,
    reference: Option<FlatOutput>,
    /// The vehicle's attitude gains as it last confirmed them.
    attitude_confirmed: Option<AttitudeGains>,
}

/// What a vehicle at `p` stands on or would land on: the highest block top under it (not above
/// it) or the floor `floor`, with that block's index. Probes a little above `p`: a vehicle
/// resting on a block top is measured (mocap noise) a millimetre below it as often as above.
fn support_under(
    world: &crate::world::World,
    floor: f64,
    p: &Vector3<f64>,
) -> (f64, Option<usize>) {
    let probe = p + Vector3::new(0.0, 0.0, TOUCHDOWN_HEIGHT);
    let (z, block) = world.support_below(&probe);
    if z >= floor {
        (z, block)
    } else {
        (floor, None)
    }
}

/// The state of the vehicle link counts as alive while states are this fresh.
pub const LINK_TIMEOUT: Duration = Duration::from_millis(500);
/// Touchdown: within this height of the floor…
const TOUCHDOWN_HEIGHT: f64 = 0.03;
/// … and slower than this, m/s.
const TOUCHDOWN_SPEED: f64 = 0.15;
/// A landing reference ends this far below the floor, so the vehicle really sits down.
const LAND_UNDERSHOOT: f64 = 0.05;

impl Commander {
    /// A commander for `mission`, with the vehicle landed at `home` (ENU); `ground_z` is the
    /// floor where no block is (normally the bounds' floor; block tops under the vehicle are
    /// floors as well). `steps` is the initial onboard mission.
    pub fn new(
        mission: &Mission,
        vehicle: VehicleParams,
        mut tuning: Tuning,
        home: Vector3<f64>,
        ground_z: f64,
        steps: Vec<MissionStep>,
    ) -> Self {
        // The onboard gains start as the vehicle's own (its file), until it reports them.
        tuning.attitude = vehicle.attitude;
        let map = MapContext::new(mission, &tuning);
        let mut ctrl = PositionController::new(tuning.gains, VehicleBelief::from_params(&vehicle));
        ctrl.limits.max_tilt = tuning.max_tilt;
        Commander {
            battery: None,
            map,
            vehicle,
            tuning,
            ctrl,
            home,
            ground_z,
            armed: false,
            mode: FlightMode::Loiter,
            nav: Nav::Ground,
            mission: steps,
            mission_current: 0,
            mission_finished: false,
            last_state: None,
            last_state_wall: None,
            last_step_sim: None,
            armed_idle_since: None,
            offboard_times: Vec::new(),
            offboard_sp: None,
            failsafe_hold_since: None,
            failsafe: false,
            events: Vec::new(),
            actions: Vec::new(),
            reference: None,
            attitude_confirmed: None,
        }
    }

    /// The default onboard mission of a mission file: take off to the start height, fly the
    /// waypoints and the goal, land there.
    pub fn file_mission(mission: &Mission) -> Vec<MissionStep> {
        let mut items = vec![NavItem::Takeoff {
            z: Some(mission.start.z),
        }];
        for w in &mission.waypoints {
            items.push(NavItem::Waypoint {
                pos: *w,
                hold_s: 0.0,
            });
        }
        items.push(NavItem::Waypoint {
            pos: mission.goal,
            hold_s: 0.0,
        });
        items.push(NavItem::Land { xy: None });
        items
            .into_iter()
            .enumerate()
            .map(|(i, item)| MissionStep {
                seq: i as u16,
                item,
            })
            .collect()
    }

    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    pub fn is_armed(&self) -> bool {
        self.armed
    }

    pub fn tuning(&self) -> &Tuning {
        &self.tuning
    }

    pub fn home(&self) -> Vector3<f64> {
        self.home
    }

    pub fn mission_current(&self) -> u16 {
        self.mission_current
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Arm/disarm actions since the last call (the loop carries them out).
    pub fn take_actions(&mut self) -> Vec<Action> {
        std::mem::take(&mut self.actions)
    }

    /// The vehicle link confirmed (or refused) an action.
    pub fn action_done(&mut self, action: Action, ok: bool) {
        match (action, ok) {
            (Action::Arm, true) => {
                self.armed = true;
                self.say(Severity::Info, "armed");
            }
            (Action::Disarm, true) => {
                self.armed = false;
                self.armed_idle_since = None;
                if !matches!(self.nav, Nav::Ground) {
                    self.nav = Nav::Ground;
                }
                self.say(Severity::Info, "disarmed");
            }
            (Action::SetAttitudeGains(_), true) => {}
            (Action::SetAttitudeGains(_), false) => {
                // Nothing was sent: the vehicle keeps what it has.
                let back = self.attitude_confirmed.unwrap_or(self.vehicle.attitude);
                self.tuning.attitude = back;
                self.say(
                    Severity::Warning,
                    "attitude gains not sent: no parameter service",
                );
                self.events.push(Event::AttitudeGains(back));
            }
            (a, false) => self.say(Severity::Critical, format!("vehicle refused {a:?}")),
        }
    }

    /// What the vehicle link says of the onboard gains: its confirmed values (`None`: not all
    /// known yet), how many requests still wait, and the answers to the sets since last time.
    /// Refusals are told to the ground; once nothing waits, the vehicle's values are the
    /// tuning (a refused or unanswered set falls back to what the vehicle really flies with).
    pub fn vehicle_gains(
        &mut self,
        confirmed: Option<AttitudeGains>,
        pending: usize,
        reports: &[crate::vehicle::GainReport],
    ) {
        use crate::vehicle::GainOutcome;
        for r in reports {
            match r.outcome {
                GainOutcome::Accepted => {}
                GainOutcome::Refused { current } => self.say(
                    Severity::Warning,
                    format!(
                        "vehicle refused {} = {} (kept {current})",
                        r.name, r.requested
                    ),
                ),
                GainOutcome::NoAnswer => self.say(
                    Severity::Warning,
                    format!("vehicle did not answer {} = {}", r.name, r.requested),
                ),
            }
        }
        let Some(g) = confirmed else { return };
        self.attitude_confirmed = Some(g);
        if pending == 0 && !g.same_as(&self.tuning.attitude) {
            self.tuning.attitude = g;
            self.events.push(Event::AttitudeGains(g));
        }
    }

    fn say(&mut self, sev: Severity, text: impl Into<String>) {
        let text = text.into();
        tracing::info!(target: "commander", "{text}");
        self.events.push(Event::Text(sev, text));
    }

    fn link_alive(&self, now: Instant) -> bool {
        self.last_state_wall
            .is_some_and(|t| now.duration_since(t) <= LINK_TIMEOUT)
    }

    fn landed(&self) -> bool {
        matches!(self.nav, Nav::Ground | Nav::TouchedDown { .. })
    }

    /// Prearm checks: the reasons arming would be refused now.
    pub fn prearm_failures(&self, now: Instant) -> Vec<String> {
        let mut out = Vec::new();
        if !self.link_alive(now) {
            out.push("no state from the vehicle".to_string());
        }
        if let Err(e) = self.check_mission(&self.mission) {
            out.push(format!("mission invalid: {e}"));
        }
        if let Some(s) = &self.last_state {
            if !s.position.iter().all(|x| x.is_finite()) {
                out.push("vehicle position not finite".into());
            }
        }
        out
    }

    /// The current position (state, or home before any state).
    fn position(&self) -> Vector3<f64> {
        self.last_state.map(|s| s.position).unwrap_or(self.home)
    }

    /// Where the reference is now (to start new trajectories without a jump).
    fn reference_position(&self) -> Vector3<f64> {
        self.reference
            .map(|r| r.pos)
            .unwrap_or_else(|| self.position())
    }

    fn sim_now(&self) -> f64 {
        self.last_state.map(|s| s.time.secs()).unwrap_or(0.0)
    }

    /// Handle one request from the ground.
    pub fn handle(&mut self, req: Request, now: Instant) -> Result<(), Rejection> {
        match req {
            Request::Arm { force } => {
                if self.armed {
                    return Ok(());
                }
                if !force {
                    let fails = self.prearm_failures(now);
                    if !fails.is_empty() {
                        let text = format!("Preflight Fail: {}", fails.join("; "));
                        self.say(Severity::Critical, text.clone());
                        return Err(Rejection::Denied(text));
                    }
                }
                if !self.link_alive(now) {
                    return Err(Rejection::Temporarily("no vehicle link".into()));
                }
                if !self.landed() {
                    return Err(Rejection::Denied("not landed".into()));
                }
                self.actions.push(Action::Arm);
                self.armed_idle_since = Some(self.sim_now());
                Ok(())
            }
            Request::Disarm { force } => {
                if !self.armed {
                    return Ok(());
                }
                if !force && !self.landed() {
                    return Err(Rejection::Denied("in the air: land first".into()));
                }
                self.actions.push(Action::Disarm);
                Ok(())
            }
            Request::Takeoff { z } => {
                if !self.armed {
                    return Err(Rejection::Temporarily("arm first".into()));
                }
                if !self.landed() {
                    return Err(Rejection::Denied("already in the air".into()));
                }
                let stage = self.climb_stage(z).map_err(Rejection::Denied)?;
                self.nav = Nav::Stages(vec![stage]);
                self.set_mode(FlightMode::Takeoff);
                Ok(())
            }
            Request::Land => {
                if self.landed() {
                    if self.armed {
                        self.actions.push(Action::Disarm);
                    }
                    self.set_mode(FlightMode::Land);
                    return Ok(());
                }
                let p = self.reference_position();
                let stage = self.descend_stage(p, None).map_err(Rejection::Denied)?;
                self.nav = Nav::Stages(vec![stage]);
                self.set_mode(FlightMode::Land);
                Ok(())
            }
            Request::ReturnToLaunch => {
                if self.landed() {
                    return Err(Rejection::Denied("landed".into()));
                }
                let stages = self.rtl_stages(None).map_err(Rejection::Denied)?;
                self.nav = Nav::Stages(stages);
                self.set_mode(FlightMode::Rtl);
                Ok(())
            }
            Request::MissionStart { first } => {
                if let Some(f) = first {
                    if (f as usize) >= self.mission.len() {
                        return Err(Rejection::Denied(format!("no mission item {f}")));
                    }
                    self.mission_current = f;
                } else if self.mission_finished {
                    self.mission_current = 0;
                }
                self.start_mission()
            }
            Request::SetMode(mode) => self.request_mode(mode, now),
            Request::Reposition { target } => {
                if self.landed() {
                    return Err(Rejection::Temporarily("take off first".into()));
                }
                let p = self.reference_position();
                let goal = Vector3::new(
                    target[0].unwrap_or(p.x),
                    target[1].unwrap_or(p.y),
                    target[2].unwrap_or(p.z),
                );
                let stage = self
                    .fly_stage(p, &self.leg(goal))
                    .map_err(Rejection::Denied)?;
                self.say(
                    Severity::Info,
                    format!(
                        "reposition to [{:.2}, {:.2}, {:.2}]: {:.1} s",
                        goal.x,
                        goal.y,
                        goal.z,
                        stage.traj.duration()
                    ),
                );
                self.nav = Nav::Stages(vec![stage]);
                self.set_mode(FlightMode::Loiter);
                Ok(())
            }
            Request::Offboard(sp) => {
                self.offboard_times.push(now);
                let cutoff = now.checked_sub(Duration::from_secs(2)).unwrap_or(now);
                self.offboard_times.retain(|t| *t >= cutoff);
                self.offboard_sp = Some(sp);
                Ok(())
            }
            Request::SetMission(steps) => {
                self.check_mission(&steps).map_err(Rejection::Denied)?;
                if self.mode == FlightMode::Mission && !self.landed() {
                    // PX4: a new mission while flying one: hold, the GCS restarts it.
                    self.hold_here();
                    self.set_mode(FlightMode::Loiter);
                }
                self.mission = steps;
                self.mission_current = 0;
                self.mission_finished = false;
                self.say(
                    Severity::Info,
                    format!("mission replaced: {} items", self.mission.len()),
                );
                Ok(())
            }
            Request::SetCurrent(seq) => {
                if (seq as usize) >= self.mission.len().max(1) {
                    return Err(Rejection::Denied(format!("no mission item {seq}")));
                }
                self.mission_current = seq;
                if self.mode == FlightMode::Mission && !self.landed() {
                    return self.start_mission();
                }
                Ok(())
            }
            Request::Tune(t) => {
                t.validate().map_err(Rejection::Denied)?;
                if t.attitude != self.tuning.attitude {
                    // The vehicle applies the same rule; refusing here answers at once.
                    t.attitude
                        .validate_for(&self.vehicle, qp_sitl::sim::ATTITUDE_DT)
                        .map_err(|e| Rejection::Denied(format!("attitude gains: {e}")))?;
                }
                self.apply_tuning(t);
                Ok(())
            }
        }
    }

    fn apply_tuning(&mut self, t: Tuning) {
        let replan = t.plan_resolution != self.tuning.plan_resolution
            || t.plan_margin != self.tuning.plan_margin;
        if t.attitude != self.tuning.attitude {
            self.actions.push(Action::SetAttitudeGains(t.attitude));
        }
        self.tuning = t;
        self.ctrl.gains = t.gains;
        self.ctrl.limits.max_tilt = t.max_tilt;
        if replan {
            self.map = MapContext::new(&self.map.mission, &t);
        }
    }

    fn set_mode(&mut self, mode: FlightMode) {
        if self.mode != mode {
            tracing::info!(target: "commander", "mode {:?} → {mode:?}", self.mode);
        }
        self.mode = mode;
        if mode != FlightMode::Loiter {
            self.failsafe_hold_since = None;
            self.failsafe = false;
        }
    }

    fn request_mode(&mut self, mode: FlightMode, now: Instant) -> Result<(), Rejection> {
        match mode {
            FlightMode::Loiter => {
                if !self.landed() {
                    self.hold_here();
                }
                self.set_mode(FlightMode::Loiter);
                Ok(())
            }
            FlightMode::Mission => {
                if self.landed() && !self.armed {
                    // PX4 allows selecting mission on the ground; it starts when armed + started.
                    self.set_mode(FlightMode::Mission);
                    return Ok(());
                }
                self.start_mission()
            }
            FlightMode::Takeoff => self.handle(Request::Takeoff { z: None }, now),
            FlightMode::Land => self.handle(Request::Land, now),
            FlightMode::Rtl => self.handle(Request::ReturnToLaunch, now),
            FlightMode::Offboard => {
                // Entry as PX4 implements it (HealthAndArmingChecks offboardCheck.cpp): a setpoint
                // younger than the >2 Hz period is enough, so MAVSDK's "one setpoint, then
                // start" works; staying in offboard needs the stream (see the loss failsafe).
                let fresh = self
                    .offboard_times
                    .last()
                    .is_some_and(|t| now.duration_since(*t) < Duration::from_millis(500));
                if !fresh {
                    return Err(Rejection::Denied(
                        "offboard needs a setpoint stream (none in the last 0.5 s)".into(),
                    ));
                }
                let p = self.reference_position();
                let yaw = self.reference.map(|r| r.yaw).unwrap_or(0.0);
                self.nav = Nav::Offboard(FlatOutput::hold(p, yaw));
                self.set_mode(FlightMode::Offboard);
                Ok(())
            }
        }
    }

    fn hold_here(&mut self) {
        let p = self.reference_position();
        let yaw = self.reference.map(|r| r.yaw).unwrap_or(0.0);
        self.nav = Nav::Hold(FlatOutput::hold(p, yaw));
    }

    fn start_mission(&mut self) -> Result<(), Rejection> {
        if self.mission.is_empty() {
            return Err(Rejection::Denied("no mission".into()));
        }
        if !self.armed {
            return Err(Rejection::Temporarily("arm first".into()));
        }
        let from = self.mission_current as usize;
        let steps: Vec<MissionStep> = self.mission[from.min(self.mission.len())..].to_vec();
        let stages = self.mission_stages(&steps).map_err(|e| {
            self.say(Severity::Critical, format!("mission plan failed: {e}"));
            Rejection::Denied(e)
        })?;
        let total: f64 = stages.iter().map(|s| s.traj.duration() + s.hold_s).sum();
        self.say(
            Severity::Info,
            format!("mission planned: {} stages, {:.1} s", stages.len(), total),
        );
        self.mission_finished = false;
        self.nav = Nav::Stages(stages);
        self.set_mode(FlightMode::Mission);
        Ok(())
    }

    /// Validate a mission against the map: every point inside the bounds with clearance,
    /// vertical descents clear of blocks.
    pub fn check_mission(&self, steps: &[MissionStep]) -> Result<(), String> {
        let infl = self.map.opts.inflation;
        for s in steps {
            match s.item {
                NavItem::Waypoint { pos, hold_s } => {
                    if !pos.iter().all(|x| x.is_finite()) || !hold_s.is_finite() || hold_s < 0.0 {
                        return Err(format!("item {}: not finite", s.seq));
                    }
                    let c = self.map.mission.world.clearance(&pos);
                    if c < infl {
                        return Err(format!(
                            "item {}: [{:.2}, {:.2}, {:.2}] has clearance {:.2} m < {:.2} m \
                             (inside a block, too close to one or outside the bounds)",
                            s.seq, pos.x, pos.y, pos.z, c, infl
                        ));
                    }
                }
                NavItem::Takeoff { z: Some(z) } => {
                    let b = &self.map.mission.world.bounds;
                    if !(z.is_finite() && z > b.min.z + infl && z < b.max.z - infl) {
                        return Err(format!("item {}: takeoff altitude out of bounds", s.seq));
                    }
                }
                NavItem::ChangeSpeed { speed } if !(speed.is_finite() && speed > 0.0) => {
                    return Err(format!("item {}: bad speed {speed}", s.seq));
                }
                _ => {}
            }
        }
        Ok(())
    }

    // ---------------------------------------------------------------------------------------
    // Navigator: stages from items
    // ---------------------------------------------------------------------------------------

    /// What the vehicle at `p` stands on or would land on: the highest block top under it (not
    /// above it) or the floor.
    fn surface_below(&self, p: &Vector3<f64>) -> f64 {
        support_under(&self.map.mission.world, self.ground_z, p).0
    }

    fn default_takeoff_z(&self) -> f64 {
        self.home.z + self.tuning.takeoff_height
    }

    /// A vertical climb from the current position to `z` (default altitude).
    fn climb_stage(&self, z: Option<f64>) -> Result<Stage, String> {
        let p0 = self.position();
        let from = Vector3::new(p0.x, p0.y, p0.z.max(self.surface_below(&p0)));
        let z = z.unwrap_or_else(|| self.default_takeoff_z());
        let to = Vector3::new(from.x, from.y, z);
        let b = &self.map.mission.world.bounds;
        if !(z > from.z && z < b.max.z - self.map.mission.robot_radius) {
            return Err(format!("takeoff altitude {z:.2} m is out of range"));
        }
        self.check_vertical(&from, &to)?;
        let traj = vertical(from, to, self.tuning.climb_speed, self.tuning.max_accel)?;
        Ok(Stage {
            kind: StageKind::Climb,
            traj,
            t0: None,
            marks: Vec::new(),
            hold_s: 0.0,
        })
    }

    /// A vertical descent from `p` to the surface below it (a block top or the floor).
    fn descend_stage(&self, p: Vector3<f64>, seq: Option<u16>) -> Result<Stage, String> {
        let ground = self.surface_below(&p);
        let to = Vector3::new(p.x, p.y, ground - LAND_UNDERSHOOT);
        self.check_vertical(&Vector3::new(p.x, p.y, ground), &p)?;
        let traj = vertical(p, to, self.tuning.land_speed, self.tuning.max_accel)?;
        let end = traj.duration();
        Ok(Stage {
            kind: StageKind::Descend,
            traj,
            t0: None,
            marks: seq.map(|s| vec![(s, end, to)]).unwrap_or_default(),
            hold_s: 0.0,
        })
    }

    /// The vertical segment a → b must keep the robot radius from every block but the one it
    /// stands on (taking off from or landing on a block top touches that block by definition).
    fn check_vertical(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Result<(), String> {
        let r = self.map.mission.robot_radius;
        let world = &self.map.mission.world;
        let low = if a.z <= b.z { a } else { b };
        let support = support_under(world, self.ground_z, low).1;
        let n = (((b - a).norm() / 0.01).ceil() as usize).max(1);
        for i in 0..=n {
            let p = a + (b - a) * (i as f64 / n as f64);
            if world.block_clearance_except(&p, support) < r {
                return Err(format!(
                    "a block is in the way of the vertical path at [{:.2}, {:.2}, {:.2}]",
                    p.x, p.y, p.z
                ));
            }
        }
        Ok(())
    }

    /// A planned flight from `from` through `legs`, each planned by A* and flown at its own
    /// cruise speed, all fused into one trajectory (no stop between legs, also where the speed
    /// changes: [`trajectory::fit_zoned`]).
    fn fly_stage(&self, from: Vector3<f64>, legs: &[Leg]) -> Result<Stage, String> {
        let world = &self.map.mission.world;
        let mut waypoints: Vec<Vector3<f64>> = vec![from];
        let mut zone_speed: Vec<f64> = Vec::new();
        let mut prev = from;
        for leg in legs {
            if (leg.to - prev).norm() < 1e-3 {
                continue;
            }
            let plan = planner::plan_on_grid(&self.map.grid, world, prev, leg.to, &self.map.opts)
                .map_err(|e| {
                let p = leg.to;
                format!("no path to [{:.2}, {:.2}, {:.2}]: {e}", p.x, p.y, p.z)
            })?;
            let before = waypoints.len();
            waypoints.extend(plan.waypoints.iter().skip(1).copied());
            zone_speed.resize(zone_speed.len() + waypoints.len() - before, leg.speed);
            prev = leg.to;
        }
        let traj = if waypoints.len() < 2 {
            Trajectory::hold(from)
        } else {
            let opts = TrajectoryOptions {
                allocation: TimeAllocation::Limits {
                    max_speed: self.tuning.max_speed,
                    max_accel: self.tuning.max_accel,
                },
                thrust: Some(trajectory::ThrustLimit {
                    thrust_to_mass: self.vehicle.max_thrust().0 / self.vehicle.mass,
                    fraction: trajectory::timing::CRAZYFLIE_THRUST_FRACTION,
                }),
                min_clearance: self.map.mission.robot_radius + 0.5 * self.tuning.plan_margin,
                ..TrajectoryOptions::default()
            };
            trajectory::fit_zoned(world, &waypoints, &zone_speed, &opts)
                .map_err(|e| format!("trajectory: {e}"))?
                .trajectory
        };
        let marks = item_times(&traj, legs);
        Ok(Stage {
            kind: StageKind::Fly,
            traj,
            t0: None,
            marks,
            hold_s: 0.0,
        })
    }

    /// One leg at the default cruise speed.
    fn leg(&self, to: Vector3<f64>) -> [Leg; 1] {
        [Leg {
            seq: None,
            to,
            speed: self.tuning.max_speed,
        }]
    }

    /// Fly to above home at the current height (or the takeoff height), then land.
    fn rtl_stages(&self, seq: Option<u16>) -> Result<Vec<Stage>, String> {
        let p = self.reference_position();
        let z = if p.z > self.surface_below(&p) + self.map.opts.inflation {
            p.z
        } else {
            self.default_takeoff_z()
        };
        let above_home = Vector3::new(self.home.x, self.home.y, z);
        let fly = self.fly_stage(p, &self.leg(above_home))?;
        let land = self.descend_stage(above_home, seq)?;
        Ok(vec![fly, land])
    }

    /// Turn mission steps into stages, starting from where the vehicle is. Consecutive
    /// waypoints — across DO_CHANGE_SPEED and into a return to launch — are one flight stage;
    /// a new stage starts only where the vehicle really stops (takeoff, a hold, landing).
    fn mission_stages(&self, steps: &[MissionStep]) -> Result<Vec<Stage>, String> {
        let mut b = StageBuilder {
            commander: self,
            stages: Vec::new(),
            pending: Vec::new(),
            pos: self.reference_position(),
            instant_marks: Vec::new(),
        };
        let mut airborne = !self.landed();
        let mut speed = self.tuning.max_speed;
        for s in steps {
            match s.item {
                NavItem::Takeoff { z } => {
                    b.flush(0.0)?;
                    if airborne {
                        // Already flying: a takeoff item is reached at once (PX4 does the same).
                        b.instant_marks.push(s.seq);
                        continue;
                    }
                    let mut st = self.climb_stage(z)?;
                    st.marks
                        .push((s.seq, st.traj.duration(), st.traj.sample(1e9).pos));
                    b.pos = st.traj.sample(1e9).pos;
                    for m in b.instant_marks.drain(..) {
                        st.marks.insert(0, (m, 0.0, b.pos));
                    }
                    b.stages.push(st);
                    airborne = true;
                }
                NavItem::Waypoint { pos: p, hold_s } => {
                    if !airborne {
                        // No takeoff item: climb to the waypoint's height first.
                        let mut st = self.climb_stage(Some(p.z.max(self.default_takeoff_z())))?;
                        b.pos = st.traj.sample(1e9).pos;
                        for m in b.instant_marks.drain(..) {
                            st.marks.push((m, 0.0, b.pos));
                        }
                        b.stages.push(st);
                        airborne = true;
                    }
                    b.pending.push(Leg {
                        seq: Some(s.seq),
                        to: p,
                        speed,
                    });
                    if hold_s > 0.0 {
                        b.flush(hold_s)?;
                    }
                }
                NavItem::Home { .. } => b.instant_marks.push(s.seq),
                NavItem::ChangeSpeed { speed: v } => {
                    // Reached where the legs before it end; the legs after it fly at `v`.
                    speed = v;
                    let at = b.end();
                    b.pending.push(Leg {
                        seq: Some(s.seq),
                        to: at,
                        speed,
                    });
                }
                NavItem::Land { xy } => {
                    if let Some([x, y]) = xy {
                        if !airborne {
                            return Err(format!("item {}: land before takeoff", s.seq));
                        }
                        let z = b.end().z;
                        b.pending.push(Leg {
                            seq: None,
                            to: Vector3::new(x, y, z),
                            speed,
                        });
                    }
                    b.flush(0.0)?;
                    let st = self.descend_stage(b.pos, Some(s.seq))?;
                    b.stages.push(st);
                    break;
                }
                NavItem::ReturnToLaunch => {
                    let z = b.end().z.max(self.home.z + self.map.opts.inflation + 0.05);
                    let above_home = Vector3::new(self.home.x, self.home.y, z);
                    b.pending.push(Leg {
                        seq: None,
                        to: above_home,
                        speed,
                    });
                    b.flush(0.0)?;
                    b.stages.push(self.descend_stage(above_home, Some(s.seq))?);
                    break;
                }
            }
        }
        b.flush(0.0)?;
        let StageBuilder {
            mut stages,
            pos,
            mut instant_marks,
            ..
        } = b;
        if let Some(last) = stages.last_mut() {
            let end = last.traj.duration();
            for m in instant_marks.drain(..) {
                last.marks.push((m, end, pos));
            }
        }
        // Marks of items folded into a later stage keep their order.
        for st in &mut stages {
            st.marks.sort_by(|a, b| a.1.total_cmp(&b.1));
        }
        if stages.is_empty() {
            return Err("nothing to fly".into());
        }
        Ok(stages)
    }

    // ---------------------------------------------------------------------------------------
    // The 100 Hz step
    // ---------------------------------------------------------------------------------------

    /// One control tick: the vehicle's state arrived at wall time `now`.
    pub fn step(&mut self, state: &VehicleState, now: Instant) -> Output {
        let t = state.time.secs();
        let dt = self.last_step_sim.map(|lt| t - lt).unwrap_or(0.0).max(0.0);
        self.last_step_sim = Some(t);
        self.last_state = Some(*state);
        self.last_state_wall = Some(now);

        self.offboard_failsafe(now, t);

        let reference = match &mut self.nav {
            Nav::Ground => None,
            Nav::TouchedDown { .. } => None,
            Nav::Hold(r) => Some(*r),
            Nav::Offboard(r) => {
                if let Some(sp) = self.offboard_sp {
                    *r = offboard_reference(r, &sp, dt, self.tuning.max_speed);
                }
                Some(*r)
            }
            Nav::Stages(stages) => {
                let st = &mut stages[0];
                let t0 = *st.t0.get_or_insert(t);
                Some(st.traj.sample(t - t0))
            }
        };
        self.advance_stages(state, t);

        // Touchdown and disarm.
        if let Nav::TouchedDown { since } = self.nav {
            if self.armed && t - since >= self.tuning.disarm_land_s {
                self.actions.push(Action::Disarm);
                self.nav = Nav::Ground;
                self.mode_after_landing();
            }
        }
        // Armed idle on the ground too long.
        if self.armed && matches!(self.nav, Nav::Ground) && self.mode != FlightMode::Offboard {
            let since = *self.armed_idle_since.get_or_insert(t);
            if self.tuning.disarm_preflight_s > 0.0 && t - since >= self.tuning.disarm_preflight_s {
                self.say(Severity::Notice, "disarming: idle on the ground");
                self.actions.push(Action::Disarm);
                self.armed_idle_since = None;
            }
        } else {
            self.armed_idle_since = None;
        }
        // Offboard from the ground: start tracking once armed.
        if self.mode == FlightMode::Offboard && self.armed && matches!(self.nav, Nav::Ground) {
            let p = self.position();
            self.nav = Nav::Offboard(FlatOutput::hold(p, 0.0));
            self.ctrl.reset();
        }

        self.reference = reference;
        let target = match (self.armed, reference) {
            (true, Some(r)) => Some(self.ctrl.update(state, &r, dt).target),
            (true, None) => {
                self.ctrl.reset();
                Some(AttitudeTarget::level(0.0, NormThrust(0.0)))
            }
            (false, _) => None,
        };
        Output { target, reference }
    }

    fn mode_after_landing(&mut self) {
        if self.mode == FlightMode::Mission {
            self.mission_finished = true;
        }
    }

    /// Move through stages: item marks, stage ends, touchdown.
    fn advance_stages(&mut self, state: &VehicleState, t: f64) {
        let Nav::Stages(stages) = &mut self.nav else {
            return;
        };
        let acc = self.tuning.acceptance_radius;
        let st = &mut stages[0];
        let Some(t0) = st.t0 else { return };
        let tau = t - t0;
        let mut reached = Vec::new();
        while let Some(&(seq, tm, p)) = st.marks.first() {
            let close = (state.position - p).norm() <= acc;
            let descend = st.kind == StageKind::Descend;
            if tau >= tm && (close || tau >= tm + 3.0) && !descend {
                reached.push(seq);
                st.marks.remove(0);
            } else {
                break;
            }
        }
        let end = st.traj.duration();
        let kind = st.kind;
        let done = match kind {
            StageKind::Descend => {
                // (Not `self.surface_below`: the stage borrows `self.nav` here.)
                let below =
                    support_under(&self.map.mission.world, self.ground_z, &state.position).0;
                let low = state.position.z <= below + TOUCHDOWN_HEIGHT;
                let slow = state.velocity.norm() <= TOUCHDOWN_SPEED;
                (low && slow && tau >= 0.5 * end) || tau >= end + 5.0
            }
            _ => {
                tau >= end + st.hold_s
                    && st.marks.is_empty()
                    && (state.position - st.traj.sample(1e9).pos).norm() <= acc.max(0.1)
                    || tau >= end + st.hold_s + 5.0
            }
        };
        let leftover: Vec<u16> = if done {
            st.marks.iter().map(|m| m.0).collect()
        } else {
            Vec::new()
        };
        let mut finished_all = false;
        let mut end_hold = None;
        if done {
            let last = stages.remove(0);
            if stages.is_empty() {
                finished_all = true;
                end_hold = Some(last.traj.sample(1e9));
            }
        }
        for seq in reached.into_iter().chain(leftover) {
            self.item_reached(seq);
        }
        if done && kind == StageKind::Descend {
            self.nav = Nav::TouchedDown { since: t };
            self.ctrl.reset();
            self.say(Severity::Info, "landed");
            return;
        }
        if finished_all {
            let r = end_hold.unwrap();
            self.nav = Nav::Hold(FlatOutput::hold(r.pos, r.yaw));
            match self.mode {
                FlightMode::Mission => {
                    self.mission_finished = true;
                    self.say(Severity::Info, "mission finished, holding");
                    self.set_mode(FlightMode::Loiter);
                }
                FlightMode::Takeoff => self.set_mode(FlightMode::Loiter),
                _ => {}
            }
        }
    }

    fn item_reached(&mut self, seq: u16) {
        self.events.push(Event::ItemReached(seq));
        if self.mode == FlightMode::Mission {
            let next = seq.saturating_add(1);
            if (next as usize) < self.mission.len() {
                self.mission_current = next;
            } else {
                self.mission_current = seq;
            }
        }
    }

    /// Offboard setpoint loss: hold, then land.
    fn offboard_failsafe(&mut self, now: Instant, t: f64) {
        if self.mode == FlightMode::Offboard && !self.landed() {
            let last = self.offboard_times.last().copied();
            let lost = last
                .is_none_or(|l| now.duration_since(l).as_secs_f64() > self.tuning.offboard_loss_s);
            if lost {
                self.say(Severity::Critical, "Failsafe: offboard setpoints lost");
                if self.tuning.offboard_loss_action == 0 {
                    let p = self.reference_position();
                    match self.descend_stage(p, None) {
                        Ok(st) => self.nav = Nav::Stages(vec![st]),
                        Err(_) => self.hold_here(),
                    }
                    self.set_mode(FlightMode::Land);
                } else {
                    self.hold_here();
                    self.set_mode(FlightMode::Loiter);
                    self.failsafe = true;
                    self.failsafe_hold_since = Some(t);
                }
            }
        }
        if let Some(since) = self.failsafe_hold_since {
            if self.mode == FlightMode::Loiter && t - since >= self.tuning.offboard_hold_s {
                self.failsafe_hold_since = None;
                self.say(Severity::Critical, "Failsafe: landing");
                let p = self.reference_position();
                match self.descend_stage(p, None) {
                    Ok(st) => {
                        self.nav = Nav::Stages(vec![st]);
                        self.set_mode(FlightMode::Land);
                    }
                    Err(e) => self.say(Severity::Critical, format!("cannot land here: {e}")),
                }
            }
        }
    }

    /// The telemetry view.
    pub fn snapshot(&self, now: Instant) -> Snapshot {
        let landed = match &self.nav {
            Nav::Ground | Nav::TouchedDown { .. } => LandedState::OnGround,
            Nav::Stages(s) => match s.first().map(|s| s.kind) {
                Some(StageKind::Climb) => LandedState::TakingOff,
                Some(StageKind::Descend) => LandedState::Landing,
                _ => LandedState::InAir,
            },
            _ => LandedState::InAir,
        };
        Snapshot {
            state: self.last_state,
            armed: self.armed,
            mode: self.mode,
            landed,
            reference: self.reference,
            home: self.home,
            origin: self.map.mission.origin,
            mission_current: self.mission_current,
            mission_total: self.mission.len() as u16,
            mission_active: self.mode == FlightMode::Mission && !self.landed(),
            mission_finished: self.mission_finished,
            link_alive: self.link_alive(now),
            prearm_ok: self.prearm_failures(now).is_empty(),
            failsafe: self.failsafe,
            tuning: self.tuning,
            mission: self.mission.clone(),
            battery: self.battery,
        }
    }
}

/// Times along `traj` at which it passes each of `points` (those with a seq), in order.
/// One leg of a flight stage: fly to `to` at cruise speed `speed`; `seq` is the mission item
/// reached there (None: a leg of the navigator's own).
#[derive(Debug, Clone, Copy)]
struct Leg {
    seq: Option<u16>,
    to: Vector3<f64>,
    speed: f64,
}

/// Mission items → stages: legs collect in `pending` until the vehicle must stop.
struct StageBuilder<'c> {
    commander: &'c Commander,
    stages: Vec<Stage>,
    pending: Vec<Leg>,
    /// Where the last flushed stage ends.
    pos: Vector3<f64>,
    /// Items reached at the start of the next stage (or the end of the last).
    instant_marks: Vec<u16>,
}

impl StageBuilder<'_> {
    /// Where the legs so far end.
    fn end(&self) -> Vector3<f64> {
        self.pending.last().map_or(self.pos, |l| l.to)
    }

    /// Fly the pending legs as one stage, then hold `hold_s` seconds.
    fn flush(&mut self, hold_s: f64) -> Result<(), String> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let mut st = self.commander.fly_stage(self.pos, &self.pending)?;
        st.hold_s = hold_s;
        for (i, m) in self.instant_marks.drain(..).enumerate() {
            st.marks.insert(i, (m, 0.0, self.pos));
        }
        self.pos = self.end();
        self.pending.clear();
        self.stages.push(st);
        Ok(())
    }
}

fn item_times(traj: &Trajectory, legs: &[Leg]) -> Vec<(u16, f64, Vector3<f64>)> {
    let knots = traj.knot_times();
    let wps = traj.waypoints();
    let mut out = Vec::new();
    let mut k = 0usize;
    for Leg { seq, to: p, .. } in legs {
        // The trajectory passes exactly through every planned leg end at a knot.
        let found = (k..wps.len()).find(|&i| (wps[i] - p).norm() < 1e-6);
        let t = match found {
            Some(i) => {
                k = i;
                knots[i]
            }
            None => {
                // Merged away: the closest approach after the previous item.
                let t_prev = knots.get(k).copied().unwrap_or(0.0);
                closest_time(traj, p, t_prev)
            }
        };
        if let Some(s) = seq {
            out.push((*s, t, *p));
        }
    }
    out
}

fn closest_time(traj: &Trajectory, p: &Vector3<f64>, from: f64) -> f64 {
    let end = traj.duration();
    let n = (((end - from) / 0.01).ceil() as usize).max(1);
    (0..=n)
        .map(|i| from + (end - from) * i as f64 / n as f64)
        .min_by(|a, b| {
            (traj.sample(*a).pos - p)
                .norm()
                .total_cmp(&(traj.sample(*b).pos - p).norm())
        })
        .unwrap_or(end)
}

/// A rest-to-rest vertical (or any straight) min-jerk move within speed/accel limits.
fn vertical(
    from: Vector3<f64>,
    to: Vector3<f64>,
    speed: f64,
    accel: f64,
) -> Result<Trajectory, String> {
    let d = (to - from).norm();
    if d < 1e-6 {
        return Ok(Trajectory::hold(to));
    }
    // Min-jerk rest-to-rest: peak speed 1.875 d/T, peak acceleration 5.77 d/T².
    let t = (1.875 * d / speed).max((5.774 * d / accel).sqrt()).max(0.5);
    Trajectory::min_jerk(&[from, to], &[t]).map_err(|e| e.to_string())
}

/// Move the offboard reference toward the setpoint: position targets are approached at most at
/// `max_speed` (a straight, unplanned move, as PX4 offboard does), velocity targets integrate.
fn offboard_reference(
    r: &FlatOutput,
    sp: &OffboardSetpoint,
    dt: f64,
    max_speed: f64,
) -> FlatOutput {
    let mut out = *r;
    let ff_vel = sp.vel.unwrap_or_else(Vector3::zeros);
    match sp.pos {
        Some(p) => {
            let err = p - r.pos;
            let step = max_speed * dt;
            let mv = if err.norm() > step && step > 0.0 {
                err * (step / err.norm())
            } else {
                err
            };
            out.pos = r.pos + mv;
            out.vel = if err.norm() > step && dt > 0.0 {
                mv / dt
            } else {
                ff_vel
            };
        }
        None => {
            let v = if ff_vel.norm() > max_speed {
                ff_vel * (max_speed / ff_vel.norm())
            } else {
                ff_vel
            };
            out.pos = r.pos + v * dt;
            out.vel = v;
        }
    }
    out.acc = sp.acc.unwrap_or_else(Vector3::zeros);
    out.jerk = Vector3::zeros();
    out.snap = Vector3::zeros();
    if let Some(y) = sp.yaw {
        out.yaw = y;
    }
    out.yaw_rate = 0.0;
    out
}

// ---------------------------------------------------------------------------------------------
// The loop
// ---------------------------------------------------------------------------------------------

/// A request with the channel its answer goes back on.
pub struct Envelope {
    pub request: Request,
    pub reply: Option<tokio::sync::oneshot::Sender<Result<(), Rejection>>>,
}

/// The GCS side's handle on a running commander.
#[derive(Clone)]
pub struct CommanderHandle {
    tx: mpsc::Sender<Envelope>,
    snapshot: Arc<Mutex<Snapshot>>,
    started: Instant,
}

impl CommanderHandle {
    /// Queue a request now (requests are handled in the order queued) and return a future of
    /// its answer.
    pub fn send(
        &self,
        request: Request,
    ) -> impl std::future::Future<Output = Result<(), Rejection>> + Send + 'static {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let queued = self.tx.send(Envelope {
            request,
            reply: Some(tx),
        });
        async move {
            queued.map_err(|_| Rejection::Failed("the commander has stopped".into()))?;
            rx.await
                .unwrap_or_else(|_| Err(Rejection::Failed("the commander has stopped".into())))
        }
    }

    /// Send a request and wait (async) for its answer.
    pub async fn request(&self, request: Request) -> Result<(), Rejection> {
        self.send(request).await
    }

    /// Send a request without waiting for an answer (offboard setpoints).
    pub fn tell(&self, request: Request) {
        let _ = self.tx.send(Envelope {
            request,
            reply: None,
        });
    }

    pub fn snapshot(&self) -> Snapshot {
        self.snapshot.lock().expect("snapshot lock").clone()
    }

    /// Wall time since the commander started (time_boot_ms).
    pub fn uptime(&self) -> Duration {
        self.started.elapsed()
    }
}

/// How the loop paces simulated time against the wall clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Simulated seconds per wall second; `None`: as fast as the vehicle goes (lockstep).
    pub speedup: Option<f64>,
}

/// A running commander thread.
pub struct CommanderThread {
    pub handle: CommanderHandle,
    pub events: tokio::sync::mpsc::UnboundedReceiver<Event>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl CommanderThread {
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| anyhow::anyhow!("the commander thread panicked"))?,
            None => Ok(()),
        }
    }

    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }
}

impl Drop for CommanderThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Run `commander` against `vehicle` on a new thread, one control tick per vehicle state.
pub fn spawn(
    mut commander: Commander,
    mut vehicle: Box<dyn VehicleLink + Send>,
    cfg: LoopConfig,
) -> std::io::Result<CommanderThread> {
    let started = Instant::now();
    let snapshot = Arc::new(Mutex::new(commander.snapshot(started)));
    let (tx, rx) = mpsc::channel::<Envelope>();
    let (etx, erx) = tokio::sync::mpsc::unbounded_channel();
    let stop = Arc::new(AtomicBool::new(false));
    let handle = CommanderHandle {
        tx,
        snapshot: snapshot.clone(),
        started,
    };
    let flag = stop.clone();
    let thread = std::thread::Builder::new()
        .name("qp-commander".into())
        .spawn(move || -> anyhow::Result<()> {
            let mut pace: Option<(Instant, f64)> = None;
            let mut link_errors = 0u32;
            while !flag.load(Ordering::Relaxed) {
                let state = match vehicle.next_state() {
                    Ok(s) => {
                        link_errors = 0;
                        commander.battery = vehicle.battery();
                        s
                    }
                    Err(e) => {
                        link_errors += 1;
                        if link_errors == 1 {
                            tracing::error!(target: "commander", "vehicle link: {e:#}");
                            let _ = etx
                                .send(Event::Text(Severity::Critical, "vehicle link lost".into()));
                        }
                        serve_requests(&mut commander, &rx, &mut *vehicle, &etx);
                        *snapshot.lock().expect("snapshot lock") =
                            commander.snapshot(Instant::now());
                        std::thread::sleep(Duration::from_millis(20));
                        continue;
                    }
                };
                if let Some(speedup) = cfg.speedup {
                    let (w0, s0) = *pace.get_or_insert((Instant::now(), state.time.secs()));
                    let ahead = (state.time.secs() - s0) / speedup - w0.elapsed().as_secs_f64();
                    if ahead > 0.0 {
                        std::thread::sleep(Duration::from_secs_f64(ahead.min(0.5)));
                    } else if ahead < -1.0 {
                        pace = None; // fell behind (planning, a stall): restart the schedule
                    }
                }
                serve_requests(&mut commander, &rx, &mut *vehicle, &etx);
                let out = commander.step(&state, Instant::now());
                run_actions(&mut commander, &mut *vehicle);
                if let Some(t) = out.target {
                    vehicle.send_target(&t, state.time)?;
                }
                for e in commander.take_events() {
                    let _ = etx.send(e);
                }
                *snapshot.lock().expect("snapshot lock") = commander.snapshot(Instant::now());
            }
            if commander.is_armed() {
                let _ = vehicle.disarm();
            }
            Ok(())
        })?;
    Ok(CommanderThread {
        handle,
        events: erx,
        stop,
        thread: Some(thread),
    })
}

fn serve_requests(
    commander: &mut Commander,
    rx: &mpsc::Receiver<Envelope>,
    vehicle: &mut dyn VehicleLink,
    etx: &tokio::sync::mpsc::UnboundedSender<Event>,
) {
    while let Ok(env) = rx.try_recv() {
        let mut result = commander.handle(env.request, Instant::now());
        // Arming/disarming is only done once the vehicle says so.
        let actions = commander.take_actions();
        for a in actions {
            let ok = perform(vehicle, a);
            if let Err(e) = &ok {
                result = Err(Rejection::Failed(format!("vehicle: {e:#}")));
            }
            commander.action_done(a, ok.is_ok());
        }
        for e in commander.take_events() {
            let _ = etx.send(e);
        }
        if let Some(reply) = env.reply {
            let _ = reply.send(result);
        }
    }
}

/// Carry out one action on the vehicle.
fn perform(vehicle: &mut dyn VehicleLink, a: Action) -> anyhow::Result<()> {
    match a {
        Action::Arm => vehicle.arm(),
        Action::Disarm => vehicle.disarm(),
        Action::SetAttitudeGains(g) => vehicle.set_attitude_gains(g),
    }
}

fn run_actions(commander: &mut Commander, vehicle: &mut dyn VehicleLink) {
    for a in commander.take_actions() {
        let ok = perform(vehicle, a);
        commander.action_done(a, ok.is_ok());
    }
    let reports = vehicle.take_gain_reports();
    commander.vehicle_gains(vehicle.attitude_gains(), vehicle.gains_pending(), &reports);
}

/// Level attitude for a heading (helper for tests and telemetry).
pub fn level(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::in_process::InProcessVehicle;
    use qp_sitl::link::SitlConfig;

    fn maze() -> Mission {
        crate::mission::load(concat!(env!("CARGO_MANIFEST_DIR"), "/missions/maze.json")).unwrap()
    }

    /// A commander and an in-process vehicle landed below the maze's start.
    fn setup() -> (Commander, InProcessVehicle) {
        let m = maze();
        let params = VehicleParams::preset("crazyflie").unwrap();
        let ground = m.world.bounds.min.z;
        let home = Vector3::new(m.start.x, m.start.y, ground);
        let mut sc = SitlConfig::new(params.clone(), VehicleState::at_rest(home));
        sc.ground_height = Some(ground);
        let v = InProcessVehicle::from_config(&sc).unwrap();
        let t = Tuning::for_mission(&m, Gains::tuned(), &home);
        let c = Commander::new(&m, params, t, home, ground, Commander::file_mission(&m));
        (c, v)
    }

    /// Run `ticks` control ticks; `now` advances with simulated time.
    fn run(c: &mut Commander, v: &mut InProcessVehicle, t0: Instant, ticks: usize) -> Vec<Event> {
        let mut events = Vec::new();
        for _ in 0..ticks {
            let s = v.next_state().unwrap();
            let now = t0 + Duration::from_secs_f64(s.time.secs());
            let out = c.step(&s, now);
            run_actions(c, v);
            if let Some(t) = out.target {
                v.send_target(&t, s.time).unwrap();
            }
            events.extend(c.take_events());
        }
        events
    }

    fn request(
        c: &mut Commander,
        v: &mut InProcessVehicle,
        t0: Instant,
        r: Request,
    ) -> Result<(), Rejection> {
        let s = c.last_state.unwrap();
        let now = t0 + Duration::from_secs_f64(s.time.secs());
        let res = c.handle(r, now);
        run_actions(c, v);
        res
    }

    #[test]
    fn arm_takeoff_hold_land_disarm() {
        let (mut c, mut v) = setup();
        let t0 = Instant::now();
        run(&mut c, &mut v, t0, 10);
        assert_eq!(
            request(&mut c, &mut v, t0, Request::Takeoff { z: None }),
            Err(Rejection::Temporarily("arm first".into()))
        );
        request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
        assert!(c.is_armed());
        request(&mut c, &mut v, t0, Request::Takeoff { z: Some(1.2) }).unwrap();
        assert_eq!(c.mode(), FlightMode::Takeoff);
        run(&mut c, &mut v, t0, 800);
        assert_eq!(c.mode(), FlightMode::Loiter);
        let s = c.last_state.unwrap();
        assert!((s.position.z - 1.2).abs() < 0.05, "{}", s.position);
        assert!(request(&mut c, &mut v, t0, Request::Disarm { force: false }).is_err());
        request(&mut c, &mut v, t0, Request::Land).unwrap();
        run(&mut c, &mut v, t0, 1500);
        assert!(!c.is_armed(), "disarmed after touchdown");
        assert!(c.last_state.unwrap().position.z < 0.01);
    }

    #[test]
    fn prearm_fails_without_vehicle_state() {
        let (mut c, _v) = setup();
        let r = c.handle(Request::Arm { force: false }, Instant::now());
        assert!(matches!(r, Err(Rejection::Denied(_))), "{r:?}");
    }

    #[test]
    fn file_mission_flies_the_maze_and_reaches_every_item() {
        let (mut c, mut v) = setup();
        let t0 = Instant::now();
        run(&mut c, &mut v, t0, 5);
        request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
        request(&mut c, &mut v, t0, Request::MissionStart { first: None }).unwrap();
        let mut reached = Vec::new();
        let world = maze().world;
        let mut min_clear = f64::INFINITY;
        for _ in 0..60 {
            for e in run(&mut c, &mut v, t0, 100) {
                if let Event::ItemReached(s) = e {
                    reached.push(s);
                }
            }
            let p = c.last_state.unwrap().position;
            if p.z > 0.5 {
                min_clear = min_clear.min(world.clearance(&p));
            }
            if !c.is_armed() {
                break;
            }
        }
        let n = c.mission.len() as u16;
        assert_eq!(reached, (0..n).collect::<Vec<_>>());
        assert!(!c.is_armed());
        let g = maze().goal;
        let p = c.last_state.unwrap().position;
        assert!((p.xy() - g.xy()).norm() < 0.1, "landed at {p}, goal {g}");
        assert!(min_clear > 0.25, "clearance {min_clear}");
    }

    #[test]
    fn offboard_needs_a_stream_and_loss_holds_then_lands() {
        let (mut c, mut v) = setup();
        let t0 = Instant::now();
        run(&mut c, &mut v, t0, 5);
        request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
        request(&mut c, &mut v, t0, Request::Takeoff { z: Some(1.0) }).unwrap();
        run(&mut c, &mut v, t0, 600);
        assert!(request(&mut c, &mut v, t0, Request::SetMode(FlightMode::Offboard)).is_err());
        let home = c.home();
        let sp = OffboardSetpoint {
            pos: Some(Vector3::new(home.x + 0.5, home.y, 1.3)),
            vel: None,
            acc: None,
            yaw: None,
        };
        for _ in 0..5 {
            request(&mut c, &mut v, t0, Request::Offboard(sp)).unwrap();
            run(&mut c, &mut v, t0, 10);
        }
        request(&mut c, &mut v, t0, Request::SetMode(FlightMode::Offboard)).unwrap();
        for _ in 0..300 {
            request(&mut c, &mut v, t0, Request::Offboard(sp)).unwrap();
            run(&mut c, &mut v, t0, 1);
        }
        let p = c.last_state.unwrap().position;
        assert!((p - sp.pos.unwrap()).norm() < 0.05, "{p}");
        // Stop streaming: hold after COM_OF_LOSS_T, then land and disarm.
        run(&mut c, &mut v, t0, 150);
        assert_eq!(c.mode(), FlightMode::Loiter);
        run(&mut c, &mut v, t0, 2500);
        assert!(!c.is_armed());
    }

    #[test]
    fn tuning_is_validated_and_live() {
        let (mut c, _v) = setup();
        let mut t = *c.tuning();
        t.gains.kp.x = 12.0;
        c.handle(Request::Tune(t), Instant::now()).unwrap();
        assert_eq!(c.ctrl.gains.kp.x, 12.0);
        t.max_speed = -1.0;
        assert!(c.handle(Request::Tune(t), Instant::now()).is_err());
        assert_eq!(c.tuning().gains.kp.x, 12.0);
    }

    #[test]
    fn a_waypoint_in_a_block_is_refused_and_the_old_mission_kept() {
        let (mut c, _v) = setup();
        let old = c.mission.clone();
        let m = maze();
        let b = m.world.blocks[0];
        let inside = (b.min + b.max) / 2.0;
        let bad = vec![MissionStep {
            seq: 0,
            item: NavItem::Waypoint {
                pos: inside,
                hold_s: 0.0,
            },
        }];
        assert!(c.handle(Request::SetMission(bad), Instant::now()).is_err());
        assert_eq!(c.mission, old);
    }

    /// DO_CHANGE_SPEED between waypoints: one flight stage (no stop at the change), the legs
    /// after it at the new speed, every item reached in order.
    #[test]
    fn a_speed_change_does_not_stop_the_vehicle() {
        let (mut c, mut v) = setup();
        let m = maze();
        let plan =
            planner::plan_on_grid(&c.map.grid, &m.world, m.start, m.goal, &c.map.opts).unwrap();
        let a = plan.waypoints[plan.waypoints.len() / 2];
        let slow = 0.3;
        let steps: Vec<MissionStep> = [
            NavItem::Takeoff { z: Some(m.start.z) },
            NavItem::Waypoint {
                pos: a,
                hold_s: 0.0,
            },
            NavItem::ChangeSpeed { speed: slow },
            NavItem::Waypoint {
                pos: m.goal,
                hold_s: 0.0,
            },
            NavItem::Land { xy: None },
        ]
        .into_iter()
        .enumerate()
        .map(|(i, item)| MissionStep {
            seq: i as u16,
            item,
        })
        .collect();
        let t0 = Instant::now();
        run(&mut c, &mut v, t0, 5);
        request(&mut c, &mut v, t0, Request::SetMission(steps.clone())).unwrap();
        let kinds: Vec<StageKind> = c
            .mission_stages(&steps)
            .unwrap()
            .iter()
            .map(|s| s.kind)
            .collect();
        assert_eq!(
            kinds,
            [StageKind::Climb, StageKind::Fly, StageKind::Descend],
            "waypoints on both sides of the speed change are one stage"
        );
        request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
        request(&mut c, &mut v, t0, Request::MissionStart { first: None }).unwrap();
        let mut reached = Vec::new();
        // (time, speed, last item reached) of every tick.
        let mut log: Vec<(f64, f64, Option<u16>)> = Vec::new();
        for _ in 0..9000 {
            for e in run(&mut c, &mut v, t0, 1) {
                if let Event::ItemReached(s) = e {
                    reached.push(s);
                }
            }
            let s = v.truth().unwrap();
            log.push((s.time.secs(), s.velocity.norm(), reached.last().copied()));
            if !c.is_armed() {
                break;
            }
        }
        assert_eq!(reached, [0, 1, 2, 3, 4]);
        let fast = c.tuning().max_speed;
        let zone = |item: u16| log.iter().filter(move |l| l.2 == Some(item));
        let v_fast = zone(0).map(|l| l.1).fold(0.0, f64::max);
        let v_slow = zone(2).map(|l| l.1).fold(0.0, f64::max);
        assert!(
            v_fast > 0.8 * fast,
            "first leg at cruise speed: {v_fast:.3} m/s"
        );
        assert!(
            v_slow <= slow * 1.15,
            "after the change ≤ {slow}: {v_slow:.3} m/s"
        );
        assert!(v_slow >= slow * 0.8, "and at about it: {v_slow:.3} m/s");
        // At the change (item 1 and 2 reached at the same waypoint) the vehicle keeps moving.
        let t_a = zone(1).chain(zone(2)).next().unwrap().0;
        let v_min = log
            .iter()
            .filter(|l| (l.0 - t_a).abs() < 0.5)
            .map(|l| l.1)
            .fold(f64::INFINITY, f64::min);
        eprintln!(
            "speed change: fast leg {v_fast:.3}, slow leg {v_slow:.3}, at the change {v_min:.3} m/s"
        );
        assert!(
            v_min > 0.5 * slow,
            "no stop at the speed change: {v_min:.3} m/s"
        );
    }

    /// A GCS change of the onboard gains reaches the vehicle; one its attitude loop could not
    /// stand is refused before anything is sent.
    #[test]
    fn attitude_gains_reach_the_vehicle_and_unstable_ones_are_refused() {
        let (mut c, mut v) = setup();
        let t0 = Instant::now();
        run(&mut c, &mut v, t0, 5);
        let start = c.tuning().attitude;
        assert!(v.attitude_gains().unwrap().same_as(&start));
        let mut t = *c.tuning();
        t.attitude.kp_rate[0] = 0.6 * start.kp_rate[0];
        request(&mut c, &mut v, t0, Request::Tune(t)).unwrap();
        run(&mut c, &mut v, t0, 3);
        let on_vehicle = v.attitude_gains().unwrap();
        assert_eq!(on_vehicle.kp_rate[0] as f32, t.attitude.kp_rate[0] as f32);
        assert_eq!(on_vehicle.kp_rate[1], start.kp_rate[1]);
        assert!(c.tuning().attitude.same_as(&t.attitude));
        let mut bad = *c.tuning();
        bad.attitude.kd_rate = [0.0; 3];
        bad.attitude.kp_rate = [2000.0; 3];
        assert!(matches!(
            request(&mut c, &mut v, t0, Request::Tune(bad)),
            Err(Rejection::Denied(_))
        ));
        run(&mut c, &mut v, t0, 3);
        assert_eq!(
            v.attitude_gains().unwrap().kp_rate[0] as f32,
            t.attitude.kp_rate[0] as f32
        );
        assert_eq!(
            c.tuning().attitude.kd_rate,
            start.kd_rate,
            "the refused tuning is not applied"
        );
    }

    /// The vehicle reports its gains through PARAM_VALUE: float32, rate limits in deg/s. What
    /// comes back from that round trip is the commander's own tuning — no adoption, no event —
    /// while a value the vehicle really changed is adopted and told.
    #[test]
    fn gains_back_from_the_wire_are_the_same_gains_and_a_real_change_is_adopted() {
        let (mut c, _) = setup();
        let mine = c.tuning().attitude;
        let mut wire = mine;
        for p in qp_sitl::params::ATTITUDE_PARAMS {
            // What the parameter protocol gives back: the value in wire units (deg/s for rate
            // limits) through float32, stored again in the vehicle's units.
            p.put(&mut wire, p.get(&mine) as f32 as f64);
        }
        assert_ne!(wire, mine, "the round trip changes bits");
        c.take_events();
        c.vehicle_gains(Some(wire), 0, &[]);
        assert!(
            !c.take_events()
                .iter()
                .any(|e| matches!(e, Event::AttitudeGains(_))),
            "a wire round trip is no change"
        );
        assert_eq!(c.tuning().attitude, mine);
        // A small gain changed by the vehicle (a D of 0.01 by 5·10^-7, hundreds of float32
        // steps there) is a change.
        let mut changed = mine;
        changed.kd_rate[2] = 0.010_000_5;
        let mut small = mine;
        small.kd_rate[2] = 0.01;
        c.vehicle_gains(Some(small), 0, &[]);
        c.take_events();
        c.vehicle_gains(Some(changed), 0, &[]);
        assert!(c
            .take_events()
            .iter()
            .any(|e| matches!(e, Event::AttitudeGains(g) if g.kd_rate[2] == 0.010_000_5)));
        assert_eq!(c.tuning().attitude.kd_rate[2], 0.010_000_5);
    }

    /// Home on a block top: the vehicle takes off from the block, lands beside it on the floor
    /// (not in mid-air at the block's height), takes off again and returns to land on the block.
    #[test]
    fn takes_off_from_and_returns_to_a_block_top_landing_on_the_floor_between() {
        // Several mocap-noise seeds: resting on the top is measured just above or below it.
        for seed in 0..6 {
            block_top_round_trip(seed);
        }
    }

    fn block_top_round_trip(seed: u64) {
        let m = crate::mission::parse(
            r#"{"bounds": {"extents": [0, 6, 0, 4, 0, 3]},
                "blocks": [{"extents": [1, 2, 1, 3, 0, 1]}],
                "start": [1.5, 2.0, 1.6], "goal": [4.5, 2.0, 1.6]}"#,
            std::path::Path::new("table.json"),
        )
        .unwrap();
        let params = VehicleParams::preset("crazyflie").unwrap();
        let floor = m.world.bounds.min.z;
        let home = Vector3::new(m.start.x, m.start.y, m.world.surface_below(&m.start));
        assert_eq!(home.z, 1.0, "home is the table top");
        let mut sc = SitlConfig::new(params.clone(), VehicleState::at_rest(home));
        sc.ground_height = Some(floor);
        sc.platforms = m.world.platforms();
        sc.harness.seed = seed;
        let mut v = InProcessVehicle::from_config(&sc).unwrap();
        let t = Tuning::for_mission(&m, Gains::tuned(), &home);
        let mut c = Commander::new(&m, params, t, home, floor, Commander::file_mission(&m));
        let t0 = Instant::now();
        let fly_until_disarmed = |c: &mut Commander, v: &mut InProcessVehicle| {
            for _ in 0..40 {
                run(c, v, t0, 100);
                if !c.is_armed() {
                    return;
                }
            }
            panic!("still armed at {}", c.last_state.unwrap().position);
        };
        run(&mut c, &mut v, t0, 20);
        assert!(
            (v.truth().unwrap().position.z - 1.0).abs() < 1e-9,
            "resting on the table"
        );
        // Out to the goal over the floor and land there.
        let out = vec![
            MissionStep {
                seq: 0,
                item: NavItem::Takeoff { z: None },
            },
            MissionStep {
                seq: 1,
                item: NavItem::Waypoint {
                    pos: m.goal,
                    hold_s: 0.0,
                },
            },
            MissionStep {
                seq: 2,
                item: NavItem::Land { xy: None },
            },
        ];
        request(&mut c, &mut v, t0, Request::SetMission(out)).unwrap();
        request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
        request(&mut c, &mut v, t0, Request::MissionStart { first: Some(0) }).unwrap();
        fly_until_disarmed(&mut c, &mut v);
        let p = v.truth().unwrap().position;
        assert!((p.xy() - m.goal.xy()).norm() < 0.1, "landed at {p}");
        assert!(
            (p.z - floor).abs() < 1e-9,
            "on the floor beside the table: {p}"
        );
        // Back home: takeoff, return to launch, land on the table.
        let back = vec![
            MissionStep {
                seq: 0,
                item: NavItem::Takeoff { z: Some(1.6) },
            },
            MissionStep {
                seq: 1,
                item: NavItem::ReturnToLaunch,
            },
        ];
        request(&mut c, &mut v, t0, Request::SetMission(back)).unwrap();
        request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
        request(&mut c, &mut v, t0, Request::MissionStart { first: Some(0) }).unwrap();
        fly_until_disarmed(&mut c, &mut v);
        let p = v.truth().unwrap().position;
        assert!(
            (p.xy() - home.xy()).norm() < 0.1,
            "landed at {p}, home {home}"
        );
        assert!((p.z - 1.0).abs() < 1e-9, "on the table top again: {p}");
    }
}
