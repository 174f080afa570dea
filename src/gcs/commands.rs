//! The command microservice: COMMAND_LONG and COMMAND_INT in, COMMAND_ACK out.
//!
//! Why it exists: commands arrive in two encodings (float params; or int lat/lon with a frame)
//! and mean the same things. This module turns both into one [`CommandIn`], then into what to do
//! ([`Decoded`]): a commander [`Request`] (arm, takeoff, land, RTL, mission start, mode,
//! reposition) or a GCS-link service (message intervals, message requests). It decides nothing —
//! the commander answers requests; [`result_of`] maps its answer onto MAV_RESULT. NaN params
//! mean "unset" (and INT32_MAX for COMMAND_INT x/y), per the MAVLink command protocol.
//!
//! Altitudes: COMMAND_LONG takeoff/reposition altitudes are AMSL (as PX4 reads them); with
//! COMMAND_INT the frame says (GLOBAL*: AMSL, *RELATIVE_ALT*: above home, LOCAL_NED: metres ×1e4
//! in x/y and z down). Lat/lon go through [`crate::geo`], NED through `qp_wire::frames`.

use crate::commander::{Rejection, Request};
use crate::geo::{self, GeoOrigin, LatLonAlt};
use mavlink::dialects::common as mav;
use nalgebra::Vector3;
use qp_wire::frames::{ned_to_enu, Ned};

/// MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (PX4/ArduPilot).
pub const FORCE_MAGIC: f32 = 21196.0;

/// A command in one shape, whatever it came in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandIn {
    pub command: mav::MavCmd,
    /// params 1–4 always; 5–7 for COMMAND_LONG (NaN = unset).
    pub params: [f32; 7],
    /// COMMAND_INT's frame and x/y/z (`None` for COMMAND_LONG).
    pub int: Option<(mav::MavFrame, i32, i32, f32)>,
    pub target_system: u8,
    pub target_component: u8,
}

impl CommandIn {
    pub fn from_long(m: &mav::COMMAND_LONG_DATA) -> Self {
        CommandIn {
            command: m.command,
            params: [
                m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7,
            ],
            int: None,
            target_system: m.target_system,
            target_component: m.target_component,
        }
    }

    pub fn from_int(m: &mav::COMMAND_INT_DATA) -> Self {
        CommandIn {
            command: m.command,
            params: [
                m.param1,
                m.param2,
                m.param3,
                m.param4,
                f32::NAN,
                f32::NAN,
                f32::NAN,
            ],
            int: Some((m.frame, m.x, m.y, m.z)),
            target_system: m.target_system,
            target_component: m.target_component,
        }
    }

    /// Addressed to us (system 1 or broadcast, component 1 or broadcast)?
    pub fn for_us(&self, system: u8, component: u8) -> bool {
        (self.target_system == system || self.target_system == 0)
            && (self.target_component == component || self.target_component == 0)
    }

    fn p(&self, i: usize) -> Option<f32> {
        let v = self.params[i - 1];
        v.is_finite().then_some(v)
    }
}

/// What a command asks for.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // short-lived: decoded and routed at once
pub enum Decoded {
    /// Ask the commander; ACK with its answer.
    Commander(Request),
    /// Send this message now (MAV_CMD_REQUEST_MESSAGE and friends).
    RequestMessage(u32),
    SetInterval {
        id: u32,
        interval_us: f32,
    },
    GetInterval(u32),
    /// ACK at once with this result.
    Ack(mav::MavResult),
}

/// What command positions are relative to: the geodetic origin of the map (lat/lon, AMSL) and
/// home (relative altitudes).
#[derive(Debug, Clone, Copy)]
pub struct Reference {
    pub origin: GeoOrigin,
    /// Home, ENU.
    pub home: Vector3<f64>,
}

impl Reference {
    /// ENU z of an AMSL altitude.
    fn z_amsl(&self, alt: f64) -> f64 {
        alt - self.origin.alt
    }
}

fn int_unset(v: i32) -> bool {
    v == i32::MAX
}

