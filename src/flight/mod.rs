//! The one flight pipeline: plan → fit → fly → score.
//!
//! Why it exists: `quadpilot fly` and the commander's navigator (`serve`) do the same job — build
//! the conservative grid of a map, plan each leg by A*, and fuse the legs into one minimum-jerk
//! trajectory that keeps its clearance, each leg at its own speed limit — and a change to time
//! allocation or replanning must be made once. [`prepare`](mod@prepare) holds those steps (the
//! navigator's fly stages call the same [`prepare::plan_route`] and [`prepare::fit_route`]);
//! [`track`](mod@track) is the 100 Hz position loop against any
//! [`VehicleLink`](crate::vehicle::VehicleLink), and [`metrics`](mod@metrics) scores a flown
//! mission (DESIGN §5). It decides nothing about transport: the same [`fly`] drives the
//! in-process harness and the MAVLink UDP vehicle.

pub mod metrics;
pub mod prepare;
pub mod replan;
pub mod scene;
pub mod swarm;
pub mod track;

pub use metrics::{metrics, path_clearance, Metrics};
pub use prepare::{default_allocation, prepare, PrepareError, Prepared};
pub use track::{
    fly, goal_ending, track, track_with, Ending, Flight, FlyConfig, LatencyCompensation, Tick,
    TickObserver, Tracker, GOAL_TOLERANCE, STOPPED_SPEED,
};
