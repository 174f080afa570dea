//! Mission files: the MEAM620 / RotorPy world format plus start, goal and flight options.
//!
//! Loading is strict, because a mission that loads wrong flies wrong: every problem is reported
//! with the file, the field and what is wrong, before anything is planned or flown. The course's
//! `Infinity` literal (not JSON) is accepted wherever a number is.

use crate::world::{Aabb, World};
use nalgebra::Vector3;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The keys a mission file may have. Unknown keys that are a small edit away from one of these
/// are rejected as typos; other unknown keys are ignored with a warning (map files carry tooling
/// keys of their own).
pub const KNOWN_KEYS: &[&str] = &[
    "name",
    "description",
    "bounds",
    "blocks",
    "start",
    "goal",
    "waypoints",
    "resolution",
    "margin",
    "robot_radius",
    "max_speed",
    "max_accel",
    "origin",
    "vehicle",
    "expected_path_length",
    "timeout",
    "algorithms",
    "map_known",
    "unknown_blocks",
    "dynamic_blocks",
    "sensor",
    "vehicles",
    "separation_m",
];

/// Default voxel size when the file gives none (the course's maze resolution).
pub const DEFAULT_RESOLUTION: f64 = 0.1;
/// Default extra planning margin beyond the robot radius, metres.
pub const DEFAULT_MARGIN: f64 = 0.1;
/// The course grader's collision radius, metres.
pub const DEFAULT_ROBOT_RADIUS: f64 = 0.25;

/// The geodetic origin lives with the one geodesy ([`crate::geo`]); re-exported for callers.
pub use crate::geo::GeoOrigin;

/// A validated mission.
#[derive(Debug, Clone, PartialEq)]
pub struct Mission {
    /// The file it came from (for messages).
    pub source: PathBuf,
    pub name: String,
    pub world: World,
    /// Block colours as in the file (for plots), default grey.
    pub colors: Vec<[f64; 3]>,
    pub start: Vector3<f64>,
    pub goal: Vector3<f64>,
    /// Intermediate waypoints to visit in order between start and goal.
    pub waypoints: Vec<Vector3<f64>>,
    pub resolution: Vector3<f64>,
    pub margin: f64,
    pub robot_radius: f64,
    pub max_speed: Option<f64>,
    pub max_accel: Option<f64>,
    pub origin: GeoOrigin,
    /// Vehicle preset name or vehicle-file path.
    pub vehicle: Option<String>,
    pub expected_path_length: Option<f64>,
    /// Flight timeout in simulated seconds, if the file sets one.
    pub timeout: Option<f64>,
    /// Whether the autopilot starts knowing `world`'s blocks (`"map_known"`, default true;
    /// false: it knows only the bounds and must discover the rest with its range sensor).
    pub map_known: bool,
    /// Blocks of the truth the autopilot's map lacks (an out-of-date map).
    pub unknown_blocks: Vec<Aabb>,
    /// Blocks of the truth that appear and disappear in flight.
    pub dynamic_blocks: Vec<DynamicBlock>,
    /// The SITL's range sensor for this mission (`"sensor"`), over the vehicle file's.
    pub sensor: qp_sitl::sensor::SensorOverrides,
    /// A swarm's vehicles (`"vehicles"`; empty for one vehicle). A swarm mission has no
    /// top-level start/goal/waypoints: `start`, `goal` and `waypoints` are its first vehicle's.
    pub vehicles: Vec<SwarmVehicle>,
    /// A swarm's minimum separation, m, downwash-aware ([`crate::swarm::separation`]).
    pub separation_m: f64,
}

/// One vehicle of a swarm mission.
#[derive(Debug, Clone, PartialEq)]
pub struct SwarmVehicle {
    pub start: Vector3<f64>,
    pub goal: Vector3<f64>,
    pub waypoints: Vec<Vector3<f64>>,
}

/// A block that exists only between two simulated times after take-off (either may be open).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicBlock {
    pub block: Aabb,
    pub appear_s: Option<f64>,
    pub disappear_s: Option<f64>,
}

impl DynamicBlock {
    /// Whether it exists at simulated time `t`.
    pub fn present(&self, t: f64) -> bool {
        self.appear_s.is_none_or(|a| t >= a) && self.disappear_s.is_none_or(|d| t < d)
    }
}

impl Mission {
    /// Planning inflation: robot radius plus margin.
    pub fn inflation(&self) -> f64 {
        self.robot_radius + self.margin
    }

