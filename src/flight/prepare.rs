//! From a map and a route to one trajectory: the grid, the legs planned on it, and the one
//! trajectory fitted and fused through them.
//!
//! Why it exists: this is the part of the flight pipeline `quadpilot fly` ([`prepare`]) and the
//! commander's navigator (its fly stages) share, so it is written once. The steps are:
//! 1. [`PlanningGrid::for_mission`] — rasterise the map once, at the resolution chosen for the
//!    map's size ([`grid_resolution`]: the mission's, unless that grid would exceed
//!    [`AUTO_MAX_CELLS`] cells) or at one the caller fixes (the GCS parameter `QP_PLAN_RES`),
//!    with the planner's inflation;
//! 2. [`plan_route`] — per [`Leg`], the straight segment when it passes the exact clearance
//!    check, else the grid search (the jump point search, [`PlanningGrid::plan`]) both ways,
//!    each grid path pruned from either end (the leg's candidates); the legs joined into one
//!    path, each waypoint interval carrying its leg's speed limit;
//! 3. [`fit_route`] — one minimum-jerk trajectory through the whole route with clearance repair
//!    ([`trajectory::fit()`]), through whichever of each leg's candidates fits the shortest
//!    trajectory that passes the checks; where legs have their own speeds (a mission's DO_CHANGE_SPEED) they
//!    are speed zones of the same trajectory ([`trajectory::fit_zoned`]), never a stop;
//!    [`trajectory_options`] are the options both callers fit with.
//!
//! These steps are pure (no clock, no I/O). Only [`prepare`], the orchestrator for `fly`, reads
//! the clock, to report `planning_ms` and `trajectory_ms`.

use super::track::FlyConfig;
use crate::mission::Mission;
use crate::occupancy::{OccupancyGrid, AUTO_MAX_CELLS};
use crate::planner::{self, Plan, PlanError, PlanOptions};
use crate::trajectory::{
    self, timing, AttitudeLimits, FitReport, Fitted, KinematicLimits, Objective, ThrustLimit,
    TimeAllocation, Trajectory, TrajectoryError, TrajectoryOptions,
};
use crate::world::{polyline_length, World};
use nalgebra::Vector3;
use qp_sitl::params::{FlightProfile, VehicleParams};
use std::time::Instant;

/// The finest grid a caller may fix ([`check_fixed_resolution`]): 2^27 = 134M cells (17 MB of
/// bits), 32× the cell budget of the rule for the map's size ([`AUTO_MAX_CELLS`]). A GCS that
/// wants a finer grid than the rule picks gets it up to here (the 300 m field down to 0.30 m:
/// ~0.6M cells expanded and ~0.5 s for its north leg, `benches/planner.rs`); beyond, one A* leg
/// can take seconds and gigabytes (the field at 0.1 m: 3.6G cells, 15.4M expanded, 1.7 GB).
pub const FIXED_MAX_CELLS: u64 = 1 << 27;

/// The resolution the pipeline plans `world` at — the one rule `quadpilot fly` and the
/// commander's navigator share ([`PlanningGrid::for_mission`]):
///
/// 1. `fixed` on every axis, when the caller fixes one (the GCS parameter `QP_PLAN_RES` > 0)
///    and [`check_fixed_resolution`] accepts it;
/// 2. else `requested` (the mission's `resolution`, 0.1 m when its file gives none) when its grid
///    has at most [`AUTO_MAX_CELLS`] cells — every course map does, so each plans (and flies)
///    exactly at its own resolution;
/// 3. else `requested` coarsened uniformly, in whole centimetres, to the finest grid within
///    [`AUTO_MAX_CELLS`] ([`OccupancyGrid::auto_resolution`]): the 300 m × 300 m × 40 m field
///    plans at 0.96 m, a 6.2 km × 6.2 km × 200 m field at 12.5 m.
///
/// Why a cell budget and not metres: A*'s work on a leg around an obstacle grows with the cube of
/// (leg length / resolution), so a fixed 0.1 m is right for a 10 m room and hopeless for a 300 m
/// field. The clearance guarantee is the same at every resolution (a cell is free only if its
/// whole box clears the inflated blocks; the trajectory fit repairs against the exact map); what
/// a coarse grid gives up is gaps narrower than about two cells plus twice the inflation, which
/// it answers with "no path" — fix a finer resolution for such a map.
pub fn grid_resolution(
    world: &World,
    requested: &Vector3<f64>,
    fixed: Option<f64>,
) -> Vector3<f64> {
    if let Some(r) = fixed {
        match check_fixed_resolution(world, r) {
            Ok(()) => return Vector3::repeat(r),
            // The commander refuses such a value before it gets here (see `Commander::tune`).
            Err(e) => tracing::warn!("{e}; planning at the resolution chosen for the map"),
        }
    }
    OccupancyGrid::auto_resolution(&world.bounds, requested)
}

