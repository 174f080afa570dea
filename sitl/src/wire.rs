//! Translation between MAVLink messages and the SITL's internal types — and nothing else.
//!
//! This module owns the vehicle-link *vocabulary*: which MAVLink fields carry which internal
//! quantity, in which frame, and what is done with hostile input. It decides nothing about
//! timing or control; [`crate::link`] (UDP) and `quadpilot::vehicle_link` (autopilot side) use it.
//! Frames are converted through [`crate::frames`] only: ENU/FLU inside, NED/FRD on the wire.
//!
//! # Framing
//! A UDP datagram may hold several MAVLink frames (v1 or v2). [`parse_datagram`] walks the
//! bytes, validates each candidate with the `mavlink` crate's CRC and message tables, decodes it
//! with the crate's generated parsers, and counts every byte or frame it drops in [`Counters`]
//! (the crate's own readers skip bad frames silently, so we do the walk ourselves to count).
//! It never panics, whatever the input. [`walk_frames`] is the same walk handing out each
//! frame's bytes too: the GCS link (`quadpilot::gcs::link`) checks MAVLink 2 signatures on them.
//! It is the only framing walk of both crates.
//!
//! # Setpoints (`SET_ATTITUDE_TARGET`)
//! [`decode_attitude_target`] honours `type_mask`:
//! * attitude not ignored → attitude mode; the non-ignored body rates are feed-forward;
//! * attitude ignored, some rate not ignored → rate mode (ignored axes: zero rate);
//! * attitude and all rates ignored, throttle not ignored → thrust-only update: the previous
//!   setpoint's attitude/rates are kept;
//! * everything ignored → [`Setpoint::Empty`]: no new setpoint, but in lockstep it still
//!   releases the tick (the autopilot uses it to let time pass without commanding anything);
//! * throttle ignored → the previous setpoint's thrust;
//! * `THRUST_BODY_SET` (3-D thrust) → unsupported, rejected.
//!
//! Sanitising: NaN/±inf thrust → rejected; thrust clamped to `[0, 1]`; a zero, NaN or infinite
//! quaternion → rejected; a non-unit quaternion → normalised; NaN/inf body rates → rejected;
//! body rates clamped to ±[`MAX_BODY_RATE`]. Every rejection, clamp and normalisation is counted.
//!
//! # Parameters
//! The onboard attitude gains are a parameter service ([`crate::params::ATTITUDE_PARAMS`],
//! PX4 names): [`decode_param_request`] turns `PARAM_REQUEST_LIST` / `PARAM_REQUEST_READ` /
//! `PARAM_SET` into a [`ParamRequest`] (names matched exactly, unterminated 16-byte ids
//! handled, wrong type and NaN refused), [`param_value`] / [`param_error`] answer it. All values
//! are REAL32, so PX4's bytewise encoding and the C-cast one are the same bytes.
//!
//! # Thrust curve
//! `thrust` ∈ `[0, 1]` is collective thrust normalised by the vehicle's maximum:
//! `T [N] = thrust · T_max`, `T_max = 4 k_thrust ω_max²` (0.575 N for the CrazyFlie), the curve
//! of `VehicleParams::thrust_from_normalised`. Linear in force, so the autopilot inverts it with
//! nothing but `T_max`: hover is `m g / T_max` ≈ 0.51.

use crate::frames::{
    enu_flu_to_ned_frd, enu_to_ned, flu_to_frd, frd_to_flu, ned_frd_to_enu_flu, ned_quat_from_wire,
    ned_quat_to_wire, ned_to_enu, Frd, Ned,
};
use crate::harness::{ParamReply, ParamRequest};
use crate::params::{AttitudeGains, GainsError, ATTITUDE_PARAMS};
use crate::state::{AttitudeTarget, VehicleState};
use crate::units::{NormThrust, SimTime};
use mavlink::dialects::common as mav;
use mavlink::types::CharArray;
use mavlink::{MavHeader, MavlinkVersion, Message};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use mav::MavMessage;

/// The SITL's MAVLink system id on the vehicle link.
pub const SITL_SYSTEM: u8 = 1;
/// The SITL's component id (the autopilot / flight controller).
pub const SITL_COMPONENT: u8 = 1;
/// The offboard autopilot's component id (MAV_COMP_ID_ONBOARD_COMPUTER).
pub const AUTOPILOT_COMPONENT: u8 = 191;
/// Body rates beyond this (rad/s, ≈ 2000 °/s, the CrazyFlie gyro range) are clamped.
pub const MAX_BODY_RATE: f64 = 35.0;

/// Every frame parsed and every input dropped, clamped or repaired, by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Datagrams handed to [`parse_datagram`].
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
    /// Body rates clamped to ±[`MAX_BODY_RATE`].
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

// ----------------------------------------------------------------------------------------------
// Framing
// ----------------------------------------------------------------------------------------------

/// The MAVLink 1 start marker.
pub const STX_V1: u8 = 0xFE;
/// The MAVLink 2 start marker.
pub const STX_V2: u8 = 0xFD;
const V1_HEADER: usize = 6; // stx, len, seq, sys, comp, msgid
/// A MAVLink 2 header: stx, len, incompat, compat, seq, sys, comp, msgid\[3\] (the message
/// id is little-endian at bytes 7..10).
pub const V2_HEADER: usize = 10;
/// The checksum after the payload.
pub const CRC_LEN: usize = 2;
/// A MAVLink 2 signature after the checksum: link id, 48-bit timestamp, 48-bit signature.
pub const SIGNATURE_LEN: usize = 13;
/// The MAVLink 2 incompatibility flag of a signed frame (header byte 2).
pub const IFLAG_SIGNED: u8 = 0x01;

// A short-lived return value: boxing the message would cost an allocation per frame.
#[allow(clippy::large_enum_variant)]
enum Candidate {
    /// A valid frame of this many bytes.
    Frame(usize, MavHeader, MavMessage),
    /// Not a frame here: skip the marker byte and look again.
    Reject,
    /// Runs past the end of the buffer.
    Truncated,
}

fn known_id(id: u32) -> bool {
    MavMessage::default_message_from_id(id).is_some()
}

