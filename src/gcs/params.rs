//! The parameter microservice (mavlink.io parameter protocol) over the commander's [`Tuning`].
//!
//! Why it exists: a GCS tunes gains, limits, planner settings and failsafe timeouts by name.
//! This module is the table that maps names, types and ranges onto [`Tuning`] fields and the
//! translation of PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET into PARAM_VALUEs; it
//! decides nothing: a set becomes a new [`Tuning`] that the commander accepts (live effect) or
//! refuses. Per the protocol, PARAM_VALUE is broadcast after every PARAM_SET — the new value on
//! success, the unchanged old value on failure.
//!
//! The `MC_*` attitude gains live on the vehicle (its onboard attitude loop): a set here
//! becomes a [`Tuning`] whose `attitude` the commander sends over the vehicle link's parameter
//! service, after checking the loop stays stable with the same rule the vehicle applies.
//!
//! Encoding is PX4's bytewise one (AUTOPILOT_VERSION says MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_
//! BYTEWISE): a REAL32 travels as itself, an INT32's four bytes are copied into the float field.

use crate::commander::Tuning;
use crate::control::ControllerKind;
use mavlink::dialects::common as mav;
use mavlink::types::CharArray;
use qp_wire::codec::MavMessage;
use qp_wire::gains::ATTITUDE_PARAMS;

/// The wire type of a parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Real32,
    Int32,
}

/// One parameter: name (≤ 16 chars), type, range, and where it lives in [`Tuning`].
pub struct ParamDef {
    pub name: &'static str,
    pub kind: Kind,
    pub min: f64,
    pub max: f64,
    pub get: fn(&Tuning) -> f64,
    pub set: fn(&mut Tuning, f64),
}

macro_rules! p {
    ($name:literal, $kind:ident, $min:expr, $max:expr, |$t:ident| $field:expr) => {
        ParamDef {
            name: $name,
            kind: Kind::$kind,
            min: $min,
            max: $max,
            get: |$t: &Tuning| $field as f64,
            set: |$t: &mut Tuning, v: f64| $field = v as _,
        }
    };
}

/// One onboard attitude gain (`qp_wire::gains::ATTITUDE_PARAMS[$i]`, PX4's name, range and
/// wire unit): the commander forwards a change to the vehicle.
macro_rules! att {
    ($i:literal) => {
        ParamDef {
            name: ATTITUDE_PARAMS[$i].name,
            kind: Kind::Real32,
            min: ATTITUDE_PARAMS[$i].min,
            max: ATTITUDE_PARAMS[$i].max,
            get: |t: &Tuning| ATTITUDE_PARAMS[$i].get(&t.attitude),
            set: |t: &mut Tuning, v: f64| ATTITUDE_PARAMS[$i].put(&mut t.attitude, v),
        }
    };
}