    /// Whether the autopilot must discover (part of) its map in flight: it does not know the
    /// blocks, or the truth has blocks its map lacks or that change.
    pub fn discovers(&self) -> bool {
        !self.map_known || !self.unknown_blocks.is_empty() || !self.dynamic_blocks.is_empty()
    }

    /// What the autopilot knows before take-off: the map's blocks, or only its bounds.
    pub fn known_world(&self) -> World {
        World {
            bounds: self.world.bounds,
            blocks: if self.map_known {
                self.world.blocks.clone()
            } else {
                Vec::new()
            },
        }
    }

    /// The truth's fixed blocks: the map's and those the map lacks (collisions are judged
    /// against these, and against the dynamic blocks present at each instant).
    pub fn truth_world(&self) -> World {
        let mut w = self.world.clone();
        w.blocks.extend(self.unknown_blocks.iter().copied());
        w
    }

    /// The truth as the simulator's range sensor sees it.
    pub fn true_obstacles(&self) -> Vec<qp_sitl::sensor::TrueObstacle> {
        use qp_sitl::sensor::TrueObstacle;
        let mut v: Vec<TrueObstacle> = self
            .truth_world()
            .blocks
            .iter()
            .map(|b| TrueObstacle::fixed(b.extents()))
            .collect();
        v.extend(self.dynamic_blocks.iter().map(|d| TrueObstacle {
            extents: d.block.extents(),
            appear_s: d.appear_s,
            disappear_s: d.disappear_s,
        }));
        v
    }

    /// Whether this is a swarm mission (`"vehicles"`).
    pub fn is_swarm(&self) -> bool {
        !self.vehicles.is_empty()
    }

    /// Start, waypoints and goal in order.
    pub fn route(&self) -> Vec<Vector3<f64>> {
        let mut r = Vec::with_capacity(self.waypoints.len() + 2);
        r.push(self.start);
        r.extend(self.waypoints.iter().copied());
        r.push(self.goal);
        r
    }
}

/// What is wrong with a mission file, and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {problem}")]
pub struct MissionError {
    pub file: String,
    pub field: String,
    pub problem: String,
}

/// Load and validate a mission file.
pub fn load(path: impl AsRef<Path>) -> Result<Mission, MissionError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| MissionError {
        file: path.display().to_string(),
        field: "(file)".into(),
        problem: format!("cannot read: {e}"),
    })?;
    parse(&text, path)
}

/// Parse and validate mission text; `source` is used in messages only.
pub fn parse(text: &str, source: &Path) -> Result<Mission, MissionError> {
    let file = source.display().to_string();
    let err = |field: &str, problem: String| MissionError {
        file: file.clone(),
        field: field.to_string(),
        problem,
    };
    let json = replace_infinity(text);
    let value: Value = serde_json::from_str(&json).map_err(|e| {
        err(
            "(syntax)",
            format!(
                "not valid JSON at line {}, column {}: {e}",
                e.line(),
                e.column()
            ),
        )
    })?;
    let obj = value
        .as_object()
        .ok_or_else(|| err("(top level)", "expected a JSON object".into()))?;
    check_keys(obj, &file, &err)?;

    let bounds = parse_bounds(obj, &err)?;
    let (blocks, colors) = parse_blocks(obj, &bounds, &err)?;
    let world = World { bounds, blocks };
    let map_known = match obj.get("map_known") {
        None => true,
        Some(Value::Bool(b)) => *b,
        Some(_) => return Err(err("map_known", "expected true or false".into())),
    };
    let unknown_blocks = parse_block_list(obj, "unknown_blocks", &bounds, &err)?
        .into_iter()
        .map(|(b, _)| b)
        .collect::<Vec<_>>();
    let dynamic_blocks = parse_dynamic_blocks(obj, &bounds, &err)?;
    let sensor = parse_sensor(obj, &err)?;
    // Start, goal and waypoints must be legal in the truth too (its fixed blocks).
    let truth = World {
        bounds,
        blocks: world
            .blocks
            .iter()
            .chain(unknown_blocks.iter())
            .copied()
            .collect(),
    };
    let separation_m = positive(obj.get("separation_m"), "separation_m", &err)?
        .unwrap_or(crate::swarm::DEFAULT_SEPARATION);
    let vehicles = parse_vehicles(obj, &truth, separation_m, &err)?;
    let (start, goal, waypoints) = match vehicles.first() {
        Some(v) => (v.start, v.goal, v.waypoints.clone()),
        None => parse_route(obj, &truth, &err)?,
    };

    let resolution = parse_resolution(obj, &err)?;
    let size = world.bounds.size();
    for i in 0..3 {
        if resolution[i] > size[i] {
            tracing::debug!("{file}: resolution[{i}] is larger than the map");
        }
    }
    let margin = non_negative(obj.get("margin"), "margin", &err)?.unwrap_or(DEFAULT_MARGIN);
    let robot_radius =
        positive(obj.get("robot_radius"), "robot_radius", &err)?.unwrap_or(DEFAULT_ROBOT_RADIUS);
    let max_speed = positive(obj.get("max_speed"), "max_speed", &err)?;
    let max_accel = positive(obj.get("max_accel"), "max_accel", &err)?;
    let expected_path_length = positive(
        obj.get("expected_path_length"),
        "expected_path_length",
        &err,
    )?;
    let timeout = positive(obj.get("timeout"), "timeout", &err)?;
    let origin = parse_origin(obj, &err)?;
    let vehicle = match obj.get("vehicle") {
        None => None,
        Some(Value::String(s)) => Some(s.clone()),
        Some(_) => {
            return Err(err(
                "vehicle",
                "expected a preset name or a vehicle-file path (string)".into(),
            ))
        }
    };
    let name = match obj.get("name") {
        Some(Value::String(s)) => s.clone(),
        Some(_) => return Err(err("name", "expected a string".into())),
        None => source
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "mission".into()),
    };

    Ok(Mission {
        source: source.to_path_buf(),
        name,
        world,
        colors,
        start,
        goal,
        waypoints,
        resolution,
        margin,
        robot_radius,
        max_speed,
        max_accel,
        origin,
        vehicle,
        expected_path_length,
        timeout,
        map_known,
        unknown_blocks,
        dynamic_blocks,
        sensor,
        vehicles,
        separation_m,
    })
}

