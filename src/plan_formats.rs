//! The mission files a GCS user has — QGroundControl `.plan` JSON and `QGC WPL 110` text — and
//! the mapping between a quadpilot [`Mission`] (ENU metres) and MAVLink mission items (WGS84)
//! through the mission's [`GeoOrigin`] (DESIGN §2, §4). Lat/lon go through [`crate::geo`], the
//! one geodesy (PX4's projection), so a file and the same positions uploaded as
//! `MISSION_ITEM_INT` decode to the same local points; `MAV_FRAME_LOCAL_NED` through
//! `qp_wire::frames`.
//!
//! # Export
//! A mission becomes `NAV_TAKEOFF` to the start (at the start's altitude), `NAV_WAYPOINT` for
//! every waypoint and the goal, and optionally `NAV_LAND` at the surface below the goal. Items use
//! `MAV_FRAME_GLOBAL` (altitude above the origin's datum: `alt = origin.alt + z`), which needs no
//! agreement about where home is; `plannedHomePosition` (`.plan`) and line 0 (WPL, the home line
//! that QGC and Mission Planner write) are the surface below the start, where `serve` puts home.
//!
//! # Import
//! [`parse_plan`] and [`parse_wpl`] produce [`MissionItem`]s ready for upload, in the file's own
//! frames. Items whose command quadpilot does not fly, whose frame it does not support, or that
//! are not `SimpleItem`s are rejected, naming the item (`.plan`) or line (WPL). `null` params in
//! a `.plan` (QGC writes them for "unset", e.g. yaw) are NaN. In a WPL file line 0 is the home
//! position (the QGC / Mission Planner convention) and is not uploaded; relative-altitude items
//! are relative to it, as they are to `plannedHomePosition` in a `.plan`. [`item_positions`]
//! maps items back to ENU positions.
//!
//! A `.plan`'s `geoFence` (version 2: `polygons` of `{"inclusion", "polygon": [[lat, lon], …],
//! "version": 1}`, `circles` of `{"inclusion", "circle": {"center": [lat, lon], "radius"},
//! "version": 1}`, optional `breachReturn` [lat, lon, alt]) and `rallyPoints` (version 2:
//! `points` of [lat, lon, alt]) become the `MAV_MISSION_TYPE_FENCE` and `_RALLY` items QGC
//! sends for them (its GeoFenceManager / RallyPointManager): a polygon's vertices in order as
//! `NAV_FENCE_POLYGON_VERTEX_INCLUSION`/`_EXCLUSION` with the vertex count in param 1, then each
//! circle as `NAV_FENCE_CIRCLE_INCLUSION`/`_EXCLUSION` with the radius in param 1, all in
//! `MAV_FRAME_GLOBAL` (altitude 0, unused), then the breach return point as
//! `NAV_FENCE_RETURN_POINT` in `MAV_FRAME_GLOBAL_RELATIVE_ALT`; each rally point as
//! `NAV_RALLY_POINT` in `MAV_FRAME_GLOBAL_RELATIVE_ALT`. A missing section is empty. Where QGC
//! silently ignores a section of another version (its version 1 fences), quadpilot refuses the
//! file instead, naming the section: nothing in the file is dropped unsaid.

// MAV_FRAME_GLOBAL_INT and friends are superseded in common.xml but are what files carry.
#![allow(deprecated)]

use crate::gcs::mission_service::{MissionItem, SUPPORTED_COMMANDS, SUPPORTED_FRAMES};
use crate::geo::{enu_to_global, global_to_enu, GeoOrigin, LatLonAlt};
use crate::mission::Mission;
use mavlink::dialects::common::{MavCmd, MavFrame, MISSION_ITEM_INT_DATA};
use mavlink::{MavlinkVersion, MessageData};
use nalgebra::Vector3;
use qp_wire::frames::{ned_to_enu, Ned};
use serde_json::{json, Value};
use std::path::Path;

/// What is wrong with a plan file, and where (`mission.items[3]`, `line 5`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {location}: {problem}")]
pub struct PlanError {
    pub file: String,
    pub location: String,
    pub problem: String,
}

/// A plan read from a file: the mission items (seq 0..) and the home position if the file
/// gives one (`plannedHomePosition`, WPL line 0).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanFile {
    pub home: Option<LatLonAlt>,
    pub items: Vec<MissionItem>,
    /// Items of a `.plan` in QGroundControl's "calculated above terrain" altitude mode that
    /// QGC saved without terrain data (no AMSL altitude: `z` is NaN): (index, the altitude
    /// above the terrain the user asked for). [`PlanFile::resolve_terrain`] fills them in.
    pub above_terrain: Vec<(usize, f64)>,
    /// A `.plan`'s geofence as `MAV_MISSION_TYPE_FENCE` items (seq 0..; module docs).
    pub fence: Vec<MissionItem>,
    /// A `.plan`'s rally points as `MAV_MISSION_TYPE_RALLY` items (seq 0..).
    pub rally: Vec<MissionItem>,
}

impl PlanFile {
    /// Give the items left without an altitude by QGroundControl's terrain mode the AMSL
    /// altitude QGC would have computed over flat terrain at `terrain_amsl` m: terrain + the
    /// altitude asked for (QGC's AltitudeModeCalcAboveTerrain, sent in MAV_FRAME_GLOBAL).
    pub fn resolve_terrain(&mut self, terrain_amsl: f64) {
        for &(i, above) in &self.above_terrain {
            let it = &mut self.items[i];
            it.frame = MavFrame::MAV_FRAME_GLOBAL;
            it.z = (terrain_amsl + above) as f32;
        }
        self.above_terrain.clear();
    }
}

/// Export options.
#[derive(Debug, Clone, Copy, Default)]
pub struct ExportOptions {
    /// End with `NAV_LAND` at the surface below the goal.
    pub land: bool,
}

/// `p` lowered onto the surface below it (a block top or the floor: [`crate::world::World`]).
fn on_surface_below(m: &Mission, p: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(p.x, p.y, m.world.surface_below(p))
}

/// The home position `serve` uses: the surface below the start.
pub fn home_of(m: &Mission) -> LatLonAlt {
    enu_to_global(&m.origin, &on_surface_below(m, &m.start))
}

fn global_item(seq: u16, command: MavCmd, origin: &GeoOrigin, p: &Vector3<f64>) -> MissionItem {
    let LatLonAlt { lat, lon, alt } = enu_to_global(origin, p);
    MissionItem {
        seq,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        command,
        current: seq == 0,
        autocontinue: true,
        // Takeoff: pitch, -, -, yaw; waypoint: hold, acceptance radius, pass radius, yaw;
        // land: abort altitude, precision mode, -, yaw. Yaw NaN: the vehicle's choice.
        params: [0.0, 0.0, 0.0, f32::NAN],
        x: lat,
        y: lon,
        z: alt as f32,
    }
}

