//! What the vehicle link's receive paths counted: every frame parsed, and every input dropped,
//! clamped or repaired, by cause. One struct for the framer ([`crate::framing`]) and the codec's
//! sanitisers ([`crate::codec`]), so a link reports one set of figures (e.g. in `SYS_STATUS`).

use serde::{Deserialize, Serialize};

/// Every frame parsed and every input dropped, clamped or repaired, by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Datagrams handed to [`crate::framing::parse_datagram`].
    pub datagrams: u64,
    /// Frames that passed framing, CRC and payload decoding.
    pub frames: u64,
    /// Bytes skipped outside any valid frame (garbage).
    pub junk_bytes: u64,
    /// Frames cut short by the end of the datagram.
    pub truncated: u64,
    /// Frames with a CRC mismatch.
    pub bad_crc: u64,
    /// Frames with a message id this dialect does not know.
    pub unknown_id: u64,
    /// Frames with unsupported incompatibility flags.
    pub bad_flags: u64,
    /// Frames whose payload the dialect could not decode (bad enum value, oversize payload).
    pub bad_payload: u64,
    /// Messages addressed to another system or component.
    pub not_for_us: u64,
    /// Messages of a type the receiver does not handle (counted by the receiver).
    pub ignored: u64,
    /// `SET_ATTITUDE_TARGET`s accepted (including empty ones).
    pub setpoints: u64,
    /// ... of which carried nothing (all fields ignored).
    pub setpoints_empty: u64,
    /// Setpoints rejected: NaN / infinite thrust.
    pub thrust_rejected: u64,
    /// Thrust clamped into `[0, 1]`.
    pub thrust_clamped: u64,
    /// Setpoints rejected: zero, NaN or infinite quaternion.
    pub quaternion_rejected: u64,
    /// Non-unit quaternions normalised.
    pub quaternion_normalised: u64,
    /// Setpoints rejected: NaN / infinite body rates.
    pub rates_rejected: u64,
    /// Body rates clamped to ±[`crate::codec::MAX_BODY_RATE`].
    pub rates_clamped: u64,
    /// Setpoints rejected: unsupported type_mask (3-D thrust), or an ignored field with no
    /// previous setpoint to take it from.
    pub setpoint_unsupported: u64,
    /// Lockstep setpoints whose `time_boot_ms` is not the current tick (late duplicates).
    pub stale: u64,
    /// Commands received / rejected (unknown command, bad parameters).
    pub commands: u64,
    pub commands_rejected: u64,
    /// State messages (autopilot side) rejected for non-finite values.
    pub state_rejected: u64,
    /// Range readings (`DISTANCE_SENSOR`, autopilot side) accepted.
    pub ranges: u64,
    /// ... rejected: unusable quaternion, absurd limits, a distance below the minimum.
    pub ranges_rejected: u64,
    /// Parameter requests (PARAM_REQUEST_LIST / _READ, PARAM_SET) decoded.
    pub params: u64,
    /// ... naming no parameter we have (unknown or garbled name, index out of range).
    pub params_unknown: u64,
    /// PARAM_SETs refused by the decoder: wrong type, NaN / infinite value.
    pub params_malformed: u64,
    /// PARAM_VALUEs (autopilot side) dropped: unknown name, wrong type, not finite.
    pub param_values_rejected: u64,
}

impl Counters {
    /// Inputs dropped at the framing layer.
    pub fn frames_dropped(&self) -> u64 {
        self.truncated + self.bad_crc + self.unknown_id + self.bad_flags + self.bad_payload
    }

    /// Setpoints rejected by the sanitiser.
    pub fn setpoints_rejected(&self) -> u64 {
        self.thrust_rejected
            + self.quaternion_rejected
            + self.rates_rejected
            + self.setpoint_unsupported
    }

    /// Everything dropped: frames, rejected setpoints, stale setpoints, foreign messages,
    /// rejected commands, states and parameter messages.
    pub fn dropped(&self) -> u64 {
        self.frames_dropped()
            + self.setpoints_rejected()
            + self.stale
            + self.not_for_us
            + self.commands_rejected
            + self.state_rejected
            + self.params_unknown
            + self.params_malformed
            + self.param_values_rejected
    }

    /// Values repaired instead of dropped.
    pub fn repaired(&self) -> u64 {
        self.thrust_clamped + self.quaternion_normalised + self.rates_clamped
    }
}
