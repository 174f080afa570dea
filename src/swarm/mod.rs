//! Swarm planning: every vehicle's path through the map and against the others in space and
//! time, then smoothed into minimum-jerk trajectories that are checked — every 10 ms sample,
//! every pair — to keep the downwash-aware separation ([`separation`]).
//!
//! Why it exists: a team flying one map must never meet. The pipeline ([`plan`]) is:
//! 1. one coarse voxel grid of the map ([`SwarmGrid`] over the project's conservative
//!    [`OccupancyGrid`], at [`swarm_cell`]) with the mission's inflation;
//! 2. prioritised space-time A* ([`spacetime`], [`reservation`]): vehicles in order of their
//!    static distance, longest first, each against the reservation table of those before it,
//!    with vertex and edge conflicts under the separation ellipsoid inflated by twice the
//!    smoothing margin; when a vehicle finds no path it moves to the front and the order is
//!    tried again, [`SwarmOptions::reorder_attempts`] times; then
//! 3. the fallback, CBS ([`cbs`]) over the same searches (complete in principle; here bounded by
//!    its node budget and each search's horizon and expansion budget);
//! 4. each path smoothed into rest-to-rest minimum-jerk pieces ([`Trajectory::min_jerk`],
//!    the project's one fitter) through its step positions at the step's timing, resting where
//!    the plan waits, joined into one [`Trajectory`] ([`Trajectory::chain`]);
//! 5. with the believed profile's limits ([`SwarmOptions::for_flight`]), every vehicle's time
//!    axis scaled by one common factor, the smallest that puts each trajectory within them at
//!    every millisecond (the same configurations, only later: the deconfliction holds);
//! 6. the trajectories sampled every [`separation::SAMPLE_S`]; a pair closer than the
//!    separation is repaired by delaying one vehicle's start (whole steps, the later-planned
//!    one first), and the repair is kept only if that vehicle is then clear of every other;
//!    failing that the plan is made again with twice the smoothing margin; failing that, an
//!    error — never a violating plan. Each trajectory's clearance against the exact map is
//!    checked too ([`crate::trajectory::fit::sampled_clearance`], ≥ the robot radius).
//!
//! Pure: no clock, no I/O.

pub mod cbs;
pub mod random;
pub mod reservation;
pub mod separation;
pub mod spacetime;

use crate::mission::SwarmVehicle;
use crate::occupancy::OccupancyGrid;
use crate::trajectory::{timing, KinematicLimits, Trajectory};
use crate::world::World;
use nalgebra::Vector3;
use rayon::prelude::*;
use reservation::Reservations;
use spacetime::{StPath, SwarmGrid, Task};

/// The most vehicles a swarm may have: MAVLink system ids 1–254 (255 is the GCSs' by
/// convention), vehicle i being system id i + 1.
pub const MAX_VEHICLES: usize = 254;

/// Default separation, m (downwash-aware).
pub const DEFAULT_SEPARATION: f64 = 0.3;

/// The swarm grid's cell budget: the cell grows (in whole centimetres) until the map has at
/// most about this many (the 30 m × 30 m × 4 m hall: 0.34 m; the course maze: 0.15 m). Every
/// vehicle's heuristic is a breadth-first field over the grid and the space-time search's work
/// grows with the steps a path takes, so the budget is what keeps 50 vehicles within seconds.
pub const MAX_CELLS: f64 = 100_000.0;

/// The largest grid the swarm falls back to when its coarse one has no path (at the mission's
/// resolution; the course maps at 0.1 m have up to 1.5M cells).
pub const FINE_MAX_CELLS: f64 = 2_000_000.0;

/// The cell size the swarm plans `world` at: the mission's (largest) resolution, coarsened to
/// at most [`MAX_CELLS`] cells.
pub fn swarm_cell(world: &World, resolution: &Vector3<f64>) -> f64 {
    let s = world.bounds.size();
    let volume = s.x * s.y * s.z;
    let budget = (volume / MAX_CELLS).cbrt();
    let c = resolution.max().max(budget);
    (c * 100.0 - 1e-6).ceil() / 100.0
}

