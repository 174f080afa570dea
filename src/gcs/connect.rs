//! What a ground station asks on connect, answered the way PX4 SITL answers it.
//!
//! Why it exists: QGroundControl (and MAVSDK, MAVProxy) walk a fixed sequence when they first
//! see a vehicle's HEARTBEAT, and every step that goes unanswered costs them their command
//! timeout (QGC: 3 s × 3 tries) or makes them assume less (MAVLink 1, no capabilities). This
//! module holds the messages of that sequence that no other service makes, and says which of
//! its requests get which answer. [`answer`] is asked first for every COMMAND_LONG/INT addressed
//! to us; what it does not claim goes on to `commands::decode` as before. [`GcsClocks`] takes the
//! SYSTEM_TIME a GCS sends.
//!
//! QGroundControl's initial connect (`InitialConnectStateMachine`; order and what we answer):
//!
//! | step | QGC sends | PX4 SITL answers | quadpilot answers |
//! |------|-----------|------------------|-------------------|
//! | 1 | REQUEST_MESSAGE(AUTOPILOT_VERSION 148); before 2021 MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520) | AUTOPILOT_VERSION, ACCEPTED | the same (`streams::autopilot_version`): MAVLINK2, MISSION_INT, MISSION_FLOAT, MISSION_FENCE, COMMAND_INT, PARAM_ENCODE_BYTEWISE, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED |
//! | 2 | REQUEST_MESSAGE(PROTOCOL_VERSION 300) (2021-05 … 2025-11; current master dropped it); before 2021 MAV_CMD_REQUEST_PROTOCOL_VERSION (519) | PROTOCOL_VERSION 200, min 100, max 200, ACCEPTED | the same ([`protocol_version`]) |
//! | 3 | REQUEST_MESSAGE(AVAILABLE_MODES 435, index 1, 2, … until `mode_index == number_modes`) | one AVAILABLE_MODES per index; DENIED past the last | the same over the six modes we fly ([`available_modes`]) |
//! | 4 | REQUEST_MESSAGE(COMPONENT_METADATA 397), then COMPONENT_INFORMATION (395) | an `mftp://` URI (PX4 has MAVLink FTP) | DENIED at once: no FTP here, so QGC moves on to its bundled PX4 metadata |
//! | 5 | PARAM_REQUEST_LIST | every PARAM_VALUE | the same (`params`) |
//! | 6–8 | MISSION_REQUEST_LIST mission, fence, rally | the lists | the mission, the fence and the rally points (none: MISSION_COUNT 0) (`mission_service`) |
//! | – | SYSTEM_TIME (host UTC) after the parameters | sets its clock if it has none | taken and logged, never sets the host clock ([`GcsClocks`]) |
//!
//! Also answered as PX4 answers them: MAV_CMD_GET_HOME_POSITION (410: HOME_POSITION), and two
//! `streams` entries built here, off by default, sent on REQUEST_MESSAGE or streamed on
//! SET_MESSAGE_INTERVAL: SYSTEM_TIME (2, [`system_time`]) and CURRENT_MODE (436,
//! [`current_mode`]).
//!
//! Where we differ from PX4, and why:
//! - **Rally points** are stored and served like fences (MISSION_RALLY advertised, as PX4
//!   does), and RTL returns to the nearest of home and them (PX4's multicopter RTL_TYPE 0);
//!   MISSION_FENCE is advertised: fences are stored (`mission_service`).
//! - **SYSTEM_TIME is not streamed by default** on any link. PX4 streams it at 1 Hz only on
//!   links in `onboard`/`config`/`osd` mode: SITL's API link (14580 → 14540) is `onboard`, its
//!   GCS link (18570 → 14550) is `normal`, which does not stream it. quadpilot's links share one
//!   default schedule, the GCS one; SET_MESSAGE_INTERVAL turns SYSTEM_TIME on (1 Hz: 1e6 µs).
//! - **A GCS's SYSTEM_TIME never sets our clock.** PX4 takes it only when its own clock reads
//!   before 2009-02-13 (`PX4_EPOCH_SECS`, a board without an RTC); SITL's host clock is set, so
//!   SITL ignores it too. quadpilot always runs on a host: it logs the GCS's clock offset once
//!   per GCS (again if it jumps by more than [`CLOCK_JUMP_MS`]) and leaves the host clock alone.
//! - **Order of answer and ACK**: PX4 sends the requested message, then the COMMAND_ACK;
//!   quadpilot sends the ACK first (every scripted client here reads the ACK, then waits for
//!   the message). QGC and MAVSDK accept either order.
//!
//! PROTOCOL_VERSION's hashes: `spec_version_hash` is zero, as PX4 sends it (its "TODO add when
//! available"). `library_version_hash` is, as PX4's, the git commit of the MAVLink library the
//! firmware was built with: for us the `mavlink` crate [`MAVLINK_CRATE_VERSION`], whose
//! published package records commit `19795337a9c9634b…` (its `.cargo_vcs_info.json`); its first
//! 8 bytes in order, as common.xml asks ("the first 8 bytes (not characters printed in hex!) of
//! the git hash"; PX4 memcpy's a little-endian u64, so its bytes come out reversed).