fn candidate(buf: &[u8], c: &mut Counters) -> Candidate {
    let v2 = buf[0] == STX_V2;
    let header_len = if v2 { V2_HEADER } else { V1_HEADER };
    if buf.len() < header_len {
        return Candidate::Truncated;
    }
    let payload_len = buf[1] as usize;
    let (signature_len, id, seq, sys, comp) = if v2 {
        let incompat = buf[2];
        if incompat & !IFLAG_SIGNED != 0 {
            c.bad_flags += 1;
            return Candidate::Reject;
        }
        let sig = if incompat & IFLAG_SIGNED != 0 {
            SIGNATURE_LEN
        } else {
            0
        };
        let id = u32::from_le_bytes([buf[7], buf[8], buf[9], 0]);
        (sig, id, buf[4], buf[5], buf[6])
    } else {
        (0, buf[5] as u32, buf[2], buf[3], buf[4])
    };
    let crc_at = header_len + payload_len;
    let frame_len = crc_at + CRC_LEN + signature_len;
    if buf.len() < frame_len {
        return Candidate::Truncated;
    }
    let expected = u16::from_le_bytes([buf[crc_at], buf[crc_at + 1]]);
    let actual = mavlink::calculate_crc(&buf[1..crc_at], MavMessage::extra_crc(id));
    if actual != expected {
        if known_id(id) {
            c.bad_crc += 1;
        } else {
            c.unknown_id += 1;
        }
        return Candidate::Reject;
    }
    let version = if v2 {
        MavlinkVersion::V2
    } else {
        MavlinkVersion::V1
    };
    match MavMessage::parse(version, id, &buf[header_len..crc_at]) {
        Ok(msg) => Candidate::Frame(
            frame_len,
            MavHeader {
                system_id: sys as u32,
                component_id: comp,
                sequence: seq,
            },
            msg,
        ),
        Err(mavlink::error::ParserError::UnknownMessage { .. }) => {
            c.unknown_id += 1;
            Candidate::Reject
        }
        Err(_) => {
            c.bad_payload += 1;
            Candidate::Reject
        }
    }
}

/// Walk one datagram and call `on_frame` for every valid MAVLink frame in it, in order.
/// Everything else is skipped and counted. Never panics.
pub fn parse_datagram(
    buf: &[u8],
    counters: &mut Counters,
    mut on_frame: impl FnMut(MavHeader, MavMessage),
) {
    walk_frames(buf, counters, |_, header, msg| on_frame(header, msg));
}

/// [`parse_datagram`] handing out each frame's bytes too (header to signature, e.g. for a
/// MAVLink 2 signature check): `on_frame(raw, header, msg)` for every valid frame, in order,
/// called before the walk goes on (so what it changes applies to the next frames of the same
/// datagram). Every byte of `buf` is either in a frame handed out or counted in
/// `junk_bytes`. Never panics, never allocates.
pub fn walk_frames(
    buf: &[u8],
    counters: &mut Counters,
    mut on_frame: impl FnMut(&[u8], MavHeader, MavMessage),
) {
    counters.datagrams += 1;
    let mut i = 0;
    while i < buf.len() {
        // Seek a marker; bytes before it are junk.
        let rest = &buf[i..];
        let Some(off) = rest.iter().position(|&b| b == STX_V1 || b == STX_V2) else {
            counters.junk_bytes += rest.len() as u64;
            return;
        };
        counters.junk_bytes += off as u64;
        i += off;
        match candidate(&buf[i..], counters) {
            Candidate::Frame(len, header, msg) => {
                counters.frames += 1;
                on_frame(&buf[i..i + len], header, msg);
                i += len;
            }
            Candidate::Reject => {
                counters.junk_bytes += 1;
                i += 1;
            }
            Candidate::Truncated => {
                counters.truncated += 1;
                counters.junk_bytes += (buf.len() - i) as u64;
                return;
            }
        }
    }
}

/// Serialises MAVLink 2 frames from one sender, keeping its sequence number.
#[derive(Debug, Clone)]
pub struct Encoder {
    system: u8,
    component: u8,
    sequence: u8,
}

impl Encoder {
    pub fn new(system: u8, component: u8) -> Self {
        Encoder {
            system,
            component,
            sequence: 0,
        }
    }

    /// The SITL's encoder (system 1, component 1).
    pub fn sitl() -> Self {
        Self::new(SITL_SYSTEM, SITL_COMPONENT)
    }

    /// The autopilot's encoder on the vehicle link (system 1, component 191).
    pub fn autopilot() -> Self {
        Self::new(SITL_SYSTEM, AUTOPILOT_COMPONENT)
    }

    /// Append one frame to `out`.
    pub fn push(&mut self, out: &mut Vec<u8>, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.system as u32,
            component_id: self.component,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        // Writing into a Vec cannot fail.
        let _ = mavlink::write_v2_msg(out, header, msg);
    }

    /// One frame as a fresh buffer.
    pub fn frame(&mut self, msg: &MavMessage) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        self.push(&mut out, msg);
        out
    }
}

// ----------------------------------------------------------------------------------------------
// State (up): SITL → autopilot
// ----------------------------------------------------------------------------------------------

