//! `quadpilot step`: the seed's Lab-1 step test on the SITL.
//!
//! The vehicle hovers at rest at a point of an empty world; after `--settle` seconds the position
//! reference jumps by `--size` metres along one axis (a true step: no feed-forward velocity or
//! acceleration), and the response is recorded for `--duration` seconds. [`step_metrics`]
//! computes the figures of the seed's Table I, which are printed beside the seed's own.
//!
//! Definitions (the response `y(t)`, `t` from the step instant, `y0` the reference before the
//! step, `y_ss` the mean of the last 10 % of the window, final change `F = y_ss − y0`):
//! - steady-state error: `|y0 + size − y_ss|` (metres; also as a fraction of the step);
//! - rise time: from the first crossing of `y0 + 0.1 F` to the first of `y0 + 0.9 F`;
//! - settling time: the last time `|y − y_ss|` exceeds `0.02 |F|` (2 % band), from the step;
//! - overshoot: `max(0, (y_peak − y0)/F − 1)`, a fraction;
//! - delay (dead time): the first time the response has moved `0.02 |F|` towards the target.
//!
//! Crossing times are interpolated linearly between samples.

use crate::cli::{self, CliError, CliResult, SimArgs};
use crate::control::{Gains, PositionController, StatePredictor, VehicleBelief};
use crate::report::plot::{self, DrawResult, Figure};
use crate::report::progress;
use crate::trajectory::FlatOutput;
use crate::vehicle::VehicleLink;
use clap::{Args, ValueEnum};
use nalgebra::Vector3;
use plotters::coord::Shift;
use plotters::prelude::*;
use qp_sitl::params::VehicleParams;
use qp_sitl::VehicleState;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;

/// The axis a step is applied on (ENU).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }

    pub fn name(self) -> &'static str {
        ["x", "y", "z"][self.index()]
    }
}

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
    #[arg(long, value_parser = crate::cli::parse_vec3, default_value = "0,0,1")]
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
    /// Controller gain preset: tuned (default), seed, aggressive.
    #[arg(long, default_value = "tuned")]
    pub gains: String,
    /// Override K_p as x,y,z (1/s²).
    #[arg(long, value_parser = crate::cli::parse_vec3)]
    pub kp: Option<Vector3<f64>>,
    /// Override K_d as x,y,z (1/s).
    #[arg(long, value_parser = crate::cli::parse_vec3)]
    pub kd: Option<Vector3<f64>>,
    /// Override K_i as x,y,z (1/s³); 0 disables the integrator.
    #[arg(long, value_parser = crate::cli::parse_vec3)]
    pub ki: Option<Vector3<f64>>,
    /// Do not predict over the known mocap and radio latencies.
    #[arg(long)]
    pub no_latency_compensation: bool,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// The figures of the seed's Table I for one step response (definitions in the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepMetrics {
    /// `|target − y_ss|`, in the response's unit (m).
    pub steady_state_error: f64,
    /// The same as a fraction of the commanded step.
    pub steady_state_fraction: f64,
    /// 10–90 % rise time, s.
    pub rise_time_s: Option<f64>,
    /// 2 % settling time from the step, s (`None`: never settled in the window).
    pub settling_time_s: Option<f64>,
    /// Peak overshoot beyond the final value, fraction.
    pub overshoot: f64,
    /// Dead time until the response first moves 2 %, s.
    pub delay_s: Option<f64>,
    /// Time of the peak, s.
    pub peak_time_s: f64,
    /// The final value `y_ss`.
    pub final_value: f64,
}

/// First time `s` (a normalised response) reaches `level`, interpolated; `None` if it never does.
fn first_crossing(t: &[f64], s: &[f64], level: f64) -> Option<f64> {
    if s.first().is_some_and(|v| *v >= level) {
        return t.first().copied();
    }
    for i in 1..s.len() {
        if s[i] >= level {
            let (a, b) = (s[i - 1], s[i]);
            let f = if b > a { (level - a) / (b - a) } else { 1.0 };
            return Some(t[i - 1] + f * (t[i] - t[i - 1]));
        }
    }
    None
}

