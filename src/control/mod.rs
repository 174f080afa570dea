//! The offboard position controllers, selectable (`--controller`, GCS `QP_CTRL`): what they
//! share — the vehicle they believe in ([`VehicleBelief`]), the limits they enforce
//! ([`ControlLimits`]), their output ([`ControlOutput`]: what `SET_ATTITUDE_TARGET` carries plus
//! what is worth logging), the latency predictor ([`StatePredictor`]) — and one dispatch type,
//! [`Controller`], over [`ControllerKind`]:
//!
//! - `se3` ([`se3`]): the geometric SE(3) controller with integral (Lee et al.), the default;
//! - `pid` ([`pid`]): the cascaded PID of PX4's `mc_pos_control` and the CrazyFlie firmware;
//! - `mellinger` ([`mellinger`]): Mellinger & Kumar 2011 as the CrazyFlie's
//!   `controller_mellinger.c`;
//! - `indi` ([`indi`]): incremental nonlinear dynamic inversion on acceleration from the
//!   vehicle's IMU.
//!
//! [`Gains`] are the SE(3) controller's (`--gains`, `QP_KP_*`); the others' gains come from the
//! vehicle file's `"controllers"` key ([`qp_sitl::controller_gains`]). Pure: no I/O, no clock.

mod common;
pub mod indi;
pub mod mellinger;
pub mod pid;
pub mod se3;
mod select;

pub use se3::PositionController;
pub use select::{Controller, ControllerKind};

use nalgebra::{UnitQuaternion, Vector3};
use qp_wire::{AttitudeTarget, Newtons, VehicleState};
use serde::{Deserialize, Serialize};

/// Position-loop gains, per axis (x, y, z in ENU).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gains {
    /// Proportional, 1/s².
    pub kp: Vector3<f64>,
    /// Derivative, 1/s.
    pub kd: Vector3<f64>,
    /// Integral, 1/s³. Zero disables the integrator.
    pub ki: Vector3<f64>,
    /// Anti-windup: the largest acceleration the integrator may contribute per axis, m/s².
    pub integral_limit: Vector3<f64>,
}

impl Gains {
    /// Tuned for the SITL CrazyFlie (motor lag 60 ms, 500 Hz attitude loop, 100 Hz position
    /// loop). Horizontally PD critically damped (ζ ≈ 1) at 5 rad/s plus an integrator (poles of
    /// s³ + K_d s² + K_p s + K_i at −6.7, −1.6 ± 0.5j). Measured on the maze (in-process,
    /// `crazyflie` preset): K_p 12 / K_d 6 / K_i 4 gave 1.20 cm RMS, 2.83 cm max; K_p 25 / K_d 10
    /// with K_i 4 gave 0.66 / 1.22 cm; with K_i 20 0.43 / 1.21 cm.
    ///
    /// Vertically stiffer (poles at −10.2, −1.9 ± 1.5j), with the collective thrust led by the
    /// motors' lag (see [`PositionController::update`]). Measured (lockstep, `crazyflie`) against
    /// K_p 30 / K_d 11 / K_i 40 without the lead: race grid_forest 2.74 → 2.45 s (the end of its
    /// descent left a ~10 rad/s altitude swing that took 0.3 s to fall below "stopped"), race RMS
    /// 1.34 → 0.75 cm there and 2.10 → 0.62 cm on over_under, +20 % mass on the maze 2.17 → 1.82
    /// cm, lab RMS as low or lower on every mission; 30 + 10 ms latency with 1 mm noise on
    /// over_under 0.70 → 0.91 cm (the one figure that got worse). K_d 24 alone settled the race
    /// too but lost the delay margin: without latency prediction it no longer flew the maze with
    /// 40 ms of delay (48 % of ticks saturated), which these gains still do (5.1 cm RMS).
    pub fn tuned() -> Self {
        Gains {
            kp: Vector3::new(25.0, 25.0, 45.0),
            kd: Vector3::new(10.0, 10.0, 14.0),
            ki: Vector3::new(20.0, 20.0, 60.0),
            integral_limit: Vector3::new(2.0, 2.0, 4.0),
        }
    }

    /// The seed report's final hardware gains: K_p = [1.8, 1.8, 2.5], K_d = [4, 4, 3], no
    /// integral (they used a hand-made z offset instead).
    pub fn seed_hardware() -> Self {
        Gains {
            kp: Vector3::new(1.8, 1.8, 2.5),
            kd: Vector3::new(4.0, 4.0, 3.0),
            ki: Vector3::zeros(),
            integral_limit: Vector3::zeros(),
        }
    }

