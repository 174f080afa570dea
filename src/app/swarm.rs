//! `quadpilot fly SWARM.json`: plan the swarm under the believed profile ([`crate::swarm`]),
//! fly every vehicle in one lockstep world ([`crate::flight::swarm`]), each on its own
//! in-process SITL harness, and print/JSON the aggregate with a per-vehicle summary; `--out`
//! writes `summary.json`, one `flight.csv` with a `vehicle` column, a `vehicle_N.tlog` per
//! vehicle, the map pictures with every track and `flight.mcap` (every vehicle under
//! `/vehicle/N`). `--realtime` paces the lockstep world to the wall clock; `--view` serves it
//! live to Foxglove (one server, every vehicle; paced as `--realtime`). `batch
//! --random-swarms` flies through [`fly_swarm_mission`] too.

use super::orchestrate::sitl_config_for;
use super::{ensure_dir, CliError, CliResult, FlyArgs};
use crate::flight::swarm::{self as fswarm, SwarmFlight};
use crate::flight::{self, Ending, FlyConfig, Metrics, Prepared};
use crate::mission::Mission;
use crate::swarm::SwarmPlan;
use crate::vehicle::in_process::InProcessVehicle;
use crate::vehicle::VehicleLink;
use serde::Serialize;
use std::process::ExitCode;

/// One vehicle of `fly --json`'s `vehicles`: its system id, its start delay, and the
/// single-vehicle fields (DESIGN §5) of its own flight.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleMetrics {
    /// MAVLink system id: `vehicles[i]` of the mission is vehicle i + 1.
    pub vehicle: usize,
    /// The start delay the deconfliction gave it, s.
    pub delay_s: f64,
    #[serde(flatten)]
    pub metrics: Metrics,
}

/// `fly --json` of a swarm: the aggregate, then `vehicles`.
#[derive(Debug, Clone, Serialize)]
pub struct SwarmMetrics {
    pub mission: String,
    /// Every vehicle reached its goal.
    pub reached_goal: bool,
    /// Any vehicle touched a block, or two vehicles touched (`vehicle_contact`).
    pub collided: bool,
    /// Two vehicles came closer than [`fswarm::CONTACT_M`] (downwash-aware, truth).
    pub vehicle_contact: bool,
    /// The mission's required separation, m.
    pub separation_m: f64,
    /// The closest two vehicles came (downwash-aware, truth, every control tick; null for one
    /// vehicle), and which and when.
    pub min_separation_m: f64,
    pub min_separation_vehicles: Option<[usize; 2]>,
    pub min_separation_time_s: Option<f64>,
    /// `min_separation_m` < `separation_m`.
    pub separation_violated: bool,
    /// The smallest of the vehicles' clearances.
    pub min_clearance_m: f64,
    /// RMS of every vehicle's tracking error (all their ticks together) and the largest.
    pub rms_error_m: f64,
    pub max_error_m: f64,
    /// The last vehicle's flight time.
    pub flight_time_s: f64,
    /// The planned paths' lengths, summed.
    pub path_length_m: f64,
    /// The swarm's planning (grid, deconfliction, smoothing, retiming and checks).
    pub planning_ms: f64,
    /// Always `null`: a swarm's trajectories are fitted inside its planning (`planning_ms`).
    pub trajectory_ms: Option<f64>,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub real_time_factor: f64,
    /// `collision` when two vehicles touched, else the first vehicle's ending that is not
    /// `reached_goal` (a vehicle's own block contact is its `collision`), else `reached_goal`.
    pub ending: Ending,
    pub profile: String,
    /// The common factor the plan's time axis was scaled by to meet the profile's limits.
    pub time_scale: f64,
    /// The deconfliction (`prioritized`, `cbs`).
    pub method: String,
    pub vehicles: Vec<VehicleMetrics>,
}

/// A planned and flown swarm.
pub struct FlownSwarm {
    pub plan: SwarmPlan,
    pub preps: Vec<Prepared>,
    pub flight: SwarmFlight,
    pub metrics: SwarmMetrics,
}