/// `vehicles`: a swarm instead of a top-level start/goal. Each start, goal and waypoint must be
/// legal (as a single vehicle's), there may be at most [`crate::swarm::MAX_VEHICLES`] (one
/// MAVLink system id each), and no two starts — nor two goals — may be closer than
/// `separation` (downwash-aware): the vehicles could not even stand there.
fn parse_vehicles(
    obj: &Object,
    world: &World,
    separation: f64,
    err: &ErrFn,
) -> Result<Vec<SwarmVehicle>, MissionError> {
    use crate::swarm::{separation::separation as sep, MAX_VEHICLES};
    let Some(v) = obj.get("vehicles") else {
        if obj.contains_key("separation_m") {
            return Err(err(
                "separation_m",
                "only a swarm mission (\"vehicles\") has a separation".into(),
            ));
        }
        return Ok(Vec::new());
    };
    for key in ["start", "goal", "waypoints"] {
        if obj.contains_key(key) {
            return Err(err(
                key,
                "a swarm mission gives each vehicle its own (\"vehicles\": [{\"start\", \"goal\", \"waypoints\"}]), not a top-level one".into(),
            ));
        }
    }
    let items = v.as_array().ok_or_else(|| {
        err(
            "vehicles",
            "expected an array of {\"start\": [x, y, z], \"goal\": [x, y, z], \"waypoints\"?}"
                .into(),
        )
    })?;
    if items.is_empty() {
        return Err(err("vehicles", "a swarm needs at least one vehicle".into()));
    }
    if items.len() > MAX_VEHICLES {
        return Err(err(
            "vehicles",
            format!(
                "{} vehicles, more than the {MAX_VEHICLES} MAVLink system ids (1–{MAX_VEHICLES}; 255 is the GCS's) a swarm can give them",
                items.len()
            ),
        ));
    }
    let mut out: Vec<SwarmVehicle> = Vec::with_capacity(items.len());
    for (i, item) in items.iter().enumerate() {
        let field = format!("vehicles[{i}]");
        let o = item.as_object().ok_or_else(|| {
            err(
                &field,
                "expected {\"start\", \"goal\", \"waypoints\"?}".into(),
            )
        })?;
        for k in o.keys() {
            if !["start", "goal", "waypoints"].contains(&k.as_str()) {
                return Err(err(
                    &format!("{field}.{k}"),
                    "unknown field (a vehicle has \"start\", \"goal\" and optional \"waypoints\")"
                        .into(),
                ));
            }
        }
        let (start, goal, waypoints) = parse_route_fields(o, world, &field, err)?;
        for (j, other) in out.iter().enumerate() {
            for (what, a, b) in [
                ("start", &start, &other.start),
                ("goal", &goal, &other.goal),
            ] {
                let d = sep(a, b);
                if d < separation {
                    return Err(err(
                        &format!("{field}.{what}"),
                        format!(
                            "{d:.3} m from vehicles[{j}].{what} (downwash-aware: vertical differences count divided by 2.5), closer than the separation {separation} m"
                        ),
                    ));
                }
            }
        }
        out.push(SwarmVehicle {
            start,
            goal,
            waypoints,
        });
    }
    Ok(out)
}

