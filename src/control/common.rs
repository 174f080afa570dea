//! What the controllers other than SE(3) share: the drag feed-forward, the tilt and lift
//! limits, the desired attitude of a force and heading, the jerk feed-forward, thrust
//! normalisation. (The SE(3) controller keeps its own copy of these steps as it always had them,
//! so that it stays bit for bit what it was.)

use super::{ControlLimits, VehicleBelief};
use crate::trajectory::FlatOutput;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use qp_wire::units::GRAVITY;
use qp_wire::{AttitudeTarget, NormThrust};

/// The drag of the reference's velocity as an acceleration, in the body frame of the measured
/// attitude (what the vehicle file says of its drag): the feed-forward every controller but
/// INDI (which measures it) adds.
pub fn drag_feed_forward(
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
pub fn limit_acceleration(a: Vector3<f64>, limits: &ControlLimits) -> (Vector3<f64>, bool) {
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
pub fn attitude_for(force: &Vector3<f64>, yaw: f64) -> Rotation3<f64> {
    let b3 = force.normalize();
    let b1_c = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let b2 = b3.cross(&b1_c).normalize();
    let b1 = b2.cross(&b3);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[b1, b2, b3]))
}

/// Feed-forward body rates from the reference jerk (differential flatness, Mellinger & Kumar
/// 2011): h_ω = (j − (b3·j) b3)/c, ω = (−h_ω·b2, h_ω·b1, ψ̇ b3·e3).
pub fn jerk_rates(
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
pub fn normalise_thrust(newtons: f64, belief: &VehicleBelief) -> (NormThrust, bool) {
    let u = newtons / belief.max_thrust.0;
    (NormThrust(u).clamped(), u > 1.0 || u <= 0.0)
}

/// The target of an attitude, feed-forward rates and normalised thrust.
pub fn target(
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
