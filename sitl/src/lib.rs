//! quadpilot-sitl: a software-in-the-loop CrazyFlie 2.0.
//!
//! Pure model code (parameters, rigid body, motors, onboard attitude controller) with no I/O,
//! plus the MAVLink vehicle link that puts it on UDP.

pub mod attitude;
pub mod dynamics;
pub mod environment;
pub mod faults;
pub mod frames;
pub mod harness;
pub mod link;
pub mod params;
pub mod sim;
pub mod state;
pub mod units;
pub mod wire;

pub use state::{AttitudeTarget, VehicleState};
pub use units::{Newtons, NormThrust, SimTime};