/// `sensor`: overrides of the vehicle file's range sensor, checked as they would apply to the
/// default sensor (a vehicle file can still make a combination invalid; `fly` checks again).
fn parse_sensor(
    obj: &Object,
    err: &ErrFn,
) -> Result<qp_sitl::sensor::SensorOverrides, MissionError> {
    use qp_sitl::sensor::{RangeSensorParams, SensorOverrides};
    let Some(v) = obj.get("sensor") else {
        return Ok(SensorOverrides::default());
    };
    let o: SensorOverrides = serde_json::from_value(v.clone()).map_err(|e| {
        err(
            "sensor",
            format!(
                "{e} (fields: range_m, min_range_m, rate_hz, elevations_deg, azimuths, noise_sd_m, stops_after_s)"
            ),
        )
    })?;
    let mut p = RangeSensorParams {
        enabled: true,
        ..RangeSensorParams::default()
    };
    o.apply(&mut p);
    p.validate().map_err(|e| err("sensor", e))?;
    Ok(o)
}

/// An optional list of blocks under `key` (same syntax as `blocks`).
fn parse_block_list(
    obj: &Object,
    key: &str,
    bounds: &Aabb,
    err: &ErrFn,
) -> Result<Vec<(Aabb, [f64; 3])>, MissionError> {
    match obj.get(key) {
        None => Ok(Vec::new()),
        Some(Value::Array(items)) => items
            .iter()
            .enumerate()
            .map(|(i, b)| parse_block(b, &format!("{key}[{i}]"), bounds, err))
            .collect(),
        Some(_) => Err(err(key, "expected an array of blocks".into())),
    }
}

/// `dynamic_blocks`: blocks with optional `appear_s` / `disappear_s` (simulated seconds after
/// take-off, appear before disappear).
fn parse_dynamic_blocks(
    obj: &Object,
    bounds: &Aabb,
    err: &ErrFn,
) -> Result<Vec<DynamicBlock>, MissionError> {
    let Some(v) = obj.get("dynamic_blocks") else {
        return Ok(Vec::new());
    };
    let items = v
        .as_array()
        .ok_or_else(|| err("dynamic_blocks", "expected an array of blocks".into()))?;
    let mut out = Vec::new();
    for (i, b) in items.iter().enumerate() {
        let field = format!("dynamic_blocks[{i}]");
        let mut plain = b.clone();
        let times = plain
            .as_object_mut()
            .map(|o| (o.remove("appear_s"), o.remove("disappear_s")));
        let (block, _) = parse_block(&plain, &field, bounds, err)?;
        let (a, d) = times.unwrap_or((None, None));
        let appear_s = non_negative(a.as_ref(), &format!("{field}.appear_s"), err)?;
        let disappear_s = non_negative(d.as_ref(), &format!("{field}.disappear_s"), err)?;
        if let (Some(a), Some(d)) = (appear_s, disappear_s) {
            if d <= a {
                return Err(err(
                    &format!("{field}.disappear_s"),
                    format!("{d} is not after appear_s {a}"),
                ));
            }
        }
        out.push(DynamicBlock {
            block,
            appear_s,
            disappear_s,
        });
    }
    Ok(out)
}

type Object = serde_json::Map<String, Value>;

/// Unknown keys: a typo of a known one is an error, anything else a warning.
fn check_keys(obj: &Object, file: &str, err: &ErrFn) -> Result<(), MissionError> {
    for key in obj.keys() {
        if KNOWN_KEYS.contains(&key.as_str()) {
            continue;
        }
        if let Some(near) = closest_key(key) {
            return Err(err(key, format!("unknown field; did you mean \"{near}\"?")));
        }
        tracing::warn!("{file}: ignoring unknown field \"{key}\"");
    }
    Ok(())
}