/// Plan and fly `mission`'s swarm under `cfg`, each vehicle on its own in-process SITL harness
/// (the `--sim` options of `a`, each vehicle's fault and noise seed offset by its index),
/// and score it. A plan that fails its checks is bad input (exit 2), never flown.
pub fn fly_swarm_mission(
    mission: &Mission,
    cfg: &FlyConfig,
    a: &FlyArgs,
) -> Result<FlownSwarm, CliError> {
    fly_swarm_viewed(mission, cfg, a, None)
}

/// [`fly_swarm_mission`], shown live on `live` if given (every vehicle's ticks handed to the
/// view thread through one bounded queue, never waited for), and paced to the wall clock
/// with `a.realtime` (each vehicle's link, so the lockstep world keeps to real time).
pub fn fly_swarm_viewed(
    mission: &Mission,
    cfg: &FlyConfig,
    a: &FlyArgs,
    live: Option<&crate::view::live::LiveView>,
) -> Result<FlownSwarm, CliError> {
    if mission.discovers() {
        return Err(CliError::bad(format!(
            "{}: a swarm flies a known map (no \"map_known\": false, unknown or dynamic blocks)",
            mission.source.display()
        )));
    }
    let t0 = std::time::Instant::now();
    let plan = crate::swarm::plan_for_flight(mission, cfg)
        .map_err(|e| CliError::bad(format!("{}: {e}", mission.source.display())))?;
    let planning_ms = t0.elapsed().as_secs_f64() * 1e3;
    let preps = fswarm::prepared_vehicles(mission, &plan, cfg);
    let mut links: Vec<Box<dyn VehicleLink>> = Vec::with_capacity(preps.len());
    for (i, p) in preps.iter().enumerate() {
        let mut harness = a.sim.harness(cfg.control_period())?;
        harness.seed = harness.seed.wrapping_add(i as u64);
        let sc = sitl_config_for(&p.mission, cfg, harness, false);
        let v = InProcessVehicle::from_config(&sc).map_err(CliError::BadInput)?;
        links.push(if a.realtime {
            Box::new(crate::vehicle::paced::Paced::new(v))
        } else {
            Box::new(v)
        });
    }
    let feed = live.map(|v| crate::view::live::FlightFeed::start_swarm(v, &preps, &cfg.vehicle));
    let observers = feed.as_ref().map(|f| f.observers()).unwrap_or_default();
    let wall = std::time::Instant::now();
    let flight = fswarm::fly_swarm_observed(&preps, &mut links, cfg, &observers);
    let wall_time_s = wall.elapsed().as_secs_f64();
    if let Some(f) = feed {
        let dropped = f.finish();
        if dropped > 0 {
            tracing::warn!("live view: {dropped} ticks dropped (the view thread fell behind)");
        }
    }
    let flight = flight.map_err(CliError::Failed)?;
    let metrics = swarm_metrics(
        mission,
        cfg,
        &plan,
        &preps,
        &flight,
        planning_ms,
        wall_time_s,
    );
    Ok(FlownSwarm {
        plan,
        preps,
        flight,
        metrics,
    })
}

