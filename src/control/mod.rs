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

pub mod indi;
pub mod mellinger;
pub mod pid;
pub mod se3;

pub use se3::PositionController;

use crate::trajectory::FlatOutput;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use qp_sitl::controller_gains::ControllerGains;
use qp_wire::state::ImuReading;
use qp_wire::units::GRAVITY;
use qp_wire::{AttitudeTarget, Newtons, NormThrust, VehicleState};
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
    /// loop): PD critically damped (ζ ≈ 1) at 5 rad/s horizontally and 5.5 rad/s in z, plus an
    /// integrator whose slowest closed-loop poles sit near 1.5 rad/s (s³ + K_d s² + K_p s + K_i),
    /// fast enough to remove a 20 % mass error within 3 s. Measured on the maze (in-process,
    /// `crazyflie` preset): K_p 12 / K_d 6 / K_i 4 gave 1.20 cm RMS, 2.83 cm max; K_p 25 / K_d 10
    /// with K_i 4 gave 0.66 / 1.22 cm; with these K_i 0.43 / 1.21 cm, and with +20 % mass
    /// 1.10 / 5.15 cm (K_i 4: 2.15 / 5.84 cm).
    pub fn tuned() -> Self {
        Gains {
            kp: Vector3::new(25.0, 25.0, 30.0),
            kd: Vector3::new(10.0, 10.0, 11.0),
            ki: Vector3::new(20.0, 20.0, 40.0),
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
    /// The motors' first-order time constant, s (the vehicle file's): the INDI controller's
    /// actuator model.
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

/// Which position controller flies (`--controller`, GCS `QP_CTRL` = its index in [`Self::ALL`]).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Geometric SE(3) with integral (Lee et al.): the default.
    #[default]
    Se3,
    /// Cascaded PID (PX4 mc_pos_control, CrazyFlie position_controller_pid).
    Pid,
    /// Mellinger & Kumar 2011 (CrazyFlie controller_mellinger).
    Mellinger,
    /// Incremental nonlinear dynamic inversion on acceleration, from the IMU.
    Indi,
}

impl ControllerKind {
    /// Every controller, in `QP_CTRL` order.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Se3,
        ControllerKind::Pid,
        ControllerKind::Mellinger,
        ControllerKind::Indi,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Se3 => "se3",
            ControllerKind::Pid => "pid",
            ControllerKind::Mellinger => "mellinger",
            ControllerKind::Indi => "indi",
        }
    }

    /// The `QP_CTRL` value.
    pub fn index(self) -> usize {
        Self::ALL.iter().position(|k| *k == self).expect("in ALL")
    }

    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let known: Vec<_> = Self::ALL.iter().map(|k| k.name()).collect();
                format!("unknown controller {s:?} (known: {})", known.join(", "))
            })
    }
}

/// One position controller of any kind: the flight loop, the commander and the step test
/// drive it through the same calls.
#[derive(Debug, Clone)]
pub enum Controller {
    Se3(PositionController),
    Pid(pid::PidController),
    Mellinger(mellinger::MellingerController),
    Indi(indi::IndiController),
}

impl Controller {
    /// A `kind` controller: SE(3) with `se3` gains, the others with the vehicle file's.
    pub fn new(
        kind: ControllerKind,
        se3: Gains,
        file: &ControllerGains,
        belief: VehicleBelief,
    ) -> Self {
        match kind {
            ControllerKind::Se3 => Controller::Se3(PositionController::new(se3, belief)),
            ControllerKind::Pid => Controller::Pid(pid::PidController::new(file.pid, belief)),
            ControllerKind::Mellinger => {
                Controller::Mellinger(mellinger::MellingerController::new(file.mellinger, belief))
            }
            ControllerKind::Indi => Controller::Indi(indi::IndiController::new(file.indi, belief)),
        }
    }

    pub fn kind(&self) -> ControllerKind {
        match self {
            Controller::Se3(_) => ControllerKind::Se3,
            Controller::Pid(_) => ControllerKind::Pid,
            Controller::Mellinger(_) => ControllerKind::Mellinger,
            Controller::Indi(_) => ControllerKind::Indi,
        }
    }

    /// The attitude/thrust setpoint for `state` tracking `reference`; `dt` is the time since
    /// the previous call.
    pub fn update(
        &mut self,
        state: &VehicleState,
        reference: &FlatOutput,
        dt: f64,
    ) -> ControlOutput {
        match self {
            Controller::Se3(c) => c.update(state, reference, dt),
            Controller::Pid(c) => c.update(state, reference, dt),
            Controller::Mellinger(c) => c.update(state, reference, dt),
            Controller::Indi(c) => c.update(state, reference, dt),
        }
    }

    /// The vehicle's latest IMU report, before [`Self::update`] (only INDI uses it).
    pub fn observe_imu(&mut self, imu: &ImuReading) {
        if let Controller::Indi(c) = self {
            c.observe_imu(imu);
        }
    }

    /// Forget integrators and filters (e.g. on a mode change).
    pub fn reset(&mut self) {
        match self {
            Controller::Se3(c) => c.reset(),
            Controller::Pid(c) => c.reset(),
            Controller::Mellinger(c) => c.reset(),
            Controller::Indi(c) => c.reset(),
        }
    }

    pub fn belief(&self) -> &VehicleBelief {
        match self {
            Controller::Se3(c) => &c.belief,
            Controller::Pid(c) => &c.belief,
            Controller::Mellinger(c) => &c.belief,
            Controller::Indi(c) => &c.belief,
        }
    }

