//! Mellinger & Kumar 2011 ("Minimum snap trajectory generation and control for quadrotors") as
//! the CrazyFlie firmware's `controller_mellinger.c` runs it, with its outer attitude loop ending
//! in body rates because the attitude loop here is onboard (500 Hz), behind
//! `SET_ATTITUDE_TARGET`:
//!
//! ```text
//! F_des = m r̈_T + m g e3 + K_p e_r + K_d e_v + K_i ∫e_r      (gains on force, N/m; ∫ clamped,
//!                                                              and only near the reference)
//! u1    = F_des · R e3
//! R_des : z_B = F_des/|F_des|, y_B = z_B × x_C(ψ_T)/|…|, x_B = y_B × z_B
//! e_R   = ½ (R_desᵀ R − Rᵀ R_des)^∨
//! ω_cmd = ω_ff(h_ω) − K_R e_R,  h_ω = m/u1 (ȷ_T − (z_B·ȷ_T) z_B)
//! ```
//! (e_r = r_T − r, e_v = ṙ_T − ṙ, as the firmware.) The setpoint carries R_des, ω_cmd and u1.
//! The drag of the reference velocity is fed forward as in the SE(3) controller.

use super::common::{
    attitude_for, drag_feed_forward, jerk_rates, limit_acceleration, normalise_thrust, target,
};
use super::{ControlLimits, ControlOutput, VehicleBelief};
use crate::trajectory::FlatOutput;
use nalgebra::{Rotation3, Vector3};
use qp_sitl::controller_gains::MellingerGains;
use qp_wire::units::GRAVITY;
use qp_wire::{Newtons, VehicleState};

/// The Mellinger controller with its integral and attitude-error loop.
#[derive(Debug, Clone)]
pub struct MellingerController {
    pub gains: MellingerGains,
    pub belief: VehicleBelief,
    pub limits: ControlLimits,
    /// The integrated position error r_T − r, m·s (clamped to `i_range`).
    i_error: Vector3<f64>,
}

/// Mellinger's attitude error e_R = ½ (R_desᵀ R − Rᵀ R_des)^∨, body frame.
pub fn attitude_error(r_des: &Rotation3<f64>, r: &Rotation3<f64>) -> Vector3<f64> {
    let e =
        (r_des.matrix().transpose() * r.matrix() - r.matrix().transpose() * r_des.matrix()) * 0.5;
    Vector3::new(e[(2, 1)], e[(0, 2)], e[(1, 0)])
}

impl MellingerController {
    pub fn new(gains: MellingerGains, belief: VehicleBelief) -> Self {
        MellingerController {
            gains,
            belief,
            limits: ControlLimits::default(),
            i_error: Vector3::zeros(),
        }
    }

    pub fn reset(&mut self) {
        self.i_error = Vector3::zeros();
    }

    /// The integrated position error, m·s.
    pub fn integral(&self) -> Vector3<f64> {
        self.i_error
    }

