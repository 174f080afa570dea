//! The geometric SE(3) position controller (Lee, Leok & McClamroch; Mellinger & Kumar), as in the
//! seed report's eqs. 1–4, running offboard at the control rate:
//!
//! ```text
//! r̈_des = r̈_T − K_d (ṙ − ṙ_T) − K_p (r − r_T) − K_i ∫(r − r_T)      (1, + integral)
//! F_des = m r̈_des + m g e3                                           (2)
//! b3    = R e3                                                        (3)
//! u1    = b3ᵀ F_des                                                   (4)
//! ```
//! The desired attitude has b3_des ∥ F_des and the trajectory's yaw; the feed-forward body rates
//! come from the reference jerk (differential flatness). The output is exactly what
//! `SET_ATTITUDE_TARGET` carries: attitude, body rates, normalised thrust.
//!
//! Pure: no I/O, no clock. The caller passes `dt`.

use super::{ControlLimits, ControlOutput, Gains, VehicleBelief};
use crate::trajectory::FlatOutput;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use qp_wire::units::GRAVITY;
use qp_wire::{AttitudeTarget, Newtons, NormThrust, VehicleState};

/// The SE(3) position controller with integral action.
#[derive(Debug, Clone)]
pub struct PositionController {
    pub gains: Gains,
    pub belief: VehicleBelief,
    pub limits: ControlLimits,
    integral: Vector3<f64>,
}

impl PositionController {
    pub fn new(gains: Gains, belief: VehicleBelief) -> Self {
        PositionController {
            gains,
            belief,
            limits: ControlLimits::default(),
            integral: Vector3::zeros(),
        }
    }

    /// Forget the integrator (e.g. on a mode change).
    pub fn reset(&mut self) {
        self.integral = Vector3::zeros();
    }

    /// The integrated position error, m·s.
    pub fn integral(&self) -> Vector3<f64> {
        self.integral
    }

    /// Compute the attitude/thrust setpoint for `state` tracking `reference`; `dt` is the time
    /// since the previous call (for the integrator).
    pub fn update(
        &mut self,
        state: &VehicleState,
        reference: &FlatOutput,
        dt: f64,
    ) -> ControlOutput {
        let g = &self.gains;
        let m = self.belief.mass;
        let e_p = state.position - reference.pos;
        let e_v = state.velocity - reference.vel;

        let integral_accel = g.ki.component_mul(&self.integral);
        // Feed-forward of what the reference gives and the vehicle file says: the drag of the
        // reference's velocity (in the body frame of the measured attitude). At race speed it
        // is most of the error otherwise (0.01 N/(m/s) on 30 g: 1.3 m/s² at 4 m/s). (Leading the
        // whole acceleration by the motor time constant was tried and made tracking worse: the
        // onboard attitude loop already answers the lag of the tilt; only the collective is led,
        // below.)
        let r = state.attitude;
        let drag = Vector3::from(self.belief.linear_drag);
        let drag_acc = r * drag.component_mul(&(r.inverse() * reference.vel)) / m;
        let a_ff = reference.acc + drag_acc;
        let mut a_des = a_ff - g.kd.component_mul(&e_v) - g.kp.component_mul(&e_p) - integral_accel;

        // Eq. 2 with the tilt and minimum-lift limits: keep the vertical component (altitude
        // first), shrink the horizontal one.
        let mut saturated = false;
        let min_fz = self.limits.min_lift_fraction * GRAVITY;
        let mut fz = a_des.z + GRAVITY;
        if fz < min_fz {
            fz = min_fz;
            saturated = true;
        }
        let horiz = Vector3::new(a_des.x, a_des.y, 0.0);
        let max_h = fz * self.limits.max_tilt.tan();
        let h = horiz.norm();
        let horiz = if h > max_h {
            saturated = true;
            horiz * (max_h / h)
        } else {
            horiz
        };
        a_des = Vector3::new(horiz.x, horiz.y, fz - GRAVITY);
        let force = m * (a_des + Vector3::z() * GRAVITY);

        // Desired attitude: b3 along the force, b1 toward the yaw heading.
        let b3_des = force.normalize();
        let b1_c = Vector3::new(reference.yaw.cos(), reference.yaw.sin(), 0.0);
        let b2_des = b3_des.cross(&b1_c).normalize();
        let b1_des = b2_des.cross(&b3_des);
        let r_des =
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[b1_des, b2_des, b3_des]));
        let q_des = UnitQuaternion::from_rotation_matrix(&r_des);

        // Eqs. 3–4: project onto the current body z axis.
        let b3 = state.attitude * Vector3::z();
        // The motors reach a thrust command only after their lag τ (first order: thrust
        // ≈ command delayed by τ), which the onboard loop answers for the attitude but not for
        // the collective. Lead the reference's part of it by τ: the rate of change of the
        // feed-forward thrust, m b3_desᵀ j. Without it the end of a fast descent left the
        // vehicle rising at 0.07 m/s and a 0.3 s altitude swing (race grid_forest).
        let lead = self.belief.motor_time_constant * m * b3_des.dot(&reference.jerk);
        let u1 = (force.dot(&b3) + lead).max(0.0);
        let u_raw = u1 / self.belief.max_thrust.0;
        let thrust = NormThrust(u_raw).clamped();
        if u_raw > 1.0 || u_raw <= 0.0 {
            saturated = true;
        }

        // Feed-forward body rates from jerk (Mellinger & Kumar 2011): ḃ3 = ω × b3.
        let c = force.norm() / m;
        let j = reference.jerk;
        let h_w = (j - b3_des * b3_des.dot(&j)) / c;
        let body_rates = Vector3::new(
            -h_w.dot(&b2_des),
            h_w.dot(&b1_des),
            reference.yaw_rate * b3_des.z,
        );

        // Anti-windup: integrate only when the command is not saturated, or when the error
        // would unwind the integrator; clamp the contribution either way.
        if dt > 0.0 && dt.is_finite() {
            for i in 0..3 {
                let unwinding = e_p[i] * self.integral[i] < 0.0;
                let in_zone = e_p[i].abs() <= self.limits.integral_zone;
                if in_zone && (!saturated || unwinding) {
                    self.integral[i] += e_p[i] * dt;
                }
                if g.ki[i] > 0.0 {
                    let lim = g.integral_limit[i] / g.ki[i];
                    self.integral[i] = self.integral[i].clamp(-lim, lim);
                } else {
                    self.integral[i] = 0.0;
                }
            }
        }

        ControlOutput {
            target: AttitudeTarget {
                attitude: Some(q_des),
                body_rates: Some(body_rates),
                thrust,
            },
            force,
            thrust: Newtons(u1),
            saturated,
            integral_accel,
        }
    }
}
