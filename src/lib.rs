//! quadpilot: an offboard autopilot for a CrazyFlie-class quadrotor.
//!
//! See ARCHITECTURE.md for the map of the code.

pub mod app;
pub mod commander;
pub mod control;
pub mod flight;
pub mod gcs;
pub mod geo;
pub mod mission;
pub mod occupancy;
pub mod plan_formats;
pub mod planner;
pub mod report;
pub mod step_response;
pub mod tlog;
pub mod trajectory;
pub mod vehicle;
/// transitional: removed after the house merge (the implementations moved to `vehicle::udp`,
/// `vehicle::in_process`, `vehicle::param_client`; other streams' branches still name them here).
pub mod vehicle_link {
    pub use crate::vehicle::in_process::InProcessVehicle;
    pub use crate::vehicle::param_client;
    pub use crate::vehicle::udp::{UdpVehicle, UdpVehicleConfig};
}
pub mod world;

pub use qp_sitl as sitl;