fn f32s(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Position and velocity, `LOCAL_NED`.
pub fn local_position_ned(s: &VehicleState) -> mav::LOCAL_POSITION_NED_DATA {
    let [x, y, z] = f32s(&enu_to_ned(&s.position).0);
    let [vx, vy, vz] = f32s(&enu_to_ned(&s.velocity).0);
    mav::LOCAL_POSITION_NED_DATA {
        time_boot_ms: s.time.millis(),
        x,
        y,
        z,
        vx,
        vy,
        vz,
    }
}

/// Attitude (FRD body → NED, `[w, x, y, z]`) and FRD body rates.
pub fn attitude_quaternion(s: &VehicleState) -> mav::ATTITUDE_QUATERNION_DATA {
    let [q1, q2, q3, q4] = ned_quat_to_wire(&enu_flu_to_ned_frd(&s.attitude));
    let [rollspeed, pitchspeed, yawspeed] = f32s(&flu_to_frd(&s.body_rates).0);
    mav::ATTITUDE_QUATERNION_DATA {
        time_boot_ms: s.time.millis(),
        q1,
        q2,
        q3,
        q4,
        rollspeed,
        pitchspeed,
        yawspeed,
        repr_offset_q: [0.0; 4],
    }
}

/// Rotor speeds (rad/s) in `actuator[0..4]`, motor order of the vehicle layout.
pub fn actuator_output_status(s: &VehicleState) -> mav::ACTUATOR_OUTPUT_STATUS_DATA {
    let mut actuator = [0.0f32; 32];
    for (a, w) in actuator.iter_mut().zip(s.rotor_speeds.iter()) {
        *a = *w as f32;
    }
    mav::ACTUATOR_OUTPUT_STATUS_DATA {
        time_usec: s.time.micros(),
        active: 4,
        actuator,
    }
}

/// The same state as one `ODOMETRY` message (mocap estimator, `LOCAL_NED` / `BODY_FRD`).
pub fn odometry(s: &VehicleState) -> mav::ODOMETRY_DATA {
    let [x, y, z] = f32s(&enu_to_ned(&s.position).0);
    let [vx, vy, vz] = f32s(&enu_to_ned(&s.velocity).0);
    let [rollspeed, pitchspeed, yawspeed] = f32s(&flu_to_frd(&s.body_rates).0);
    let mut cov = [f32::NAN; 21];
    cov[0] = f32::NAN; // unknown covariance, per the spec
    mav::ODOMETRY_DATA {
        time_usec: s.time.micros(),
        x,
        y,
        z,
        q: ned_quat_to_wire(&enu_flu_to_ned_frd(&s.attitude)),
        vx,
        vy,
        vz,
        rollspeed,
        pitchspeed,
        yawspeed,
        pose_covariance: cov,
        velocity_covariance: cov,
        frame_id: mav::MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: mav::MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: 0,
        estimator_type: mav::MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
        quality: 100,
    }
}

/// IMU: specific force (m/s², FLU in, FRD out) and gyro (rad/s).
pub fn highres_imu(
    time: SimTime,
    accel_flu: &Vector3<f64>,
    gyro_flu: &Vector3<f64>,
) -> mav::HIGHRES_IMU_DATA {
    let [xacc, yacc, zacc] = f32s(&flu_to_frd(accel_flu).0);
    let [xgyro, ygyro, zgyro] = f32s(&flu_to_frd(gyro_flu).0);
    use mav::HighresImuUpdatedFlags as F;
    mav::HIGHRES_IMU_DATA {
        time_usec: time.micros(),
        xacc,
        yacc,
        zacc,
        xgyro,
        ygyro,
        zgyro,
        xmag: 0.0,
        ymag: 0.0,
        zmag: 0.0,
        abs_pressure: 0.0,
        diff_pressure: 0.0,
        pressure_alt: 0.0,
        temperature: 25.0,
        fields_updated: F::HIGHRES_IMU_UPDATED_XACC
            | F::HIGHRES_IMU_UPDATED_YACC
            | F::HIGHRES_IMU_UPDATED_ZACC
            | F::HIGHRES_IMU_UPDATED_XGYRO
            | F::HIGHRES_IMU_UPDATED_YGYRO
            | F::HIGHRES_IMU_UPDATED_ZGYRO
            | F::HIGHRES_IMU_UPDATED_TEMPERATURE,
        id: 0,
    }
}

/// A 1-cell LiPo: `voltage` in volts, `remaining` in `[0, 1]`.
pub fn battery_status(voltage: f64, remaining: f64) -> mav::BATTERY_STATUS_DATA {
    let mut voltages = [u16::MAX; 10];
    voltages[0] = (voltage.clamp(0.0, 60.0) * 1000.0).round() as u16;
    let pct = (remaining.clamp(0.0, 1.0) * 100.0).round() as i8;
    use mav::MavBatteryChargeState as C;
    let charge_state = match pct {
        p if p > 30 => C::MAV_BATTERY_CHARGE_STATE_OK,
        p if p > 15 => C::MAV_BATTERY_CHARGE_STATE_LOW,
        p if p > 5 => C::MAV_BATTERY_CHARGE_STATE_CRITICAL,
        _ => C::MAV_BATTERY_CHARGE_STATE_EMERGENCY,
    };
    mav::BATTERY_STATUS_DATA {
        current_consumed: -1,
        energy_consumed: -1,
        temperature: i16::MAX,
        voltages,
        current_battery: -1,
        id: 0,
        battery_function: mav::MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: mav::MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        battery_remaining: pct,
        time_remaining: 0,
        charge_state,
        voltages_ext: [0; 4],
        mode: mav::MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
        fault_bitmask: mav::MavBatteryFault::empty(),
    }
}

/// SYS_STATUS with the link's drop counters in `drop_rate_comm` / `errors_comm`.
pub fn sys_status(
    voltage: f64,
    remaining: f64,
    healthy: bool,
    counters: &Counters,
) -> mav::SYS_STATUS_DATA {
    use mav::MavSysStatusSensor as S;
    let present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | S::MAV_SYS_STATUS_SENSOR_BATTERY;
    let health = if healthy {
        present
    } else {
        present & !S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    };
    let received = counters.frames + counters.frames_dropped();
    let drop_rate = (counters.frames_dropped() * 10_000)
        .checked_div(received)
        .map_or(0, |r| r.min(10_000) as u16);
    mav::SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: present,
        onboard_control_sensors_health: health,
        load: 0,
        voltage_battery: (voltage.clamp(0.0, 60.0) * 1000.0).round() as u16,
        current_battery: -1,
        drop_rate_comm: drop_rate,
        errors_comm: counters.dropped().min(u16::MAX as u64) as u16,
        errors_count1: 0,
        errors_count2: 0,
        errors_count3: 0,
        errors_count4: 0,
        battery_remaining: (remaining.clamp(0.0, 1.0) * 100.0).round() as i8,
        onboard_control_sensors_present_extended: mav::MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: mav::MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: mav::MavSysStatusSensorExtended::empty(),
    }
}

/// The SITL's heartbeat: a quadrotor flight controller, armed flag in `base_mode`.
pub fn heartbeat_vehicle(armed: bool, status: mav::MavState) -> mav::HEARTBEAT_DATA {
    let mut base_mode = mav::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mav::MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
        | mav::MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
    if armed {
        base_mode |= mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    mav::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mav::MavType::MAV_TYPE_QUADROTOR,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode,
        system_status: status,
        mavlink_version: 3,
    }
}

/// EXTENDED_SYS_STATE: on the ground, in the air, or landing (the watchdog's descent).
pub fn extended_sys_state(landed: bool, landing: bool) -> mav::EXTENDED_SYS_STATE_DATA {
    use mav::MavLandedState as L;
    mav::EXTENDED_SYS_STATE_DATA {
        vtol_state: mav::MavVtolState::MAV_VTOL_STATE_UNDEFINED,
        landed_state: if landed {
            L::MAV_LANDED_STATE_ON_GROUND
        } else if landing {
            L::MAV_LANDED_STATE_LANDING
        } else {
            L::MAV_LANDED_STATE_IN_AIR
        },
    }
}

/// The autopilot's heartbeat on the vehicle link (an onboard controller, not a vehicle).
pub fn heartbeat_companion() -> mav::HEARTBEAT_DATA {
    mav::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mav::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: mav::MavModeFlag::empty(),
        system_status: mav::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }
}

