//! The cascaded PID position controller, structured as PX4's `PositionControl.cpp`
//! (mc_pos_control) and the CrazyFlie's `position_controller_pid.c`:
//!
//! ```text
//! v_sp  = v_ref + K_pos (r_ref − r)          position P, velocity feed-forward, limited
//! a_sp  = a_ref + K_vp (v_sp − v) + ∫K_vi (v_sp − v) − K_vd v̇      velocity PID
//! b3    = normalise(−a_sp,x, −a_sp,y, g)ᴺᴱᴰ, tilt-limited; T = (a_sp,z + g)/b3·e3
//! ```
//! then PX4's thrust limits (vertical first, `MPC_THR_XY_MARG` kept for horizontal), its
//! anti-windup (vertical: stop integrating into a saturated thrust; horizontal: tracking
//! anti-reset windup with gain 2/K_vp), the vertical integral bounded by g, and its
//! thrust-vector → attitude mapping (`ControlMath::thrustToAttitude`: body x perpendicular to
//! the heading's y axis). Thrust is |T| along the commanded b3 (PX4 sends the magnitude);
//! the attitude loop onboard gets the yaw rate as its only feed-forward, as in PX4.
//!
//! Units: the loop runs in specific force (m/s²) and converts with the believed mass; the
//! drag of the reference velocity is fed forward like every controller here but INDI.

use super::common::{drag_feed_forward, normalise_thrust};
use super::{ControlLimits, ControlOutput, VehicleBelief};
use crate::trajectory::FlatOutput;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use qp_sitl::controller_gains::PidGains;
use qp_wire::units::GRAVITY;
use qp_wire::{AttitudeTarget, Newtons, VehicleState};

/// Cascaded PID with PX4's limits and anti-windup.
#[derive(Debug, Clone)]
pub struct PidController {
    pub gains: PidGains,
    pub belief: VehicleBelief,
    pub limits: ControlLimits,
    /// The velocity integral, m/s² (PX4 `_vel_int`).
    vel_int: Vector3<f64>,
    prev_vel: Option<Vector3<f64>>,
}

/// PX4's `ControlMath::constrainXY`: `v0 + v1` limited to `max`, keeping as much of `v0`
/// (the position part) as fits and then what fits of `v1` (the feed-forward) along it.
fn constrain_xy(v0: Vector2<f64>, v1: Vector2<f64>, max: f64) -> Vector2<f64> {
    if (v0 + v1).norm() <= max {
        return v0 + v1;
    }
    if v0.norm() >= max {
        return v0.normalize() * max;
    }
    if (v1 - v0).norm() < 1e-3 {
        return v0.normalize() * max;
    }
    if v0.norm() < 1e-3 {
        return v1.normalize() * max;
    }
    // The largest s with |v0 + s u1| = max, u1 = v1/|v1|.
    let u1 = v1.normalize();
    let m = u1.dot(&v0);
    let c = v0.dot(&v0) - max * max;
    let s = -m + (m * m - c).sqrt();
    v0 + u1 * s
}

impl PidController {
    pub fn new(gains: PidGains, belief: VehicleBelief) -> Self {
        PidController {
            gains,
            belief,
            limits: ControlLimits::default(),
            vel_int: Vector3::zeros(),
            prev_vel: None,
        }
    }

    pub fn reset(&mut self) {
        self.vel_int = Vector3::zeros();
        self.prev_vel = None;
    }

    /// The velocity integrator's contribution to the commanded acceleration, m/s².
    pub fn integral(&self) -> Vector3<f64> {
        self.vel_int
    }