// PROTOCOL_VERSION (deprecated in common.xml since 2025-11), MAV_CMD_REQUEST_PROTOCOL_VERSION
// and MAV_CMD_GET_HOME_POSITION: this module answers the GCSs that still send them.
#![allow(deprecated)]

use crate::commander::FlightMode;
use mavlink::dialects::common as mav;
use mavlink::types::CharArray;
use qp_wire::codec::MavMessage;
use std::collections::HashMap;
use std::time::Duration;

pub const ID_SYSTEM_TIME: u32 = 2;
pub const ID_PROTOCOL_VERSION: u32 = 300;
pub const ID_COMPONENT_INFORMATION: u32 = 395;
pub const ID_COMPONENT_METADATA: u32 = 397;
pub const ID_AVAILABLE_MODES: u32 = 435;
pub const ID_CURRENT_MODE: u32 = 436;

/// The `mavlink` crate this build speaks (Cargo.lock; a unit test keeps the two in step).
pub const MAVLINK_CRATE_VERSION: &str = "0.21.0";
/// PROTOCOL_VERSION.library_version_hash: the first 8 bytes of the git commit the `mavlink`
/// crate [`MAVLINK_CRATE_VERSION`] was published from, 19795337a9c9634b….
pub const LIBRARY_VERSION_HASH: [u8; 8] = [0x19, 0x79, 0x53, 0x37, 0xa9, 0xc9, 0x63, 0x4b];

/// PX4_EPOCH_SECS: a clock before this (2009-02-13 23:31:30 UTC) has never been set.
pub const EPOCH_SECS: u64 = 1_234_567_890;

/// A GCS clock offset that moves by more than this is logged again.
pub const CLOCK_JUMP_MS: i64 = 1000;

/// PROTOCOL_VERSION as PX4 sends it: speaking MAVLink 2 (we always send v2), reading 1 and 2.
pub fn protocol_version() -> mav::PROTOCOL_VERSION_DATA {
    mav::PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: LIBRARY_VERSION_HASH,
    }
}

/// SYSTEM_TIME: the host's UTC (`unix_us`) and our boot time on the clock every other
/// message's `time_boot_ms` uses (wall time since start).
pub fn system_time(unix_us: u64, uptime: Duration) -> mav::SYSTEM_TIME_DATA {
    mav::SYSTEM_TIME_DATA {
        time_unix_usec: unix_us,
        time_boot_ms: uptime.as_millis().min(u32::MAX as u128) as u32,
    }
}

/// One mode we fly as AVAILABLE_MODES lists it.
struct ModeEntry {
    mode: FlightMode,
    standard: mav::MavStandardMode,
    /// PX4 names only its non-standard modes (`mode_util::nav_state_names`); a standard
    /// mode's name is the GCS's to give.
    name: &'static str,
}

/// The modes quadpilot flies, in PX4's nav_state order (MISSION 3, LOITER 4, RTL 5, OFFBOARD
/// 14, TAKEOFF 17, LAND 18), with PX4's standard-mode mapping (`getStandardModeFromNavState`).
const MODES: [ModeEntry; 6] = {
    use mav::MavStandardMode as S;
    [
        ModeEntry {
            mode: FlightMode::Mission,
            standard: S::MAV_STANDARD_MODE_MISSION,
            name: "",
        },
        ModeEntry {
            mode: FlightMode::Loiter,
            standard: S::MAV_STANDARD_MODE_NON_STANDARD,
            name: "Hold",
        },
        ModeEntry {
            mode: FlightMode::Rtl,
            standard: S::MAV_STANDARD_MODE_SAFE_RECOVERY,
            name: "",
        },
        ModeEntry {
            mode: FlightMode::Offboard,
            standard: S::MAV_STANDARD_MODE_NON_STANDARD,
            name: "Offboard",
        },
        ModeEntry {
            mode: FlightMode::Takeoff,
            standard: S::MAV_STANDARD_MODE_TAKEOFF,
            name: "",
        },
        ModeEntry {
            mode: FlightMode::Land,
            standard: S::MAV_STANDARD_MODE_LAND,
            name: "",
        },
    ]
};

