//! `quadpilot step --axis z --size 0.5`: the seed's Lab-1 step test (see
//! [`crate::step_response`]) on the SITL, in process or over UDP (`--udp`), printed beside the
//! seed's Table I (or as JSON), with `--out` the picture and the CSV.

use super::{ensure_dir, gains_from, load_vehicle, parse_vec3, CliError, CliResult, SimArgs};
use crate::control::{ControllerKind, VehicleBelief};
use crate::report::plot;
use crate::step_response::{
    fly_step, format_time, seed_table, write_csv, Axis, SeedRow, StepConfig, StepFigure,
    StepMetrics, StepRecord,
};
use crate::vehicle::in_process::InProcessVehicle;
use crate::vehicle::udp::{UdpVehicle, UdpVehicleConfig};
use clap::Args;
use nalgebra::Vector3;
use qp_sitl::params::VehicleParams;
use qp_wire::VehicleState;
use std::path::PathBuf;
use std::process::ExitCode;

/// `quadpilot step` options.
#[derive(Args, Debug, Clone)]
pub struct StepArgs {
    /// Axis to step along (ENU).
    #[arg(long, value_enum, default_value = "z")]
    pub axis: Axis,
    /// Step size, m (negative steps down/back).
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub size: f64,
    /// Hover point x,y,z (ENU, m) the step starts from.
    #[arg(long, value_parser = parse_vec3, default_value = "0,0,1")]
    pub at: Vector3<f64>,
    /// Hover this long before the step, s.
    #[arg(long, default_value_t = 1.0)]
    pub settle: f64,
    /// Record this long after the step, s (the final value is the mean of the last 10 %).
    #[arg(long, default_value_t = 8.0)]
    pub duration: f64,
    /// Fly over MAVLink UDP (a SITL started on loopback) instead of in this process.
    #[arg(long)]
    pub udp: bool,
    /// Write step_<axis>.png/.svg and step_<axis>.csv into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Vehicle preset (`crazyflie`, `flightsim`) or a vehicle JSON file.
    #[arg(long, default_value = "crazyflie")]
    pub vehicle: String,
    /// Position controller: se3 (default), pid, mellinger, indi.
    #[arg(long, default_value_t = ControllerKind::Se3)]
    pub controller: ControllerKind,
    /// Controller gain preset (SE(3)): tuned (default), seed, aggressive.
    #[arg(long, default_value = "tuned")]
    pub gains: String,
    /// Override K_p as x,y,z (1/s²).
    #[arg(long, value_parser = parse_vec3)]
    pub kp: Option<Vector3<f64>>,
    /// Override K_d as x,y,z (1/s).
    #[arg(long, value_parser = parse_vec3)]
    pub kd: Option<Vector3<f64>>,
    /// Override K_i as x,y,z (1/s³); 0 disables the integrator.
    #[arg(long, value_parser = parse_vec3)]
    pub ki: Option<Vector3<f64>>,
    /// Do not predict over the known mocap and radio latencies.
    #[arg(long)]
    pub no_latency_compensation: bool,
    #[command(flatten)]
    pub sim: SimArgs,
}

impl StepArgs {
    fn check(&self) -> Result<(), CliError> {
        for (name, v, min) in [
            ("--settle", self.settle, 0.0),
            ("--duration", self.duration, 0.1),
        ] {
            if !(v.is_finite() && v >= min) {
                return Err(CliError::bad(format!(
                    "{name} must be a number ≥ {min}, got {v}"
                )));
            }
        }
        if !(self.size.is_finite() && self.size != 0.0 && self.size.abs() <= 5.0) {
            return Err(CliError::bad(format!(
                "--size must be a non-zero step of at most 5 m, got {}",
                self.size
            )));
        }
        Ok(())
    }
}

/// A step flown: what it flew, on which vehicle, the recording and its figures.
#[derive(Debug, Clone)]
pub struct Measured {
    pub cfg: StepConfig,
    pub vehicle: VehicleParams,
    pub rec: StepRecord,
    pub metrics: StepMetrics,
}

/// Fly the step these options describe (in process, or over UDP with `--udp`) and measure it:
/// `step`'s flight, also `compare`'s step cases.
pub fn measure(a: &StepArgs, quiet: bool) -> Result<Measured, CliError> {
    a.check()?;
    let vehicle = load_vehicle(&a.vehicle)?;
    // As `fly` does: the vehicle file's lab (latencies, noise, wind) where no flag says.
    let mut a = a.clone();
    a.sim = a.sim.with_vehicle_realism(&vehicle);
    let a = &a;
    let gains = gains_from(Some(&a.gains), a.kp, a.kd, a.ki)?;
    let control_period = 0.01;
    let latency = if a.no_latency_compensation {
        (0.0, 0.0)
    } else {
        let l = a.sim.known_latency();
        (l.mocap + l.radio, l.radio)
    };
    let cfg = StepConfig {
        axis: a.axis,
        size: a.size,
        at: a.at,
        settle: a.settle,
        duration: a.duration,
        controller: a.controller,
        gains,
        controller_gains: vehicle.controllers,
        belief: VehicleBelief::from_params(&vehicle),
        control_period,
        latency,
    };
    let harness = a.sim.harness(control_period)?;
    let mut sc = qp_sitl::link::SitlConfig::new(vehicle.clone(), VehicleState::at_rest(a.at));
    sc.bind = "127.0.0.1:0".parse().expect("literal address");
    sc.start_in_air = true;
    sc.ground_height = Some((a.at.z - 1.0).min(0.0).min(a.at.z + a.size - 1.0));
    sc.harness = harness;
    let rec = if a.udp {
        fly_udp(sc, &cfg, quiet)?
    } else {
        let mut v = InProcessVehicle::from_config(&sc).map_err(CliError::BadInput)?;
        fly_step(&mut v, &cfg, quiet).map_err(CliError::Failed)?
    };
    let metrics = rec.metrics(&cfg);
    Ok(Measured {
        cfg,
        vehicle,
        rec,
        metrics,
    })
}