/// Whether a caller may fix `resolution` m (every axis) for `world`: positive and finite, with
/// at most [`FIXED_MAX_CELLS`] cells. Says why not, with the cell count.
pub fn check_fixed_resolution(world: &World, resolution: f64) -> Result<(), String> {
    if !(resolution.is_finite() && resolution > 0.0) {
        return Err(format!(
            "planning resolution {resolution} m is not positive"
        ));
    }
    let cells = OccupancyGrid::cell_count_for(&world.bounds, &Vector3::repeat(resolution));
    if cells > FIXED_MAX_CELLS as f64 {
        return Err(format!(
            "planning resolution {resolution} m gives {cells:.3e} grid cells for this map, more \
             than the {FIXED_MAX_CELLS} a fixed resolution may have (0 = the resolution chosen \
             for the map)"
        ));
    }
    Ok(())
}

/// The conservative voxel grid of a map with the planner options it was built with: build it
/// once, plan every leg on it.
#[derive(Debug, Clone)]
pub struct PlanningGrid {
    pub grid: OccupancyGrid,
    pub opts: PlanOptions,
}

impl PlanningGrid {
    /// The grid at exactly `opts` (resolution and inflation).
    pub fn build(world: &World, opts: PlanOptions) -> Self {
        PlanningGrid {
            grid: OccupancyGrid::build(world, opts.resolution, opts.inflation),
            opts,
        }
    }

    /// The grid of `mission`'s map as the pipeline plans it — `quadpilot fly` and the
    /// commander's navigator alike: at [`grid_resolution`] (the mission's resolution, or the
    /// rule for the map's size, or `fixed`) with `inflation` (robot radius + margin).
    pub fn for_mission(mission: &Mission, fixed: Option<f64>, inflation: f64) -> Self {
        let resolution = grid_resolution(&mission.world, &mission.resolution, fixed);
        if resolution != mission.resolution && fixed.is_none() {
            tracing::info!(
                "{}: planning at [{}, {}, {}] m instead of the mission's [{}, {}, {}] m: at most \
                 {AUTO_MAX_CELLS} grid cells for a map of this size",
                mission.name,
                resolution.x,
                resolution.y,
                resolution.z,
                mission.resolution.x,
                mission.resolution.y,
                mission.resolution.z
            );
        }
        Self::build(
            &mission.known_world(),
            PlanOptions {
                resolution,
                inflation,
            },
        )
    }

    /// Plan `from → to` (`world` must be the map the grid was built from): the straight
    /// segment when it passes the exact clearance check ([`planner::straight_plan`]: what the
    /// search and pruning would return, without the search), else the default
    /// [`planner::Search`] (the jump point search) on this grid.
    pub fn plan(
        &self,
        world: &World,
        from: Vector3<f64>,
        to: Vector3<f64>,
    ) -> Result<Plan, PlanError> {
        match planner::straight_plan(&self.grid, world, from, to, &self.opts) {
            Some(p) => Ok(p),
            None => planner::plan_on_grid(&self.grid, world, from, to, &self.opts),
        }
    }
}

/// One leg of a route: plan to `to` and fly it at most at `speed` m/s (`None`: the time
/// allocation's own speed limit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    pub to: Vector3<f64>,
    pub speed: Option<f64>,
}

/// Legs planned and joined into one path.
#[derive(Debug, Clone)]
pub struct Route {
    /// One plan per leg, in order; a searched leg's `expanded` counts both of its searches.
    pub legs: Vec<Plan>,
    /// The legs' dense grid paths joined (each junction once), from the route's start.
    pub dense_path: Vec<Vector3<f64>>,
    /// The legs' pruned waypoints joined (each junction once), from the route's start; after
    /// [`fit_route`], the candidate it chose.
    pub waypoints: Vec<Vector3<f64>>,
    /// The speed limit of each waypoint interval (`waypoints.len() − 1` of them): its leg's.
    pub zone_speed: Vec<Option<f64>>,
    /// Per leg, its other candidates ([`plan_route`]; none for a straight leg): what
    /// [`fit_route`] fits besides the legs' own waypoints.
    pub alternatives: Vec<Vec<Candidate>>,
}