fn standard_mode(mode: FlightMode) -> mav::MavStandardMode {
    MODES
        .iter()
        .find(|e| e.mode == mode)
        .map_or(mav::MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD, |e| {
            e.standard
        })
}

fn mode_message(i: usize) -> mav::AVAILABLE_MODES_DATA {
    let e = &MODES[i];
    mav::AVAILABLE_MODES_DATA {
        custom_mode: super::heartbeat::custom_mode(e.mode),
        // PX4's `mode_util::isAdvanced`: every mode but Altitude, Position and external ones.
        // All are selectable: the commander says why when a mode cannot be entered now.
        properties: mav::MavModeProperty::MAV_MODE_PROPERTY_ADVANCED,
        number_modes: MODES.len() as u8,
        mode_index: (i + 1) as u8,
        standard_mode: e.standard,
        mode_name: CharArray::from(e.name),
    }
}

/// AVAILABLE_MODES for a request's `index` (param2): 0 all of them, 1…N that one; `None`
/// past the end (PX4 then answers DENIED).
pub fn available_modes(index: f32) -> Option<Vec<mav::AVAILABLE_MODES_DATA>> {
    let index = index.round();
    if index == 0.0 {
        Some((0..MODES.len()).map(mode_message).collect())
    } else if index >= 1.0 && index <= MODES.len() as f32 {
        Some(vec![mode_message(index as usize - 1)])
    } else {
        None
    }
}

/// CURRENT_MODE: the mode flown, which is also the one last asked for (the commander keeps
/// no separate intention).
pub fn current_mode(mode: FlightMode) -> mav::CURRENT_MODE_DATA {
    let custom = super::heartbeat::custom_mode(mode);
    mav::CURRENT_MODE_DATA {
        custom_mode: custom,
        intended_custom_mode: custom,
        standard_mode: standard_mode(mode),
    }
}

/// How to answer a command of the connect sequence.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    /// COMMAND_ACK ACCEPTED, then these messages (to the requester).
    Send(Vec<MavMessage>),
    /// COMMAND_ACK with this result and nothing else.
    Refuse(mav::MavResult),
    /// The message `streams::build` makes (and its usual answers).
    Stream(u32),
}

/// The answer to a command addressed to us, if it is one of the connect sequence's that this
/// module answers; `None` sends it on to `commands::decode`.
pub fn answer(c: &super::commands::CommandIn) -> Option<Answer> {
    use mav::MavCmd as C;
    let denied = Answer::Refuse(mav::MavResult::MAV_RESULT_DENIED);
    match c.command {
        C::MAV_CMD_REQUEST_PROTOCOL_VERSION => {
            Some(Answer::Send(vec![MavMessage::PROTOCOL_VERSION(
                protocol_version(),
            )]))
        }
        C::MAV_CMD_GET_HOME_POSITION => Some(Answer::Stream(super::streams::ID_HOME_POSITION)),
        C::MAV_CMD_REQUEST_MESSAGE => {
            let id = c.params[0];
            if !id.is_finite() || id < 0.0 || id.fract() != 0.0 {
                return None;
            }
            match id as u32 {
                ID_PROTOCOL_VERSION => Some(Answer::Send(vec![MavMessage::PROTOCOL_VERSION(
                    protocol_version(),
                )])),
                ID_COMPONENT_METADATA | ID_COMPONENT_INFORMATION => Some(denied),
                ID_AVAILABLE_MODES => Some(match available_modes(c.params[1]) {
                    Some(m) => {
                        Answer::Send(m.into_iter().map(MavMessage::AVAILABLE_MODES).collect())
                    }
                    None => denied,
                }),
                _ => None,
            }
        }
        _ => None,
    }
}

/// What we last made of one GCS's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Clock {
    /// Its UTC minus ours, ms, when last logged.
    Offset(i64),
    /// It sent a time before [`EPOCH_SECS`] (a clock never set).
    Unset,
}

/// The SYSTEM_TIMEs GCSs send (QGC: host UTC, after the parameters load), per sender.
#[derive(Debug, Default)]
pub struct GcsClocks {
    seen: HashMap<(u32, u8), Clock>,
}

