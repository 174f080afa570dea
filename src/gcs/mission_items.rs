//! Mission items on the wire → navigator steps in the map frame, and their validation.
//!
//! Why it exists: the mission protocol service stores whatever a GCS uploads; whether a
//! mission can be flown is decided against the map: supported frames (local NED/ENU, global
//! AMSL, relative-altitude and terrain-relative — the map's floor is the terrain —, MISSION for
//! DO_ items), supported commands (NAV_TAKEOFF, NAV_WAYPOINT with hold, acceptance radius and
//! yaw, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_DELAY, NAV_LAND, NAV_RETURN_TO_LAUNCH,
//! DO_CHANGE_SPEED, DO_JUMP, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE, DO_SET_ROI, CONDITION_YAW),
//! every position inside the bounds and clear of the blocks by the planning inflation. Local NED goes through
//! `qp_wire::frames` (the one place frames convert); global positions through the mission's
//! origin ([`crate::geo`], the one geodesy). Each problem names the item and maps onto the
//! MISSION_ACK result the spec has for it. [`MissionItem`] is the one mission-item type: decoded
//! from and encoded to `MISSION_ITEM_INT`/`MISSION_ITEM` here, stored by the mission service,
//! read and written by the plan files, turned into navigator steps and back.

// The legacy MISSION_ITEM and the `_INT` frame names (superseded in 2024) are what GCSs send.
#![allow(deprecated)]

use crate::commander::{MissionStep, NavItem};
use crate::fence::{Fence, Shape, Zone, ZoneError, ZoneKind};
use crate::geo::{self, GeoOrigin, LatLonAlt};
use crate::world::World;
use mavlink::dialects::common as mav;
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMissionType, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
};
use nalgebra::Vector3;
use qp_wire::frames::{ned_to_enu, Ned};

/// Whether `frame` carries latitude/longitude (degrees × 1e7 in `MISSION_ITEM_INT`).
pub fn is_global(frame: MavFrame) -> bool {
    use MavFrame::*;
    matches!(
        frame,
        MAV_FRAME_GLOBAL
            | MAV_FRAME_GLOBAL_INT
            | MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// Whether `frame` is a local (metric) frame (metres × 1e4 in `MISSION_ITEM_INT`).
pub fn is_local(frame: MavFrame) -> bool {
    use MavFrame::*;
    matches!(
        frame,
        MAV_FRAME_LOCAL_NED
            | MAV_FRAME_LOCAL_ENU
            | MAV_FRAME_LOCAL_OFFSET_NED
            | MAV_FRAME_BODY_NED
            | MAV_FRAME_BODY_OFFSET_NED
            | MAV_FRAME_BODY_FRD
            | MAV_FRAME_LOCAL_FRD
            | MAV_FRAME_LOCAL_FLU
    )
}

/// One mission item, decoded from the wire: the one type for items on the wire, in files
/// ([`crate::plan_formats`]) and in the mission service's store.
///
/// `x`/`y`: latitude/longitude in degrees for global frames (from `*_INT`: degE7 / 1e7), metres
/// as on the wire for local frames (north/east for `MAV_FRAME_LOCAL_NED`), raw param5/param6
/// otherwise. `z`: altitude (global frames) or z as on the wire (down for `LOCAL_NED`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionItem {
    pub seq: u16,
    pub frame: MavFrame,
    pub command: MavCmd,
    pub current: bool,
    pub autocontinue: bool,
    pub params: [f32; 4],
    pub x: f64,
    pub y: f64,
    pub z: f32,
}

impl MissionItem {
    /// Decode a `MISSION_ITEM_INT` (degE7 for global frames, metres × 1e4 for local ones).
    pub fn from_item_int(d: &MISSION_ITEM_INT_DATA) -> Self {
        let scale = int_scale(d.frame);
        MissionItem {
            seq: d.seq,
            frame: d.frame,
            command: d.command,
            current: d.current != 0,
            autocontinue: d.autocontinue != 0,
            params: [d.param1, d.param2, d.param3, d.param4],
            x: d.x as f64 / scale,
            y: d.y as f64 / scale,
            z: d.z,
        }
    }

    /// Decode a legacy `MISSION_ITEM` (every value as-is).
    pub fn from_item(d: &MISSION_ITEM_DATA) -> Self {
        MissionItem {
            seq: d.seq,
            frame: d.frame,
            command: d.command,
            current: d.current != 0,
            autocontinue: d.autocontinue != 0,
            params: [d.param1, d.param2, d.param3, d.param4],
            x: d.x as f64,
            y: d.y as f64,
            z: d.z,
        }
    }

    /// Encode as `MISSION_ITEM_INT` addressed to `target`.
    pub fn to_item_int(&self, target_system: u8, target_component: u8) -> MISSION_ITEM_INT_DATA {
        let scale = int_scale(self.frame);
        // `as` saturates out-of-range values and maps NaN to 0; both are caught by the
        // receiver's range checks rather than wrapping silently.
        MISSION_ITEM_INT_DATA {
            param1: self.params[0],
            param2: self.params[1],
            param3: self.params[2],
            param4: self.params[3],
            x: (self.x * scale).round() as i32,
            y: (self.y * scale).round() as i32,
            z: self.z,
            seq: self.seq,
            command: self.command,
            target_system,
            target_component,
            frame: self.frame,
            current: self.current as u8,
            autocontinue: self.autocontinue as u8,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }
    }

    /// Encode as a legacy `MISSION_ITEM` (float coordinates: ~0.5 m resolution in latitude).
    pub fn to_item(&self, target_system: u8, target_component: u8) -> MISSION_ITEM_DATA {
        MISSION_ITEM_DATA {
            param1: self.params[0],
            param2: self.params[1],
            param3: self.params[2],
            param4: self.params[3],
            x: self.x as f32,
            y: self.y as f32,
            z: self.z,
            seq: self.seq,
            command: self.command,
            target_system,
            target_component,
            frame: self.frame,
            current: self.current as u8,
            autocontinue: self.autocontinue as u8,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }
    }
}

fn int_scale(frame: MavFrame) -> f64 {
    if is_global(frame) {
        1e7
    } else if is_local(frame) {
        1e4
    } else {
        1.0
    }
}

/// What items are checked and converted against.
#[derive(Debug, Clone)]
pub struct ItemContext {
    pub world: World,
    pub origin: GeoOrigin,
    /// Home, ENU (relative altitudes are above it).
    pub home: Vector3<f64>,
    /// Required clearance of every waypoint (robot radius + margin), m.
    pub inflation: f64,
    /// Speed DO_CHANGE_SPEED −1 ("default") goes back to, m/s.
    pub default_speed: f64,
}

/// Why a mission cannot be flown.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ItemError {
    #[error("item {seq}: frame {frame:?} is not supported")]
    UnsupportedFrame { seq: u16, frame: mav::MavFrame },
    #[error("item {seq}: command {command:?} is not supported")]
    UnsupportedCommand { seq: u16, command: mav::MavCmd },
    #[error("item {seq}: {what}")]
    InvalidParam {
        seq: u16,
        what: String,
        result: mav::MavMissionResult,
    },
    #[error("item {seq}: [{:.2}, {:.2}, {:.2}] is outside the map bounds", p[0], p[1], p[2])]
    OutOfBounds { seq: u16, p: [f64; 3] },
    #[error(
        "item {seq}: [{:.2}, {:.2}, {:.2}] is inside or too close to a block ({clearance:.2} m < {required:.2} m)",
        p[0], p[1], p[2]
    )]
    InBlock {
        seq: u16,
        p: [f64; 3],
        clearance: f64,
        required: f64,
    },
}

