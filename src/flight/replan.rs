//! Replanning in flight: the reference of a mission whose map is unknown or out of date.
//!
//! Why it exists: with `fly --unknown-map` (or a mission's `"map_known": false`,
//! `"unknown_blocks"`, `"dynamic_blocks"`) the trajectory [`super::prepare`] fitted through the
//! map as the autopilot knew it before take-off may run into what it did not know. Every control
//! tick the [`Replanner`] takes the range readings that arrived ([`crate::mapping::LearnedMap`]
//! learns from them, from the believed pose), and when a learned obstacle comes within the
//! trajectory's required clearance of what is still to be flown, it repairs the plan with MPGAA*
//! ([`crate::mpgaa`]: an A* from the cell of the current reference, on a heuristic seeded with
//! the exact cost-to-goal of the map known at take-off and raised by every search since, that
//! stops on the first intact piece of an earlier path), prunes it against the learned
//! world, and fits a new trajectory that starts at the current reference's position, velocity and
//! acceleration (no stop, no jump) under the same time allocation and limits. When no
//! trajectory from the moving reference along the repaired path keeps the clearance, it brakes
//! to a hold and fits the same path again from rest (the vehicle still flies the path it found).
//! Each ending says what happened: when the goal is sealed off by what it has learned, it says
//! so and holds, and the flight ends as `no_path`; when a path exists but no trajectory along it
//! can be fitted even from rest (or the vehicle has no free cell to search from), it holds and
//! the flight ends as `failsafe` — never `no_path`, since a path may well exist.
//!
//! A route may pass through waypoints on its way to the goal (a `serve` mission's fly stage):
//! each leg end has its own search (the heuristic is a cost-to-goal), a repair searches the leg
//! flown now from the reference and a later leg only when what was learned blocks its last
//! path, and the new trajectory goes through every leg end still ahead, each leg pruned on its
//! own and flown at its own speed. A leg end is behind once the trajectory flown has passed it
//! ([`Replanner::due`] says when a mission item there may be marked).
//!
//! When the learned map forgets an obstacle (rays saw through it: a door that opened), the
//! cells it frees are a cost decrease: every leg's search hears of them at once through the one
//! way a map change reaches the searches ([`Knowledge::update`]: MPGAA* lowers its heuristic
//! behind them, every leg is searched again at the next repair), but they alone trigger a replan only when
//! a path through a freed cell could be shorter than what is left of the plan (straight lines
//! through the leg ends still ahead and the cell, a lower bound; [`SHORTCUT_FRACTION`],
//! [`SHORTCUT_MIN_M`], at most every [`SHORTCUT_EVERY_S`]); its trajectory is flown only if it
//! is that much shorter, otherwise the plan flies on (it was made on a map with more
//! obstacles, and stays clear of them).
//!
//! What it never does: read the simulator's world. Its inputs are the readings and the believed
//! state the position loop receives.

use super::prepare::{fit_waypoints, grid_resolution, Prepared};
use crate::mapping::LearnedMap;
use crate::mpgaa::Mpgaa;
use crate::planner::{prune, segment_box_distance, segment_is_clear};
use crate::trajectory::{BoundaryConditions, FlatOutput, Trajectory, TrajectoryOptions};
use crate::world::Aabb;
use crate::world::{point_segment_distance, World};
use nalgebra::Vector3;
use qp_wire::state::RangeReading;
use qp_wire::VehicleState;
use serde::Serialize;
use std::time::Instant;

/// What a late repair keeps beyond the robot radius when the full clearance cannot be had, m.
const LATE_CLEARANCE_SLACK: f64 = 0.01;

/// Learned boxes farther than this from a repaired path are left out of its prune and fit, m.
const LOCAL_RADIUS: f64 = 1.5;

/// Cells between the knots of a trajectory fitted along the grid path itself (the last
/// fallback of a repair).
const DENSE_KNOT_STRIDE: usize = 4;

/// Time step at which the rest of the trajectory is checked against newly learned boxes, s.
const CHECK_STEP: f64 = 0.01;

/// No range reading for this long while the plan still flies on: the sensor has stopped, s
/// (the sensor's rays arrive every tick or two at its 10 scans/s; half a second is five scans).
pub const SENSOR_SILENCE_S: f64 = 0.5;

/// Speed of the descent after a lost sensor's hold, m/s.
const LAND_SPEED: f64 = 0.3;

/// A forgotten obstacle (cells freed) is worth a replan only when a path through a freed cell
/// could be shorter than what is left of the plan by this fraction and [`SHORTCUT_MIN_M`]
/// (straight lines through the cell: a lower bound); and its trajectory is flown only when it
/// is shorter by as much.
const SHORTCUT_FRACTION: f64 = 0.05;
const SHORTCUT_MIN_M: f64 = 0.2;

/// At most one replan for freed cells this often (freed cells wait), s: a block is forgotten
/// over a few scans, box by box.
const SHORTCUT_EVERY_S: f64 = 0.5;

/// Braking for a refit from rest: the vehicle counts as stopped (believed speed) below this, m/s.
const BRAKED_SPEED: f64 = 0.05;

/// … or once it has braked this long (a believed speed that never settles under
/// [`BRAKED_SPEED`] must not keep the vehicle holding), s.
const BRAKE_TIMEOUT_S: f64 = 3.0;

/// One repair of the plan in flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Replan {
    /// Flight time, s.
    pub t: f64,
    /// Where the new trajectory starts (the reference then), m.
    pub at: [f64; 3],
    /// Wall time of the repair: search, prune and fit, ms.
    pub ms: f64,
    /// Cells the search expanded.
    pub expanded: usize,
    /// Whether the search started afresh (its heuristic seeded over the whole grid: a leg's
    /// first search, or a grid of another resolution) rather than from what the searches before
    /// it learned.
    pub full: bool,
}

/// What a discovering flight learned and did, for metrics and plots.
#[derive(Debug, Clone, Default)]
pub struct Discovery {
    pub replans: Vec<Replan>,
    /// The planning cells that hold what the range returns taught (one box per cell).
    pub learned_boxes: Vec<Aabb>,
    /// Cells rays found empty (centres).
    pub seen_free: Vec<Vector3<f64>>,
    /// Flight time at which the last trajectory ends.
    pub reference_end: f64,
    /// The goal turned out to be unreachable on what was learned.
    pub no_path: bool,
    /// The plan could not go on although the goal was not found unreachable (no trajectory
    /// along the path found, even from rest; no free cell to search from): why. The vehicle
    /// held; the flight ends as `failsafe`.
    pub stuck: Option<String>,
    /// Repairs whose trajectory could be fitted only from rest, after braking to a hold.
    pub refits_from_rest: usize,
    /// Replans made because learned obstacles were forgotten (cells freed) and a path through
    /// them might be shorter, and of those, the ones flown (shorter by enough; they are also
    /// in `replans`).
    pub shortcut_tries: usize,
    pub shortcuts: usize,
    /// Learned obstacle boxes forgotten (rays saw through them).
    pub forgotten: u64,
    /// Flight time at which the range readings stopped (the vehicle held, then landed).
    pub sensor_lost_at: Option<f64>,
    pub rays: u64,
    pub returns: u64,
}

