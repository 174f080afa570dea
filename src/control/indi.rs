//! Incremental nonlinear dynamic inversion on acceleration (Smeur, de Croon & Chu 2018; Tal &
//! Karaman 2020): instead of trusting a model of every force on the vehicle, measure the
//! specific force it achieves and command only the increment to the one wanted.
//!
//! ```text
//! a_des = r̈_T − K_d (ṙ − ṙ_T) − K_p (r − r_T)                  PD + reference feed-forward
//! s_f   = LPF(R a_IMU)                      measured specific force (IMU, world frame)
//! τ_f   = LPF(T̂ R e3 / m)                   what the commanded thrust should have produced
//! F/m   = a_des + g e3 − (s_f − τ_f)         the increment: remove what the model misses
//! ```
//! `T̂` is the commanded collective through the believed motor lag (first order, the vehicle
//! file's time constant: Smeur's actuator model), and the same low-pass filter on both signals
//! keeps them synchronous, so `s_f − τ_f` is a filtered estimate of every unmodelled force —
//! drag, mass or thrust mismatch, wind — and no integrator or drag model is needed. Only what
//! the vehicle reports is used: the IMU's specific force (`HIGHRES_IMU`) and the attitude of
//! the state stream. Without an IMU reading the increment stays at its last value (zero at
//! first) and the controller is a PD with feed-forward. Attitude, thrust projection and
//! jerk feed-forward are the SE(3) controller's.

use super::common::{attitude_for, jerk_rates, limit_acceleration, normalise_thrust, target};
use super::{ControlLimits, ControlOutput, VehicleBelief};
use crate::trajectory::FlatOutput;
use nalgebra::Vector3;
use qp_sitl::controller_gains::IndiGains;
use qp_wire::state::ImuReading;
use qp_wire::units::GRAVITY;
use qp_wire::{Newtons, VehicleState};

/// INDI on acceleration with IMU feedback.
#[derive(Debug, Clone)]
pub struct IndiController {
    pub gains: IndiGains,
    pub belief: VehicleBelief,
    pub limits: ControlLimits,
    imu: Option<ImuReading>,
    /// Filtered measured specific force, world frame, m/s².
    measured_f: Option<Vector3<f64>>,
    /// Filtered modelled specific force of the thrust, world frame, m/s².
    modelled_f: Option<Vector3<f64>>,
    /// The actuator model's collective thrust, N (`None`: assume hover).
    thrust_model: Option<f64>,
}

impl IndiController {
    pub fn new(gains: IndiGains, belief: VehicleBelief) -> Self {
        IndiController {
            gains,
            belief,
            limits: ControlLimits::default(),
            imu: None,
            measured_f: None,
            modelled_f: None,
            thrust_model: None,
        }
    }

    pub fn reset(&mut self) {
        self.imu = None;
        self.measured_f = None;
        self.modelled_f = None;
        self.thrust_model = None;
    }

    /// The vehicle's latest IMU report; used by the next [`Self::update`].
    pub fn observe_imu(&mut self, imu: &ImuReading) {
        self.imu = Some(*imu);
    }

    /// The filtered estimate of the unmodelled specific force, world frame, m/s².
    pub fn increment(&self) -> Vector3<f64> {
        match (self.measured_f, self.modelled_f) {
            (Some(a), Some(b)) => a - b,
            _ => Vector3::zeros(),
        }
    }

    fn filter(state: &mut Option<Vector3<f64>>, x: Vector3<f64>, alpha: f64) {
        *state = Some(match *state {
            None => x,
            Some(y) => y + (x - y) * alpha,
        });
    }