/// How a swarm is planned.
#[derive(Debug, Clone)]
pub struct SwarmOptions {
    /// Minimum downwash-aware separation of any two vehicles at any instant, m.
    pub separation: f64,
    /// The collision radius against the map, m (each trajectory's clearance must reach it).
    pub robot_radius: f64,
    /// The grid's inflation (robot radius + margin), m.
    pub inflation: f64,
    /// Grid cell, m (`None`: [`swarm_cell`] of the mission's resolution).
    pub cell: Option<f64>,
    /// Speed of a one-cell move, m/s (diagonal moves are up to √3 faster).
    pub speed: f64,
    /// How far a smoothed trajectory may stray from its piecewise-linear plan before the check
    /// catches it: the planner keeps separation + 2 × this, m.
    pub smoothing_margin: f64,
    /// Prioritised orders tried before CBS.
    pub reorder_attempts: usize,
    /// CBS's constraint-tree budget.
    pub cbs_max_nodes: usize,
    /// The largest start delay the repair gives one vehicle, steps.
    pub max_delay_steps: u32,
    /// The space-time searches' heuristic weight (1: each path optimal given the others).
    pub search_weight: f64,
    /// The limits of the profile the autopilot believes ([`SwarmOptions::for_flight`]): every
    /// trajectory is retimed by one common factor so that each is within them at every
    /// millisecond (`None`: the grid's timing, unchecked — the planning benches).
    pub limits: Option<KinematicLimits>,
    /// The largest common slow-down the retiming may apply (beyond it the plan is refused).
    pub max_time_scale: f64,
}

impl Default for SwarmOptions {
    fn default() -> Self {
        SwarmOptions {
            separation: DEFAULT_SEPARATION,
            robot_radius: crate::mission::DEFAULT_ROBOT_RADIUS,
            inflation: crate::mission::DEFAULT_ROBOT_RADIUS + crate::mission::DEFAULT_MARGIN,
            cell: None,
            speed: 1.0,
            smoothing_margin: 0.1,
            reorder_attempts: 3,
            cbs_max_nodes: 2_000,
            max_delay_steps: 40,
            search_weight: 1.5,
            limits: None,
            max_time_scale: MAX_TIME_SCALE,
        }
    }
}

impl SwarmOptions {
    /// The options a swarm mission asks for: its separation, robot radius, inflation and speed
    /// limit (at most 1 m/s a step), the rest the defaults. `quadpilot plan`, the bench and the
    /// tests plan through this one mapping.
    pub fn for_mission(mission: &crate::mission::Mission) -> Self {
        SwarmOptions {
            separation: mission.separation_m,
            robot_radius: mission.robot_radius,
            inflation: mission.inflation(),
            speed: mission.max_speed.map_or(1.0, |v| v.min(1.0)),
            ..SwarmOptions::default()
        }
    }

    /// [`SwarmOptions::for_mission`] for flying: with the limits of the profile `cfg` believes
    /// (the same allocation a single-vehicle flight is timed with,
    /// [`crate::flight::default_allocation`]: the vehicle file's profile, `lab` by default,
    /// the mission's `max_speed`/`max_accel` over it). `fly`, `plan` and `batch` plan through it.
    pub fn for_flight(
        mission: &crate::mission::Mission,
        cfg: &crate::flight::FlyConfig,
    ) -> Result<Self, SwarmError> {
        let limits = match cfg
            .allocation
            .unwrap_or_else(|| crate::flight::default_allocation(mission, cfg))
        {
            crate::trajectory::TimeAllocation::Optimal(l) => l,
            other => {
                return Err(SwarmError::Trajectory(format!(
                    "a swarm is timed under a profile's limits, not the {other:?} allocation"
                )))
            }
        };
        limits
            .check_feasible()
            .map_err(|e| SwarmError::Trajectory(e.to_string()))?;
        Ok(SwarmOptions {
            limits: Some(limits),
            ..Self::for_mission(mission)
        })
    }
}

/// The default [`SwarmOptions::max_time_scale`]: a swarm that must fly more than 20× slower than
/// its grid's 1 m/s a step is refused rather than flown for minutes.
pub const MAX_TIME_SCALE: f64 = 20.0;

/// Which planner produced the paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Prioritised space-time A*, after this many reorderings.
    Prioritized { reorders: usize },
    /// CBS, with this many constraint-tree nodes.
    Cbs { nodes: usize },
}

impl Method {
    pub fn name(&self) -> &'static str {
        match self {
            Method::Prioritized { .. } => "prioritized",
            Method::Cbs { .. } => "cbs",
        }
    }
}

