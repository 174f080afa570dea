//! The onboard attitude/rate controller (CrazyFlie/PX4 style), run at 500 Hz by [`crate::sim`].
//!
//! * Attitude loop: the geometric error on SO(3) of Lee, Leok & McClamroch (2010),
//!   `e_R = ½ (R_dᵀR − RᵀR_d)^∨`, gives the rate setpoint `ω_sp = −kp_att ∘ e_R + RᵀR_d ω_ff`,
//!   clamped per axis to `max_rate`. Without an attitude (rates-only mode) `ω_sp` is the
//!   target's body rates.
//! * Rate loop: `M = J (kp_rate ∘ (ω_sp − ω) − kd_rate ∘ ω̇) + ω × Jω`, with `ω̇` the backward
//!   difference of the gyro between ticks (the CrazyFlie rate PID's D term on measurement). The
//!   `ω̇` term is what makes a fast loop possible through τ = 60 ms of motor lag: per axis the
//!   closed loop is `τ s³ + (1 + kd) s² + kp_rate s + kp_rate kp_att`, and without it the poles
//!   must sum to `1/τ ≈ 17 rad/s`. [`AttitudeGains::loop_radius`] checks this loop (in discrete
//!   time, as it runs) before a live gain change is accepted.
//! * Thrust: the collective from the documented curve `T = u T_max` (no tilt compensation, as on
//!   the real vehicle — the offboard loop owns that).
//! * Allocation: [`crate::dynamics::Mixer::allocate`] — roll/pitch first, then collective
//!   (shifted only as far as needed), yaw last.

use crate::dynamics::{Allocation, Mixer, Wrench};
use crate::params::VehicleParams;
use nalgebra::{Matrix3, Vector3};
use qp_wire::gains::AttitudeGains;
use qp_wire::state::{AttitudeTarget, VehicleState};

/// One controller tick's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeOutput {
    /// Rate setpoint, rad/s (FLU).
    pub rate_setpoint: Vector3<f64>,
    /// What the controller asked the mixer for.
    pub wrench: Wrench,
    /// What the mixer gave (within rotor limits).
    pub allocation: Allocation,
    /// Rotor speed commands, rad/s, motor order (nominal battery).
    pub rotor_speeds: [f64; 4],
}

/// The attitude + rate controller. Holds only the previous gyro sample.
#[derive(Debug, Clone)]
pub struct AttitudeController {
    gains: AttitudeGains,
    inertia: Vector3<f64>,
    max_thrust: f64,
    dt: f64,
    prev_rates: Option<Vector3<f64>>,
}

/// `½ (R_dᵀR − RᵀR_d)^∨`.
pub fn attitude_error(r: &Matrix3<f64>, rd: &Matrix3<f64>) -> Vector3<f64> {
    error_from_relative(&rd.tr_mul(r))
}

/// `½ (A − Aᵀ)^∨` for `A = R_dᵀR`.
fn error_from_relative(a: &Matrix3<f64>) -> Vector3<f64> {
    0.5 * Vector3::new(
        a[(2, 1)] - a[(1, 2)],
        a[(0, 2)] - a[(2, 0)],
        a[(1, 0)] - a[(0, 1)],
    )
}

impl AttitudeController {
    /// `dt`: the controller period, s.
    pub fn new(p: &VehicleParams, dt: f64) -> AttitudeController {
        AttitudeController {
            gains: p.attitude,
            inertia: Vector3::from(p.inertia),
            max_thrust: p.max_thrust().0,
            dt,
            prev_rates: None,
        }
    }

    pub fn gains(&self) -> &AttitudeGains {
        &self.gains
    }

    /// New gains from the next [`Self::update`] on. The gyro history is kept, so the D term
    /// sees no step (validation is the caller's: [`AttitudeGains::validate_for`]).
    pub fn set_gains(&mut self, gains: AttitudeGains) {
        self.gains = gains;
    }

    /// Forget the derivative history (after disarm or a state jump).
    pub fn reset(&mut self) {
        self.prev_rates = None;
    }

    /// One tick: the target (assumed sanitised) and the current state → rotor commands.
    pub fn update(
        &mut self,
        target: &AttitudeTarget,
        state: &VehicleState,
        mixer: &Mixer,
    ) -> AttitudeOutput {
        let g = &self.gains;
        let w = state.body_rates;
        let ff = target.body_rates.unwrap_or_else(Vector3::zeros);
        let mut w_sp = match target.attitude {
            Some(qd) => {
                let r = state.attitude.to_rotation_matrix().into_inner();
                let rd = qd.to_rotation_matrix().into_inner();
                let a = rd.tr_mul(&r); // R_dᵀR; its transpose RᵀR_d maps ff into the body
                let e = error_from_relative(&a);
                -Vector3::from(g.kp_att).component_mul(&e) + a.tr_mul(&ff)
            }
            None => ff,
        };
        for i in 0..3 {
            w_sp[i] = w_sp[i].clamp(-g.max_rate[i], g.max_rate[i]);
        }
        let w_dot = match self.prev_rates {
            Some(prev) => (w - prev) / self.dt,
            None => Vector3::zeros(),
        };
        self.prev_rates = Some(w);
        let alpha = Vector3::from(g.kp_rate).component_mul(&(w_sp - w))
            - Vector3::from(g.kd_rate).component_mul(&w_dot);
        let jw = self.inertia.component_mul(&w);
        let moment = self.inertia.component_mul(&alpha) + w.cross(&jw);
        let wrench = Wrench {
            thrust: target.thrust.clamped().0 * self.max_thrust,
            moment,
        };
        let allocation = mixer.allocate(&wrench);
        AttitudeOutput {
            rate_setpoint: w_sp,
            wrench,
            allocation,
            rotor_speeds: mixer.rotor_speeds(&allocation.rotor_thrusts),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn error_is_zero_at_target_and_signed_correctly() {
        let rd = Rotation3::from_euler_angles(0.1, 0.2, 0.3).into_inner();
        assert!(attitude_error(&rd, &rd).norm() < 1e-15);
        // Body rolled +θ past the target → positive x error → negative roll-rate setpoint.
        let th = 0.4;
        let r = rd * Rotation3::from_euler_angles(th, 0.0, 0.0).into_inner();
        let e = attitude_error(&r, &rd);
        assert!((e.x - th.sin()).abs() < 1e-12 && e.y.abs() < 1e-12 && e.z.abs() < 1e-12);
    }

    #[test]
    fn rates_only_mode_commands_the_target_rates() {
        let p = VehicleParams::preset("crazyflie").unwrap();
        let mixer = Mixer::new(&p);
        let mut c = AttitudeController::new(&p, 0.002);
        let s = VehicleState::at_rest(Vector3::zeros());
        let t = AttitudeTarget {
            attitude: None,
            body_rates: Some(Vector3::new(1.0, -0.5, 0.2)),
            thrust: p.hover_thrust(),
        };
        let out = c.update(&t, &s, &mixer);
        assert_eq!(out.rate_setpoint, Vector3::new(1.0, -0.5, 0.2));
        assert!(out.wrench.moment.x > 0.0 && out.wrench.moment.y < 0.0);
        assert!((out.wrench.thrust - p.mass * qp_wire::units::GRAVITY).abs() < 1e-12);
    }
}