/// `bounds`: finite, and not empty along any axis.
fn parse_bounds(obj: &Object, err: &ErrFn) -> Result<Aabb, MissionError> {
    let bounds_v = obj.get("bounds").ok_or_else(|| {
        err(
            "bounds",
            "missing (required: {\"extents\": [xmin, xmax, ymin, ymax, zmin, zmax]})".into(),
        )
    })?;
    let bounds = extents(bounds_v, "bounds", err)?;
    if bounds.iter().any(|v| !v.is_finite()) {
        return Err(err("bounds.extents", "must be finite".into()));
    }
    let bounds = Aabb::from_extents(bounds);
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        if bounds.min[i] >= bounds.max[i] {
            return Err(err(
                "bounds.extents",
                format!(
                    "{axis} range is empty or negative ({} .. {})",
                    bounds.min[i], bounds.max[i]
                ),
            ));
        }
    }
    Ok(bounds)
}

/// `blocks` and their colours (grey by default).
fn parse_blocks(
    obj: &Object,
    bounds: &Aabb,
    err: &ErrFn,
) -> Result<(Vec<Aabb>, Vec<[f64; 3]>), MissionError> {
    let items = match obj.get("blocks") {
        None => return Err(err("blocks", "missing (use [] for an empty map)".into())),
        Some(Value::Array(items)) => items,
        Some(_) => return Err(err("blocks", "expected an array of blocks".into())),
    };
    let mut blocks = Vec::new();
    let mut colors = Vec::new();
    for (i, b) in items.iter().enumerate() {
        let (block, color) = parse_block(b, &format!("blocks[{i}]"), bounds, err)?;
        blocks.push(block);
        colors.push(color);
    }
    Ok((blocks, colors))
}

/// One block: `extents` (clipped a little past the bounds) and an optional `color`.
fn parse_block(
    b: &Value,
    field: &str,
    bounds: &Aabb,
    err: &ErrFn,
) -> Result<(Aabb, [f64; 3]), MissionError> {
    let e = extents(b, field, err)?;
    let mut bx = Aabb::from_extents(e);
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        if bx.min[k] > bx.max[k] {
            return Err(err(
                &format!("{field}.extents"),
                format!(
                    "negative size along {axis} ({} .. {})",
                    bx.min[k], bx.max[k]
                ),
            ));
        }
    }
    // Infinite extents (the course's `Infinity`) mean "to the bounds and beyond";
    // clip to a little past the bounds so the geometry stays finite.
    let pad = Vector3::repeat(1.0);
    bx.min = bx.min.sup(&(bounds.min - pad));
    bx.max = bx.max.inf(&(bounds.max + pad));
    let color = match b.get("color") {
        None => [0.5, 0.5, 0.5],
        Some(c) => {
            let v = numbers(c, &format!("{field}.color"), 3, err)?;
            [v[0], v[1], v[2]]
        }
    };
    if let Some(o) = b.as_object() {
        for k in o.keys() {
            if k != "extents" && k != "color" {
                return Err(err(
                    &format!("{field}.{k}"),
                    "unknown field (a block has \"extents\" and optional \"color\")".into(),
                ));
            }
        }
    }
    Ok((bx, color))
}

/// `start`, `goal` and the optional `waypoints`, each inside the bounds and outside the blocks.
#[allow(clippy::type_complexity)]
fn parse_route(
    obj: &Object,
    world: &World,
    err: &ErrFn,
) -> Result<(Vector3<f64>, Vector3<f64>, Vec<Vector3<f64>>), MissionError> {
    parse_route_fields(obj, world, "", err)
}

/// [`parse_route`] of an object whose fields are named `{prefix}.start` etc. in messages (no
/// prefix: the top level).
#[allow(clippy::type_complexity)]
fn parse_route_fields(
    obj: &Object,
    world: &World,
    prefix: &str,
    err: &ErrFn,
) -> Result<(Vector3<f64>, Vector3<f64>, Vec<Vector3<f64>>), MissionError> {
    let name = |key: &str| {
        if prefix.is_empty() {
            key.to_string()
        } else {
            format!("{prefix}.{key}")
        }
    };
    let point = |v: &Value, field: &str| -> Result<Vector3<f64>, MissionError> {
        let n = numbers(v, field, 3, err)?;
        let p = Vector3::new(n[0], n[1], n[2]);
        check_point(world, &p, field, err)?;
        Ok(p)
    };
    let required = |key: &str| -> Result<Vector3<f64>, MissionError> {
        match obj.get(key) {
            None => Err(err(&name(key), "missing (required: [x, y, z])".into())),
            Some(v) => point(v, &name(key)),
        }
    };
    let start = required("start")?;
    let goal = required("goal")?;
    let mut waypoints = Vec::new();
    if let Some(w) = obj.get("waypoints") {
        let arr = w
            .as_array()
            .ok_or_else(|| err(&name("waypoints"), "expected an array of [x, y, z]".into()))?;
        for (i, v) in arr.iter().enumerate() {
            waypoints.push(point(v, &name(&format!("waypoints[{i}]")))?);
        }
    }
    Ok((start, goal, waypoints))
}