impl ItemError {
    /// The MISSION_ACK type for this problem.
    pub fn result(&self) -> mav::MavMissionResult {
        use mav::MavMissionResult as R;
        match self {
            ItemError::UnsupportedFrame { .. } => R::MAV_MISSION_UNSUPPORTED_FRAME,
            ItemError::UnsupportedCommand { .. } => R::MAV_MISSION_UNSUPPORTED,
            ItemError::InvalidParam { result, .. } => *result,
            ItemError::OutOfBounds { .. } => R::MAV_MISSION_INVALID_PARAM5_X,
            ItemError::InBlock { .. } => R::MAV_MISSION_DENIED,
        }
    }

    pub fn seq(&self) -> u16 {
        match self {
            ItemError::UnsupportedFrame { seq, .. }
            | ItemError::UnsupportedCommand { seq, .. }
            | ItemError::InvalidParam { seq, .. }
            | ItemError::OutOfBounds { seq, .. }
            | ItemError::InBlock { seq, .. } => *seq,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Alt {
    /// Local NED (z down).
    LocalNed,
    /// Local ENU (z up).
    LocalEnu,
    Amsl,
    RelativeHome,
    /// Above the terrain: the map's floor (blocks are buildings, not terrain).
    Terrain,
}

fn frame_kind(frame: mav::MavFrame) -> Option<Alt> {
    use mav::MavFrame as F;
    match frame {
        F::MAV_FRAME_LOCAL_NED => Some(Alt::LocalNed),
        F::MAV_FRAME_LOCAL_ENU => Some(Alt::LocalEnu),
        F::MAV_FRAME_GLOBAL | F::MAV_FRAME_GLOBAL_INT => Some(Alt::Amsl),
        F::MAV_FRAME_GLOBAL_RELATIVE_ALT | F::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
            Some(Alt::RelativeHome)
        }
        F::MAV_FRAME_GLOBAL_TERRAIN_ALT | F::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => Some(Alt::Terrain),
        _ => None,
    }
}

fn invalid(seq: u16, what: impl Into<String>, result: mav::MavMissionResult) -> ItemError {
    ItemError::InvalidParam {
        seq,
        what: what.into(),
        result,
    }
}

/// The ENU position of an item (x, y optional for TAKEOFF/LAND: `None` when unset).
fn position(it: &MissionItem, ctx: &ItemContext) -> Result<[Option<f64>; 3], ItemError> {
    use mav::MavMissionResult as R;
    let kind = frame_kind(it.frame).ok_or(ItemError::UnsupportedFrame {
        seq: it.seq,
        frame: it.frame,
    })?;
    let z = it.z as f64;
    if !z.is_finite() {
        return Err(invalid(
            it.seq,
            "no altitude (QGroundControl leaves terrain-following items without one when it \
             has no terrain data): give it an altitude above home or AMSL",
            R::MAV_MISSION_INVALID_PARAM7,
        ));
    }
    let xy_set = it.x.is_finite() && it.y.is_finite();
    Ok(match kind {
        Alt::LocalNed => {
            let p = ned_to_enu(&Ned(Vector3::new(
                if xy_set { it.x } else { 0.0 },
                if xy_set { it.y } else { 0.0 },
                z,
            )));
            [xy_set.then_some(p.x), xy_set.then_some(p.y), Some(p.z)]
        }
        Alt::LocalEnu => [xy_set.then_some(it.x), xy_set.then_some(it.y), Some(z)],
        Alt::Amsl | Alt::RelativeHome | Alt::Terrain => {
            let zz = match kind {
                Alt::Amsl => z - ctx.origin.alt,
                Alt::Terrain => ctx.world.bounds.min.z + z,
                _ => ctx.home.z + z,
            };
            // Global frames: (0, 0) means "not given" for TAKEOFF/LAND (QGC sends that).
            let given = xy_set && !(it.x == 0.0 && it.y == 0.0);
            if given && (it.x.abs() > 90.0 || it.y.abs() > 180.0) {
                return Err(invalid(
                    it.seq,
                    "latitude/longitude out of range",
                    R::MAV_MISSION_INVALID_PARAM5_X,
                ));
            }
            let p = geo::global_to_enu(
                &ctx.origin,
                &LatLonAlt {
                    lat: it.x,
                    lon: it.y,
                    alt: 0.0,
                },
            );
            [given.then_some(p.x), given.then_some(p.y), Some(zz)]
        }
    })
}

fn check_point(seq: u16, p: &Vector3<f64>, ctx: &ItemContext) -> Result<(), ItemError> {
    if !ctx.world.bounds.contains(p) {
        return Err(ItemError::OutOfBounds {
            seq,
            p: [p.x, p.y, p.z],
        });
    }
    let clearance = ctx.world.clearance(p);
    if clearance < ctx.inflation {
        return Err(ItemError::InBlock {
            seq,
            p: [p.x, p.y, p.z],
            clearance,
            required: ctx.inflation,
        });
    }
    Ok(())
}

/// A hold time in seconds (param 1): NaN or ≤ 0 is none.
fn seconds(p: f32) -> f64 {
    if p.is_finite() && p > 0.0 {
        p as f64
    } else {
        0.0
    }
}

/// A heading in degrees clockwise from north (a yaw param) → ENU yaw; NaN is "unchanged".
fn heading(deg: f32) -> Option<f64> {
    deg.is_finite()
        .then(|| qp_wire::frames::yaw_ned_to_enu((deg as f64).to_radians()))
}

/// Where a region of interest is: anywhere (it is looked at, not flown to), but a place.
fn roi_position(it: &MissionItem, ctx: &ItemContext) -> Result<Vector3<f64>, ItemError> {
    match position(it, ctx)? {
        [Some(x), Some(y), Some(z)] => Ok(Vector3::new(x, y, z)),
        _ => Err(invalid(
            it.seq,
            "region of interest without a position",
            mav::MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
        )),
    }
}

/// Check and convert a whole mission.
pub fn to_steps(items: &[MissionItem], ctx: &ItemContext) -> Result<Vec<MissionStep>, ItemError> {
    use mav::MavCmd as C;
    use mav::MavMissionResult as R;
    let mut out = Vec::with_capacity(items.len());
    for it in items {
        let item = match it.command {
            C::MAV_CMD_NAV_WAYPOINT => {
                let [x, y, z] = position(it, ctx)?;
                let (Some(x), Some(y), Some(z)) = (x, y, z) else {
                    return Err(invalid(
                        it.seq,
                        "waypoint without a position",
                        R::MAV_MISSION_INVALID_PARAM5_X,
                    ));
                };
                let p = Vector3::new(x, y, z);
                // ArduPilot's convention (MAVProxy, Mission Planner, WPL line 0): seq 0 is home.
                // Other autopilots don't store it, but accept it where it stands (within 0.1 m
                // of home; degE7 rounds to ~1 cm) so such missions upload and round-trip.
                if it.seq == 0 && (p - ctx.home).norm() <= 0.1 {
                    out.push(MissionStep {
                        seq: it.seq,
                        item: NavItem::Home { pos: p },
                    });
                    continue;
                }
                check_point(it.seq, &p, ctx)?;
                let radius = it.params[1];
                NavItem::Waypoint {
                    pos: p,
                    hold_s: seconds(it.params[0]),
                    acceptance: (radius.is_finite() && radius > 0.0).then_some(radius as f64),
                    yaw: heading(it.params[3]),
                }
            }
            C::MAV_CMD_NAV_LOITER_TIME | C::MAV_CMD_NAV_LOITER_UNLIM => {
                let [x, y, z] = position(it, ctx)?;
                let pos = match (x, y, z) {
                    (Some(x), Some(y), Some(z)) => {
                        let p = Vector3::new(x, y, z);
                        check_point(it.seq, &p, ctx)?;
                        Some(p)
                    }
                    // No position: loiter where the vehicle is (PX4 does the same).
                    _ => None,
                };
                let (time_s, yaw) = if it.command == C::MAV_CMD_NAV_LOITER_TIME {
                    let t = it.params[0];
                    if !(t.is_finite() && t >= 0.0) {
                        return Err(invalid(
                            it.seq,
                            format!("loiter time {t} s"),
                            R::MAV_MISSION_INVALID_PARAM1,
                        ));
                    }
                    (Some(t as f64), None)
                } else {
                    (None, heading(it.params[3]))
                };
                NavItem::Loiter { pos, time_s, yaw }
            }
            C::MAV_CMD_NAV_DELAY => {
                let t = it.params[0];
                if !(t.is_finite() && t >= 0.0) {
                    return Err(invalid(
                        it.seq,
                        format!(
                            "delay {t} s: only a delay in seconds is supported, not one until \
                             a time of day"
                        ),
                        R::MAV_MISSION_INVALID_PARAM1,
                    ));
                }
                NavItem::Delay { s: t as f64 }
            }
            C::MAV_CMD_DO_JUMP => {
                let (target, repeat) = (it.params[0], it.params[1]);
                let whole =
                    |v: f32, max: f32| v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v <= max;
                if !whole(target, (items.len().max(1) - 1) as f32) {
                    return Err(invalid(
                        it.seq,
                        format!("DO_JUMP to item {target}, which is not in the mission"),
                        R::MAV_MISSION_INVALID_PARAM1,
                    ));
                }
                if !whole(repeat, u16::MAX as f32) {
                    return Err(invalid(
                        it.seq,
                        format!(
                            "DO_JUMP repeat count {repeat}: a whole number ≥ 0 (an endless loop \
                             cannot be planned)"
                        ),
                        R::MAV_MISSION_INVALID_PARAM2,
                    ));
                }
                NavItem::Jump {
                    target: target as u16,
                    repeat: repeat as u16,
                }
            }
            C::MAV_CMD_DO_SET_ROI_LOCATION => NavItem::Roi {
                at: Some(roi_position(it, ctx)?),
            },
            C::MAV_CMD_DO_SET_ROI_NONE => NavItem::Roi { at: None },
            // The deprecated DO_SET_ROI: mode 0 (none) and 3 (a location) are the ones a
            // multicopter without a gimbal can follow.
            C::MAV_CMD_DO_SET_ROI => match it.params[0] {
                0.0 => NavItem::Roi { at: None },
                3.0 => NavItem::Roi {
                    at: Some(roi_position(it, ctx)?),
                },
                m => {
                    return Err(invalid(
                        it.seq,
                        format!("DO_SET_ROI mode {m}: only 0 (none) and 3 (location)"),
                        R::MAV_MISSION_INVALID_PARAM1,
                    ))
                }
            },
            C::MAV_CMD_CONDITION_YAW => {
                let [angle, rate, dir, rel] = it.params;
                if !angle.is_finite() {
                    return Err(invalid(
                        it.seq,
                        "heading is not finite",
                        R::MAV_MISSION_INVALID_PARAM1,
                    ));
                }
                let relative = rel == 1.0;
                let yaw = if relative {
                    // Clockwise (direction 1, or 0: PX4's default) is negative in ENU.
                    let ccw = if dir == -1.0 { 1.0 } else { -1.0 };
                    ccw * (angle as f64).to_radians()
                } else {
                    qp_wire::frames::yaw_ned_to_enu((angle as f64).to_radians())
                };
                NavItem::Yaw {
                    yaw,
                    relative,
                    rate: (rate.is_finite() && rate > 0.0).then_some((rate as f64).to_radians()),
                }
            }
            C::MAV_CMD_NAV_TAKEOFF => {
                let [_, _, z] = position(it, ctx)?;
                let z = z.expect("altitude checked");
                let bounds = &ctx.world.bounds;
                if !(z > bounds.min.z + ctx.inflation && z < bounds.max.z - ctx.inflation) {
                    return Err(invalid(
                        it.seq,
                        format!("takeoff altitude {z:.2} m (map z) is out of the flyable range"),
                        R::MAV_MISSION_INVALID_PARAM7,
                    ));
                }
                NavItem::Takeoff { z: Some(z) }
            }
            C::MAV_CMD_NAV_LAND => {
                let [x, y, _] = position(it, ctx)?;
                match (x, y) {
                    (Some(x), Some(y)) => {
                        let p = Vector3::new(x, y, ctx.home.z);
                        if !ctx
                            .world
                            .bounds
                            .contains(&Vector3::new(x, y, ctx.world.bounds.min.z))
                        {
                            return Err(ItemError::OutOfBounds {
                                seq: it.seq,
                                p: [p.x, p.y, p.z],
                            });
                        }
                        NavItem::Land { xy: Some([x, y]) }
                    }
                    _ => NavItem::Land { xy: None },
                }
            }
            C::MAV_CMD_NAV_RETURN_TO_LAUNCH => NavItem::ReturnToLaunch,
            C::MAV_CMD_DO_CHANGE_SPEED => {
                let v = it.params[1];
                let speed = if v.is_finite() && v > 0.0 {
                    v as f64
                } else if v == -1.0 || v == 0.0 {
                    ctx.default_speed
                } else {
                    return Err(invalid(
                        it.seq,
                        format!("speed {v}"),
                        R::MAV_MISSION_INVALID_PARAM2,
                    ));
                };
                NavItem::ChangeSpeed { speed }
            }
            command => {
                return Err(ItemError::UnsupportedCommand {
                    seq: it.seq,
                    command,
                })
            }
        };
        out.push(MissionStep { seq: it.seq, item });
    }
    Ok(out)
}

/// Navigator steps → items in `MAV_FRAME_LOCAL_NED` (the onboard mission from a mission file,
/// as a GCS downloads it). `land_xy` is where a LAND without a position lands (the goal).
pub fn steps_to_items(steps: &[MissionStep], land_xy: [f64; 2]) -> Vec<MissionItem> {
    use mav::MavCmd as C;
    use qp_wire::frames::enu_to_ned;
    let ned = mav::MavFrame::MAV_FRAME_LOCAL_NED;
    let mission = mav::MavFrame::MAV_FRAME_MISSION;
    // An ENU yaw → degrees clockwise from north; none → NaN ("unchanged").
    let compass = |yaw: Option<f64>| {
        yaw.map_or(f32::NAN, |y| {
            qp_wire::frames::yaw_enu_to_ned(y)
                .to_degrees()
                .rem_euclid(360.0) as f32
        })
    };
    steps
        .iter()
        .map(|s| {
            let (frame, command, params, p) = match s.item {
                NavItem::Takeoff { z } => (
                    ned,
                    C::MAV_CMD_NAV_TAKEOFF,
                    [0.0; 4],
                    Vector3::new(f64::NAN, f64::NAN, z.unwrap_or(1.0)),
                ),
                NavItem::Waypoint {
                    pos,
                    hold_s,
                    acceptance,
                    yaw,
                } => (
                    ned,
                    C::MAV_CMD_NAV_WAYPOINT,
                    [
                        hold_s as f32,
                        acceptance.unwrap_or(0.0) as f32,
                        0.0,
                        compass(yaw),
                    ],
                    pos,
                ),
                NavItem::Loiter { pos, time_s, yaw } => {
                    let p = pos.unwrap_or(Vector3::new(f64::NAN, f64::NAN, f64::NAN));
                    match time_s {
                        Some(t) => (
                            ned,
                            C::MAV_CMD_NAV_LOITER_TIME,
                            [t as f32, 0.0, 0.0, 0.0],
                            p,
                        ),
                        None => (
                            ned,
                            C::MAV_CMD_NAV_LOITER_UNLIM,
                            [0.0, 0.0, 0.0, compass(yaw)],
                            p,
                        ),
                    }
                }
                NavItem::Delay { s } => (
                    mission,
                    C::MAV_CMD_NAV_DELAY,
                    [s as f32, -1.0, -1.0, -1.0],
                    Vector3::zeros(),
                ),
                NavItem::Jump { target, repeat } => (
                    mission,
                    C::MAV_CMD_DO_JUMP,
                    [target as f32, repeat as f32, 0.0, 0.0],
                    Vector3::zeros(),
                ),
                NavItem::Roi { at: Some(p) } => (ned, C::MAV_CMD_DO_SET_ROI_LOCATION, [0.0; 4], p),
                NavItem::Roi { at: None } => (
                    mission,
                    C::MAV_CMD_DO_SET_ROI_NONE,
                    [0.0; 4],
                    Vector3::zeros(),
                ),
                NavItem::Yaw {
                    yaw,
                    relative,
                    rate,
                } => {
                    let rate = rate.map_or(0.0, f64::to_degrees) as f32;
                    let p = if relative {
                        [
                            yaw.abs().to_degrees() as f32,
                            rate,
                            if yaw > 0.0 { -1.0 } else { 1.0 },
                            1.0,
                        ]
                    } else {
                        let deg = qp_wire::frames::yaw_enu_to_ned(yaw)
                            .to_degrees()
                            .rem_euclid(360.0);
                        [deg as f32, rate, 0.0, 0.0]
                    };
                    (mission, C::MAV_CMD_CONDITION_YAW, p, Vector3::zeros())
                }
                NavItem::Home { pos } => {
                    (ned, C::MAV_CMD_NAV_WAYPOINT, [0.0, 0.0, 0.0, f32::NAN], pos)
                }
                NavItem::Land { xy } => {
                    let [x, y] = xy.unwrap_or(land_xy);
                    (
                        ned,
                        C::MAV_CMD_NAV_LAND,
                        [0.0, 0.0, 0.0, f32::NAN],
                        Vector3::new(x, y, 0.0),
                    )
                }
                NavItem::ReturnToLaunch => (
                    mav::MavFrame::MAV_FRAME_MISSION,
                    C::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                    [0.0; 4],
                    Vector3::zeros(),
                ),
                NavItem::ChangeSpeed { speed } => (
                    mav::MavFrame::MAV_FRAME_MISSION,
                    C::MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, speed as f32, -1.0, 0.0],
                    Vector3::zeros(),
                ),
            };
            let (x, y, z) = if frame == ned {
                let n = enu_to_ned(&p).0;
                // Takeoff has no horizontal position: keep x/y at 0 on the wire.
                let (x, y) = if n.x.is_finite() && n.y.is_finite() {
                    (n.x, n.y)
                } else {
                    (0.0, 0.0)
                };
                (x, y, if n.z.is_finite() { n.z as f32 } else { 0.0 })
            } else {
                (0.0, 0.0, 0.0)
            };
            MissionItem {
                seq: s.seq,
                frame,
                command,
                current: s.seq == 0,
                autocontinue: true,
                params,
                x,
                y,
                z,
            }
        })
        .collect()
}

/// A rally-point upload (`MAV_MISSION_TYPE_RALLY`: `MAV_CMD_NAV_RALLY_POINT` items) as points
/// in the map frame, checked as a waypoint is: a position in a supported frame (converted as a
/// mission item's), inside the map bounds and clear of every known block by the inflation.
pub fn rally_from_items(
    items: &[MissionItem],
    ctx: &ItemContext,
) -> Result<Vec<Vector3<f64>>, ItemError> {
    use mav::MavMissionResult as R;
    items
        .iter()
        .map(|it| {
            if it.command != mav::MavCmd::MAV_CMD_NAV_RALLY_POINT {
                return Err(ItemError::UnsupportedCommand {
                    seq: it.seq,
                    command: it.command,
                });
            }
            let [Some(x), Some(y), Some(z)] = position(it, ctx)? else {
                return Err(invalid(
                    it.seq,
                    "rally point without a position",
                    R::MAV_MISSION_INVALID_PARAM5_X,
                ));
            };
            let p = Vector3::new(x, y, z);
            check_point(it.seq, &p, ctx)?;
            Ok(p)
        })
        .collect()
}

/// A fence upload (`MAV_MISSION_TYPE_FENCE` items) as zones in the map frame, checked: each
/// polygon is `param1` consecutive vertex items of one kind with the same count, forming a
/// simple polygon ([`crate::fence::Zone::new`]); each circle has a positive radius. Positions
/// convert as a mission item's do (local NED through `qp_wire::frames`, global through the
/// mission's origin, [`crate::geo`]); the altitude is not used (zones are floor to ceiling).
pub fn fence_from_items(items: &[MissionItem], ctx: &ItemContext) -> Result<Fence, ItemError> {
    use mav::MavCmd as C;
    use mav::MavMissionResult as R;
    let xy = |it: &MissionItem| -> Result<[f64; 2], ItemError> {
        let flat = MissionItem { z: 0.0, ..*it };
        match position(&flat, ctx)? {
            [Some(x), Some(y), _] if x.is_finite() && y.is_finite() => Ok([x, y]),
            _ => Err(invalid(
                it.seq,
                "fence item without a position",
                R::MAV_MISSION_INVALID_PARAM5_X,
            )),
        }
    };
    let zone_error = |seq: u16, e: ZoneError| {
        let result = match e {
            ZoneError::TooFewVertices(_) | ZoneError::BadRadius(_) => R::MAV_MISSION_INVALID_PARAM1,
            ZoneError::NotFinite(_) | ZoneError::CentreNotFinite => R::MAV_MISSION_INVALID_PARAM5_X,
            _ => R::MAV_MISSION_INVALID,
        };
        invalid(seq, format!("fence zone starting here: {e}"), result)
    };
    let mut zones = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let it = &items[i];
        let kind = match it.command {
            C::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            | C::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION => ZoneKind::Inclusion,
            C::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
            | C::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => ZoneKind::Exclusion,
            C::MAV_CMD_NAV_FENCE_RETURN_POINT => {
                // Where ArduPilot returns to after a breach: not a zone.
                i += 1;
                continue;
            }
            command => {
                return Err(ItemError::UnsupportedCommand {
                    seq: it.seq,
                    command,
                })
            }
        };
        let circle = matches!(
            it.command,
            C::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION | C::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        );
        if circle {
            let zone = Zone::new(
                kind,
                Shape::Circle {
                    center: xy(it)?,
                    radius: it.params[0] as f64,
                },
            )
            .map_err(|e| zone_error(it.seq, e))?;
            zones.push(zone);
            i += 1;
            continue;
        }
        let count = it.params[0];
        if !(count.is_finite() && count >= 1.0 && count.fract() == 0.0) {
            return Err(invalid(
                it.seq,
                format!("polygon vertex count {count} is not a whole number"),
                R::MAV_MISSION_INVALID_PARAM1,
            ));
        }
        let n = count as usize;
        let mut vertices = Vec::with_capacity(n.min(items.len()));
        for k in 0..n {
            let Some(v) = items.get(i + k) else {
                return Err(invalid(
                    it.seq,
                    format!(
                        "the polygon of {n} vertices starting here ends after {k}: vertices \
                         must be consecutive"
                    ),
                    R::MAV_MISSION_INVALID_PARAM1,
                ));
            };
            if v.command != it.command || v.params[0] != count {
                return Err(invalid(
                    v.seq,
                    format!(
                        "polygon at item {}: vertex {k} differs in kind or count; its {n} \
                         vertices must be consecutive with one count",
                        it.seq
                    ),
                    R::MAV_MISSION_INVALID_PARAM1,
                ));
            }
            vertices.push(xy(v)?);
        }
        let zone = Zone::new(kind, Shape::Polygon(vertices)).map_err(|e| zone_error(it.seq, e))?;
        zones.push(zone);
        i += n;
    }
    Ok(Fence { zones })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Aabb;