/// A mission's start/waypoints/goal as mission items (module docs: Export).
pub fn mission_to_items(m: &Mission, opts: &ExportOptions) -> Vec<MissionItem> {
    let mut items = vec![global_item(
        0,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        &m.origin,
        &m.start,
    )];
    for p in m.waypoints.iter().chain(std::iter::once(&m.goal)) {
        let seq = items.len() as u16;
        items.push(global_item(seq, MavCmd::MAV_CMD_NAV_WAYPOINT, &m.origin, p));
    }
    if opts.land {
        let seq = items.len() as u16;
        let ground = on_surface_below(m, &m.goal);
        items.push(global_item(
            seq,
            MavCmd::MAV_CMD_NAV_LAND,
            &m.origin,
            &ground,
        ));
    }
    items
}

/// ENU positions of the positional items (takeoff, waypoint, land), with their commands.
/// Relative-altitude frames are relative to `home_alt` (or the origin's altitude without one).
pub fn item_positions(
    items: &[MissionItem],
    origin: &GeoOrigin,
    home_alt: Option<f64>,
) -> Vec<(MavCmd, Vector3<f64>)> {
    use MavFrame::*;
    items
        .iter()
        .filter(|it| {
            matches!(
                it.command,
                MavCmd::MAV_CMD_NAV_TAKEOFF
                    | MavCmd::MAV_CMD_NAV_WAYPOINT
                    | MavCmd::MAV_CMD_NAV_LAND
            )
        })
        .filter_map(|it| {
            let global = |alt: f64| {
                global_to_enu(
                    origin,
                    &LatLonAlt {
                        lat: it.x,
                        lon: it.y,
                        alt,
                    },
                )
            };
            let p = match it.frame {
                MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT => global(it.z as f64),
                MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
                    global(home_alt.unwrap_or(origin.alt) + it.z as f64)
                }
                MAV_FRAME_LOCAL_NED => ned_to_enu(&Ned(Vector3::new(it.x, it.y, it.z as f64))),
                MAV_FRAME_LOCAL_ENU => Vector3::new(it.x, it.y, it.z as f64),
                _ => return None,
            };
            Some((it.command, p))
        })
        .collect()
}

// ----------------------------------------------------------------------------------------------
// QGroundControl .plan
// ----------------------------------------------------------------------------------------------

fn num_or_null(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

/// A mission as a QGroundControl `.plan` document.
pub fn to_plan(m: &Mission, opts: &ExportOptions) -> String {
    let items: Vec<Value> = mission_to_items(m, opts)
        .iter()
        .map(|it| {
            json!({
                "AMSLAltAboveTerrain": null,
                "Altitude": it.z as f64,
                // QGC's AltitudeMode: 2 = absolute (AMSL), matching MAV_FRAME_GLOBAL.
                "AltitudeMode": 2,
                "autoContinue": it.autocontinue,
                "command": it.command as u16,
                "doJumpId": it.seq + 1,
                "frame": it.frame as u8,
                "params": [
                    num_or_null(it.params[0] as f64),
                    num_or_null(it.params[1] as f64),
                    num_or_null(it.params[2] as f64),
                    num_or_null(it.params[3] as f64),
                    it.x,
                    it.y,
                    it.z as f64,
                ],
                "type": "SimpleItem",
            })
        })
        .collect();
    let home = home_of(m);
    let speed = m.max_speed.unwrap_or(1.0);
    let doc = json!({
        "fileType": "Plan",
        "version": 1,
        "groundStation": "quadpilot",
        "mission": {
            "version": 2,
            "firmwareType": 12,   // MAV_AUTOPILOT_PX4: quadpilot speaks PX4's dialect of modes
            "vehicleType": 2,     // MAV_TYPE_QUADROTOR
            "cruiseSpeed": speed,
            "hoverSpeed": speed,
            "plannedHomePosition": [home.lat, home.lon, home.alt],
            "items": items,
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    });
    let mut s = serde_json::to_string_pretty(&doc).unwrap_or_default();
    s.push('\n');
    s
}

/// Parse a QGroundControl `.plan` document; `file` names it in errors.
pub fn parse_plan(text: &str, file: &str) -> Result<PlanFile, PlanError> {
    let err = |location: &str, problem: String| PlanError {
        file: file.to_string(),
        location: location.to_string(),
        problem,
    };
    let doc: Value = serde_json::from_str(text).map_err(|e| {
        err(
            "(syntax)",
            format!(
                "not valid JSON at line {}, column {}: {e}",
                e.line(),
                e.column()
            ),
        )
    })?;
    match doc.get("fileType").and_then(Value::as_str) {
        Some("Plan") => {}
        Some(other) => {
            return Err(err(
                "fileType",
                format!("expected \"Plan\", got \"{other}\""),
            ))
        }
        None => return Err(err("fileType", "missing: not a QGroundControl plan".into())),
    }
    if let Some(v) = doc.get("version").and_then(Value::as_i64) {
        if v != 1 {
            return Err(err(
                "version",
                format!("plan file version {v} is not supported (1 is)"),
            ));
        }
    }
    let mission = doc
        .get("mission")
        .ok_or_else(|| err("mission", "missing".into()))?;
    let home = match mission.get("plannedHomePosition") {
        None | Some(Value::Null) => None,
        Some(v) => {
            let a = v.as_array().filter(|a| a.len() == 3).ok_or_else(|| {
                err(
                    "mission.plannedHomePosition",
                    "expected [lat, lon, alt]".into(),
                )
            })?;
            let n: Vec<f64> = a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect();
            if n.iter().any(|x| !x.is_finite()) {
                return Err(err(
                    "mission.plannedHomePosition",
                    "expected three numbers".into(),
                ));
            }
            Some(LatLonAlt {
                lat: n[0],
                lon: n[1],
                alt: n[2],
            })
        }
    };
    let raw = mission
        .get("items")
        .and_then(Value::as_array)
        .ok_or_else(|| err("mission.items", "missing or not an array".into()))?;
    let mut items = Vec::with_capacity(raw.len());
    let mut above_terrain = Vec::new();
    // QGC's DO_JUMP names its target by `doJumpId`; on the wire it is the target's seq.
    let mut jump_ids = std::collections::HashMap::new();
    for (i, v) in raw.iter().enumerate() {
        let loc = format!("mission.items[{i}]");
        let seq = items.len() as u16;
        let it = plan_item(v, seq).map_err(|p| err(&loc, p))?;
        if let Some(id) = v.get("doJumpId").and_then(Value::as_u64) {
            jump_ids.insert(id, seq);
        }
        // AltitudeMode 3 (calculated above terrain) with no AMSL altitude: QGC had no
        // terrain data.
        let calc_above_terrain = v.get("AltitudeMode").and_then(Value::as_u64) == Some(3);
        if calc_above_terrain && it.z.is_nan() {
            if let Some(a) = v.get("Altitude").and_then(Value::as_f64) {
                above_terrain.push((items.len(), a));
            }
        }
        items.push(it);
    }
    for (i, it) in items.iter_mut().enumerate() {
        if it.command == MavCmd::MAV_CMD_DO_JUMP {
            let id = it.params[0];
            let target = (id.is_finite() && id >= 0.0)
                .then(|| jump_ids.get(&(id as u64)))
                .flatten()
                .ok_or_else(|| {
                    err(
                        &format!("mission.items[{i}]"),
                        format!("DO_JUMP to doJumpId {id}, which no item has"),
                    )
                })?;
            it.params[0] = *target as f32;
        }
    }
    let fence = parse_geofence(doc.get("geoFence")).map_err(|(l, p)| err(&l, p))?;
    let rally = parse_rally(doc.get("rallyPoints")).map_err(|(l, p)| err(&l, p))?;
    Ok(PlanFile {
        home,
        items,
        above_terrain,
        fence,
        rally,
    })
}

/// A fence or rally item as QGC's GeoFenceManager / RallyPointManager builds it.
fn zone_item(
    seq: usize,
    command: MavCmd,
    frame: MavFrame,
    p1: f64,
    (lat, lon): (f64, f64),
    alt: f64,
) -> MissionItem {
    MissionItem {
        seq: seq as u16,
        frame,
        command,
        current: false,
        autocontinue: false,
        params: [p1 as f32, 0.0, 0.0, 0.0],
        x: lat,
        y: lon,
        z: alt as f32,
    }
}

type Located<T> = Result<T, (String, String)>;

/// `v` as an object at `loc`, with its `version` checked against `want` (what QGC accepts).
fn versioned<'a>(
    v: &'a Value,
    loc: &str,
    want: i64,
) -> Located<&'a serde_json::Map<String, Value>> {
    let o = v
        .as_object()
        .ok_or_else(|| (loc.to_string(), format!("expected an object, got {v}")))?;
    match o.get("version") {
        Some(x) if x.as_i64() == Some(want) => Ok(o),
        Some(x) => Err((
            format!("{loc}.version"),
            format!(
                "version {x} is not supported (QGroundControl's {want} is): re-save the plan \
                 with QGroundControl, or remove the section"
            ),
        )),
        None => Err((
            format!("{loc}.version"),
            format!("missing (QGroundControl writes {want})"),
        )),
    }
}