/// Step-response figures of `y` sampled at times `t` (seconds from the step instant; only
/// `t ≥ 0` is used), starting from `y0` towards `target`.
pub fn step_metrics(t: &[f64], y: &[f64], y0: f64, target: f64) -> StepMetrics {
    let (t, y): (Vec<f64>, Vec<f64>) = t
        .iter()
        .zip(y)
        .filter(|(t, y)| **t >= 0.0 && y.is_finite())
        .map(|(t, y)| (*t, *y))
        .unzip();
    let n = y.len();
    let tail = (n / 10).max(1).min(n);
    let y_ss = if n == 0 {
        y0
    } else {
        y[n - tail..].iter().sum::<f64>() / tail as f64
    };
    let step = target - y0;
    let sse = (target - y_ss).abs();
    let f = y_ss - y0;
    let none = StepMetrics {
        steady_state_error: sse,
        steady_state_fraction: if step != 0.0 { sse / step.abs() } else { 0.0 },
        rise_time_s: None,
        settling_time_s: None,
        overshoot: 0.0,
        delay_s: None,
        peak_time_s: 0.0,
        final_value: y_ss,
    };
    if n < 2 || f.abs() < 1e-9 {
        return none;
    }
    let s: Vec<f64> = y.iter().map(|v| (v - y0) / f).collect();
    let t10 = first_crossing(&t, &s, 0.1);
    let t90 = first_crossing(&t, &s, 0.9);
    let delay = first_crossing(&t, &s, 0.02);
    let (i_peak, s_peak) =
        s.iter()
            .copied()
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |acc, (i, v)| {
                    if v > acc.1 {
                        (i, v)
                    } else {
                        acc
                    }
                },
            );
    // Settling: the last sample outside the 2 % band, then interpolate to the band edge.
    let band = 0.02;
    let outside = |v: f64| (v - 1.0).abs() > band;
    let settling = match (0..n).rev().find(|&i| outside(s[i])) {
        None => Some(t[0]),
        Some(i) if i + 1 >= n => None,
        Some(i) => {
            let (a, b) = ((s[i] - 1.0).abs(), (s[i + 1] - 1.0).abs());
            let frac = if a > b { (a - band) / (a - b) } else { 1.0 };
            Some(t[i] + frac.clamp(0.0, 1.0) * (t[i + 1] - t[i]))
        }
    };
    StepMetrics {
        rise_time_s: t10.zip(t90).map(|(a, b)| b - a),
        settling_time_s: settling,
        overshoot: (s_peak - 1.0).max(0.0),
        delay_s: delay,
        peak_time_s: t[i_peak],
        ..none
    }
}

/// The seed report's Table I (hardware, K_p = [1.8, 1.8, 2.5], K_d = [4, 4, 3]); the seed has no
/// x step (x and y are symmetric, so x is compared with y).
pub fn seed_table(axis: Axis) -> SeedRow {
    match axis {
        Axis::X | Axis::Y => SeedRow {
            steady_state: 0.1,
            rise_time_s: 0.4,
            settling_time_s: 1.5,
            overshoot: 0.15,
            delay_s: 0.23,
        },
        Axis::Z => SeedRow {
            steady_state: 0.0,
            rise_time_s: 0.4,
            settling_time_s: 1.5,
            overshoot: 0.1,
            delay_s: 0.0,
        },
    }
}

/// One row of the seed's Table I.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeedRow {
    /// As printed in the seed (unit not given there).
    pub steady_state: f64,
    pub rise_time_s: f64,
    pub settling_time_s: f64,
    pub overshoot: f64,
    pub delay_s: f64,
}

