//! The navigator: turns mission items and requests into [`Stage`]s — trajectories between the
//! places where the vehicle really stops — and follows them, reporting the items reached.
//!
//! Why it exists: as PX4's navigator keeps one file per navigation mode over a shared
//! `mission_block`, this module holds what every mode shares — the map it plans in
//! ([`MapContext`]), the planned fly stage ([`NavContext::fly`], through the same flight
//! pipeline as `quadpilot fly`: [`crate::flight::prepare`]), vertical moves next to the floor,
//! and stage following ([`follow`]) — and `mission.rs`, `takeoff.rs`, `land.rs`, `rtl.rs` and
//! `offboard.rs` build their own stages.
//!
//! Building is a pure function of what it is given — [`NavContext`] (map, tuning, vehicle,
//! home), a [`Start`] and the steps — never of the commander, so it can run on another thread.
//! Following is separate: [`follow`] advances the current stage on a vehicle state and says what
//! happened; the commander turns that into events and mode changes.

mod land;
mod mission;
mod offboard;
mod rtl;
mod takeoff;

pub(super) use mission::{check_mission, unroll};

use super::{LandedState, OffboardSetpoint, Tuning};
use crate::fence::Fence;
use crate::flight::prepare::{self, PlanningGrid};
use crate::mission::Mission;
use crate::trajectory::{FlatOutput, TimeAllocation, Trajectory};
use crate::world::World;
use nalgebra::Vector3;
use qp_sitl::params::VehicleParams;
use qp_wire::frames::wrap_pi;
use qp_wire::VehicleState;

/// Touchdown: within this height of the surface below…
pub(super) const TOUCHDOWN_HEIGHT: f64 = 0.03;
/// … and slower than this, m/s.
const TOUCHDOWN_SPEED: f64 = 0.15;
/// A landing reference ends this far below the surface, so the vehicle really sits down.
const LAND_UNDERSHOOT: f64 = 0.05;

/// The map the navigator plans in: what the autopilot knows of the mission's world (all of it,
/// or — when the mission discovers its map — what it knew before take-off and has learned
/// since, never the truth), its planning grid at the tuning's resolution and inflation, and the
/// floor where no block is.
#[derive(Debug, Clone)]
pub(super) struct MapContext {
    /// The mission, its `world` what the autopilot knows.
    pub mission: Mission,
    pub grid: PlanningGrid,
    /// The floor where no block is (block tops under the vehicle are floors too).
    pub floor: f64,
    /// The map is being discovered: fly stages repair their path in flight
    /// ([`crate::flight::replan::Replanner`]).
    pub discovers: bool,
    /// The geofence's boxes in `mission.world` (a repair in flight keeps them).
    pub fence_boxes: Vec<crate::world::Aabb>,
}

impl MapContext {
    pub fn new(mission: &Mission, tuning: &Tuning, floor: f64) -> Self {
        // The same grid rule as `quadpilot fly`, unless the GCS fixed a resolution.
        let inflation = mission.robot_radius + tuning.plan_margin;
        let mut known = mission.clone();
        known.world = mission.known_world();
        MapContext {
            mission: known,
            grid: PlanningGrid::for_mission(mission, tuning.fixed_plan_resolution(), inflation),
            floor,
            discovers: mission.discovers(),
            fence_boxes: Vec::new(),
        }
    }

    /// The map of a discovering `mission` as `learned` knows it (its known and learned blocks,
    /// its grid).
    pub fn from_learned(
        mission: &Mission,
        learned: &crate::mapping::LearnedMap,
        floor: f64,
    ) -> Self {
        let mut m = mission.clone();
        m.world = learned.world().clone();
        let grid = learned.grid().clone();
        let opts = crate::planner::PlanOptions {
            resolution: grid.resolution(),
            inflation: grid.inflation(),
        };
        MapContext {
            mission: m,
            grid: PlanningGrid { grid, opts },
            floor,
            discovers: true,
            fence_boxes: Vec::new(),
        }
    }

