//! quadpilot: an offboard autopilot for a CrazyFlie-class quadrotor.
//!
//! See ARCHITECTURE.md for the map of the code.

pub mod world;

pub use qp_sitl as sitl;