/// `o[key]` as an array, required.
fn array<'a>(o: &'a serde_json::Map<String, Value>, loc: &str, key: &str) -> Located<&'a [Value]> {
    match o.get(key) {
        Some(Value::Array(a)) => Ok(a),
        Some(x) => Err((
            format!("{loc}.{key}"),
            format!("expected an array, got {x}"),
        )),
        None => Err((format!("{loc}.{key}"), "missing".into())),
    }
}

/// `o["inclusion"]`, required (QGC's key; true keeps the vehicle inside).
fn inclusion(o: &serde_json::Map<String, Value>, loc: &str) -> Located<bool> {
    o.get("inclusion").and_then(Value::as_bool).ok_or_else(|| {
        (
            format!("{loc}.inclusion"),
            "missing or not true/false".into(),
        )
    })
}

/// `[lat, lon]` (or `[lat, lon, alt]` with `alt`) of finite numbers in range.
fn coordinate(v: &Value, loc: &str, with_alt: bool) -> Located<(f64, f64, f64)> {
    let want = if with_alt {
        "[lat, lon, alt]"
    } else {
        "[lat, lon]"
    };
    let a = v
        .as_array()
        .filter(|a| a.len() == 2 + usize::from(with_alt) || (!with_alt && a.len() == 3))
        .ok_or_else(|| (loc.to_string(), format!("expected {want}, got {v}")))?;
    let mut n = [0.0f64; 3];
    for (k, x) in a.iter().enumerate() {
        n[k] = x
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| (loc.to_string(), format!("{want}: {x} is not a number")))?;
    }
    if n[0].abs() > 90.0 || n[1].abs() > 180.0 {
        return Err((
            loc.to_string(),
            format!("latitude {} / longitude {} out of range", n[0], n[1]),
        ));
    }
    Ok((n[0], n[1], if with_alt { n[2] } else { 0.0 }))
}

/// A `.plan`'s `geoFence` as fence items (module docs); none without one.
fn parse_geofence(section: Option<&Value>) -> Located<Vec<MissionItem>> {
    use MavCmd::*;
    let Some(v) = section.filter(|v| !v.is_null()) else {
        return Ok(Vec::new());
    };
    let loc = "geoFence";
    let o = versioned(v, loc, 2)?;
    let mut items = Vec::new();
    for (i, p) in array(o, loc, "polygons")?.iter().enumerate() {
        let loc = format!("geoFence.polygons[{i}]");
        let po = versioned(p, &loc, 1)?;
        let command = if inclusion(po, &loc)? {
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        } else {
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        };
        let vertices = array(po, &loc, "polygon")?;
        if vertices.len() < 3 {
            return Err((
                format!("{loc}.polygon"),
                format!(
                    "a polygon needs at least 3 vertices, not {}",
                    vertices.len()
                ),
            ));
        }
        let n = vertices.len() as f64;
        for (k, vx) in vertices.iter().enumerate() {
            let (lat, lon, _) = coordinate(vx, &format!("{loc}.polygon[{k}]"), false)?;
            let seq = items.len();
            items.push(zone_item(
                seq,
                command,
                MavFrame::MAV_FRAME_GLOBAL,
                n,
                (lat, lon),
                0.0,
            ));
        }
    }
    for (i, c) in array(o, loc, "circles")?.iter().enumerate() {
        let loc = format!("geoFence.circles[{i}]");
        let co = versioned(c, &loc, 1)?;
        let command = if inclusion(co, &loc)? {
            MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
        } else {
            MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        };
        let circle = co.get("circle").and_then(Value::as_object).ok_or_else(|| {
            (
                format!("{loc}.circle"),
                "missing or not an object {\"center\": [lat, lon], \"radius\": m}".into(),
            )
        })?;
        let center = circle
            .get("center")
            .ok_or_else(|| (format!("{loc}.circle.center"), "missing".into()))?;
        let (lat, lon, _) = coordinate(center, &format!("{loc}.circle.center"), false)?;
        let radius = circle
            .get("radius")
            .and_then(Value::as_f64)
            .filter(|r| r.is_finite() && *r > 0.0)
            .ok_or_else(|| {
                (
                    format!("{loc}.circle.radius"),
                    format!(
                        "expected a positive number of metres, got {}",
                        circle.get("radius").unwrap_or(&Value::Null)
                    ),
                )
            })?;
        let seq = items.len();
        items.push(zone_item(
            seq,
            command,
            MavFrame::MAV_FRAME_GLOBAL,
            radius,
            (lat, lon),
            0.0,
        ));
    }
    if let Some(r) = o.get("breachReturn").filter(|r| !r.is_null()) {
        let (lat, lon, alt) = coordinate(r, "geoFence.breachReturn", true)?;
        let seq = items.len();
        items.push(zone_item(
            seq,
            MAV_CMD_NAV_FENCE_RETURN_POINT,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            0.0,
            (lat, lon),
            alt,
        ));
    }
    Ok(items)
}