/// One vehicle's plan.
#[derive(Debug, Clone)]
pub struct VehiclePlan {
    /// Its position at every step of the space-time plan (then it stays at the goal).
    pub steps: Vec<Vector3<f64>>,
    /// The smoothed trajectory (with its start delay), at rest at the start and at the goal.
    pub trajectory: Trajectory,
    /// The repair's start delay, s.
    pub delay_s: f64,
    /// The trajectory's clearance against the exact map, m.
    pub min_clearance: f64,
}

/// A deconflicted swarm.
#[derive(Debug, Clone)]
pub struct SwarmPlan {
    pub vehicles: Vec<VehiclePlan>,
    pub method: Method,
    /// The planned trajectories' closest approach (every 10 ms sample, every pair; infinite for
    /// one vehicle).
    pub min_separation: f64,
    /// The pair and time of that approach.
    pub closest: Option<separation::Closest>,
    pub cell: f64,
    /// The space-time step as flown, s: the grid's `cell / speed` times [`SwarmPlan::time_scale`].
    pub step_s: f64,
    /// The common factor every vehicle's time axis was scaled by to meet the limits (1 without
    /// limits; below 1 when the grid's timing was slower than the limits need).
    pub time_scale: f64,
    /// The largest limit ratio of any vehicle's trajectory, sampled every millisecond (≤ 1;
    /// NaN without limits).
    pub peak_ratio: f64,
    /// The separation the grid search kept (separation + 2 × smoothing margin), m.
    pub planned_separation: f64,
    /// Space-time states expanded, in total.
    pub expanded: usize,
    /// Vehicles whose start the repair delayed.
    pub delayed: usize,
}

/// Why a swarm could not be planned (all bad input: exit 2).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SwarmError {
    #[error("vehicles[{vehicle}]: {what} [{:.3}, {:.3}, {:.3}] has no free grid cell nearby ({cell} m grid, {inflation} m inflation)", point[0], point[1], point[2])]
    Isolated {
        vehicle: usize,
        what: &'static str,
        point: [f64; 3],
        cell: f64,
        inflation: f64,
    },
    #[error("vehicles[{vehicle}]: no path to its {what} through the map")]
    NoPath { vehicle: usize, what: String },
    #[error("no deconflicted plan: {0}")]
    NoSolution(String),
    #[error("vehicles[{vehicle}]: the smoothed trajectory comes {clearance:.3} m from the map, less than the robot radius {robot_radius} m")]
    Clearance {
        vehicle: usize,
        clearance: f64,
        robot_radius: f64,
    },
    #[error("vehicles[{a}] and vehicles[{b}] come {separation:.3} m apart at t = {time:.2} s (separation {required} m) and no retiming repaired it")]
    Separation {
        a: usize,
        b: usize,
        separation: f64,
        time: f64,
        required: f64,
    },
    #[error("trajectory: {0}")]
    Trajectory(String),
    #[error("not flyable: meeting the profile's limits needs the swarm {scale:.1}× slower than its grid timing, more than the {max}× allowed")]
    TooSlow { scale: f64, max: f64 },
}

/// Plan `vehicles` through `world` (the autopilot's map) with `resolution` the mission's.
pub fn plan(
    world: &World,
    resolution: &Vector3<f64>,
    vehicles: &[SwarmVehicle],
    opts: &SwarmOptions,
) -> Result<SwarmPlan, SwarmError> {
    let coarse = opts.cell.unwrap_or_else(|| swarm_cell(world, resolution));
    let build = |cell: f64| {
        let grid = SwarmGrid::new(OccupancyGrid::build(
            world,
            Vector3::repeat(cell),
            opts.inflation,
        ));
        let tasks = tasks(world, &grid, vehicles, cell, opts.inflation);
        (grid, tasks)
    };
    let (mut grid, mut tasks_or) = build(coarse);
    let mut cell = coarse;
    // A gap the coarse grid closes (narrower than about two of its cells plus the inflation):
    // plan at the mission's own resolution instead, as the single-vehicle planner does.
    let fine = resolution.max();
    if tasks_or.is_err()
        && opts.cell.is_none()
        && fine < coarse
        && OccupancyGrid::cell_count_for(&world.bounds, &Vector3::repeat(fine)) <= FINE_MAX_CELLS
    {
        (grid, tasks_or) = build(fine);
        cell = fine;
    }
    let tasks = tasks_or?;
    let step_s = cell / opts.speed;
    let mut margin = opts.smoothing_margin;
    let mut last_err = None;
    for _ in 0..2 {
        let required = opts.separation + 2.0 * margin;
        // A wider margin that finds no plan does not hide why the first plan failed.
        let (paths, order, method, expanded) = match deconflict(&grid, &tasks, required, opts) {
            Ok(found) => found,
            Err(e) => return Err(last_err.unwrap_or(e)),
        };
        match smooth_and_check(world, &paths, &order, step_s, opts) {
            Ok((vehicles, closest, delayed, (time_scale, peak_ratio))) => {
                return Ok(SwarmPlan {
                    vehicles,
                    method,
                    min_separation: closest.map_or(f64::INFINITY, |c| c.separation),
                    closest,
                    cell,
                    step_s: step_s * time_scale,
                    time_scale,
                    peak_ratio,
                    planned_separation: required,
                    expanded,
                    delayed,
                })
            }
            Err(e @ SwarmError::Separation { .. }) => last_err = Some(e),
            Err(e) => return Err(e),
        }
        margin *= 2.0;
    }
    Err(last_err.expect("the loop ran"))
}