/// The aggregate and per-vehicle figures of a flown swarm (each vehicle by
/// [`flight::metrics`], on the truth).
pub fn swarm_metrics(
    mission: &Mission,
    cfg: &FlyConfig,
    plan: &SwarmPlan,
    preps: &[Prepared],
    flight: &SwarmFlight,
    planning_ms: f64,
    wall_time_s: f64,
) -> SwarmMetrics {
    let vehicles: Vec<VehicleMetrics> = preps
        .iter()
        .zip(&flight.flights)
        .zip(&plan.vehicles)
        .enumerate()
        .map(|(i, ((p, f), v))| {
            let mut m = flight::metrics(p, f);
            m.wall_time_s = wall_time_s;
            m.real_time_factor = rtf(m.sim_time_s, wall_time_s);
            VehicleMetrics {
                vehicle: i + 1,
                delay_s: v.delay_s,
                metrics: m,
            }
        })
        .collect();
    // RMS over all vehicles' ticks: each vehicle's squared RMS weighted by its tick count
    // within its reference (the ticks flight::metrics averaged over).
    let (mut sq, mut n) = (0.0, 0usize);
    for (v, (p, f)) in vehicles.iter().zip(preps.iter().zip(&flight.flights)) {
        let t_end = f.reference_end(p);
        let k = f.ticks.iter().filter(|t| t.t <= t_end + 1e-9).count();
        sq += v.metrics.rms_error_m.powi(2) * k as f64;
        n += k;
    }
    let all = |f: fn(&Metrics) -> bool| vehicles.iter().all(|v| f(&v.metrics));
    let fold = |f: fn(&Metrics) -> f64, init: f64, g: fn(f64, f64) -> f64| {
        vehicles.iter().map(|v| f(&v.metrics)).fold(init, g)
    };
    let contact = flight.vehicle_contact();
    let min_sep = flight.min_separation();
    let sim_time = fold(|m| m.sim_time_s, 0.0, f64::max);
    SwarmMetrics {
        mission: mission.name.clone(),
        reached_goal: all(|m| m.reached_goal),
        collided: contact || !all(|m| !m.collided),
        vehicle_contact: contact,
        separation_m: mission.separation_m,
        min_separation_m: min_sep,
        min_separation_vehicles: flight.closest.map(|c| [c.pair.0 + 1, c.pair.1 + 1]),
        min_separation_time_s: flight.closest.map(|c| c.time),
        separation_violated: min_sep < mission.separation_m,
        min_clearance_m: fold(|m| m.min_clearance_m, f64::INFINITY, f64::min),
        rms_error_m: if n > 0 { (sq / n as f64).sqrt() } else { 0.0 },
        max_error_m: fold(|m| m.max_error_m, 0.0, f64::max),
        flight_time_s: fold(|m| m.flight_time_s, 0.0, f64::max),
        path_length_m: fold(|m| m.path_length_m, 0.0, |a, b| a + b),
        planning_ms,
        trajectory_ms: None,
        sim_time_s: sim_time,
        wall_time_s,
        real_time_factor: rtf(sim_time, wall_time_s),
        ending: if contact {
            Ending::Collision
        } else {
            vehicles
                .iter()
                .map(|v| v.metrics.ending)
                .find(|e| *e != Ending::ReachedGoal)
                .unwrap_or(Ending::ReachedGoal)
        },
        profile: cfg.profile_name(),
        time_scale: plan.time_scale,
        method: plan.method.name().into(),
        vehicles,
    }
}

fn rtf(sim: f64, wall: f64) -> f64 {
    if wall > 0.0 {
        sim / wall
    } else {
        f64::INFINITY
    }
}

impl SwarmMetrics {
    /// Exit 0: every vehicle reached its goal, nothing touched, the separation held.
    pub fn ok(&self) -> bool {
        self.reached_goal && !self.collided && !self.separation_violated
    }
}

