//! `quadpilot identify LOG [--json] [--out vehicle.json]`: read a flight log in one of two
//! layouts (ours, `flight.csv`, or a lab's motion-capture export, told apart by the header),
//! fit the vehicle with [`crate::identify`], print the figures and optionally write a vehicle
//! file `fly --vehicle` takes. A log that cannot be read or fitted is bad input (exit 2).

use super::{load_vehicle, CliError, CliResult};
use crate::identify::{self, Fit, FitOptions, Samples};
use clap::Args;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use qp_sitl::params::VehicleParams;
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `quadpilot identify` options.
#[derive(Args, Debug, Clone)]
pub struct IdentifyArgs {
    /// The flight log: a `flight.csv` written by `fly --out`, or a lab CSV (see the README's
    /// "Identify your lab" for the columns).
    pub log: PathBuf,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Write the fitted vehicle file here (the `--vehicle` preset with the fitted mass, motor
    /// time constant, drag and latency).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The vehicle the log's controller believed it flew: the base of `--out`, what
    /// `mass_scale` is relative to, and the maximum thrust a normalised command is scaled by.
    #[arg(long, default_value = "crazyflie")]
    pub vehicle: String,
    /// Largest end-to-end latency searched, ms.
    #[arg(long, default_value_t = 150.0)]
    pub max_latency_ms: f64,
    /// Half-width of the smoothing window on the accelerations, ms (raise it for noisy
    /// motion capture; the model side is smoothed alike, so it costs resolution, not bias).
    #[arg(long, default_value_t = 100.0)]
    pub smoothing_ms: f64,
}

/// The two CSV layouts `identify` reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// quadpilot's `flight.csv`.
    Quadpilot,
    /// A lab export: `time_s, x_m, y_m, z_m, qw, qx, qy, qz, cmd_thrust_N | cmd_thrust_norm`.
    Lab,
}