/// A target position [x, y, z] (ENU, `None` = keep) from params 5–7 (COMMAND_LONG, global
/// AMSL) or COMMAND_INT's frame and x/y/z.
#[allow(deprecated)] // the *_INT frames are still sent by GCSs
fn target(c: &CommandIn, reference: &Reference) -> Result<[Option<f64>; 3], mav::MavResult> {
    use mav::MavFrame as F;
    match c.int {
        None => {
            let (lat, lon, alt) = (c.p(5), c.p(6), c.p(7));
            Ok(global_target(
                reference,
                lat.map(f64::from),
                lon.map(f64::from),
                alt.map(|a| reference.z_amsl(a as f64)),
            ))
        }
        Some((frame, x, y, z)) => {
            let lat = (!int_unset(x)).then(|| geo::from_e7(x));
            let lon = (!int_unset(y)).then(|| geo::from_e7(y));
            let zf = z.is_finite().then_some(z as f64);
            match frame {
                F::MAV_FRAME_GLOBAL | F::MAV_FRAME_GLOBAL_INT => Ok(global_target(
                    reference,
                    lat,
                    lon,
                    zf.map(|a| reference.z_amsl(a)),
                )),
                F::MAV_FRAME_GLOBAL_RELATIVE_ALT | F::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => Ok(
                    global_target(reference, lat, lon, zf.map(|a| reference.home.z + a)),
                ),
                F::MAV_FRAME_LOCAL_NED => {
                    // x north, y east in metres × 1e4; z down. Unset axes ride through the
                    // frame change as NaN.
                    let metres = |v: i32| {
                        if int_unset(v) {
                            f64::NAN
                        } else {
                            v as f64 * 1e-4
                        }
                    };
                    let enu = ned_to_enu(&Ned(Vector3::new(
                        metres(x),
                        metres(y),
                        zf.unwrap_or(f64::NAN),
                    )));
                    let set = |v: f64| v.is_finite().then_some(v);
                    Ok([set(enu.x), set(enu.y), set(enu.z)])
                }
                _ => Err(mav::MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME),
            }
        }
    }
}

fn global_target(
    reference: &Reference,
    lat: Option<f64>,
    lon: Option<f64>,
    z: Option<f64>,
) -> [Option<f64>; 3] {
    let (x, y) = match (lat, lon) {
        (Some(lat), Some(lon)) => {
            let p = geo::global_to_enu(&reference.origin, &LatLonAlt { lat, lon, alt: 0.0 });
            (Some(p.x), Some(p.y))
        }
        _ => (None, None),
    };
    [x, y, z]
}

/// Decode a command addressed to us.
#[allow(deprecated)] // REQUEST_AUTOPILOT_CAPABILITIES, GET_MESSAGE_INTERVAL: still in use
pub fn decode(c: &CommandIn, reference: &Reference) -> Decoded {
    use mav::MavCmd as C;
    use mav::MavResult as R;
    let denied = Decoded::Ack(R::MAV_RESULT_DENIED);
    match c.command {
        C::MAV_CMD_COMPONENT_ARM_DISARM => {
            let force = c.p(2) == Some(FORCE_MAGIC);
            match c.p(1) {
                Some(1.0) => Decoded::Commander(Request::Arm { force }),
                Some(0.0) => Decoded::Commander(Request::Disarm { force }),
                _ => denied,
            }
        }
        C::MAV_CMD_NAV_TAKEOFF => {
            let z = match c.int {
                None => c.p(7).map(|a| reference.z_amsl(a as f64)),
                Some(_) => match target(c, reference) {
                    Ok(t) => t[2],
                    Err(r) => return Decoded::Ack(r),
                },
            };
            Decoded::Commander(Request::Takeoff { z })
        }
        C::MAV_CMD_NAV_LAND => Decoded::Commander(Request::Land),
        C::MAV_CMD_NAV_RETURN_TO_LAUNCH => Decoded::Commander(Request::ReturnToLaunch),
        C::MAV_CMD_MISSION_START => {
            let first = c.p(1).filter(|v| *v >= 0.0 && *v < 65535.0);
            Decoded::Commander(Request::MissionStart {
                first: first.map(|v| v as u16),
            })
        }
        C::MAV_CMD_DO_SET_MODE => {
            let base = c.p(1).unwrap_or(0.0) as u32;
            let custom = mav::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32;
            if base & custom == 0 {
                return denied;
            }
            let main = c.p(2).unwrap_or(0.0) as u8;
            let sub = c.p(3).unwrap_or(0.0) as u8;
            match super::heartbeat::mode_from_px4(main, sub) {
                Some(m) => Decoded::Commander(Request::SetMode(m)),
                None => denied,
            }
        }
        C::MAV_CMD_DO_REPOSITION => match target(c, reference) {
            Ok(t) => Decoded::Commander(Request::Reposition { target: t }),
            Err(r) => Decoded::Ack(r),
        },
        C::MAV_CMD_REQUEST_MESSAGE => match c.p(1) {
            Some(id) if id >= 0.0 => Decoded::RequestMessage(id as u32),
            _ => denied,
        },
        C::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
            Decoded::RequestMessage(super::streams::ID_AUTOPILOT_VERSION)
        }
        C::MAV_CMD_SET_MESSAGE_INTERVAL => match (c.p(1), c.params[1]) {
            (Some(id), iv) if id >= 0.0 => Decoded::SetInterval {
                id: id as u32,
                interval_us: iv,
            },
            _ => denied,
        },
        C::MAV_CMD_GET_MESSAGE_INTERVAL => match c.p(1) {
            Some(id) if id >= 0.0 => Decoded::GetInterval(id as u32),
            _ => denied,
        },
        _ => Decoded::Ack(R::MAV_RESULT_UNSUPPORTED),
    }
}