/// `resolution`: one positive number, or one per axis.
fn parse_resolution(obj: &Object, err: &ErrFn) -> Result<Vector3<f64>, MissionError> {
    Ok(match obj.get("resolution") {
        None => Vector3::repeat(DEFAULT_RESOLUTION),
        Some(Value::Number(_)) => {
            let r = positive(obj.get("resolution"), "resolution", err)?.unwrap();
            Vector3::repeat(r)
        }
        Some(v) => {
            let n = numbers(v, "resolution", 3, err)?;
            for (i, r) in n.iter().enumerate() {
                if !(r.is_finite() && *r > 0.0) {
                    return Err(err(
                        "resolution",
                        format!("component {i} must be a positive finite number, got {r}"),
                    ));
                }
            }
            Vector3::new(n[0], n[1], n[2])
        }
    })
}

/// `origin`: the geodetic origin of the local frame (default: [`GeoOrigin::default`]).
fn parse_origin(obj: &Object, err: &ErrFn) -> Result<GeoOrigin, MissionError> {
    Ok(match obj.get("origin") {
        None => GeoOrigin::default(),
        Some(v) => {
            let o: GeoOrigin = serde_json::from_value(v.clone()).map_err(|e| {
                err(
                    "origin",
                    format!("expected {{\"lat\", \"lon\", \"alt\"}}: {e}"),
                )
            })?;
            if !(o.lat.is_finite() && o.lat.abs() <= 90.0) {
                return Err(err(
                    "origin.lat",
                    format!("must be within ±90°, got {}", o.lat),
                ));
            }
            if !(o.lon.is_finite() && o.lon.abs() <= 180.0) {
                return Err(err(
                    "origin.lon",
                    format!("must be within ±180°, got {}", o.lon),
                ));
            }
            if !o.alt.is_finite() {
                return Err(err("origin.alt", "must be finite".into()));
            }
            o
        }
    })
}

type ErrFn<'a> = dyn Fn(&str, String) -> MissionError + 'a;

fn extents(v: &Value, field: &str, err: &ErrFn) -> Result<[f64; 6], MissionError> {
    let e = v.get("extents").ok_or_else(|| {
        err(
            field,
            "missing \"extents\": [xmin, xmax, ymin, ymax, zmin, zmax]".into(),
        )
    })?;
    let n = numbers(e, &format!("{field}.extents"), 6, err)?;
    Ok([n[0], n[1], n[2], n[3], n[4], n[5]])
}

fn numbers(v: &Value, field: &str, len: usize, err: &ErrFn) -> Result<Vec<f64>, MissionError> {
    let arr = v
        .as_array()
        .ok_or_else(|| err(field, format!("expected an array of {len} numbers")))?;
    if arr.len() != len {
        return Err(err(
            field,
            format!("expected {len} numbers, got {}", arr.len()),
        ));
    }
    arr.iter()
        .enumerate()
        .map(|(i, x)| {
            let n = x
                .as_f64()
                .ok_or_else(|| err(field, format!("element {i} is not a number: {x}")))?;
            Ok(from_sentinel(n))
        })
        .collect()
}

fn scalar(v: Option<&Value>, field: &str, err: &ErrFn) -> Result<Option<f64>, MissionError> {
    match v {
        None => Ok(None),
        Some(x) => {
            let n = x
                .as_f64()
                .ok_or_else(|| err(field, format!("expected a number, got {x}")))?;
            Ok(Some(from_sentinel(n)))
        }
    }
}

fn positive(v: Option<&Value>, field: &str, err: &ErrFn) -> Result<Option<f64>, MissionError> {
    let n = scalar(v, field, err)?;
    if let Some(x) = n {
        if !(x.is_finite() && x > 0.0) {
            return Err(err(
                field,
                format!("must be a positive finite number, got {x}"),
            ));
        }
    }
    Ok(n)
}

