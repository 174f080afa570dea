//! Telemetry streams: which message goes out how often, and how each is built from a
//! [`Snapshot`].
//!
//! Why it exists: a GCS sees the vehicle through periodic messages at sensible default rates
//! and changes them with `MAV_CMD_SET_MESSAGE_INTERVAL` (param1 message id, param2 interval in
//! µs: −1 off, 0 default) and reads them with `MAV_CMD_GET_MESSAGE_INTERVAL` (answered by
//! MESSAGE_INTERVAL). `MAV_CMD_REQUEST_MESSAGE` asks for one message now (AUTOPILOT_VERSION,
//! HOME_POSITION, GPS_GLOBAL_ORIGIN, or any streamed one). [`Streams`] is the schedule, a pure
//! state machine fed the wall time; [`build`] translates the snapshot into wire messages (frames
//! through `qp_wire::frames`, the only place frames convert).

use crate::commander::{FlightMode, LandedState, Snapshot};
use crate::geo;
use mavlink::dialects::common as mav;
use qp_wire::codec::{self as wire, MavMessage};
use qp_wire::frames::{enu_flu_to_ned_frd, enu_to_ned, flu_to_frd, yaw_enu_to_ned};
use std::time::{Duration, Instant};

pub const ID_HEARTBEAT: u32 = 0;
pub const ID_SYS_STATUS: u32 = 1;
pub const ID_ATTITUDE: u32 = 30;
pub const ID_ATTITUDE_QUATERNION: u32 = 31;
pub const ID_LOCAL_POSITION_NED: u32 = 32;
pub const ID_GLOBAL_POSITION_INT: u32 = 33;
pub const ID_MISSION_CURRENT: u32 = 42;
pub const ID_GPS_GLOBAL_ORIGIN: u32 = 49;
pub const ID_POSITION_TARGET_LOCAL_NED: u32 = 85;
pub const ID_BATTERY_STATUS: u32 = 147;
pub const ID_AUTOPILOT_VERSION: u32 = 148;
pub const ID_HOME_POSITION: u32 = 242;
pub const ID_EXTENDED_SYS_STATE: u32 = 245;

/// Default rates, Hz (PX4's "normal" UDP profile, scaled to a lab vehicle).
pub const DEFAULT_RATES: &[(u32, f64)] = &[
    (ID_HEARTBEAT, 1.0),
    (ID_SYS_STATUS, 1.0),
    (ID_ATTITUDE, 20.0),
    (ID_ATTITUDE_QUATERNION, 10.0),
    (ID_LOCAL_POSITION_NED, 10.0),
    (ID_GLOBAL_POSITION_INT, 10.0),
    (ID_MISSION_CURRENT, 1.0),
    (ID_POSITION_TARGET_LOCAL_NED, 10.0),
    (ID_BATTERY_STATUS, 0.5),
    (ID_HOME_POSITION, 0.5),
    (ID_EXTENDED_SYS_STATE, 1.0),
];

/// Messages that [`build`] can make (streamed or on request), in id order.
pub const BUILDABLE: &[u32] = &[
    ID_HEARTBEAT,
    ID_SYS_STATUS,
    super::connect::ID_SYSTEM_TIME,
    ID_ATTITUDE,
    ID_ATTITUDE_QUATERNION,
    ID_LOCAL_POSITION_NED,
    ID_GLOBAL_POSITION_INT,
    ID_MISSION_CURRENT,
    ID_GPS_GLOBAL_ORIGIN,
    ID_POSITION_TARGET_LOCAL_NED,
    ID_BATTERY_STATUS,
    ID_AUTOPILOT_VERSION,
    ID_HOME_POSITION,
    ID_EXTENDED_SYS_STATE,
    super::connect::ID_CURRENT_MODE,
];

#[derive(Debug, Clone)]
struct Entry {
    id: u32,
    default: Option<Duration>,
    interval: Option<Duration>,
    next: Instant,
}

/// The stream schedule.
#[derive(Debug, Clone)]
pub struct Streams {
    entries: Vec<Entry>,
}

/// Why SET_MESSAGE_INTERVAL was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntervalError {
    /// We cannot make that message (MAV_RESULT_UNSUPPORTED).
    Unknown,
    /// Interval not finite / negative other than −1 (MAV_RESULT_DENIED).
    Invalid,
}