    pub fn world(&self) -> &World {
        &self.mission.world
    }

    /// The planner's inflation: robot radius + margin.
    pub fn inflation(&self) -> f64 {
        self.grid.opts.inflation
    }

    /// What a vehicle measured at `p` stands on or would land on (a block top or the floor),
    /// with that block's index: [`World::support_under`].
    pub fn support_under(&self, p: &Vector3<f64>) -> (f64, Option<usize>) {
        self.world().support_under(p, self.floor, TOUCHDOWN_HEIGHT)
    }

    /// This map with `fence` in it: the space it forbids covered by floor-to-ceiling blocks
    /// ([`Fence::forbidden_boxes`] on the grid's xy raster) added to the world, and marked on
    /// the grid as any learned block is ([`crate::occupancy::OccupancyGrid::mark_block`]:
    /// exactly the grid a rebuild would give). Costs a copy of the grid: run it off the loop.
    pub fn fenced(&self, fence: &Fence) -> MapContext {
        let mut m = self.clone();
        let res = self.grid.grid.resolution();
        for b in fence.apply(&mut m.mission.world, [res.x, res.y]) {
            m.grid.grid.mark_block(&b);
            m.fence_boxes.push(b);
        }
        m
    }

    /// The height of [`MapContext::support_under`].
    pub fn surface_below(&self, p: &Vector3<f64>) -> f64 {
        self.support_under(p).0
    }
}

/// What the navigator is doing now: the source of the reference the position loop tracks.
#[derive(Debug, Clone)]
pub(super) enum Job {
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

impl Job {
    pub fn is_landed(&self) -> bool {
        matches!(self, Job::Ground | Job::TouchedDown { .. })
    }

    /// MAV_LANDED_STATE of this job.
    pub fn landed_state(&self) -> LandedState {
        match self {
            Job::Ground | Job::TouchedDown { .. } => LandedState::OnGround,
            Job::Stages(s) => match s.first().map(|s| s.kind) {
                Some(StageKind::Climb) => LandedState::TakingOff,
                Some(StageKind::Descend) => LandedState::Landing,
                _ => LandedState::InAir,
            },
            _ => LandedState::InAir,
        }
    }