    fn ctx() -> ItemContext {
        ItemContext {
            world: World {
                bounds: Aabb::from_extents([0.0, 10.0, 0.0, 10.0, 0.0, 3.0]),
                blocks: vec![Aabb::from_extents([4.0, 5.0, 0.0, 10.0, 0.0, 3.0])],
            },
            origin: GeoOrigin::default(),
            home: Vector3::new(1.0, 5.0, 0.0),
            inflation: 0.35,
            default_speed: 1.0,
        }
    }

    fn item(
        seq: u16,
        frame: mav::MavFrame,
        cmd: mav::MavCmd,
        x: f64,
        y: f64,
        z: f32,
    ) -> MissionItem {
        MissionItem {
            seq,
            frame,
            command: cmd,
            current: seq == 0,
            autocontinue: true,
            params: [0.0; 4],
            x,
            y,
            z,
        }
    }

    #[test]
    fn local_ned_and_global_agree() {
        let ctx = ctx();
        let enu = Vector3::new(2.0, 3.0, 1.5);
        let global = geo::enu_to_global(&ctx.origin, &enu);
        let wp = mav::MavCmd::MAV_CMD_NAV_WAYPOINT;
        let items = [
            item(0, mav::MavFrame::MAV_FRAME_LOCAL_NED, wp, 3.0, 2.0, -1.5),
            item(
                1,
                mav::MavFrame::MAV_FRAME_GLOBAL,
                wp,
                global.lat,
                global.lon,
                global.alt as f32,
            ),
            item(
                2,
                mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                wp,
                global.lat,
                global.lon,
                1.5,
            ),
            item(3, mav::MavFrame::MAV_FRAME_LOCAL_ENU, wp, 2.0, 3.0, 1.5),
        ];
        let steps = to_steps(&items, &ctx).unwrap();
        for s in steps {
            let NavItem::Waypoint { pos, .. } = s.item else {
                panic!()
            };
            assert!((pos - enu).norm() < 1e-6, "{s:?}");
        }
    }