fn period(hz: f64) -> Duration {
    Duration::from_secs_f64(1.0 / hz)
}

impl Streams {
    pub fn new(now: Instant) -> Self {
        let entries = BUILDABLE
            .iter()
            .map(|&id| {
                let default = DEFAULT_RATES
                    .iter()
                    .find(|(i, _)| *i == id)
                    .map(|(_, hz)| period(*hz));
                Entry {
                    id,
                    default,
                    interval: default,
                    next: now,
                }
            })
            .collect();
        Streams { entries }
    }

    /// SET_MESSAGE_INTERVAL: `interval_us` −1 disables, 0 restores the default, > 0 sets.
    pub fn set_interval(
        &mut self,
        id: u32,
        interval_us: f32,
        now: Instant,
    ) -> Result<(), IntervalError> {
        let e = self
            .entries
            .iter_mut()
            .find(|e| e.id == id)
            .ok_or(IntervalError::Unknown)?;
        if !interval_us.is_finite() {
            return Err(IntervalError::Invalid);
        }
        e.interval = if interval_us == -1.0 {
            None
        } else if interval_us == 0.0 {
            e.default
        } else if interval_us > 0.0 {
            // At most 1 kHz.
            Some(Duration::from_micros((interval_us as u64).max(1000)))
        } else {
            return Err(IntervalError::Invalid);
        };
        e.next = now;
        Ok(())
    }

    /// The interval as MESSAGE_INTERVAL reports it: µs, −1 off, 0 unknown message.
    pub fn interval_us(&self, id: u32) -> i32 {
        match self.entries.iter().find(|e| e.id == id) {
            None => 0,
            Some(Entry { interval: None, .. }) => -1,
            Some(Entry {
                interval: Some(d), ..
            }) => d.as_micros().min(i32::MAX as u128) as i32,
        }
    }

    /// Messages due now, in id order; their next time is scheduled.
    pub fn due(&mut self, now: Instant) -> Vec<u32> {
        let mut out = Vec::new();
        for e in &mut self.entries {
            if let Some(p) = e.interval {
                if now >= e.next {
                    out.push(e.id);
                    e.next += p;
                    if e.next < now {
                        e.next = now + p; // never try to catch up a backlog
                    }
                }
            }
        }
        out
    }
}

/// What [`build`] needs besides the snapshot.
#[derive(Debug, Clone, Copy)]
pub struct Context {
    /// Wall time since boot (time_boot_ms).
    pub uptime: Duration,
    /// Receive drop rate for SYS_STATUS, 0..10000.
    pub drop_rate_comm: u16,
    pub errors_comm: u16,
}

/// AUTOPILOT_VERSION capabilities (MAV_PROTOCOL_CAPABILITY).
pub fn capabilities() -> mav::MavProtocolCapability {
    use mav::MavProtocolCapability as C;
    C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | C::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        // Geofences over the mission protocol (QGC uploads its fence only to vehicles with it).
        | C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        // Rally points are stored, served, and RTL returns to the nearest of them and home.
        | C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
        | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | C::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
}

fn ms(d: Duration) -> u32 {
    d.as_millis().min(u32::MAX as u128) as u32
}

