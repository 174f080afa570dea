//! The autopilot's view of the vehicle: whatever carries setpoints down and state up.
//!
//! Two implementations: the in-process SITL harness (fast batch runs, unit tests) and the
//! MAVLink UDP vehicle link (the default path of `quadpilot fly`). The runner is written against
//! this trait only, so both paths fly the same code.

use qp_sitl::{AttitudeTarget, SimTime, VehicleState};

/// A vehicle that the position loop drives one control tick at a time.
pub trait VehicleLink {
    /// Arm the motors; returns once the vehicle has acknowledged.
    fn arm(&mut self) -> anyhow::Result<()>;
    /// Disarm the motors; returns once the vehicle has acknowledged.
    fn disarm(&mut self) -> anyhow::Result<()>;
    /// Block until the state for the next control tick arrives (mocap-like: it may be delayed
    /// and noisy). Its `time` is the vehicle's simulated time stamp.
    fn next_state(&mut self) -> anyhow::Result<VehicleState>;
    /// Send the setpoint computed from the state stamped `for_tick`. In lockstep the vehicle
    /// advances once the setpoint for its current tick has arrived.
    fn send_target(&mut self, target: &AttitudeTarget, for_tick: SimTime) -> anyhow::Result<()>;
    /// The simulator's ground truth for the tick `next_state` last returned, where the link can
    /// see it (in-process). Metrics prefer it: with mocap latency or noise the observed state is
    /// not where the vehicle is.
    fn truth(&self) -> Option<VehicleState> {
        None
    }
    /// The vehicle's latest battery report, where the link carries one.
    fn battery(&self) -> Option<Battery> {
        None
    }
}

/// A battery report: pack voltage and remaining charge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Battery {
    /// Volts.
    pub voltage: f64,
    /// Remaining charge, 0..1.
    pub remaining: f64,
}
