//! The commander: arming, flight modes and failsafes over a navigator, as PX4's commander +
//! navigator + mc_pos_control would be for an offboard lab computer.
//!
//! Why it exists: every decision about the flight lives here, so the MAVLink layer
//! (`crate::gcs`) only translates wire messages into [`Request`]s and [`Snapshot`]s back into
//! wire messages. [`Commander`] is a pure state machine — no I/O, no clock, no async runtime: it is
//! fed requests ([`Commander::handle`]) and vehicle states ([`Commander::tick`], one control
//! tick) with the [`WallTime`] they arrived at, and answers with the setpoint to send and the
//! [`Action`]s (arm, disarm, attitude gains) for the vehicle link. [`spawn`] starts the 100 Hz
//! loop that drives a [`VehicleLink`](crate::vehicle::VehicleLink) with it on its own thread; that
//! loop (`thread.rs`) is the only part that reads the clock.
//!
//! The rooms, split as PX4 splits them:
//! - this file: the public types, modes and requests, the control tick;
//! - `arming.rs`: prearm checks, arm and disarm, auto-disarm on the ground;
//! - `failsafe.rs`: vehicle-link freshness and offboard setpoint loss;
//! - `tuning.rs`: [`Tuning`] (what a GCS sets live) and the onboard attitude gains the vehicle
//!   confirms;
//! - `navigator/`: stages built from mission items and requests (one file per mode: mission,
//!   takeoff, land, RTL, offboard) and stage following — building is a pure function of the
//!   map, tuning, vehicle, home, start and steps, so it can move to a planning thread;
//! - `thread.rs`: the loop, [`CommanderHandle`] and [`CommanderThread`].
//!
//! Flight phases: landed (disarmed or armed idle) → takeoff (vertical climb) → mission /
//! offboard / loiter / reposition → land (vertical descent, touchdown detection, disarm) or RTL
//! (planned flight to above home, then land). Every planned flight goes leg by leg through the
//! voxel A* on the mission's map (never a straight line through a wall), and all legs of a
//! stage are fused into one smooth minimum-jerk trajectory by the flight pipeline
//! ([`flight::prepare`](mod@crate::flight::prepare), the same as `quadpilot fly`'s). Vertical
//! climbs and descents (next to the floor, where the planner's inflation forbids points) are
//! checked against the blocks with the robot radius.
//!
//! Honest about the vehicle (issue 16): planning runs off the control loop (`planning.rs`;
//! the vehicle holds on its setpoints meanwhile), an item is reached, a stage ends and a landing
//! is detected only from the measured state (never by a timer: `navigator::follow`), and the
//! vehicle's own reports (its armed state, its watchdog's texts) are watched: a vehicle that
//! disarmed itself is not flown on.
//!
//! Failsafes: offboard setpoint loss (no setpoint for `offboard_loss_s` → hold, then land after
//! `offboard_hold_s`), tracking (the vehicle more than `track_error_max` off its reference for
//! `track_error_s` → mission paused, hold or land per `track_loss_action`), an item missed
//! (the vehicle at a stage's end never came within the acceptance radius of it → paused,
//! holding), the vehicle disarming itself, vehicle link loss (no state → no arming; in flight
//! the SITL's own watchdog levels and lands), auto-disarm after landing and when armed idle on
//! the ground.
//!
//! Timers: those that wait for a person — the preflight idle disarm (`COM_DISARM_PRFLT`) and
//! offboard setpoint loss (`COM_OF_LOSS_T`) — run on the wall clock, because a GCS and its user
//! live in wall time whatever `--speedup` is (PX4 keeps them in simulated time: in lockstep SITL
//! at 50× a 10 s idle disarm would fire 0.2 s after arming, before any GCS sends its
//! MISSION_START). Those of the vehicle's physics — the disarm after touchdown, holds at
//! waypoints, the tracking failsafe — run on simulated time, as they measure what the vehicle
//! does.

mod airspace;
mod arming;
mod discover;
mod failsafe;
mod navigator;
mod planning;
#[cfg(test)]
mod tests;
mod thread;
mod tuning;

pub use airspace::{Airspace, Conflict, Motion};
pub use discover::{Repair, RepairDone};
pub use failsafe::LINK_TIMEOUT;
pub use navigator::StagePlan;
pub use planning::{PlanJob, PlanOutcome};
pub use thread::{
    spawn, spawn_seats, CommanderHandle, CommanderThread, Envelope, LoopConfig, LoopThread, SeatIo,
};
pub use tuning::Tuning;