    /// The reference at sim time `t`, `dt` after the previous tick: a stage's clock starts at its
    /// first tick and its heading follows the stage's schedule from `yaw` (the previous
    /// reference's); the offboard reference moves toward the latest setpoint at most at
    /// `max_speed`.
    pub fn reference(
        &mut self,
        t: f64,
        dt: f64,
        offboard: Option<&OffboardSetpoint>,
        max_speed: f64,
        yaw: f64,
    ) -> Option<FlatOutput> {
        match self {
            Job::Ground | Job::TouchedDown { .. } => None,
            Job::Hold(r) => Some(*r),
            Job::Offboard(r) => {
                if let Some(sp) = offboard {
                    *r = offboard::reference(r, sp, dt, max_speed);
                }
                Some(*r)
            }
            Job::Stages(stages) => {
                let st = &mut stages[0];
                let t0 = *st.t0.get_or_insert(t);
                let mut r = st.sample(t - t0);
                let (y, rate) = st.heading(t - t0, &r.pos, yaw, dt);
                r.yaw = y;
                r.yaw_rate = rate;
                Some(r)
            }
        }
    }
}

/// What the live view draws of a stage (`serve --view`, `src/view/live.rs`): its A* path and
/// pruned waypoints (empty for a stage not planned by A*: a climb, a descent) and its
/// trajectory; built once with the stage and shared with the telemetry snapshot.
#[derive(Debug, Clone, PartialEq)]
pub struct StagePlan {
    pub kind: &'static str,
    pub dense: Vec<Vector3<f64>>,
    pub waypoints: Vec<Vector3<f64>>,
    pub trajectory: Trajectory,
}

/// A trajectory being flown, with the mission items it reaches and the heading it keeps.
#[derive(Debug, Clone)]
pub(super) struct Stage {
    pub kind: StageKind,
    pub traj: Trajectory,
    /// For the live view (see [`StagePlan`]).
    pub plan: std::sync::Arc<StagePlan>,
    /// Sim time the stage started (set when it becomes active).
    pub t0: Option<f64>,
    /// The mission items reached in this stage, in order.
    pub marks: Vec<Mark>,
    /// Hold at the end this long, s, from the vehicle's first arrival there (∞: until the
    /// GCS moves the vehicle on, NAV_LOITER_UNLIM).
    pub hold_s: f64,
    /// Sim time the vehicle first arrived at the end (after the reference ended).
    pub arrived: Option<f64>,
    /// The heading from each time along `traj` on (ascending; before the first: keep).
    pub headings: Vec<(f64, Heading)>,
    /// Of a planned fly stage: where each of `headings` begins (the end of the leg before),
    /// so that a repaired stage begins it when its current reference passes there.
    pub heading_points: Vec<Vector3<f64>>,
    /// Fastest heading change, rad/s.
    pub yaw_rate: f64,
    /// The heading the reference has now (slewed toward the schedule's), rad ENU.
    pub yaw: Option<f64>,
    /// The heading a [`Heading::Turn`] turns from: the reference's when the turn begins.
    pub turn_from: Option<f64>,
    /// Over a discovering map: the reference that repairs the path in flight (`traj` is then
    /// only the plan it started with).
    pub replan: Option<Box<crate::commander::discover::StageReplan>>,
}

/// The default fastest heading change of a mission, rad/s (PX4's MPC_YAWRAUTO_MAX: 45°/s).
pub(super) const MAX_YAW_RATE: f64 = std::f64::consts::FRAC_PI_4;
/// A heading counts as reached within this, rad (PX4's MIS_YAW_ERR: 12°).
pub(super) const YAW_ACCEPTANCE: f64 = 12.0 * std::f64::consts::PI / 180.0;
/// Closer than this horizontally to a region of interest, its bearing is undefined: keep.
const ROI_MIN_DISTANCE: f64 = 0.5;

/// What the vehicle's heading does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Heading {
    /// Keep the heading it has.
    Keep,
    /// Turn to this heading (ENU yaw, rad).
    Fixed(f64),
    /// Turn by this much (rad, counter-clockwise positive) from the heading it has when the
    /// turn begins (a relative CONDITION_YAW).
    Turn(f64),
    /// Face this point (DO_SET_ROI_LOCATION).
    Roi(Vector3<f64>),
}

/// A mission item a stage reaches: at time `t` along its trajectory, at `pos`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Mark {
    pub seq: u16,
    pub t: f64,
    pub pos: Vector3<f64>,
    /// Its own acceptance radius (a waypoint's param 2), m; `None`: the commander's.
    pub acceptance: Option<f64>,
    /// A heading it also needs (CONDITION_YAW): reached when the vehicle's is within
    /// [`YAW_ACCEPTANCE`] of the reference's and the reference's has arrived at it.
    pub heading: bool,
    /// Reached only once the stage's hold is over (a waypoint's hold time, a timed loiter, a
    /// delay: PX4 reports them reached when they are done).
    pub after_hold: bool,
}

impl Mark {
    pub fn at(seq: u16, t: f64, pos: Vector3<f64>) -> Self {
        Mark {
            seq,
            t,
            pos,
            acceptance: None,
            heading: false,
            after_hold: false,
        }
    }
}

impl Stage {
    pub fn new(kind: StageKind, traj: Trajectory) -> Self {
        let plan = std::sync::Arc::new(StagePlan {
            kind: match kind {
                StageKind::Climb => "climb",
                StageKind::Fly => "fly",
                StageKind::Descend => "descend",
            },
            dense: Vec::new(),
            waypoints: Vec::new(),
            trajectory: traj.clone(),
        });
        Stage {
            kind,
            traj,
            plan,
            t0: None,
            marks: Vec::new(),
            hold_s: 0.0,
            arrived: None,
            headings: Vec::new(),
            heading_points: Vec::new(),
            yaw_rate: MAX_YAW_RATE,
            yaw: None,
            turn_from: None,
            replan: None,
        }
    }