/// Another way to fly a leg: an equal-cost grid path and waypoints pruned from it.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Start, grid cell centres, goal (as [`Plan::dense_path`]).
    pub dense_path: Vec<Vector3<f64>>,
    /// Its pruned polyline, exactly clear by the inflation (as [`Plan::waypoints`]).
    pub waypoints: Vec<Vector3<f64>>,
}

impl Route {
    /// The route through each leg's own waypoints, or its alternative `pick[leg]`: the joined
    /// waypoints and each interval's leg speed.
    fn joined(&self, pick: &[Option<usize>]) -> (Vec<Vector3<f64>>, Vec<Option<f64>>) {
        let mut waypoints = vec![self.waypoints[0]];
        let mut zone_speed = Vec::with_capacity(self.zone_speed.len());
        let mut interval = 0;
        for (leg, plan) in self.legs.iter().enumerate() {
            // Every leg has at least two waypoints, so at least one interval of its speed.
            let speed = self.zone_speed[interval];
            interval += plan.waypoints.len() - 1;
            let wps = match pick[leg] {
                Some(k) => &self.alternatives[leg][k].waypoints,
                None => &plan.waypoints,
            };
            waypoints.extend(wps.iter().skip(1).copied());
            zone_speed.resize(waypoints.len() - 1, speed);
        }
        (waypoints, zone_speed)
    }
}

/// The other candidates of a searched leg `plan` from `from` to `to`: its grid path pruned from
/// the goal end ([`planner::prune_backward`]), and the grid path of a second search from `to`
/// back to `from` (equal cost, but often another of the equal-cost paths) pruned from either
/// end — each once, and none equal to the plan's own waypoints. A second search that fails
/// (it cannot, on the same grid, but it is not relied on) adds nothing. Also returned: the nodes
/// the second search expanded (0 if it found nothing).
fn candidates(
    world: &World,
    grid: &PlanningGrid,
    plan: &Plan,
    from: Vector3<f64>,
    to: Vector3<f64>,
) -> (Vec<Candidate>, usize) {
    let r = grid.opts.inflation;
    let mut out = vec![Candidate {
        dense_path: plan.dense_path.clone(),
        waypoints: planner::prune_backward(world, &plan.dense_path, r),
    }];
    let mut expanded = 0;
    if let Ok(back) = grid.plan(world, to, from) {
        expanded = back.expanded;
        let dense: Vec<Vector3<f64>> = back.dense_path.iter().rev().copied().collect();
        // `back.waypoints` is that path pruned from `to`: reversed, from the flight's goal end.
        let from_goal: Vec<Vector3<f64>> = back.waypoints.iter().rev().copied().collect();
        for waypoints in [planner::prune(world, &dense, r), from_goal] {
            out.push(Candidate {
                dense_path: dense.clone(),
                waypoints,
            });
        }
    }
    let mut kept: Vec<Candidate> = Vec::with_capacity(out.len());
    for c in out {
        if c.waypoints != plan.waypoints && kept.iter().all(|k| k.waypoints != c.waypoints) {
            kept.push(c);
        }
    }
    (kept, expanded)
}

/// A leg with no path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("leg {leg} ({from:?} → {to:?})")]
pub struct LegError {
    /// Index of the leg in the route.
    pub leg: usize,
    pub from: Vector3<f64>,
    pub to: Vector3<f64>,
    #[source]
    pub source: Box<PlanError>,
}