    pub fn limits_mut(&mut self) -> &mut ControlLimits {
        match self {
            Controller::Se3(c) => &mut c.limits,
            Controller::Pid(c) => &mut c.limits,
            Controller::Mellinger(c) => &mut c.limits,
            Controller::Indi(c) => &mut c.limits,
        }
    }

    /// The SE(3) gains, when this is the SE(3) controller.
    pub fn se3_gains(&self) -> Option<&Gains> {
        match self {
            Controller::Se3(c) => Some(&c.gains),
            _ => None,
        }
    }

    /// New SE(3) gains (ignored by the other controllers, whose gains are the vehicle file's).
    pub fn set_se3_gains(&mut self, gains: Gains) {
        if let Controller::Se3(c) = self {
            c.gains = gains;
        }
    }
}

/// The drag of the reference's velocity as an acceleration, in the body frame of the measured
/// attitude (what the vehicle file says of its drag): the feed-forward every controller but
/// INDI (which measures it) adds.
pub(crate) fn drag_feed_forward(
    belief: &VehicleBelief,
    attitude: &UnitQuaternion<f64>,
    vel_ref: &Vector3<f64>,
) -> Vector3<f64> {
    let drag = Vector3::from(belief.linear_drag);
    attitude * drag.component_mul(&(attitude.inverse() * vel_ref)) / belief.mass
}

/// The tilt and minimum-lift limits on a desired acceleration (ENU, without gravity): keep the
/// vertical component (altitude first), shrink the horizontal one. Returns the limited
/// acceleration and whether a limit acted.
pub(crate) fn limit_acceleration(a: Vector3<f64>, limits: &ControlLimits) -> (Vector3<f64>, bool) {
    let mut saturated = false;
    let min_fz = limits.min_lift_fraction * GRAVITY;
    let mut fz = a.z + GRAVITY;
    if fz < min_fz {
        fz = min_fz;
        saturated = true;
    }
    let horiz = Vector3::new(a.x, a.y, 0.0);
    let max_h = fz * limits.max_tilt.tan();
    let h = horiz.norm();
    let horiz = if h > max_h {
        saturated = true;
        horiz * (max_h / h)
    } else {
        horiz
    };
    (Vector3::new(horiz.x, horiz.y, fz - GRAVITY), saturated)
}

/// The desired rotation with b3 along `force` and b1 toward the heading `yaw` (Lee et al.,
/// Mellinger & Kumar: b2 = b3 × x_C normalised, b1 = b2 × b3).
pub(crate) fn attitude_for(force: &Vector3<f64>, yaw: f64) -> Rotation3<f64> {
    let b3 = force.normalize();
    let b1_c = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let b2 = b3.cross(&b1_c).normalize();
    let b1 = b2.cross(&b3);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[b1, b2, b3]))
}

/// Feed-forward body rates from the reference jerk (differential flatness, Mellinger & Kumar
/// 2011): h_ω = (j − (b3·j) b3)/c, ω = (−h_ω·b2, h_ω·b1, ψ̇ b3·e3).
pub(crate) fn jerk_rates(
    r_des: &Rotation3<f64>,
    force: &Vector3<f64>,
    mass: f64,
    reference: &FlatOutput,
) -> Vector3<f64> {
    let m = r_des.matrix();
    let (b1, b2, b3) = (m.column(0), m.column(1), m.column(2));
    let c = force.norm() / mass;
    let j = reference.jerk;
    let h_w = (j - b3 * b3.dot(&j)) / c;
    Vector3::new(-h_w.dot(&b2), h_w.dot(&b1), reference.yaw_rate * b3.z)
}

/// Normalised thrust for a collective force of `newtons`, clamped; `true` when it clamped.
pub(crate) fn normalise_thrust(newtons: f64, belief: &VehicleBelief) -> (NormThrust, bool) {
    let u = newtons / belief.max_thrust.0;
    (NormThrust(u).clamped(), u > 1.0 || u <= 0.0)
}

/// The target of an attitude, feed-forward rates and normalised thrust.
pub(crate) fn target(
    r_des: &Rotation3<f64>,
    body_rates: Vector3<f64>,
    thrust: NormThrust,
) -> AttitudeTarget {
    AttitudeTarget {
        attitude: Some(UnitQuaternion::from_rotation_matrix(r_des)),
        body_rates: Some(body_rates),
        thrust,
    }
}

#[cfg(test)]
pub(crate) mod test_support {
    use super::*;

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
mod kind_tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_is_an_error() {
        for (i, k) in ControllerKind::ALL.into_iter().enumerate() {
            assert_eq!(k.to_string().parse::<ControllerKind>(), Ok(k));
            assert_eq!(k.index(), i);
            assert_eq!(ControllerKind::from_index(i), Some(k));
        }
        let e = "lqr".parse::<ControllerKind>().unwrap_err();
        assert!(e.contains("se3, pid, mellinger, indi"), "{e}");
        assert_eq!(ControllerKind::from_index(4), None);
    }

    #[test]
    fn every_kind_builds_and_hovers_level() {
        let file = ControllerGains::default();
        for k in ControllerKind::ALL {
            let mut c = Controller::new(k, Gains::tuned(), &file, test_support::belief());
            assert_eq!(c.kind(), k);
            let s = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
            let out = c.update(&s, &test_support::hold(s.position), 0.01);
            assert!(
                (out.thrust.0 - 0.03 * GRAVITY).abs() < 1e-12,
                "{k}: {}",
                out.thrust.0
            );
            assert!(out.target.attitude.unwrap().angle() < 1e-12, "{k}");
        }
    }
}