fn non_negative(v: Option<&Value>, field: &str, err: &ErrFn) -> Result<Option<f64>, MissionError> {
    let n = scalar(v, field, err)?;
    if let Some(x) = n {
        if !(x.is_finite() && x >= 0.0) {
            return Err(err(field, format!("must be a finite number ≥ 0, got {x}")));
        }
    }
    Ok(n)
}

fn check_point(
    world: &World,
    p: &Vector3<f64>,
    field: &str,
    err: &ErrFn,
) -> Result<(), MissionError> {
    if p.iter().any(|c| !c.is_finite()) {
        return Err(err(
            field,
            format!("must be finite, got [{}, {}, {}]", p.x, p.y, p.z),
        ));
    }
    if !world.bounds.contains(p) {
        let b = world.bounds.extents();
        return Err(err(
            field,
            format!(
                "[{}, {}, {}] is outside the bounds [{}, {}, {}, {}, {}, {}]",
                p.x, p.y, p.z, b[0], b[1], b[2], b[3], b[4], b[5]
            ),
        ));
    }
    // Strictly inside: a point on a block's surface loads (the course's saw map starts on a
    // block corner) and is then refused by the planner for lack of clearance, with the numbers.
    for (i, b) in world.blocks.iter().enumerate() {
        if (0..3).all(|k| p[k] > b.min[k] && p[k] < b.max[k]) {
            return Err(err(
                field,
                format!("[{}, {}, {}] is inside blocks[{i}]", p.x, p.y, p.z),
            ));
        }
    }
    Ok(())
}

