//! The gains of the autopilot's alternative position controllers (`--controller pid|mellinger|
//! indi`), as a vehicle file's optional `"controllers"` key carries them.
//!
//! Why it lives here: a vehicle file describes one vehicle, and gains are tuned for one vehicle,
//! as its flight `profiles` are. The simulator never reads them; the autopilot does. The SE(3)
//! controller's gains are the autopilot's own (`--gains`), not in this file. Every key is
//! optional (a missing one keeps its tuned default) and unknown keys are rejected, like the rest
//! of the vehicle file. Units are SI, per axis x, y, z (ENU).

use serde::{Deserialize, Serialize};

/// `"controllers"`: one entry per controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerGains {
    pub pid: PidGains,
    pub mellinger: MellingerGains,
    pub indi: IndiGains,
}

/// The cascaded PID (PX4 `mc_pos_control` / CrazyFlie `position_controller_pid`): position P
/// → velocity PID → acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidGains {
    /// Position P, 1/s (PX4 `MPC_XY_P`, `MPC_Z_P`).
    pub kp_pos: [f64; 3],
    /// Velocity P, 1/s² per m/s… i.e. 1/s (PX4 `MPC_XY_VEL_P_ACC`).
    pub kp_vel: [f64; 3],
    /// Velocity I, 1/s² (PX4 `MPC_XY_VEL_I_ACC`).
    pub ki_vel: [f64; 3],
    /// Velocity D on the measured velocity's rate, dimensionless (PX4 `MPC_XY_VEL_D_ACC`).
    pub kd_vel: [f64; 3],
    /// Largest horizontal / vertical velocity setpoint, m/s (PX4 `MPC_XY_VEL_MAX`, `MPC_Z_VEL_MAX_*`).
    pub max_vel_xy: f64,
    pub max_vel_z: f64,
    /// Thrust kept for horizontal control when the vertical axis saturates, fraction of the
    /// maximum (PX4 `MPC_THR_XY_MARG`).
    pub thrust_xy_margin: f64,
}

impl Default for PidGains {
    /// Tuned on the SITL CrazyFlie (lab profile, maze): see `src/control/pid.rs`.
    fn default() -> Self {
        PidGains {
            kp_pos: [4.0, 4.0, 5.0],
            kp_vel: [10.0, 10.0, 12.0],
            ki_vel: [10.0, 10.0, 15.0],
            kd_vel: [0.0, 0.0, 0.0],
            max_vel_xy: 6.0,
            max_vel_z: 3.0,
            thrust_xy_margin: 0.3,
        }
    }
}

/// Mellinger & Kumar 2011 as the CrazyFlie's `controller_mellinger.c`: gains on force, N/m
/// (the firmware's parameter units, e.g. its `kp_xy` 0.4 on a 32 g vehicle).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MellingerGains {
    /// Position gain, N/m.
    pub kp: [f64; 3],
    /// Velocity gain, N/(m/s).
    pub kd: [f64; 3],
    /// Integral gain, N/(m·s).
    pub ki: [f64; 3],
    /// The integrated position error's clamp, m·s (the firmware's `i_range_xy`, `i_range_z`;
    /// its 2.0/0.4 are for its far smaller `ki`: here K_i·i_range/m bounds the integral's
    /// acceleration at 2 m/s² sideways and 4 m/s² up, as the SE(3) controller's).
    pub i_range: [f64; 3],
    /// Attitude error to body-rate gain, 1/s (roll, pitch, yaw).
    pub kr: [f64; 3],
}

impl Default for MellingerGains {
    /// Tuned on the SITL CrazyFlie (lab profile, maze): see `src/control/mellinger.rs`.
    fn default() -> Self {
        MellingerGains {
            kp: [0.6, 0.6, 0.9],
            kd: [0.27, 0.27, 0.33],
            ki: [0.3, 0.3, 0.6],
            i_range: [0.2, 0.2, 0.2],
            kr: [2.0, 2.0, 1.0],
        }
    }
}

/// Incremental nonlinear dynamic inversion on acceleration (Smeur, de Croon; Tal & Karaman).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IndiGains {
    /// Position gain of the desired acceleration, 1/s².
    pub kp: [f64; 3],
    /// Velocity gain, 1/s.
    pub kd: [f64; 3],
    /// Cut-off of the low-pass filter on both the measured specific force and the thrust
    /// vector it is compared with, Hz.
    pub filter_hz: f64,
}

impl Default for IndiGains {
    /// Tuned on the SITL CrazyFlie (lab profile, maze): see `src/control/indi.rs`.
    fn default() -> Self {
        IndiGains {
            kp: [25.0, 25.0, 30.0],
            kd: [10.0, 10.0, 11.0],
            filter_hz: 8.0,
        }
    }
}

impl ControllerGains {
    /// Every gain finite and non-negative, filter and limits positive. `Err` names the field
    /// (`controllers.pid.kp_vel[1]`) and the rule.
    pub fn check(&self) -> Result<(), (String, String)> {
        let mut arrays: Vec<(String, f64)> = Vec::new();
        let mut put = |ctrl: &str, name: &str, v: &[f64; 3]| {
            for (i, x) in v.iter().enumerate() {
                arrays.push((format!("controllers.{ctrl}.{name}[{i}]"), *x));
            }
        };
        let p = &self.pid;
        put("pid", "kp_pos", &p.kp_pos);
        put("pid", "kp_vel", &p.kp_vel);
        put("pid", "ki_vel", &p.ki_vel);
        put("pid", "kd_vel", &p.kd_vel);
        let m = &self.mellinger;
        put("mellinger", "kp", &m.kp);
        put("mellinger", "kd", &m.kd);
        put("mellinger", "ki", &m.ki);
        put("mellinger", "i_range", &m.i_range);
        put("mellinger", "kr", &m.kr);
        put("indi", "kp", &self.indi.kp);
        put("indi", "kd", &self.indi.kd);
        for (field, v) in arrays {
            if !(v.is_finite() && v >= 0.0) {
                return Err((field, format!("must be non-negative and finite, got {v}")));
            }
        }
        for (field, v) in [
            ("controllers.pid.max_vel_xy", p.max_vel_xy),
            ("controllers.pid.max_vel_z", p.max_vel_z),
            ("controllers.indi.filter_hz", self.indi.filter_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err((
                    field.into(),
                    format!("must be positive and finite, got {v}"),
                ));
            }
        }
        if !(0.0..1.0).contains(&p.thrust_xy_margin) {
            return Err((
                "controllers.pid.thrust_xy_margin".into(),
                "must be within [0, 1)".into(),
            ));
        }
        Ok(())
    }
}