/// Plan `mission`'s swarm to be flown under `cfg`'s profile ([`SwarmOptions::for_flight`]) on
/// the map the autopilot knows: what `quadpilot plan`, `fly` and `batch` fly.
pub fn plan_for_flight(
    mission: &crate::mission::Mission,
    cfg: &crate::flight::FlyConfig,
) -> Result<SwarmPlan, SwarmError> {
    let opts = SwarmOptions::for_flight(mission, cfg)?;
    plan(
        &mission.known_world(),
        &mission.resolution,
        &mission.vehicles,
        &opts,
    )
}

/// The most memory the targets' distance fields may take.
pub const MAX_FIELD_BYTES: f64 = 2e9;

/// Each vehicle's task on the grid.
pub fn tasks(
    world: &World,
    grid: &SwarmGrid,
    vehicles: &[SwarmVehicle],
    cell: f64,
    inflation: f64,
) -> Result<Vec<Task>, SwarmError> {
    // Each target has a distance field over the whole grid (4 bytes a cell): refuse a swarm
    // whose fields would not fit rather than abort on allocation.
    let targets: usize = vehicles.iter().map(|v| v.waypoints.len() + 1).sum();
    let bytes = targets as f64 * grid.len() as f64 * 4.0;
    if bytes > MAX_FIELD_BYTES {
        return Err(SwarmError::NoSolution(format!(
            "{targets} targets (goals and waypoints) on a {}-cell grid need {:.1} GB of distance fields, more than {:.1} GB",
            grid.len(),
            bytes / 1e9,
            MAX_FIELD_BYTES / 1e9
        )));
    }
    // Each vehicle's task (its distance fields, a breadth-first search per target) on its own
    // rayon task; the first failing vehicle's error, as in order.
    let out: Vec<Result<Task, SwarmError>> = vehicles
        .par_iter()
        .enumerate()
        .map(|(i, v)| {
            let join = |p: &Vector3<f64>, what: &'static str| {
                grid.connect(world, p).ok_or(SwarmError::Isolated {
                    vehicle: i,
                    what,
                    point: [p.x, p.y, p.z],
                    cell,
                    inflation,
                })
            };
            let start_cell = join(&v.start, "start")?;
            let mut targets = Vec::new();
            for w in &v.waypoints {
                targets.push((*w, join(w, "waypoint")?));
            }
            targets.push((v.goal, join(&v.goal, "goal")?));
            let n = targets.len();
            let task =
                Task::new(grid, v.start, start_cell, targets).map_err(|k| SwarmError::NoPath {
                    vehicle: i,
                    what: if k + 1 == n {
                        "goal".into()
                    } else {
                        format!("waypoints[{k}]")
                    },
                })?;
            Ok(task)
        })
        .collect();
    out.into_iter().collect()
}