/// The reference of a discovering flight. See the module doc.
#[derive(Debug, Clone)]
pub struct Replanner {
    /// The learned map and the search over it; `None` while a repair has them
    /// ([`RepairJob`]).
    know: Option<Box<Knowledge>>,
    /// Hand repairs out as jobs ([`Self::take_repair_job`]) instead of running them inline.
    offload: bool,
    /// A repair made, waiting to be taken.
    job: Option<RepairJob>,
    /// Readings (with the believed state) that arrived while a repair was out: learned when
    /// it comes back.
    buffered: Vec<(VehicleState, Vec<RangeReading>)>,
    goal: Vector3<f64>,
    /// The ends of the legs before the last that the reference has not passed yet, and when
    /// the trajectory flown now passes them (from its start; never while holding).
    vias: Vec<(Vector3<f64>, f64)>,
    /// The leg ends the reference has passed, in order, and how many of them it had passed
    /// when the last repair went out (those after are ahead again of what it brings back).
    passed: Vec<Vector3<f64>>,
    passed_at_repair: usize,
    /// The trajectory flown now, and the flight time it started at.
    traj: Trajectory,
    t0: f64,
    opts: TrajectoryOptions,
    inflation: f64,
    robot_radius: f64,
    discovery: Discovery,
    /// After `no_path` or a failsafe, or while braking for a refit from rest: hold here.
    hold: Option<FlatOutput>,
    /// Braking to the hold to fit the path found again from rest (no trajectory from the moving
    /// reference kept the clearance).
    braking: bool,
    /// Flight time the braking began.
    braking_since: f64,
    /// Flight time of the last tick that brought range readings.
    last_reading: f64,
    /// After the sensor stopped: the hold (where the reference was) and when it began.
    lost: Option<(FlatOutput, f64)>,
    /// How long to hold after the sensor stopped before descending, s.
    lost_hold_s: f64,
    /// The height the descent ends at: one planning inflation above what is below the hold
    /// point (the highest known or learned block top under it, else the floor), m — as low as
    /// the vehicle goes without being judged in collision (touching down is left to a GCS).
    land_z: f64,
    /// For the live view (`src/view/`, through `flight::scene`): bumped at every change of the
    /// learned map or the plan, and the A* path and pruned waypoints of the plan flown now.
    revision: u64,
    route: (Vec<Vector3<f64>>, Vec<Vector3<f64>>),
    /// Blocks of the map this reference was made on that a map handed in later
    /// ([`Replanner::adopt`]) may lack (a geofence's boxes): put into it too.
    extra: Vec<Aabb>,
    /// Boxes an adopted map brought that the plan was not yet checked against.
    unchecked: Vec<Aabb>,
    /// Padded ids of planning cells freed (learned obstacles forgotten) not yet weighed as a
    /// shortcut, and the flight time of the last replan for them.
    freed: Vec<usize>,
    shortcut_at: f64,
}

/// The learned map and the incremental searches over its grid: what a repair works on.
#[derive(Debug, Clone)]
struct Knowledge {
    map: LearnedMap,
    /// The legs still to be flown, in order (at least one; the last ends at the goal).
    legs: Vec<LegKnowledge>,
}

/// One leg of the route still to be flown: where it ends, its speed, the grid path last found
/// for it and its search (one MPGAA* per leg end: the heuristic is a cost-to-goal).
#[derive(Debug, Clone)]
struct LegKnowledge {
    to: Vector3<f64>,
    speed: Option<f64>,
    /// From the leg's start (the end of the leg before, or where a repair started) through
    /// grid cell centres to `to`.
    dense: Vec<Vector3<f64>>,
    /// Made when the leg is first searched in flight (the last leg's before take-off).
    search: Option<Mpgaa>,
    /// A cell was freed since `dense` was found: it may no longer be the cheapest.
    stale: bool,
}

impl Knowledge {
    /// Tell every leg's search of the cells that changed on the map's grid.
    fn update(&mut self, changed: &[usize]) {
        let grid = self.map.grid();
        let freed = changed.iter().any(|&x| grid.is_free_padded(x));
        for leg in &mut self.legs {
            leg.stale |= freed;
            if let Some(s) = &mut leg.search {
                s.update(grid, changed);
            }
        }
    }
}

/// One repair of the plan, owned, so it runs on any thread: from the reference `now` at flight
/// time `t`, search the learned map for a path to the goal, prune it and fit a trajectory that
/// starts in `now`'s state. Pure: the same job gives the same outcome on any thread.
#[derive(Debug, Clone)]
pub struct RepairJob {
    know: Box<Knowledge>,
    t: f64,
    now: FlatOutput,
    inflation: f64,
    robot_radius: f64,
    opts: TrajectoryOptions,
    /// A replan for freed cells: what is left of the plan flown, m (flown only if shorter).
    shortcut: Option<f64>,
}

/// What a [`RepairJob`] found; hand it back with [`Replanner::repair_finished`].
#[derive(Debug, Clone)]
pub struct RepairOutcome {
    know: Box<Knowledge>,
    t: f64,
    now: FlatOutput,
    ms: f64,
    expanded: usize,
    afresh: bool,
    shortcut: Option<f64>,
    result: Repaired,
}