/// Build message `id` from the snapshot; `None` if it cannot be made now (no state yet).
pub fn build(id: u32, s: &Snapshot, ctx: &Context) -> Option<MavMessage> {
    let time_boot_ms = ms(ctx.uptime);
    let state = s.state;
    Some(match id {
        ID_HEARTBEAT => MavMessage::HEARTBEAT(super::heartbeat::heartbeat(s)),
        ID_SYS_STATUS => MavMessage::SYS_STATUS(sys_status(s, ctx)),
        ID_ATTITUDE => {
            let st = state?;
            let q = enu_flu_to_ned_frd(&st.attitude);
            let (roll, pitch, yaw) = q.0.euler_angles();
            let w = flu_to_frd(&st.body_rates).0;
            MavMessage::ATTITUDE(mav::ATTITUDE_DATA {
                time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: w.x as f32,
                pitchspeed: w.y as f32,
                yawspeed: w.z as f32,
            })
        }
        ID_ATTITUDE_QUATERNION => {
            let mut m = wire::attitude_quaternion(&state?);
            m.time_boot_ms = time_boot_ms;
            MavMessage::ATTITUDE_QUATERNION(m)
        }
        ID_LOCAL_POSITION_NED => {
            let mut m = wire::local_position_ned(&state?);
            m.time_boot_ms = time_boot_ms;
            MavMessage::LOCAL_POSITION_NED(m)
        }
        ID_GLOBAL_POSITION_INT => {
            let st = state?;
            let global = geo::enu_to_global(&s.origin, &st.position);
            let v = enu_to_ned(&st.velocity).0;
            let q = enu_flu_to_ned_frd(&st.attitude);
            let yaw = q.0.euler_angles().2.to_degrees().rem_euclid(360.0);
            let cms = |x: f64| (x * 100.0).round().clamp(-32768.0, 32767.0) as i16;
            MavMessage::GLOBAL_POSITION_INT(mav::GLOBAL_POSITION_INT_DATA {
                time_boot_ms,
                lat: geo::to_e7(global.lat),
                lon: geo::to_e7(global.lon),
                alt: (global.alt * 1000.0).round() as i32,
                relative_alt: ((st.position.z - s.home.z) * 1000.0).round() as i32,
                vx: cms(v.x),
                vy: cms(v.y),
                vz: cms(v.z),
                hdg: ((yaw * 100.0).round() as u16).min(35999),
            })
        }
        ID_MISSION_CURRENT => MavMessage::MISSION_CURRENT(mission_current(s)),
        ID_GPS_GLOBAL_ORIGIN => MavMessage::GPS_GLOBAL_ORIGIN(mav::GPS_GLOBAL_ORIGIN_DATA {
            latitude: geo::to_e7(s.origin.lat),
            longitude: geo::to_e7(geo::wrap_lon(s.origin.lon)),
            altitude: (s.origin.alt * 1000.0).round() as i32,
            time_usec: ctx.uptime.as_micros() as u64,
        }),
        ID_POSITION_TARGET_LOCAL_NED => {
            let r = s.reference?;
            let p = enu_to_ned(&r.pos).0;
            let v = enu_to_ned(&r.vel).0;
            let a = enu_to_ned(&r.acc).0;
            MavMessage::POSITION_TARGET_LOCAL_NED(mav::POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
                afx: a.x as f32,
                afy: a.y as f32,
                afz: a.z as f32,
                yaw: yaw_enu_to_ned(r.yaw) as f32,
                yaw_rate: -r.yaw_rate as f32,
                type_mask: mav::PositionTargetTypemask::empty(),
                coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
            })
        }
        ID_BATTERY_STATUS => {
            let (v, r) = battery(s);
            MavMessage::BATTERY_STATUS(wire::battery_status(v, r))
        }
        ID_AUTOPILOT_VERSION => MavMessage::AUTOPILOT_VERSION(autopilot_version()),
        ID_HOME_POSITION => MavMessage::HOME_POSITION(home_position(s, ctx)),
        ID_EXTENDED_SYS_STATE => {
            use mav::MavLandedState as L;
            MavMessage::EXTENDED_SYS_STATE(mav::EXTENDED_SYS_STATE_DATA {
                vtol_state: mav::MavVtolState::MAV_VTOL_STATE_MC,
                landed_state: match s.landed {
                    LandedState::OnGround => L::MAV_LANDED_STATE_ON_GROUND,
                    LandedState::TakingOff => L::MAV_LANDED_STATE_TAKEOFF,
                    LandedState::InAir => L::MAV_LANDED_STATE_IN_AIR,
                    LandedState::Landing => L::MAV_LANDED_STATE_LANDING,
                },
            })
        }
        // The connect sequence's (see `connect`).
        super::connect::ID_SYSTEM_TIME => MavMessage::SYSTEM_TIME(super::connect::system_time(
            super::link::unix_us(),
            ctx.uptime,
        )),
        super::connect::ID_CURRENT_MODE => {
            MavMessage::CURRENT_MODE(super::connect::current_mode(s.mode))
        }
        _ => return None,
    })
}

/// Pack voltage (V) and remaining charge (0..1) as the vehicle reports them; a fresh pack until
/// it has reported.
fn battery(s: &Snapshot) -> (f64, f64) {
    s.battery
        .map(|b| (b.voltage, b.remaining))
        .unwrap_or((4.2, 1.0))
}