/// Plan every leg of a route starting at `from` on `grid`, each from the end of the one before,
/// with each searched leg's other candidates ([`Route::alternatives`]: a second search from the
/// leg's end back to its start, and both grid paths pruned from either end). No legs: the route
/// is its start alone.
pub fn plan_route(
    world: &World,
    grid: &PlanningGrid,
    from: Vector3<f64>,
    legs: &[Leg],
) -> Result<Route, LegError> {
    let mut route = Route {
        legs: Vec::with_capacity(legs.len()),
        dense_path: vec![from],
        waypoints: vec![from],
        zone_speed: Vec::new(),
        alternatives: Vec::with_capacity(legs.len()),
    };
    let mut prev = from;
    for (i, leg) in legs.iter().enumerate() {
        let plan = grid.plan(world, prev, leg.to).map_err(|source| LegError {
            leg: i,
            from: prev,
            to: leg.to,
            source: Box::new(source),
        })?;
        // A plan's paths start exactly at its start, the end of the route so far.
        route
            .dense_path
            .extend(plan.dense_path.iter().skip(1).copied());
        let before = route.waypoints.len();
        route
            .waypoints
            .extend(plan.waypoints.iter().skip(1).copied());
        let intervals = route.zone_speed.len() + route.waypoints.len() - before;
        route.zone_speed.resize(intervals, leg.speed);
        let mut plan = plan;
        let alternatives = if plan.expanded > 0 {
            let (alternatives, back) = candidates(world, grid, &plan, prev, leg.to);
            // The leg's plan is made of both searches: its `expanded` counts both.
            plan.expanded += back;
            alternatives
        } else {
            Vec::new()
        };
        route.alternatives.push(alternatives);
        route.legs.push(plan);
        prev = leg.to;
    }
    Ok(route)
}

/// The trajectory options of every planned flight: `allocation`, the vehicle's thrust limit at
/// the CrazyFlie usable fraction, and a required clearance of the robot radius plus half the
/// planner's `margin` (the planned polyline keeps the whole margin, so the clearance repair has
/// room to converge).
pub fn trajectory_options(
    allocation: TimeAllocation,
    vehicle: &VehicleParams,
    robot_radius: f64,
    margin: f64,
) -> TrajectoryOptions {
    trajectory_options_for(
        allocation,
        vehicle.max_thrust().0 / vehicle.mass,
        robot_radius,
        margin,
    )
}

/// [`trajectory_options`] for a vehicle believed to have maximum thrust over mass
/// `thrust_to_mass` (m/s²): what the autopilot knows, never the simulator's truth.
pub fn trajectory_options_for(
    allocation: TimeAllocation,
    thrust_to_mass: f64,
    robot_radius: f64,
    margin: f64,
) -> TrajectoryOptions {
    TrajectoryOptions {
        allocation,
        thrust: Some(ThrustLimit {
            thrust_to_mass,
            fraction: timing::CRAZYFLIE_THRUST_FRACTION,
        }),
        min_clearance: robot_radius + 0.5 * margin,
        ..TrajectoryOptions::default()
    }
}

/// The limits of the time-optimal allocation for `profile` on a vehicle believed to have
/// maximum thrust over mass `thrust_to_mass` (m/s²), with the mission's (or the command line's)
/// `max_speed` and `max_accel` over the profile's: thrust window, tilt and body rate from the
/// profile; the acceleration limit, unless given, the largest level acceleration the thrust and
/// tilt allow (so it never binds before them).
pub fn profile_limits(
    profile: &FlightProfile,
    thrust_to_mass: f64,
    max_speed: Option<f64>,
    max_accel: Option<f64>,
) -> KinematicLimits {
    let mut l = KinematicLimits {
        max_speed: max_speed.unwrap_or(profile.max_speed),
        max_accel: f64::INFINITY,
        max_jerk: None,
        thrust: Some(ThrustLimit {
            thrust_to_mass,
            fraction: profile.thrust_fraction,
        }),
        attitude: Some(AttitudeLimits {
            min_specific_thrust: profile.min_thrust_fraction * thrust_to_mass,
            max_tilt: profile.max_tilt_deg.to_radians(),
            max_body_rate: profile.max_body_rate,
        }),
    };
    l.max_accel = max_accel.unwrap_or_else(|| l.level_accel());
    l
}

