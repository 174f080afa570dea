//! Plain data exchanged between the vehicle model and whoever commands it (in-process runner or
//! the MAVLink vehicle link). ENU world, FLU body, SI units.

use crate::units::{NormThrust, SimTime};
use nalgebra::{UnitQuaternion, Vector3};

/// The full rigid-body state of the vehicle (ground truth in the simulator).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    pub time: SimTime,
    /// Position of the centre of mass, ENU, metres.
    pub position: Vector3<f64>,
    /// Velocity, ENU, m/s.
    pub velocity: Vector3<f64>,
    /// Rotation from FLU body to ENU world.
    pub attitude: UnitQuaternion<f64>,
    /// Angular velocity in the body frame (FLU), rad/s.
    pub body_rates: Vector3<f64>,
    /// Rotor speeds, rad/s, in the layout's motor order.
    pub rotor_speeds: [f64; 4],
}

impl VehicleState {
    /// At rest at `position`, level, nose along +x (east).
    pub fn at_rest(position: Vector3<f64>) -> Self {
        VehicleState {
            time: SimTime(0.0),
            position,
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
            rotor_speeds: [0.0; 4],
        }
    }
}

/// What the offboard position loop sends the onboard attitude loop: MAVLink
/// `SET_ATTITUDE_TARGET` in internal frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeTarget {
    /// Desired attitude (FLU body → ENU world). `None`: track `body_rates` only (rate mode).
    pub attitude: Option<UnitQuaternion<f64>>,
    /// Desired / feed-forward body rates (FLU), rad/s. With an attitude this is feed-forward;
    /// without one it is the rate setpoint. `None` means zero feed-forward.
    pub body_rates: Option<Vector3<f64>>,
    /// Collective thrust, normalised.
    pub thrust: NormThrust,
}

impl AttitudeTarget {
    /// Level attitude with the given heading (ENU yaw) and thrust.
    pub fn level(yaw: f64, thrust: NormThrust) -> Self {
        AttitudeTarget {
            attitude: Some(UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)),
            body_rates: None,
            thrust,
        }
    }
}

/// One ray's measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeReading {
    /// Simulated time of the measurement.
    pub time: SimTime,
    /// The ray's index in the scan (its MAVLink sensor id).
    pub id: u8,
    /// Rotation from the ray frame (ray along +x) to the FLU body frame.
    pub direction: UnitQuaternion<f64>,
    /// Measured distance, m; `None`: no return within `max_range`.
    pub distance: Option<f64>,
    pub min_range: f64,
    pub max_range: f64,
}

impl RangeReading {
    /// The ray's unit direction in the FLU body frame.
    pub fn body_direction(&self) -> Vector3<f64> {
        self.direction * Vector3::x()
    }
}

/// What the vehicle's IMU reported (`HIGHRES_IMU`): what an accelerometer and a gyro measure,
/// in the FLU body frame. The autopilot's INDI controller works from the specific force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    /// The vehicle's time stamp of the message.
    pub time: SimTime,
    /// Specific force (non-gravitational acceleration), body FLU, m/s²: +9.81 on z at hover.
    pub accel_body: Vector3<f64>,
    /// Angular velocity, body FLU, rad/s.
    pub gyro_body: Vector3<f64>,
}