/// One recorded step flight.
#[derive(Debug, Clone, Default)]
pub struct StepRecord {
    /// Seconds from the step instant (negative before it).
    pub t: Vec<f64>,
    /// Position (ground truth where the link exposes it), ENU.
    pub position: Vec<Vector3<f64>>,
    /// The reference position.
    pub reference: Vec<Vector3<f64>>,
    /// Commanded collective thrust before clamping, N.
    pub thrust: Vec<f64>,
    /// Tilt of the body z axis from vertical, degrees.
    pub tilt_deg: Vec<f64>,
    /// Ticks whose command saturated.
    pub saturated: usize,
}

/// What a step test flies.
#[derive(Debug, Clone)]
pub struct StepConfig {
    pub axis: Axis,
    pub size: f64,
    pub at: Vector3<f64>,
    pub settle: f64,
    pub duration: f64,
    pub gains: Gains,
    pub belief: VehicleBelief,
    pub control_period: f64,
    /// Total latency the controller predicts over (mocap + radio), and the radio part.
    pub latency: (f64, f64),
}

/// Fly the step on `vehicle` (already at rest at `cfg.at`).
pub fn fly_step(
    vehicle: &mut dyn VehicleLink,
    cfg: &StepConfig,
    quiet: bool,
) -> anyhow::Result<StepRecord> {
    let dt = cfg.control_period;
    let mut ctrl = PositionController::new(cfg.gains, cfg.belief);
    let mut predictor = StatePredictor::new(cfg.latency.0, dt);
    let mut offset = Vector3::zeros();
    offset[cfg.axis.index()] = cfg.size;
    let after = cfg.at + offset;
    let reference_at = |t_rel: f64| if t_rel >= 0.0 { after } else { cfg.at };
    let bar = progress::sim_time(cfg.settle + cfg.duration, "step", quiet);
    let mut rec = StepRecord::default();
    vehicle.arm()?;
    let mut t0 = None;
    let mut last = None;
    loop {
        let state = vehicle.next_state()?;
        let t_abs = state.time.secs();
        let t = t_abs - *t0.get_or_insert(t_abs);
        let dt_tick = last.map(|l| t - l).unwrap_or(0.0);
        last = Some(t);
        let t_rel = t - cfg.settle;
        let reference = FlatOutput::hold(reference_at(t_rel), 0.0);
        let command_ref = FlatOutput::hold(reference_at(t_rel + cfg.latency.1), 0.0);
        let predicted = predictor.predict(&state);
        let out = ctrl.update(&predicted, &command_ref, dt_tick);
        predictor.record(out.force / cfg.belief.mass - Vector3::z() * qp_sitl::params::GRAVITY);
        vehicle.send_target(&out.target, state.time)?;
        let real: VehicleState = vehicle.truth().unwrap_or(state);
        if !real.position.iter().all(|c| c.is_finite())
            || (real.position - reference.pos).norm() > 5.0
        {
            anyhow::bail!("the vehicle diverged {t:.2} s into the step test");
        }
        rec.t.push(t_rel);
        rec.position.push(real.position);
        rec.reference.push(reference.pos);
        rec.thrust.push(out.thrust.0);
        let b3 = real.attitude * Vector3::z();
        rec.tilt_deg.push(b3.z.clamp(-1.0, 1.0).acos().to_degrees());
        rec.saturated += usize::from(out.saturated);
        bar.set_position((t * 100.0) as u64);
        if t_rel >= cfg.duration {
            break;
        }
    }
    bar.finish_and_clear();
    Ok(rec)
}

impl StepRecord {
    /// The response along `axis` from the step instant on, and its metrics.
    pub fn metrics(&self, cfg: &StepConfig) -> StepMetrics {
        let i = cfg.axis.index();
        let y: Vec<f64> = self.position.iter().map(|p| p[i]).collect();
        step_metrics(&self.t, &y, cfg.at[i], cfg.at[i] + cfg.size)
    }
}

fn load_gains(a: &StepArgs) -> Result<Gains, CliError> {
    let mut g = Gains::preset(&a.gains).ok_or_else(|| {
        CliError::BadInput(anyhow::anyhow!(
            "--gains: unknown preset {:?} (known: {})",
            a.gains,
            Gains::PRESETS.join(", ")
        ))
    })?;
    if let Some(kp) = a.kp {
        g.kp = kp;
    }
    if let Some(kd) = a.kd {
        g.kd = kd;
    }
    if let Some(ki) = a.ki {
        g.ki = ki;
    }
    Ok(g)
}