fn sys_status(s: &Snapshot, ctx: &Context) -> mav::SYS_STATUS_DATA {
    use mav::MavSysStatusSensor as S;
    let present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | S::MAV_SYS_STATUS_SENSOR_BATTERY
        // Motion capture mapped through the mission's origin is this vehicle's global position
        // and heading source; GCSs know those as GPS and magnetometer (MAVSDK's
        // is_global_position_ok needs the GPS bit present and healthy, telemetry_impl.cpp).
        | S::MAV_SYS_STATUS_SENSOR_GPS
        | S::MAV_SYS_STATUS_SENSOR_3D_MAG
        | S::MAV_SYS_STATUS_PREARM_CHECK;
    let (fence_present, fence_healthy) = geofence_bits(&s.fence, s.state.map(|v| v.position));
    let mut health = present;
    let present = present | fence_present;
    health |= fence_healthy;
    if !s.prearm_ok {
        health &= !S::MAV_SYS_STATUS_PREARM_CHECK;
    }
    if !s.link_alive {
        health &= !(S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL);
    }
    mav::SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: present,
        onboard_control_sensors_health: health,
        load: 0,
        voltage_battery: (battery(s).0 * 1000.0).round().clamp(0.0, 65534.0) as u16,
        current_battery: -1,
        battery_remaining: (battery(s).1 * 100.0).round().clamp(0.0, 100.0) as i8,
        drop_rate_comm: ctx.drop_rate_comm,
        errors_comm: ctx.errors_comm,
        errors_count1: 0,
        errors_count2: 0,
        errors_count3: 0,
        errors_count4: 0,
        onboard_control_sensors_present_extended: mav::MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: mav::MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: mav::MavSysStatusSensorExtended::empty(),
    }
}

/// SYS_STATUS's geofence bits (present = enabled, healthy) as ArduPilot sets them
/// (`GCS_Common.cpp`): present and enabled while a fence is loaded (quadpilot always enforces
/// it), healthy unless the vehicle, where it believes it is, stands where the fence forbids.
/// The health bit is set with no fence too: MAVProxy's fence module starts healthy and says
/// "fence breach" when a SYS_STATUS lacks the bit, present or not.
fn geofence_bits(
    fence: &crate::fence::Fence,
    position: Option<nalgebra::Vector3<f64>>,
) -> (mav::MavSysStatusSensor, mav::MavSysStatusSensor) {
    use mav::MavSysStatusSensor as S;
    let present = if fence.is_empty() {
        S::empty()
    } else {
        S::MAV_SYS_STATUS_GEOFENCE
    };
    let breached = position.is_some_and(|p| !fence.allows([p.x, p.y]));
    let healthy = if breached {
        S::empty()
    } else {
        S::MAV_SYS_STATUS_GEOFENCE
    };
    (present, healthy)
}

/// MISSION_CURRENT with the mission state.
pub fn mission_current(s: &Snapshot) -> mav::MISSION_CURRENT_DATA {
    use mav::MissionState as M;
    let mission_state = if s.mission_total == 0 {
        M::MISSION_STATE_NO_MISSION
    } else if s.mission_finished {
        M::MISSION_STATE_COMPLETE
    } else if s.mission_active {
        M::MISSION_STATE_ACTIVE
    } else if s.mode == FlightMode::Mission || s.mission_current > 0 {
        M::MISSION_STATE_PAUSED
    } else {
        M::MISSION_STATE_NOT_STARTED
    };
    mav::MISSION_CURRENT_DATA {
        seq: s.mission_current,
        total: s.mission_total,
        mission_state,
        mission_mode: u8::from(s.mode == FlightMode::Mission),
        mission_id: 0,
        fence_id: 0,
        rally_points_id: 0,
    }
}

pub fn autopilot_version() -> mav::AUTOPILOT_VERSION_DATA {
    let (maj, min, patch) = (
        env!("CARGO_PKG_VERSION_MAJOR").parse::<u32>().unwrap_or(0),
        env!("CARGO_PKG_VERSION_MINOR").parse::<u32>().unwrap_or(0),
        env!("CARGO_PKG_VERSION_PATCH").parse::<u32>().unwrap_or(0),
    );
    mav::AUTOPILOT_VERSION_DATA {
        capabilities: capabilities(),
        uid: 0x5150_0001,
        // PX4 packing: major << 24 | minor << 16 | patch << 8 | type (255 = release).
        flight_sw_version: (maj << 24) | (min << 16) | (patch << 8) | 255,
        middleware_sw_version: 0,
        os_sw_version: 0,
        board_version: 0,
        vendor_id: 0,
        product_id: 0,
        flight_custom_version: [0; 8],
        middleware_custom_version: [0; 8],
        os_custom_version: [0; 8],
        uid2: [0; 18],
    }
}