    pub fn update(
        &mut self,
        state: &VehicleState,
        reference: &FlatOutput,
        dt: f64,
    ) -> ControlOutput {
        let g = &self.gains;
        let m = self.belief.mass;
        let (kp, kd, ki) = (
            Vector3::from(g.kp),
            Vector3::from(g.kd),
            Vector3::from(g.ki),
        );
        let e_r = reference.pos - state.position;
        let e_v = reference.vel - state.velocity;
        // The firmware integrates, then clamps to ±i_range; here, like the SE(3) controller,
        // only while the axis is within the shared `integral_zone` (a step is feedback's job:
        // integrating it overshot a 0.5 m z step by 18 %).
        if dt > 0.0 && dt.is_finite() {
            for i in 0..3 {
                if e_r[i].abs() <= self.limits.integral_zone {
                    self.i_error[i] += e_r[i] * dt;
                }
                self.i_error[i] = self.i_error[i].clamp(-g.i_range[i], g.i_range[i]);
            }
        }
        let integral_accel = ki.component_mul(&self.i_error) / m;
        let a_ff = reference.acc + drag_feed_forward(&self.belief, &state.attitude, &reference.vel);
        let feedback = kp.component_mul(&e_r) + kd.component_mul(&e_v);
        let (a_des, saturated) =
            limit_acceleration(a_ff + feedback / m + integral_accel, &self.limits);
        let force = m * (a_des + Vector3::z() * GRAVITY);

        let r_des = attitude_for(&force, reference.yaw);
        let r = state.attitude.to_rotation_matrix();
        let b3 = state.attitude * Vector3::z();
        let u1 = force.dot(&b3).max(0.0);
        let (thrust, clamped) = normalise_thrust(u1, &self.belief);

        let e_rot = attitude_error(&r_des, &r);
        let body_rates =
            jerk_rates(&r_des, &force, m, reference) - Vector3::from(g.kr).component_mul(&e_rot);
        ControlOutput {
            target: target(&r_des, body_rates, thrust),
            force,
            thrust: Newtons(u1),
            saturated: saturated || clamped,
            integral_accel,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{belief, hold};
    use super::*;
    use nalgebra::UnitQuaternion;

    fn ctrl() -> MellingerController {
        MellingerController::new(MellingerGains::default(), belief())
    }

    #[test]
    fn hover_is_exactly_hover_thrust_and_level() {
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::new(1.0, 2.0, 1.0));
        let out = c.update(&s, &hold(s.position), 0.01);
        assert_eq!(out.thrust.0, 0.03 * GRAVITY);
        assert!(out.target.attitude.unwrap().angle() < 1e-12);
        assert_eq!(out.target.body_rates.unwrap(), Vector3::zeros());
        assert!(!out.saturated);
    }

    #[test]
    fn position_error_accelerates_toward_the_reference() {
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::zeros());
        let out = c.update(&s, &hold(Vector3::new(0.1, 0.0, 0.0)), 0.0);
        // F_x = K_p,x e_x exactly (no integral at dt = 0).
        assert!((out.force.x - MellingerGains::default().kp[0] * 0.1).abs() < 1e-12);
        let b3 = out.target.attitude.unwrap() * Vector3::z();
        assert!(b3.x > 0.0 && b3.y.abs() < 1e-12);
    }

    #[test]
    fn attitude_error_of_a_known_rotation() {
        // R = R_des · Rx(θ): e_R = sin θ about body x; the command rolls back.
        let theta = 0.3;
        let r_des = Rotation3::from_euler_angles(0.0, 0.0, 0.8);
        let r = r_des * Rotation3::from_axis_angle(&Vector3::x_axis(), theta);
        let e = attitude_error(&r_des, &r);
        assert!(
            (e - Vector3::new(theta.sin(), 0.0, 0.0)).norm() < 1e-12,
            "{e}"
        );
        let r = r_des * Rotation3::from_axis_angle(&Vector3::y_axis(), -theta);
        let e = attitude_error(&r_des, &r);
        assert!(
            (e - Vector3::new(0.0, -theta.sin(), 0.0)).norm() < 1e-12,
            "{e}"
        );
        assert_eq!(attitude_error(&r_des, &r_des), Vector3::zeros());

        let mut c = ctrl();
        let mut s = VehicleState::at_rest(Vector3::zeros());
        s.attitude = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.2);
        let w = c
            .update(&s, &hold(Vector3::zeros()), 0.0)
            .target
            .body_rates
            .unwrap();
        let kr = MellingerGains::default().kr[0];
        assert!((w.x + kr * 0.2f64.sin()).abs() < 1e-12, "{w}");
    }

    #[test]
    fn integral_is_clamped_to_its_range() {
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::zeros());
        for _ in 0..10_000 {
            c.update(&s, &hold(Vector3::new(0.0, 0.0, 0.05)), 0.01);
        }
        assert_eq!(c.integral().z, MellingerGains::default().i_range[2]);
        c.reset();
        assert_eq!(c.integral(), Vector3::zeros());
    }

    #[test]
    fn jerk_feed_forward_tips_toward_the_jerk() {
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::zeros());
        let mut r = hold(Vector3::zeros());
        r.jerk = Vector3::new(1.0, 0.0, 0.0);
        let w = c.update(&s, &r, 0.0).target.body_rates.unwrap();
        assert!(
            (w.y - 1.0 / GRAVITY).abs() < 1e-9 && w.x.abs() < 1e-12,
            "{w}"
        );
    }
}