/// MAV_RESULT of a commander answer.
pub fn result_of(r: &Result<(), Rejection>) -> mav::MavResult {
    match r {
        Ok(()) => mav::MavResult::MAV_RESULT_ACCEPTED,
        Err(Rejection::Temporarily(_)) => mav::MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        Err(Rejection::Denied(_)) => mav::MavResult::MAV_RESULT_DENIED,
        Err(Rejection::Failed(_)) => mav::MavResult::MAV_RESULT_FAILED,
        Err(Rejection::Cancelled(_)) => mav::MavResult::MAV_RESULT_CANCELLED,
    }
}

/// A command still being carried out (a plan being made) is acknowledged IN_PROGRESS this long
/// after it arrived (a fast plan is answered before: no IN_PROGRESS at all)…
pub const IN_PROGRESS_FIRST: std::time::Duration = std::time::Duration::from_millis(250);
/// … and again this often until its final result, well inside a GCS's command timeout
/// (QGroundControl resends after 3 s without an answer; MAVSDK after 1.5 s).
pub const IN_PROGRESS_EVERY: std::time::Duration = std::time::Duration::from_millis(1000);

/// COMMAND_ACK MAV_RESULT_IN_PROGRESS, progress unknown (255), as the command protocol has a
/// long-running command answer until its final result.
pub fn in_progress(command: mav::MavCmd, to: &mavlink::MavHeader) -> mav::COMMAND_ACK_DATA {
    let mut a = ack(command, mav::MavResult::MAV_RESULT_IN_PROGRESS, to);
    a.progress = u8::MAX;
    a
}

