//! The one place where frames are converted.
//!
//! Inside quadpilot and the SITL everything is **ENU** (world: x east, y north, z up) with an
//! **FLU** body (x forward, y left, z up). On the MAVLink wire everything is **NED** (`LOCAL_NED`:
//! x north, y east, z down) with an **FRD** body. `x_ned = y_enu`, `y_ned = x_enu`,
//! `z_ned = -z_enu`; body `x_frd = x_flu`, `y_frd = -y_flu`, `z_frd = -z_flu`.
//!
//! Wire-side values are wrapped in [`Ned`] / [`Frd`] / [`NedQuat`] so the type checker catches a
//! missing conversion. Internal values are plain nalgebra types, always ENU/FLU.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// A vector expressed in the local NED frame (metres, m/s, ...).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ned(pub Vector3<f64>);

/// A vector expressed in the FRD body frame (e.g. body rates on the wire).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frd(pub Vector3<f64>);

/// An attitude as MAVLink carries it: rotation from FRD body to NED world, `[w, x, y, z]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NedQuat(pub UnitQuaternion<f64>);

fn r_ned_enu() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 1.0, 0.0, //
        1.0, 0.0, 0.0, //
        0.0, 0.0, -1.0,
    ))
}

fn r_flu_frd() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0,
    ))
}

/// World vector ENU → NED.
pub fn enu_to_ned(v: &Vector3<f64>) -> Ned {
    Ned(Vector3::new(v.y, v.x, -v.z))
}

/// World vector NED → ENU.
pub fn ned_to_enu(v: &Ned) -> Vector3<f64> {
    Vector3::new(v.0.y, v.0.x, -v.0.z)
}

/// Body vector FLU → FRD.
pub fn flu_to_frd(v: &Vector3<f64>) -> Frd {
    Frd(Vector3::new(v.x, -v.y, -v.z))
}

/// Body vector FRD → FLU.
pub fn frd_to_flu(v: &Frd) -> Vector3<f64> {
    Vector3::new(v.0.x, -v.0.y, -v.0.z)
}

/// Attitude (FLU body → ENU world) → (FRD body → NED world).
pub fn enu_flu_to_ned_frd(q: &UnitQuaternion<f64>) -> NedQuat {
    let r = r_ned_enu() * q.to_rotation_matrix() * r_flu_frd();
    NedQuat(UnitQuaternion::from_rotation_matrix(&r))
}

/// Attitude (FRD body → NED world) → (FLU body → ENU world).
pub fn ned_frd_to_enu_flu(q: &NedQuat) -> UnitQuaternion<f64> {
    // Both fixed rotations are involutions (their own inverses).
    let r = r_ned_enu() * q.0.to_rotation_matrix() * r_flu_frd();
    UnitQuaternion::from_rotation_matrix(&r)
}

/// Heading in ENU (radians from east, counter-clockwise) → NED yaw (radians from north, clockwise).
pub fn yaw_enu_to_ned(yaw_enu: f64) -> f64 {
    wrap_pi(std::f64::consts::FRAC_PI_2 - yaw_enu)
}

/// NED yaw → ENU heading.
pub fn yaw_ned_to_enu(yaw_ned: f64) -> f64 {
    wrap_pi(std::f64::consts::FRAC_PI_2 - yaw_ned)
}

/// Wrap an angle into `(-pi, pi]`.
pub fn wrap_pi(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut x = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if x <= -std::f64::consts::PI {
        x += two_pi;
    }
    x
}

/// A rotation into the FLU body frame (e.g. a sensor's mounting) as the same rotation into the
/// FRD body frame, and back (the map is its own inverse): conjugation by the half turn about x
/// that takes FLU to FRD. The sensor's own x axis (its ray) maps to the same physical direction.
pub fn body_rotation_flu_frd(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let half_turn = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    half_turn * q * half_turn.inverse()
}