/// The parameter table, in index order (sorted by name, as PX4 lists them).
pub static PARAMS: &[ParamDef] = &[
    p!("COM_DISARM_LAND", Real32, 0.0, 20.0, |t| t.disarm_land_s),
    p!("COM_DISARM_PRFLT", Real32, 0.0, 60.0, |t| t
        .disarm_preflight_s),
    p!("COM_OBL_ACT", Int32, 0.0, 1.0, |t| t.offboard_loss_action),
    p!("COM_OF_LOSS_T", Real32, 0.1, 60.0, |t| t.offboard_loss_s),
    att!(0),
    att!(1),
    att!(2),
    att!(3),
    att!(4),
    att!(5),
    att!(6),
    att!(7),
    att!(8),
    att!(9),
    att!(10),
    att!(11),
    p!("MIS_TAKEOFF_ALT", Real32, 0.3, 20.0, |t| t.takeoff_height),
    p!("MPC_ACC_HOR_MAX", Real32, 0.1, 10.0, |t| t.max_accel),
    p!("MPC_LAND_SPEED", Real32, 0.05, 2.0, |t| t.land_speed),
    p!("MPC_TILTMAX_AIR", Real32, 5.0, 70.0, |t| t.max_tilt),
    p!("MPC_TKO_SPEED", Real32, 0.05, 3.0, |t| t.climb_speed),
    p!("MPC_XY_VEL_MAX", Real32, 0.05, 5.0, |t| t.max_speed),
    p!("NAV_ACC_RAD", Real32, 0.02, 200.0, |t| t.acceptance_radius),
    // The position controller (CrazyFlie `stabilizer.controller`): 0 se3, 1 pid, 2 mellinger,
    // 3 indi (`ControllerKind::ALL`); the commander refuses a switch while armed.
    ParamDef {
        name: "QP_CTRL",
        kind: Kind::Int32,
        min: 0.0,
        max: (ControllerKind::ALL.len() - 1) as f64,
        get: |t: &Tuning| t.controller.index() as f64,
        set: |t: &mut Tuning, v: f64| {
            if let Some(k) = ControllerKind::from_index(v.round() as usize) {
                t.controller = k;
            }
        },
    },
    p!("QP_KD_X", Real32, 0.0, 100.0, |t| t.gains.kd.x),
    p!("QP_KD_Y", Real32, 0.0, 100.0, |t| t.gains.kd.y),
    p!("QP_KD_Z", Real32, 0.0, 100.0, |t| t.gains.kd.z),
    p!("QP_KI_LIM_XY", Real32, 0.0, 10.0, |t| t
        .gains
        .integral_limit
        .x),
    p!("QP_KI_LIM_Z", Real32, 0.0, 10.0, |t| t
        .gains
        .integral_limit
        .z),
    p!("QP_KI_X", Real32, 0.0, 1000.0, |t| t.gains.ki.x),
    p!("QP_KI_Y", Real32, 0.0, 1000.0, |t| t.gains.ki.y),
    p!("QP_KI_Z", Real32, 0.0, 1000.0, |t| t.gains.ki.z),
    p!("QP_KP_X", Real32, 0.0, 500.0, |t| t.gains.kp.x),
    p!("QP_KP_Y", Real32, 0.0, 500.0, |t| t.gains.kp.y),
    p!("QP_KP_Z", Real32, 0.0, 500.0, |t| t.gains.kp.z),
    p!("QP_OF_HOLD_T", Real32, 0.0, 60.0, |t| t.offboard_hold_s),
    p!("QP_PLAN_MARGIN", Real32, 0.0, 1.0, |t| t.plan_margin),
    // 0 = auto (the resolution chosen for the map, as `fly`); the commander also refuses a
    // fixed value whose grid would exceed `flight::prepare::FIXED_MAX_CELLS` cells.
    p!("QP_PLAN_RES", Real32, 0.0, 50.0, |t| t.plan_resolution),
    p!("QP_TRK_ACT", Int32, 0.0, 1.0, |t| t.track_loss_action),
    p!("QP_TRK_ERR", Real32, 0.05, 100.0, |t| t.track_error_max),
    p!("QP_TRK_T", Real32, 0.1, 60.0, |t| t.track_error_s),
];

/// MPC_TILTMAX_AIR is in degrees on the wire, radians in [`Tuning`].
fn set_value(def: &ParamDef, t: &mut Tuning, v: f64) {
    if def.name == "MPC_TILTMAX_AIR" {
        t.max_tilt = v.to_radians();
    } else if def.name == "QP_KI_LIM_XY" {
        t.gains.integral_limit.x = v;
        t.gains.integral_limit.y = v;
    } else {
        (def.set)(t, v);
    }
}

/// Indices of the onboard attitude gains in [`PARAMS`].
pub fn attitude_indices() -> impl Iterator<Item = usize> {
    PARAMS
        .iter()
        .enumerate()
        .filter(|(_, p)| ATTITUDE_PARAMS.iter().any(|a| a.name == p.name))
        .map(|(i, _)| i)
}

pub fn index_of(name: &str) -> Option<usize> {
    PARAMS.iter().position(|p| p.name == name)
}