    pub fn update(
        &mut self,
        state: &VehicleState,
        reference: &FlatOutput,
        dt: f64,
    ) -> ControlOutput {
        let g = &self.gains;
        let m = self.belief.mass;
        let hover = m * GRAVITY;
        // Filter the measurement and the model of this tick together.
        if let Some(imu) = self.imu.take() {
            let alpha = if dt > 0.0 && dt.is_finite() {
                1.0 - (-2.0 * std::f64::consts::PI * g.filter_hz * dt).exp()
            } else {
                1.0
            };
            let b3 = state.attitude * Vector3::z();
            let measured = state.attitude * imu.accel_body;
            let modelled = b3 * (self.thrust_model.unwrap_or(hover) / m);
            Self::filter(&mut self.measured_f, measured, alpha);
            Self::filter(&mut self.modelled_f, modelled, alpha);
        }
        let increment = self.increment();

        let e_p = state.position - reference.pos;
        let e_v = state.velocity - reference.vel;
        let a_des = reference.acc
            - Vector3::from(g.kd).component_mul(&e_v)
            - Vector3::from(g.kp).component_mul(&e_p);
        let (a_cmd, saturated) = limit_acceleration(a_des - increment, &self.limits);
        let force = m * (a_cmd + Vector3::z() * GRAVITY);
        let r_des = attitude_for(&force, reference.yaw);
        let b3 = state.attitude * Vector3::z();
        let u1 = force.dot(&b3).max(0.0);
        let (thrust, clamped) = normalise_thrust(u1, &self.belief);

        // The actuator model: the collective follows the (clamped) command with the motor lag.
        let commanded = thrust.0 * self.belief.max_thrust.0;
        let tau = self.belief.motor_time_constant;
        let prev = self.thrust_model.unwrap_or(hover);
        self.thrust_model = Some(if tau > 0.0 && dt > 0.0 && dt.is_finite() {
            prev + (commanded - prev) * (1.0 - (-dt / tau).exp())
        } else {
            commanded
        });

        ControlOutput {
            target: target(&r_des, jerk_rates(&r_des, &force, m, reference), thrust),
            force,
            thrust: Newtons(u1),
            saturated: saturated || clamped,
            integral_accel: -increment,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{belief, hold};
    use super::*;
    use qp_wire::SimTime;

    fn imu(accel_body: Vector3<f64>) -> ImuReading {
        ImuReading {
            time: SimTime(0.0),
            accel_body,
            gyro_body: Vector3::zeros(),
        }
    }

    #[test]
    fn hover_is_exactly_hover_thrust_and_level() {
        let mut c = IndiController::new(IndiGains::default(), belief());
        let s = VehicleState::at_rest(Vector3::new(1.0, 2.0, 1.0));
        for _ in 0..50 {
            // At hover the IMU reads exactly the hover thrust's specific force.
            c.observe_imu(&imu(Vector3::new(0.0, 0.0, GRAVITY)));
            let out = c.update(&s, &hold(s.position), 0.01);
            assert!(
                (out.thrust.0 - 0.03 * GRAVITY).abs() < 1e-12,
                "{}",
                out.thrust.0
            );
            assert!(out.target.attitude.unwrap().angle() < 1e-12);
            assert!(!out.saturated);
        }
        assert!(c.increment().norm() < 1e-12);
    }

    #[test]
    fn position_error_accelerates_toward_the_reference() {
        let mut c = IndiController::new(IndiGains::default(), belief());
        let s = VehicleState::at_rest(Vector3::zeros());
        let out = c.update(&s, &hold(Vector3::new(0.1, 0.0, 0.0)), 0.01);
        assert!((out.force.x - 0.03 * IndiGains::default().kp[0] * 0.1).abs() < 1e-12);
        assert!((out.target.attitude.unwrap() * Vector3::z()).x > 0.0);
    }

    /// A constant external force (wind, a heavier vehicle) starts acting on a vehicle held at
    /// its reference: the IMU sees thrust plus the force; within ten ticks (0.1 s) INDI
    /// commands a force that cancels 99 % of it, with no integrator.
    #[test]
    fn an_external_force_is_removed_within_ten_ticks() {
        let b = belief();
        let mut c = IndiController::new(IndiGains::default(), b);
        let s = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
        let f_ext = Vector3::new(0.004, -0.002, -0.006); // N (−0.006 N: 2 % more weight)
        let tau = b.motor_time_constant;
        let mut thrust = b.mass * GRAVITY; // the vehicle's real collective, N
        let hover = Vector3::z() * b.mass * GRAVITY;
        let mut last = None;
        for tick in 0..30 {
            let f = if tick >= 20 { f_ext } else { Vector3::zeros() };
            // Level vehicle: the thrust is along z; the IMU measures all non-gravity forces.
            c.observe_imu(&imu((Vector3::z() * thrust + f) / b.mass));
            let o = c.update(&s, &hold(s.position), 0.01);
            thrust += (o.target.thrust.0 * b.max_thrust.0 - thrust) * (1.0 - (-0.01 / tau).exp());
            if tick < 20 {
                assert!((o.force - hover).norm() < 1e-12, "tick {tick}");
            } else if tick == 20 {
                // The filter passes a part of the step at once, not all of it.
                let part = (hover - o.force).dot(&f_ext) / f_ext.norm_squared();
                assert!(part > 0.2 && part < 0.6, "{part}");
            }
            last = Some(o);
        }
        let want = hover - f_ext;
        let left = (last.unwrap().force - want).norm() / f_ext.norm();
        assert!(left < 0.01, "{:.2} % of the force left", left * 100.0);
    }

    #[test]
    fn reset_forgets_the_increment() {
        let mut c = IndiController::new(IndiGains::default(), belief());
        let s = VehicleState::at_rest(Vector3::zeros());
        c.observe_imu(&imu(Vector3::new(1.0, 0.0, GRAVITY)));
        c.update(&s, &hold(s.position), 0.01);
        c.observe_imu(&imu(Vector3::new(1.0, 0.0, GRAVITY)));
        c.update(&s, &hold(s.position), 0.01);
        assert!(c.increment().x > 0.0);
        c.reset();
        assert_eq!(c.increment(), Vector3::zeros());
    }
}