use crate::control::{Controller, VehicleBelief};
use crate::fence::Fence;
use crate::geo::GeoOrigin;
use crate::mission::Mission;
use crate::trajectory::FlatOutput;
use nalgebra::Vector3;
use navigator::{Job, MapContext, NavContext, StageEnd, Start};
use planning::Planning;
use qp_sitl::params::VehicleParams;
use qp_wire::gains::AttitudeGains;
use qp_wire::{AttitudeTarget, NormThrust, VehicleState};
use std::sync::Arc;
use std::time::Duration;

/// Wall-clock time on the commander loop's clock (the time since it started). Link freshness
/// and the offboard setpoint stream are timed in it, because a GCS streams in wall time whatever
/// the simulation's speed-up; everything else runs on the vehicle's simulated time. The loop
/// reads the clock and hands the state machine the reading, so the machine stays a pure function
/// of its inputs (and tests drive it with any time they like).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct WallTime(Duration);

impl WallTime {
    /// The loop's start.
    pub const ZERO: WallTime = WallTime(Duration::ZERO);

    /// `since` the loop's start.
    pub fn from_start(since: Duration) -> Self {
        WallTime(since)
    }

    /// Time from `earlier` to `self` (zero if `earlier` is later).
    pub fn since(self, earlier: WallTime) -> Duration {
        self.0.saturating_sub(earlier.0)
    }
}

impl std::ops::Add<Duration> for WallTime {
    type Output = WallTime;
    fn add(self, d: Duration) -> WallTime {
        WallTime(self.0 + d)
    }
}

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
    /// Fly (planned) to this point and hold it `hold_s` seconds (NAV_WAYPOINT); reached
    /// within `acceptance` m (`None`: NAV_ACC_RAD); `yaw`: the heading to fly it with (ENU,
    /// rad; `None`: unchanged).
    Waypoint {
        pos: Vector3<f64>,
        hold_s: f64,
        acceptance: Option<f64>,
        yaw: Option<f64>,
    },
    /// Fly to `pos` (`None`: where the legs before end) and hold there `time_s` seconds
    /// (NAV_LOITER_TIME), or until the GCS moves the vehicle on (`None`: NAV_LOITER_UNLIM);
    /// `yaw` as for a waypoint.
    Loiter {
        pos: Option<Vector3<f64>>,
        time_s: Option<f64>,
        yaw: Option<f64>,
    },
    /// Stop where the legs before end and wait `s` seconds (NAV_DELAY).
    Delay { s: f64 },
    /// Go on at the item `target` (a seq), `repeat` times before going past (DO_JUMP).
    Jump { target: u16, repeat: u16 },
    /// Face this point from here on (DO_SET_ROI_LOCATION); `None`: stop facing one
    /// (DO_SET_ROI_NONE).
    Roi { at: Option<Vector3<f64>> },
    /// Stop and turn to `yaw` (ENU, rad), or by `yaw` when `relative` (counter-clockwise
    /// positive), at `rate` rad/s (`None`: the default) — CONDITION_YAW.
    Yaw {
        yaw: f64,
        relative: bool,
        rate: Option<f64>,
    },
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

impl NavItem {
    /// A plain waypoint: no hold, the default acceptance radius, the heading kept.
    pub fn waypoint(pos: Vector3<f64>) -> Self {
        NavItem::Waypoint {
            pos,
            hold_s: 0.0,
            acceptance: None,
            yaw: None,
        }
    }
}

/// A mission item with its sequence number on the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionStep {
    pub seq: u16,
    pub item: NavItem,
}

impl MissionStep {
    /// `items` as a mission: seq 0, 1, 2, … in order.
    pub fn numbered(items: Vec<NavItem>) -> Vec<MissionStep> {
        items
            .into_iter()
            .enumerate()
            .map(|(i, item)| MissionStep {
                seq: i as u16,
                item,
            })
            .collect()
    }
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
// `Tune` carries the whole tuning (~0.5 kB); requests are a few per second at most, so a
// box would buy nothing.
#[allow(clippy::large_enum_variant)]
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
    /// Replace the geofence (already validated; empty: no fence).
    SetFence(Fence),
    /// Replace the rally points (already validated, map frame ENU; empty: none). RTL returns to
    /// the nearest of home and these.
    SetRally(Vec<Vector3<f64>>),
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
    /// Accepted, then called off before it was done — a plan cancelled by a mode change, a
    /// landing, a disarm or a newer request (MAV_RESULT_CANCELLED).
    #[error("cancelled: {0}")]
    Cancelled(String),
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
    /// For the live view: the last commanded collective thrust (N) and whether the controller
    /// saturated, the plan of the stage flown now, and the geofence.
    pub thrust_n: Option<f64>,
    pub saturated: bool,
    pub plan: Option<Arc<StagePlan>>,
    pub fence: Arc<Fence>,
}