    /// Aggressive gains of the kind the seed team started with in simulation (the ones that
    /// saturated and went unstable in the lab with delay).
    pub fn aggressive() -> Self {
        Gains {
            kp: Vector3::new(60.0, 60.0, 60.0),
            kd: Vector3::new(14.0, 14.0, 14.0),
            ki: Vector3::zeros(),
            integral_limit: Vector3::zeros(),
        }
    }

    /// Look a preset up by name: `tuned` (default), `seed`, `aggressive`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "tuned" | "default" | "sim" => Some(Self::tuned()),
            "seed" | "seed_hardware" | "hardware" => Some(Self::seed_hardware()),
            "aggressive" => Some(Self::aggressive()),
            _ => None,
        }
    }

    pub const PRESETS: &'static [&'static str] = &["tuned", "seed", "aggressive"];
}

impl Default for Gains {
    fn default() -> Self {
        Self::tuned()
    }
}

/// What the controller believes about the vehicle. May differ from the simulated truth; that
/// difference is the seed's "model mismatch".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VehicleBelief {
    /// kg.
    pub mass: f64,
    /// Collective thrust at normalised thrust 1.
    pub max_thrust: Newtons,
    /// Linear drag on the body-frame velocity, N/(m/s) (the vehicle file's): the controller
    /// feeds forward the drag of the reference's velocity.
    #[serde(default)]
    pub linear_drag: [f64; 3],
    /// The motors' first-order time constant, s (the vehicle file's): SE(3) leads the
    /// collective thrust's feed-forward by it; it is INDI's actuator model. Zero: no lead.
    #[serde(default)]
    pub motor_time_constant: f64,
}

impl VehicleBelief {
    pub fn from_params(p: &qp_sitl::params::VehicleParams) -> Self {
        VehicleBelief {
            mass: p.mass,
            max_thrust: p.max_thrust(),
            linear_drag: p.linear_drag,
            motor_time_constant: p.motor_time_constant,
        }
    }
}

/// Limits the controller enforces on its own commands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlLimits {
    /// Largest commanded tilt of b3 from vertical, radians.
    pub max_tilt: f64,
    /// Smallest commanded vertical force as a fraction of weight (never command free fall).
    pub min_lift_fraction: f64,
    /// Conditional integration: an axis integrates only while its position error is within this
    /// band, m. Large transients (a step, a reposition) are the PD loop's job; integrating them
    /// only winds the integrator up and overshoots. Model mismatch produces errors of a few cm,
    /// well inside the band.
    pub integral_zone: f64,
}

impl Default for ControlLimits {
    fn default() -> Self {
        ControlLimits {
            max_tilt: 40f64.to_radians(),
            min_lift_fraction: 0.2,
            integral_zone: 0.1,
        }
    }
}

/// One controller output, with the intermediate quantities worth logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    pub target: AttitudeTarget,
    /// Desired force, ENU, newtons (after tilt limiting).
    pub force: Vector3<f64>,
    /// Commanded collective thrust before normalisation and clamping.
    pub thrust: Newtons,
    /// True when the normalised thrust had to be clamped or the tilt limited.
    pub saturated: bool,
    /// The integrator's current contribution to the commanded acceleration, m/s².
    pub integral_accel: Vector3<f64>,
}

