//! The autopilot's view of the vehicle: whatever carries setpoints down and state up.
//!
//! [`VehicleLink`] is the trait the flight loop is written against, so every vehicle flies the
//! same code. Two implementations: [`udp::UdpVehicle`] (MAVLink over UDP to the SITL, the
//! default path of `quadpilot fly`) and [`in_process::InProcessVehicle`] (the SITL harness in
//! this process: fast batch runs, unit tests); [`param_client`] is their shared, pure client of
//! the parameter protocol for the onboard gains, and [`paced::Paced`] keeps an in-process flight
//! no faster than the wall clock.
//!
//! Tick protocol, both: `next_state` returns the state of the vehicle's current tick;
//! `send_target(t, state.time)` answers it. If `next_state` is called again without an answer,
//! the tick passes with no new setpoint (the vehicle holds the last one and its watchdog keeps
//! counting) — over UDP this is an all-ignore `SET_ATTITUDE_TARGET`.

pub mod in_process;
pub mod paced;
pub mod param_client;
pub mod udp;

use qp_wire::gains::AttitudeGains;
use qp_wire::{AttitudeTarget, SimTime, VehicleState};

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

    /// Ask the vehicle to fly with these onboard attitude gains. Never blocks: only the values
    /// that differ from the confirmed ones are queued, as one set per parameter
    /// (`qp_wire::gains::ATTITUDE_PARAMS`, PX4 names), and confirmed or refused later — see
    /// [`Self::take_gain_reports`]. The vehicle checks each set on its own against its current
    /// other gains (range, loop stability), as PX4 does; so sets go out one at a time, the next
    /// only once the previous is decided, in an order that keeps every intermediate set of gains
    /// stable ([`param_client::safe_order`]: e.g. lowering damping and gain
    /// together, the gain goes first), and a later call replaces what is still queued. Over
    /// MAVLink a set is resent until its `PARAM_VALUE` echo arrives (a few tries, with a timeout
    /// in vehicle time); the new value acts from the vehicle's next attitude tick. `Err` only if
    /// this link has no parameter service or cannot send.
    fn set_attitude_gains(&mut self, gains: AttitudeGains) -> anyhow::Result<()> {
        let _ = gains;
        anyhow::bail!("this vehicle link has no parameter service")
    }

    /// The gains the vehicle has confirmed (read at connect, updated by every `PARAM_VALUE`);
    /// `None` until all of them are known, or on links without a parameter service.
    fn attitude_gains(&self) -> Option<AttitudeGains> {
        None
    }

    /// Parameter sets (and connect-time reads) still waiting for their answer.
    fn gains_pending(&self) -> usize {
        0
    }

    /// The outcome of each parameter set since the last call, in the order they were decided.
    fn take_gain_reports(&mut self) -> Vec<GainReport> {
        Vec::new()
    }

    /// What the vehicle has said of itself since the last call: its armed state (over MAVLink,
    /// its HEARTBEAT's; confirmed arm/disarm commands count too) and its status texts (the
    /// watchdog's levelling, landing and motor cut). The autopilot watches these as PX4
    /// watches its own motor and estimator state: a vehicle that disarmed itself is not flown.
    fn take_report(&mut self) -> VehicleReport {
        VehicleReport::default()
    }

    /// The vehicle's latest IMU report (`HIGHRES_IMU`: specific force and gyro, body frame);
    /// `None` on links without one or before the first. What the INDI controller measures
    /// the achieved acceleration with.
    fn imu(&self) -> Option<qp_wire::state::ImuReading> {
        None
    }

    /// The range readings (`DISTANCE_SENSOR`) that arrived since the last call, oldest first;
    /// empty on links without a range sensor. What the autopilot learns its map from: it never
    /// sees the simulator's world.
    fn take_ranges(&mut self) -> Vec<qp_wire::state::RangeReading> {
        Vec::new()
    }
}

/// See [`VehicleLink::take_report`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VehicleReport {
    /// The vehicle's armed state now (`None`: this link cannot tell).
    pub armed: Option<bool>,
    /// Status texts since the last report, oldest first.
    pub texts: Vec<String>,
}

/// What became of one parameter set of [`VehicleLink::set_attitude_gains`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainReport {
    /// The PX4 parameter name (`qp_wire::gains::ATTITUDE_PARAMS`).
    pub name: &'static str,
    /// The value asked for, wire units (deg/s for the `*RATE_MAX`).
    pub requested: f64,
    pub outcome: GainOutcome,
}

/// See [`GainReport`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GainOutcome {
    /// The vehicle echoed the requested value: in force from its next attitude tick.
    Accepted,
    /// The vehicle refused and keeps `current` (wire units).
    Refused { current: f64 },
    /// No echo after every retry; the vehicle's value is unknown until the next `PARAM_VALUE`.
    NoAnswer,
}

/// A battery report: pack voltage and remaining charge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Battery {
    /// Volts.
    pub voltage: f64,
    /// Remaining charge, 0..1.
    pub remaining: f64,
}