/// `quadpilot step`.
pub fn run(a: &StepArgs, quiet: bool) -> CliResult {
    let Measured {
        cfg,
        vehicle,
        rec,
        metrics: m,
    } = measure(a, quiet)?;
    let seed = seed_table(a.axis);
    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        let fig = StepFigure {
            cfg: &cfg,
            rec: &rec,
            metrics: m,
            vehicle: &vehicle,
        };
        let stem = format!("step_{}", a.axis.name());
        plot::render(dir, &stem, &fig).map_err(CliError::Failed)?;
        write_csv(&dir.join(format!("{stem}.csv")), &rec).map_err(CliError::Failed)?;
    }
    if a.json {
        let v = serde_json::json!({
            "axis": a.axis,
            "size_m": a.size,
            "vehicle": vehicle.name,
            "controller": a.controller,
            "gains": cfg.gains,
            "metrics": m,
            "seed_table_i": seed,
            "saturated_fraction": rec.saturated_fraction(),
        });
        outln!("{v}");
    } else {
        print_table(&cfg, &vehicle, &m, &seed, &rec);
    }
    Ok(ExitCode::SUCCESS)
}

/// Fly the step against a SITL spawned on loopback, with the SITL's truth as the response.
fn fly_udp(
    mut sc: qp_sitl::link::SitlConfig,
    cfg: &StepConfig,
    quiet: bool,
) -> Result<StepRecord, CliError> {
    sc.record_truth = true;
    let link_cfg = UdpVehicleConfig::for_vehicle(&sc.params);
    let handle = qp_sitl::link::spawn_sitl(sc).map_err(|e| CliError::Failed(e.into()))?;
    let result = UdpVehicle::connect(handle.local_addr(), link_cfg)
        .and_then(|mut v| fly_step(&mut v, cfg, quiet));
    let report = handle.stop();
    let mut rec = result.map_err(CliError::Failed)?;
    // Positions over the wire are the observation; the SITL's truth log replaces them when the
    // tick times line up.
    if let Ok(r) = report {
        let t0 = r.truth_log.first().map(|s| s.time.secs()).unwrap_or(0.0);
        let by_ms: std::collections::HashMap<u64, Vector3<f64>> = r
            .truth_log
            .iter()
            .map(|s| (((s.time.secs() - t0) * 1000.0).round() as u64, s.position))
            .collect();
        let first = rec.t.first().copied().unwrap_or(0.0);
        for (t, p) in rec.t.iter().zip(rec.position.iter_mut()) {
            if let Some(q) = by_ms.get(&(((t - first) * 1000.0).round() as u64)) {
                *p = *q;
            }
        }
    }
    Ok(rec)
}

/// The human table: this stack's figures beside the seed's Table I.
fn print_table(
    cfg: &StepConfig,
    vehicle: &VehicleParams,
    m: &StepMetrics,
    seed: &SeedRow,
    rec: &StepRecord,
) {
    let g = &cfg.gains;
    let i = cfg.axis.index();
    outln!(
        "step {} {:+.2} m from [{:.2}, {:.2}, {:.2}] on the SITL ({}), gains K_p {:.1} K_d {:.1} K_i {:.1} ({} axis)",
        cfg.axis.name(),
        cfg.size,
        cfg.at.x,
        cfg.at.y,
        cfg.at.z,
        vehicle.name,
        g.kp[i],
        g.kd[i],
        g.ki[i],
        cfg.axis.name()
    );
    let seed_axis = if cfg.axis == Axis::X {
        "y (no x in the seed)"
    } else {
        cfg.axis.name()
    };
    outln!(
        "  {:<30} {:>18}   {:>14}",
        "",
        "this stack",
        format!("seed Table I, {seed_axis}")
    );
    let rows: [(&str, String, String); 5] = [
        (
            "steady-state error",
            format!(
                "{:.3} m ({:.1} %)",
                m.steady_state_error,
                m.steady_state_fraction * 100.0
            ),
            format!("{}", seed.steady_state),
        ),
        (
            "rise time T_R (10–90 %)",
            format_time(m.rise_time_s),
            format!("{} s", seed.rise_time_s),
        ),
        (
            "settling time T_S (2 %)",
            format_time(m.settling_time_s),
            format!("{} s", seed.settling_time_s),
        ),
        (
            "overshoot η",
            format!("{:.3} ({:.1} %)", m.overshoot, m.overshoot * 100.0),
            format!("{}", seed.overshoot),
        ),
        (
            "delay (dead time to 2 %)",
            format_time(m.delay_s),
            format!("{} s", seed.delay_s),
        ),
    ];
    for (name, ours, theirs) in rows {
        outln!("  {name:<30} {ours:>18}   {theirs:>14}");
    }
    outln!(
        "  peak at {:.2} s; command saturated on {:.1} % of {} ticks; seed gains were K_p [1.8, 1.8, 2.5], K_d [4, 4, 3] on hardware",
        m.peak_time_s,
        100.0 * rec.saturated as f64 / rec.t.len().max(1) as f64,
        rec.t.len()
    );
}
