//! quadpilot: an offboard autopilot for a CrazyFlie-class quadrotor.
//!
//! See ARCHITECTURE.md for the map of the code.

pub mod app;
pub mod commander;
pub mod control;
pub mod dstar;
pub mod fence;
pub mod flight;
pub mod gcs;
pub mod geo;
pub mod identify;
pub mod mapping;
pub mod mission;
pub mod mpgaa;
pub mod occupancy;
pub mod plan_formats;
pub mod planner;
pub mod random_forest;
pub mod report;
pub mod step_response;
pub mod swarm;
pub mod tlog;
pub mod trajectory;
pub mod vehicle;
pub mod view;
pub mod world;

pub use qp_sitl as sitl;
