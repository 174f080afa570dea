//! HEARTBEAT and the PX4 custom-mode encoding.
//!
//! Why it exists: QGroundControl, MAVSDK and MAVProxy pick their PX4 support from the
//! heartbeat (`autopilot = MAV_AUTOPILOT_PX4`, `MAV_TYPE_QUADROTOR`) and read the flight mode
//! from `custom_mode`, which PX4 packs as `main_mode << 16 | sub_mode << 24` (px4_custom_mode.h:
//! main MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6; AUTO sub READY 1, TAKEOFF 2,
//! LOITER 3, MISSION 4, RTL 5, LAND 6). Armed is `MAV_MODE_FLAG_SAFETY_ARMED` in `base_mode`.
//! This module only translates between those numbers and [`FlightMode`].

use crate::commander::{FlightMode, Snapshot};
use mavlink::dialects::common as mav;

pub const PX4_MAIN_MANUAL: u8 = 1;
pub const PX4_MAIN_ALTCTL: u8 = 2;
pub const PX4_MAIN_POSCTL: u8 = 3;
pub const PX4_MAIN_AUTO: u8 = 4;
pub const PX4_MAIN_OFFBOARD: u8 = 6;
pub const PX4_SUB_AUTO_READY: u8 = 1;
pub const PX4_SUB_AUTO_TAKEOFF: u8 = 2;
pub const PX4_SUB_AUTO_LOITER: u8 = 3;
pub const PX4_SUB_AUTO_MISSION: u8 = 4;
pub const PX4_SUB_AUTO_RTL: u8 = 5;
pub const PX4_SUB_AUTO_LAND: u8 = 6;

/// (main, sub) of a flight mode.
pub fn px4_mode(mode: FlightMode) -> (u8, u8) {
    match mode {
        FlightMode::Takeoff => (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF),
        FlightMode::Mission => (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION),
        FlightMode::Loiter => (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
        FlightMode::Land => (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
        FlightMode::Rtl => (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
        FlightMode::Offboard => (PX4_MAIN_OFFBOARD, 0),
    }
}

/// HEARTBEAT.custom_mode of a flight mode.
pub fn custom_mode(mode: FlightMode) -> u32 {
    let (main, sub) = px4_mode(mode);
    ((main as u32) << 16) | ((sub as u32) << 24)
}

/// The flight mode a GCS asks for with PX4 (main, sub); `None` if we do not have it.
/// Position/altitude control (manual sticks) map to Hold: there are no sticks here.
pub fn mode_from_px4(main: u8, sub: u8) -> Option<FlightMode> {
    match (main, sub) {
        (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF) => Some(FlightMode::Takeoff),
        (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION) => Some(FlightMode::Mission),
        (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER) | (PX4_MAIN_AUTO, PX4_SUB_AUTO_READY) => {
            Some(FlightMode::Loiter)
        }
        (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL) => Some(FlightMode::Rtl),
        (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND) => Some(FlightMode::Land),
        (PX4_MAIN_OFFBOARD, _) => Some(FlightMode::Offboard),
        (PX4_MAIN_POSCTL, _) | (PX4_MAIN_ALTCTL, _) => Some(FlightMode::Loiter),
        _ => None,
    }
}

/// Decode a HEARTBEAT/SET_MODE custom_mode.
pub fn mode_from_custom(custom_mode: u32) -> Option<FlightMode> {
    mode_from_px4((custom_mode >> 16) as u8, (custom_mode >> 24) as u8)
}

/// quadpilot's heartbeat on the GCS link.
pub fn heartbeat(s: &Snapshot) -> mav::HEARTBEAT_DATA {
    let mut base_mode = mav::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mav::MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
        | mav::MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
    if matches!(
        s.mode,
        FlightMode::Mission
            | FlightMode::Takeoff
            | FlightMode::Land
            | FlightMode::Rtl
            | FlightMode::Loiter
    ) {
        base_mode |= mav::MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
    }
    if s.armed {
        base_mode |= mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    let system_status = if s.failsafe || !s.link_alive {
        mav::MavState::MAV_STATE_CRITICAL
    } else if s.armed {
        mav::MavState::MAV_STATE_ACTIVE
    } else {
        mav::MavState::MAV_STATE_STANDBY
    };
    mav::HEARTBEAT_DATA {
        custom_mode: custom_mode(s.mode),
        mavtype: mav::MavType::MAV_TYPE_QUADROTOR,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode,
        system_status,
        mavlink_version: 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_encoding_round_trips() {
        for m in [
            FlightMode::Takeoff,
            FlightMode::Mission,
            FlightMode::Loiter,
            FlightMode::Land,
            FlightMode::Rtl,
            FlightMode::Offboard,
        ] {
            assert_eq!(mode_from_custom(custom_mode(m)), Some(m));
        }
        // The values QGC/MAVSDK expect.
        assert_eq!(custom_mode(FlightMode::Mission), (4 << 16) | (4 << 24));
        assert_eq!(custom_mode(FlightMode::Offboard), 6 << 16);
        assert_eq!(custom_mode(FlightMode::Loiter), 0x0304_0000);
        assert_eq!(mode_from_custom(0), None);
        assert_eq!(mode_from_custom(5 << 16), None); // ACRO
    }
}