/// Whether a heartbeat says armed.
pub fn heartbeat_armed(hb: &mav::HEARTBEAT_DATA) -> bool {
    hb.base_mode
        .contains(mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
}

/// The characters a STATUSTEXT holds (bytes; longer texts are cut at a char boundary).
pub const STATUSTEXT_LEN: usize = 50;

/// STATUSTEXT (text cut to the 50-byte field).
pub fn statustext(severity: mav::MavSeverity, text: &str) -> mav::STATUSTEXT_DATA {
    let mut cut = text.len().min(STATUSTEXT_LEN);
    while !text.is_char_boundary(cut) {
        cut -= 1;
    }
    mav::STATUSTEXT_DATA {
        severity,
        text: text[..cut].into(),
        id: 0,
        chunk_seq: 0,
    }
}

/// The text of a STATUSTEXT, lossily.
pub fn statustext_str(st: &mav::STATUSTEXT_DATA) -> String {
    let bytes: &[u8] = &st.text[..];
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// Build a VehicleState from the state messages of one tick (autopilot side). Rotor speeds come
/// from `ACTUATOR_OUTPUT_STATUS` when given (zeros otherwise). `None` (and counted) if any value is
/// non-finite or the quaternion is unusable.
pub fn state_from_wire(
    lpn: &mav::LOCAL_POSITION_NED_DATA,
    aq: &mav::ATTITUDE_QUATERNION_DATA,
    rotors: Option<&mav::ACTUATOR_OUTPUT_STATUS_DATA>,
    counters: &mut Counters,
) -> Option<VehicleState> {
    let v = |a: f32, b: f32, c: f32| Vector3::new(a as f64, b as f64, c as f64);
    let p = v(lpn.x, lpn.y, lpn.z);
    let vel = v(lpn.vx, lpn.vy, lpn.vz);
    let w = v(aq.rollspeed, aq.pitchspeed, aq.yawspeed);
    let q = ned_quat_from_wire([aq.q1, aq.q2, aq.q3, aq.q4]);
    let (Some(q), true) = (
        q,
        p.iter()
            .chain(vel.iter())
            .chain(w.iter())
            .all(|x| x.is_finite()),
    ) else {
        counters.state_rejected += 1;
        return None;
    };
    let mut rotor_speeds = [0.0; 4];
    if let Some(r) = rotors {
        for (o, a) in rotor_speeds.iter_mut().zip(r.actuator.iter()) {
            *o = if a.is_finite() { *a as f64 } else { 0.0 };
        }
    }
    Some(VehicleState {
        time: time_from_millis(lpn.time_boot_ms),
        position: ned_to_enu(&Ned(p)),
        velocity: ned_to_enu(&Ned(vel)),
        attitude: ned_frd_to_enu_flu(&q),
        body_rates: frd_to_flu(&Frd(w)),
        rotor_speeds,
    })
}

/// `time_boot_ms` → simulated time, exactly as the harness stamps its ticks.
pub fn time_from_millis(ms: u32) -> SimTime {
    SimTime(ms as f64 / 1e3)
}

// ----------------------------------------------------------------------------------------------
// Setpoints (down): autopilot → SITL
// ----------------------------------------------------------------------------------------------

use mav::AttitudeTargetTypemask as Tm;

fn rates_ignore_all() -> Tm {
    Tm::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | Tm::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | Tm::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
}

/// Encode a setpoint as `SET_ATTITUDE_TARGET` to the SITL, `time_boot_ms` = the tick it answers.
pub fn encode_attitude_target(
    t: &AttitudeTarget,
    for_tick: SimTime,
) -> mav::SET_ATTITUDE_TARGET_DATA {
    let mut mask = Tm::empty();
    let q = match &t.attitude {
        Some(a) => ned_quat_to_wire(&enu_flu_to_ned_frd(a)),
        None => {
            mask |= Tm::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE;
            [1.0, 0.0, 0.0, 0.0]
        }
    };
    let [r, p, y] = match &t.body_rates {
        Some(w) => f32s(&flu_to_frd(w).0),
        None => {
            mask |= rates_ignore_all();
            [0.0; 3]
        }
    };
    mav::SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: for_tick.millis(),
        q,
        body_roll_rate: r,
        body_pitch_rate: p,
        body_yaw_rate: y,
        thrust: t.thrust.0 as f32,
        target_system: SITL_SYSTEM,
        target_component: SITL_COMPONENT,
        type_mask: mask,
        thrust_body: [0.0; 3],
    }
}

/// A `SET_ATTITUDE_TARGET` that ignores every field: "no new setpoint for this tick" (releases a
/// lockstep tick without commanding anything).
pub fn empty_attitude_target(for_tick: SimTime) -> mav::SET_ATTITUDE_TARGET_DATA {
    mav::SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: for_tick.millis(),
        q: [1.0, 0.0, 0.0, 0.0],
        target_system: SITL_SYSTEM,
        target_component: SITL_COMPONENT,
        type_mask: Tm::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            | Tm::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
            | rates_ignore_all(),
        ..mav::SET_ATTITUDE_TARGET_DATA::DEFAULT
    }
}

/// The outcome of decoding one `SET_ATTITUDE_TARGET`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// A sanitised setpoint.
    Target(AttitudeTarget),
    /// Every field ignored: nothing to apply (still a valid lockstep release).
    Empty,
    /// Rejected (counted).
    Rejected,
}

/// Whether a message is addressed to the SITL (system 1 component 1, or broadcast).
pub fn addressed_to_sitl(target_system: u8, target_component: u8) -> bool {
    (target_system == SITL_SYSTEM || target_system == 0)
        && (target_component == SITL_COMPONENT || target_component == 0)
}

/// Decode and sanitise a `SET_ATTITUDE_TARGET` (rules in the module doc). `previous` is the last
/// accepted setpoint, used for fields the type_mask ignores.
pub fn decode_attitude_target(
    m: &mav::SET_ATTITUDE_TARGET_DATA,
    previous: Option<&AttitudeTarget>,
    c: &mut Counters,
) -> Setpoint {
    if !addressed_to_sitl(m.target_system, m.target_component) {
        c.not_for_us += 1;
        return Setpoint::Rejected;
    }
    let mask = m.type_mask;
    if mask.contains(Tm::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET) {
        c.setpoint_unsupported += 1;
        return Setpoint::Rejected;
    }
    let ignore_att = mask.contains(Tm::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE);
    let ignore_thr = mask.contains(Tm::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE);
    let ignore_rate = [
        mask.contains(Tm::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE),
        mask.contains(Tm::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE),
        mask.contains(Tm::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE),
    ];
    let all_rates_ignored = ignore_rate.iter().all(|&b| b);
    if ignore_att && ignore_thr && all_rates_ignored {
        c.setpoints += 1;
        c.setpoints_empty += 1;
        return Setpoint::Empty;
    }

    // Thrust.
    let thrust = if ignore_thr {
        match previous {
            Some(p) => p.thrust,
            None => {
                c.setpoint_unsupported += 1;
                return Setpoint::Rejected;
            }
        }
    } else {
        let u = m.thrust;
        if !u.is_finite() {
            c.thrust_rejected += 1;
            return Setpoint::Rejected;
        }
        let clamped = (u as f64).clamp(0.0, 1.0);
        if clamped != u as f64 {
            c.thrust_clamped += 1;
        }
        NormThrust(clamped)
    };

    // Body rates (FRD on the wire).
    let raw = [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate];
    let mut frd = Vector3::zeros();
    let mut clamped_any = false;
    for i in 0..3 {
        if ignore_rate[i] {
            continue;
        }
        let r = raw[i];
        if !r.is_finite() {
            c.rates_rejected += 1;
            return Setpoint::Rejected;
        }
        let v = (r as f64).clamp(-MAX_BODY_RATE, MAX_BODY_RATE);
        clamped_any |= v != r as f64;
        frd[i] = v;
    }
    let rates = (!all_rates_ignored).then(|| frd_to_flu(&Frd(frd)));

    let (attitude, body_rates) = if !ignore_att {
        let q = m.q;
        let Some(nq) = ned_quat_from_wire(q) else {
            c.quaternion_rejected += 1;
            return Setpoint::Rejected;
        };
        let norm = q
            .iter()
            .map(|x| (*x as f64) * (*x as f64))
            .sum::<f64>()
            .sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            c.quaternion_normalised += 1;
        }
        (Some(ned_frd_to_enu_flu(&nq)), rates)
    } else if !all_rates_ignored {
        (None, rates)
    } else {
        // Thrust-only update.
        match previous {
            Some(p) => (p.attitude, p.body_rates),
            None => {
                c.setpoint_unsupported += 1;
                return Setpoint::Rejected;
            }
        }
    };
    if clamped_any {
        c.rates_clamped += 1;
    }
    c.setpoints += 1;
    Setpoint::Target(AttitudeTarget {
        attitude,
        body_rates,
        thrust,
    })
}

