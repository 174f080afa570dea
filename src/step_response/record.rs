//! Flying the step test: the 100 Hz loop that holds the hover point, steps the reference and
//! records the response ([`fly_step`], on any [`VehicleLink`]), and the recording as a CSV
//! (`step_<axis>.csv`, one row per control tick).

use super::{step_metrics, Axis, StepMetrics};
use crate::control::{Controller, ControllerKind, Gains, StatePredictor, VehicleBelief};
use crate::report::progress;
use crate::trajectory::FlatOutput;
use crate::vehicle::VehicleLink;
use nalgebra::Vector3;
use qp_wire::units::GRAVITY;
use qp_wire::VehicleState;
use serde::Serialize;
use std::path::Path;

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
    pub controller: ControllerKind,
    pub gains: Gains,
    /// The other controllers' gains (the vehicle file's `controllers`).
    pub controller_gains: qp_sitl::controller_gains::ControllerGains,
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
    let mut ctrl = Controller::new(cfg.controller, cfg.gains, &cfg.controller_gains, cfg.belief);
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
        if let Some(imu) = vehicle.imu() {
            ctrl.observe_imu(&imu);
        }
        let out = ctrl.update(&predicted, &command_ref, dt_tick);
        predictor.record(out.force / cfg.belief.mass - Vector3::z() * GRAVITY);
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

    /// The fraction of ticks whose command saturated.
    pub fn saturated_fraction(&self) -> f64 {
        self.saturated as f64 / self.t.len().max(1) as f64
    }
}

/// One row of `step_<axis>.csv` (field names are the column names, units as suffixes).
#[derive(Serialize)]
#[allow(non_snake_case)]
struct StepRow {
    t_s: f64,
    x_m: f64,
    y_m: f64,
    z_m: f64,
    x_ref_m: f64,
    y_ref_m: f64,
    z_ref_m: f64,
    thrust_cmd_N: f64,
    tilt_deg: f64,
}

/// Write the recording to `path`: a header line, then one row per control tick.
pub fn write_csv(path: &Path, rec: &StepRecord) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    for i in 0..rec.t.len() {
        let (p, r) = (rec.position[i], rec.reference[i]);
        w.serialize(StepRow {
            t_s: rec.t[i],
            x_m: p.x,
            y_m: p.y,
            z_m: p.z,
            x_ref_m: r.x,
            y_ref_m: r.y,
            z_ref_m: r.z,
            thrust_cmd_N: rec.thrust[i],
            tilt_deg: rec.tilt_deg[i],
        })?;
    }
    w.flush()?;
    Ok(())
}