/// The paths of every vehicle, deconflicted at `required`: prioritised (with reorderings),
/// then CBS. Also the priority order (for the repair) and the states expanded.
#[allow(clippy::type_complexity)]
pub fn deconflict(
    grid: &SwarmGrid,
    tasks: &[Task],
    required: f64,
    opts: &SwarmOptions,
) -> Result<(Vec<StPath>, Vec<usize>, Method, usize), SwarmError> {
    let mut order: Vec<usize> = (0..tasks.len()).collect();
    let h = |i: usize| tasks[i].heuristic(tasks[i].start_sid());
    order.sort_by_key(|&i| std::cmp::Reverse(h(i)));
    let slack = slack(tasks);
    let max_step = max_step(grid, tasks);
    let mut expanded = 0;
    for reorders in 0..=opts.reorder_attempts {
        match prioritized(
            grid,
            tasks,
            &order,
            required,
            max_step,
            slack,
            opts.search_weight,
        ) {
            Ok((paths, e)) => {
                expanded += e;
                return Ok((paths, order, Method::Prioritized { reorders }, expanded));
            }
            Err((failed, e)) => {
                expanded += e;
                let k = order.iter().position(|&i| i == failed).unwrap();
                let v = order.remove(k);
                order.insert(0, v);
            }
        }
    }
    match cbs::solve(grid, tasks, required, slack, opts.cbs_max_nodes, opts.search_weight) {
        Ok(out) => Ok((
            out.paths,
            (0..tasks.len()).collect(),
            Method::Cbs { nodes: out.nodes },
            expanded + out.expanded,
        )),
        Err((why, _)) => Err(SwarmError::NoSolution(match why {
            cbs::CbsFailure::NoSolution => format!(
                "prioritised planning failed in {} orders and CBS found no plan keeping {required:.2} m within its search horizon",
                opts.reorder_attempts + 1
            ),
            cbs::CbsFailure::Budget => format!(
                "prioritised planning failed in {} orders and CBS ran out of its {} nodes",
                opts.reorder_attempts + 1,
                opts.cbs_max_nodes
            ),
        })),
    }
}

/// The look-ahead of a search beyond its static distance, steps: room to wait for a whole
/// team's worth of crossings.
fn slack(tasks: &[Task]) -> u32 {
    let longest = tasks
        .iter()
        .map(|t| t.heuristic(t.start_sid()))
        .max()
        .unwrap_or(0);
    longest + 32
}

/// The longest single move any vehicle can make, m (a diagonal, or joining its start/targets).
fn max_step(grid: &SwarmGrid, tasks: &[Task]) -> f64 {
    let r = grid.grid.resolution();
    let mut m = r.norm();
    for t in tasks {
        m = m.max((t.start - grid.center(t.start_cell)).norm() + r.norm());
        for (p, c) in &t.targets {
            m = m.max((p - grid.center(*c)).norm() + r.norm());
        }
    }
    m
}

/// Prioritised planning in `order`; on failure, the vehicle that found no path.
pub fn prioritized(
    grid: &SwarmGrid,
    tasks: &[Task],
    order: &[usize],
    required: f64,
    max_step: f64,
    slack: u32,
    weight: f64,
) -> Result<(Vec<StPath>, usize), (usize, usize)> {
    let mut table = Reservations::new(required, max_step);
    let mut paths: Vec<Option<StPath>> = vec![None; tasks.len()];
    let mut expanded = 0;
    for &i in order {
        let mut rules = table.rules(tasks[i].goal(), slack);
        match spacetime::search(grid, &tasks[i], &mut rules, weight) {
            Ok((p, e)) => {
                expanded += e;
                table.add(p.clone(), tasks[i].goal());
                paths[i] = Some(p);
            }
            Err((_, e)) => return Err((i, expanded + e)),
        }
    }
    Ok((paths.into_iter().map(Option::unwrap).collect(), expanded))
}

/// Rest-to-rest minimum-jerk pieces through a path's step positions, resting where it waits,
/// delayed by `delay` steps: one piece per run of moves between waits, with continuous velocity
/// through the run, every step a knot at its own step time. (Measured and not kept: a run
/// through only the steps a space-time Douglas–Peucker keeps, so staircases become lines; with
/// uneven knot spacing the spline overshot into the window frame even at 3 cm tolerance.)
pub fn smooth(path: &StPath, step_s: f64, delay: u32) -> Result<Trajectory, SwarmError> {
    let p = &path.positions;
    let mut pieces = Vec::new();
    let mut k = 0;
    while k + 1 < p.len() {
        if p[k] == p[k + 1] {
            k += 1;
            continue;
        }
        let k0 = k;
        while k + 1 < p.len() && p[k] != p[k + 1] {
            k += 1;
        }
        let points = &p[k0..=k];
        let durations = vec![step_s; points.len() - 1];
        let t = Trajectory::min_jerk(points, &durations)
            .map_err(|e| SwarmError::Trajectory(e.to_string()))?;
        pieces.push(((k0 as u32 + delay) as f64 * step_s, t));
    }
    Ok(Trajectory::chain(p[0], &pieces))
}