    /// The reference at `tau` along the stage.
    pub fn sample(&self, tau: f64) -> FlatOutput {
        match &self.replan {
            Some(r) => r.replanner.sample(tau),
            None => self.traj.sample(tau),
        }
    }

    /// When the reference ends (a repaired one's current end).
    pub fn duration(&self) -> f64 {
        match &self.replan {
            Some(r) => r.replanner.end(),
            None => self.traj.duration(),
        }
    }

    /// Whether the reference has come to mark `m` at `tau`: a repaired stage's items when its
    /// current reference passes them (those at its end when it ends).
    fn mark_due(&self, m: &Mark, tau: f64) -> bool {
        match &self.replan {
            Some(r) if m.t > 0.0 => r.replanner.due(&m.pos, tau),
            _ => tau >= m.t,
        }
    }

    /// A stage that stays at `p` (a NAV_DELAY, a CONDITION_YAW).
    pub fn stay(p: Vector3<f64>) -> Self {
        Stage::new(StageKind::Fly, Trajectory::hold(p))
    }

    /// The schedule's heading at `tau`.
    fn scheduled(&self, tau: f64) -> Heading {
        let begun = |i: usize, from: f64| match (&self.replan, self.heading_points.get(i)) {
            (Some(r), Some(p)) if from > 0.0 => r.replanner.due(p, tau),
            _ => tau >= from,
        };
        self.headings
            .iter()
            .enumerate()
            .rev()
            .find(|(i, (from, _))| begun(*i, *from))
            .map_or(Heading::Keep, |(_, h)| h.1)
    }

    /// How far the reference's heading `now` still has to turn at `tau` for the reference at
    /// `pos`, rad (a relative turn the way it was asked, anything else the shorter way).
    fn heading_error(&self, tau: f64, pos: &Vector3<f64>, now: f64) -> f64 {
        match self.scheduled(tau) {
            Heading::Keep => 0.0,
            Heading::Fixed(y) => wrap_pi(y - now),
            Heading::Turn(d) => self.turn_from.unwrap_or(now) + d - now,
            Heading::Roi(p) => {
                let d = p - pos;
                if d.xy().norm() < ROI_MIN_DISTANCE {
                    0.0
                } else {
                    wrap_pi(d.y.atan2(d.x) - now)
                }
            }
        }
    }

    /// The reference's heading and heading rate at `tau`, `dt` after the last tick: it turns
    /// toward the schedule's at most at `yaw_rate`, starting from `prev` at the stage's first
    /// tick.
    fn heading(&mut self, tau: f64, pos: &Vector3<f64>, prev: f64, dt: f64) -> (f64, f64) {
        let now = *self.yaw.get_or_insert(prev);
        if matches!(self.scheduled(tau), Heading::Turn(_)) {
            self.turn_from.get_or_insert(now);
        }
        let step = self.yaw_rate * dt;
        let d = self.heading_error(tau, pos, now).clamp(-step, step);
        let y = now + d;
        self.yaw = Some(y);
        (wrap_pi(y), if dt > 0.0 { d / dt } else { 0.0 })
    }

    /// Whether the reference's heading has arrived at the schedule's at `tau`.
    fn heading_settled(&self, tau: f64, pos: &Vector3<f64>) -> bool {
        self.yaw
            .is_some_and(|now| self.heading_error(tau, pos, now).abs() < 1e-6)
    }
}

