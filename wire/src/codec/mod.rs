//! Translation between MAVLink messages and the SITL's internal types — and nothing else.
//!
//! This module owns the vehicle-link *vocabulary*: which MAVLink fields carry which internal
//! quantity, in which frame, and what is done with hostile input. Both ends use it: the SITL's
//! UDP server (`qp_sitl::link`) and the autopilot's vehicle link (`quadpilot::vehicle`). It
//! decides nothing about timing or control. Frames are converted through [`crate::frames`]
//! only: ENU/FLU inside, NED/FRD on the wire; frames are cut and checked by
//! [`crate::framing`].
//!
//! [`telemetry`] is the way up (state, status, heartbeats, STATUSTEXT), [`setpoint`] the way down
//! (`SET_ATTITUDE_TARGET`), [`command`] arm/disarm, [`param`] the parameter protocol; every item
//! is re-exported here.
//!
//! # Setpoints (`SET_ATTITUDE_TARGET`)
//! [`decode_attitude_target`] honours `type_mask`:
//! * attitude not ignored → attitude mode; the non-ignored body rates are feed-forward;
//! * attitude ignored, some rate not ignored → rate mode (ignored axes: zero rate);
//! * attitude and all rates ignored, throttle not ignored → thrust-only update: the previous
//!   setpoint's attitude/rates are kept;
//! * everything ignored → [`Setpoint::Empty`]: no new setpoint, but in lockstep it still
//!   releases the tick (the autopilot uses it to let time pass without commanding anything);
//! * throttle ignored → the previous setpoint's thrust;
//! * `THRUST_BODY_SET` (3-D thrust) → unsupported, rejected.
//!
//! Sanitising: NaN/±inf thrust → rejected; thrust clamped to `[0, 1]`; a zero, NaN or infinite
//! quaternion → rejected; a non-unit quaternion → normalised; NaN/inf body rates → rejected;
//! body rates clamped to ±[`MAX_BODY_RATE`]. Every rejection, clamp and normalisation is counted.
//!
//! # Parameters
//! The onboard attitude gains are a parameter service ([`crate::gains::ATTITUDE_PARAMS`],
//! PX4 names): [`decode_param_request`] turns `PARAM_REQUEST_LIST` / `PARAM_REQUEST_READ` /
//! `PARAM_SET` into a [`crate::gains::ParamRequest`] (names matched exactly, unterminated 16-byte ids
//! handled, wrong type and NaN refused), [`param_value`] / [`param_error`] answer it. All values
//! are REAL32, so PX4's bytewise encoding and the C-cast one are the same bytes.
//!
//! # Thrust curve
//! `thrust` ∈ `[0, 1]` is collective thrust normalised by the vehicle's maximum:
//! `T [N] = thrust · T_max`, `T_max = 4 k_thrust ω_max²` (0.575 N for the CrazyFlie), the curve
//! of `qp_sitl::params::VehicleParams::thrust_from_normalised`. Linear in force, so the
//! autopilot inverts it with nothing but `T_max`: hover is `m g / T_max` ≈ 0.51.

pub mod command;
pub mod param;
pub mod setpoint;
pub mod telemetry;

pub use command::*;
pub use param::*;
pub use setpoint::*;
pub use telemetry::*;

pub use crate::counters::Counters;
use crate::framing::Encoder;
use nalgebra::Vector3;

pub use mavlink::dialects::common::MavMessage;

/// The SITL's MAVLink system id on the vehicle link.
pub const SITL_SYSTEM: u8 = 1;
/// The SITL's component id (the autopilot / flight controller).
pub const SITL_COMPONENT: u8 = 1;
/// The offboard autopilot's component id (MAV_COMP_ID_ONBOARD_COMPUTER).
pub const AUTOPILOT_COMPONENT: u8 = 191;
/// Body rates beyond this (rad/s, ≈ 2000 °/s, the CrazyFlie gyro range) are clamped.
pub const MAX_BODY_RATE: f64 = 35.0;

impl Encoder {
    /// The SITL's encoder (system 1, component 1).
    pub fn sitl() -> Self {
        Self::new(SITL_SYSTEM, SITL_COMPONENT)
    }

    /// The autopilot's encoder on the vehicle link (system 1, component 191).
    pub fn autopilot() -> Self {
        Self::new(SITL_SYSTEM, AUTOPILOT_COMPONENT)
    }
}

/// Whether a message is addressed to the SITL (system 1 component 1, or broadcast).
pub fn addressed_to_sitl(target_system: u8, target_component: u8) -> bool {
    (target_system == SITL_SYSTEM || target_system == 0)
        && (target_component == SITL_COMPONENT || target_component == 0)
}

fn f32s(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

#[cfg(test)]
mod tests;