/// `quadpilot fly SWARM.json` (always in process, in lockstep; `--realtime` paces it), shown
/// live on `live` (`--view`) if given.
pub fn fly(
    a: &FlyArgs,
    mission: Mission,
    mut cfg: FlyConfig,
    live: Option<&crate::view::live::LiveView>,
) -> CliResult {
    if a.sitl.is_some() {
        return Err(CliError::bad(format!(
            "{}: a swarm flies in process (no --sitl)",
            mission.source.display()
        )));
    }
    let a = &as_flown(a, &mut cfg);
    let flown = fly_swarm_viewed(&mission, &cfg, a, live)?;
    let m = &flown.metrics;
    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        let summary = serde_json::to_string_pretty(m).expect("metrics serialise");
        std::fs::write(dir.join("summary.json"), summary + "\n")
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", dir.display())))?;
        let opts = crate::report::ReportOptions {
            vehicle: cfg.vehicle.clone(),
            quiet: a.json,
        };
        crate::report::write_swarm_report(
            dir,
            &format!("{} ({} vehicles)", mission.name, flown.preps.len()),
            &flown.preps,
            &flown.flight.flights,
            &opts,
        )
        .map_err(CliError::Failed)?;
    }
    if a.json {
        outln!("{}", serde_json::to_string(m).expect("metrics serialise"));
    } else {
        print_summary(m, mission.robot_radius);
    }
    Ok(if m.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// The human summary of a swarm flight.
pub fn print_summary(m: &SwarmMetrics, robot_radius: f64) {
    let reached = m.vehicles.iter().filter(|v| v.metrics.reached_goal).count();
    let mut verdict = if m.reached_goal {
        format!("all {} vehicles reached their goals", m.vehicles.len())
    } else {
        format!(
            "{reached} of {} vehicles reached their goals ({:?})",
            m.vehicles.len(),
            m.ending
        )
    };
    verdict += match (m.collided, m.vehicle_contact) {
        (false, _) => ", no collision",
        (true, true) => ", VEHICLES TOUCHED",
        (true, false) => ", COLLIDED with a block",
    };
    if m.separation_violated {
        verdict += ", SEPARATION VIOLATED";
    }
    outln!("{}: {verdict}", m.mission);
    match (m.min_separation_m.is_finite(), m.min_separation_vehicles) {
        (true, Some([a, b])) => outln!(
            "  min separation {:.3} m (vehicles {a} and {b} at {:.2} s; required {} m, downwash-aware, truth, every tick)",
            m.min_separation_m,
            m.min_separation_time_s.unwrap_or(0.0),
            m.separation_m
        ),
        _ => outln!("  one vehicle: no separation"),
    }
    outln!(
        "  {} plan, timing {:.2}× the grid's for the {} profile; planning {:.1} ms; {:.2} s simulated in {:.2} s wall ({:.0}× real time)",
        m.method,
        m.time_scale,
        m.profile,
        m.planning_ms,
        m.sim_time_s,
        m.wall_time_s,
        m.real_time_factor
    );
    for v in &m.vehicles {
        let x = &v.metrics;
        outln!(
            "  vehicle {}: {}{}, flight time {:.2} s{}, tracking RMS {:.2} cm, max {:.2} cm, min clearance {:.3} m (robot radius {robot_radius} m)",
            v.vehicle,
            if x.reached_goal { "reached" } else { "did NOT reach" },
            if x.collided { ", COLLIDED" } else { "" },
            x.flight_time_s,
            if v.delay_s > 0.0 { format!(" (start delayed {:.2} s)", v.delay_s) } else { String::new() },
            x.rms_error_m * 100.0,
            x.max_error_m * 100.0,
            x.min_clearance_m
        );
    }
}

/// Load, configure and fly a swarm mission as `fly` does (the vehicle file's lab realism, the
/// known latency) and score it: `batch`'s run of a swarm.
pub fn fly_scored(a: &FlyArgs) -> Result<SwarmMetrics, CliError> {
    let (mission, mut cfg) = a.common.load_any(&a.mission)?;
    if !mission.is_swarm() {
        return Err(CliError::bad(format!(
            "{}: not a swarm mission",
            mission.source.display()
        )));
    }
    let a = as_flown(a, &mut cfg);
    Ok(fly_swarm_mission(&mission, &cfg, &a)?.metrics)
}

/// `a` and `cfg` as `fly` flies them: the vehicle file's lab realism, the known latency.
fn as_flown(a: &FlyArgs, cfg: &mut FlyConfig) -> FlyArgs {
    let mut a = a.clone();
    a.sim = a.sim.with_vehicle_realism(&cfg.vehicle);
    if !a.no_latency_compensation {
        cfg.latency = a.sim.known_latency();
    }
    a
}