/// A `.plan`'s `rallyPoints` as rally items (module docs); none without them.
fn parse_rally(section: Option<&Value>) -> Located<Vec<MissionItem>> {
    let Some(v) = section.filter(|v| !v.is_null()) else {
        return Ok(Vec::new());
    };
    let loc = "rallyPoints";
    let o = versioned(v, loc, 2)?;
    array(o, loc, "points")?
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (lat, lon, alt) = coordinate(p, &format!("rallyPoints.points[{i}]"), true)?;
            Ok(zone_item(
                i,
                MavCmd::MAV_CMD_NAV_RALLY_POINT,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                0.0,
                (lat, lon),
                alt,
            ))
        })
        .collect()
}

fn plan_item(v: &Value, seq: u16) -> Result<MissionItem, String> {
    let kind = v.get("type").and_then(Value::as_str).unwrap_or("(none)");
    if kind != "SimpleItem" {
        let what = v
            .get("complexItemType")
            .and_then(Value::as_str)
            .map(|c| format!(" ({c})"))
            .unwrap_or_default();
        return Err(format!(
            "item type \"{kind}\"{what} is not supported: only SimpleItem (re-save the \
             pattern as waypoints)"
        ));
    }
    let command = v
        .get("command")
        .and_then(Value::as_u64)
        .ok_or("missing \"command\" (a MAV_CMD number)")?;
    let frame = v
        .get("frame")
        .and_then(Value::as_u64)
        .ok_or("missing \"frame\" (a MAV_FRAME number)")?;
    let (command, frame) = decode_command_frame(command, frame)?;
    let params = v
        .get("params")
        .and_then(Value::as_array)
        .filter(|a| a.len() == 7)
        .ok_or("\"params\" must be an array of 7 numbers (null for unset)")?;
    let mut p = [f64::NAN; 7];
    for (k, x) in params.iter().enumerate() {
        p[k] = match x {
            Value::Null => f64::NAN,
            _ => x
                .as_f64()
                .ok_or_else(|| format!("params[{k}] is not a number: {x}"))?,
        };
    }
    let autocontinue = match v.get("autoContinue") {
        None => true,
        Some(b) => b
            .as_bool()
            .ok_or("\"autoContinue\" must be true or false")?,
    };
    Ok(MissionItem {
        seq,
        frame,
        command,
        current: seq == 0,
        autocontinue,
        params: [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32],
        x: p[4],
        y: p[5],
        z: p[6] as f32,
    })
}

// ----------------------------------------------------------------------------------------------
// QGC WPL 110
// ----------------------------------------------------------------------------------------------

fn wpl_num(x: f64) -> String {
    // Rust's shortest round-trip representation; NaN as QGC and MAVProxy read it.
    if x.is_nan() {
        "nan".into()
    } else {
        format!("{x}")
    }
}

fn wpl_line(index: usize, it: &MissionItem) -> String {
    format!(
        "{index}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}",
        u8::from(index == 0),
        it.frame as u8,
        it.command as u16,
        wpl_num(it.params[0] as f64),
        wpl_num(it.params[1] as f64),
        wpl_num(it.params[2] as f64),
        // MAVProxy and Mission Planner read numbers only: an unset yaw is 0 in WPL.
        wpl_num(if it.params[3].is_nan() {
            0.0
        } else {
            it.params[3] as f64
        }),
        wpl_num(it.x),
        wpl_num(it.y),
        wpl_num(it.z as f64),
        u8::from(it.autocontinue),
    )
}

/// A mission as `QGC WPL 110` text: line 0 the home position, then the items.
pub fn to_wpl(m: &Mission, opts: &ExportOptions) -> String {
    let LatLonAlt { lat, lon, alt } = home_of(m);
    let home = MissionItem {
        seq: 0,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        current: true,
        autocontinue: true,
        params: [0.0; 4],
        x: lat,
        y: lon,
        z: alt as f32,
    };
    let mut out = String::from("QGC WPL 110\n");
    out.push_str(&wpl_line(0, &home));
    out.push('\n');
    for (i, it) in mission_to_items(m, opts).iter().enumerate() {
        out.push_str(&wpl_line(i + 1, it));
        out.push('\n');
    }
    out
}

/// Parse `QGC WPL 110` text; `file` names it in errors. Line 0 is the home position.
pub fn parse_wpl(text: &str, file: &str) -> Result<PlanFile, PlanError> {
    let err = |line: usize, problem: String| PlanError {
        file: file.to_string(),
        location: format!("line {line}"),
        problem,
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    let header = lines.by_ref().find(|(_, l)| !l.is_empty()).map(|(_, l)| l);
    match header {
        Some(h) if h.split_whitespace().collect::<Vec<_>>() == ["QGC", "WPL", "110"] => {}
        Some(h) if h.starts_with("QGC WPL") => {
            return Err(err(1, format!("\"{h}\": only version 110 is supported")))
        }
        _ => return Err(err(1, "missing the \"QGC WPL 110\" header".into())),
    }
    let mut home = None;
    let mut items = Vec::new();
    let mut expected_index = 0usize;
    for (n, line) in lines {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        // Tabs per the format; MAVProxy also writes and reads spaces.
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 12 {
            return Err(err(
                n,
                format!(
                    "expected 12 tab-separated fields (index, current, frame, command, p1..p4, \
                     x/lat, y/lon, z/alt, autocontinue), got {}",
                    fields.len()
                ),
            ));
        }
        let int = |k: usize, what: &str| -> Result<u64, PlanError> {
            fields[k]
                .parse::<u64>()
                .map_err(|_| err(n, format!("{what} \"{}\" is not a whole number", fields[k])))
        };
        let real = |k: usize, what: &str| -> Result<f64, PlanError> {
            fields[k]
                .parse::<f64>()
                .map_err(|_| err(n, format!("{what} \"{}\" is not a number", fields[k])))
        };
        let index = int(0, "index")? as usize;
        if index != expected_index {
            return Err(err(
                n,
                format!("index {index} out of order (expected {expected_index})"),
            ));
        }
        expected_index += 1;
        let mut p = [0.0f64; 7];
        for (k, name) in [
            "param1", "param2", "param3", "param4", "x/lat", "y/lon", "z/alt",
        ]
        .iter()
        .enumerate()
        {
            p[k] = real(4 + k, name)?;
        }
        let autocontinue = int(11, "autocontinue")? != 0;
        if index == 0 {
            home = Some(LatLonAlt {
                lat: p[4],
                lon: p[5],
                alt: p[6],
            });
            continue;
        }
        let frame_n = int(2, "frame")?;
        let command_n = int(3, "command")?;
        let (command, frame) = decode_command_frame(command_n, frame_n).map_err(|e| err(n, e))?;
        let seq = items.len() as u16;
        items.push(MissionItem {
            seq,
            frame,
            command,
            current: seq == 0,
            autocontinue,
            params: [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32],
            x: p[4],
            y: p[5],
            z: p[6] as f32,
        });
    }
    Ok(PlanFile {
        home,
        items,
        above_terrain: Vec::new(),
        fence: Vec::new(),
        rally: Vec::new(),
    })
}

// ----------------------------------------------------------------------------------------------
// Loading any mission file
// ----------------------------------------------------------------------------------------------

/// The kinds of file [`load_items`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// A quadpilot mission JSON (start/waypoints/goal).
    Mission,
    Plan,
    Wpl,
}