/// MAVLink `[w, x, y, z]` float array → wire quaternion. Returns `None` for non-finite or
/// (near-)zero input; a non-unit but finite quaternion is normalised.
pub fn ned_quat_from_wire(q: [f32; 4]) -> Option<NedQuat> {
    if q.iter().any(|c| !c.is_finite()) {
        return None;
    }
    let raw = Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
    let n = raw.norm();
    if n.is_nan() || n <= 1e-6 {
        return None;
    }
    Some(NedQuat(UnitQuaternion::from_quaternion(raw)))
}

/// Wire quaternion → MAVLink `[w, x, y, z]` float array.
pub fn ned_quat_to_wire(q: &NedQuat) -> [f32; 4] {
    let c = q.0.quaternion().coords; // (x, y, z, w)
    [c.w as f32, c.x as f32, c.y as f32, c.z as f32]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn vector_round_trip() {
        let v = Vector3::new(1.0, -2.0, 3.5);
        assert!(close(&ned_to_enu(&enu_to_ned(&v)), &v));
        assert!(close(&frd_to_flu(&flu_to_frd(&v)), &v));
        assert_eq!(enu_to_ned(&v).0, Vector3::new(-2.0, 1.0, -3.5));
    }

    #[test]
    fn quaternion_round_trip() {
        for &(r, p, y) in &[
            (0.0, 0.0, 0.0),
            (0.3, -0.2, 1.0),
            (-1.0, 0.5, -2.5),
            (PI - 0.01, 0.1, 0.2),
        ] {
            let q = UnitQuaternion::from_euler_angles(r, p, y);
            let back = ned_frd_to_enu_flu(&enu_flu_to_ned_frd(&q));
            assert!(q.angle_to(&back) < 1e-12, "{r} {p} {y}");
        }
    }

    #[test]
    fn level_facing_east_is_ned_yaw_90() {
        // Level, nose east in ENU (identity) → in NED the nose points east: yaw +90°.
        let q = enu_flu_to_ned_frd(&UnitQuaternion::identity());
        let (roll, pitch, yaw) = q.0.euler_angles();
        assert!(roll.abs() < 1e-12 && pitch.abs() < 1e-12);
        assert!((yaw - FRAC_PI_2).abs() < 1e-12);
        assert!((yaw_enu_to_ned(0.0) - FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn body_vectors_map_through_attitude_consistently() {
        // R_ned_frd * v_frd must equal the ENU→NED image of R_enu_flu * v_flu.
        let q = UnitQuaternion::from_euler_angles(0.2, -0.4, 0.9);
        let v_flu = Vector3::new(0.3, 0.1, -0.7);
        let world_enu = q * v_flu;
        let world_ned = enu_flu_to_ned_frd(&q).0 * flu_to_frd(&v_flu).0;
        assert!(close(&enu_to_ned(&world_enu).0, &world_ned));
    }

    #[test]
    fn roll_right_is_positive_in_both() {
        // +a about the forward axis lifts the left wing in FLU (y→z) and drops the right wing in
        // FRD (y→z): the same physical motion, so the same sign of roll.
        let a = 0.3;
        let q = UnitQuaternion::from_euler_angles(a, 0.0, 0.0);
        let (roll, _, _) = enu_flu_to_ned_frd(&q).0.euler_angles();
        assert!((roll - a).abs() < 1e-12);
    }

    #[test]
    fn wire_quaternion_is_sanitised() {
        assert!(ned_quat_from_wire([f32::NAN, 0.0, 0.0, 1.0]).is_none());
        assert!(ned_quat_from_wire([0.0, 0.0, 0.0, 0.0]).is_none());
        let q = ned_quat_from_wire([2.0, 0.0, 0.0, 0.0]).unwrap();
        assert!((q.0.quaternion().norm() - 1.0).abs() < 1e-12);
        let w = ned_quat_to_wire(&q);
        assert_eq!(w, [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn wrap() {
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-12);
    }
}