/// Fit ONE trajectory through the whole route, with clearance repair against `world`, through
/// the waypoints that fly fastest: the legs' own pruned waypoints, then, leg by leg, each of its
/// [`Route::alternatives`] in their place — kept when its fit succeeds (the same clearance and
/// limit checks) and is shorter in time than the best so far (ties keep the earlier). The route's
/// `waypoints`, `zone_speed` and `dense_path`, and the chosen legs' `waypoints`, `dense_path` and
/// `path_length`, become the chosen ones (what they replace becomes the alternative). Legs without a speed of their own fly at the allocation's limit: a route with no
/// leg speeds is [`trajectory::fit()`]; one with leg speeds is [`trajectory::fit_zoned`] with
/// them as speed zones (which needs [`TimeAllocation::Limits`]). If no candidate fits, the error
/// is the legs' own waypoints'.
///
/// Why by the fitted duration and not by length: the greedy prune's corners depend on which of
/// several equal-cost grid paths it is given and from which end it runs, and the time allocation
/// flies those corners differently (the JPS's window polyline is 0.35 m shorter than A*'s and
/// flew 0.9 s longer; the two ends of A*'s saw path differ by 13 % under the race profile).
/// Each alternative costs one more fit (0.3–1 ms on the course maps; README "Planning").
pub fn fit_route(
    world: &World,
    route: &mut Route,
    opts: &TrajectoryOptions,
) -> Result<Fitted, TrajectoryError> {
    let mut best = fit_waypoints(world, &route.waypoints, &route.zone_speed, opts);
    // Per leg, which of its alternatives replaces its own waypoints (`None`: its own).
    let mut pick: Vec<Option<usize>> = vec![None; route.legs.len()];
    let mut chosen = None;
    for leg in 0..route.legs.len() {
        for k in 0..route.alternatives[leg].len() {
            let mut trial = pick.clone();
            trial[leg] = Some(k);
            let (waypoints, zone_speed) = route.joined(&trial);
            let Ok(fitted) = fit_waypoints(world, &waypoints, &zone_speed, opts) else {
                continue;
            };
            let faster = match &best {
                Ok(b) => fitted.trajectory.duration() < b.trajectory.duration(),
                Err(_) => true,
            };
            if faster {
                best = Ok(fitted);
                pick = trial;
                chosen = Some((waypoints, zone_speed));
            }
        }
    }
    if let Some((waypoints, zone_speed)) = chosen {
        // The chosen waypoints become the leg's own; its own become an alternative.
        for (leg, k) in pick.iter().enumerate() {
            if let Some(k) = *k {
                let (plan, c) = (&mut route.legs[leg], &mut route.alternatives[leg][k]);
                std::mem::swap(&mut plan.waypoints, &mut c.waypoints);
                std::mem::swap(&mut plan.dense_path, &mut c.dense_path);
                plan.path_length = polyline_length(&plan.waypoints);
            }
        }
        (route.waypoints, route.zone_speed) = (waypoints, zone_speed);
        route.dense_path.truncate(1);
        for plan in &route.legs {
            route
                .dense_path
                .extend(plan.dense_path.iter().skip(1).copied());
        }
    }
    best
}

/// One fit through `waypoints` with one speed limit per interval (`None`: the allocation's).
pub(crate) fn fit_waypoints(
    world: &World,
    waypoints: &[Vector3<f64>],
    zone_speed: &[Option<f64>],
    opts: &TrajectoryOptions,
) -> Result<Fitted, TrajectoryError> {
    if zone_speed.iter().all(Option::is_none) {
        return trajectory::fit(world, waypoints, opts);
    }
    // Under the seed rule there is no speed to fall back on; fit_zoned refuses it first.
    let fallback = opts.limits().map_or(f64::NAN, |l| l.max_speed);
    let speeds: Vec<f64> = zone_speed.iter().map(|s| s.unwrap_or(fallback)).collect();
    trajectory::fit_zoned(world, waypoints, &speeds, opts)
}

/// A mission's speed and acceleration limits, (m/s, m/s²): its own, else the CrazyFlie defaults.
pub fn mission_limits(mission: &Mission) -> (f64, f64) {
    (
        mission.max_speed.unwrap_or(timing::CRAZYFLIE_MAX_SPEED),
        mission.max_accel.unwrap_or(timing::CRAZYFLIE_MAX_ACCEL),
    )
}

/// `--time-alloc limits`: the heuristic allocation at the mission's limits (else the CrazyFlie
/// defaults).
pub fn limits_allocation(mission: &Mission) -> TimeAllocation {
    let (max_speed, max_accel) = mission_limits(mission);
    TimeAllocation::Limits {
        max_speed,
        max_accel,
    }
}

/// The time allocation used when the config does not set one: the time-optimal one under the
/// config's profile ([`FlyConfig::profile`], default the vehicle's `lab`) with the mission's
/// `max_speed`/`max_accel` over it, for the vehicle the autopilot believes it flies
/// ([`FlyConfig::belief`]).
pub fn default_allocation(mission: &Mission, cfg: &FlyConfig) -> TimeAllocation {
    let b = cfg.belief();
    TimeAllocation::Optimal(profile_limits(
        &cfg.flight_profile(),
        b.max_thrust.0 / b.mass,
        mission.max_speed,
        mission.max_accel,
    ))
}

