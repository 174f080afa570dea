//! quadpilot: an offboard autopilot for a CrazyFlie-class quadrotor.
//!
//! See ARCHITECTURE.md for the map of the code.

pub mod cli;
pub mod control;
pub mod mission;
pub mod occupancy;
pub mod runner;
pub mod planner;
pub mod trajectory;
pub mod vehicle;
pub mod vehicle_link;
pub mod world;

pub use qp_sitl as sitl;