/// The worst limit ratio of `trajs`, every millisecond: the largest
/// [`timing::peak_ratio_dense`], bit for bit, computed as [`timing::peak_ratio_above`] of each
/// trajectory (on both cores) over the team's [`timing::peak_ratio_seed`] (a sample of one of
/// them, so never above the result): most pieces of most vehicles are shown below the team's
/// peak by a certified bound and never sampled.
pub fn peak_ratio(trajs: &[Trajectory], limits: &KinematicLimits) -> f64 {
    let seed = trajs
        .par_iter()
        .map(|t| timing::peak_ratio_seed(t, limits))
        .reduce(|| 0.0, f64::max);
    trajs
        .par_iter()
        .map(|t| timing::peak_ratio_above(t, limits, seed))
        .reduce(|| 0.0, f64::max)
}

/// Every path smoothed at `step_s` ([`smooth`]), on both cores, the first error in order.
fn smooth_all(paths: &[StPath], step_s: f64) -> Result<Vec<Trajectory>, SwarmError> {
    let out: Vec<Result<Trajectory, SwarmError>> =
        paths.par_iter().map(|p| smooth(p, step_s, 0)).collect();
    out.into_iter().collect()
}

/// The common time scale that brings every trajectory within `limits` at every millisecond,
/// the factor, the peak ratio it leaves and the retimed trajectories; an error when even
/// [`SwarmOptions::max_time_scale`] does not (never a plan that fails the check).
///
/// Every k tried is judged the one way: the paths re-solved at `step_s · k` and their dense
/// peak ([`peak_ratio`], every millisecond) ≤ 1; the smallest k that passed is kept. The first
/// k is the unscaled peak ratio (times a hair), capped at the largest scale allowed: speed,
/// acceleration, jerk, thrust and tilt ratios scale exactly as 1/k, but the body-rate ratio
/// is taken at the unscaled thrust, which near free fall (a one-step diagonal drop, whose
/// rest-to-rest piece asks about −g at its peak) is far above what the slower flight needs —
/// that first k left the 20-vehicle hall at 0.76 of its limits and the 50-vehicle one at 0.18
/// (21.6×, refused). So the scale then shrinks by the retimed peak (k ← k · peak · headroom:
/// the retimed trajectory's own required scale) while that still passes, and bisects
/// (geometrically) between the last failure and the best pass when it overshoots, for at most
/// [`RETIME_ROUNDS`] re-solves, stopping once a step would gain less than
/// [`RETIME_TOLERANCE`].
fn retime_common(
    paths: &[StPath],
    trajs: &[Trajectory],
    step_s: f64,
    limits: &KinematicLimits,
    opts: &SwarmOptions,
) -> Result<(f64, f64, Vec<Trajectory>), SwarmError> {
    let ratio = peak_ratio(trajs, limits);
    if ratio == 0.0 {
        // Nobody moves.
        return Ok((1.0, 0.0, trajs.to_vec()));
    }
    if ratio.is_nan() {
        return Err(SwarmError::TooSlow {
            scale: ratio,
            max: opts.max_time_scale,
        });
    }
    let mut k = (ratio * RETIME_HEADROOM).min(opts.max_time_scale);
    // The smallest k that passed (with its peak and trajectories), the largest below it that
    // failed.
    let mut pass: Option<(f64, f64, Vec<Trajectory>)> = None;
    let mut fail: Option<f64> = None;
    for _ in 0..RETIME_ROUNDS {
        let retimed = smooth_all(paths, step_s * k)?;
        let peak = peak_ratio(&retimed, limits);
        let next = if peak <= 1.0 {
            pass = Some((k, peak, retimed));
            k * peak * RETIME_HEADROOM
        } else {
            fail = Some(k);
            match &pass {
                None if k >= opts.max_time_scale => {
                    return Err(SwarmError::TooSlow {
                        scale: k * peak,
                        max: opts.max_time_scale,
                    })
                }
                None => {
                    k = (k * peak * RETIME_HEADROOM).min(opts.max_time_scale);
                    continue;
                }
                Some(_) => 0.0,
            }
        };
        let best = pass.as_ref().map_or(k, |p| p.0);
        // Below the best pass, above the last failure below it (else between them).
        k = match fail.filter(|&f| f < best) {
            Some(f) if next <= f => (f * best).sqrt(),
            _ => next,
        };
        if k >= best * (1.0 - RETIME_TOLERANCE) {
            break;
        }
    }
    pass.ok_or_else(|| {
        SwarmError::Trajectory(format!(
            "retimed by {k:.3} the trajectories still exceed the profile's limits"
        ))
    })
}

