use super::*;
use crate::framing::{parse_datagram, Encoder};
use crate::gains::{AttitudeGains, GainsError, ParamReply, ParamRequest};
use crate::state::{AttitudeTarget, VehicleState};
use crate::units::{NormThrust, SimTime};
use mavlink::dialects::common as mav;
use mavlink::MavHeader;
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
    let base = encode_attitude_target(&AttitudeTarget::level(0.0, NormThrust(0.5)), SimTime(0.0));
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

#[test]
fn range_readings_cross_the_wire_as_distance_sensor_and_garbage_is_refused() {
    use crate::state::RangeReading;
    use nalgebra::UnitQuaternion;
    let r = RangeReading {
        time: SimTime(12.34),
        id: 17,
        direction: UnitQuaternion::from_euler_angles(0.0, -0.3, 2.0),
        distance: Some(3.216),
        min_range: 0.05,
        max_range: 5.0,
    };
    let m = distance_sensor(&r);
    assert_eq!(
        m.orientation,
        mav::MavSensorOrientation::MAV_SENSOR_ROTATION_CUSTOM
    );
    assert_eq!(
        (m.current_distance, m.max_distance, m.time_boot_ms),
        (322, 500, 12340)
    );
    // The ray's direction on the wire is in FRD: y and z flip.
    let d_flu = r.body_direction();
    let q = crate::frames::ned_quat_from_wire(m.quaternion).unwrap().0;
    let d_frd = q * nalgebra::Vector3::x();
    assert!((d_frd - nalgebra::Vector3::new(d_flu.x, -d_flu.y, -d_flu.z)).norm() < 1e-6);
    let mut c = Counters::default();
    let back = range_from_wire(&m, &mut c).unwrap();
    assert!((back.body_direction() - d_flu).norm() < 1e-6);
    assert_eq!(back.distance, Some(3.22));
    assert_eq!(
        (back.id, back.time, back.min_range, back.max_range),
        (17, SimTime(12.34), 0.05, 5.0)
    );
    // No return: above max on the wire, None back.
    let none = RangeReading {
        distance: None,
        ..r
    };
    let m2 = distance_sensor(&none);
    assert_eq!(m2.current_distance, 501);
    assert_eq!(range_from_wire(&m2, &mut c).unwrap().distance, None);
    assert_eq!(c.ranges, 2);
    // Hostile: NaN or zero quaternion, a fixed orientation, max 0, min ≥ max, below min.
    let mut bad = Vec::new();
    let mut x = m.clone();
    x.quaternion = [f32::NAN, 0.0, 0.0, 0.0];
    bad.push(x);
    let mut x = m.clone();
    x.quaternion = [0.0; 4];
    bad.push(x);
    let mut x = m.clone();
    x.orientation = mav::MavSensorOrientation::MAV_SENSOR_ROTATION_NONE;
    bad.push(x);
    let mut x = m.clone();
    x.max_distance = 0;
    bad.push(x);
    let mut x = m.clone();
    x.min_distance = 600;
    bad.push(x);
    let mut x = m.clone();
    x.current_distance = 2;
    bad.push(x);
    for b in &bad {
        assert!(range_from_wire(b, &mut c).is_none(), "{b:?}");
    }
    assert_eq!(c.ranges_rejected, bad.len() as u64);
}
