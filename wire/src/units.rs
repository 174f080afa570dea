//! Newtypes for quantities that are easy to mix up: newtons vs normalised thrust, simulated vs
//! wall-clock time. A bare `f64` crossing a module boundary is a bug waiting to happen. Also the
//! one value of gravity both ends use.

use serde::{Deserialize, Serialize};

/// Standard gravity, m/s², acting along −z (ENU): the vehicle model's and the autopilot's.
pub const GRAVITY: f64 = 9.81;

/// A force in newtons.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct Newtons(pub f64);

/// Collective thrust normalised to `[0, 1]`, as carried by MAVLink `SET_ATTITUDE_TARGET.thrust`.
///
/// The curve from normalised thrust to newtons is linear in force (see
/// `qp_sitl::params::VehicleParams::thrust_from_normalised`): `T = u * T_max`, with
/// `T_max = 4 k_thrust omega_max^2`. Linear in force means the offboard controller can
/// invert it exactly with nothing but `T_max`.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct NormThrust(pub f64);

impl NormThrust {
    /// Clamp into `[0, 1]`; NaN becomes 0 (no thrust is the safe reading of garbage).
    pub fn clamped(self) -> Self {
        if self.0.is_nan() {
            NormThrust(0.0)
        } else {
            NormThrust(self.0.clamp(0.0, 1.0))
        }
    }
}

/// Simulated time in seconds since the simulation started. Never compared with wall time.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct SimTime(pub f64);

impl SimTime {
    pub fn secs(self) -> f64 {
        self.0
    }
    /// Microseconds, as MAVLink `time_usec` / `time_boot_ms` fields want.
    pub fn micros(self) -> u64 {
        (self.0.max(0.0) * 1e6).round() as u64
    }
    pub fn millis(self) -> u32 {
        ((self.0.max(0.0) * 1e3).round() as u64).min(u32::MAX as u64) as u32
    }
}
