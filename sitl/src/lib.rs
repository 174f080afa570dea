//! quadpilot-sitl: a software-in-the-loop CrazyFlie 2.0.
//!
//! Pure model code (parameters, rigid body, motors, onboard attitude controller) with no I/O,
//! plus the MAVLink vehicle link that puts it on UDP. What the link shares with the autopilot
//! (framing, frames, units, state, the message codec, the gain table) is in `qp_wire`.

pub mod attitude;
pub mod dynamics;
pub mod environment;
pub mod faults;
pub mod harness;
pub mod link;
pub mod params;
pub mod sim;
pub mod wire;

// transitional: removed after the house merge (moved to qp_wire; other streams' branches still
// name them here)
pub use qp_wire::{frames, state, units};
// transitional: removed after the house merge
pub use qp_wire::{AttitudeTarget, Newtons, NormThrust, SimTime, VehicleState};