impl GcsClocks {
    /// Take one SYSTEM_TIME from `(system, component)` at our UTC `ours_us`; the line to log,
    /// when there is news (a new GCS, or its offset moved by more than [`CLOCK_JUMP_MS`]).
    pub fn take(
        &mut self,
        from: (u32, u8),
        t: &mav::SYSTEM_TIME_DATA,
        ours_us: u64,
    ) -> Option<String> {
        let who = format!("SYSTEM_TIME from {}/{}", from.0, from.1);
        let now = if t.time_unix_usec > EPOCH_SECS * 1_000_000 {
            let offset_ms = (t.time_unix_usec as i128 - ours_us as i128) / 1000;
            Clock::Offset(offset_ms.clamp(i64::MIN as i128, i64::MAX as i128) as i64)
        } else {
            Clock::Unset
        };
        let news = match (self.seen.get(&from), now) {
            (Some(Clock::Offset(was)), Clock::Offset(is)) => {
                is.saturating_sub(*was).saturating_abs() > CLOCK_JUMP_MS
            }
            (Some(was), is) => *was != is,
            (None, _) => true,
        };
        if !news {
            return None;
        }
        self.seen.insert(from, now);
        Some(match now {
            Clock::Offset(ms) => format!(
                "{who}: its UTC is {ms} ms from ours; host clock not changed (PX4 sets its \
                 clock from a GCS only when it has none)"
            ),
            Clock::Unset => format!(
                "{who}: time_unix_usec {} is before 2009-02-13, an unset clock: ignored; \
                 host clock not changed",
                t.time_unix_usec
            ),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gcs::commands::CommandIn;

    fn request(cmd: mav::MavCmd, p1: f32, p2: f32) -> CommandIn {
        CommandIn::from_long(&mav::COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: cmd,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        })
    }

    #[test]
    fn protocol_version_is_px4s_range_with_the_crates_hash() {
        let p = protocol_version();
        assert_eq!((p.version, p.min_version, p.max_version), (200, 100, 200));
        assert_eq!(p.spec_version_hash, [0; 8]);
        assert_eq!(p.library_version_hash, LIBRARY_VERSION_HASH);
        // The hash names the crate Cargo.lock builds: bumping the crate must bump the hash.
        let lock = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.lock"))
            .expect("Cargo.lock");
        let locked = lock
            .split("[[package]]")
            .find(|p| p.contains("\nname = \"mavlink\"\n"))
            .and_then(|p| p.lines().find_map(|l| l.strip_prefix("version = \"")))
            .map(|v| v.trim_end_matches('"'));
        assert_eq!(locked, Some(MAVLINK_CRATE_VERSION));
        // 519 and REQUEST_MESSAGE(300) both get it.
        let legacy = request(mav::MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION, 1.0, 0.0);
        let modern = request(mav::MavCmd::MAV_CMD_REQUEST_MESSAGE, 300.0, 0.0);
        for c in [legacy, modern] {
            assert_eq!(
                answer(&c),
                Some(Answer::Send(vec![MavMessage::PROTOCOL_VERSION(p.clone())]))
            );
        }
    }

    #[test]
    fn available_modes_enumerate_as_px4_and_match_the_heartbeat() {
        let all = available_modes(0.0).unwrap();
        assert_eq!(all.len(), 6);
        for (i, m) in all.iter().enumerate() {
            assert_eq!(m.mode_index as usize, i + 1);
            assert_eq!(m.number_modes, 6);
            assert_eq!(available_modes((i + 1) as f32).unwrap(), vec![m.clone()]);
            // Every custom mode decodes back to a mode the commander flies.
            assert!(crate::gcs::heartbeat::mode_from_custom(m.custom_mode).is_some());
        }
        assert_eq!(available_modes(7.0), None);
        assert_eq!(available_modes(-1.0), None);
        assert_eq!(available_modes(f32::NAN), None);
        let by = |s: mav::MavStandardMode| all.iter().find(|m| m.standard_mode == s).unwrap();
        use mav::MavStandardMode as S;
        assert_eq!(
            by(S::MAV_STANDARD_MODE_MISSION).custom_mode,
            (4 << 16) | (4 << 24)
        );
        assert_eq!(
            by(S::MAV_STANDARD_MODE_SAFE_RECOVERY).custom_mode,
            (4 << 16) | (5 << 24)
        );
        assert_eq!(
            by(S::MAV_STANDARD_MODE_TAKEOFF).custom_mode,
            (4 << 16) | (2 << 24)
        );
        assert_eq!(
            by(S::MAV_STANDARD_MODE_LAND).custom_mode,
            (4 << 16) | (6 << 24)
        );
        // Standard modes carry no name (the GCS names them); the others do.
        let names: Vec<&str> = all.iter().map(|m| m.mode_name.to_str().unwrap()).collect();
        assert_eq!(names, ["", "Hold", "", "Offboard", "", ""]);
        let hold = all
            .iter()
            .find(|m| m.mode_name.to_str() == Ok("Hold"))
            .unwrap();
        assert_eq!(hold.custom_mode, (4 << 16) | (3 << 24));
        // Requests: index by param2; past the end DENIED.
        let c = request(mav::MavCmd::MAV_CMD_REQUEST_MESSAGE, 435.0, 2.0);
        assert_eq!(
            answer(&c),
            Some(Answer::Send(vec![MavMessage::AVAILABLE_MODES(
                all[1].clone()
            )]))
        );
        let c = request(mav::MavCmd::MAV_CMD_REQUEST_MESSAGE, 435.0, 7.0);
        assert_eq!(
            answer(&c),
            Some(Answer::Refuse(mav::MavResult::MAV_RESULT_DENIED))
        );
    }

    #[test]
    fn current_mode_follows_the_commander() {
        let m = current_mode(FlightMode::Mission);
        assert_eq!(
            m.standard_mode,
            mav::MavStandardMode::MAV_STANDARD_MODE_MISSION
        );
        assert_eq!(
            m.custom_mode,
            crate::gcs::heartbeat::custom_mode(FlightMode::Mission)
        );
        assert_eq!(m.intended_custom_mode, m.custom_mode);
        let m = current_mode(FlightMode::Offboard);
        assert_eq!(
            m.standard_mode,
            mav::MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD
        );
        assert_eq!(m.custom_mode, 6 << 16);
    }

    #[test]
    fn metadata_is_denied_and_the_rest_is_left_to_commands() {
        for id in [395.0, 397.0] {
            let c = request(mav::MavCmd::MAV_CMD_REQUEST_MESSAGE, id, 0.0);
            assert_eq!(
                answer(&c),
                Some(Answer::Refuse(mav::MavResult::MAV_RESULT_DENIED))
            );
        }
        // What `streams` builds (AUTOPILOT_VERSION, SYSTEM_TIME, CURRENT_MODE), unknown ids,
        // malformed ids, other commands: not ours.
        for id in [148.0, 2.0, 436.0, 9999.0, -1.0, 300.5, f32::NAN] {
            let c = request(mav::MavCmd::MAV_CMD_REQUEST_MESSAGE, id, 0.0);
            assert_eq!(answer(&c), None, "{id}");
        }
        let c = request(mav::MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0);
        assert_eq!(answer(&c), None);
        let c = request(mav::MavCmd::MAV_CMD_GET_HOME_POSITION, 0.0, 0.0);
        assert_eq!(
            answer(&c),
            Some(Answer::Stream(crate::gcs::streams::ID_HOME_POSITION))
        );
    }

    #[test]
    fn system_time_is_utc_and_boot_time() {
        let t = system_time(1_700_000_000_123_456, Duration::from_millis(4321));
        assert_eq!(t.time_unix_usec, 1_700_000_000_123_456);
        assert_eq!(t.time_boot_ms, 4321);
        let t = system_time(0, Duration::from_secs(u64::MAX / 4));
        assert_eq!(t.time_boot_ms, u32::MAX);
    }

    #[test]
    fn gcs_clocks_log_news_only_and_never_panic() {
        let mut c = GcsClocks::default();
        let ours = 1_700_000_000_000_000u64;
        let st = |us: u64| mav::SYSTEM_TIME_DATA {
            time_unix_usec: us,
            time_boot_ms: 0,
        };
        let line = c.take((255, 190), &st(ours + 250_000), ours).unwrap();
        assert!(line.contains("SYSTEM_TIME from 255/190"), "{line}");
        assert!(
            line.contains("250 ms") && line.contains("host clock not changed"),
            "{line}"
        );
        // The same clock again (QGC sends it several times): nothing new.
        assert_eq!(
            c.take((255, 190), &st(ours + 1_250_000), ours + 1_000_000),
            None
        );
        // A jump of more than a second is news; a second GCS is news.
        assert!(c.take((255, 190), &st(ours + 5_000_000), ours).is_some());
        assert!(c.take((254, 190), &st(ours), ours).is_some());
        // An unset clock is said once, and ignored.
        let line = c.take((1, 2), &st(5), ours).unwrap();
        assert!(line.contains("ignored"), "{line}");
        assert_eq!(c.take((1, 2), &st(6), ours), None);
        // Extremes do not overflow.
        assert!(c.take((9, 9), &st(u64::MAX), 0).is_some());
        assert!(c
            .take((9, 8), &st(EPOCH_SECS * 1_000_000 + 1), u64::MAX)
            .is_some());
    }
}