    #[test]
    fn errors_map_to_mission_results() {
        use mav::MavMissionResult as R;
        let ctx = ctx();
        let wp = mav::MavCmd::MAV_CMD_NAV_WAYPOINT;
        let ned = mav::MavFrame::MAV_FRAME_LOCAL_NED;
        // Inside the block (x 4..5 east = NED y).
        let e = to_steps(&[item(0, ned, wp, 5.0, 4.5, -1.5)], &ctx).unwrap_err();
        assert_eq!(e.result(), R::MAV_MISSION_DENIED);
        assert_eq!(e.seq(), 0);
        // Outside the bounds.
        let e = to_steps(&[item(3, ned, wp, 5.0, 20.0, -1.5)], &ctx).unwrap_err();
        assert!(matches!(e, ItemError::OutOfBounds { seq: 3, .. }));
        // Unsupported frame and command.
        let e = to_steps(
            &[item(
                0,
                mav::MavFrame::MAV_FRAME_BODY_FRD,
                wp,
                1.0,
                1.0,
                -1.0,
            )],
            &ctx,
        )
        .unwrap_err();
        assert_eq!(e.result(), R::MAV_MISSION_UNSUPPORTED_FRAME);
        let e = to_steps(
            &[item(
                0,
                ned,
                mav::MavCmd::MAV_CMD_DO_SET_SERVO,
                0.0,
                0.0,
                0.0,
            )],
            &ctx,
        )
        .unwrap_err();
        assert_eq!(e.result(), R::MAV_MISSION_UNSUPPORTED);
        // Takeoff above the ceiling.
        let e = to_steps(
            &[item(
                0,
                ned,
                mav::MavCmd::MAV_CMD_NAV_TAKEOFF,
                0.0,
                0.0,
                -5.0,
            )],
            &ctx,
        )
        .unwrap_err();
        assert_eq!(e.result(), R::MAV_MISSION_INVALID_PARAM7);
    }

