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

pub(super) use mission::check_mission;

use super::{LandedState, OffboardSetpoint, Tuning};
use crate::flight::prepare::{self, PlanningGrid};
use crate::mission::Mission;
use crate::trajectory::{FlatOutput, TimeAllocation, Trajectory};
use crate::world::World;
use nalgebra::Vector3;
use qp_sitl::params::VehicleParams;
use qp_wire::VehicleState;

/// Touchdown: within this height of the surface below…
pub(super) const TOUCHDOWN_HEIGHT: f64 = 0.03;
/// … and slower than this, m/s.
const TOUCHDOWN_SPEED: f64 = 0.15;
/// A landing reference ends this far below the surface, so the vehicle really sits down.
const LAND_UNDERSHOOT: f64 = 0.05;

/// The map the navigator plans in: the mission's world, its planning grid at the tuning's
/// resolution and inflation, and the floor where no block is.
#[derive(Debug, Clone)]
pub(super) struct MapContext {
    pub mission: Mission,
    pub grid: PlanningGrid,
    /// The floor where no block is (block tops under the vehicle are floors too).
    pub floor: f64,
}

impl MapContext {
    pub fn new(mission: &Mission, tuning: &Tuning, floor: f64) -> Self {
        // The same grid rule as `quadpilot fly`, unless the GCS fixed a resolution.
        let inflation = mission.robot_radius + tuning.plan_margin;
        MapContext {
            mission: mission.clone(),
            grid: PlanningGrid::for_mission(mission, tuning.fixed_plan_resolution(), inflation),
            floor,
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
    /// first tick; the offboard reference moves toward the latest setpoint at most at
    /// `max_speed`.
    pub fn reference(
        &mut self,
        t: f64,
        dt: f64,
        offboard: Option<&OffboardSetpoint>,
        max_speed: f64,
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
                Some(st.traj.sample(t - t0))
            }
        }
    }
}

/// A trajectory being flown, with the mission items it reaches.
#[derive(Debug, Clone)]
pub(super) struct Stage {
    pub kind: StageKind,
    pub traj: Trajectory,
    /// Sim time the stage started (set when it becomes active).
    pub t0: Option<f64>,
    /// (seq, time along traj, position) of mission items reached in this stage.
    pub marks: Vec<(u16, f64, Vector3<f64>)>,
    /// Hold at the end this long, s, from the vehicle's first arrival there.
    pub hold_s: f64,
    /// Sim time the vehicle first arrived at the end (after the reference ended).
    pub arrived: Option<f64>,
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

/// One leg of a flight stage: fly to `to` at cruise speed `speed`; `seq` is the mission item
/// reached there (None: a leg of the navigator's own).
#[derive(Debug, Clone, Copy)]
pub(super) struct Leg {
    pub seq: Option<u16>,
    pub to: Vector3<f64>,
    pub speed: f64,
}

/// Everything stage building reads, borrowed: the map, the tuning, the vehicle (its thrust
/// limit) and home. Stage building is a method of this, never of the commander.
#[derive(Debug, Clone, Copy)]
pub(super) struct NavContext<'a> {
    pub map: &'a MapContext,
    pub tuning: &'a Tuning,
    pub vehicle: &'a VehicleParams,
    pub home: Vector3<f64>,
}

impl NavContext<'_> {
    fn default_takeoff_z(&self) -> f64 {
        self.home.z + self.tuning.takeoff_height
    }

    /// One leg at the default cruise speed.
    pub fn leg(&self, to: Vector3<f64>) -> [Leg; 1] {
        [Leg {
            seq: None,
            to,
            speed: self.tuning.max_speed,
        }]
    }

    /// A planned flight from `from` through `legs`, each planned by A* and flown at its own
    /// cruise speed, all fused into one trajectory (no stop between legs, also where the speed
    /// changes) by the flight pipeline: [`prepare::plan_route`], [`prepare::fit_route`].
    pub fn fly(&self, from: Vector3<f64>, legs: &[Leg]) -> Result<Stage, String> {
        let world = self.map.world();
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
                speed: Some(leg.speed),
            });
            prev = leg.to;
        }
        let route = prepare::plan_route(world, &self.map.grid, from, &planned).map_err(|e| {
            let p = e.to;
            format!(
                "no path to [{:.2}, {:.2}, {:.2}]: {}",
                p.x, p.y, p.z, e.source
            )
        })?;
        let traj = if route.waypoints.len() < 2 {
            Trajectory::hold(from)
        } else {
            let allocation = TimeAllocation::Limits {
                max_speed: self.tuning.max_speed,
                max_accel: self.tuning.max_accel,
            };
            let opts = prepare::trajectory_options(
                allocation,
                self.vehicle,
                self.map.mission.robot_radius,
                self.tuning.plan_margin,
            );
            prepare::fit_route(world, &route, &opts)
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
            arrived: None,
        })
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

/// Times along `traj` at which it passes the end of each leg that reaches an item (`seq`), in
/// order, with the leg's end.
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
    /// The vehicle is at the stage's end but never came within the acceptance radius of item
    /// `seq` (closest now: `miss` m): it was not reached, and the mission cannot go on as if it
    /// were.
    Missed { seq: u16, miss: f64 },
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
    while let Some(&(seq, tm, p)) = st.marks.first() {
        let close = (state.position - p).norm() <= acceptance;
        if !descend && close && tau >= tm {
            reached.push(seq);
            st.marks.remove(0);
        } else {
            break;
        }
    }
    let end = st.traj.duration();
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
            let at_end = (state.position - st.traj.sample(1e9).pos).norm() <= acceptance.max(0.1);
            if tau >= end && at_end {
                let since = *st.arrived.get_or_insert(t);
                if !st.marks.is_empty() {
                    let (seq, _, p) = st.marks[0];
                    let miss = (state.position - p).norm();
                    return Progress {
                        reached,
                        end: Some(StageEnd::Missed { seq, miss }),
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
    // A descent's mark is its LAND item, reached at touchdown.
    reached.extend(st.marks.iter().map(|m| m.0));
    let last = stages.remove(0);
    let end = if last.kind == StageKind::Descend {
        StageEnd::TouchedDown
    } else if stages.is_empty() {
        StageEnd::Finished(last.traj.sample(1e9))
    } else {
        StageEnd::Next
    };
    Progress {
        reached,
        end: Some(end),
    }
}