/// The most re-solves [`retime_common`] tries.
const RETIME_ROUNDS: usize = 8;

/// The relative gain in time scale below which [`retime_common`] stops looking for a smaller
/// one.
const RETIME_TOLERANCE: f64 = 0.005;

/// The factor over the exact ratio the common retiming uses (float rounding of the re-solve).
const RETIME_HEADROOM: f64 = 1.001;

#[allow(clippy::type_complexity)]
fn smooth_and_check(
    world: &World,
    paths: &[StPath],
    order: &[usize],
    step_s: f64,
    opts: &SwarmOptions,
) -> Result<
    (
        Vec<VehiclePlan>,
        Option<separation::Closest>,
        usize,
        (f64, f64),
    ),
    SwarmError,
> {
    let n = paths.len();
    let mut delays = vec![0u32; n];
    let mut trajs = smooth_all(paths, step_s)?;
    // Clearance against the exact map (delays only shift a trajectory in time), one vehicle
    // per rayon task.
    let clearances: Vec<f64> = trajs
        .par_iter()
        .map_init(Vec::new, |per, t| {
            crate::trajectory::fit::sampled_clearance(world, t, 0.01, opts.robot_radius, per);
            if t.segments().is_empty() {
                world.clearance(&t.position(0.0))
            } else {
                per.iter().map(|m| m.0).fold(f64::INFINITY, f64::min)
            }
        })
        .collect();
    if let Some((i, &c)) = clearances
        .iter()
        .enumerate()
        .find(|(_, &c)| c < opts.robot_radius)
    {
        return Err(SwarmError::Clearance {
            vehicle: i,
            clearance: c,
            robot_radius: opts.robot_radius,
        });
    }
    // Flyable timing: one common factor k on every vehicle's time axis (delays, holds and
    // pieces alike) keeps every configuration of the plan, only later (k > 1) or sooner, so
    // what was deconflicted stays deconflicted, while speed scales by 1/k, acceleration by
    // 1/k² and jerk by 1/k³ (the thrust, tilt and body-rate limits by their exact roots,
    // `KinematicLimits::required_scale`). The curves (so their clearance) do not change.
    let (step_s, timing) = match &opts.limits {
        None => (step_s, (1.0, f64::NAN)),
        Some(limits) => {
            let (k, peak, retimed) = retime_common(paths, &trajs, step_s, limits, opts)?;
            trajs = retimed;
            (step_s * k, (k, peak))
        }
    };
    let longest = trajs.iter().map(|t| t.duration()).fold(0.0, f64::max);
    let count = ((longest + opts.max_delay_steps as f64 * step_s) / separation::SAMPLE_S).ceil()
        as usize
        + 1;
    let mut samples: Vec<separation::Track> = trajs
        .par_iter()
        .map(|t| separation::Track::of(t, count))
        .collect();
    let rank: Vec<usize> = {
        let mut r = vec![0; n];
        for (k, &i) in order.iter().enumerate() {
            r[i] = k;
        }
        r
    };
    let mut closest = separation::closest(&samples);
    let mut repairs = 0;
    while let Some(c) = closest.filter(|c| c.separation < opts.separation) {
        repairs += 1;
        if repairs > 4 * n {
            break;
        }
        let (i, j) = c.pair;
        let (later, earlier) = if rank[i] > rank[j] { (i, j) } else { (j, i) };
        let mut fixed = false;
        for victim in [later, earlier] {
            for d in delays[victim] + 1..=opts.max_delay_steps {
                let t = smooth(&paths[victim], step_s, d)?;
                let s = separation::Track::of(&t, count);
                let old = std::mem::replace(&mut samples[victim], s);
                if separation::clear_of(&samples, victim, opts.separation) {
                    delays[victim] = d;
                    trajs[victim] = t;
                    fixed = true;
                    break;
                }
                samples[victim] = old;
            }
            if fixed {
                break;
            }
        }
        if !fixed {
            break;
        }
        closest = separation::closest(&samples);
    }
    if let Some(c) = closest.filter(|c| c.separation < opts.separation) {
        return Err(SwarmError::Separation {
            a: c.pair.0,
            b: c.pair.1,
            separation: c.separation,
            time: c.time,
            required: opts.separation,
        });
    }
    let delayed = delays.iter().filter(|&&d| d > 0).count();
    let vehicles = paths
        .iter()
        .zip(trajs)
        .zip(delays.iter().zip(clearances))
        .map(|((p, t), (&d, c))| {
            let mut steps = vec![p.positions[0]; d as usize];
            steps.extend(p.positions.iter().copied());
            VehiclePlan {
                steps,
                trajectory: t,
                delay_s: d as f64 * step_s,
                min_clearance: c,
            }
        })
        .collect();
    Ok((vehicles, closest, delayed, timing))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(rel: &str) -> crate::mission::Mission {
        crate::mission::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)).unwrap()
    }

    /// The fast checks of the flyable plan give the dense ones' figures bit for bit: the team's
    /// peak limit ratio ([`peak_ratio`] against [`timing::peak_ratio_dense`] on every vehicle,
    /// before and after the retiming, under two profiles) and the closest approach
    /// ([`separation::closest`] against every pair at every sample, same value, pair and time).
    #[test]
    fn fast_checks_agree_with_the_dense_ones() {
        for file in [
            "missions/swarm/window_swarm8.json",
            "tests/fixtures/swarm/window_swarm3.json",
            "tests/fixtures/hall/hall_swarm20.json",
        ] {
            let m = load(file);
            for profile in ["lab", "race"] {
                let cfg = crate::flight::FlyConfig {
                    profile: profile.into(),
                    ..crate::flight::FlyConfig::default()
                };
                let opts = SwarmOptions::for_flight(&m, &cfg).unwrap();
                let limits = opts.limits.unwrap();
                let plan = plan_for_flight(&m, &cfg).unwrap();
                let world = m.known_world();
                let grid = SwarmGrid::new(OccupancyGrid::build(
                    &world,
                    Vector3::repeat(plan.cell),
                    opts.inflation,
                ));
                let tasks = tasks(&world, &grid, &m.vehicles, plan.cell, opts.inflation).unwrap();
                let (paths, ..) =
                    deconflict(&grid, &tasks, plan.planned_separation, &opts).unwrap();
                let grid_step = plan.step_s / plan.time_scale;
                for step in [grid_step, plan.step_s] {
                    let trajs: Vec<Trajectory> =
                        paths.iter().map(|p| smooth(p, step, 0).unwrap()).collect();
                    let dense = trajs
                        .iter()
                        .map(|t| timing::peak_ratio_dense(t, &limits, None))
                        .fold(0.0, f64::max);
                    assert_eq!(
                        peak_ratio(&trajs, &limits),
                        dense,
                        "{file} {profile} {step}"
                    );
                }
                let flown: Vec<&Trajectory> = plan.vehicles.iter().map(|v| &v.trajectory).collect();
                let dense = flown
                    .iter()
                    .map(|t| timing::peak_ratio_dense(t, &limits, None))
                    .fold(0.0, f64::max);
                assert_eq!(plan.peak_ratio, dense, "{file} {profile}");
                // The closest approach, brute force, in the old order.
                let count = separation::sample_count(&flown) + 300;
                let tracks: Vec<separation::Track> = flown
                    .iter()
                    .map(|t| separation::Track::of(t, count))
                    .collect();
                let mut best: Option<separation::Closest> = None;
                for i in 0..flown.len() {
                    for j in i + 1..flown.len() {
                        for k in 0..=count {
                            let t = k as f64 * separation::SAMPLE_S;
                            let (p, q) = (flown[i].position(t), flown[j].position(t));
                            assert_eq!(tracks[i].samples[k], p);
                            let d = separation::separation(&p, &q);
                            if best.is_none_or(|b| d < b.separation) {
                                best = Some(separation::Closest {
                                    separation: d,
                                    time: t,
                                    pair: (i, j),
                                });
                            }
                        }
                    }
                }
                assert_eq!(separation::closest(&tracks), best, "{file} {profile}");
                let b = best.unwrap();
                for i in 0..flown.len() {
                    assert!(separation::clear_of(&tracks, i, b.separation));
                }
                for i in [b.pair.0, b.pair.1] {
                    assert!(!separation::clear_of(&tracks, i, b.separation + 1e-12));
                }
            }
        }
    }
}