// The SE(3) controller's tests stay here, where they were before the split into files.
#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::FlatOutput;
    use qp_wire::units::GRAVITY;

    fn belief() -> VehicleBelief {
        VehicleBelief {
            mass: 0.03,
            max_thrust: Newtons(0.575),
            linear_drag: [0.0; 3],
            motor_time_constant: 0.0,
        }
    }

    fn hold(p: Vector3<f64>) -> FlatOutput {
        FlatOutput {
            pos: p,
            vel: Vector3::zeros(),
            acc: Vector3::zeros(),
            jerk: Vector3::zeros(),
            snap: Vector3::zeros(),
            yaw: 0.0,
            yaw_rate: 0.0,
        }
    }

    #[test]
    fn hover_command_is_weight_and_level() {
        let mut c = PositionController::new(Gains::tuned(), belief());
        let s = VehicleState::at_rest(Vector3::new(1.0, 2.0, 1.0));
        let out = c.update(&s, &hold(s.position), 0.01);
        assert!((out.thrust.0 - 0.03 * GRAVITY).abs() < 1e-12);
        assert!((out.target.thrust.0 - 0.03 * GRAVITY / 0.575).abs() < 1e-12);
        assert!(out.target.attitude.unwrap().angle() < 1e-12);
        assert!(!out.saturated);
    }

    /// The collective thrust leads the reference's jerk by the motors' time constant (and only
    /// the collective: the attitude and the force the predictor records are the unled ones).
    #[test]
    fn collective_thrust_leads_the_motor_lag() {
        let lagged = VehicleBelief {
            motor_time_constant: 0.06,
            ..belief()
        };
        let s = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
        let mut r = hold(s.position);
        r.jerk = Vector3::new(0.0, 0.0, 2.0);
        let plain = PositionController::new(Gains::tuned(), belief()).update(&s, &r, 0.01);
        let led = PositionController::new(Gains::tuned(), lagged).update(&s, &r, 0.01);
        assert!((led.thrust.0 - plain.thrust.0 - 0.06 * 0.03 * 2.0).abs() < 1e-12);
        assert_eq!(led.force, plain.force);
        assert_eq!(led.target.attitude, plain.target.attitude);
        // Sideways jerk at hover is a change of direction, not of magnitude: no lead.
        r.jerk = Vector3::new(2.0, 0.0, 0.0);
        let plain = PositionController::new(Gains::tuned(), belief()).update(&s, &r, 0.01);
        let led = PositionController::new(Gains::tuned(), lagged).update(&s, &r, 0.01);
        assert!((led.thrust.0 - plain.thrust.0).abs() < 1e-12);
    }

    #[test]
    fn position_error_tilts_toward_the_target() {
        let mut c = PositionController::new(Gains::tuned(), belief());
        let s = VehicleState::at_rest(Vector3::zeros());
        let out = c.update(&s, &hold(Vector3::new(0.1, 0.0, 0.0)), 0.01);
        let b3 = out.target.attitude.unwrap() * Vector3::z();
        assert!(b3.x > 0.0 && b3.y.abs() < 1e-12);
    }

    #[test]
    fn tilt_is_limited_and_flagged() {
        let mut c = PositionController::new(Gains::tuned(), belief());
        let s = VehicleState::at_rest(Vector3::zeros());
        let out = c.update(&s, &hold(Vector3::new(100.0, 0.0, 0.0)), 0.01);
        let b3 = out.target.attitude.unwrap() * Vector3::z();
        let tilt = b3.z.acos();
        assert!((tilt - c.limits.max_tilt).abs() < 1e-9, "{tilt}");
        assert!(out.saturated);
    }

    #[test]
    fn integrator_winds_and_is_clamped() {
        let g = Gains::tuned();
        let mut c = PositionController::new(g, belief());
        let s = VehicleState::at_rest(Vector3::new(0.0, 0.0, 0.9));
        for _ in 0..100_000 {
            c.update(&s, &hold(Vector3::new(0.0, 0.0, 1.0)), 0.01);
        }
        let ia = g.ki.component_mul(&c.integral());
        assert!((ia.z + g.integral_limit.z).abs() < 1e-9, "{ia}");
        c.reset();
        assert_eq!(c.integral(), Vector3::zeros());
    }

    #[test]
    fn yaw_reference_is_followed() {
        let mut c = PositionController::new(Gains::tuned(), belief());
        let s = VehicleState::at_rest(Vector3::zeros());
        let mut r = hold(Vector3::zeros());
        r.yaw = 0.7;
        let out = c.update(&s, &r, 0.01);
        let (_, _, yaw) = out.target.attitude.unwrap().euler_angles();
        assert!((yaw - 0.7).abs() < 1e-12);
    }

    #[test]
    fn jerk_feed_forward_has_the_right_sign() {
        // Jerk +x at hover: b3 must start tipping toward +x, i.e. a positive pitch rate about
        // body y (FLU: +y rotation tips z toward +x).
        let mut c = PositionController::new(Gains::tuned(), belief());
        let s = VehicleState::at_rest(Vector3::zeros());
        let mut r = hold(Vector3::zeros());
        r.jerk = Vector3::new(1.0, 0.0, 0.0);
        let w = c.update(&s, &r, 0.01).target.body_rates.unwrap();
        assert!(w.y > 0.0 && w.x.abs() < 1e-12, "{w}");
        assert!((w.y - 1.0 / GRAVITY).abs() < 1e-9);
    }
}

/// Latency compensation: predict the vehicle state over a known delay from the measured (old)
/// state and the accelerations the controller commanded since it was measured.
///
/// With motion-capture latency `d_m` the state is `d_m` old when it arrives; with radio latency
/// `d_r` a command acts `d_r` after it is sent. The controller should act on the state at
/// `t + d_r` from a measurement of `t − d_m`: the commands that shape that interval are the last
/// `(d_m + d_r) / dt` ones. Position and velocity are integrated through those commanded
/// accelerations (exact for piecewise-constant acceleration); attitude is rotated by the measured
/// body rates. With zero delay it is the identity.
#[derive(Debug, Clone)]
pub struct StatePredictor {
    /// Total delay to predict over, s.
    pub horizon: f64,
    dt: f64,
    history: std::collections::VecDeque<Vector3<f64>>,
}