/// The f32 wire image of a setpoint: what the SITL applies after a round trip through
/// `SET_ATTITUDE_TARGET` (used by the in-process path to fly exactly like the UDP one).
pub fn quantise_target(t: &AttitudeTarget) -> AttitudeTarget {
    let mut c = Counters::default();
    match decode_attitude_target(&encode_attitude_target(t, SimTime(0.0)), None, &mut c) {
        Setpoint::Target(q) => q,
        _ => *t,
    }
}

/// The f32 wire image of a state (see [`quantise_target`]).
pub fn quantise_state(s: &VehicleState) -> VehicleState {
    let mut c = Counters::default();
    let mut out = state_from_wire(
        &local_position_ned(s),
        &attitude_quaternion(s),
        Some(&actuator_output_status(s)),
        &mut c,
    )
    .unwrap_or(*s);
    out.time = s.time;
    out
}

// ----------------------------------------------------------------------------------------------
// Commands
// ----------------------------------------------------------------------------------------------

/// MAV_CMD_COMPONENT_ARM_DISARM param2 value that forces arming/disarming (PX4/ArduPilot).
pub const ARM_FORCE_MAGIC: f32 = 21196.0;

/// A command the SITL understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleCommand {
    Arm,
    Disarm,
}

/// `COMMAND_LONG` for arm (`true`) or disarm.
pub fn arm_disarm_command(arm: bool, confirmation: u8) -> mav::COMMAND_LONG_DATA {
    mav::COMMAND_LONG_DATA {
        param1: if arm { 1.0 } else { 0.0 },
        command: mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: SITL_SYSTEM,
        target_component: SITL_COMPONENT,
        confirmation,
        ..mav::COMMAND_LONG_DATA::DEFAULT
    }
}

/// Decode a `COMMAND_LONG` addressed to the SITL. `Err(result)` is what to ACK otherwise
/// (`None` inside: not for us, do not answer).
pub fn decode_command(
    m: &mav::COMMAND_LONG_DATA,
    c: &mut Counters,
) -> Result<VehicleCommand, Option<mav::MavResult>> {
    if !addressed_to_sitl(m.target_system, m.target_component) {
        c.not_for_us += 1;
        return Err(None);
    }
    c.commands += 1;
    match m.command {
        mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
            if m.param1 == 1.0 {
                Ok(VehicleCommand::Arm)
            } else if m.param1 == 0.0 {
                Ok(VehicleCommand::Disarm)
            } else {
                c.commands_rejected += 1;
                Err(Some(mav::MavResult::MAV_RESULT_DENIED))
            }
        }
        _ => {
            c.commands_rejected += 1;
            Err(Some(mav::MavResult::MAV_RESULT_UNSUPPORTED))
        }
    }
}

/// `COMMAND_ACK` to the sender of a command.
pub fn command_ack(
    command: mav::MavCmd,
    result: mav::MavResult,
    to: &MavHeader,
) -> mav::COMMAND_ACK_DATA {
    mav::COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to.system_id.min(255) as u8,
        target_component: to.component_id,
    }
}

// ----------------------------------------------------------------------------------------------
// Parameters (both ways): the onboard attitude gains
// ----------------------------------------------------------------------------------------------

/// The id of a parameter message as text: the bytes up to the first NUL, or all 16 when there is
/// none (the spec's unterminated 16-character case); `None` if that is not UTF-8.
pub fn param_id_str(id: &[u8; 16]) -> Option<&str> {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    std::str::from_utf8(&id[..end]).ok()
}

fn param_id(index: usize) -> CharArray<16> {
    ATTITUDE_PARAMS.get(index).map_or("", |p| p.name).into()
}

/// A parameter request that names no parameter of ours: answered by `PARAM_ERROR`
/// (`MAV_PARAM_ERROR_DOES_NOT_EXIST`) echoing what was asked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnknownParam {
    pub param_id: [u8; 16],
    pub param_index: i16,
}

/// What a parameter-protocol message addressed to the SITL asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamDecoded {
    /// Not a parameter request (or not for us: counted as such).
    None,
    Request(ParamRequest),
    Unknown(UnknownParam),
}

/// Decode `PARAM_REQUEST_LIST`, `PARAM_REQUEST_READ` (by index when `param_index ≥ 0`, else by
/// name, as the spec says) and `PARAM_SET` addressed to the SITL. A `PARAM_SET` of a known
/// parameter with a type other than `REAL32` or a NaN/infinite value becomes
/// [`ParamRequest::Refused`] (answered with the unchanged value); range and stability are the
/// vehicle's decision. Names match exactly (PX4 is case-sensitive). Never panics.
pub fn decode_param_request(msg: &MavMessage, c: &mut Counters) -> ParamDecoded {
    let (target, id, index) = match msg {
        MavMessage::PARAM_REQUEST_LIST(m) => ((m.target_system, m.target_component), None, -1),
        MavMessage::PARAM_REQUEST_READ(m) => (
            (m.target_system, m.target_component),
            Some(*m.param_id),
            m.param_index,
        ),
        MavMessage::PARAM_SET(m) => ((m.target_system, m.target_component), Some(*m.param_id), -1),
        _ => return ParamDecoded::None,
    };
    if !addressed_to_sitl(target.0, target.1) {
        c.not_for_us += 1;
        return ParamDecoded::None;
    }
    c.params += 1;
    let Some(id) = id else {
        return ParamDecoded::Request(ParamRequest::List);
    };
    let found = if index >= 0 {
        let i = index as usize;
        (i < ATTITUDE_PARAMS.len()).then_some(i)
    } else {
        param_id_str(&id).and_then(AttitudeGains::param_index)
    };
    let Some(i) = found else {
        c.params_unknown += 1;
        return ParamDecoded::Unknown(UnknownParam {
            param_id: id,
            param_index: index,
        });
    };
    let MavMessage::PARAM_SET(m) = msg else {
        return ParamDecoded::Request(ParamRequest::Read(i));
    };
    let name = ATTITUDE_PARAMS[i].name;
    let refused = |c: &mut Counters, error| {
        c.params_malformed += 1;
        ParamDecoded::Request(ParamRequest::Refused { index: i, error })
    };
    if m.param_type != mav::MavParamType::MAV_PARAM_TYPE_REAL32 {
        return refused(c, GainsError::WrongType { name });
    }
    if !m.param_value.is_finite() {
        return refused(c, GainsError::NotFinite { name });
    }
    ParamDecoded::Request(ParamRequest::Set {
        index: i,
        value: m.param_value as f64,
    })
}