    #[test]
    fn takeoff_land_rtl_speed() {
        let ctx = ctx();
        let rel = mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
        let mut speed = item(
            2,
            mav::MavFrame::MAV_FRAME_MISSION,
            mav::MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            0.0,
            0.0,
            0.0,
        );
        speed.params[1] = 0.7;
        let items = [
            item(0, rel, mav::MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 1.2),
            item(1, rel, mav::MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0),
            speed,
            item(
                3,
                rel,
                mav::MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                0.0,
                0.0,
                0.0,
            ),
        ];
        let s = to_steps(&items, &ctx).unwrap();
        assert_eq!(
            s[0].item,
            NavItem::Takeoff {
                z: Some(1.2f32 as f64)
            }
        );
        assert_eq!(s[1].item, NavItem::Land { xy: None });
        assert_eq!(
            s[2].item,
            NavItem::ChangeSpeed {
                speed: 0.7f32 as f64
            }
        );
        assert_eq!(s[3].item, NavItem::ReturnToLaunch);
    }

    #[test]
    fn seq_0_on_home_is_the_home_slot_not_a_waypoint() {
        use mav::MavCmd as C;
        use mav::MavFrame as F;
        // LOCAL_NED: x north = y_enu 5, y east = x_enu 1, z down 0 → home (1, 5, 0).
        let home = item(
            0,
            F::MAV_FRAME_LOCAL_NED,
            C::MAV_CMD_NAV_WAYPOINT,
            5.0,
            1.0,
            0.0,
        );
        let wp = item(
            1,
            F::MAV_FRAME_LOCAL_NED,
            C::MAV_CMD_NAV_WAYPOINT,
            5.0,
            2.0,
            -1.5,
        );
        let steps = to_steps(&[home, wp], &ctx()).unwrap();
        assert!(matches!(steps[0].item, NavItem::Home { .. }), "{steps:?}");
        assert!(matches!(steps[1].item, NavItem::Waypoint { .. }));
        // Elsewhere, a seq-0 waypoint on the floor is still refused (no clearance).
        let floor = item(
            0,
            F::MAV_FRAME_LOCAL_NED,
            C::MAV_CMD_NAV_WAYPOINT,
            5.0,
            2.0,
            0.0,
        );
        assert!(to_steps(&[floor], &ctx()).is_err());
    }