/// Speed limit of a flight over an unknown or changing map, m/s: at the lab profile's
/// accelerations the vehicle stops in ~0.1 m and turns away from a wall first seen at a couple
/// of metres, well inside the range sensor's 5 m.
pub const DISCOVERY_MAX_SPEED: f64 = 1.0;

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
        source: TrajectoryError,
    },
}

/// A mission with its plan and trajectory, ready to fly.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub mission: Mission,
    /// One plan per leg (start → waypoints… → goal).
    pub legs: Vec<Plan>,
    /// Dense grid path of all legs (the chosen candidates'), for plots.
    pub dense_path: Vec<Vector3<f64>>,
    /// Pruned waypoints of all legs, as [`fit_route`] chose them.
    pub waypoints: Vec<Vector3<f64>>,
    pub trajectory: Trajectory,
    pub fit: FitReport,
    pub planning_ms: f64,
    pub trajectory_ms: f64,
    /// The profile the trajectory was timed with (`lab`, `race`; `limits`/`seed` when another
    /// allocation was chosen).
    pub profile: String,
    /// What the trajectory minimises (`jerk`, `snap`).
    pub objective: Objective,
    /// The reference's peaks, sampled every millisecond.
    pub peaks: timing::ReferencePeaks,
    /// Believed maximum thrust over mass (m/s²) the peaks are relative to.
    pub thrust_to_mass: f64,
    /// The options the trajectory was fitted with (a replan in flight fits with the same).
    pub fit_options: TrajectoryOptions,
}

impl Prepared {
    /// Length of the pruned path, m.
    pub fn path_length(&self) -> f64 {
        polyline_length(&self.waypoints)
    }
}

/// A mission flown on a reference given rather than planned (e.g. a figure-8 in an empty
/// room): the trajectory as it is, no legs, its peaks against the believed thrust, and the
/// options a planned flight would have fitted with (nothing replans a known map).
pub fn prepared_reference(mission: &Mission, cfg: &FlyConfig, trajectory: Trajectory) -> Prepared {
    let belief = cfg.belief();
    let thrust_to_mass = belief.max_thrust.0 / belief.mass;
    let peaks = timing::reference_peaks(&trajectory, thrust_to_mass);
    let allocation = cfg
        .allocation
        .unwrap_or_else(|| default_allocation(mission, cfg));
    Prepared {
        mission: mission.clone(),
        legs: Vec::new(),
        dense_path: trajectory.waypoints().to_vec(),
        waypoints: trajectory.waypoints().to_vec(),
        fit: FitReport {
            iterations: 0,
            inserted: Vec::new(),
            merged: 0,
            min_clearance: f64::INFINITY,
            min_clearance_time: 0.0,
            samples: 0,
            retime: None,
            segment_speeds: None,
        },
        planning_ms: 0.0,
        trajectory_ms: 0.0,
        profile: cfg.profile_name(),
        objective: trajectory.objective(),
        peaks,
        thrust_to_mass,
        fit_options: TrajectoryOptions {
            objective: trajectory.objective(),
            ..trajectory_options_for(
                allocation,
                thrust_to_mass,
                mission.robot_radius,
                mission.margin,
            )
        },
        trajectory,
    }
}