fn bad(msg: String) -> CliError {
    CliError::BadInput(anyhow::anyhow!(msg))
}

/// `quadpilot step`.
pub fn run(a: &StepArgs, quiet: bool) -> CliResult {
    for (name, v, min) in [("--settle", a.settle, 0.0), ("--duration", a.duration, 0.1)] {
        if !(v.is_finite() && v >= min) {
            return Err(bad(format!("{name} must be a number ≥ {min}, got {v}")));
        }
    }
    if !(a.size.is_finite() && a.size != 0.0 && a.size.abs() <= 5.0) {
        return Err(bad(format!(
            "--size must be a non-zero step of at most 5 m, got {}",
            a.size
        )));
    }
    let vehicle = cli::load_vehicle(&a.vehicle)?;
    let gains = load_gains(a)?;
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
        gains,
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
        let mut v =
            crate::vehicle_link::InProcessVehicle::from_config(&sc).map_err(CliError::BadInput)?;
        fly_step(&mut v, &cfg, quiet).map_err(CliError::Failed)?
    };
    let m = rec.metrics(&cfg);
    let seed = seed_table(a.axis);
    if let Some(dir) = &a.out {
        cli::ensure_dir(dir)?;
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
            "gains": gains,
            "metrics": m,
            "seed_table_i": seed,
            "saturated_fraction": rec.saturated as f64 / rec.t.len().max(1) as f64,
        });
        println!("{v}");
    } else {
        print_table(&cfg, &vehicle, &m, &seed, &rec);
    }
    Ok(ExitCode::SUCCESS)
}

fn fly_udp(
    mut sc: qp_sitl::link::SitlConfig,
    cfg: &StepConfig,
    quiet: bool,
) -> Result<StepRecord, CliError> {
    use crate::vehicle_link::{UdpVehicle, UdpVehicleConfig};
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

fn opt_s(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.2} s"))
        .unwrap_or_else(|| "not reached".into())
}

fn print_table(
    cfg: &StepConfig,
    vehicle: &VehicleParams,
    m: &StepMetrics,
    seed: &SeedRow,
    rec: &StepRecord,
) {
    let g = &cfg.gains;
    let i = cfg.axis.index();
    println!(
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
    println!(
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
            opt_s(m.rise_time_s),
            format!("{} s", seed.rise_time_s),
        ),
        (
            "settling time T_S (2 %)",
            opt_s(m.settling_time_s),
            format!("{} s", seed.settling_time_s),
        ),
        (
            "overshoot η",
            format!("{:.3} ({:.1} %)", m.overshoot, m.overshoot * 100.0),
            format!("{}", seed.overshoot),
        ),
        (
            "delay (dead time to 2 %)",
            opt_s(m.delay_s),
            format!("{} s", seed.delay_s),
        ),
    ];
    for (name, ours, theirs) in rows {
        println!("  {name:<30} {ours:>18}   {theirs:>14}");
    }
    println!(
        "  peak at {:.2} s; command saturated on {:.1} % of {} ticks; seed gains were K_p [1.8, 1.8, 2.5], K_d [4, 4, 3] on hardware",
        m.peak_time_s,
        100.0 * rec.saturated as f64 / rec.t.len().max(1) as f64,
        rec.t.len()
    );
}

fn write_csv(path: &std::path::Path, rec: &StepRecord) -> anyhow::Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        w,
        "t_s,x_m,y_m,z_m,x_ref_m,y_ref_m,z_ref_m,thrust_cmd_N,tilt_deg"
    )?;
    for i in 0..rec.t.len() {
        let (p, r) = (rec.position[i], rec.reference[i]);
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{}",
            rec.t[i], p.x, p.y, p.z, r.x, r.y, r.z, rec.thrust[i], rec.tilt_deg[i]
        )?;
    }
    w.flush()?;
    Ok(())
}