impl StatePredictor {
    pub fn new(horizon: f64, dt: f64) -> Self {
        StatePredictor {
            horizon: horizon.max(0.0),
            dt,
            history: std::collections::VecDeque::new(),
        }
    }

    fn steps(&self) -> usize {
        if self.dt > 0.0 {
            (self.horizon / self.dt).round() as usize
        } else {
            0
        }
    }

    /// Remember the acceleration just commanded (F_des/m − g e3).
    pub fn record(&mut self, commanded_accel: Vector3<f64>) {
        let n = self.steps();
        if n == 0 {
            return;
        }
        self.history.push_back(commanded_accel);
        while self.history.len() > n {
            self.history.pop_front();
        }
    }

    /// The predicted state `horizon` seconds after `measured`.
    pub fn predict(&self, measured: &VehicleState) -> VehicleState {
        let n = self.steps();
        if n == 0 {
            return *measured;
        }
        let mut p = measured.position;
        let mut v = measured.velocity;
        // Before the history fills (start of flight) assume the missing commands were hover.
        let missing = n.saturating_sub(self.history.len());
        let zeros = std::iter::repeat_n(Vector3::zeros(), missing);
        for a in zeros.chain(self.history.iter().copied()) {
            p += v * self.dt + a * (0.5 * self.dt * self.dt);
            v += a * self.dt;
        }
        let h = n as f64 * self.dt;
        let attitude =
            measured.attitude * UnitQuaternion::from_scaled_axis(measured.body_rates * h);
        VehicleState {
            position: p,
            velocity: v,
            attitude,
            ..*measured
        }
    }
}

#[cfg(test)]
mod predictor_tests {
    use super::*;

    #[test]
    fn zero_horizon_is_identity() {
        let p = StatePredictor::new(0.0, 0.01);
        let mut s = VehicleState::at_rest(Vector3::new(1.0, 2.0, 3.0));
        s.velocity = Vector3::new(1.0, 0.0, 0.0);
        assert_eq!(p.predict(&s), s);
    }

    #[test]
    fn constant_acceleration_is_exact() {
        let dt = 0.01;
        let mut p = StatePredictor::new(0.04, dt);
        let a = Vector3::new(0.5, -1.0, 2.0);
        for _ in 0..10 {
            p.record(a);
        }
        let mut s = VehicleState::at_rest(Vector3::zeros());
        s.velocity = Vector3::new(1.0, 0.0, 0.0);
        let out = p.predict(&s);
        let h = 0.04;
        let want = s.velocity * h + a * (0.5 * h * h);
        assert!((out.position - want).norm() < 1e-12, "{}", out.position);
        assert!((out.velocity - (s.velocity + a * h)).norm() < 1e-12);
    }
}

#[cfg(test)]
pub(crate) mod test_support {
    use super::*;
    use crate::trajectory::FlatOutput;

    pub fn belief() -> VehicleBelief {
        VehicleBelief {
            mass: 0.03,
            max_thrust: Newtons(0.575),
            linear_drag: [0.0; 3],
            motor_time_constant: 0.06,
        }
    }

    pub fn hold(p: Vector3<f64>) -> FlatOutput {
        FlatOutput::hold(p, 0.0)
    }
}

#[cfg(test)]
mod integral_zone_tests {
    use super::*;
    use crate::trajectory::FlatOutput;

    #[test]
    fn large_errors_are_not_integrated() {
        let belief = VehicleBelief {
            mass: 0.03,
            max_thrust: Newtons(0.575),
            linear_drag: [0.0; 3],
            motor_time_constant: 0.0,
        };
        let mut c = PositionController::new(Gains::tuned(), belief);
        let s = VehicleState::at_rest(Vector3::zeros());
        let far = FlatOutput::hold(Vector3::new(0.0, 0.0, 0.5), 0.0);
        for _ in 0..100 {
            c.update(&s, &far, 0.01);
        }
        assert_eq!(c.integral(), Vector3::zeros());
        let near = FlatOutput::hold(Vector3::new(0.0, 0.0, 0.05), 0.0);
        c.update(&s, &near, 0.01);
        assert!((c.integral().z + 0.05 * 0.01).abs() < 1e-15);
    }
}