/// COMMAND_ACK to the sender: the vehicle link's ([`qp_wire::codec::command_ack`]), the same
/// message on both links.
pub use qp_wire::codec::command_ack as ack;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commander::FlightMode;

    fn reference() -> Reference {
        Reference {
            origin: GeoOrigin::default(),
            home: Vector3::new(1.0, 5.0, 0.0),
        }
    }

    fn long(cmd: mav::MavCmd, p: [f32; 7]) -> CommandIn {
        CommandIn::from_long(&mav::COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: cmd,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        })
    }

    const N: f32 = f32::NAN;

    #[test]
    fn arm_disarm_and_force() {
        let reference = reference();
        let c = long(
            mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, N, N, N, N, N],
        );
        assert_eq!(
            decode(&c, &reference),
            Decoded::Commander(Request::Arm { force: false })
        );
        let c = long(
            mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, FORCE_MAGIC, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(
            decode(&c, &reference),
            Decoded::Commander(Request::Disarm { force: true })
        );
        let c = long(mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [N; 7]);
        assert_eq!(
            decode(&c, &reference),
            Decoded::Ack(mav::MavResult::MAV_RESULT_DENIED)
        );
    }

    #[test]
    fn takeoff_altitude_nan_is_default() {
        let reference = reference();
        let c = long(mav::MavCmd::MAV_CMD_NAV_TAKEOFF, [N; 7]);
        assert_eq!(
            decode(&c, &reference),
            Decoded::Commander(Request::Takeoff { z: None })
        );
        let c = long(mav::MavCmd::MAV_CMD_NAV_TAKEOFF, [0., 0., 0., N, N, N, 1.5]);
        assert_eq!(
            decode(&c, &reference),
            Decoded::Commander(Request::Takeoff { z: Some(1.5) })
        );
    }

    #[test]
    fn set_mode_uses_px4_custom_modes() {
        let reference = reference();
        let c = long(
            mav::MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 4.0, N, N, N, N],
        );
        assert_eq!(
            decode(&c, &reference),
            Decoded::Commander(Request::SetMode(FlightMode::Mission))
        );
        let c = long(
            mav::MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 6.0, 0.0, N, N, N, N],
        );
        assert_eq!(
            decode(&c, &reference),
            Decoded::Commander(Request::SetMode(FlightMode::Offboard))
        );
        let c = long(
            mav::MavCmd::MAV_CMD_DO_SET_MODE,
            [0.0, 4.0, 4.0, N, N, N, N],
        );
        assert!(matches!(decode(&c, &reference), Decoded::Ack(_)));
    }

    #[test]
    #[allow(deprecated)] // GCSs still send the *_INT frame names
    fn reposition_long_and_int_agree() {
        let reference = reference();
        let target = Vector3::new(3.0, 6.0, 1.2);
        let global = geo::enu_to_global(&reference.origin, &target);
        let c = long(
            mav::MavCmd::MAV_CMD_DO_REPOSITION,
            [
                -1.0,
                0.0,
                0.0,
                N,
                global.lat as f32,
                global.lon as f32,
                global.alt as f32,
            ],
        );
        let Decoded::Commander(Request::Reposition { target: t_long }) = decode(&c, &reference)
        else {
            panic!()
        };
        let ci = CommandIn::from_int(&mav::COMMAND_INT_DATA {
            param1: -1.0,
            param2: 0.0,
            param3: 0.0,
            param4: N,
            x: geo::to_e7(global.lat),
            y: geo::to_e7(global.lon),
            z: 1.2,
            command: mav::MavCmd::MAV_CMD_DO_REPOSITION,
            target_system: 1,
            target_component: 1,
            frame: mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            current: 0,
            autocontinue: 0,
        });
        let Decoded::Commander(Request::Reposition { target: t_int }) = decode(&ci, &reference)
        else {
            panic!()
        };
        for t in [t_long, t_int] {
            // f32 lat/lon in COMMAND_LONG loses ~0.5 m; degE7 ~1 cm.
            assert!((t[0].unwrap() - 3.0).abs() < 1.0 && (t[1].unwrap() - 6.0).abs() < 1.0);
            assert!((t[2].unwrap() - 1.2).abs() < 1e-6);
        }
        assert!((t_int[0].unwrap() - 3.0).abs() < 0.02);
        // NaN lat/lon: keep the current position.
        let c = long(
            mav::MavCmd::MAV_CMD_DO_REPOSITION,
            [-1.0, 0.0, 0.0, N, N, N, 2.0],
        );
        assert_eq!(
            decode(&c, &reference),
            Decoded::Commander(Request::Reposition {
                target: [None, None, Some(2.0)]
            })
        );
    }

    #[test]
    fn unknown_commands_are_unsupported_and_results_map() {
        let reference = reference();
        let c = long(mav::MavCmd::MAV_CMD_DO_SET_SERVO, [N; 7]);
        assert_eq!(
            decode(&c, &reference),
            Decoded::Ack(mav::MavResult::MAV_RESULT_UNSUPPORTED)
        );
        assert_eq!(result_of(&Ok(())), mav::MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(
            result_of(&Err(Rejection::Temporarily("x".into()))),
            mav::MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert_eq!(
            result_of(&Err(Rejection::Denied("x".into()))),
            mav::MavResult::MAV_RESULT_DENIED
        );
    }
}