/// Plan every leg of the mission's route (start → waypoints… → goal) on one grid at the
/// resolution chosen for the mission's map ([`grid_resolution`]) and the mission's inflation, and
/// fit one trajectory through all of them at the config's allocation (default: the mission's
/// limits).
pub fn prepare(mission: &Mission, cfg: &FlyConfig) -> Result<Prepared, PrepareError> {
    let file = mission.source.display().to_string();
    let t0 = Instant::now();
    // What the autopilot knows before take-off (all of the map, or only its bounds).
    let known = mission.known_world();
    let grid = PlanningGrid::for_mission(mission, None, mission.inflation());
    let points = mission.route();
    let legs: Vec<Leg> = points[1..]
        .iter()
        .map(|&to| Leg { to, speed: None })
        .collect();
    let mut route =
        plan_route(&known, &grid, points[0], &legs).map_err(|e| PrepareError::Plan {
            file: file.clone(),
            leg: e.leg,
            from: e.from.into(),
            to: e.to.into(),
            source: e.source,
        })?;
    let planning_ms = t0.elapsed().as_secs_f64() * 1e3;

    let t1 = Instant::now();
    let mut allocation = cfg
        .allocation
        .unwrap_or_else(|| default_allocation(mission, cfg));
    if mission.discovers() {
        // Into space it has not seen, the vehicle flies no faster than it can turn away from
        // what its sensor may show it next (see [`DISCOVERY_MAX_SPEED`]).
        if let TimeAllocation::Optimal(l) = &mut allocation {
            l.max_speed = l.max_speed.min(DISCOVERY_MAX_SPEED);
        }
    }
    // Limits, allocation and feasibility come from the belief (the nominal vehicle file), never
    // from the simulated truth: a mismatched vehicle flies and finds out, as in a lab.
    let belief = cfg.belief();
    let thrust_to_mass = belief.max_thrust.0 / belief.mass;
    let opts = TrajectoryOptions {
        objective: cfg.objective,
        ..trajectory_options_for(
            allocation,
            thrust_to_mass,
            mission.robot_radius,
            mission.margin,
        )
    };
    let fitted = fit_route(&known, &mut route, &opts)
        .map_err(|source| PrepareError::Trajectory { file, source })?;
    let trajectory_ms = t1.elapsed().as_secs_f64() * 1e3;
    let peaks = timing::reference_peaks(&fitted.trajectory, thrust_to_mass);

    Ok(Prepared {
        mission: mission.clone(),
        legs: route.legs,
        dense_path: route.dense_path,
        waypoints: route.waypoints,
        trajectory: fitted.trajectory,
        fit: fitted.report,
        planning_ms,
        trajectory_ms,
        profile: cfg.profile_name(),
        objective: cfg.objective,
        peaks,
        thrust_to_mass,
        fit_options: opts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::segment_is_clear;

    /// A two-leg route with its own leg speeds over saw (start → a point beside the teeth →
    /// goal), fitted with the choice: the route stays one consistent path — its waypoints are
    /// the legs' chosen waypoints joined, each interval carries its leg's speed, its dense path
    /// is the legs' joined, every segment is exactly clear — and the trajectory is no longer
    /// than the one through the legs' forward prunes (here it is shorter: another candidate is
    /// chosen).
    ///
    /// Fails if choosing a candidate leaves the route's parts out of step with each other.
    #[test]
    fn a_chosen_route_stays_one_consistent_path() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/saw.json");
        let m = crate::mission::load(&path).unwrap();
        let world = m.known_world();
        let grid = PlanningGrid::for_mission(&m, None, m.inflation());
        let mid = Vector3::new(3.5, 4.0, 1.5);
        let legs = [
            Leg {
                to: mid,
                speed: Some(1.5),
            },
            Leg {
                to: m.goal,
                speed: Some(2.5),
            },
        ];
        let mut route = plan_route(&world, &grid, m.start, &legs).unwrap();
        assert!(
            route.alternatives.iter().any(|a| !a.is_empty()),
            "no candidates"
        );
        let forward = route.clone();
        let opts = trajectory_options_for(limits_allocation(&m), 20.0, m.robot_radius, m.margin);
        let before = fit_waypoints(&world, &forward.waypoints, &forward.zone_speed, &opts)
            .unwrap()
            .trajectory
            .duration();
        let fitted = fit_route(&world, &mut route, &opts).unwrap();
        // Here an alternative flies faster (measured), so the choice is exercised.
        assert_ne!(
            route.waypoints, forward.waypoints,
            "the forward prunes were kept"
        );
        assert!(fitted.trajectory.duration() <= before);

        let mut waypoints = vec![m.start];
        let mut dense = vec![m.start];
        let mut speeds = Vec::new();
        for (plan, leg) in route.legs.iter().zip(&legs) {
            waypoints.extend(plan.waypoints.iter().skip(1));
            dense.extend(plan.dense_path.iter().skip(1));
            speeds.resize(waypoints.len() - 1, leg.speed);
            assert!((plan.path_length - polyline_length(&plan.waypoints)).abs() < 1e-12);
        }
        assert_eq!(route.waypoints, waypoints);
        assert_eq!(route.dense_path, dense);
        assert_eq!(route.zone_speed, speeds);
        for w in route.waypoints.windows(2) {
            assert!(segment_is_clear(&world, &w[0], &w[1], grid.opts.inflation));
        }
    }
}