/// Whether what is still to be flown of `stages` (the first one from its time `t`, the rest
/// whole) keeps `clearance` horizontally from what `fence` forbids, sampled every 20 ms.
/// Vertical stages (climbs, descents) are not checked: they stay where they are.
pub(super) fn clear_of(stages: &[Stage], t: f64, fence: &Fence, clearance: f64) -> bool {
    stages.iter().enumerate().all(|(i, st)| {
        if st.kind != StageKind::Fly {
            return true;
        }
        let from = if i == 0 {
            st.t0.map_or(0.0, |t0| (t - t0).max(0.0))
        } else {
            0.0
        };
        let end = st.traj.duration();
        let n = ((end - from) / 0.02).ceil().clamp(0.0, 1e6) as usize;
        (0..=n).all(|k| {
            let p = st.traj.sample((from + k as f64 * 0.02).min(end)).pos;
            fence.keeps([p.x, p.y], clearance)
        })
    })
}

/// The vehicle's measured heading (ENU yaw), rad.
pub(super) fn measured_yaw(state: &VehicleState) -> f64 {
    state.attitude.euler_angles().2
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum StageKind {
    Climb,
    Fly,
    /// Vertical descent ending in touchdown; the mark (if any) is the LAND item.
    Descend,
}

/// Where new stages start: the vehicle's measured position (a climb starts there), where its
/// reference is (flights start there, without a jump), and whether it is flying.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Start {
    pub position: Vector3<f64>,
    pub reference: Vector3<f64>,
    pub airborne: bool,
}

/// One leg of a flight stage: fly to `to` at cruise speed `speed` with `heading`; `seq` is the
/// mission item reached there (None: a leg of the navigator's own), within `acceptance` (None:
/// the commander's radius).
#[derive(Debug, Clone, Copy)]
pub(super) struct Leg {
    pub seq: Option<u16>,
    pub to: Vector3<f64>,
    pub speed: f64,
    pub heading: Heading,
    pub acceptance: Option<f64>,
}

/// Everything stage building reads, borrowed: the map, the tuning, the vehicle (its thrust
/// limit), home and the rally points. Stage building is a method of this, never of the
/// commander.
#[derive(Debug, Clone, Copy)]
pub(super) struct NavContext<'a> {
    pub map: &'a MapContext,
    pub tuning: &'a Tuning,
    pub vehicle: &'a VehicleParams,
    pub home: Vector3<f64>,
    pub rally: &'a [Vector3<f64>],
}