/// `PARAM_VALUE` for a reply: REAL32 (bytewise and C-cast encodings agree for floats),
/// `param_count` = all parameters, `param_index` = its index.
pub fn param_value(r: &ParamReply) -> mav::PARAM_VALUE_DATA {
    mav::PARAM_VALUE_DATA {
        param_value: r.value as f32,
        param_count: ATTITUDE_PARAMS.len() as u16,
        param_index: r.index.min(u16::MAX as usize) as u16,
        param_id: param_id(r.index),
        param_type: mav::MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}

fn param_error_code(e: &GainsError) -> mav::MavParamError {
    use mav::MavParamError as E;
    match e {
        GainsError::WrongType { .. } => E::MAV_PARAM_ERROR_TYPE_MISMATCH,
        GainsError::NoSuchParam(_) => E::MAV_PARAM_ERROR_DOES_NOT_EXIST,
        GainsError::NotFinite { .. }
        | GainsError::OutOfRange { .. }
        | GainsError::Unstable { .. } => E::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
    }
}

/// `PARAM_ERROR` (the protocol's newer error report, sent alongside the `PARAM_VALUE` with the
/// unchanged value) for a refused set, to the requester `to`.
pub fn param_error(r: &ParamReply, to: &MavHeader) -> Option<mav::PARAM_ERROR_DATA> {
    let e = r.error.as_ref()?;
    Some(mav::PARAM_ERROR_DATA {
        param_index: r.index.min(i16::MAX as usize) as i16,
        target_system: to.system_id.min(255) as u8,
        target_component: to.component_id,
        param_id: param_id(r.index),
        error: param_error_code(e),
    })
}

/// `PARAM_ERROR` `DOES_NOT_EXIST` for a request naming no parameter of ours.
pub fn param_error_unknown(u: &UnknownParam, to: &MavHeader) -> mav::PARAM_ERROR_DATA {
    mav::PARAM_ERROR_DATA {
        param_index: u.param_index,
        target_system: to.system_id.min(255) as u8,
        target_component: to.component_id,
        param_id: u.param_id.into(),
        error: mav::MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
    }
}

/// `PARAM_REQUEST_LIST` to the SITL (autopilot side).
pub fn param_request_list() -> mav::PARAM_REQUEST_LIST_DATA {
    mav::PARAM_REQUEST_LIST_DATA {
        target_system: SITL_SYSTEM,
        target_component: SITL_COMPONENT,
    }
}

/// `PARAM_REQUEST_READ` of parameter `index` (by index; the name rides along for logs).
pub fn param_request_read(index: usize) -> mav::PARAM_REQUEST_READ_DATA {
    mav::PARAM_REQUEST_READ_DATA {
        param_index: index.min(i16::MAX as usize) as i16,
        target_system: SITL_SYSTEM,
        target_component: SITL_COMPONENT,
        param_id: param_id(index),
    }
}

/// `PARAM_SET` of parameter `index` to `value` (wire units), REAL32.
pub fn param_set(index: usize, value: f64) -> mav::PARAM_SET_DATA {
    mav::PARAM_SET_DATA {
        param_value: value as f32,
        target_system: SITL_SYSTEM,
        target_component: SITL_COMPONENT,
        param_id: param_id(index),
        param_type: mav::MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}

/// A `PARAM_VALUE` (autopilot side) → `(index, value in wire units)`, keyed by name as the
/// spec says (the index is only a hint). `None`, counted: unknown name, not REAL32, not finite.
pub fn decode_param_value(m: &mav::PARAM_VALUE_DATA, c: &mut Counters) -> Option<(usize, f64)> {
    let i = param_id_str(&m.param_id).and_then(AttitudeGains::param_index);
    match i {
        Some(i)
            if m.param_type == mav::MavParamType::MAV_PARAM_TYPE_REAL32
                && m.param_value.is_finite() =>
        {
            Some((i, m.param_value as f64))
        }
        _ => {
            c.param_values_rejected += 1;
            None
        }
    }
}

/// A `PARAM_ERROR` addressed to the autopilot → the parameter it is about (by name, else by
/// index) and the error.
pub fn decode_param_error(m: &mav::PARAM_ERROR_DATA) -> Option<(usize, mav::MavParamError)> {
    if m.target_component != AUTOPILOT_COMPONENT && m.target_component != 0 {
        return None;
    }
    let by_name = param_id_str(&m.param_id).and_then(AttitudeGains::param_index);
    let by_index = (m.param_index >= 0 && (m.param_index as usize) < ATTITUDE_PARAMS.len())
        .then_some(m.param_index as usize);
    by_name.or(by_index).map(|i| (i, m.error))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn roundtrip(msg: &MavMessage) -> Vec<MavMessage> {
        let mut enc = Encoder::autopilot();
        let bytes = enc.frame(msg);
        let mut c = Counters::default();
        let mut out = Vec::new();
        parse_datagram(&bytes, &mut c, |_, m| out.push(m));
        out
    }

    #[test]
    fn setpoint_round_trip() {
        let t = AttitudeTarget {
            attitude: Some(UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3)),
            body_rates: Some(Vector3::new(0.5, -0.25, 1.0)),
            thrust: NormThrust(0.51),
        };
        let msg = MavMessage::SET_ATTITUDE_TARGET(encode_attitude_target(&t, SimTime(1.23)));
        let out = roundtrip(&msg);
        let MavMessage::SET_ATTITUDE_TARGET(m) = &out[0] else {
            panic!()
        };
        assert_eq!(m.time_boot_ms, 1230);
        let mut c = Counters::default();
        let Setpoint::Target(back) = decode_attitude_target(m, None, &mut c) else {
            panic!()
        };
        assert!(back.attitude.unwrap().angle_to(&t.attitude.unwrap()) < 1e-6);
        assert!((back.body_rates.unwrap() - t.body_rates.unwrap()).norm() < 1e-6);
        assert!((back.thrust.0 - 0.51).abs() < 1e-7);
        assert_eq!(c.repaired() + c.dropped(), 0);
    }

    #[test]
    fn rate_mode_and_empty() {
        let t = AttitudeTarget {
            attitude: None,
            body_rates: Some(Vector3::new(0.0, 0.0, 1.0)),
            thrust: NormThrust(0.4),
        };
        let mut c = Counters::default();
        let Setpoint::Target(b) =
            decode_attitude_target(&encode_attitude_target(&t, SimTime(0.0)), None, &mut c)
        else {
            panic!()
        };
        assert!(b.attitude.is_none());
        assert!((b.body_rates.unwrap() - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-7);
        assert_eq!(
            decode_attitude_target(&empty_attitude_target(SimTime(0.0)), None, &mut c),
            Setpoint::Empty
        );
    }

    #[test]
    fn hostile_setpoints() {
        let base =
            encode_attitude_target(&AttitudeTarget::level(0.0, NormThrust(0.5)), SimTime(0.0));
        let mut c = Counters::default();
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let m = mav::SET_ATTITUDE_TARGET_DATA {
                thrust: bad,
                ..base
            };
            assert_eq!(decode_attitude_target(&m, None, &mut c), Setpoint::Rejected);
        }
        assert_eq!(c.thrust_rejected, 3);
        let m = mav::SET_ATTITUDE_TARGET_DATA {
            thrust: 7.0,
            ..base
        };
        let Setpoint::Target(t) = decode_attitude_target(&m, None, &mut c) else {
            panic!()
        };
        assert_eq!(t.thrust.0, 1.0);
        let m = mav::SET_ATTITUDE_TARGET_DATA {
            thrust: -1.0,
            ..base
        };
        let Setpoint::Target(t) = decode_attitude_target(&m, None, &mut c) else {
            panic!()
        };
        assert_eq!(t.thrust.0, 0.0);
        assert_eq!(c.thrust_clamped, 2);
        let m = mav::SET_ATTITUDE_TARGET_DATA {
            q: [0.0; 4],
            ..base
        };
        assert_eq!(decode_attitude_target(&m, None, &mut c), Setpoint::Rejected);
        let m = mav::SET_ATTITUDE_TARGET_DATA {
            q: [f32::NAN, 0.0, 0.0, 0.0],
            ..base
        };
        assert_eq!(decode_attitude_target(&m, None, &mut c), Setpoint::Rejected);
        assert_eq!(c.quaternion_rejected, 2);
        let m = mav::SET_ATTITUDE_TARGET_DATA {
            q: [0.0, 0.0, 0.0, 3.0],
            ..base
        };
        let Setpoint::Target(t) = decode_attitude_target(&m, None, &mut c) else {
            panic!()
        };
        assert!((t.attitude.unwrap().quaternion().norm() - 1.0).abs() < 1e-12);
        assert_eq!(c.quaternion_normalised, 1);
        let m = mav::SET_ATTITUDE_TARGET_DATA {
            target_system: 7,
            ..base
        };
        assert_eq!(decode_attitude_target(&m, None, &mut c), Setpoint::Rejected);
        assert_eq!(c.not_for_us, 1);
    }

    #[test]
    fn bad_crc_truncated_junk_unknown() {
        let mut enc = Encoder::sitl();
        let good = enc.frame(&MavMessage::HEARTBEAT(heartbeat_vehicle(
            true,
            mav::MavState::MAV_STATE_ACTIVE,
        )));
        let mut c = Counters::default();
        let mut n = 0;
        // junk + good + truncated
        let mut d = vec![1u8, 2, 3];
        d.extend_from_slice(&good);
        d.extend_from_slice(&good[..good.len() - 3]);
        parse_datagram(&d, &mut c, |_, _| n += 1);
        assert_eq!((n, c.truncated, c.junk_bytes >= 3), (1, 1, true));
        // bad crc
        let mut bad = good.clone();
        let last = bad.len() - 1;
        bad[last] ^= 0x55;
        parse_datagram(&bad, &mut c, |_, _| n += 1);
        assert_eq!((n, c.bad_crc), (1, 1));
        // unknown id: a frame for msg id 0xABCDEF with a self-consistent CRC (extra 0)
        let mut u = good.clone();
        u[7] = 0xEF;
        u[8] = 0xCD;
        u[9] = 0xAB;
        let crc_at = u.len() - 2;
        let crc = mavlink::calculate_crc(&u[1..crc_at], 0);
        u[crc_at..].copy_from_slice(&crc.to_le_bytes());
        parse_datagram(&u, &mut c, |_, _| n += 1);
        assert_eq!((n, c.unknown_id), (1, 1));
    }

    #[test]
    fn walk_frames_hands_out_each_frames_bytes_and_accounts_for_every_byte() {
        // A deterministic xorshift: valid v1/v2 frames, random bytes, flipped and cut ones.
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let hb = MavMessage::HEARTBEAT(heartbeat_vehicle(true, mav::MavState::MAV_STATE_ACTIVE));
        let mut enc = Encoder::new(255, 190);
        let v1 = {
            let mut out = Vec::new();
            let h = MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            };
            mavlink::write_versioned_msg(&mut out, MavlinkVersion::V1, h, &hb).unwrap();
            out
        };
        let mut c = Counters::default();
        let mut by_parse = Counters::default();
        let mut framed = 0;
        for _ in 0..20_000 {
            let mut d = Vec::new();
            let mut clean = Vec::new();
            for _ in 0..(next() % 3) {
                let f = if next() % 3 == 0 {
                    v1.clone()
                } else {
                    enc.frame(&hb)
                };
                clean.push(f.clone());
                d.extend(f);
            }
            let untouched = d.clone();
            for _ in 0..(next() % 16) {
                d.push(next() as u8);
            }
            if !d.is_empty() && next() % 2 == 0 {
                let i = (next() as usize) % d.len();
                d[i] ^= 1 << (next() % 8);
            }
            if !d.is_empty() && next() % 4 == 0 {
                d.truncate((next() as usize) % d.len());
            }
            let junk_before = c.junk_bytes;
            let (mut raws, mut msgs) = (Vec::new(), Vec::new());
            walk_frames(&d, &mut c, |raw, h, m| {
                raws.push(raw.to_vec());
                msgs.push((h, m));
            });
            let total: usize = raws.iter().map(Vec::len).sum();
            assert_eq!(total as u64 + c.junk_bytes - junk_before, d.len() as u64);
            for (raw, (_, m)) in raws.iter().zip(&msgs) {
                // Each frame's bytes are that frame alone.
                let mut one = Vec::new();
                parse_datagram(raw, &mut Counters::default(), |_, m| one.push(m));
                assert_eq!(one, vec![m.clone()]);
            }
            if d.starts_with(&untouched) {
                assert_eq!(&raws[..clean.len()], &clean[..]);
            }
            let mut parsed = Vec::new();
            parse_datagram(&d, &mut by_parse, |h, m| parsed.push((h, m)));
            assert_eq!(parsed, msgs);
            framed += msgs.len();
        }
        assert_eq!(c, by_parse);
        assert!(framed > 10_000 && c.bad_crc > 0 && c.truncated > 0 && c.junk_bytes > 0);
    }

    #[test]
    fn state_round_trip() {
        let s = VehicleState {
            time: SimTime(2.5),
            position: Vector3::new(1.0, 2.0, 3.0),
            velocity: Vector3::new(0.1, -0.2, 0.3),
            attitude: UnitQuaternion::from_euler_angles(0.05, -0.1, 2.0),
            body_rates: Vector3::new(0.3, 0.2, -0.1),
            rotor_speeds: [1700.0, 1800.0, 1750.0, 1790.0],
        };
        let q = quantise_state(&s);
        assert!((q.position - s.position).norm() < 1e-6);
        assert!((q.velocity - s.velocity).norm() < 1e-6);
        assert!(q.attitude.angle_to(&s.attitude) < 1e-6);
        assert!((q.body_rates - s.body_rates).norm() < 1e-6);
        assert_eq!(q.rotor_speeds, s.rotor_speeds);
        assert_eq!(q.time, s.time);
    }

    fn set_msg(id: [u8; 16], v: f32, ty: mav::MavParamType) -> MavMessage {
        MavMessage::PARAM_SET(mav::PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type: ty,
        })
    }

    fn id16(s: &str) -> [u8; 16] {
        let mut b = [0u8; 16];
        b[..s.len()].copy_from_slice(s.as_bytes());
        b
    }

    #[test]
    fn param_requests_decode_and_hostile_ones_are_refused_or_counted() {
        use mav::MavParamType as T;
        let mut c = Counters::default();
        let i = AttitudeGains::param_index("MC_PITCHRATE_MAX").unwrap();
        // A 16-character name has no NUL: still found.
        let m = set_msg(id16("MC_PITCHRATE_MAX"), 360.0, T::MAV_PARAM_TYPE_REAL32);
        assert_eq!(
            decode_param_request(&m, &mut c),
            ParamDecoded::Request(ParamRequest::Set {
                index: i,
                value: 360.0
            })
        );
        // Bytes after the NUL are ignored.
        let mut b = id16("MC_ROLL_P");
        b[12] = 0xFF;
        let m = set_msg(b, 7.0, T::MAV_PARAM_TYPE_REAL32);
        assert!(matches!(
            decode_param_request(&m, &mut c),
            ParamDecoded::Request(ParamRequest::Set { value: 7.0, .. })
        ));
        // Garbage: 16 bytes of junk, invalid UTF-8, a prefix, wrong case.
        for bad in [[0xAB; 16], id16("MC_ROLL"), id16("mc_roll_p"), [b'M'; 16]] {
            let m = set_msg(bad, 1.0, T::MAV_PARAM_TYPE_REAL32);
            assert!(matches!(
                decode_param_request(&m, &mut c),
                ParamDecoded::Unknown(_)
            ));
        }
        assert_eq!(c.params_unknown, 4);
        // NaN, infinity, wrong type: refused with a reason (answered with the old value).
        for (v, ty) in [
            (f32::NAN, T::MAV_PARAM_TYPE_REAL32),
            (f32::NEG_INFINITY, T::MAV_PARAM_TYPE_REAL32),
            (7.0, T::MAV_PARAM_TYPE_INT32),
            (7.0, T::MAV_PARAM_TYPE_REAL64),
        ] {
            let m = set_msg(id16("MC_ROLL_P"), v, ty);
            assert!(matches!(
                decode_param_request(&m, &mut c),
                ParamDecoded::Request(ParamRequest::Refused { .. })
            ));
        }
        assert_eq!(c.params_malformed, 4);
        // Reads: by index (the id ignored), by name with -1, out of range.
        let read = |index: i16, id: [u8; 16]| {
            MavMessage::PARAM_REQUEST_READ(mav::PARAM_REQUEST_READ_DATA {
                param_index: index,
                target_system: 1,
                target_component: 0,
                param_id: id.into(),
            })
        };
        assert_eq!(
            decode_param_request(&read(3, [0xFF; 16]), &mut c),
            ParamDecoded::Request(ParamRequest::Read(3))
        );
        assert_eq!(
            decode_param_request(&read(-1, id16("MC_YAW_P")), &mut c),
            ParamDecoded::Request(ParamRequest::Read(11))
        );
        assert!(matches!(
            decode_param_request(&read(12, id16("MC_YAW_P")), &mut c),
            ParamDecoded::Unknown(_)
        ));
        assert!(matches!(
            decode_param_request(&read(i16::MIN, [0; 16]), &mut c),
            ParamDecoded::Unknown(_)
        ));
        // Someone else's parameters.
        let m = MavMessage::PARAM_REQUEST_LIST(mav::PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 190,
        });
        assert_eq!(decode_param_request(&m, &mut c), ParamDecoded::None);
        assert_eq!(c.not_for_us, 1);
    }

    #[test]
    fn param_value_round_trip_through_frames() {
        let r = ParamReply {
            index: 5,
            value: 12f64.to_degrees(),
            error: None,
        };
        let out = roundtrip(&MavMessage::PARAM_VALUE(param_value(&r)));
        let MavMessage::PARAM_VALUE(v) = &out[0] else {
            panic!()
        };
        assert_eq!((v.param_count, v.param_index), (12, 5));
        assert_eq!(param_id_str(&v.param_id), Some("MC_ROLLRATE_MAX"));
        let mut c = Counters::default();
        let (i, x) = decode_param_value(v, &mut c).unwrap();
        assert_eq!(i, 5);
        assert!((x - 687.5494).abs() < 1e-3);
        let bad = mav::PARAM_VALUE_DATA {
            param_value: f32::NAN,
            ..*v
        };
        assert_eq!(decode_param_value(&bad, &mut c), None);
        assert_eq!(c.param_values_rejected, 1);
        let refused = ParamReply {
            error: Some(GainsError::WrongType {
                name: "MC_ROLLRATE_MAX",
            }),
            ..r
        };
        let to = MavHeader {
            system_id: 1,
            component_id: AUTOPILOT_COMPONENT,
            sequence: 0,
        };
        let e = param_error(&refused, &to).unwrap();
        assert_eq!(
            decode_param_error(&e),
            Some((5, mav::MavParamError::MAV_PARAM_ERROR_TYPE_MISMATCH))
        );
        assert!(param_error(&r, &to).is_none());
    }
}
