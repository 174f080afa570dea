//! Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED → [`OffboardSetpoint`] (map frame).
//!
//! Why it exists: API users (MAVSDK offboard, MAVROS) stream position, velocity or
//! position + velocity + acceleration targets with a `type_mask` saying which fields count
//! (bit set = ignore). As in PX4 offboard, accepted combinations are: position; velocity;
//! position + velocity (feed-forward); position + velocity + acceleration; yaw optional.
//! Force setpoints and partial axes are refused. Only `MAV_FRAME_LOCAL_NED` is supported.
//! The proof-of-life rule (> 2 Hz before and during, loss → hold then land) is the
//! commander's decision; every accepted message counts as a sign of life.

use crate::commander::OffboardSetpoint;
use mavlink::dialects::common as mav;
use nalgebra::Vector3;
use qp_wire::frames::{ned_to_enu, yaw_ned_to_enu, Ned};

/// Why a setpoint was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// Not addressed to us.
    NotForUs,
    UnsupportedFrame,
    /// A combination PX4 does not fly (force, partial axes, nothing at all).
    UnsupportedMask,
    NotFinite,
}

pub fn decode(
    m: &mav::SET_POSITION_TARGET_LOCAL_NED_DATA,
    system: u8,
    component: u8,
) -> Result<OffboardSetpoint, Refused> {
    use mav::PositionTargetTypemask as T;
    if !((m.target_system == system || m.target_system == 0)
        && (m.target_component == component || m.target_component == 0))
    {
        return Err(Refused::NotForUs);
    }
    if m.coordinate_frame != mav::MavFrame::MAV_FRAME_LOCAL_NED {
        return Err(Refused::UnsupportedFrame);
    }
    let mask = m.type_mask;
    if mask.contains(T::POSITION_TARGET_TYPEMASK_FORCE_SET) {
        return Err(Refused::UnsupportedMask);
    }
    let group = |a: T, b: T, c: T| -> Result<bool, Refused> {
        match (mask.contains(a), mask.contains(b), mask.contains(c)) {
            (false, false, false) => Ok(true),
            (true, true, true) => Ok(false),
            _ => Err(Refused::UnsupportedMask),
        }
    };
    let use_p = group(
        T::POSITION_TARGET_TYPEMASK_X_IGNORE,
        T::POSITION_TARGET_TYPEMASK_Y_IGNORE,
        T::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    )?;
    let use_v = group(
        T::POSITION_TARGET_TYPEMASK_VX_IGNORE,
        T::POSITION_TARGET_TYPEMASK_VY_IGNORE,
        T::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
    )?;
    let use_a = group(
        T::POSITION_TARGET_TYPEMASK_AX_IGNORE,
        T::POSITION_TARGET_TYPEMASK_AY_IGNORE,
        T::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
    )?;
    if !use_p && !use_v {
        return Err(Refused::UnsupportedMask);
    }
    let v3 = |x: f32, y: f32, z: f32| -> Result<Vector3<f64>, Refused> {
        let v = Vector3::new(x as f64, y as f64, z as f64);
        if v.iter().all(|c| c.is_finite()) {
            Ok(ned_to_enu(&Ned(v)))
        } else {
            Err(Refused::NotFinite)
        }
    };
    let pos = if use_p {
        Some(v3(m.x, m.y, m.z)?)
    } else {
        None
    };
    let vel = if use_v {
        Some(v3(m.vx, m.vy, m.vz)?)
    } else {
        None
    };
    let acc = if use_a {
        Some(v3(m.afx, m.afy, m.afz)?)
    } else {
        None
    };
    let yaw = if mask.contains(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE) || !m.yaw.is_finite() {
        None
    } else {
        Some(yaw_ned_to_enu(m.yaw as f64))
    };
    Ok(OffboardSetpoint { pos, vel, acc, yaw })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mav::PositionTargetTypemask as T;

    fn msg(mask: T) -> mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
        mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: 2.0,
            y: 1.0,
            z: -1.5,
            vx: 0.5,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: mask,
            target_system: 1,
            target_component: 1,
            coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
        }
    }

    const VEL: T = T::POSITION_TARGET_TYPEMASK_VX_IGNORE
        .union(T::POSITION_TARGET_TYPEMASK_VY_IGNORE)
        .union(T::POSITION_TARGET_TYPEMASK_VZ_IGNORE);
    const POS: T = T::POSITION_TARGET_TYPEMASK_X_IGNORE
        .union(T::POSITION_TARGET_TYPEMASK_Y_IGNORE)
        .union(T::POSITION_TARGET_TYPEMASK_Z_IGNORE);
    const ACC: T = T::POSITION_TARGET_TYPEMASK_AX_IGNORE
        .union(T::POSITION_TARGET_TYPEMASK_AY_IGNORE)
        .union(T::POSITION_TARGET_TYPEMASK_AZ_IGNORE);

    #[test]
    fn position_only_in_enu() {
        // MAVSDK's position mask: velocity, acceleration and yaw rate ignored (0x0DF8).
        let m = msg(VEL | ACC | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);
        let sp = decode(&m, 1, 1).unwrap();
        assert_eq!(sp.pos, Some(Vector3::new(1.0, 2.0, 1.5)));
        assert_eq!(sp.vel, None);
        // NED yaw 0 (north) is ENU yaw +90°.
        assert!((sp.yaw.unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    }

    #[test]
    fn velocity_and_full_masks() {
        let sp = decode(
            &msg(POS | ACC | T::POSITION_TARGET_TYPEMASK_YAW_IGNORE),
            1,
            1,
        )
        .unwrap();
        assert_eq!(sp.pos, None);
        assert_eq!(sp.vel, Some(Vector3::new(0.0, 0.5, 0.0)));
        assert_eq!(sp.yaw, None);
        let sp = decode(&msg(T::empty()), 1, 1).unwrap();
        assert!(sp.pos.is_some() && sp.vel.is_some() && sp.acc.is_some());
    }

    #[test]
    fn refusals() {
        assert_eq!(decode(&msg(POS | VEL), 1, 1), Err(Refused::UnsupportedMask));
        assert_eq!(
            decode(&msg(T::POSITION_TARGET_TYPEMASK_X_IGNORE), 1, 1),
            Err(Refused::UnsupportedMask)
        );
        let mut m = msg(VEL | ACC);
        m.x = f32::NAN;
        assert_eq!(decode(&m, 1, 1), Err(Refused::NotFinite));
        m.coordinate_frame = mav::MavFrame::MAV_FRAME_BODY_FRD;
        assert_eq!(decode(&m, 1, 1), Err(Refused::UnsupportedFrame));
        let mut m = msg(VEL | ACC);
        m.target_system = 7;
        assert_eq!(decode(&m, 1, 1), Err(Refused::NotForUs));
    }
}