/// Tell the kind from the content: a `QGC WPL` header, a JSON object with `"fileType"`, or a
/// mission JSON.
pub fn sniff(text: &str) -> FileKind {
    let t = text.trim_start();
    if t.starts_with("QGC WPL") {
        FileKind::Wpl
    } else if t.starts_with('{') && t.contains("\"fileType\"") {
        FileKind::Plan
    } else {
        FileKind::Mission
    }
}

/// A mission file of any kind as mission items for upload: a mission JSON's start/waypoints/goal
/// (as [`mission_to_items`]), a `.plan` or a WPL file.
pub fn load_items(path: &Path, opts: &ExportOptions) -> Result<(FileKind, PlanFile), PlanError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| PlanError {
        file: file.clone(),
        location: "(file)".into(),
        problem: format!("cannot read: {e}"),
    })?;
    let kind = sniff(&text);
    let plan = match kind {
        FileKind::Wpl => parse_wpl(&text, &file)?,
        FileKind::Plan => parse_plan(&text, &file)?,
        FileKind::Mission => {
            let m = crate::mission::parse(&text, path).map_err(|e| PlanError {
                file: e.file,
                location: e.field,
                problem: e.problem,
            })?;
            if m.is_swarm() {
                // One vehicle's items: a swarm's are per vehicle (issue 14 item 4).
                return Err(PlanError {
                    file: file.clone(),
                    location: "vehicles".into(),
                    problem: format!(
                        "a swarm mission ({} vehicles) has no single mission to upload or export",
                        m.vehicles.len()
                    ),
                });
            }
            PlanFile {
                home: Some(home_of(&m)),
                items: mission_to_items(&m, opts),
                above_terrain: Vec::new(),
                fence: Vec::new(),
                rally: Vec::new(),
            }
        }
    };
    Ok((kind, plan))
}

