//! The parameter protocol on the vehicle link, both ways: the onboard attitude gains
//! ([`crate::gains::ATTITUDE_PARAMS`]) as `PARAM_*` messages.

use super::{
    addressed_to_sitl, Counters, MavMessage, AUTOPILOT_COMPONENT, SITL_COMPONENT, SITL_SYSTEM,
};
use crate::gains::{AttitudeGains, GainsError, ParamReply, ParamRequest, ATTITUDE_PARAMS};
use mavlink::dialects::common as mav;
use mavlink::types::CharArray;
use mavlink::MavHeader;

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