#[derive(Debug, Clone)]
enum Repaired {
    /// A trajectory along the path found, its A* path and waypoints.
    Fitted {
        traj: Trajectory,
        dense: Vec<Vector3<f64>>,
        waypoints: Vec<Vector3<f64>>,
    },
    /// The search could not start (no free cell near the vehicle).
    NoStart(&'static str),
    /// No path to the goal on the learned map.
    NoPath(&'static str),
    /// A path, but no trajectory along it keeps the clearance.
    NoTrajectory(String),
}

/// What a [`Replanner`] over a route is made of ([`Replanner::for_route`]): the map it knows,
/// where the route starts, its legs, its trajectory (planned on that map) and fit options, the
/// A* path and pruned waypoints, and the floor a landing after a lost sensor stops above.
pub struct RouteParts {
    pub map: LearnedMap,
    pub extra: Vec<Aabb>,
    pub start: Vector3<f64>,
    /// At least one; the last ends at the goal, the others' ends are flown through.
    pub legs: Vec<RouteLeg>,
    pub trajectory: Trajectory,
    pub fit_options: TrajectoryOptions,
    /// The legs' grid paths and pruned waypoints joined (what the view draws).
    pub dense_path: Vec<Vector3<f64>>,
    pub waypoints: Vec<Vector3<f64>>,
    pub robot_radius: f64,
    pub floor: f64,
    pub sensor_lost_hold_s: f64,
}

/// One leg of a [`RouteParts`]: fly to `to` (at most at `speed`, `None`: the allocation's
/// limit) along the grid path `dense_path` (from the leg's start to `to`) it was planned on.
#[derive(Debug, Clone)]
pub struct RouteLeg {
    pub to: Vector3<f64>,
    pub speed: Option<f64>,
    pub dense_path: Vec<Vector3<f64>>,
}

impl Replanner {
    /// Start from the prepared mission: its trajectory (planned on what was known) through its
    /// waypoints to its goal, and the map and grid of that knowledge; if the range sensor stops in flight, hold
    /// `sensor_lost_hold_s` before descending.
    pub fn new(prep: &Prepared, sensor_lost_hold_s: f64) -> Self {
        let m = &prep.mission;
        let known = m.known_world();
        let resolution = grid_resolution(&known, &m.resolution, None);
        let map = LearnedMap::new(known, resolution, m.inflation());
        // Through the mission's waypoints to its goal, one leg each as planned (a reference
        // given rather than planned has no legs: one leg to the goal along its path).
        let ends: Vec<Vector3<f64>> = m.waypoints.iter().copied().chain([m.goal]).collect();
        let legs = if prep.legs.len() == ends.len() {
            ends.iter()
                .zip(&prep.legs)
                .map(|(&to, plan)| RouteLeg {
                    to,
                    speed: None,
                    dense_path: plan.dense_path.clone(),
                })
                .collect()
        } else {
            vec![RouteLeg {
                to: m.goal,
                speed: None,
                dense_path: prep.dense_path.clone(),
            }]
        };
        Self::for_route(RouteParts {
            map,
            extra: Vec::new(),
            start: m.start,
            legs,
            trajectory: prep.trajectory.clone(),
            fit_options: prep.fit_options,
            dense_path: prep.dense_path.clone(),
            waypoints: prep.waypoints.clone(),
            robot_radius: m.robot_radius,
            floor: m.world.bounds.min.z,
            sensor_lost_hold_s,
        })
    }

    /// A reference over any route on a map it is given (a commander's fly stage: the map it
    /// knows and has learned; its grid's inflation is the planner's), through the ends of its
    /// legs (a mission's waypoints, flown through, never stopped at) to the last. Runs the
    /// first searches of the first and the last leg (each seeds its heuristic over the whole
    /// grid; a leg between them is seeded when a repair first searches it): make it off the
    /// control loop.
    pub fn for_route(p: RouteParts) -> Self {
        assert!(!p.legs.is_empty(), "a route has at least one leg");
        let map = p.map;
        let inflation = map.grid().inflation();
        let grid = map.grid();
        let cell = |q: &Vector3<f64>| grid.index_of(q).map(|i| grid.plin(i)).unwrap_or(0);
        let n = p.legs.len();
        let mut from = p.start;
        let mut legs = Vec::with_capacity(n);
        for (i, leg) in p.legs.into_iter().enumerate() {
            // The first searches now, before take-off, so the repairs of these legs in flight
            // are incremental.
            let search = (i == 0 || i + 1 == n).then(|| {
                let mut s = Mpgaa::new(grid, cell(&from), cell(&leg.to));
                s.compute(grid);
                s
            });
            from = leg.to;
            legs.push(LegKnowledge {
                to: leg.to,
                speed: leg.speed,
                dense: leg.dense_path,
                search,
                stale: false,
            });
        }
        let goal = from;
        let vias = via_times(&p.trajectory, &legs);
        let mut opts = p.fit_options;
        opts.boundary = BoundaryConditions::rest();
        Replanner {
            know: Some(Box::new(Knowledge { map, legs })),
            offload: false,
            job: None,
            buffered: Vec::new(),
            goal,
            vias,
            passed: Vec::new(),
            passed_at_repair: 0,
            discovery: Discovery {
                reference_end: p.trajectory.duration(),
                ..Discovery::default()
            },
            traj: p.trajectory,
            t0: 0.0,
            opts,
            inflation,
            robot_radius: p.robot_radius,
            hold: None,
            braking: false,
            braking_since: 0.0,
            last_reading: 0.0,
            lost: None,
            lost_hold_s: p.sensor_lost_hold_s,
            land_z: p.floor + inflation,
            revision: 0,
            route: (p.dense_path, p.waypoints),
            extra: p.extra,
            unchecked: Vec::new(),
            freed: Vec::new(),
            shortcut_at: f64::NEG_INFINITY,
        }
    }

    /// Fly on `map` from now on: a newer copy of the map this reference was made on (what was
    /// learned since it was planned, off the loop), with this reference's [`RouteParts::extra`]
    /// put into it. The search hears of every cell that changed; the boxes `map` brought are
    /// checked against the plan at the next [`Self::observe`]. A map of another grid (the
    /// planning resolution changed) makes the search start afresh.
    pub fn adopt(&mut self, mut map: LearnedMap) {
        let Some(know) = self.know.as_mut() else {
            return; // a repair is out: it keeps the map it has
        };
        for b in &self.extra {
            map.insert_block(b);
        }
        let old: std::collections::HashSet<[u64; 6]> =
            know.map.world().blocks.iter().map(box_key).collect();
        self.unchecked.extend(
            map.world()
                .blocks
                .iter()
                .filter(|b| !old.contains(&box_key(b)))
                .copied(),
        );
        let (a, b) = (know.map.grid(), map.grid());
        if a.dims() == b.dims() && a.resolution() == b.resolution() {
            let mut changed = Vec::new();
            for (w, (&x, &y)) in a.free_bits().iter().zip(b.free_bits()).enumerate() {
                let mut d = x ^ y;
                while d != 0 {
                    changed.push(w * 64 + d.trailing_zeros() as usize);
                    d &= d - 1;
                }
            }
            know.map = map;
            // Cells free in the newer map only: obstacles it forgot, maybe a shortcut.
            let grid = know.map.grid();
            self.freed
                .extend(changed.iter().filter(|&&id| grid.is_free_padded(id)));
            know.update(&changed);
        } else {
            let cell = |q: &Vector3<f64>| b.index_of(q).map(|i| b.plin(i)).unwrap_or(0);
            for leg in &mut know.legs {
                if let Some(s) = &mut leg.search {
                    *s = Mpgaa::new(b, s.start(), cell(&leg.to));
                }
                leg.stale = true;
            }
            know.map = map;
        }
        if !self.unchecked.is_empty() {
            self.revision += 1;
        }
    }

    /// The reference at flight time `t`.
    pub fn sample(&self, t: f64) -> FlatOutput {
        if let Some((h, at)) = self.lost {
            // Hold, then descend straight down at LAND_SPEED to the landing height.
            let down = (t - at - self.lost_hold_s).max(0.0) * LAND_SPEED;
            let z = (h.pos.z - down).max(self.land_z.min(h.pos.z));
            let mut out = FlatOutput::hold(Vector3::new(h.pos.x, h.pos.y, z), h.yaw);
            if down > 0.0 && z > self.land_z {
                out.vel.z = -LAND_SPEED;
            }
            return out;
        }
        match &self.hold {
            Some(h) => *h,
            None => self.traj.sample(t - self.t0),
        }
    }

    /// Whether the learned map forgets obstacles rays see through (on by default;
    /// [`LearnedMap::set_forgetting`]).
    pub fn set_forgetting(&mut self, on: bool) {
        if let Some(k) = self.know.as_mut() {
            k.map.set_forgetting(on);
        }
    }

    /// Whether the range sensor stopped in flight (the flight ends as `failsafe`).
    pub fn sensor_lost(&self) -> bool {
        self.lost.is_some()
    }

    /// Whether a failsafe ended the plan: the sensor stopped, or the plan could not go on
    /// although a path may exist ([`Discovery::stuck`]). The flight ends as `failsafe`.
    pub fn failsafe(&self) -> bool {
        self.lost.is_some() || self.discovery.stuck.is_some()
    }

    /// Flight time at which the current reference ends.
    pub fn end(&self) -> f64 {
        self.discovery.reference_end
    }

    /// Whether the goal was found unreachable.
    pub fn no_path(&self) -> bool {
        self.discovery.no_path
    }

    /// Braking to a hold to fit the path found again from rest.
    pub fn braking(&self) -> bool {
        self.braking
    }

    /// Repairs fitted only from rest so far.
    pub fn refits_from_rest(&self) -> usize {
        self.discovery.refits_from_rest
    }

    /// Why the plan could not go on although a path may exist (a failsafe), if it could not.
    pub fn stuck_reason(&self) -> Option<&str> {
        self.discovery.stuck.as_deref()
    }

    /// Learn from this tick's readings (placed from the believed `state`) and repair the plan
    /// if what was learned is in the way of what is still to be flown.
    pub fn observe(&mut self, t: f64, state: &VehicleState, readings: &[RangeReading]) {
        if (self.hold.is_some() && !self.braking) || self.lost.is_some() {
            return;
        }
        self.pass_vias(t);
        let mut learned_any = false;
        if readings.is_empty() {
            if t - self.last_reading > SENSOR_SILENCE_S
                && (t < self.discovery.reference_end || self.braking)
            {
                // Held from where the reference is now (the braking hold, if braking).
                self.lose_sensor(t);
                self.braking = false;
                self.hold = None;
                return;
            }
        } else {
            self.last_reading = t;
            let Some(know) = self.know.as_mut() else {
                // A repair is out with the map: learn these when it comes back.
                self.buffered.push((*state, readings.to_vec()));
                return;
            };
            let learned = know.map.integrate(state, readings);
            if !learned.is_empty() {
                self.revision += 1;
                know.update(&learned.changed);
                know.update(&learned.freed);
                // Freed cells wait for a shortcut's replan (Self::try_shortcut).
                self.freed.extend(learned.freed);
            }
            if !learned.boxes.is_empty() {
                learned_any = !self.braking && self.blocked_ahead(t, &learned.boxes);
            }
        }
        if self.know.is_none() {
            return; // a repair is out
        }
        if !self.unchecked.is_empty() {
            let boxes = std::mem::take(&mut self.unchecked);
            learned_any |= !self.braking && self.blocked_ahead(t, &boxes);
        }
        if self.braking {
            // Fit again once the vehicle (as it believes) has stopped at the hold.
            if state.velocity.norm() <= BRAKED_SPEED || t - self.braking_since > BRAKE_TIMEOUT_S {
                self.replan(t);
            }
        } else if learned_any {
            self.replan(t);
        } else if !self.freed.is_empty() && t - self.shortcut_at >= SHORTCUT_EVERY_S {
            self.try_shortcut(t);
        }
    }

    /// Cells were freed (learned obstacles forgotten): replan if a path through one of them
    /// could be shorter than what is left of the plan — the straight lines from the reference
    /// through the leg ends still ahead, with the cell put into one of the legs, less the
    /// cell's diagonal: a lower bound of any route through the cell — and fly the new
    /// trajectory only if it is shorter (see [`Replanner::repair_finished`]). Cells that cannot
    /// shorten the plan now never will as the vehicle flies on along it (the bound falls no
    /// faster than what is left).
    fn try_shortcut(&mut self, t: f64) {
        let freed = std::mem::take(&mut self.freed);
        let here = self.sample(t).pos;
        let left = arc_length(&self.traj, t - self.t0);
        let Some(know) = self.know.as_ref() else {
            return;
        };
        let grid = know.map.grid();
        let diag = grid.resolution().norm();
        let mut ends = vec![here];
        ends.extend(know.legs.iter().map(|l| l.to));
        let straight: f64 = ends.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        let bound = freed
            .iter()
            .filter(|&&id| grid.is_free_padded(id))
            .map(|&id| {
                let c = grid.center(grid.unplin(id));
                ends.windows(2)
                    .map(|w| (c - w[0]).norm() + (w[1] - c).norm() - (w[1] - w[0]).norm())
                    .fold(f64::INFINITY, f64::min)
                    + straight
                    - diag
            })
            .fold(f64::INFINITY, f64::min);
        if bound < left * (1.0 - SHORTCUT_FRACTION) - SHORTCUT_MIN_M {
            self.shortcut_at = t;
            self.discovery.shortcut_tries += 1;
            self.replan_for(t, Some(left));
        }
    }

    /// Whether the reference has come, at flight time `t`, to the leg end or goal at `pos` (a
    /// mission item marked there): a leg end when the trajectory flown now passes it, the
    /// goal when that trajectory ends; a point that is neither has been passed.
    pub fn due(&self, pos: &Vector3<f64>, t: f64) -> bool {
        let at = |p: &Vector3<f64>| (p - pos).norm() < 1e-6;
        if let Some(&(_, tv)) = self.vias.iter().find(|(p, _)| at(p)) {
            return self.hold.is_none() && t - self.t0 >= tv;
        }
        // A leg end already passed before the goal (a route back to a point it flew through).
        if self.passed.iter().any(at) || !at(&self.goal) {
            return true;
        }
        t >= self.end()
    }

    /// The leg ends the reference has passed by flight time `t` are behind it: their legs are
    /// no longer searched (a repair out keeps its legs; the trajectory it brings back says
    /// again when it passes them).
    fn pass_vias(&mut self, t: f64) {
        if self.hold.is_some() {
            return;
        }
        while self.vias.first().is_some_and(|&(_, tv)| t - self.t0 >= tv) {
            let (p, _) = self.vias.remove(0);
            self.passed.push(p);
            if let Some(k) = self.know.as_mut().filter(|k| k.legs.len() > 1) {
                k.legs.remove(0);
            }
        }
    }

    /// What the flight learned and did.
    pub fn into_discovery(mut self) -> Discovery {
        if let Some(k) = &self.know {
            self.discovery.learned_boxes = k.map.learned_cells();
            self.discovery.seen_free = k.map.seen_free_cells();
            self.discovery.rays = k.map.rays;
            self.discovery.returns = k.map.returns;
            self.discovery.forgotten = k.map.forgotten;
            tracing::info!(
                "learned map: {} boxes kept, {} forgotten; {} replans for forgotten obstacles, {} flown",
                k.map.learned_boxes().len(),
                k.map.forgotten,
                self.discovery.shortcut_tries,
                self.discovery.shortcuts
            );
        }
        self.discovery
    }

    // ---- read by the live view (src/view/, through flight::scene) ----------------------------

    /// Changes with every change of the learned map and with every replan or hold (a repair, a
    /// refit from rest, braking, no path, a failsafe, a lost sensor). The plan
    /// ([`Self::current_plan`]) is the last trajectory fitted: after a hold it is no longer
    /// flown.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// The obstacle boxes learned so far.
    pub fn learned_boxes(&self) -> &[Aabb] {
        self.know.as_ref().map_or(&[], |k| k.map.learned_boxes())
    }

    /// The repairs so far.
    pub fn replans(&self) -> &[Replan] {
        &self.discovery.replans
    }

    /// Where the reference holds instead of flying [`Self::current_plan`] (braking, no path, a
    /// failsafe; after a lost sensor, the hold it descends from), if it does.
    pub fn held(&self) -> Option<Vector3<f64>> {
        self.lost.map(|(h, _)| h.pos).or(self.hold.map(|h| h.pos))
    }

    /// The plan flown now: its A* path, pruned waypoints, trajectory and the flight time the
    /// trajectory starts at.
    pub fn current_plan(&self) -> (&[Vector3<f64>], &[Vector3<f64>], &Trajectory, f64) {
        (&self.route.0, &self.route.1, &self.traj, self.t0)
    }

    // ---- private ---------------------------------------------------------------------------

    /// Whether a box of `boxes` comes within the required clearance of the reference still to
    /// be flown (from `t` on).
    fn blocked_ahead(&self, t: f64, boxes: &[Aabb]) -> bool {
        // The planner's whole inflation (not only the fit's clearance): replan while there is
        // still room to turn.
        let need = self.inflation;
        let (from, to) = (t - self.t0, self.traj.duration());
        let n = ((to - from) / CHECK_STEP).ceil().max(0.0) as usize;
        (0..=n).any(|k| {
            let p = self.traj.sample((from + k as f64 * CHECK_STEP).min(to)).pos;
            boxes.iter().any(|b| b.distance(&p) < need)
        })
    }

    /// Repair the plan from the current reference and fly the new trajectory from then on:
    /// inline (`fly`), or — with [`Self::set_offload`] — as a [`RepairJob`] the caller takes
    /// ([`Self::take_repair_job`]), runs where it likes and hands back
    /// ([`Self::repair_finished`]); the trajectory flown so far flies on meanwhile.
    fn replan(&mut self, t: f64) {
        self.replan_for(t, None);
    }

    /// [`Self::replan`]; with `shortcut`, a replan for freed cells whose trajectory is flown
    /// only if it is shorter than `shortcut` (what is left of the plan), m.
    fn replan_for(&mut self, t: f64, shortcut: Option<f64>) {
        let Some(know) = self.know.take() else {
            return; // one repair at a time
        };
        self.passed_at_repair = self.passed.len();
        let job = RepairJob {
            know,
            t,
            now: self.sample(t),
            inflation: self.inflation,
            robot_radius: self.robot_radius,
            opts: self.opts,
            shortcut,
        };
        if self.offload {
            self.job = Some(job);
        } else {
            self.repair_finished(job.run());
        }
    }

    /// Hand repairs out as jobs ([`Self::take_repair_job`]) rather than run them inline.
    pub fn set_offload(&mut self, on: bool) {
        self.offload = on;
    }

    /// The repair to run now, if one is waiting (with [`Self::set_offload`]).
    pub fn take_repair_job(&mut self) -> Option<RepairJob> {
        self.job.take()
    }

    /// Whether a repair is out (made and not yet finished).
    pub fn repairing(&self) -> bool {
        self.know.is_none()
    }

    /// A repair came back: take back the map and the search, learn the readings that came
    /// meanwhile, and fly what it found (from the flight time it was made at: the reference
    /// it started from was that time's), or hold as it says.
    pub fn repair_finished(&mut self, out: RepairOutcome) {
        let mut know = out.know;
        let mut learned = Vec::new();
        for (state, readings) in std::mem::take(&mut self.buffered) {
            let l = know.map.integrate(&state, &readings);
            know.update(&l.changed);
            know.update(&l.freed);
            learned.extend(l.boxes);
            self.freed.extend(l.freed);
        }
        // Until a trajectory is fitted below, the reference holds: it passes no leg end. The
        // repair was made from a reference that had not passed any of the job's legs' ends.
        self.passed.truncate(self.passed_at_repair);
        self.vias = know
            .legs
            .iter()
            .take(know.legs.len() - 1)
            .map(|l| (l.to, f64::INFINITY))
            .collect();
        self.know = Some(know);
        // Checked against what it now flies at the next tick.
        self.unchecked.extend(learned);
        // Whatever comes of it (a repair, a refit from rest, a braking or final hold) changes
        // what the view shows.
        self.revision += 1;
        if self.lost.is_some() {
            return; // the sensor stopped meanwhile: the vehicle holds, then descends
        }
        let (t, now) = (out.t, out.now);
        if let Some(left) = out.shortcut {
            // A replan for freed cells: flown only if shorter by enough; else (or when it found
            // nothing: what is flown was planned on a map with more obstacles) fly on.
            let shorter = match &out.result {
                Repaired::Fitted { traj, .. } => {
                    let len = arc_length(traj, 0.0);
                    (len < left * (1.0 - SHORTCUT_FRACTION) - SHORTCUT_MIN_M).then_some(len)
                }
                _ => None,
            };
            let Some(len) = shorter else {
                tracing::debug!("t = {t:.2} s: forgotten obstacles give no shorter way");
                // What the reference flies was timed from before the repair went out.
                if let Some(k) = &self.know {
                    self.vias = via_times(&self.traj, &k.legs);
                }
                return;
            };
            self.discovery.shortcuts += 1;
            tracing::info!(
                "t = {t:.2} s: an obstacle was forgotten: a shorter way ({len:.2} m, was {left:.2} m)"
            );
        }
        let (dense, waypoints, traj) = match out.result {
            Repaired::NoStart(why) => return self.stuck(t, now, why),
            Repaired::NoPath(why) => return self.give_up(t, now, why),
            Repaired::NoTrajectory(why) => return self.no_trajectory(t, now, &why),
            Repaired::Fitted {
                traj,
                dense,
                waypoints,
            } => (dense, waypoints, traj),
        };
        if self.braking {
            self.braking = false;
            self.hold = None;
            self.discovery.refits_from_rest += 1;
            tracing::info!("t = {t:.2} s: the path found is fitted from rest: flying on");
        }
        self.traj = traj;
        self.t0 = t;
        if let Some(k) = &self.know {
            self.vias = via_times(&self.traj, &k.legs);
        }
        self.route = (dense, waypoints);
        self.discovery.reference_end = t + self.traj.duration();
        self.discovery.replans.push(Replan {
            t,
            at: now.pos.into(),
            ms: out.ms,
            expanded: out.expanded,
            full: out.afresh,
        });
        tracing::info!(
            "t = {t:.2} s: replanned around what the sensor saw ({} cells expanded, {:.1} ms)",
            out.expanded,
            out.ms
        );
    }

    /// The range readings stopped while the plan still flies into what was not seen: hold where
    /// the reference is (never on blind), then descend after the hold; the flight ends as
    /// `failsafe`.
    fn lose_sensor(&mut self, t: f64) {
        self.revision += 1;
        let now = self.sample(t);
        tracing::warn!(
            "t = {t:.2} s: no range reading for {:.1} s: the sensor has stopped; holding, descending in {:.1} s",
            t - self.last_reading,
            self.lost_hold_s
        );
        let h = FlatOutput::hold(now.pos, now.yaw);
        // Descend onto what is below (known and learned), not through it: the highest top
        // within the inflation of the column under the hold point, else the floor; stop one
        // inflation above it (closer would be judged a collision).
        let r = self.inflation;
        let floor = self.land_z - r;
        let blocks = self
            .know
            .as_ref()
            .map_or(&[][..], |k| &k.map.world().blocks);
        let ground = blocks
            .iter()
            .filter(|b| {
                let dx = (b.min.x - h.pos.x).max(h.pos.x - b.max.x).max(0.0);
                let dy = (b.min.y - h.pos.y).max(h.pos.y - b.max.y).max(0.0);
                b.max.z <= h.pos.z && dx.hypot(dy) < r
            })
            .map(|b| b.max.z)
            .fold(floor, f64::max);
        self.land_z = ground + r;
        self.lost = Some((h, t));
        self.discovery.sensor_lost_at = Some(t);
        self.discovery.reference_end =
            t + self.lost_hold_s + (h.pos.z - self.land_z).max(0.0) / LAND_SPEED;
    }

    /// No way to the goal on what was learned: hold where the reference is (the position loop
    /// brakes the vehicle onto it) and end the flight as `no_path`.
    fn give_up(&mut self, t: f64, now: FlatOutput, why: &str) {
        tracing::warn!("t = {t:.2} s: no way to the goal ({why}); holding");
        self.braking = false;
        self.hold = Some(FlatOutput::hold(now.pos, now.yaw));
        self.discovery.no_path = true;
        self.discovery.reference_end = t;
    }

    /// A path to the goal was found but no trajectory along it keeps the clearance. Moving:
    /// brake to a hold where the reference is and fit the path again from rest once stopped
    /// (a trajectory that need not first bend the current velocity away). Already from rest:
    /// a failsafe ([`Replanner::stuck`]).
    fn no_trajectory(&mut self, t: f64, now: FlatOutput, why: &str) {
        let moving = now.vel.norm() > 1e-9 || now.acc.norm() > 1e-9;
        if moving && !self.braking {
            tracing::info!(
                "t = {t:.2} s: a path was found but no trajectory along it from {:.2} m/s ({why}); braking to fit it from rest",
                now.vel.norm()
            );
            self.braking = true;
            self.braking_since = t;
            self.hold = Some(FlatOutput::hold(now.pos, now.yaw));
            self.discovery.reference_end = t;
        } else {
            self.stuck(
                t,
                now,
                &format!("a path was found but no trajectory along it keeps the clearance, even from rest ({why})"),
            );
        }
    }

    /// The plan cannot go on, though the goal was not found unreachable: hold where the
    /// reference is and end the flight as `failsafe`, saying why.
    fn stuck(&mut self, t: f64, now: FlatOutput, why: &str) {
        tracing::warn!("t = {t:.2} s: failsafe: {why}; holding");
        self.braking = false;
        self.hold = Some(FlatOutput::hold(now.pos, now.yaw));
        self.discovery.stuck = Some(why.to_string());
        self.discovery.reference_end = t;
    }
}

impl RepairJob {
    /// Search, prune and fit. Pure but for the wall clock it reports.
    pub fn run(self) -> RepairOutcome {
        let wall = Instant::now();
        let RepairJob {
            mut know,
            t,
            now,
            inflation,
            robot_radius,
            opts: base,
            shortcut,
        } = self;
        let (result, expanded, afresh) = {
            let Knowledge { map, legs } = &mut *know;
            repair(map, legs, &now, t, inflation, robot_radius, &base)
        };
        RepairOutcome {
            know,
            t,
            now,
            ms: wall.elapsed().as_secs_f64() * 1e3,
            expanded,
            afresh,
            shortcut,
            result,
        }
    }
}

/// The body of a [`RepairJob`]: what it found, the cells expanded, and whether a search
/// started afresh.
///
/// The first leg is searched from the cell of the reference `now` (MPGAA*: exact, and
/// incremental); a later leg only if a cell of its last grid path is no longer free or a
/// cell was freed since (its path is then still the cheapest: costs only rose, and its own
/// did not). Each leg is pruned on its own, so the trajectory still passes every leg's end.
#[allow(clippy::too_many_arguments)]
fn repair(
    map: &LearnedMap,
    legs: &mut [LegKnowledge],
    now: &FlatOutput,
    t: f64,
    inflation: f64,
    robot_radius: f64,
    base: &TrajectoryOptions,
) -> (Repaired, usize, bool) {
    let grid = map.grid();
    let Some(start) = nearest_free_cell(grid, &now.pos) else {
        // Not a verdict on the goal: the search cannot even start.
        return (
            Repaired::NoStart("no free planning cell near the vehicle to search from"),
            0,
            false,
        );
    };
    let cell = |q: &Vector3<f64>| grid.index_of(q).map(|i| grid.plin(i));
    let (mut expanded, mut seeded) = (0, false);
    let last = legs.len() - 1;
    let (mut from, mut from_cell) = (now.pos, Some(start));
    let mut sealed = None;
    for (i, leg) in legs.iter_mut().enumerate() {
        let intact = || path_cells_free(grid, &leg.dense);
        if i == 0 || leg.stale || !intact() {
            let why = if i == last {
                "the learned map seals the goal off"
            } else {
                "the learned map seals a waypoint off"
            };
            let (Some(s), Some(g)) = (from_cell, cell(&leg.to)) else {
                sealed = Some(why);
                break;
            };
            let search = leg.search.get_or_insert_with(|| {
                seeded = true;
                Mpgaa::new(grid, s, g)
            });
            let before = search.expanded();
            search.move_start(s);
            let cost = search.compute(grid);
            expanded += search.expanded() - before;
            let Some(cells) = cost.and_then(|_| search.path(grid)) else {
                sealed = Some(why);
                break;
            };
            let mut dense = Vec::with_capacity(cells.len() + 2);
            dense.push(from);
            dense.extend(cells.iter().map(|&id| grid.center(grid.unplin(id))));
            dense.push(leg.to);
            dense.dedup_by(|a, b| (*a - *b).norm() < 1e-9);
            leg.dense = dense;
            leg.stale = false;
        }
        from = leg.to;
        from_cell = cell(&from);
    }
    // Afresh: a leg's search seeded over the whole grid (its first in flight).
    let afresh = seeded;
    if let Some(why) = sealed {
        return (Repaired::NoPath(why), expanded, afresh);
    }
    let no_trajectory = |e: String| (Repaired::NoTrajectory(e), expanded, afresh);
    let mut dense = vec![now.pos];
    for leg in legs.iter() {
        dense.extend(leg.dense.iter().skip(1).copied());
    }
    // Prune and fit against the learned world near the path: the boxes within
    // LOCAL_RADIUS of the dense path (a learned map holds thousands of boxes, and the
    // exact checks are linear in them). Exact where it matters: the pruned segments are
    // checked against the whole world, and the fitted trajectory is kept only if it stays
    // close enough to its polyline that no box left out can be within its clearance.
    let full = map.world();
    let world = &local_world(full, &dense, LOCAL_RADIUS);
    // The first leg was searched from `now`: its path starts there.
    let per_leg = |w: &World| -> Vec<Vec<Vector3<f64>>> {
        legs.iter().map(|l| prune(w, &l.dense, inflation)).collect()
    };
    let mut pieces = per_leg(world);
    if !pieces
        .iter()
        .flat_map(|p| p.windows(2))
        .all(|w| segment_is_clear(full, &w[0], &w[1], inflation))
    {
        pieces = per_leg(full);
    }
    let speeds: Vec<Option<f64>> = legs.iter().map(|l| l.speed).collect();
    let (mut waypoints, mut zones) = join_legs(&pieces, &speeds);
    let mut opts = *base;
    opts.boundary = BoundaryConditions {
        start_vel: now.vel,
        start_acc: now.acc,
        ..BoundaryConditions::rest()
    };
    tracing::debug!(
        "replan at t = {t:.2}: {} waypoints {:?}, {} of {} blocks near, v0 = {:?}, a0 = {:?}",
        waypoints.len(),
        waypoints,
        world.blocks.len(),
        full.blocks.len(),
        now.vel,
        now.acc
    );
    let fitted = fit_waypoints(world, &waypoints, &zones, &opts)
        .or_else(|_| {
            // Met late, the vehicle may already be nearer than the fit's clearance: ask for
            // the robot radius alone — and if the learned map already puts it inside that, for
            // what it has now, less a little: the way out starts there.
            let here = world.clearance(&now.pos) - LATE_CLEARANCE_SLACK;
            opts.min_clearance = (robot_radius + LATE_CLEARANCE_SLACK).min(here).max(0.0);
            fit_waypoints(world, &waypoints, &zones, &opts)
        })
        .or_else(|_| {
            // The repair did not converge among many learned boxes: fly the grid path
            // itself (every cell free with the whole inflation), one knot every few cells
            // (and every leg's end).
            let thinned: Vec<Vec<Vector3<f64>>> = legs
                .iter()
                .map(|l| thin(&l.dense, DENSE_KNOT_STRIDE))
                .collect();
            (waypoints, zones) = join_legs(&thinned, &speeds);
            fit_waypoints(world, &waypoints, &zones, &opts)
        });
    let fitted = match fitted {
        Ok(f) => f,
        Err(e) => return no_trajectory(e.to_string()),
    };
    tracing::debug!(
        "fit: durations {:?}, report {:?}",
        fitted.trajectory.durations(),
        fitted.report
    );
    let room = LOCAL_RADIUS - base.min_clearance;
    let fitted = if deviation(&fitted.trajectory, &waypoints) < room {
        fitted
    } else {
        match fit_waypoints(full, &waypoints, &zones, &opts) {
            Ok(f) => f,
            Err(e) => return no_trajectory(e.to_string()),
        }
    };
    (
        Repaired::Fitted {
            traj: fitted.trajectory,
            dense,
            waypoints,
        },
        expanded,
        afresh,
    )
}

/// Whether every cell of the grid path `path` is free: the cells of each of its straight runs
/// (a jump point search's path lists only where it turns), stepped cell by cell.
fn path_cells_free(grid: &crate::occupancy::OccupancyGrid, path: &[Vector3<f64>]) -> bool {
    let free = |p: &Vector3<f64>| grid.index_of(p).is_some_and(|c| grid.is_free(c));
    if path.len() == 1 {
        return free(&path[0]);
    }
    path.windows(2).all(|w| {
        let (Some(a), Some(b)) = (grid.index_of(&w[0]), grid.index_of(&w[1])) else {
            return false;
        };
        let n = (0..3)
            .map(|k| a[k].abs_diff(b[k]))
            .max()
            .unwrap_or(0)
            .max(1);
        (0..=n).all(|k| free(&(w[0] + (w[1] - w[0]) * (k as f64 / n as f64))))
    })
}

/// The legs' pruned waypoints joined (each junction once) and each interval's leg speed.
fn join_legs(
    pieces: &[Vec<Vector3<f64>>],
    speeds: &[Option<f64>],
) -> (Vec<Vector3<f64>>, Vec<Option<f64>>) {
    let mut waypoints = vec![pieces[0][0]];
    let mut zones = Vec::new();
    for (p, &v) in pieces.iter().zip(speeds) {
        waypoints.extend(p.iter().skip(1).copied());
        zones.resize(waypoints.len() - 1, v);
    }
    (waypoints, zones)
}

/// When `traj` passes the ends of `legs` but the last (flown through, not stopped at).
fn via_times(traj: &Trajectory, legs: &[LegKnowledge]) -> Vec<(Vector3<f64>, f64)> {
    let ends: Vec<Vector3<f64>> = legs[..legs.len() - 1].iter().map(|l| l.to).collect();
    ends.iter().copied().zip(traj.pass_times(&ends)).collect()
}

/// A box's exact bits, to find it again.
fn box_key(b: &Aabb) -> [u64; 6] {
    [
        b.min.x.to_bits(),
        b.min.y.to_bits(),
        b.min.z.to_bits(),
        b.max.x.to_bits(),
        b.max.y.to_bits(),
        b.max.z.to_bits(),
    ]
}

/// The free cell of `grid` nearest to `p` within 4 cells per axis (its own if free).
fn nearest_free_cell(grid: &crate::occupancy::OccupancyGrid, p: &Vector3<f64>) -> Option<usize> {
    let idx = grid.index_of(p)?;
    if grid.is_free(idx) {
        return Some(grid.plin(idx));
    }
    const K: usize = 4;
    let d = grid.dims();
    let mut best: Option<(f64, [usize; 3])> = None;
    for k in idx[2].saturating_sub(K)..(idx[2] + K + 1).min(d[2]) {
        for j in idx[1].saturating_sub(K)..(idx[1] + K + 1).min(d[1]) {
            for i in idx[0].saturating_sub(K)..(idx[0] + K + 1).min(d[0]) {
                if grid.is_free([i, j, k]) {
                    let dist = (grid.center([i, j, k]) - p).norm();
                    if best.is_none_or(|(b, _)| dist < b) {
                        best = Some((dist, [i, j, k]));
                    }
                }
            }
        }
    }
    best.map(|(_, c)| grid.plin(c))
}

/// Every `stride`-th point of `path`, and its last.
fn thin(path: &[Vector3<f64>], stride: usize) -> Vec<Vector3<f64>> {
    let mut v: Vec<Vector3<f64>> = path.iter().step_by(stride.max(1)).copied().collect();
    if let Some(last) = path.last() {
        if v.last() != Some(last) {
            v.push(*last);
        }
    }
    v
}

/// `full` with only the blocks within `radius` of the polyline `path`.
fn local_world(full: &World, path: &[Vector3<f64>], radius: f64) -> World {
    World {
        bounds: full.bounds,
        blocks: full
            .blocks
            .iter()
            .filter(|b| {
                path.windows(2)
                    .any(|w| segment_box_distance(&w[0], &w[1], b) < radius)
            })
            .copied()
            .collect(),
    }
}

/// The length of `traj` from its time `from` to its end, sampled every [`CHECK_STEP`], m.
fn arc_length(traj: &Trajectory, from: f64) -> f64 {
    let to = traj.duration();
    let n = ((to - from) / CHECK_STEP).ceil().clamp(0.0, 1e7) as usize;
    let mut last = traj.sample(from.min(to)).pos;
    let mut len = 0.0;
    for k in 1..=n {
        let p = traj.sample((from + k as f64 * CHECK_STEP).min(to)).pos;
        len += (p - last).norm();
        last = p;
    }
    len
}

/// The largest distance of `traj`, sampled every 10 ms, from the polyline `path`.
fn deviation(traj: &Trajectory, path: &[Vector3<f64>]) -> f64 {
    let n = (traj.duration() / 0.01).ceil().min(1e6) as usize;
    (0..=n)
        .map(|k| {
            let p = traj
                .sample(traj.duration() * k as f64 / n.max(1) as f64)
                .pos;
            path.windows(2)
                .map(|w| point_segment_distance(&p, &w[0], &w[1]))
                .fold(f64::INFINITY, f64::min)
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A corridor 3 m wide (y ∈ [0, 3]) with a wall from the floor to the ceiling across most
    /// of it (y < 1.7 for x ∈ [4, 6]): the gap keeps at most 0.65 m from everything, while the
    /// vehicle starts 1 m from every face. A fit that asks for 0.9 m can never be met there.
    fn narrow_gap() -> (World, Vector3<f64>, Vector3<f64>) {
        let world = World {
            bounds: Aabb::from_extents([0.0, 10.0, 0.0, 3.0, 0.0, 3.0]),
            blocks: vec![Aabb::from_extents([4.0, 6.0, 0.0, 1.7, 0.0, 3.0])],
        };
        (
            world,
            Vector3::new(1.0, 2.0, 1.5),
            Vector3::new(9.0, 2.0, 1.5),
        )
    }

    /// A route through a waypoint: a block learned across the leg after it (not the leg
    /// flown now) is repaired around, the new trajectory still passes the waypoint (at a
    /// knot), the waypoint's item is due when the reference passes it and the goal's when it
    /// ends, and once the waypoint is behind, its leg is no longer searched.
    #[test]
    fn a_repair_keeps_the_waypoints_ahead_and_goes_around_a_block_on_a_later_leg() {
        let world = World {
            bounds: Aabb::from_extents([0.0, 10.0, 0.0, 3.0, 0.0, 3.0]),
            blocks: Vec::new(),
        };
        let (start, via, goal) = (
            Vector3::new(1.0, 1.5, 1.5),
            Vector3::new(5.0, 1.5, 1.5),
            Vector3::new(9.0, 1.5, 1.5),
        );
        let map = LearnedMap::new(world, Vector3::repeat(0.1), 0.2);
        let trajectory = Trajectory::min_jerk(&[start, via, goal], &[4.0, 4.0]).unwrap();
        let fit_options = TrajectoryOptions {
            min_clearance: 0.15,
            ..TrajectoryOptions::default()
        };
        let leg = |to, dense_path| RouteLeg {
            to,
            speed: None,
            dense_path,
        };
        let mut r = Replanner::for_route(RouteParts {
            map,
            extra: Vec::new(),
            start,
            legs: vec![leg(via, vec![start, via]), leg(goal, vec![via, goal])],
            trajectory,
            fit_options,
            dense_path: vec![start, via, goal],
            waypoints: vec![start, via, goal],
            robot_radius: 0.1,
            floor: 0.0,
            sensor_lost_hold_s: 2.0,
        });
        assert!(!r.due(&via, 3.9) && r.due(&via, 4.0));
        // Learned across the second leg, leaving a gap at y > 2.2.
        let wall = Aabb::from_extents([6.5, 7.0, 0.0, 2.2, 0.0, 3.0]);
        let know = r.know.as_mut().unwrap();
        let changed = know.map.insert_block(&wall);
        know.update(&changed);
        r.last_reading = 1.0;
        r.replan(1.0);
        assert!(!r.failsafe() && !r.no_path() && !r.braking());
        assert_eq!(r.replans().len(), 1);
        let (_, _, traj, t0) = r.current_plan();
        let traj = traj.clone();
        assert_eq!(t0, 1.0);
        let tv = traj.pass_times(&[via])[0];
        assert!(
            traj.knot_times().contains(&tv) && (traj.sample(tv).pos - via).norm() < 1e-9,
            "the repaired trajectory does not pass the waypoint"
        );
        let n = (traj.duration() / 0.01) as usize;
        let closest = (0..=n)
            .map(|k| wall.distance(&traj.sample(k as f64 * 0.01).pos))
            .fold(f64::INFINITY, f64::min);
        assert!(closest >= 0.1, "{closest:.3} m from the wall");
        assert!((traj.sample(1e9).pos - goal).norm() < 1e-9);
        // Due as the new reference passes it; the goal's item when it ends.
        assert!(!r.due(&via, 1.0 + tv - 0.01) && r.due(&via, 1.0 + tv));
        assert!(!r.due(&goal, r.end() - 0.01) && r.due(&goal, r.end()));
        // Past the waypoint: only the last leg is left to search.
        r.observe(1.0 + tv + 0.01, &VehicleState::at_rest(via), &[]);
        assert_eq!(r.know.as_ref().unwrap().legs.len(), 1);
        assert!(r.due(&via, 1.0 + tv + 0.01), "a passed waypoint stays due");
    }

    /// A path found whose fit fails in motion brakes the vehicle to fit again from rest; when
    /// the fit fails from rest too, the flight ends as a failsafe that says so — never as
    /// `no_path` (a path exists: the search found it).
    #[test]
    fn a_fit_that_fails_even_from_rest_ends_in_a_failsafe_not_no_path() {
        let (world, start, goal) = narrow_gap();
        let map = LearnedMap::new(world, Vector3::repeat(0.1), 0.2);
        let trajectory = Trajectory::min_jerk(&[start, goal], &[8.0]).unwrap();
        let fit_options = TrajectoryOptions {
            min_clearance: 0.9,
            ..TrajectoryOptions::default()
        };
        let mut r = Replanner::for_route(RouteParts {
            map,
            extra: Vec::new(),
            start,
            legs: vec![RouteLeg {
                to: goal,
                speed: None,
                dense_path: vec![start, goal],
            }],
            trajectory,
            fit_options,
            dense_path: vec![start, goal],
            waypoints: vec![start, goal],
            robot_radius: 0.9,
            floor: 0.0,
            sensor_lost_hold_s: 2.0,
        });
        // A repair in motion (1 s into the flight): the path is found (it keeps the planning
        // inflation through the gap), its fit is not.
        r.replan(1.0);
        assert!(r.braking(), "it brakes to fit from rest");
        assert!(!r.failsafe() && !r.no_path());
        let hold = r.sample(1.0);
        assert!(hold.vel.norm() < 1e-12, "the braking reference is a hold");
        // Stopped at the hold (as the vehicle believes), with the sensor still reading: the
        // fit from rest fails too.
        r.last_reading = 1.2;
        r.observe(1.2, &VehicleState::at_rest(hold.pos), &[]);
        assert!(!r.braking());
        assert!(r.failsafe(), "a fit that fails from rest is a failsafe");
        assert!(!r.no_path(), "the goal is not sealed off: a path was found");
        let why = r.stuck_reason().expect("a reason");
        assert!(why.contains("even from rest"), "{why}");
        assert_eq!(r.refits_from_rest(), 0);
        // It holds where it stopped.
        let held = r.sample(5.0);
        assert!((held.pos - hold.pos).norm() < 1e-12 && held.vel.norm() < 1e-12);
    }
}