/// Number → (command, frame), or why not: unknown to MAVLink, or not flown / not supported by
/// quadpilot.
fn decode_command_frame(command: u64, frame: u64) -> Result<(MavCmd, MavFrame), String> {
    let (Ok(c), Ok(f)) = (u16::try_from(command), u8::try_from(frame)) else {
        return Err(format!("command {command} / frame {frame} out of range"));
    };
    // The crate's own decoder is the authority on which numbers exist: decode a MISSION_ITEM_INT
    // payload carrying them (command at bytes 30..32, frame at byte 34).
    let mut buf = [0u8; MISSION_ITEM_INT_DATA::ENCODED_LEN];
    buf[30..32].copy_from_slice(&c.to_le_bytes());
    let mut known_frame = None;
    let mut known_command = None;
    if let Ok(d) = MISSION_ITEM_INT_DATA::deser(MavlinkVersion::V2, &buf) {
        known_command = Some(d.command);
    }
    buf[30..32].copy_from_slice(&(MavCmd::MAV_CMD_NAV_WAYPOINT as u16).to_le_bytes());
    buf[34] = f;
    if let Ok(d) = MISSION_ITEM_INT_DATA::deser(MavlinkVersion::V2, &buf) {
        known_frame = Some(d.frame);
    }
    let command = known_command.ok_or_else(|| format!("unknown command {c} (not a MAV_CMD)"))?;
    let frame = known_frame.ok_or_else(|| format!("unknown frame {f} (not a MAV_FRAME)"))?;
    if !SUPPORTED_COMMANDS.contains(&command) {
        return Err(format!(
            "command {c} ({command:?}) is not supported; quadpilot flies {}",
            SUPPORTED_COMMANDS
                .iter()
                .map(|c| format!("{c:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    if !SUPPORTED_FRAMES.contains(&frame) {
        return Err(format!(
            "frame {f} ({frame:?}) is not supported; use a global frame (0, 3, 5, 6), \
             MAV_FRAME_LOCAL_NED (1) or MAV_FRAME_MISSION (2)"
        ));
    }
    Ok((command, frame))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn origin(lat: f64, lon: f64, alt: f64) -> GeoOrigin {
        GeoOrigin { lat, lon, alt }
    }

    fn home(lat: f64, lon: f64, alt: f64) -> LatLonAlt {
        LatLonAlt { lat, lon, alt }
    }

    fn missions() -> Vec<Mission> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions");
        let mut out = Vec::new();
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "json") {
                out.push(crate::mission::load(&p).unwrap());
            }
        }
        assert!(out.len() >= 3);
        out
    }

    fn check_route(m: &Mission, plan: &PlanFile, land: bool) {
        let home_alt = plan.home.map(|h| h.alt);
        let pos = item_positions(&plan.items, &m.origin, home_alt);
        let route = m.route();
        assert_eq!(pos.len(), route.len() + usize::from(land), "{}", m.name);
        assert_eq!(pos[0].0, MavCmd::MAV_CMD_NAV_TAKEOFF);
        for (k, want) in route.iter().enumerate() {
            let err = (pos[k].1 - want).norm();
            assert!(err < 1e-3, "{} point {k}: off by {err} m", m.name);
            if k > 0 {
                assert_eq!(pos[k].0, MavCmd::MAV_CMD_NAV_WAYPOINT);
            }
        }
        if land {
            let (cmd, p) = pos.last().unwrap();
            assert_eq!(*cmd, MavCmd::MAV_CMD_NAV_LAND);
            let ground = on_surface_below(m, &m.goal);
            assert!((p - ground).norm() < 1e-3);
        }
        for (i, it) in plan.items.iter().enumerate() {
            assert_eq!(it.seq as usize, i);
            assert!(crate::gcs::mission_service::check_item(it).is_ok());
        }
        let home = plan.home.expect("home");
        let h = global_to_enu(&m.origin, &home);
        assert!((h - on_surface_below(m, &m.start)).norm() < 1e-3);
    }

    #[test]
    fn mission_to_plan_and_back_within_a_millimetre() {
        for m in missions() {
            for land in [false, true] {
                let text = to_plan(&m, &ExportOptions { land });
                assert_eq!(sniff(&text), FileKind::Plan);
                let plan = parse_plan(&text, "x.plan").unwrap();
                check_route(&m, &plan, land);
            }
        }
    }

    #[test]
    fn mission_to_wpl_and_back_within_a_millimetre() {
        for m in missions() {
            for land in [false, true] {
                let text = to_wpl(&m, &ExportOptions { land });
                assert_eq!(sniff(&text), FileKind::Wpl);
                assert!(text.lines().skip(1).all(|l| l.split('\t').count() == 12));
                let plan = parse_wpl(&text, "x.waypoints").unwrap();
                check_route(&m, &plan, land);
            }
        }
    }

    #[test]
    fn plan_shape_is_what_qgc_expects() {
        let m = &missions()[0];
        let v: Value = serde_json::from_str(&to_plan(m, &ExportOptions::default())).unwrap();
        assert_eq!(v["fileType"], "Plan");
        assert_eq!(v["version"], 1);
        assert_eq!(v["mission"]["version"], 2);
        assert_eq!(
            v["mission"]["plannedHomePosition"]
                .as_array()
                .unwrap()
                .len(),
            3
        );
        assert_eq!(v["geoFence"]["polygons"], json!([]));
        assert_eq!(v["rallyPoints"]["points"], json!([]));
        let it = &v["mission"]["items"][0];
        assert_eq!(it["type"], "SimpleItem");
        assert_eq!(it["command"], 22);
        assert_eq!(it["params"].as_array().unwrap().len(), 7);
        assert!(
            it["params"][3].is_null(),
            "unset yaw is null, as QGC writes it"
        );
        assert_eq!(it["autoContinue"], true);
    }

    /// A plan as QGroundControl 4.x saves it (relative altitudes, null params, a speed change
    /// and RTL in MAV_FRAME_MISSION, QGC's extra keys).
    const QGC_PLAN: &str = r#"{
    "fileType": "Plan",
    "geoFence": {
        "circles": [],
        "polygons": [],
        "version": 2
    },
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 12,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 2,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 22,
                "doJumpId": 1,
                "frame": 3,
                "params": [0, 0, 0, null, 39.95202, -75.19041, 2],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 178,
                "doJumpId": 2,
                "frame": 2,
                "params": [1, 0.5, -1, 0, 0, 0, 0],
                "type": "SimpleItem"
            },
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 3,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 16,
                "doJumpId": 3,
                "frame": 3,
                "params": [0, 0, 0, null, 39.95205, -75.19035, 3],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 20,
                "doJumpId": 4,
                "frame": 2,
                "params": [0, 0, 0, 0, 0, 0, 0],
                "type": "SimpleItem"
            }
        ],
        "plannedHomePosition": [39.95202, -75.19041, 12.5],
        "vehicleType": 2,
        "version": 2
    },
    "rallyPoints": {
        "points": [],
        "version": 2
    },
    "version": 1
}
"#;

    #[test]
    fn qgc_written_plan_parses() {
        let plan = parse_plan(QGC_PLAN, "qgc.plan").unwrap();
        assert_eq!(plan.home, Some(home(39.95202, -75.19041, 12.5)));
        let cmds: Vec<_> = plan.items.iter().map(|i| i.command).collect();
        assert_eq!(
            cmds,
            [
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH
            ]
        );
        assert!(plan.items[0].params[3].is_nan());
        assert_eq!(plan.items[1].params[1], 0.5);
        assert_eq!(plan.items[1].frame, MavFrame::MAV_FRAME_MISSION);
        assert_eq!(plan.items[2].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
        for it in &plan.items {
            assert!(
                crate::gcs::mission_service::check_item(it).is_ok(),
                "{it:?}"
            );
        }
        // Relative altitudes are above plannedHomePosition.
        let o = origin(39.95202, -75.19041, 10.0);
        let pos = item_positions(&plan.items, &o, plan.home.map(|h| h.alt));
        assert_eq!(pos.len(), 2);
        assert!((pos[0].1 - Vector3::new(0.0, 0.0, 4.5)).norm() < 1e-9);
        assert!((pos[1].1.z - 5.5).abs() < 1e-9);
        assert!(pos[1].1.x > 5.0 && pos[1].1.y > 3.0, "{}", pos[1].1);
    }

    #[test]
    fn plan_errors_name_the_item() {
        let cases = [
            (
                QGC_PLAN.replace("\"command\": 178", "\"command\": 12345"),
                "mission.items[1]",
                "unknown command 12345",
            ),
            (
                QGC_PLAN.replace("\"command\": 178", "\"command\": 183"),
                "mission.items[1]",
                "MAV_CMD_DO_SET_SERVO",
            ),
            (
                QGC_PLAN.replace(
                    "\"frame\": 2,\n                \"params\": [0, 0, 0, 0",
                    "\"frame\": 12,\n                \"params\": [0, 0, 0, 0",
                ),
                "mission.items[3]",
                "MAV_FRAME_BODY_FRD",
            ),
            (
                QGC_PLAN.replace(
                    "\"frame\": 3,\n                \"params\": [0, 0, 0, null, 39.95205",
                    "\"frame\": 99,\n                \"params\": [0, 0, 0, null, 39.95205",
                ),
                "mission.items[2]",
                "unknown frame 99",
            ),
            (
                QGC_PLAN.replacen(
                    "\"type\": \"SimpleItem\"",
                    "\"type\": \"ComplexItem\", \"complexItemType\": \"survey\"",
                    1,
                ),
                "mission.items[0]",
                "survey",
            ),
            (
                QGC_PLAN.replace(
                    "[0, 0, 0, null, 39.95205, -75.19035, 3]",
                    "[0, 0, 0, 39.95205, -75.19035, 3]",
                ),
                "mission.items[2]",
                "7 numbers",
            ),
            (
                QGC_PLAN.replace("\"fileType\": \"Plan\"", "\"fileType\": \"GeoFence\""),
                "fileType",
                "expected \"Plan\"",
            ),
            (
                QGC_PLAN.replace("\"version\": 1\n}", "\"version\": 7\n}"),
                "version",
                "not supported",
            ),
            ("{\"fileType\": \"Plan\",".to_string(), "(syntax)", "line 1"),
        ];
        assert_each_names_its_place(QGC_PLAN, parse_plan, "bad.plan", &cases);
    }

    /// Every case — `base` with one change, where the error must point, a word of the problem —
    /// fails to parse, as `file: location: problem`.
    fn assert_each_names_its_place(
        base: &str,
        parse: fn(&str, &str) -> Result<PlanFile, PlanError>,
        file: &str,
        cases: &[(String, &str, &str)],
    ) {
        for (text, loc, needle) in cases {
            assert_ne!(text, base, "{needle}: replacement did not apply");
            let e = parse(text, file).expect_err(needle);
            assert_eq!(e.location, *loc, "{e}");
            assert!(e.problem.contains(needle), "{e}");
            assert!(e.to_string().starts_with(&format!("{file}: ")), "{e}");
        }
    }

    const WPL: &str = "QGC WPL 110\n\
        0\t1\t0\t16\t0\t0\t0\t0\t39.95202\t-75.19041\t12.5\t1\n\
        1\t0\t3\t22\t0\t0\t0\t0\t39.95202\t-75.19041\t2\t1\n\
        2\t0\t3\t16\t0\t0\t0\t0\t39.95205\t-75.19035\t3\t1\n\
        3\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1\n";

    #[test]
    fn wpl_parses_with_home_on_line_zero() {
        let plan = parse_wpl(WPL, "w.waypoints").unwrap();
        assert_eq!(plan.home, Some(home(39.95202, -75.19041, 12.5)));
        assert_eq!(plan.items.len(), 3);
        assert_eq!(plan.items[0].seq, 0);
        assert_eq!(plan.items[0].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
        assert!(plan.items[0].current);
        // Spaces instead of tabs (MAVProxy) and CRLF line ends are fine too.
        let spaced = WPL.replace('\t', "  ").replace('\n', "\r\n");
        assert_eq!(parse_wpl(&spaced, "w").unwrap(), plan);
    }

    #[test]
    fn wpl_errors_name_the_line() {
        let cases = [
            (
                WPL.replace("\t3\t16\t", "\t3\t183\t"),
                "line 4",
                "not supported",
            ),
            (
                WPL.replace("\t3\t16\t", "\t3\t12345\t"),
                "line 4",
                "unknown command",
            ),
            (
                WPL.replace("2\t0\t3\t16", "2\t0\t12\t16"),
                "line 4",
                "MAV_FRAME_BODY_FRD",
            ),
            (
                WPL.replace("\t-75.19035\t3\t1", "\t-75.19035\t3"),
                "line 4",
                "12 tab-separated",
            ),
            (
                WPL.replace("39.95205", "north"),
                "line 4",
                "x/lat \"north\"",
            ),
            (
                WPL.replace("3\t0\t2\t20", "5\t0\t2\t20"),
                "line 5",
                "out of order",
            ),
            (
                WPL.replace("QGC WPL 110", "QGC WPL 100"),
                "line 1",
                "only version 110",
            ),
            (WPL.replace("QGC WPL 110", "hello"), "line 1", "header"),
        ];
        assert_each_names_its_place(WPL, parse_wpl, "bad.waypoints", &cases);
    }

    #[test]
    fn sniffing_and_loading_any_kind() {
        assert_eq!(sniff(WPL), FileKind::Wpl);
        assert_eq!(sniff(QGC_PLAN), FileKind::Plan);
        assert_eq!(sniff("{\"bounds\": {}}"), FileKind::Mission);
        let dir = tempfile::tempdir().unwrap();
        let mission = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/window.json");
        let (kind, from_mission) = load_items(&mission, &ExportOptions::default()).unwrap();
        assert_eq!(kind, FileKind::Mission);
        let m = crate::mission::load(&mission).unwrap();
        assert_eq!(from_mission.items.len(), m.route().len());
        let p = dir.path().join("w.plan");
        std::fs::write(&p, to_plan(&m, &ExportOptions::default())).unwrap();
        let (kind, from_plan) = load_items(&p, &ExportOptions::default()).unwrap();
        assert_eq!(kind, FileKind::Plan);
        assert_eq!(from_plan.items.len(), from_mission.items.len());
        let e =
            load_items(&dir.path().join("missing.plan"), &ExportOptions::default()).unwrap_err();
        assert!(e.problem.contains("cannot read"), "{e}");
    }

    #[test]
    fn surface_below_finds_block_tops() {
        let text = r#"{"bounds": {"extents": [0, 10, 0, 10, 0, 5]},
            "blocks": [{"extents": [2, 4, 2, 4, 0, 1]}, {"extents": [2, 4, 2, 4, 3, 5]}],
            "start": [3, 3, 2], "goal": [8, 8, 1]}"#;
        let m = crate::mission::parse(text, Path::new("m.json")).unwrap();
        assert_eq!(on_surface_below(&m, &m.start).z, 1.0);
        assert_eq!(on_surface_below(&m, &m.goal).z, 0.0);
    }

    /// QGC names a DO_JUMP's target by its `doJumpId`; on the wire it is the target's seq. A
    /// "calculated above terrain" item QGC saved without terrain data has no altitude until
    /// the terrain is given.
    #[test]
    fn jump_ids_become_seqs_and_terrain_items_are_resolved() {
        let item = |id: u32, cmd: u32, mode: u32, alt: serde_json::Value, p1: f64| {
            json!({"type": "SimpleItem", "doJumpId": id, "command": cmd, "frame": if cmd == 177 { 2 } else { 0 },
                   "AltitudeMode": mode, "Altitude": 40, "autoContinue": true,
                   "params": [p1, 3, 0, null, 47.0, 8.0, alt]})
        };
        let doc = json!({"fileType": "Plan", "version": 1, "mission": {"items": [
            item(10, 16, 1, json!(30), 0.0),
            item(11, 16, 3, serde_json::Value::Null, 0.0),
            item(12, 177, 1, json!(0), 11.0),
        ]}});
        let mut plan = parse_plan(&doc.to_string(), "j.plan").unwrap();
        assert_eq!(plan.items[2].params[0], 1.0, "doJumpId 11 is seq 1");
        assert!(plan.items[1].z.is_nan());
        assert_eq!(plan.above_terrain, vec![(1, 40.0)]);
        plan.resolve_terrain(500.0);
        assert_eq!(plan.items[1].z, 540.0);
        assert_eq!(plan.items[1].frame, MavFrame::MAV_FRAME_GLOBAL);
        let bad = json!({"fileType": "Plan", "version": 1, "mission": {"items": [
            item(1, 177, 1, json!(0), 7.0)]}});
        let e = parse_plan(&bad.to_string(), "b.plan").unwrap_err();
        assert!(e.to_string().contains("doJumpId 7"), "{e}");
    }

    /// A plan's geofence and rally points as QGroundControl 4.x saves them (GeoFenceController
    /// version 2, QGCFencePolygon / QGCFenceCircle version 1, RallyPointController version 2).
    fn fenced_plan() -> String {
        QGC_PLAN
            .replace(
                r#""circles": [],
        "polygons": [],"#,
                r#""circles": [
            {
                "circle": {"center": [39.95230, -75.19000], "radius": 12.5},
                "inclusion": false,
                "version": 1
            }
        ],
        "polygons": [
            {
                "inclusion": true,
                "polygon": [[39.9510, -75.1920], [39.9530, -75.1920], [39.9530, -75.1880], [39.9510, -75.1880]],
                "version": 1
            },
            {
                "inclusion": false,
                "polygon": [[39.9520, -75.1910], [39.9522, -75.1910], [39.9521, -75.1908]],
                "version": 1
            }
        ],"#,
            )
            .replace(
                r#""points": [],"#,
                r#""points": [[39.95210, -75.19030, 15], [39.95190, -75.19050, 20.5]],"#,
            )
    }

    #[test]
    fn qgc_geofence_and_rally_points_become_the_items_qgc_sends() {
        use MavCmd::*;
        let plan = parse_plan(&fenced_plan(), "f.plan").unwrap();
        assert_eq!(plan.items.len(), 4, "the mission as before");
        let cmds: Vec<_> = plan
            .fence
            .iter()
            .map(|i| (i.command, i.params[0]))
            .collect();
        let inc = MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION;
        let exc = MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION;
        assert_eq!(
            cmds,
            [
                (inc, 4.0),
                (inc, 4.0),
                (inc, 4.0),
                (inc, 4.0),
                (exc, 3.0),
                (exc, 3.0),
                (exc, 3.0),
                (MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 12.5),
            ]
        );
        for (i, it) in plan.fence.iter().enumerate() {
            assert_eq!(it.seq as usize, i);
            assert_eq!(it.frame, MavFrame::MAV_FRAME_GLOBAL);
            assert!(!it.autocontinue && !it.current);
            assert_eq!(it.z, 0.0);
            crate::gcs::mission_service::check_fence_item(it).unwrap();
        }
        assert_eq!((plan.fence[2].x, plan.fence[2].y), (39.9530, -75.1880));
        assert_eq!((plan.fence[6].x, plan.fence[6].y), (39.9521, -75.1908));
        assert_eq!((plan.fence[7].x, plan.fence[7].y), (39.95230, -75.19000));
        assert_eq!(plan.rally.len(), 2);
        for (i, it) in plan.rally.iter().enumerate() {
            assert_eq!(it.seq as usize, i);
            assert_eq!(it.command, MAV_CMD_NAV_RALLY_POINT);
            assert_eq!(it.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
            crate::gcs::mission_service::check_rally_item(it).unwrap();
        }
        assert_eq!(
            (plan.rally[1].x, plan.rally[1].y, plan.rally[1].z),
            (39.95190, -75.19050, 20.5)
        );
        // QGC's empty sections and a plan without them: no zones, no points.
        let empty = parse_plan(QGC_PLAN, "e.plan").unwrap();
        assert!(empty.fence.is_empty() && empty.rally.is_empty());
        let mut v: Value = serde_json::from_str(QGC_PLAN).unwrap();
        v.as_object_mut().unwrap().remove("geoFence");
        v.as_object_mut().unwrap().remove("rallyPoints");
        let bare = parse_plan(&v.to_string(), "b.plan").unwrap();
        assert!(bare.fence.is_empty() && bare.rally.is_empty());
        // A breach return point goes last, as QGC sends it.
        let ret = fenced_plan().replace(
            r#""polygons": ["#,
            r#""breachReturn": [39.9521, -75.1903, 10], "polygons": ["#,
        );
        let with_return = parse_plan(&ret, "r.plan").unwrap();
        let last = with_return.fence.last().unwrap();
        assert_eq!(last.command, MAV_CMD_NAV_FENCE_RETURN_POINT);
        assert_eq!(last.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
        assert_eq!((last.seq, last.z), (8, 10.0));
    }

    #[test]
    fn malformed_geofence_and_rally_points_are_refused_where_they_are() {
        let base = fenced_plan();
        let cases = [
            (
                base.replace(", [39.9521, -75.1908]]", "]"),
                "geoFence.polygons[1].polygon",
                "at least 3 vertices, not 2",
            ),
            (
                base.replace("[39.9522, -75.1910]", "[39.9522, \"east\"]"),
                "geoFence.polygons[1].polygon[1]",
                "not a number",
            ),
            (
                base.replace("[39.9522, -75.1910]", "[39.9522]"),
                "geoFence.polygons[1].polygon[1]",
                "expected [lat, lon]",
            ),
            (
                base.replace(
                    "[39.9510, -75.1920], [39.9530",
                    "[99.9510, -75.1920], [39.9530",
                ),
                "geoFence.polygons[0].polygon[0]",
                "out of range",
            ),
            (
                base.replacen("\"inclusion\": true", "\"inclusion\": \"yes\"", 1),
                "geoFence.polygons[0].inclusion",
                "true/false",
            ),
            (
                base.replace("\"radius\": 12.5", "\"radius\": -3"),
                "geoFence.circles[0].circle.radius",
                "positive number",
            ),
            (
                base.replace("\"center\": [39.95230, -75.19000], ", ""),
                "geoFence.circles[0].circle.center",
                "missing",
            ),
            (
                base.replacen(
                    "\"inclusion\": false,\n                \"version\": 1",
                    "\"inclusion\": false,\n                \"version\": 3",
                    1,
                ),
                "geoFence.circles[0].version",
                "version 3 is not supported",
            ),
            (
                base.replace(
                    "\"version\": 2\n    },\n    \"groundStation\"",
                    "\"version\": 1\n    },\n    \"groundStation\"",
                ),
                "geoFence.version",
                "version 1 is not supported",
            ),
            (
                base.replace("\"polygons\": [", "\"polygonz\": ["),
                "geoFence.polygons",
                "missing",
            ),
            (
                base.replace("[39.95190, -75.19050, 20.5]", "[39.95190, -75.19050]"),
                "rallyPoints.points[1]",
                "expected [lat, lon, alt]",
            ),
            (
                base.replace("\"points\": [[", "\"points\": {\"a\": [[")
                    .replace("20.5]],", "20.5]]},"),
                "rallyPoints.points",
                "expected an array",
            ),
            (
                base.replace(
                    "\"version\": 2\n    },\n    \"version\": 1",
                    "\"version\": 7\n    },\n    \"version\": 1",
                ),
                "rallyPoints.version",
                "version 7 is not supported",
            ),
        ];
        assert_each_names_its_place(&base, parse_plan, "bad.plan", &cases);
    }
}
