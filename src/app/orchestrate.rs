//! SITL orchestration for `fly` and `batch`: choose the vehicle a flight runs on (in process,
//! a SITL spawned here on loopback, or an external SITL at `--sitl ADDR`), connect to it, fly a
//! prepared mission, and attach the spawned SITL's ground truth to the flight. The flight
//! itself is [`crate::flight::fly`]; this is the part of `fly` that owns processes and sockets.

use super::{parse_udp_addr, CliError, FlyArgs};
use crate::flight::{self, FlyConfig};
use crate::mission::Mission;
use crate::vehicle::in_process::InProcessVehicle;
use crate::vehicle::paced::Paced;
use crate::vehicle::udp::{UdpVehicle, UdpVehicleConfig};

/// The SITL configuration `fly` starts for a mission: at rest at the start point, in the air.
pub fn sitl_config_for(
    mission: &Mission,
    cfg: &FlyConfig,
    harness: qp_sitl::harness::HarnessConfig,
    realtime: bool,
) -> qp_sitl::link::SitlConfig {
    use qp_sitl::link::Pacing;
    let mut sc = truth_sitl_config(
        mission,
        &cfg.vehicle,
        qp_wire::VehicleState::at_rest(mission.start),
    );
    sc.start_in_air = true;
    sc.harness = harness;
    if realtime {
        sc.pacing = Pacing::RealTime;
    }
    sc
}

/// The SITL of a mission as the truth, for `fly` and `serve` alike: the vehicle at `state` on
/// loopback (an ephemeral port), the floor at the map's, the truth's blocks to stand on, and —
/// when the mission discovers its map — the range sensor on against the true obstacles (the
/// map's blocks, those the map lacks, those that come and go at their simulated times, counted
/// from the SITL's start), with the mission's `"sensor"` over the vehicle file's.
pub fn truth_sitl_config(
    mission: &Mission,
    vehicle: &qp_sitl::params::VehicleParams,
    state: qp_wire::VehicleState,
) -> qp_sitl::link::SitlConfig {
    let mut sc = qp_sitl::link::SitlConfig::new(vehicle.clone(), state);
    // An ephemeral port: several `fly` runs (e.g. `batch`, tests) can run side by side.
    sc.bind = "127.0.0.1:0".parse().expect("literal address");
    sc.ground_height = Some(mission.world.bounds.min.z);
    sc.platforms = mission.truth_world().platforms();
    if mission.discovers() {
        // The autopilot learns its map from the range sensor: the SITL simulates it against
        // the truth (the map's blocks, those the map lacks, those that come and go).
        sc.params.range_sensor.enabled = true;
        sc.obstacles = mission.true_obstacles();
    }
    // The mission's `"sensor"` over the vehicle file's (the flags are applied by the caller).
    mission.sensor.apply(&mut sc.params.range_sensor);
    sc
}

/// Fly a prepared mission on the vehicle these options choose (in-process, a SITL started
/// here on loopback, or an external SITL) and return the flight.
pub fn fly_prepared(
    prep: &flight::Prepared,
    cfg: &FlyConfig,
    a: &FlyArgs,
) -> Result<flight::Flight, CliError> {
    fly_prepared_with(prep, cfg, a, false)
}

/// [`fly_prepared`]; with `pin`, a lockstep flight against a SITL started here puts the SITL
/// thread and the autopilot's flight loop on two different CPUs, if at least two are allowed:
/// the flight loop then runs on a thread of its own, pinned, so this thread keeps every CPU
/// (what follows — metrics, report, any thread pool started later — runs anywhere). Only for a
/// single flight (`fly`): runs side by side (`batch`) must stay free to spread.
pub(super) fn fly_prepared_with(
    prep: &flight::Prepared,
    cfg: &FlyConfig,
    a: &FlyArgs,
    pin: bool,
) -> Result<flight::Flight, CliError> {
    let harness = a.sim.harness(cfg.control_period())?;
    let mut sc = sitl_config_for(&prep.mission, cfg, harness, a.realtime);
    a.sim
        .range_sensor(&mut sc.params, &Default::default(), false)?;
    let failed = |e: anyhow::Error| CliError::Failed(e);
    if a.in_process {
        let mut v = InProcessVehicle::from_config(&sc).map_err(CliError::BadInput)?;
        return if a.realtime {
            flight::fly(prep, &mut Paced::new(v), cfg).map_err(failed)
        } else {
            flight::fly(prep, &mut v, cfg).map_err(failed)
        };
    }
    if let Some(addr) = &a.sitl {
        let addr = parse_udp_addr(addr)?;
        let v = UdpVehicle::connect(addr, UdpVehicleConfig::for_vehicle(&cfg.vehicle))
            .map_err(failed)?;
        return fly_udp(prep, cfg, a, v).map_err(failed);
    }
    fly_spawned(prep, cfg, a, sc, pin)
}