    pub fn update(
        &mut self,
        state: &VehicleState,
        reference: &FlatOutput,
        dt: f64,
    ) -> ControlOutput {
        let g = &self.gains;
        let kp_pos = Vector3::from(g.kp_pos);
        let kp_vel = Vector3::from(g.kp_vel);
        let ki_vel = Vector3::from(g.ki_vel);
        let kd_vel = Vector3::from(g.kd_vel);
        let m = self.belief.mass;
        let thr_max = self.belief.max_thrust.0 / m;
        let thr_min = self.limits.min_lift_fraction * GRAVITY;

        // Position P → velocity setpoint, the position part first within the limits.
        let vel_sp_pos = kp_pos.component_mul(&(reference.pos - state.position));
        let xy = constrain_xy(vel_sp_pos.xy(), reference.vel.xy(), g.max_vel_xy);
        let vz = (vel_sp_pos.z + reference.vel.z).clamp(-g.max_vel_z, g.max_vel_z);
        let vel_sp = Vector3::new(xy.x, xy.y, vz);

        // Velocity PID → acceleration setpoint (D on the measured velocity's rate).
        let mut vel_err = vel_sp - state.velocity;
        let vel_dot = match self.prev_vel {
            Some(pv) if dt > 0.0 => (state.velocity - pv) / dt,
            _ => Vector3::zeros(),
        };
        self.prev_vel = Some(state.velocity);
        let a_ff = reference.acc + drag_feed_forward(&self.belief, &state.attitude, &reference.vel);
        let acc_sp =
            a_ff + kp_vel.component_mul(&vel_err) + self.vel_int - kd_vel.component_mul(&vel_dot);

        // Acceleration → thrust vector (PX4 `_accelerationControl`): b3 from the horizontal
        // acceleration against gravity, tilt-limited; the collective keeps the vertical one.
        let mut saturated = false;
        let mut body_z = Vector3::new(acc_sp.x, acc_sp.y, GRAVITY).normalize();
        let tilt = body_z.z.clamp(-1.0, 1.0).acos();
        if tilt > self.limits.max_tilt {
            let h = Vector2::new(body_z.x, body_z.y).normalize() * self.limits.max_tilt.sin();
            body_z = Vector3::new(h.x, h.y, self.limits.max_tilt.cos());
            saturated = true;
        }
        let mut collective = (acc_sp.z + GRAVITY) / body_z.z;
        if collective < thr_min {
            collective = thr_min;
            saturated = true;
        }
        let mut thr_sp = body_z * collective;

        // Vertical anti-windup: no integration further into a saturated thrust.
        if (thr_sp.z <= thr_min && vel_err.z <= 0.0) || (thr_sp.z >= thr_max && vel_err.z >= 0.0) {
            vel_err.z = 0.0;
        }
        // Thrust limits, vertical first with a margin kept for horizontal control.
        let thr_xy = thr_sp.xy();
        let thr_xy_norm = thr_xy.norm();
        let allocated_h = thr_xy_norm.min(g.thrust_xy_margin * thr_max);
        let z_max = (thr_max * thr_max - allocated_h * allocated_h)
            .max(0.0)
            .sqrt();
        if thr_sp.z > z_max {
            thr_sp.z = z_max;
            saturated = true;
        }
        let xy_max = (thr_max * thr_max - thr_sp.z * thr_sp.z).max(0.0).sqrt();
        if thr_xy_norm > xy_max {
            let s = thr_xy * (xy_max / thr_xy_norm);
            thr_sp.x = s.x;
            thr_sp.y = s.y;
            saturated = true;
        }
        // Horizontal tracking anti-reset windup (Rundqwist 1990), PX4's gain 2/K_vp.
        if kp_vel.x > 0.0 {
            let produced = thr_sp.xy();
            let wanted = acc_sp.xy();
            let limited = if wanted.norm_squared() > produced.norm_squared() {
                produced
            } else {
                wanted
            };
            let arw = 2.0 / kp_vel.x;
            let e = vel_err.xy() - (wanted - limited) * arw;
            vel_err.x = e.x;
            vel_err.y = e.y;
        }
        if dt > 0.0 && dt.is_finite() {
            self.vel_int += ki_vel.component_mul(&vel_err) * dt;
            self.vel_int.z = self.vel_int.z.clamp(-GRAVITY, GRAVITY);
        }

        // Thrust vector → attitude (PX4 `thrustToAttitude`, ENU/FLU).
        let b3 = thr_sp.normalize();
        let y_c = Vector3::new(-reference.yaw.sin(), reference.yaw.cos(), 0.0);
        let b1 = y_c.cross(&b3).normalize();
        let b2 = b3.cross(&b1);
        let r_des = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[b1, b2, b3]));
        let force = thr_sp * m;
        let newtons = force.norm();
        let (thrust, clamped) = normalise_thrust(newtons, &self.belief);
        ControlOutput {
            target: AttitudeTarget {
                attitude: Some(UnitQuaternion::from_rotation_matrix(&r_des)),
                body_rates: Some(Vector3::new(0.0, 0.0, reference.yaw_rate * b3.z)),
                thrust,
            },
            force,
            thrust: Newtons(newtons),
            saturated: saturated || clamped,
            integral_accel: self.vel_int,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{belief, hold};
    use super::*;

    fn ctrl() -> PidController {
        PidController::new(PidGains::default(), belief())
    }

    #[test]
    fn hover_is_exactly_hover_thrust_and_level() {
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::new(1.0, 2.0, 1.0));
        let out = c.update(&s, &hold(s.position), 0.01);
        assert!((out.thrust.0 - 0.03 * GRAVITY).abs() < 1e-15);
        assert!((out.target.thrust.0 - 0.03 * GRAVITY / 0.575).abs() < 1e-15);
        assert!(out.target.attitude.unwrap().angle() < 1e-12);
        assert!(!out.saturated);
        assert_eq!(c.integral(), Vector3::zeros());
    }

    #[test]
    fn position_error_accelerates_toward_the_reference() {
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::zeros());
        let out = c.update(&s, &hold(Vector3::new(0.02, -0.04, 0.01)), 0.01);
        assert!(out.force.x > 0.0 && out.force.y < 0.0 && out.force.z > 0.03 * GRAVITY);
        let b3 = out.target.attitude.unwrap() * Vector3::z();
        assert!(b3.x > 0.0 && b3.y < 0.0);
        // K_vp · K_pos · e along x.
        let g = PidGains::default();
        let want = g.kp_vel[0] * g.kp_pos[0] * 0.02;
        assert!((out.force.x / out.force.z * GRAVITY - want).abs() < 1e-9);
    }

    #[test]
    fn velocity_setpoint_is_limited_position_part_first() {
        let v = constrain_xy(Vector2::new(3.0, 0.0), Vector2::new(0.0, 5.0), 5.0);
        assert!((v - Vector2::new(3.0, 4.0)).norm() < 1e-12, "{v}");
        let v = constrain_xy(Vector2::new(7.0, 0.0), Vector2::new(0.0, 3.0), 5.0);
        assert_eq!(v, Vector2::new(5.0, 0.0));
        let v = constrain_xy(Vector2::new(1.0, 0.0), Vector2::new(1.0, 0.0), 5.0);
        assert_eq!(v, Vector2::new(2.0, 0.0));
    }

    #[test]
    fn anti_windup_bounds_the_integrator() {
        // A reference far above: thrust saturates; the vertical integral stops at once.
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::zeros());
        let up = hold(Vector3::new(0.0, 0.0, 50.0));
        for _ in 0..10_000 {
            let out = c.update(&s, &up, 0.01);
            assert!(out.saturated);
        }
        assert!(c.integral().z.abs() <= GRAVITY, "{}", c.integral());
        assert_eq!(c.integral().z, 0.0, "integrated into a saturated thrust");
        // Far sideways: the tilt limit holds the produced acceleration; tracking anti-windup
        // keeps the horizontal integral bounded instead of growing without end.
        let mut c = ctrl();
        let side = hold(Vector3::new(1.0e3, 0.0, 0.0));
        let mut last = 0.0;
        for i in 0..20_000 {
            c.update(&s, &side, 0.01);
            if i == 10_000 {
                last = c.integral().x;
            }
        }
        let g = PidGains::default();
        let bound = g.ki_vel[0] * g.max_vel_xy * 20_000.0 * 0.01;
        assert!(c.integral().x.abs() < bound / 10.0, "{}", c.integral());
        assert!(
            (c.integral().x - last).abs() < 1e-6,
            "still winding: {last} → {}",
            c.integral().x
        );
    }

    #[test]
    fn yaw_sets_the_heading() {
        let mut c = ctrl();
        let s = VehicleState::at_rest(Vector3::zeros());
        let r = FlatOutput::hold(Vector3::zeros(), 0.7);
        let (_, _, yaw) = c
            .update(&s, &r, 0.01)
            .target
            .attitude
            .unwrap()
            .euler_angles();
        assert!((yaw - 0.7).abs() < 1e-12);
    }
}