impl NavContext<'_> {
    /// Where a return to launch from `p` goes (PX4's multicopter default, RTL_TYPE 0): the
    /// closest safe destination of home and the rally points, by horizontal distance, home on
    /// a tie; with the rally point's index (`None`: home).
    pub fn rtl_destination(&self, p: &Vector3<f64>) -> (Vector3<f64>, Option<usize>) {
        let d = |q: &Vector3<f64>| (q.x - p.x).hypot(q.y - p.y);
        let mut best = (self.home, None, d(&self.home));
        for (i, r) in self.rally.iter().enumerate() {
            if d(r) < best.2 {
                best = (*r, Some(i), d(r));
            }
        }
        (best.0, best.1)
    }

    fn default_takeoff_z(&self) -> f64 {
        self.home.z + self.tuning.takeoff_height
    }

    /// One leg at the default cruise speed.
    pub fn leg(&self, to: Vector3<f64>) -> [Leg; 1] {
        [Leg {
            seq: None,
            to,
            speed: self.tuning.max_speed,
            heading: Heading::Keep,
            acceptance: None,
        }]
    }

    /// A planned flight from `from` through `legs`, each planned on the grid and flown at its own
    /// cruise speed, all fused into one trajectory (no stop between legs, also where the speed
    /// changes) by the flight pipeline: [`prepare::plan_route`], [`prepare::fit_route`].
    pub fn fly(&self, from: Vector3<f64>, legs: &[Leg]) -> Result<Stage, String> {
        let world = self.map.world();
        // Into space it has not seen, no faster than `quadpilot fly` flies it (a leg's own
        // speed replaces the allocation's limit, so it is capped too).
        let cap = if self.map.discovers {
            self.tuning.max_speed.min(prepare::DISCOVERY_MAX_SPEED)
        } else {
            self.tuning.max_speed
        };
        // A leg that ends where the route already is (a speed change where the legs before it
        // end) marks its item there but is not planned.
        let mut planned = Vec::with_capacity(legs.len());
        let mut prev = from;
        for leg in legs {
            if (leg.to - prev).norm() < 1e-3 {
                continue;
            }
            planned.push(prepare::Leg {
                to: leg.to,
                speed: Some(leg.speed.min(cap)),
            });
            prev = leg.to;
        }
        let mut fit_opts = None;
        let mut route =
            prepare::plan_route(world, &self.map.grid, from, &planned).map_err(|e| {
                let p = e.to;
                format!(
                    "no path to [{:.2}, {:.2}, {:.2}]: {}",
                    p.x, p.y, p.z, e.source
                )
            })?;
        let traj = if route.waypoints.len() < 2 {
            Trajectory::hold(from)
        } else {
            // The time-optimal allocation of `quadpilot fly`, under the vehicle file's lab
            // profile and the GCS's speed and acceleration limits (MPC_XY_VEL_MAX,
            // MPC_ACC_HOR_MAX); `self.vehicle` is the believed vehicle.
            let thrust_to_mass = self.vehicle.max_thrust().0 / self.vehicle.mass;
            let limits = prepare::profile_limits(
                &self.vehicle.profiles.lab,
                thrust_to_mass,
                Some(cap),
                Some(self.tuning.max_accel),
            );
            let opts = prepare::trajectory_options_for(
                TimeAllocation::Optimal(limits),
                thrust_to_mass,
                self.map.mission.robot_radius,
                self.tuning.plan_margin,
            );
            let traj = prepare::fit_route(world, &mut route, &opts)
                .map_err(|e| format!("trajectory: {e}"))?
                .trajectory;
            fit_opts = Some(opts);
            traj
        };
        let ends: Vec<Vector3<f64>> = legs.iter().map(|l| l.to).collect();
        let times = traj.pass_times(&ends);
        let replan = match (self.map.discovers, fit_opts) {
            (true, Some(opts)) => Some(Box::new(crate::commander::discover::StageReplan::new(
                self.map, from, &planned, &traj, opts, &route,
            ))),
            _ => None,
        };
        let mut st = Stage::new(StageKind::Fly, traj);
        st.replan = replan;
        let view = std::sync::Arc::make_mut(&mut st.plan);
        (view.dense, view.waypoints) = (route.dense_path.clone(), route.waypoints.clone());
        let (mut begin, mut begin_at) = (0.0, from);
        for (leg, &t) in legs.iter().zip(&times) {
            if let Some(seq) = leg.seq {
                st.marks.push(Mark {
                    acceptance: leg.acceptance,
                    ..Mark::at(seq, t, leg.to)
                });
            }
            // A leg's heading applies from where the leg before it ends.
            if st.headings.last().map(|h| h.1) != Some(leg.heading) {
                st.headings.push((begin, leg.heading));
                st.heading_points.push(begin_at);
            }
            (begin, begin_at) = (t, leg.to);
        }
        Ok(st)
    }

    /// The vertical segment a → b must keep the robot radius from every block but the one it
    /// stands on (taking off from or landing on a block top touches that block by definition).
    fn check_vertical(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Result<(), String> {
        let r = self.map.mission.robot_radius;
        let world = self.map.world();
        let low = if a.z <= b.z { a } else { b };
        let support = self.map.support_under(low).1;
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

/// What following the stages did in one tick.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct Progress {
    /// Items reached, in order (at a stage's end: also those it still held).
    pub reached: Vec<u16>,
    pub end: Option<StageEnd>,
}

/// How a stage ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum StageEnd {
    /// The next stage follows.
    Next,
    /// A descent touched down.
    TouchedDown,
    /// The last stage ended here: hold this.
    Finished(FlatOutput),
    /// The vehicle is at the stage's end but never came within the acceptance `radius` of
    /// item `seq` (closest now: `miss` m): it was not reached, and the mission cannot go on as
    /// if it were.
    Missed { seq: u16, miss: f64, radius: f64 },
}