/// Fly over a connected UDP link; with `--out`, keep the real bytes of the vehicle link as a
/// telemetry log (`vehicle_wire.tlog`).
fn fly_udp(
    prep: &flight::Prepared,
    cfg: &FlyConfig,
    a: &FlyArgs,
    mut v: UdpVehicle,
) -> anyhow::Result<flight::Flight> {
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)?;
        v.record_tlog(crate::tlog::TlogWriter::create(
            dir.join("vehicle_wire.tlog"),
        )?);
    }
    let f = flight::fly(prep, &mut v, cfg)?;
    v.finish_tlog()?;
    Ok(f)
}

/// Spawn a SITL for this flight on loopback, fly against it, stop it and attach its truth.
fn fly_spawned(
    prep: &flight::Prepared,
    cfg: &FlyConfig,
    a: &FlyArgs,
    mut sc: qp_sitl::link::SitlConfig,
    pin: bool,
) -> Result<flight::Flight, CliError> {
    let failed = |e: anyhow::Error| CliError::Failed(e);
    sc.record_truth = true;
    if let qp_sitl::link::Pacing::Lockstep { grace } = &mut sc.pacing {
        // This SITL serves the autopilot in this very process, so a setpoint later than the
        // default 0.5 s grace is not a lost autopilot (one that fails ends the flight, and
        // stops this SITL, below) but the machine stalling us: a loaded CI box, a busy laptop.
        // Free-running then would fly the vehicle in real time against a stalled autopilot and
        // make the flight depend on the load; waiting keeps a lockstep `fly` (and `batch`) a
        // pure function of its inputs. Still finite, so a real hang ends in a free run and the
        // vehicle's watchdog. An external SITL (`--sitl`) keeps its own grace.
        *grace = (*grace).max(std::time::Duration::from_secs(10));
    }
    let cpus = if pin && !a.realtime {
        qp_wire::affinity::allowed_cpus()
    } else {
        Vec::new()
    };
    let pinned = cpus.len() >= 2;
    if pinned {
        sc.pin_cpu = Some(cpus[1]);
    }
    let handle = qp_sitl::link::spawn_sitl(sc).map_err(|e| failed(e.into()))?;
    let sitl_addr = handle.local_addr();
    let fly_here = || {
        UdpVehicle::connect(sitl_addr, UdpVehicleConfig::for_vehicle(&cfg.vehicle))
            .and_then(|v| fly_udp(prep, cfg, a, v))
    };
    // Pinned: the flight loop runs on a thread of its own on the other CPU, so this thread is
    // never pinned (nothing to restore for what follows).
    let result = if pinned {
        qp_wire::affinity::run_pinned("qp-flight", cpus[0], fly_here)
            .map_err(anyhow::Error::from)
            .and_then(|r| r)
    } else {
        fly_here()
    };
    let report = handle.stop();
    let mut flight = result.map_err(failed)?;
    match report {
        Ok(r) => {
            flight.attach_truth(&r.truth_log);
            for t in &r.status_texts {
                tracing::info!("SITL: {t}");
            }
            tracing::debug!(
                "SITL: {} ticks, {:.2} s simulated, counters {:?}",
                r.ticks,
                r.sim_time.secs(),
                r.counters
            );
        }
        Err(e) => tracing::warn!("SITL ended with an error: {e}"),
    }
    Ok(flight)
}