/// Column names per layout: time, position, quaternion, Euler fallback, thrust in N, normalised.
struct Names {
    time: &'static str,
    pos: [&'static str; 3],
    quat: [&'static str; 4],
    euler: [&'static str; 3],
    thrust_n: &'static str,
    thrust_norm: &'static str,
}

impl Layout {
    fn names(self) -> Names {
        match self {
            Layout::Quadpilot => Names {
                time: "t_s",
                pos: ["x_m", "y_m", "z_m"],
                quat: ["qw_1", "qx_1", "qy_1", "qz_1"],
                euler: ["roll_rad", "pitch_rad", "yaw_rad"],
                thrust_n: "thrust_cmd_N",
                thrust_norm: "thrust_norm_1",
            },
            Layout::Lab => Names {
                time: "time_s",
                pos: ["x_m", "y_m", "z_m"],
                quat: ["qw", "qx", "qy", "qz"],
                euler: ["roll_rad", "pitch_rad", "yaw_rad"],
                thrust_n: "cmd_thrust_N",
                thrust_norm: "cmd_thrust_norm",
            },
        }
    }
}

/// What `--json` prints.
#[derive(Serialize)]
struct Report<'a> {
    mass_kg: f64,
    mass_scale: f64,
    motor_tau_s: f64,
    latency_s: f64,
    drag: [f64; 3],
    residuals: &'a identify::Residuals,
    samples: usize,
    layout: Layout,
}

/// `quadpilot identify`.
pub fn run(a: &IdentifyArgs) -> CliResult {
    if !(a.max_latency_ms.is_finite() && a.max_latency_ms > 0.0 && a.max_latency_ms <= 1000.0) {
        return Err(CliError::bad(format!(
            "--max-latency-ms must be within (0, 1000], got {}",
            a.max_latency_ms
        )));
    }
    if !(a.smoothing_ms.is_finite() && a.smoothing_ms > 0.0 && a.smoothing_ms <= 1000.0) {
        return Err(CliError::bad(format!(
            "--smoothing-ms must be within (0, 1000], got {}",
            a.smoothing_ms
        )));
    }
    let base = load_vehicle(&a.vehicle)?;
    let text = std::fs::read_to_string(&a.log)
        .map_err(|e| CliError::bad(format!("{}: cannot read: {e}", a.log.display())))?;
    let (samples, layout) = parse_log(&text, base.max_thrust().0)
        .map_err(|e| CliError::bad(format!("{}: {e}", a.log.display())))?;
    let opts = FitOptions {
        max_latency_s: a.max_latency_ms / 1e3,
        smoothing_s: a.smoothing_ms / 1e3,
        ..FitOptions::default()
    };
    let fit = identify::fit(&samples, &opts)
        .map_err(|e| CliError::bad(format!("{}: {e}", a.log.display())))?;
    let mass_scale = fit.mass_kg / base.mass;
    if let Some(out) = &a.out {
        write_vehicle(out, &base, &a.vehicle, &fit)?;
    }
    if a.json {
        let r = Report {
            mass_kg: fit.mass_kg,
            mass_scale,
            motor_tau_s: fit.motor_tau_s,
            latency_s: fit.latency_s,
            drag: fit.drag,
            residuals: &fit.residuals,
            samples: fit.samples,
            layout,
        };
        outln!("{}", serde_json::to_string(&r).expect("report serialises"));
    } else {
        print_summary(a, &fit, &base, mass_scale, layout);
    }
    Ok(ExitCode::SUCCESS)
}

/// Read a log in either layout (told apart by its time column). `max_thrust` (N) scales a
/// normalised thrust command when the log has no command in newtons.
pub fn parse_log(text: &str, max_thrust: f64) -> Result<(Samples, Layout), String> {
    let mut rd = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header: Vec<String> = rd
        .headers()
        .map_err(|e| format!("cannot read the CSV header: {e}"))?
        .iter()
        .map(str::to_string)
        .collect();
    let col: HashMap<&str, usize> = header
        .iter()
        .enumerate()
        .map(|(i, h)| (h.as_str(), i))
        .collect();
    let layout = if col.contains_key("t_s") {
        Layout::Quadpilot
    } else if col.contains_key("time_s") {
        Layout::Lab
    } else {
        return Err(
            "no time column: a quadpilot flight.csv has `t_s`, a lab log `time_s` (seconds)".into(),
        );
    };
    let names = layout.names();
    let need = |n: &str| -> Result<usize, String> {
        col.get(n).copied().ok_or_else(|| {
            format!("missing column `{n}` (the {layout:?} layout; see the README, \"Identify your lab\")")
        })
    };
    let time = need(names.time)?;
    let pos = [
        need(names.pos[0])?,
        need(names.pos[1])?,
        need(names.pos[2])?,
    ];
    let has = |ns: &[&str]| ns.iter().all(|n| col.contains_key(n));
    let quat = has(&names.quat).then(|| names.quat.map(|n| col[n]));
    let euler = has(&names.euler).then(|| names.euler.map(|n| col[n]));
    if quat.is_none() && euler.is_none() {
        return Err(format!(
            "missing attitude: columns {} or {}",
            names.quat.join(", "),
            names.euler.join(", ")
        ));
    }
    let thrust_n = col.get(names.thrust_n).copied();
    let thrust_norm = col.get(names.thrust_norm).copied();
    if thrust_n.is_none() && thrust_norm.is_none() {
        return Err(format!(
            "missing column `{}` or `{}` (the thrust that was commanded)",
            names.thrust_n, names.thrust_norm
        ));
    }

    let mut s = Samples::default();
    let mut norm = Vec::new();
    let mut newtons = Vec::new();
    for (i, rec) in rd.records().enumerate() {
        let row = i + 2; // 1-based, after the header
        let rec = rec.map_err(|e| format!("row {row}: {e}"))?;
        let num = |c: usize| -> Result<f64, String> {
            let f = rec.get(c).unwrap_or("");
            let v: f64 = f
                .parse()
                .map_err(|_| format!("row {row}, column `{}`: not a number: {f:?}", header[c]))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(format!(
                    "row {row}, column `{}`: {f} is not finite",
                    header[c]
                ))
            }
        };
        s.t.push(num(time)?);
        s.position
            .push(Vector3::new(num(pos[0])?, num(pos[1])?, num(pos[2])?));
        let q = match (quat, euler) {
            (Some(q), _) => {
                let raw = Quaternion::new(num(q[0])?, num(q[1])?, num(q[2])?, num(q[3])?);
                if !(raw.norm() > 0.5 && raw.norm() < 1.5) {
                    return Err(format!(
                        "row {row}: the attitude quaternion has norm {:.3}, not a rotation",
                        raw.norm()
                    ));
                }
                UnitQuaternion::from_quaternion(raw)
            }
            (None, Some(e)) => {
                UnitQuaternion::from_euler_angles(num(e[0])?, num(e[1])?, num(e[2])?)
            }
            (None, None) => unreachable!("checked above"),
        };
        s.attitude.push(q);
        if let Some(c) = thrust_n {
            newtons.push(num(c)?);
        }
        if let Some(c) = thrust_norm {
            norm.push(num(c)?);
        }
    }
    s.thrust_n = sent_thrust(&newtons, &norm, max_thrust);
    Ok((s, layout))
}

/// The thrust that reached the vehicle, N. The normalised command is what was sent; a column
/// in newtons (ours is the controller's demand before clamping) gives its scale, the believed
/// maximum thrust, from the rows where the two agree. With one column only, that one.
fn sent_thrust(newtons: &[f64], norm: &[f64], max_thrust: f64) -> Vec<f64> {
    match (newtons.is_empty(), norm.is_empty()) {
        (false, true) => newtons.to_vec(),
        (true, _) => norm.iter().map(|u| u * max_thrust).collect(),
        (false, false) => {
            let mut ratios: Vec<f64> = newtons
                .iter()
                .zip(norm)
                .filter(|(_, u)| **u > 0.01 && **u < 0.99)
                .map(|(f, u)| f / u)
                .collect();
            if ratios.is_empty() {
                return norm.iter().map(|u| u * max_thrust).collect();
            }
            ratios.sort_by(f64::total_cmp);
            let scale = ratios[ratios.len() / 2];
            norm.iter().map(|u| u * scale).collect()
        }
    }
}

/// The `--vehicle` base with the fitted figures in: mass, motor time constant, drag (negative
/// fits clamped to zero) and the latency as the setpoint link's (`realism.radio_latency_s`, the
/// mocap's set to zero: a log gives only their sum).
pub fn fitted_vehicle(base: &VehicleParams, fit: &Fit) -> VehicleParams {
    let mut v = base.clone();
    v.name = format!("{} (identified)", base.name);
    v.mass = fit.mass_kg;
    v.motor_time_constant = fit.motor_tau_s;
    v.linear_drag = fit.drag.map(|d| d.max(0.0));
    v.realism.radio_latency_s = fit.latency_s;
    v.realism.mocap_latency_s = 0.0;
    v
}

fn write_vehicle(path: &Path, base: &VehicleParams, spec: &str, fit: &Fit) -> Result<(), CliError> {
    let v = fitted_vehicle(base, fit);
    v.validate().map_err(|e| {
        CliError::bad(format!(
            "the fitted vehicle is not one the SITL can fly: {e}"
        ))
    })?;
    let mut json = serde_json::to_value(&v).expect("vehicle serialises");
    let preset = if VehicleParams::PRESETS.contains(&spec) {
        spec
    } else {
        "crazyflie"
    };
    json.as_object_mut()
        .expect("an object")
        .insert("preset".into(), preset.into());
    let text = serde_json::to_string_pretty(&json).expect("vehicle serialises") + "\n";
    std::fs::write(path, text)
        .map_err(|e| CliError::failed(format!("cannot write {}: {e}", path.display())))
}

fn print_summary(a: &IdentifyArgs, f: &Fit, base: &VehicleParams, mass_scale: f64, layout: Layout) {
    let r = &f.residuals;
    outln!(
        "{}: {} samples ({layout:?} layout), against the {} vehicle",
        a.log.display(),
        f.samples,
        base.name
    );
    outln!(
        "  mass              {:.4} kg ({:.3} × the believed {:.4} kg)",
        f.mass_kg,
        mass_scale,
        base.mass
    );
    outln!("  motor time const  {:.3} s", f.motor_tau_s);
    outln!(
        "  latency           {:.1} ms (command to motion, end to end)",
        f.latency_s * 1e3
    );
    outln!(
        "  linear drag       [{:.4}, {:.4}, {:.4}] N/(m/s), body x, y, z",
        f.drag[0],
        f.drag[1],
        f.drag[2]
    );
    outln!(
        "  fit: acceleration residual {:.3} m/s² RMS of {:.3} m/s² signal, R² {:.4} (x {:.3}, y {:.3}, z {:.3})",
        r.rms_accel_m_s2, r.rms_signal_m_s2, r.r2, r.r2_axes[0], r.r2_axes[1], r.r2_axes[2]
    );
    outln!(
        "  sharpness: Δχ² {:.1} with the latency 10 ms off, {:.1} with τ 25 % off (≥ 4: determined)",
        r.latency_chi2, r.tau_chi2
    );
    if r.latency_chi2 < 4.0 || r.tau_chi2 < 4.0 {
        outln!("  warning: the latency or the motor lag is poorly determined by this log (fly steps or a faster trajectory)");
    }
    if let Some(out) = &a.out {
        outln!(
            "  wrote {} (fly it with: quadpilot fly MISSION --vehicle {})",
            out.display(),
            out.display()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sent_thrust_is_the_normalised_command_at_the_believed_scale() {
        // Our log: the demand in newtons is unclamped, the normalised command is what was sent.
        let newtons = [0.30, 0.40, 0.70, 0.0];
        let norm = [0.30 / 0.575, 0.40 / 0.575, 1.0, 0.0];
        let sent = sent_thrust(&newtons, &norm, 99.0);
        for (s, want) in sent.iter().zip([0.30, 0.40, 0.575, 0.0]) {
            assert!((s - want).abs() < 1e-12, "{sent:?}");
        }
        // One column alone: newtons as they are, or the normalised command × the vehicle's.
        assert_eq!(sent_thrust(&newtons, &[], 1.0), newtons.to_vec());
        assert_eq!(sent_thrust(&[], &[0.5], 0.6), vec![0.3]);
    }

    #[test]
    fn layouts_are_told_apart_by_the_time_column() {
        let lab = "time_s, x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad, cmd_thrust_N\n\
                   0.0, 1, 2, 3, 0.1, 0, 0, 0.3\n";
        let (s, layout) = parse_log(lab, 0.575).unwrap();
        assert_eq!(layout, Layout::Lab);
        assert_eq!(s.position[0], Vector3::new(1.0, 2.0, 3.0));
        assert!((s.attitude[0].euler_angles().0 - 0.1).abs() < 1e-12);
        assert_eq!(s.thrust_n, vec![0.3]);
        let ours = "t_s,x_m,y_m,z_m,qw_1,qx_1,qy_1,qz_1,thrust_norm_1\n0,0,0,1,1,0,0,0,0.5\n";
        let (s, layout) = parse_log(ours, 0.6).unwrap();
        assert_eq!(layout, Layout::Quadpilot);
        assert_eq!(s.thrust_n, vec![0.3]);
        let e = parse_log("t_s,x_m,y_m,z_m,qw_1,qx_1,qy_1,qz_1\n", 0.6).unwrap_err();
        assert!(e.contains("thrust_cmd_N"), "{e}");
        let e = parse_log(
            "t_s,x_m,y_m,z_m,qw_1,qx_1,qy_1,qz_1,thrust_norm_1\n0,0,0,1,2,0,0,0,0.5\n",
            0.6,
        )
        .unwrap_err();
        assert!(e.contains("norm 2.000"), "{e}");
    }
}
