//! quadpilot-sitl: a software-in-the-loop CrazyFlie 2.0.
//!
//! Pure model code (parameters, rigid body, motors, onboard attitude controller) with no I/O,
//! plus the MAVLink vehicle link that puts it on UDP. What the link shares with the autopilot
//! (framing, frames, units, state, the message codec, the gain table) is in `qp_wire`.

pub mod attitude;
pub mod controller_gains;
pub mod dynamics;
pub mod environment;
pub mod faults;
pub mod harness;
pub mod link;
pub mod params;
pub mod sensor;
pub mod sim;