    /// Every mission command a multicopter plan holds decodes to what the navigator flies, and
    /// a mission of them written back as items (a download) reads back the same.
    #[test]
    fn plan_commands_decode_and_round_trip() {
        use mav::MavCmd as C;
        use mav::MavFrame as F;
        let ctx = ctx();
        let rel = F::MAV_FRAME_GLOBAL_RELATIVE_ALT;
        let g = geo::enu_to_global(&ctx.origin, &Vector3::new(2.0, 3.0, 0.0));
        let with = |seq, frame, cmd, params: [f32; 4], z: f32| MissionItem {
            params,
            ..item(seq, frame, cmd, g.lat, g.lon, z)
        };
        let items = [
            with(0, rel, C::MAV_CMD_NAV_TAKEOFF, [0.0; 4], 1.5),
            // Hold 2 s, acceptance 0.4 m, yaw 90° (east: ENU 0).
            with(1, rel, C::MAV_CMD_NAV_WAYPOINT, [2.0, 0.4, 0.0, 90.0], 1.5),
            with(
                2,
                rel,
                C::MAV_CMD_NAV_LOITER_TIME,
                [5.0, 0.0, 50.0, 0.0],
                1.2,
            ),
            with(
                3,
                F::MAV_FRAME_MISSION,
                C::MAV_CMD_NAV_DELAY,
                [3.0, -1.0, -1.0, -1.0],
                0.0,
            ),
            with(
                4,
                F::MAV_FRAME_MISSION,
                C::MAV_CMD_DO_JUMP,
                [1.0, 2.0, 0.0, 0.0],
                0.0,
            ),
            with(5, rel, C::MAV_CMD_DO_SET_ROI_LOCATION, [0.0; 4], 0.0),
            with(
                6,
                F::MAV_FRAME_MISSION,
                C::MAV_CMD_DO_SET_ROI_NONE,
                [0.0; 4],
                0.0,
            ),
            // Turn 30° clockwise at 20°/s, relative.
            with(
                7,
                F::MAV_FRAME_MISSION,
                C::MAV_CMD_CONDITION_YAW,
                [30.0, 20.0, 1.0, 1.0],
                0.0,
            ),
            // Terrain-relative: above the map's floor (z = 0 here).
            with(
                8,
                F::MAV_FRAME_GLOBAL_TERRAIN_ALT,
                C::MAV_CMD_NAV_LOITER_UNLIM,
                [0.0, 0.0, 0.0, f32::NAN],
                2.0,
            ),
        ];
        let steps = to_steps(&items, &ctx).unwrap();
        let p = |z: f64| Vector3::new(2.0, 3.0, z);
        let close = |a: &Vector3<f64>, b: &Vector3<f64>| (a - b).norm() < 1e-3;
        match steps[1].item {
            NavItem::Waypoint {
                pos,
                hold_s,
                acceptance,
                yaw,
            } => {
                assert!(close(&pos, &p(1.5)));
                assert_eq!((hold_s, acceptance), (2.0, Some(0.4f32 as f64)));
                assert!(
                    yaw.unwrap().abs() < 1e-9,
                    "90° from north is ENU 0: {yaw:?}"
                );
            }
            ref other => panic!("{other:?}"),
        }
        assert!(
            matches!(steps[2].item, NavItem::Loiter { pos: Some(q), time_s: Some(t), yaw: None } if close(&q, &p(1.2)) && t == 5.0)
        );
        assert_eq!(steps[3].item, NavItem::Delay { s: 3.0 });
        assert_eq!(
            steps[4].item,
            NavItem::Jump {
                target: 1,
                repeat: 2
            }
        );
        assert!(matches!(steps[5].item, NavItem::Roi { at: Some(q) } if close(&q, &p(0.0))));
        assert_eq!(steps[6].item, NavItem::Roi { at: None });
        match steps[7].item {
            NavItem::Yaw {
                yaw,
                relative: true,
                rate: Some(r),
            } => {
                assert!(
                    (yaw + 30f64.to_radians()).abs() < 1e-9,
                    "clockwise is negative: {yaw}"
                );
                assert!((r - 20f64.to_radians()).abs() < 1e-9);
            }
            ref other => panic!("{other:?}"),
        }
        assert!(
            matches!(steps[8].item, NavItem::Loiter { pos: Some(q), time_s: None, yaw: None } if close(&q, &p(2.0)))
        );
        // Written back (as the onboard mission of a file is) and read again: the same.
        let again = to_steps(&steps_to_items(&steps, [0.0, 0.0]), &ctx).unwrap();
        for (a, b) in steps.iter().zip(&again) {
            let same = match (a.item, b.item) {
                (
                    NavItem::Waypoint {
                        pos: p1, yaw: y1, ..
                    },
                    NavItem::Waypoint {
                        pos: p2, yaw: y2, ..
                    },
                ) => close(&p1, &p2) && (y1.unwrap() - y2.unwrap()).abs() < 1e-6,
                (NavItem::Loiter { pos: Some(p1), .. }, NavItem::Loiter { pos: Some(p2), .. }) => {
                    close(&p1, &p2)
                }
                (NavItem::Roi { at: Some(p1) }, NavItem::Roi { at: Some(p2) }) => close(&p1, &p2),
                (NavItem::Yaw { yaw: y1, .. }, NavItem::Yaw { yaw: y2, .. }) => {
                    (y1 - y2).abs() < 1e-6
                }
                (x, y) => x == y,
            };
            assert!(same, "{a:?} → {b:?}");
        }
        // What no multicopter plan can fly is refused, naming the item.
        let endless = with(
            0,
            F::MAV_FRAME_MISSION,
            C::MAV_CMD_DO_JUMP,
            [0.0, -1.0, 0.0, 0.0],
            0.0,
        );
        assert!(matches!(
            to_steps(&[endless], &ctx),
            Err(ItemError::InvalidParam { seq: 0, .. })
        ));
        let clock = with(
            3,
            F::MAV_FRAME_MISSION,
            C::MAV_CMD_NAV_DELAY,
            [-1.0, 12.0, 0.0, 0.0],
            0.0,
        );
        let e = to_steps(&[clock], &ctx).unwrap_err();
        assert!(e.to_string().contains("time of day"), "{e}");
        let mut no_alt = items[1];
        no_alt.z = f32::NAN;
        let e = to_steps(&[no_alt], &ctx).unwrap_err();
        assert_eq!(
            (e.seq(), e.result()),
            (1, mav::MavMissionResult::MAV_MISSION_INVALID_PARAM7)
        );
        assert!(e.to_string().contains("no altitude"), "{e}");
    }
}
