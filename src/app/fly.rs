//! `quadpilot fly MISSION.json`: plan and fly one mission, print the DESIGN §5 summary (or its
//! JSON), and with `--out` write `summary.json` and the flight report. Exit 0 when the goal was
//! reached without collision, 1 when the flight failed, 2 for bad input.

use super::orchestrate::fly_prepared_with;
use super::{ensure_dir, CliError, CliResult, CommonArgs, SimArgs};
use crate::flight::{self, Metrics};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// `quadpilot fly` options.
#[derive(Args, Debug, Clone)]
pub struct FlyArgs {
    /// The mission file (JSON world format with start and goal).
    pub mission: PathBuf,
    /// Print one JSON object (DESIGN §5 fields) instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// Write plots, logs and summary.json into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Pace the simulation to the wall clock (for a human watching in a GCS).
    #[arg(long)]
    pub realtime: bool,
    /// Fly the SITL in this process instead of over MAVLink UDP.
    #[arg(long)]
    pub in_process: bool,
    /// Connect to an already-running SITL at this address instead of starting one.
    #[arg(long)]
    pub sitl: Option<String>,
    /// Do not predict over the known mocap and radio latencies (see the seed's lesson 1).
    #[arg(long)]
    pub no_latency_compensation: bool,
    /// Pin the SITL thread and the autopilot thread to two different CPUs for a lockstep UDP
    /// flight against a SITL started here. Off by default: on a 2-vCPU VM it removed the
    /// context switches but not the time (and twice made a run much slower); it may help on
    /// bare metal.
    #[arg(long)]
    pub pin_cpus: bool,
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// `quadpilot fly` as the command line has it: [`FlyArgs`] and the live view.
#[derive(Args, Debug, Clone)]
pub struct FlyCommand {
    #[command(flatten)]
    pub fly: FlyArgs,
    /// Serve a live 3D view to Foxglove (Open connection → Foxglove WebSocket) at ADDR
    /// (`--view` alone: 127.0.0.1:8765; port 0: any free port), and pace the flight to the wall
    /// clock as `--realtime` does.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, require_equals = true,
          default_missing_value = crate::view::live::DEFAULT_ADDR)]
    pub view: Option<String>,
}

/// `quadpilot fly [--view]`.
pub fn fly_command(c: &FlyCommand) -> CliResult {
    let Some(addr) = &c.view else {
        return fly(&c.fly);
    };
    // Bad input is refused before the view binds its port.
    let (mission, _) = c.fly.common.load_any(&c.fly.mission)?;
    if mission.is_swarm() && c.fly.sitl.is_some() {
        return Err(CliError::bad(format!(
            "{}: a swarm flies in process (no --sitl)",
            mission.source.display()
        )));
    }
    let live = crate::view::live::LiveView::start(addr, "quadpilot fly").map_err(CliError::bad)?;
    live.announce();
    let mut a = c.fly.clone();
    a.realtime = true;
    let r = fly_viewed(&a, Some(&live));
    live.stop();
    r
}

/// `quadpilot fly`.
pub fn fly(a: &FlyArgs) -> CliResult {
    fly_viewed(a, None)
}

/// `quadpilot fly`, shown live on `live` if given.
fn fly_viewed(a: &FlyArgs, live: Option<&crate::view::live::LiveView>) -> CliResult {
    let (mission, mut cfg) = a.common.load_any(&a.mission)?;
    if mission.is_swarm() {
        // One server, every vehicle under its own prefix (`/vehicle/N`).
        return super::swarm::fly(a, mission, cfg, live);
    }
    let mut a = a.clone();
    a.sim = a.sim.with_vehicle_realism(&cfg.vehicle);
    let a = &a;
    if !a.no_latency_compensation {
        cfg.latency = a.sim.known_latency();
    }
    let prep = flight::prepare(&mission, &cfg)?;
    let feed = live.map(|v| crate::view::live::FlightFeed::start(v, &prep, &cfg.vehicle));
    cfg.observer = feed.as_ref().map(|f| f.observer());
    // flight.mcap shows a replanning flight's learned map and repairs as they happened.
    cfg.record_scene = a.out.is_some();
    // A single lockstep flight: its two threads on two CPUs (see `fly_prepared_with`).
    let flight = fly_prepared_with(&prep, &cfg, a, a.pin_cpus);
    if let Some(f) = feed {
        let dropped = f.finish();
        if dropped > 0 {
            tracing::warn!("live view: {dropped} ticks dropped (the view thread fell behind)");
        }
    }
    let flight = flight?;
    let m = flight::metrics(&prep, &flight);
    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        let summary = serde_json::to_string_pretty(&m).expect("metrics serialise");
        std::fs::write(dir.join("summary.json"), summary + "\n")
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", dir.display())))?;
        let opts = crate::report::ReportOptions {
            vehicle: cfg.vehicle.clone(),
            quiet: a.json,
        };
        crate::report::write_flight_report(dir, &prep, &flight, &m, &opts)
            .map_err(CliError::Failed)?;
    }
    if a.json {
        outln!("{}", serde_json::to_string(&m).expect("metrics serialise"));
    } else {
        print_summary(&m, mission.robot_radius);
    }
    Ok(if m.reached_goal && !m.collided {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// Print the human summary of a flight.
pub fn print_summary(m: &Metrics, robot_radius: f64) {
    let verdict = match (m.reached_goal, m.collided) {
        (true, false) => "reached the goal, no collision".to_string(),
        (true, true) => "reached the goal but COLLIDED".to_string(),
        (false, true) => "did NOT reach the goal, COLLIDED".to_string(),
        (false, false) => format!("did NOT reach the goal ({:?})", m.ending),
    };
    outln!("{}: {verdict}", m.mission);
    if let Some(why) = &m.failsafe_reason {
        outln!("  failsafe: {why}");
    }
    outln!(
        "  path {:.2} m planned, {:.2} m flown, flight time {:.2} s",
        m.path_length_m,
        m.flown_path_m,
        m.flight_time_s
    );
    outln!(
        "  tracking error RMS {:.2} cm, max {:.2} cm; min clearance {:.3} m (robot radius {robot_radius} m)",
        m.rms_error_m * 100.0,
        m.max_error_m * 100.0,
        m.min_clearance_m
    );
    outln!(
        "  planning {:.2} ms, trajectory {:.3} ms; {:.2} s simulated in {:.3} s wall ({:.0}× real time); saturated {:.1} % of ticks",
        m.planning_ms,
        m.trajectory_ms,
        m.sim_time_s,
        m.wall_time_s,
        m.real_time_factor,
        m.saturated_fraction * 100.0
    );
}