/// The course writes `Infinity` / `-Infinity`, which JSON lacks. Outside string literals, replace
/// them with a sentinel that serde_json can parse and that [`from_sentinel`] maps back.
fn replace_infinity(text: &str) -> String {
    const SENTINEL: &str = "1.0e308";
    let mut out = String::with_capacity(text.len());
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        if c == '"' {
            in_string = true;
            out.push(c);
            rest = &rest[1..];
        } else if rest.starts_with("Infinity") {
            out.push_str(SENTINEL);
            rest = &rest["Infinity".len()..];
        } else if rest.starts_with("NaN") {
            // Keep NaN detectable: a string makes the numeric check fail with a clear message.
            out.push_str("\"NaN\"");
            rest = &rest[3..];
        } else {
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    out
}

fn from_sentinel(x: f64) -> f64 {
    if x >= 1.0e308 {
        f64::INFINITY
    } else if x <= -1.0e308 {
        f64::NEG_INFINITY
    } else {
        x
    }
}

fn closest_key(key: &str) -> Option<&'static str> {
    let lower = key.to_ascii_lowercase();
    KNOWN_KEYS
        .iter()
        .map(|k| (strsim::levenshtein(&lower, k), *k))
        .filter(|(d, k)| *d <= if k.len() >= 4 { 2 } else { 1 })
        .min()
        .map(|(_, k)| k)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAZE_LIKE: &str = r#"{"bounds": {"extents": [0, 10, 0, 10, 0, 3]},
        "blocks": [{"extents": [4, 5, 0, 10, 0, 3], "color": [1, 0, 0]}],
        "start": [1, 5, 1.5], "goal": [9, 5, 1.5]}"#;

    fn p(text: &str) -> Result<Mission, MissionError> {
        parse(text, Path::new("m.json"))
    }

    #[test]
    fn loads_minimal() {
        let m = p(MAZE_LIKE).unwrap();
        assert_eq!(m.world.blocks.len(), 1);
        assert_eq!(m.resolution, Vector3::repeat(0.1));
        assert_eq!(m.robot_radius, 0.25);
        assert_eq!(m.name, "m");
    }

    #[test]
    fn infinity_literal_loads() {
        let t = MAZE_LIKE.replace("[4, 5, 0, 10, 0, 3]", "[4, 5, -Infinity, Infinity, 0, 3]");
        let m = p(&t).unwrap();
        assert!(m.world.blocks[0].min.y.is_finite());
        assert!(m.world.blocks[0].min.y < 0.0);
        let t = MAZE_LIKE.replace("\"goal\": [9, 5, 1.5]", "\"goal\": [Infinity, 5, 1.5]");
        let e = p(&t).unwrap_err();
        assert_eq!(e.field, "goal");
        assert!(e.problem.contains("finite"), "{e}");
    }

    #[test]
    fn infinity_inside_strings_is_left_alone() {
        let t = MAZE_LIKE.replace("\"start\"", "\"name\": \"Infinity and NaN\", \"start\"");
        assert_eq!(p(&t).unwrap().name, "Infinity and NaN");
    }

    #[test]
    fn rejects_with_file_field_problem() {
        let cases = [
            (
                MAZE_LIKE.replace("\"goal\": [9, 5, 1.5]", "\"goal\": [4.5, 5, 1.5]"),
                "goal",
                "inside blocks[0]",
            ),
            (
                MAZE_LIKE.replace("\"start\": [1, 5, 1.5]", "\"start\": [-1, 5, 1.5]"),
                "start",
                "outside the bounds",
            ),
            (
                MAZE_LIKE.replace("[4, 5, 0, 10, 0, 3]", "[5, 4, 0, 10, 0, 3]"),
                "blocks[0].extents",
                "negative size",
            ),
            (
                MAZE_LIKE.replace("\"goal\"", "\"goall\""),
                "goall",
                "did you mean \"goal\"",
            ),
            (
                MAZE_LIKE.replace("\"start\": [1, 5, 1.5],", ""),
                "start",
                "missing",
            ),
            (
                MAZE_LIKE.replace("[1, 5, 1.5]", "[1, NaN, 1.5]"),
                "start",
                "not a number",
            ),
            (
                MAZE_LIKE.replace("[1, 5, 1.5]", "[1, 5]"),
                "start",
                "expected 3",
            ),
            (
                MAZE_LIKE.replace("\"start\"", "\"margin\": -1, \"start\""),
                "margin",
                "≥ 0",
            ),
            (
                MAZE_LIKE.replace("\"start\"", "\"resolution\": [0.1, 0, 0.1], \"start\""),
                "resolution",
                "positive",
            ),
            (
                MAZE_LIKE.replace("[0, 10, 0, 10, 0, 3]", "[0, 10, 0, 10, 3, 3]"),
                "bounds.extents",
                "z range",
            ),
            (
                MAZE_LIKE.replace("\"color\"", "\"colour\""),
                "blocks[0].colour",
                "unknown field",
            ),
            ("[1, 2]".to_string(), "(top level)", "object"),
            ("{\"bounds\": ".to_string(), "(syntax)", "line 1"),
        ];
        for (text, field, needle) in cases {
            let e = p(&text).expect_err(field);
            assert_eq!(e.field, field, "{e}");
            assert!(e.problem.contains(needle), "{e}");
            assert!(e.to_string().starts_with("m.json: "), "{e}");
        }
    }

    #[test]
    fn unrelated_unknown_keys_are_ignored() {
        let t = MAZE_LIKE.replace("\"start\"", "\"grader_notes\": \"x\", \"start\"");
        assert!(p(&t).is_ok());
    }

    #[test]
    fn course_maps_load_unchanged() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/course");
        let entries = std::fs::read_dir(&dir).expect("missions/course");
        let mut n = 0;
        for e in entries {
            let path = e.unwrap().path();
            if path.extension().is_none_or(|x| x != "json") {
                continue;
            }
            n += 1;
            let text = std::fs::read_to_string(&path).unwrap();
            let text = if text.contains("\"start\"") {
                text
            } else {
                // Maps without start/goal: the world part must still parse; give it a start and
                // goal at the first lattice point that lies in no block.
                let mut v: Value = serde_json::from_str(&replace_infinity(&text)).unwrap();
                let b: Vec<f64> = v["bounds"]["extents"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                let blocks: Vec<Vec<f64>> = v["blocks"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|bl| {
                        bl["extents"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|x| x.as_f64().unwrap())
                            .collect()
                    })
                    .collect();
                let lerp = |lo: f64, hi: f64, f: f64| lo + (hi - lo) * f;
                let free = (1..10)
                    .flat_map(|i| (1..10).map(move |j| (i, j)))
                    .map(|(i, j)| {
                        [
                            lerp(b[0], b[1], i as f64 / 10.0),
                            lerp(b[2], b[3], j as f64 / 10.0),
                            lerp(b[4], b[5], 0.5),
                        ]
                    })
                    .find(|p| {
                        !blocks
                            .iter()
                            .any(|e| (0..3).all(|k| p[k] >= e[2 * k] && p[k] <= e[2 * k + 1]))
                    })
                    .expect("a free point");
                v["start"] = serde_json::json!(free);
                v["goal"] = serde_json::json!(free);
                v.to_string()
            };
            let r = parse(&text, &path);
            assert!(r.is_ok(), "{}: {:?}", path.display(), r.err());
        }
        assert!(n >= 8, "expected the eight course maps, found {n}");
    }
}