/// Follow the first of `stages` (started, see [`Job::reference`]) at sim time `t` with the
/// vehicle at `state`, deciding everything from the measured state (PX4's mission_block): an
/// item is reached when the vehicle is within `acceptance` of it once the reference has
/// passed it (so a path that comes back past an item, or a speed zone that starts there, is
/// not entered early); a stage ends once the reference has ended and the vehicle has
/// been at its end for the stage's hold time, counted from its first arrival (PX4 counts a
/// waypoint's hold from the first reach); a descent ends at touchdown on the surface below.
/// No timer ever reaches an item or ends a stage: a vehicle that does not get there stays in
/// the stage (the commander's tracking failsafe decides what then). An item still unreached
/// when the vehicle is at the stage's end was missed: [`StageEnd::Missed`]. An ended stage
/// is removed.
pub(super) fn follow(
    stages: &mut Vec<Stage>,
    map: &MapContext,
    state: &VehicleState,
    t: f64,
    acceptance: f64,
) -> Progress {
    let st = &mut stages[0];
    let Some(t0) = st.t0 else {
        return Progress::default();
    };
    let tau = t - t0;
    let mut reached = Vec::new();
    let descend = st.kind == StageKind::Descend;
    let reference = st.sample(tau).pos;
    let yaw = measured_yaw(state);
    let heading_there = |st: &Stage| {
        st.heading_settled(tau, &reference)
            && st
                .yaw
                .is_some_and(|y| wrap_pi(y - yaw).abs() <= YAW_ACCEPTANCE)
    };
    // The first mark still waiting only for the vehicle's heading.
    let mut turning = false;
    while let Some(&m) = st.marks.first() {
        if m.after_hold {
            // Reached when the stage is done, below.
            break;
        }
        let close = (state.position - m.pos).norm() <= m.acceptance.unwrap_or(acceptance);
        let heading = !m.heading || heading_there(st);
        let due = st.mark_due(&m, tau);
        if !descend && close && due && heading {
            reached.push(m.seq);
            st.marks.remove(0);
        } else {
            turning = close && due && !heading;
            break;
        }
    }
    let end = st.duration();
    let done = match st.kind {
        StageKind::Descend => {
            // The land detector: low over the surface below and slow (a descent starts in
            // the air, so the first half of its reference cannot be a touchdown).
            let below = map.surface_below(&state.position);
            let low = state.position.z <= below + TOUCHDOWN_HEIGHT;
            let slow = state.velocity.norm() <= TOUCHDOWN_SPEED;
            low && slow && tau >= 0.5 * end
        }
        _ => {
            let at_end = (state.position - st.sample(1e9).pos).norm() <= acceptance.max(0.1);
            if tau >= end && at_end {
                let since = *st.arrived.get_or_insert(t);
                if turning {
                    // There, still turning to the item's heading: wait (the tracking
                    // failsafe watches a vehicle that never gets there).
                    return Progress { reached, end: None };
                }
                if let Some(m) = st.marks.first().filter(|m| !m.after_hold) {
                    let miss = (state.position - m.pos).norm();
                    return Progress {
                        reached,
                        end: Some(StageEnd::Missed {
                            seq: m.seq,
                            miss,
                            radius: m.acceptance.unwrap_or(acceptance),
                        }),
                    };
                }
                t - since >= st.hold_s
            } else {
                false
            }
        }
    };
    if !done {
        return Progress { reached, end: None };
    }
    // A descent's mark is its LAND item, reached at touchdown; held items at the hold's end.
    reached.extend(st.marks.iter().map(|m| m.seq));
    let last = stages.remove(0);
    let end = if last.kind == StageKind::Descend {
        StageEnd::TouchedDown
    } else if stages.is_empty() {
        let mut r = last.sample(1e9);
        if let Some(y) = last.yaw {
            r.yaw = wrap_pi(y);
        }
        StageEnd::Finished(r)
    } else {
        StageEnd::Next
    };
    Progress {
        reached,
        end: Some(end),
    }
}