pub fn home_position(s: &Snapshot, ctx: &Context) -> mav::HOME_POSITION_DATA {
    let global = geo::enu_to_global(&s.origin, &s.home);
    let p = enu_to_ned(&s.home).0;
    mav::HOME_POSITION_DATA {
        latitude: geo::to_e7(global.lat),
        longitude: geo::to_e7(global.lon),
        altitude: (global.alt * 1000.0).round() as i32,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        q: [1.0, 0.0, 0.0, 0.0],
        approach_x: f32::NAN,
        approach_y: f32::NAN,
        approach_z: f32::NAN,
        time_usec: ctx.uptime.as_micros() as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_rates_and_interval_changes() {
        let t0 = Instant::now();
        let mut s = Streams::new(t0);
        let first = s.due(t0);
        assert!(first.contains(&ID_HEARTBEAT) && first.contains(&ID_ATTITUDE));
        assert!(!first.contains(&ID_AUTOPILOT_VERSION));
        // One second later: HEARTBEAT once, ATTITUDE about 20 times.
        let mut hb = 0;
        let mut att = 0;
        for i in 1..=100 {
            let now = t0 + Duration::from_millis(10 * i);
            for id in s.due(now) {
                hb += usize::from(id == ID_HEARTBEAT);
                att += usize::from(id == ID_ATTITUDE);
            }
        }
        assert_eq!(hb, 1);
        assert!((19..=21).contains(&att), "{att}");
        assert_eq!(s.interval_us(ID_ATTITUDE), 50_000);
        s.set_interval(ID_ATTITUDE, 200_000.0, t0).unwrap();
        assert_eq!(s.interval_us(ID_ATTITUDE), 200_000);
        s.set_interval(ID_ATTITUDE, -1.0, t0).unwrap();
        assert_eq!(s.interval_us(ID_ATTITUDE), -1);
        s.set_interval(ID_ATTITUDE, 0.0, t0).unwrap();
        assert_eq!(s.interval_us(ID_ATTITUDE), 50_000);
        assert_eq!(s.set_interval(9999, 0.0, t0), Err(IntervalError::Unknown));
        assert_eq!(
            s.set_interval(ID_ATTITUDE, -5.0, t0),
            Err(IntervalError::Invalid)
        );
        // AUTOPILOT_VERSION can be streamed on request too.
        s.set_interval(ID_AUTOPILOT_VERSION, 1e6, t0).unwrap();
        assert!(s
            .due(t0 + Duration::from_secs(5))
            .contains(&ID_AUTOPILOT_VERSION));
    }

    #[test]
    fn geofence_bits_are_present_with_a_fence_and_unhealthy_only_on_a_breach() {
        use crate::fence::{Fence, Shape, Zone, ZoneKind};
        use mav::MavSysStatusSensor as S;
        use nalgebra::Vector3;
        let none = Fence::default();
        let at = Some(Vector3::new(1.0, 1.0, 1.0));
        assert_eq!(
            geofence_bits(&none, at),
            (S::empty(), S::MAV_SYS_STATUS_GEOFENCE)
        );
        let zone = Zone::new(
            ZoneKind::Exclusion,
            Shape::Circle {
                center: [5.0, 5.0],
                radius: 1.0,
            },
        )
        .unwrap();
        let fence = Fence { zones: vec![zone] };
        let g = S::MAV_SYS_STATUS_GEOFENCE;
        assert_eq!(geofence_bits(&fence, at), (g, g));
        assert_eq!(geofence_bits(&fence, None), (g, g));
        let inside = Some(Vector3::new(5.2, 4.9, 1.0));
        assert_eq!(geofence_bits(&fence, inside), (g, S::empty()));
    }

    #[test]
    fn capabilities_have_the_bits_gcss_look_for() {
        use mav::MavProtocolCapability as C;
        let c = capabilities();
        for bit in [
            C::MAV_PROTOCOL_CAPABILITY_MISSION_INT,
            C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
            C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
            C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
            C::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
            C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
            C::MAV_PROTOCOL_CAPABILITY_MAVLINK2,
            C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
        ] {
            assert!(c.contains(bit), "{bit:?}");
        }
    }
}
