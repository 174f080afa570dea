//! The way up, SITL → autopilot: the state stream of each tick, status, heartbeats, STATUSTEXT,
//! and their decoding on the autopilot side.

use super::{f32s, Counters};
use crate::frames::{
    body_rotation_flu_frd, enu_flu_to_ned_frd, enu_to_ned, flu_to_frd, frd_to_flu,
    ned_frd_to_enu_flu, ned_quat_from_wire, ned_quat_to_wire, ned_to_enu, Frd, Ned, NedQuat,
};
use crate::state::{ImuReading, RangeReading, VehicleState};
use crate::units::SimTime;
use mavlink::dialects::common as mav;
use nalgebra::Vector3;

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

/// The autopilot's reading of a `HIGHRES_IMU` (FRD in, FLU out). `None` (and counted as a
/// rejected state) if the accelerometer or gyro fields are not all updated and finite.
pub fn imu_from_wire(m: &mav::HIGHRES_IMU_DATA, counters: &mut Counters) -> Option<ImuReading> {
    use mav::HighresImuUpdatedFlags as F;
    let needed = F::HIGHRES_IMU_UPDATED_XACC
        | F::HIGHRES_IMU_UPDATED_YACC
        | F::HIGHRES_IMU_UPDATED_ZACC
        | F::HIGHRES_IMU_UPDATED_XGYRO
        | F::HIGHRES_IMU_UPDATED_YGYRO
        | F::HIGHRES_IMU_UPDATED_ZGYRO;
    let v = |a: f32, b: f32, c: f32| Vector3::new(a as f64, b as f64, c as f64);
    let acc = v(m.xacc, m.yacc, m.zacc);
    let gyro = v(m.xgyro, m.ygyro, m.zgyro);
    if !m.fields_updated.contains(needed) || !acc.iter().chain(gyro.iter()).all(|x| x.is_finite()) {
        counters.state_rejected += 1;
        return None;
    }
    Some(ImuReading {
        time: SimTime(m.time_usec as f64 / 1e6),
        accel_body: frd_to_flu(&Frd(acc)),
        gyro_body: frd_to_flu(&Frd(gyro)),
    })
}

/// The f32 wire image of an IMU reading (what the autopilot decodes from [`highres_imu`]).
pub fn quantise_imu(r: &ImuReading) -> ImuReading {
    let m = highres_imu(r.time, &r.accel_body, &r.gyro_body);
    let mut out = imu_from_wire(&m, &mut Counters::default()).unwrap_or(*r);
    out.time = r.time;
    out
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

/// Beam width of one range ray, rad (both axes; a ToF zone of a few degrees).
pub const RANGE_BEAM_RAD: f32 = 0.035;

/// One range ray as `DISTANCE_SENSOR`: its direction as a body-frame (FRD) quaternion with
/// `MAV_SENSOR_ROTATION_CUSTOM`, distances in centimetres, "no return" as `max_distance + 1`
/// (the convention of MAVLink's obstacle messages).
pub fn distance_sensor(r: &RangeReading) -> mav::DISTANCE_SENSOR_DATA {
    let cm = |m: f64| (m * 100.0).round().clamp(0.0, u16::MAX as f64 - 1.0) as u16;
    let max = cm(r.max_range);
    let q = body_rotation_flu_frd(&r.direction);
    mav::DISTANCE_SENSOR_DATA {
        time_boot_ms: (r.time.micros() / 1000) as u32,
        min_distance: cm(r.min_range),
        max_distance: max,
        current_distance: r.distance.map_or(max.saturating_add(1), cm),
        mavtype: mav::MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
        id: r.id,
        orientation: mav::MavSensorOrientation::MAV_SENSOR_ROTATION_CUSTOM,
        covariance: u8::MAX,
        horizontal_fov: RANGE_BEAM_RAD,
        vertical_fov: RANGE_BEAM_RAD,
        quaternion: ned_quat_to_wire(&NedQuat(q)),
        signal_quality: if r.distance.is_some() { 100 } else { 0 },
    }
}

/// A `DISTANCE_SENSOR` back into a reading (autopilot side). `None` (and counted) for what
/// cannot be a measurement: an orientation other than custom or an unusable quaternion,
/// `max_distance` 0 or not above `min_distance`, a distance below the minimum. A distance above
/// the maximum is a ray with no return.
pub fn range_from_wire(
    m: &mav::DISTANCE_SENSOR_DATA,
    counters: &mut Counters,
) -> Option<RangeReading> {
    let q = (m.orientation == mav::MavSensorOrientation::MAV_SENSOR_ROTATION_CUSTOM)
        .then(|| ned_quat_from_wire(m.quaternion))
        .flatten();
    let valid = m.max_distance > 0 && m.min_distance < m.max_distance;
    let (Some(q), true, false) = (q, valid, m.current_distance < m.min_distance) else {
        counters.ranges_rejected += 1;
        return None;
    };
    counters.ranges += 1;
    let m_of = |cm: u16| cm as f64 / 100.0;
    Some(RangeReading {
        time: time_from_millis(m.time_boot_ms),
        id: m.id,
        direction: body_rotation_flu_frd(&q.0),
        distance: (m.current_distance <= m.max_distance).then(|| m_of(m.current_distance)),
        min_range: m_of(m.min_distance),
        max_range: m_of(m.max_distance),
    })
}

/// The wire image of a reading (what the autopilot decodes from [`distance_sensor`]); the
/// reading itself if the wire could not carry it.
pub fn quantise_range(r: &RangeReading) -> RangeReading {
    range_from_wire(&distance_sensor(r), &mut Counters::default()).unwrap_or(*r)
}

/// `time_boot_ms` → simulated time, exactly as the harness stamps its ticks.
pub fn time_from_millis(ms: u32) -> SimTime {
    SimTime(ms as f64 / 1e3)
}

/// The f32 wire image of a state (see [`super::quantise_target`]).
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