/// The step-response picture: response and reference with the 2 % band and the Table I marks
/// above, the commanded thrust (and tilt, for horizontal steps) below.
pub struct StepFigure<'a> {
    pub cfg: &'a StepConfig,
    pub rec: &'a StepRecord,
    pub metrics: StepMetrics,
    pub vehicle: &'a VehicleParams,
}

impl Figure for StepFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1100, 800)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (cfg, rec, m) = (self.cfg, self.rec, &self.metrics);
        let i = cfg.axis.index();
        let name = cfg.axis.name();
        root.fill(&WHITE)?;
        let root = root.titled(
            &format!(
                "step response, {name} {:+.2} m ({}; K_p {:.1}, K_d {:.1}, K_i {:.1})",
                cfg.size, self.vehicle.name, cfg.gains.kp[i], cfg.gains.kd[i], cfg.gains.ki[i]
            ),
            plot::title_font(),
        )?;
        let (upper, lower) = root.split_vertically(520);
        let t0 = rec.t.first().copied().unwrap_or(-1.0).max(-0.5);
        let t1 = rec.t.last().copied().unwrap_or(1.0);
        let y0 = cfg.at[i];
        let target = y0 + cfg.size;
        let pts: Vec<(f64, f64)> = rec
            .t
            .iter()
            .zip(&rec.position)
            .filter(|(t, _)| **t >= t0)
            .map(|(t, p)| (*t, p[i]))
            .collect();
        let yr = plot::padded_range(pts.iter().map(|p| p.1).chain([y0, target]), 0.08, 0.05);
        let mut chart = ChartBuilder::on(&upper)
            .margin(12)
            .x_label_area_size(38)
            .y_label_area_size(70)
            .right_y_label_area_size(60)
            .build_cartesian_2d(t0..t1, yr.clone())?;
        plot::mesh(&mut chart, "time from the step (s)", &format!("{name} (m)"))?;
        // 2 % band around the final value.
        let f = m.final_value - y0;
        let band = 0.02 * f.abs();
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, m.final_value - band), (t1, m.final_value + band)],
                plot::GREEN.mix(0.3).filled(),
            )))?
            .label("±2 % of the final value")
            .legend(|(x, y)| {
                Rectangle::new([(x, y - 5), (x + 22, y + 5)], plot::GREEN.mix(0.3).filled())
            });
        chart
            .draw_series(LineSeries::new(
                rec.t
                    .iter()
                    .zip(&rec.reference)
                    .filter(|(t, _)| **t >= t0)
                    .map(|(t, r)| (*t, r[i])),
                plot::REFERENCE.stroke_width(1),
            ))?
            .label("reference (step)")
            .legend(plot::legend_line(plot::REFERENCE.stroke_width(1)));
        chart
            .draw_series(LineSeries::new(pts.clone(), plot::FLOWN.stroke_width(2)))?
            .label("response")
            .legend(plot::legend_line(plot::FLOWN.stroke_width(2)));
        // Marks: 10 % and 90 % crossings, delay, settling, peak.
        let at = |t: f64| {
            pts.windows(2)
                .find(|w| w[1].0 >= t)
                .map(|w| w[0].1 + (w[1].1 - w[0].1) * (t - w[0].0) / (w[1].0 - w[0].0).max(1e-12))
                .unwrap_or(m.final_value)
        };
        let mut marks: Vec<(f64, &str, RGBColor)> = Vec::new();
        let t10 = first_crossing_pts(&pts, y0, f, 0.1);
        if let Some(t) = t10 {
            marks.push((t, "10 %", plot::DARK));
        }
        if let Some(t) = t10.zip(m.rise_time_s).map(|(a, r)| a + r) {
            marks.push((t, "90 %", plot::DARK));
        }
        if let Some(t) = m.delay_s {
            marks.push((t, "delay", plot::PURPLE));
        }
        if let Some(t) = m.settling_time_s {
            marks.push((t, "settled", plot::GREEN));
        }
        for (t, label, c) in &marks {
            let y = at(*t);
            // Labels right of the mark; the delay's below it (it sits near the 10 % mark).
            let dy = if *label == "delay" { 6 } else { -16 };
            chart.draw_series(std::iter::once(
                EmptyElement::at((*t, y))
                    + Circle::new((0, 0), 5, c.filled())
                    + Text::new(label.to_string(), (9, dy), plot::small_font().color(c)),
            ))?;
        }
        if m.overshoot > 0.0 {
            let y = y0 + f * (1.0 + m.overshoot);
            chart.draw_series(std::iter::once(
                EmptyElement::at((m.peak_time_s, y))
                    + Cross::new((0, 0), 6, plot::RED.stroke_width(2))
                    + Text::new(
                        format!("peak: overshoot {:.1} %", m.overshoot * 100.0),
                        (10, -18),
                        plot::small_font(),
                    ),
            ))?;
        }
        plot::legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        // The figures, as text.
        let lines = [
            format!("rise time 10–90 %: {}", opt_s(m.rise_time_s)),
            format!("settling time 2 %: {}", opt_s(m.settling_time_s)),
            format!("overshoot: {:.1} %", m.overshoot * 100.0),
            format!("delay (2 % dead time): {}", opt_s(m.delay_s)),
            format!(
                "steady-state error: {:.1} mm",
                m.steady_state_error * 1000.0
            ),
        ];
        let font = plot::label_font();
        for (k, l) in lines.iter().enumerate() {
            upper.draw(&Text::new(
                l.clone(),
                (700, 280 + 20 * k as i32),
                font.clone(),
            ))?;
        }

        // Thrust and tilt.
        let hi = rec
            .thrust
            .iter()
            .copied()
            .fold(self.vehicle.max_thrust().0, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(&lower)
            .margin(12)
            .x_label_area_size(38)
            .y_label_area_size(70)
            .right_y_label_area_size(60)
            .build_cartesian_2d(t0..t1, 0.0..hi)?
            .set_secondary_coord(t0..t1, 0.0..45.0);
        plot::mesh(&mut chart, "time from the step (s)", "thrust (N)")?;
        chart
            .configure_secondary_axes()
            .y_desc("tilt (°)")
            .label_style(plot::label_font())
            .axis_desc_style(plot::label_font())
            .draw()?;
        let max_t = self.vehicle.max_thrust().0;
        chart
            .draw_series(DashedLineSeries::new(
                [(t0, max_t), (t1, max_t)],
                8,
                5,
                plot::RED.stroke_width(2),
            ))?
            .label(format!("max thrust {max_t:.3} N"))
            .legend(plot::legend_line(plot::RED.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(
                rec.t
                    .iter()
                    .zip(&rec.thrust)
                    .filter(|(t, _)| **t >= t0)
                    .map(|(t, f)| (*t, *f)),
                plot::BLUE.stroke_width(2),
            ))?
            .label("commanded thrust (before clamping)")
            .legend(plot::legend_line(plot::BLUE.stroke_width(2)));
        chart
            .draw_secondary_series(LineSeries::new(
                rec.t
                    .iter()
                    .zip(&rec.tilt_deg)
                    .filter(|(t, _)| **t >= t0)
                    .map(|(t, a)| (*t, *a)),
                plot::ORANGE.stroke_width(1),
            ))?
            .label("tilt from vertical (right axis)")
            .legend(plot::legend_line(plot::ORANGE.stroke_width(2)));
        plot::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    }
}

fn first_crossing_pts(pts: &[(f64, f64)], y0: f64, f: f64, level: f64) -> Option<f64> {
    if f.abs() < 1e-12 {
        return None;
    }
    let (t, s): (Vec<f64>, Vec<f64>) = pts
        .iter()
        .filter(|p| p.0 >= 0.0)
        .map(|p| (p.0, (p.1 - y0) / f))
        .unzip();
    first_crossing(&t, &s, level)
}
