//! `quadpilot sitl`: the CrazyFlie SITL alone as a MAVLink vehicle on UDP (127.0.0.1:14560 by
//! default), for a `fly --sitl` or `serve --sitl` in another process, until Ctrl-C. With
//! `--mission` it starts where that mission starts — landed on the surface below the start (as
//! `serve` expects) or in the air at it (`--in-air`, as `fly` expects) — with the map's floor and
//! block tops as its ground.

use super::{load_vehicle, parse_udp_addr, parse_vec3, signal, CliError, CliResult, SimArgs};
use crate::mission;
use clap::Args;
use nalgebra::Vector3;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// `quadpilot sitl` options.
#[derive(Args, Debug, Clone)]
pub struct SitlArgs {
    /// Address to listen on.
    #[arg(long, default_value = qp_sitl::link::DEFAULT_SITL_ADDR)]
    pub bind: String,
    /// Vehicle preset or file.
    #[arg(long, default_value = "crazyflie")]
    pub vehicle: String,
    /// Start at this mission's start point (floor at its lowest bound).
    #[arg(long)]
    pub mission: Option<PathBuf>,
    /// Start position x,y,z (ENU, m) when no mission is given.
    #[arg(long, value_parser = parse_vec3, default_value = "0,0,0")]
    pub start: Vector3<f64>,
    /// Start airborne at rest with rotors at hover (the `fly` convention) instead of landed.
    #[arg(long)]
    pub in_air: bool,
    /// Pace to the wall clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Control period the lockstep tick follows, Hz.
    #[arg(long, default_value_t = 100.0)]
    pub control_rate: f64,
    /// Simulate the range sensor (against the mission's truth, with `--mission`), for a
    /// `fly --unknown-map --sitl ADDR` in another process; on by itself for a mission that
    /// discovers its map (`"map_known": false`, unknown or dynamic blocks).
    #[arg(long)]
    pub sensor: bool,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// `quadpilot sitl`: run the vehicle alone until Ctrl-C.
pub fn sitl(a: &SitlArgs) -> CliResult {
    use qp_sitl::link::{run_sitl, Pacing, SitlConfig};
    let params = load_vehicle(&a.vehicle)?;
    let mut params = params;
    let mut obstacles = Vec::new();
    let (start, ground, platforms) = match &a.mission {
        Some(p) => {
            let m = mission::load(p)?;
            super::refuse_swarm(&m)?;
            a.sim
                .range_sensor(&mut params, &m.sensor, a.sensor || m.discovers())?;
            obstacles = m.true_obstacles();
            // Landed on the surface below the start (as `serve` expects), or at the start in
            // the air (as `fly` expects); the map's floor and block tops are the ground.
            let start = if a.in_air {
                m.start
            } else {
                Vector3::new(m.start.x, m.start.y, m.world.surface_below(&m.start))
            };
            (start, Some(m.world.bounds.min.z), m.world.platforms())
        }
        None => {
            a.sim
                .range_sensor(&mut params, &Default::default(), a.sensor)?;
            (a.start, None, Vec::new())
        }
    };
    if !(a.control_rate.is_finite() && a.control_rate > 0.0) {
        return Err(CliError::bad("--control-rate must be positive"));
    }
    let mut sc = SitlConfig::new(params, qp_wire::VehicleState::at_rest(start));
    sc.bind = parse_udp_addr(&a.bind)?;
    sc.start_in_air = a.in_air;
    sc.ground_height = ground.or(Some(start.z.min(0.0)));
    sc.platforms = platforms;
    sc.obstacles = obstacles;
    sc.harness = a
        .sim
        .with_vehicle_realism(&sc.params)
        .harness(1.0 / a.control_rate)?;
    if a.realtime {
        sc.pacing = Pacing::RealTime;
    }
    let stop = Arc::new(AtomicBool::new(false));
    signal::stop_on_signal(&stop);
    eprintln!("SITL listening on {} (Ctrl-C to stop)", sc.bind);
    let report = run_sitl(sc, stop).map_err(|e| CliError::Failed(e.into()))?;
    eprintln!(
        "SITL stopped: {} ticks, {:.1} s simulated; dropped/clamped {:?}",
        report.ticks,
        report.sim_time.secs(),
        report.counters
    );
    Ok(ExitCode::SUCCESS)
}
