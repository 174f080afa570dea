//! qp_wire: what both ends of quadpilot's vehicle link share, and nothing else.
//!
//! The SITL (`qp_sitl`) and the autopilot (`quadpilot`) both depend on this crate, and it
//! depends on neither: the one MAVLink framer ([`framing`]), the frame conventions ([`frames`]:
//! ENU/FLU inside, NED/FRD on the wire), the quantities ([`units`], [`state`]), the vehicle
//! link's message codec ([`codec`], with its sanitising [`Counters`]) and parameter table
//! ([`gains`]), and the two pieces of the lockstep hot path both ends run: the bounded
//! spin-receive ([`spin`]) and CPU pinning ([`affinity`]).

pub mod affinity;
pub mod codec;
pub mod counters;
pub mod frames;
pub mod framing;
pub mod gains;
pub mod spin;
pub mod state;
pub mod units;

pub use counters::Counters;
pub use state::{AttitudeTarget, VehicleState};
pub use units::{Newtons, NormThrust, SimTime};
