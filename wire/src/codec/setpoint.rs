//! The way down, autopilot → SITL: `SET_ATTITUDE_TARGET`, its `type_mask` and its sanitising
//! (the rules are in the [module doc](super)).

use super::{addressed_to_sitl, f32s, Counters, MAX_BODY_RATE, SITL_COMPONENT, SITL_SYSTEM};
use crate::frames::{
    enu_flu_to_ned_frd, flu_to_frd, frd_to_flu, ned_frd_to_enu_flu, ned_quat_from_wire,
    ned_quat_to_wire, Frd,
};
use crate::state::AttitudeTarget;
use crate::units::{NormThrust, SimTime};
use mavlink::dialects::common as mav;
use nalgebra::Vector3;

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

    let Some(thrust) = decode_thrust(m, ignore_thr, previous, c) else {
        return Setpoint::Rejected;
    };
    let Some((frd, clamped_any)) = decode_rates(m, ignore_rate, c) else {
        return Setpoint::Rejected;
    };
    let rates = (!all_rates_ignored).then(|| frd_to_flu(&Frd(frd)));

    let (attitude, body_rates) = if !ignore_att {
        let Some(q) = decode_attitude(m, c) else {
            return Setpoint::Rejected;
        };
        (Some(q), rates)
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

/// The thrust of a setpoint: the previous one's if ignored (none: unsupported), else finite
/// and clamped into `[0, 1]`; `None` (counted) if rejected.
fn decode_thrust(
    m: &mav::SET_ATTITUDE_TARGET_DATA,
    ignore: bool,
    previous: Option<&AttitudeTarget>,
    c: &mut Counters,
) -> Option<NormThrust> {
    if ignore {
        if previous.is_none() {
            c.setpoint_unsupported += 1;
        }
        return previous.map(|p| p.thrust);
    }
    let u = m.thrust;
    if !u.is_finite() {
        c.thrust_rejected += 1;
        return None;
    }
    let clamped = (u as f64).clamp(0.0, 1.0);
    if clamped != u as f64 {
        c.thrust_clamped += 1;
    }
    Some(NormThrust(clamped))
}

/// The body rates of a setpoint, FRD as on the wire (ignored axes zero), clamped to
/// ±[`MAX_BODY_RATE`], and whether any was clamped; `None` (counted) if one is not finite.
fn decode_rates(
    m: &mav::SET_ATTITUDE_TARGET_DATA,
    ignore: [bool; 3],
    c: &mut Counters,
) -> Option<(Vector3<f64>, bool)> {
    let raw = [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate];
    let mut frd = Vector3::zeros();
    let mut clamped_any = false;
    for i in 0..3 {
        if ignore[i] {
            continue;
        }
        let r = raw[i];
        if !r.is_finite() {
            c.rates_rejected += 1;
            return None;
        }
        let v = (r as f64).clamp(-MAX_BODY_RATE, MAX_BODY_RATE);
        clamped_any |= v != r as f64;
        frd[i] = v;
    }
    Some((frd, clamped_any))
}

/// The attitude of a setpoint (FLU → ENU), normalised (counted when it was not a unit
/// quaternion); `None` (counted) for a zero, NaN or infinite one.
fn decode_attitude(
    m: &mav::SET_ATTITUDE_TARGET_DATA,
    c: &mut Counters,
) -> Option<nalgebra::UnitQuaternion<f64>> {
    let q = m.q;
    let Some(nq) = ned_quat_from_wire(q) else {
        c.quaternion_rejected += 1;
        return None;
    };
    let norm = q
        .iter()
        .map(|x| (*x as f64) * (*x as f64))
        .sum::<f64>()
        .sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        c.quaternion_normalised += 1;
    }
    Some(ned_frd_to_enu_flu(&nq))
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