/// The commander state machine. See the module doc.
pub struct Commander {
    /// The vehicle's latest battery report (telemetry only).
    pub battery: Option<crate::vehicle::Battery>,
    /// The map the navigator plans in (shared, so a planning thread can hold it too): the
    /// mission's map with the fence of generation `map_fence_gen` in it.
    map: Arc<MapContext>,
    /// The mission's map without any fence (fenced maps are built from it).
    base_map: Arc<MapContext>,
    /// The geofence (GCS-uploaded) and its generation (bumped at every change).
    fence: Arc<Fence>,
    fence_gen: u64,
    map_fence_gen: u64,
    /// The rally points (GCS-uploaded, map frame): safe places RTL may return to instead of
    /// home.
    rally: Vec<Vector3<f64>>,
    /// What the stages being flown were planned for (to plan them again around a new fence).
    flying: Option<planning::Purpose>,
    vehicle: VehicleParams,
    tuning: Tuning,
    ctrl: Controller,
    home: Vector3<f64>,
    armed: bool,
    mode: FlightMode,
    /// What the navigator is doing now.
    job: Job,
    mission: Vec<MissionStep>,
    mission_current: u16,
    mission_finished: bool,
    last_state: Option<VehicleState>,
    last_state_wall: Option<WallTime>,
    last_tick_sim: Option<f64>,
    /// Armed and idle on the ground since (wall time: this timer waits for a person).
    armed_idle_since: Option<WallTime>,
    /// When the last offboard setpoint arrived, and the setpoint.
    last_offboard: Option<WallTime>,
    offboard_sp: Option<OffboardSetpoint>,
    /// Offboard loss failsafe: when the hold started (sim time).
    failsafe_hold_since: Option<f64>,
    failsafe: bool,
    events: Vec<Event>,
    actions: Vec<Action>,
    reference: Option<FlatOutput>,
    /// The last controller output's thrust (N) and saturation (telemetry only).
    thrust: Option<(f64, bool)>,
    /// The vehicle's attitude gains as it last confirmed them.
    attitude_confirmed: Option<AttitudeGains>,
    /// The plan being made off the loop (see `planning.rs`), the jobs to hand out, the id of
    /// the plan the last request started, and answers to requests whose plan is decided.
    planning: Option<Planning>,
    next_plan_id: u64,
    plan_jobs: Vec<PlanJob>,
    started_plan: Option<u64>,
    answers: Vec<(u64, Result<(), Rejection>)>,
    /// The tracking error has been above `track_error_max` since (sim time).
    track_bad_since: Option<f64>,
    /// A swarm's shared airspace, this vehicle's index in it and the required separation, m
    /// (`airspace.rs`): plans are checked against the others' committed motion.
    airspace: Option<(Airspace, usize, f64)>,
    /// A discovering map: the learned map and its readings (`discover.rs`).
    discover: Option<discover::Discovering>,
    /// The airspace's generation this commander last guarded its motion at.
    airspace_seen: u64,
}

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
        let map = Arc::new(MapContext::new(mission, &tuning, ground_z));
        let discover = discover::Discovering::new(mission, &map);
        let mut ctrl = Controller::new(
            tuning.controller,
            tuning.gains,
            &vehicle.controllers,
            VehicleBelief::from_params(&vehicle),
        );
        ctrl.limits_mut().max_tilt = tuning.max_tilt;
        Commander {
            battery: None,
            base_map: map.clone(),
            map,
            fence: Arc::new(Fence::default()),
            fence_gen: 0,
            map_fence_gen: 0,
            rally: Vec::new(),
            flying: None,
            vehicle,
            tuning,
            ctrl,
            home,
            armed: false,
            mode: FlightMode::Loiter,
            job: Job::Ground,
            mission: steps,
            mission_current: 0,
            mission_finished: false,
            last_state: None,
            last_state_wall: None,
            last_tick_sim: None,
            armed_idle_since: None,
            last_offboard: None,
            offboard_sp: None,
            failsafe_hold_since: None,
            failsafe: false,
            events: Vec::new(),
            actions: Vec::new(),
            reference: None,
            thrust: None,
            attitude_confirmed: None,
            planning: None,
            next_plan_id: 0,
            plan_jobs: Vec::new(),
            started_plan: None,
            answers: Vec::new(),
            track_bad_since: None,
            airspace: None,
            discover,
            airspace_seen: 0,
        }
    }

    /// Fly as vehicle `index` of a swarm in `airspace`, keeping `separation` (m,
    /// downwash-aware) from the others: every plan is checked against their committed motion
    /// (delayed or refused), and what this vehicle does is committed for theirs.
    pub fn join_airspace(&mut self, airspace: Airspace, index: usize, separation: f64) {
        self.airspace = Some((airspace, index, separation));
        self.commit_job();
    }

    /// What kind of job the navigator has, and how many stages are left (a change is news
    /// for the airspace).
    fn job_key(&self) -> (std::mem::Discriminant<Job>, usize) {
        let stages = match &self.job {
            Job::Stages(s) => s.len(),
            _ => 0,
        };
        (std::mem::discriminant(&self.job), stages)
    }

    /// Publish what the vehicle is doing now to the airspace (if it is in one): the stages it
    /// flies (from the first one's start), else where it stands or holds.
    fn commit_job(&self) {
        let Some((air, me, _)) = &self.airspace else {
            return;
        };
        let now = self.last_tick_sim.unwrap_or(0.0);
        let m = match &self.job {
            Job::Stages(st) => {
                let start = st.first().and_then(|s| s.t0).unwrap_or(now);
                Motion::of_stages(start, self.reference_position(), st)
            }
            Job::Hold(r) | Job::Offboard(r) => Motion::at(r.pos),
            Job::Ground | Job::TouchedDown { .. } => Motion::at(self.position()),
        };
        air.commit(*me, m);
    }

    /// The default onboard mission of a mission file: take off to the start height, fly the
    /// waypoints and the goal, land there.
    pub fn file_mission(mission: &Mission) -> Vec<MissionStep> {
        let mut items = vec![NavItem::Takeoff {
            z: Some(mission.start.z),
        }];
        for w in &mission.waypoints {
            items.push(NavItem::waypoint(*w));
        }
        items.push(NavItem::waypoint(mission.goal));
        items.push(NavItem::Land { xy: None });
        MissionStep::numbered(items)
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

    /// Actions since the last call (the loop carries them out and answers [`Self::action_done`]).
    pub fn take_actions(&mut self) -> Vec<Action> {
        std::mem::take(&mut self.actions)
    }

    fn say(&mut self, sev: Severity, text: impl Into<String>) {
        let text = text.into();
        tracing::info!(target: "commander", "{text}");
        self.events.push(Event::Text(sev, text));
    }

    fn landed(&self) -> bool {
        self.job.is_landed()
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

    /// What stage building needs of the commander, borrowed.
    fn nav(&self) -> NavContext<'_> {
        NavContext {
            map: &self.map,
            tuning: &self.tuning,
            vehicle: &self.vehicle,
            home: self.home,
            rally: &self.rally,
        }
    }

    /// Where new stages start from now.
    fn start(&self) -> Start {
        Start {
            position: self.position(),
            reference: self.reference_position(),
            airborne: !self.landed(),
        }
    }

    // ---------------------------------------------------------------------------------------
    // Requests
    // ---------------------------------------------------------------------------------------

    /// Handle one request from the ground, received at wall time `now`.
    ///
    /// A request that needs a plan (mission start, reposition, RTL) answers `Ok` once its
    /// planning has started ([`Commander::take_started_plan`] names it); its final answer comes
    /// through [`Commander::take_answers`]. A request that changes what the vehicle does
    /// cancels a plan being made.
    pub fn handle(&mut self, req: Request, now: WallTime) -> Result<(), Rejection> {
        self.started_plan = None;
        match &req {
            Request::Land => self.cancel_planning("landing"),
            Request::Takeoff { .. } => self.cancel_planning("takeoff"),
            Request::SetMode(m) => {
                // QGC selects AUTO.MISSION before its MISSION_START: that keeps the plan.
                let keeps = *m == FlightMode::Mission && self.planning_mode() == Some(*m);
                if !keeps {
                    self.cancel_planning(&format!("mode changed to {m:?}"));
                }
            }
            _ => {}
        }
        let r = self.handle_one(req, now);
        self.commit_job();
        r
    }

    fn handle_one(&mut self, req: Request, now: WallTime) -> Result<(), Rejection> {
        match req {
            Request::Arm { force } => self.arm(force, now),
            Request::Disarm { force } => self.disarm(force),
            Request::Takeoff { z } => self.takeoff(z),
            Request::Land => self.land(),
            Request::ReturnToLaunch => self.return_to_launch(),
            Request::MissionStart { first } => self.mission_start(first),
            Request::SetMode(mode) => self.request_mode(mode, now),
            Request::Reposition { target } => self.reposition(target),
            Request::Offboard(sp) => {
                self.offboard_setpoint(sp, now);
                Ok(())
            }
            Request::SetMission(steps) => self.set_mission(steps),
            Request::SetCurrent(seq) => self.set_current(seq),
            Request::Tune(t) => self.tune(t),
            Request::SetFence(f) => {
                self.set_fence(f);
                // Taken now: a replan it starts answers nobody (its outcome speaks for
                // itself in a STATUSTEXT), not the fence upload.
                self.started_plan = None;
                Ok(())
            }
            Request::SetRally(points) => {
                self.say(
                    Severity::Info,
                    match points.len() {
                        0 => "rally points cleared".to_string(),
                        n => format!("rally points: {n}"),
                    },
                );
                self.rally = points;
                Ok(())
            }
        }
    }

    /// The return to the nearest safe destination from where the vehicle is
    /// ([`NavContext::rtl_destination`]).
    fn rtl_purpose(&self) -> planning::Purpose {
        let (to, rally) = self.nav().rtl_destination(&self.position());
        planning::Purpose::Rtl { to, rally }
    }

    /// A new geofence. Plans from now on are made with it (the planning job puts it into the
    /// map, off the loop); a plan being made is made again with it. In flight, what is still
    /// to be flown is checked against it at once: if it keeps the planner's clearance, the
    /// vehicle flies on untouched (no stop, no jump); if not, the vehicle holds where its
    /// reference is and the flight is planned again around the fence from there. A fence that
    /// leaves no path: the plan fails, a STATUSTEXT says so, and the vehicle holds.
    fn set_fence(&mut self, fence: Fence) {
        self.fence_gen += 1;
        self.fence = Arc::new(fence);
        let zones = self.fence.zones.len();
        if zones == 0 {
            self.say(Severity::Info, "fence cleared");
        } else {
            self.say(Severity::Info, format!("fence: {zones} zones"));
        }
        if self.planning.is_some() {
            self.replan_for_fence();
            return;
        }
        if self.landed() {
            return;
        }
        let t = self.last_tick_sim.unwrap_or(0.0);
        let clearance = self.map.inflation();
        let p = self.reference_position();
        if self.fence.clearance([p.x, p.y]) < clearance {
            self.say(
                Severity::Warning,
                format!(
                    "fence: the vehicle is in or next to its forbidden space at [{:.2}, {:.2}]",
                    p.x, p.y
                ),
            );
        }
        let Job::Stages(stages) = &self.job else {
            return;
        };
        if navigator::clear_of(stages, t, &self.fence, clearance) {
            if !self.fence.is_empty() {
                self.say(Severity::Info, "fence clear of the path: flying on");
            }
            return;
        }
        let purpose = match (self.mode, self.flying.clone()) {
            (FlightMode::Mission, _) => {
                match navigator::unroll(&self.mission, self.mission_current as usize) {
                    Ok(steps) => planning::Purpose::Mission(steps),
                    Err(e) => {
                        self.hold_here();
                        self.say(Severity::Warning, format!("fence: holding ({e})"));
                        return;
                    }
                }
            }
            (FlightMode::Rtl, Some(p @ planning::Purpose::Rtl { .. })) => p,
            (FlightMode::Rtl, _) => self.rtl_purpose(),
            (FlightMode::Loiter, Some(p @ planning::Purpose::Reposition(_))) => p,
            _ => {
                self.hold_here();
                self.say(Severity::Warning, "fence in the way: holding");
                return;
            }
        };
        self.say(Severity::Warning, "fence in the way: holding, replanning");
        self.start_planning(purpose);
    }

    fn takeoff(&mut self, z: Option<f64>) -> Result<(), Rejection> {
        if !self.armed {
            return Err(Rejection::Temporarily("arm first".into()));
        }
        if !self.landed() {
            return Err(Rejection::Denied("already in the air".into()));
        }
        let stage = self
            .nav()
            .climb(self.position(), z)
            .map_err(Rejection::Denied)?;
        self.job = Job::Stages(vec![stage]);
        self.set_mode(FlightMode::Takeoff);
        Ok(())
    }

    fn land(&mut self) -> Result<(), Rejection> {
        if self.landed() {
            if self.armed {
                self.actions.push(Action::Disarm);
            }
            self.set_mode(FlightMode::Land);
            return Ok(());
        }
        let stage = self
            .nav()
            .descend(self.reference_position(), None)
            .map_err(Rejection::Denied)?;
        self.job = Job::Stages(vec![stage]);
        self.set_mode(FlightMode::Land);
        Ok(())
    }

    fn return_to_launch(&mut self) -> Result<(), Rejection> {
        if self.landed() {
            return Err(Rejection::Denied("landed".into()));
        }
        let purpose = self.rtl_purpose();
        self.start_planning(purpose);
        Ok(())
    }

    /// The mode the plan being made will fly in.
    fn planning_mode(&self) -> Option<FlightMode> {
        self.planning.as_ref().map(|p| match p.purpose {
            planning::Purpose::Mission(_) => FlightMode::Mission,
            planning::Purpose::Reposition(_) => FlightMode::Loiter,
            planning::Purpose::Rtl { .. } => FlightMode::Rtl,
        })
    }

    fn mission_start(&mut self, first: Option<u16>) -> Result<(), Rejection> {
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

    /// Fly to a new goal through the map and hold there (`None` components: keep the current).
    fn reposition(&mut self, target: [Option<f64>; 3]) -> Result<(), Rejection> {
        if self.landed() {
            return Err(Rejection::Temporarily("take off first".into()));
        }
        let p = self.reference_position();
        let goal = Vector3::new(
            target[0].unwrap_or(p.x),
            target[1].unwrap_or(p.y),
            target[2].unwrap_or(p.z),
        );
        self.start_planning(planning::Purpose::Reposition(goal));
        Ok(())
    }

    fn set_mission(&mut self, steps: Vec<MissionStep>) -> Result<(), Rejection> {
        self.check_mission(&steps).map_err(Rejection::Denied)?;
        if self.planning_mode() == Some(FlightMode::Mission) {
            self.cancel_planning("mission replaced");
            self.set_mode(FlightMode::Loiter);
        }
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

    fn set_current(&mut self, seq: u16) -> Result<(), Rejection> {
        if (seq as usize) >= self.mission.len().max(1) {
            return Err(Rejection::Denied(format!("no mission item {seq}")));
        }
        self.mission_current = seq;
        if self.mode == FlightMode::Mission && !self.landed() {
            return self.start_mission();
        }
        Ok(())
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

    fn request_mode(&mut self, mode: FlightMode, now: WallTime) -> Result<(), Rejection> {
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
            FlightMode::Takeoff => self.takeoff(None),
            FlightMode::Land => self.land(),
            FlightMode::Rtl => self.return_to_launch(),
            FlightMode::Offboard => self.enter_offboard(now),
        }
    }

    fn start_mission(&mut self) -> Result<(), Rejection> {
        if self.mission.is_empty() {
            return Err(Rejection::Denied("no mission".into()));
        }
        if !self.armed {
            return Err(Rejection::Temporarily("arm first".into()));
        }
        if self.planning_mode() == Some(FlightMode::Mission) {
            return Err(Rejection::Temporarily(
                "the mission is being planned".into(),
            ));
        }
        let from = self.mission_current as usize;
        let steps = navigator::unroll(&self.mission, from).map_err(Rejection::Denied)?;
        self.mission_finished = false;
        self.start_planning(planning::Purpose::Mission(steps));
        Ok(())
    }

    /// Validate a mission against the map: every point inside the bounds with clearance,
    /// vertical descents clear of blocks.
    pub fn check_mission(&self, steps: &[MissionStep]) -> Result<(), String> {
        navigator::check_mission(&self.map, steps)
    }

    // ---------------------------------------------------------------------------------------
    // The control tick
    // ---------------------------------------------------------------------------------------

    /// The vehicle's latest IMU report, before this tick's [`Self::tick`] (the INDI
    /// controller measures the achieved acceleration with it).
    pub fn observe_imu(&mut self, imu: &qp_wire::state::ImuReading) {
        self.ctrl.observe_imu(imu);
    }

    /// One control tick: the vehicle's state arrived at wall time `now`. Returns the setpoint
    /// to send for this tick.
    pub fn tick(&mut self, state: &VehicleState, now: WallTime) -> Output {
        let t = state.time.secs();
        let dt = self.last_tick_sim.map(|lt| t - lt).unwrap_or(0.0).max(0.0);
        self.last_tick_sim = Some(t);
        self.last_state = Some(*state);
        self.last_state_wall = Some(now);

        let job_was = self.job_key();
        self.offboard_failsafe(now, t);
        self.discover_tick(state, t);
        let reference =
            self.job
                .reference(t, dt, self.offboard_sp.as_ref(), self.tuning.max_speed, {
                    self.reference.map_or(0.0, |r| r.yaw)
                });
        self.advance_stages(state, t);
        self.tracking_failsafe(state, reference.as_ref(), t);
        self.auto_disarm(t, now);
        // Offboard from the ground: start tracking once armed.
        if self.mode == FlightMode::Offboard && self.armed && matches!(self.job, Job::Ground) {
            let p = self.position();
            self.job = Job::Offboard(FlatOutput::hold(p, 0.0));
            self.ctrl.reset();
        }

        self.reference = reference;
        // In a swarm: what the vehicle does changed on its own (a stage ended, a failsafe
        // hold, a touchdown): the others plan against that from now on, re-anchored in time.
        if self.airspace.is_some() && self.job_key() != job_was {
            self.commit_job();
        }
        // Someone's motion changed (this vehicle's first): check this one's against it.
        if let Some(g) = self.airspace.as_ref().map(|a| a.0.generation()) {
            if g != self.airspace_seen {
                self.airspace_seen = g;
                self.guard_airspace();
            }
        }
        self.thrust = None;
        let target = match (self.armed, reference) {
            (true, Some(r)) => {
                let o = self.ctrl.update(state, &r, dt);
                self.thrust = Some((o.thrust.0, o.saturated));
                Some(o.target)
            }
            (true, None) => {
                self.ctrl.reset();
                Some(AttitudeTarget::level(0.0, NormThrust(0.0)))
            }
            (false, _) => None,
        };
        Output { target, reference }
    }

    /// Follow the stages one tick: report the items reached, and at the end of the last stage
    /// hold there (or, after a descent, stand touched down).
    fn advance_stages(&mut self, state: &VehicleState, t: f64) {
        let Job::Stages(stages) = &mut self.job else {
            return;
        };
        let progress =
            navigator::follow(stages, &self.map, state, t, self.tuning.acceptance_radius);
        for seq in progress.reached {
            self.item_reached(seq);
        }
        match progress.end {
            None | Some(StageEnd::Next) => {}
            Some(StageEnd::TouchedDown) => {
                self.job = Job::TouchedDown { since: t };
                self.ctrl.reset();
                self.say(Severity::Info, "landed");
            }
            Some(StageEnd::Missed { seq, miss, radius }) => {
                self.hold_here();
                self.say(
                    Severity::Warning,
                    format!(
                        "item {seq} not reached ({miss:.2} m from it, acceptance {radius:.2} m): \
                         mission paused, holding"
                    ),
                );
                self.set_mode(FlightMode::Loiter);
                self.failsafe = true;
            }
            Some(StageEnd::Finished(r)) => {
                self.job = Job::Hold(FlatOutput::hold(r.pos, r.yaw));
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

    /// The telemetry view at wall time `now`.
    pub fn snapshot(&self, now: WallTime) -> Snapshot {
        Snapshot {
            state: self.last_state,
            armed: self.armed,
            mode: self.mode,
            landed: self.job.landed_state(),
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
            thrust_n: self.thrust.map(|t| t.0),
            saturated: self.thrust.is_some_and(|t| t.1),
            plan: match &self.job {
                Job::Stages(s) => s.first().map(|s| s.plan.clone()),
                _ => None,
            },
            fence: self.fence.clone(),
        }
    }
}