fn id_str(id: &CharArray<16>) -> String {
    let bytes: &[u8] = &id[..];
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// Bytewise encoding of a value of `kind` into the float field.
pub fn encode(kind: Kind, v: f64) -> f32 {
    match kind {
        Kind::Real32 => v as f32,
        Kind::Int32 => f32::from_bits((v.round() as i32) as u32),
    }
}

/// Bytewise decoding; `None` if the float is not a finite number of that type.
pub fn decode(kind: Kind, raw: f32) -> Option<f64> {
    match kind {
        Kind::Real32 => raw.is_finite().then_some(raw as f64),
        Kind::Int32 => Some(raw.to_bits() as i32 as f64),
    }
}

fn wire_type(kind: Kind) -> mav::MavParamType {
    match kind {
        Kind::Real32 => mav::MavParamType::MAV_PARAM_TYPE_REAL32,
        Kind::Int32 => mav::MavParamType::MAV_PARAM_TYPE_INT32,
    }
}

/// PARAM_VALUE of parameter `index` in `t`.
pub fn value(t: &Tuning, index: usize) -> MavMessage {
    let d = &PARAMS[index];
    let v = if d.name == "MPC_TILTMAX_AIR" {
        t.max_tilt.to_degrees()
    } else {
        (d.get)(t)
    };
    MavMessage::PARAM_VALUE(mav::PARAM_VALUE_DATA {
        param_value: encode(d.kind, v),
        param_count: PARAMS.len() as u16,
        param_index: index as u16,
        param_id: d.name.into(),
        param_type: wire_type(d.kind),
    })
}

/// PARAM_REQUEST_LIST: every parameter.
pub fn list(t: &Tuning) -> Vec<MavMessage> {
    (0..PARAMS.len()).map(|i| value(t, i)).collect()
}

/// PARAM_REQUEST_READ: by index when `param_index >= 0`, else by name. `None`: no such
/// parameter (PX4 stays silent; the GCS times out).
pub fn read(t: &Tuning, m: &mav::PARAM_REQUEST_READ_DATA) -> Option<MavMessage> {
    let i = if m.param_index >= 0 {
        let i = m.param_index as usize;
        (i < PARAMS.len()).then_some(i)?
    } else {
        index_of(&id_str(&m.param_id))?
    };
    Some(value(t, i))
}

/// What a PARAM_SET leads to.
#[derive(Debug, Clone, PartialEq)]
pub enum SetOutcome {
    /// No such parameter: nothing to answer with.
    Unknown(String),
    /// Refused here (type, range, NaN): answer with the old value.
    Rejected { reply: MavMessage, reason: String },
    /// Ask the commander for this tuning; answer `value(new or old, index)`.
    Apply { tuning: Tuning, index: usize },
}

pub fn prepare_set(t: &Tuning, m: &mav::PARAM_SET_DATA) -> SetOutcome {
    let name = id_str(&m.param_id);
    let Some(i) = index_of(&name) else {
        return SetOutcome::Unknown(name);
    };
    let d = &PARAMS[i];
    let reject = |reason: String| SetOutcome::Rejected {
        reply: value(t, i),
        reason,
    };
    // A GCS may send the type it believes; an INT32 sent as REAL32 would be misread.
    if m.param_type != wire_type(d.kind) {
        return reject(format!(
            "{name}: type {:?}, expected {:?}",
            m.param_type,
            wire_type(d.kind)
        ));
    }
    let Some(v) = decode(d.kind, m.param_value) else {
        return reject(format!("{name}: not a number"));
    };
    if !(v >= d.min && v <= d.max) {
        return reject(format!("{name}: {v} outside [{}, {}]", d.min, d.max));
    }
    let mut new = *t;
    set_value(d, &mut new, v);
    if let Err(e) = new.validate() {
        return reject(format!("{name}: {e}"));
    }
    SetOutcome::Apply {
        tuning: new,
        index: i,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Gains;
    use nalgebra::Vector3;

    fn tuning() -> Tuning {
        Tuning {
            controller: ControllerKind::Se3,
            gains: Gains::tuned(),
            max_tilt: 0.7,
            max_speed: 1.0,
            max_accel: 1.5,
            climb_speed: 0.5,
            land_speed: 0.4,
            plan_resolution: 0.1,
            plan_margin: 0.1,
            offboard_loss_s: 1.0,
            offboard_hold_s: 3.0,
            offboard_loss_action: 1,
            disarm_preflight_s: 10.0,
            disarm_land_s: 0.5,
            acceptance_radius: 0.2,
            track_error_max: 0.5,
            track_error_s: 1.5,
            track_loss_action: 0,
            takeoff_height: 1.0,
            attitude: qp_wire::gains::AttitudeGains::default(),
        }
    }

    fn set(name: &str, v: f32, ty: mav::MavParamType) -> mav::PARAM_SET_DATA {
        mav::PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: ty,
        }
    }

    #[test]
    fn names_fit_and_are_unique_and_sorted() {
        for (i, p) in PARAMS.iter().enumerate() {
            assert!(p.name.len() <= 16, "{}", p.name);
            assert_eq!(index_of(p.name), Some(i));
        }
        assert!(PARAMS.windows(2).all(|w| w[0].name < w[1].name));
    }

    #[test]
    fn list_and_read() {
        let t = tuning();
        let all = list(&t);
        assert_eq!(all.len(), PARAMS.len());
        let MavMessage::PARAM_VALUE(v) = &all[index_of("QP_KP_Z").unwrap()] else {
            panic!()
        };
        assert_eq!(v.param_value as f64, Gains::tuned().kp.z);
        let r = read(
            &t,
            &mav::PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: "MPC_XY_VEL_MAX".into(),
            },
        )
        .unwrap();
        let MavMessage::PARAM_VALUE(v) = r else {
            panic!()
        };
        assert_eq!(v.param_value, 1.0);
        assert_eq!(v.param_count as usize, PARAMS.len());
        let none = mav::PARAM_REQUEST_READ_DATA {
            param_index: 999,
            ..mav::PARAM_REQUEST_READ_DATA::DEFAULT
        };
        assert!(read(&t, &none).is_none());
    }

    #[test]
    fn set_checks_type_range_and_nan() {
        let t = tuning();
        let real = mav::MavParamType::MAV_PARAM_TYPE_REAL32;
        let int = mav::MavParamType::MAV_PARAM_TYPE_INT32;
        match prepare_set(&t, &set("QP_KP_X", 12.0, real)) {
            SetOutcome::Apply { tuning, index } => {
                assert_eq!(
                    tuning.gains.kp,
                    Vector3::new(12.0, 25.0, Gains::tuned().kp.z)
                );
                assert_eq!(PARAMS[index].name, "QP_KP_X");
            }
            o => panic!("{o:?}"),
        }
        for bad in [f32::NAN, -1.0, 1e6] {
            match prepare_set(&t, &set("QP_KP_X", bad, real)) {
                SetOutcome::Rejected { reply, .. } => {
                    let MavMessage::PARAM_VALUE(v) = reply else {
                        panic!()
                    };
                    assert_eq!(v.param_value, 25.0, "old value on failure");
                }
                o => panic!("{o:?}"),
            }
        }
        assert!(matches!(
            prepare_set(&t, &set("NO_SUCH", 1.0, real)),
            SetOutcome::Unknown(_)
        ));
        // INT32 bytewise: the integer's bits in the float field.
        let raw = f32::from_bits(0u32);
        match prepare_set(&t, &set("COM_OBL_ACT", raw, int)) {
            SetOutcome::Apply { tuning, .. } => assert_eq!(tuning.offboard_loss_action, 0),
            o => panic!("{o:?}"),
        }
        // The same parameter sent as a REAL32 is refused (it would be misread).
        assert!(matches!(
            prepare_set(&t, &set("COM_OBL_ACT", 0.0, real)),
            SetOutcome::Rejected { .. }
        ));
        let MavMessage::PARAM_VALUE(v) = value(&t, index_of("COM_OBL_ACT").unwrap()) else {
            panic!()
        };
        assert_eq!(v.param_value.to_bits(), 1);
        // Degrees on the wire, radians inside.
        match prepare_set(&t, &set("MPC_TILTMAX_AIR", 30.0, real)) {
            SetOutcome::Apply { tuning, .. } => {
                assert!((tuning.max_tilt - 30f64.to_radians()).abs() < 1e-6)
            }
            o => panic!("{o:?}"),
        }
    }

    #[test]
    fn attitude_gains_are_px4_parameters_in_wire_units() {
        let t = tuning();
        let real = mav::MavParamType::MAV_PARAM_TYPE_REAL32;
        let i = index_of("MC_ROLLRATE_P").expect("listed");
        let MavMessage::PARAM_VALUE(v) = value(&t, i) else {
            panic!()
        };
        assert_eq!(v.param_value, t.attitude.kp_rate[0] as f32);
        match prepare_set(&t, &set("MC_ROLLRATE_P", 80.0, real)) {
            SetOutcome::Apply { tuning, .. } => {
                assert_eq!(
                    tuning.attitude.kp_rate,
                    [80.0, t.attitude.kp_rate[1], t.attitude.kp_rate[2]]
                );
                assert_eq!(tuning.gains, t.gains, "nothing else changes");
            }
            o => panic!("{o:?}"),
        }
        // Rate limits in deg/s on the wire, rad/s inside.
        match prepare_set(&t, &set("MC_YAWRATE_MAX", 90.0, real)) {
            SetOutcome::Apply { tuning, .. } => {
                assert!((tuning.attitude.max_rate[2] - 90f64.to_radians()).abs() < 1e-9)
            }
            o => panic!("{o:?}"),
        }
        assert!(matches!(
            prepare_set(&t, &set("MC_PITCH_P", -1.0, real)),
            SetOutcome::Rejected { .. }
        ));
    }

    #[test]
    fn controller_is_an_int_enum_in_all_order() {
        let t = tuning();
        let int = mav::MavParamType::MAV_PARAM_TYPE_INT32;
        let i = index_of("QP_CTRL").expect("listed");
        let MavMessage::PARAM_VALUE(v) = value(&t, i) else {
            panic!()
        };
        assert_eq!(decode(Kind::Int32, v.param_value), Some(0.0));
        assert_eq!(v.param_type, int);
        for (n, k) in ControllerKind::ALL.into_iter().enumerate() {
            match prepare_set(&t, &set("QP_CTRL", encode(Kind::Int32, n as f64), int)) {
                SetOutcome::Apply { tuning, .. } => assert_eq!(tuning.controller, k),
                o => panic!("{o:?}"),
            }
        }
        for bad in [4.0, -1.0] {
            assert!(matches!(
                prepare_set(&t, &set("QP_CTRL", encode(Kind::Int32, bad), int)),
                SetOutcome::Rejected { .. }
            ));
        }
        // Sent as a float it would be misread: refused.
        assert!(matches!(
            prepare_set(
                &t,
                &set("QP_CTRL", 1.0, mav::MavParamType::MAV_PARAM_TYPE_REAL32)
            ),
            SetOutcome::Rejected { .. }
        ));
    }
}
