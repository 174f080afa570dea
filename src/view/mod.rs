//! Watch it fly: the flight as Foxglove sees it, live over the Foxglove WebSocket protocol
//! ([`live`]: `fly --view`, `serve --view`) and as `flight.mcap` beside every `fly --out` report
//! ([`record`]). Both go through this one module, on the Foxglove SDK's built-in schemas, so a
//! log opens exactly as the run looked live.
//!
//! Why it exists: the robotics tools people watch runs in speak these two formats; the 2D plots
//! of [`crate::report`] come after the fact and know nothing of 3D. Nothing here is in the
//! control loop: a live view is fed copies of the ticks through a bounded queue (a slow or
//! absent viewer drops them, never stalls the loop), a log is written from the finished flight.
//!
//! Topics (`{p}` is the vehicle's prefix, `/vehicle` for a single vehicle; a swarm gives each
//! vehicle its own, `/vehicle/N` for its system id N ([`Topics::of_vehicle`]: `/vehicle/1`,
//! `/vehicle/2`, …), and the same names follow it; the shared topics are logged once):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/map` | `foxglove.SceneUpdate` | the map's blocks (cubes shaded by height as in the top-view plot) and its bounds (lines), once |
//! | `{p}/plan` | `foxglove.SceneUpdate` | raw A* path, pruned waypoints, reference trajectory, start, goal, mission items and home; on change |
//! | `{p}/pose` | `foxglove.FrameTransform` | `world` → the vehicle's frame (ENU position, FLU attitude), every tick |
//! | `{p}/model` | `foxglove.SceneUpdate` | a small vehicle in its own frame: body, rotors, a heading arrow, the robot radius; once |
//! | `{p}/track` | `foxglove.SceneUpdate` | the flown track so far (a line), 5 Hz |
//! | `{p}/setpoint` | `foxglove.SceneUpdate` | the current reference position and velocity, every tick (live: the latest of each batch, [`live::LIVE_PERIOD`]) |
//! | `{p}/state` | JSON (`quadpilot.VehicleTelemetry`) | time series for plots: position vs reference, tracking error, thrust vs limit, rotor speeds, battery, mode |
//!
//! Under `serve`, `{p}/plan` is the stage the navigator flies now (its A* path, pruned waypoints
//! and reference; a climb or a descent has only a reference) with home and the mission items,
//! and `/fence` (shared) draws the geofence a GCS uploaded, on change (a swarm's vehicles each
//! as an entity of its own, `fence/vehicle/N`: each has its own fence).
//!
//! A flight that discovers its map (`fly --unknown-map`, `unknown_blocks`, `dynamic_blocks`)
//! also has, on change: `{p}/known_map` (what the autopilot learned in flight, one cube per
//! learned box, at most 5 Hz and at every repair: [`crate::flight::scene`]; only the boxes that
//! changed, with a full update now and then:
//! [`KnownMapSent`]), `{p}/replans` (where each repair started) and a new `{p}/plan` at every
//! repair (its A* path, waypoints and the new reference), or when the reference holds instead
//! (braking, no path, a failsafe) the hold in place of the plan; and `/truth` (shared): the truth's blocks the autopilot did not know at
//! take-off, fixed and dynamic (those present now), which only the view and the plots see.
//!
//! Frames: `world` is the map's ENU frame (z up, as Foxglove's 3D panel expects), the vehicle's
//! frame is its prefix without the leading slash (`vehicle`). Log times are the flight's
//! simulated time (the vehicle's clock, nanoseconds), never the wall clock.

pub mod live;
pub mod record;

use crate::flight::{Flight, Prepared, Tick};
use crate::report::map::MapScene;
use crate::trajectory::FlatOutput;
use crate::world::{Aabb, World};
use foxglove::messages::{
    line_primitive, ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, FrameTransform,
    LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive,
    TextPrimitive, Timestamp, Vector3 as FVec3,
};
use foxglove::{Channel, Context, Encode, RawChannel, Schema};
use nalgebra::{UnitQuaternion, Vector3};
use qp_sitl::params::VehicleParams;
use qp_wire::VehicleState;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// The frame the map and every vehicle's pose are in (ENU).
pub const WORLD_FRAME: &str = "world";
/// The shared map topic (one map for every vehicle of a run).
pub const MAP_TOPIC: &str = "/map";
/// The shared topic of the truth the autopilot did not know (a discovering flight's).
pub const TRUTH_TOPIC: &str = "/truth";
/// The shared topic of the geofence (`serve`: the zones a GCS uploaded).
pub const FENCE_TOPIC: &str = "/fence";
/// The entity of a single vehicle's fence on [`FENCE_TOPIC`].
pub const FENCE_ENTITY: &str = "fence";

/// The entity of a swarm vehicle's fence on [`FENCE_TOPIC`]: `fence` and its topic prefix
/// (`fence/vehicle/2`).
pub fn fence_entity(topics: &Topics) -> String {
    format!("{FENCE_ENTITY}{}", topics.prefix())
}
/// The prefix of a single vehicle's topics.
pub const DEFAULT_PREFIX: &str = "/vehicle";
/// How often the flown track is published, in ticks of the 100 Hz loop (5 Hz).
pub const TRACK_EVERY: usize = 20;
/// At most this many points in the published track (older points are thinned past it).
pub const TRACK_MAX_POINTS: usize = 4000;

/// The topic names of one vehicle, under its prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    prefix: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics::new(DEFAULT_PREFIX)
    }
}

impl Topics {
    /// The topics under `prefix` (`/vehicle`, `/vehicle/2`, …; a leading `/` is added, a trailing
    /// one dropped).
    pub fn new(prefix: &str) -> Self {
        let p = prefix.trim_matches('/');
        let p = if p.is_empty() { "vehicle" } else { p };
        Topics {
            prefix: format!("/{p}"),
        }
    }
    /// The topics of vehicle `id` of a swarm (its MAVLink system id, 1-based): `/vehicle/{id}`.
    pub fn of_vehicle(id: usize) -> Self {
        Topics::new(&format!("{DEFAULT_PREFIX}/{id}"))
    }
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
    /// The vehicle's frame id: its prefix without the leading slash.
    pub fn frame(&self) -> &str {
        &self.prefix[1..]
    }
    fn topic(&self, name: &str) -> String {
        format!("{}/{name}", self.prefix)
    }
    pub fn pose(&self) -> String {
        self.topic("pose")
    }
    pub fn model(&self) -> String {
        self.topic("model")
    }
    pub fn plan(&self) -> String {
        self.topic("plan")
    }
    pub fn track(&self) -> String {
        self.topic("track")
    }
    pub fn setpoint(&self) -> String {
        self.topic("setpoint")
    }
    pub fn state(&self) -> String {
        self.topic("state")
    }
    pub fn known_map(&self) -> String {
        self.topic("known_map")
    }
    pub fn replans(&self) -> String {
        self.topic("replans")
    }
    /// The topics a flight that discovers its map adds to [`Topics::all`].
    pub fn discovery(&self) -> Vec<String> {
        vec![TRUTH_TOPIC.to_string(), self.known_map(), self.replans()]
    }
    /// Every topic of this vehicle, and the shared map's.
    pub fn all(&self) -> Vec<String> {
        vec![
            MAP_TOPIC.to_string(),
            self.plan(),
            self.pose(),
            self.model(),
            self.track(),
            self.setpoint(),
            self.state(),
        ]
    }
}

/// Nanoseconds of simulated time `t` (seconds), as a log time.
pub fn nanos(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

fn stamp(ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (ns / 1_000_000_000) as u32,
        (ns % 1_000_000_000) as u32,
    ))
}

fn v3(v: &Vector3<f64>) -> Option<FVec3> {
    Some(FVec3 {
        x: v.x,
        y: v.y,
        z: v.z,
    })
}

fn p3(v: &Vector3<f64>) -> Point3 {
    Point3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn quat(q: &UnitQuaternion<f64>) -> Option<Quaternion> {
    let q = q.quaternion();
    Some(Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    })
}

fn pose_at(p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> Option<Pose> {
    Some(Pose {
        position: v3(p),
        orientation: quat(q),
    })
}

fn at(p: &Vector3<f64>) -> Option<Pose> {
    pose_at(p, &UnitQuaternion::identity())
}

fn rgba(rgb: [f64; 3], a: f64) -> Option<Color> {
    Some(Color {
        r: rgb[0],
        g: rgb[1],
        b: rgb[2],
        a,
    })
}

fn plot_rgb(c: plotters::style::RGBColor) -> [f64; 3] {
    [c.0 as f64 / 255.0, c.1 as f64 / 255.0, c.2 as f64 / 255.0]
}

/// The colour of a swarm's vehicle `i` (0-based), as the report's map pictures draw it
/// ([`crate::report::map::fleet_color`]).
pub fn fleet_rgb(i: usize) -> [f64; 3] {
    plot_rgb(crate::report::map::fleet_color(i))
}

fn entity(frame: &str, id: &str, ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: stamp(ns),
        frame_id: frame.to_string(),
        id: id.to_string(),
        ..Default::default()
    }
}

fn line(points: &[Vector3<f64>], rgb: [f64; 3], a: f64, thickness: f64) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: at(&Vector3::zeros()),
        thickness,
        scale_invariant: true,
        points: points.iter().map(p3).collect(),
        color: rgba(rgb, a),
        ..Default::default()
    }
}

fn sphere(p: &Vector3<f64>, d: f64, rgb: [f64; 3], a: f64) -> SpherePrimitive {
    SpherePrimitive {
        pose: at(p),
        size: v3(&Vector3::repeat(d)),
        color: rgba(rgb, a),
    }
}

fn label(p: &Vector3<f64>, text: &str) -> TextPrimitive {
    TextPrimitive {
        pose: at(&(p + Vector3::new(0.0, 0.0, 0.15))),
        billboard: true,
        font_size: 12.0,
        scale_invariant: true,
        color: rgba([0.1, 0.1, 0.1], 1.0),
        text: text.to_string(),
    }
}

/// The map: every block a cube shaded by its height as the top-view plot shades it (the
/// mission's colour, darker the higher its top), and the bounds as a wire box.
pub fn map_update(world: &World, colors: &[[f64; 3]], ns: u64) -> SceneUpdate {
    let mut blocks = entity(WORLD_FRAME, "blocks", ns);
    blocks.cubes = world
        .blocks
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let c = crate::report::map::top_view_color(colors, i, b, &world.bounds);
            CubePrimitive {
                pose: at(&((b.min + b.max) / 2.0)),
                size: v3(&(b.max - b.min)),
                color: rgba(plot_rgb(c), 0.9),
            }
        })
        .collect();
    let mut bounds = entity(WORLD_FRAME, "bounds", ns);
    bounds
        .lines
        .push(box_edges(&world.bounds, [0.3, 0.3, 0.3], 0.8));
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![blocks, bounds],
    }
}

/// The twelve edges of `b` as one line list.
fn box_edges(b: &Aabb, rgb: [f64; 3], a: f64) -> LinePrimitive {
    let c = |i: usize| {
        Vector3::new(
            if i & 1 == 0 { b.min.x } else { b.max.x },
            if i & 2 == 0 { b.min.y } else { b.max.y },
            if i & 4 == 0 { b.min.z } else { b.max.z },
        )
    };
    let mut points = Vec::new();
    for i in 0..8usize {
        for bit in [1, 2, 4] {
            if i & bit == 0 {
                points.push(p3(&c(i)));
                points.push(p3(&c(i | bit)));
            }
        }
    }
    LinePrimitive {
        r#type: line_primitive::Type::LineList as i32,
        pose: at(&Vector3::zeros()),
        thickness: 2.0,
        scale_invariant: true,
        points,
        color: rgba(rgb, a),
        ..Default::default()
    }
}

/// `/truth`: the blocks of the truth the autopilot did not know at take-off (fixed: `unknown`)
/// and the dynamic blocks present now, translucent, in the colour of the plots' outlines.
pub fn truth_update(unknown: &[Aabb], dynamic: &[Aabb], ns: u64) -> SceneUpdate {
    let rgb = plot_rgb(crate::report::map::UNKNOWN);
    let cubes = |bs: &[Aabb], a: f64| -> Vec<CubePrimitive> {
        bs.iter()
            .map(|b| CubePrimitive {
                pose: at(&((b.min + b.max) / 2.0)),
                size: v3(&(b.max - b.min)),
                color: rgba(rgb, a),
            })
            .collect()
    };
    let mut fixed = entity(WORLD_FRAME, "unknown", ns);
    fixed.cubes = cubes(unknown, 0.25);
    fixed.lines = unknown.iter().map(|b| box_edges(b, rgb, 0.9)).collect();
    let mut dynamic_e = entity(WORLD_FRAME, "dynamic", ns);
    dynamic_e.cubes = cubes(dynamic, 0.35);
    dynamic_e.lines = dynamic.iter().map(|b| box_edges(b, rgb, 0.9)).collect();
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![fixed, dynamic_e],
    }
}

/// `{p}/known_map`: every box the autopilot learned in flight, one cube each, in the plots'
/// colour for learned cells, as one update (all of them at once).
pub fn known_map_update(learned: &[Aabb], ns: u64) -> SceneUpdate {
    let mut sent = KnownMapSent::default();
    sent.update(learned, ns)
        .expect("a first update of a map is never empty")
}

/// What `{p}/known_map` has sent, so each change sends only what changed. The learned map is
/// a list of boxes that only grows: a box grows within its planning cell, new ones are
/// appended ([`crate::mapping`]). An update is one new entity (`known_map/N`, the N-th update)
/// holding the boxes added or grown since the last one — the vehicle learns a hundred or so a
/// change, of thousands. Foxglove keeps an entity until it is deleted, so a client that saw
/// every update draws every box; a grown box is drawn again in the later entity, and the
/// earlier drawing lies inside it (a box only grows), so what is drawn is exactly the learned
/// boxes' union. Whenever the boxes sent since the last full update would outnumber that
/// update's, the update is a full one instead (delete all, then one entity `known_map` with
/// every box once), which keeps the entities few and what is drawn at most twice the map,
/// and lets a client that joins late (the live view replays the last full update and what
/// followed) or a player that seeks into a log start from at most twice the map. The total
/// sent is linear in what was learned (each full update is at most the boxes sent since the
/// one before, plus those), where sending every box at every change was quadratic.
#[derive(Debug, Default, Clone)]
pub struct KnownMapSent {
    /// The boxes as last sent.
    boxes: Vec<Aabb>,
    /// Boxes in the last full update, and sent since.
    full: usize,
    since_full: usize,
    /// Updates sent.
    updates: u64,
}

impl KnownMapSent {
    /// Whether `u` is a full update (it deletes everything first).
    pub fn is_full(u: &SceneUpdate) -> bool {
        use foxglove::messages::scene_entity_deletion::Type;
        u.deletions.iter().any(|d| d.r#type == Type::All as i32)
    }

    /// The update that brings a client from what was sent to `learned` (`None`: nothing
    /// changed; [`KnownMapSent::is_full`]: a full one).
    pub fn update(&mut self, learned: &[Aabb], ns: u64) -> Option<SceneUpdate> {
        use foxglove::messages::{scene_entity_deletion, SceneEntityDeletion};
        if learned.len() < self.boxes.len() {
            // Boxes were forgotten (the learned map never does today): start again, in full.
            *self = KnownMapSent::default();
        }
        let changed: Vec<usize> = (0..learned.len())
            .filter(|&k| self.boxes.get(k) != Some(&learned[k]))
            .collect();
        if self.updates > 0 && changed.is_empty() {
            return None;
        }
        let full = self.updates == 0 || self.since_full + changed.len() > self.full;
        self.boxes.clear();
        self.boxes.extend_from_slice(learned);
        let rgb = plot_rgb(crate::report::map::LEARNED);
        let cube = |b: &Aabb| CubePrimitive {
            pose: at(&((b.min + b.max) / 2.0)),
            size: v3(&(b.max - b.min)),
            color: rgba(rgb, 0.6),
        };
        let mut deletions = Vec::new();
        let e = if full {
            self.full = learned.len();
            self.since_full = 0;
            deletions.push(SceneEntityDeletion {
                timestamp: stamp(ns),
                r#type: scene_entity_deletion::Type::All as i32,
                id: String::new(),
            });
            let mut e = entity(WORLD_FRAME, "known_map", ns);
            e.cubes = learned.iter().map(cube).collect();
            e
        } else {
            self.since_full += changed.len();
            let mut e = entity(WORLD_FRAME, &format!("known_map/{}", self.updates), ns);
            e.cubes = changed.iter().map(|&k| cube(&learned[k])).collect();
            e
        };
        self.updates += 1;
        Some(SceneUpdate {
            deletions,
            entities: vec![e],
        })
    }
}

/// `{p}/replans`: where each repair of the plan started, numbered.
pub fn replans_update(points: &[Vector3<f64>], ns: u64) -> SceneUpdate {
    let rgb = plot_rgb(crate::report::map::REPLAN);
    let mut e = entity(WORLD_FRAME, "replans", ns);
    for (k, p) in points.iter().enumerate() {
        e.spheres.push(sphere(p, 0.1, rgb, 0.9));
        e.texts.push(label(p, &format!("replan {}", k + 1)));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    }
}

/// The truth a discovering flight did not know at take-off: its fixed blocks and its dynamic
/// blocks, logged on `/truth` at the start and whenever a dynamic block appears or goes.
pub struct TruthView {
    chan: Chan<SceneUpdate>,
    latch: Arc<Latch>,
    unknown: Vec<Aabb>,
    dynamic: Vec<crate::mission::DynamicBlock>,
    /// Which dynamic blocks were present at the last log (`None`: nothing logged yet).
    present: Option<Vec<bool>>,
}

impl TruthView {
    /// The truth of `m` (`None`: the mission does not discover its map).
    pub fn of_mission(
        ctx: &Arc<Context>,
        latch: Arc<Latch>,
        m: &crate::mission::Mission,
    ) -> Option<Self> {
        if !m.discovers() {
            return None;
        }
        let known = m.known_world();
        let unknown = m
            .truth_world()
            .blocks
            .into_iter()
            .filter(|b| !known.blocks.contains(b))
            .collect();
        Some(TruthView {
            chan: Chan::new(ctx, TRUTH_TOPIC.to_string()),
            latch,
            unknown,
            dynamic: m.dynamic_blocks.clone(),
            present: None,
        })
    }

    /// At flight time `t` (log time `ns`): log the truth if it changed since the last log.
    pub fn log_at(&mut self, t: f64, ns: u64) {
        let now: Vec<bool> = self.dynamic.iter().map(|d| d.present(t)).collect();
        if self.present.as_ref() == Some(&now) {
            return;
        }
        let dynamic: Vec<Aabb> = self
            .dynamic
            .iter()
            .zip(&now)
            .filter(|(_, &p)| p)
            .map(|(d, _)| d.block)
            .collect();
        self.chan
            .latched(&self.latch, &truth_update(&self.unknown, &dynamic, ns), ns);
        self.present = Some(now);
    }
}

/// `/fence`: each zone from the floor to the ceiling of `bounds` (fences do not limit
/// altitude), inclusion zones green, exclusion zones red: a polygon as its outline at floor and
/// ceiling with its vertical edges, a circle as a translucent cylinder. An empty fence is an
/// update with no zones (it clears the last one). One entity per vehicle, `(id, fence)`:
/// [`FENCE_ENTITY`] for a single vehicle, [`fence_entity`] for each vehicle of a swarm (each has
/// its own fence, uploaded to its own system id). Every update carries them all, so the latest
/// alone (what a late client is sent) shows every vehicle's.
pub fn fence_update(
    fences: &[(String, &crate::fence::Fence)],
    bounds: &Aabb,
    ns: u64,
) -> SceneUpdate {
    let entities = fences
        .iter()
        .map(|(id, f)| fence_entity_update(f, bounds, ns, id))
        .collect();
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

fn fence_entity_update(
    fence: &crate::fence::Fence,
    bounds: &Aabb,
    ns: u64,
    id: &str,
) -> SceneEntity {
    use crate::fence::{Shape, ZoneKind};
    use crate::report::plot;
    let (z0, z1) = (bounds.min.z, bounds.max.z);
    let mut e = entity(WORLD_FRAME, id, ns);
    for zone in &fence.zones {
        let rgb = plot_rgb(match zone.kind {
            ZoneKind::Inclusion => plot::GREEN,
            ZoneKind::Exclusion => plot::RED,
        });
        match &zone.shape {
            Shape::Polygon(vs) => {
                let mut points = Vec::new();
                for (i, a) in vs.iter().enumerate() {
                    let b = vs[(i + 1) % vs.len()];
                    for z in [z0, z1] {
                        points.push(p3(&Vector3::new(a[0], a[1], z)));
                        points.push(p3(&Vector3::new(b[0], b[1], z)));
                    }
                    points.push(p3(&Vector3::new(a[0], a[1], z0)));
                    points.push(p3(&Vector3::new(a[0], a[1], z1)));
                }
                e.lines.push(LinePrimitive {
                    r#type: line_primitive::Type::LineList as i32,
                    pose: at(&Vector3::zeros()),
                    thickness: 2.0,
                    scale_invariant: true,
                    points,
                    color: rgba(rgb, 0.9),
                    ..Default::default()
                });
            }
            Shape::Circle { center, radius } => {
                e.cylinders.push(CylinderPrimitive {
                    pose: at(&Vector3::new(center[0], center[1], (z0 + z1) / 2.0)),
                    size: v3(&Vector3::new(2.0 * radius, 2.0 * radius, z1 - z0)),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: rgba(rgb, 0.2),
                });
            }
        }
    }
    e
}

/// The geofence's channel (`/fence`), latched.
pub struct FenceView {
    chan: Chan<SceneUpdate>,
    latch: Arc<Latch>,
}

impl FenceView {
    pub fn new(ctx: &Arc<Context>, latch: Arc<Latch>) -> Self {
        FenceView {
            chan: Chan::new(ctx, FENCE_TOPIC.to_string()),
            latch,
        }
    }
    pub fn log(&self, fences: &[(String, &crate::fence::Fence)], bounds: &Aabb, ns: u64) {
        self.chan
            .latched(&self.latch, &fence_update(fences, bounds, ns), ns);
    }
}

/// What a vehicle set out to fly: the layers of `{p}/plan`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Plan {
    /// The raw A* path (dense, grid cells).
    pub dense: Vec<Vector3<f64>>,
    /// The pruned waypoints.
    pub waypoints: Vec<Vector3<f64>>,
    /// The reference trajectory, sampled.
    pub trajectory: Vec<Vector3<f64>>,
    /// Mission items, labelled (start, goal, intermediate waypoints, a GCS's items).
    pub items: Vec<(String, Vector3<f64>)>,
    pub home: Option<Vector3<f64>>,
    /// Where the vehicle holds instead of flying a plan (a replanning flight's braking, no
    /// path, failsafe or lost sensor): drawn in place of the path and reference, which are
    /// then empty.
    pub hold: Option<Vector3<f64>>,
}

impl Plan {
    /// The plan of a flown mission, as the map plots draw it.
    pub fn of_flight(prep: &Prepared, flight: &Flight) -> Plan {
        Plan::of_scene(&MapScene::from_flight(prep, flight), &prep.mission)
    }

    /// A mission's items as the view labels them: start, each waypoint, goal.
    pub fn items_of(m: &crate::mission::Mission) -> Vec<(String, nalgebra::Vector3<f64>)> {
        let mut items = vec![("start".to_string(), m.start)];
        items.extend(
            m.waypoints
                .iter()
                .enumerate()
                .map(|(i, w)| (format!("waypoint {}", i + 1), *w)),
        );
        items.push(("goal".to_string(), m.goal));
        items
    }

    /// The plan of a map scene (what the report's map plots draw) and its mission's items.
    pub fn of_scene(scene: &MapScene, m: &crate::mission::Mission) -> Plan {
        let scene = scene.clone();
        let items = Plan::items_of(m);
        Plan {
            dense: scene.dense,
            waypoints: scene.waypoints,
            trajectory: scene.trajectory,
            items,
            home: None,
            hold: None,
        }
    }

    /// The plan after a repair: its A* path, waypoints and new trajectory (sampled every 20 ms),
    /// with `items` and `home` as before.
    pub fn of_repair(
        r: &crate::flight::scene::Repair,
        items: Vec<(String, Vector3<f64>)>,
        home: Option<Vector3<f64>>,
    ) -> Plan {
        Plan {
            dense: r.dense.clone(),
            waypoints: r.waypoints.clone(),
            trajectory: sample_trajectory(&r.trajectory),
            items,
            home,
            hold: None,
        }
    }

    /// The scene: colours as in the map plots (A* grey, waypoints dark, reference blue).
    pub fn update(&self, frame_world: &str, ns: u64) -> SceneUpdate {
        self.update_in(frame_world, ns, None)
    }

    /// [`Plan::update`] with the reference in `color` (a swarm vehicle's), if given.
    pub fn update_in(&self, frame_world: &str, ns: u64, color: Option<[f64; 3]>) -> SceneUpdate {
        use crate::report::plot;
        let mut e = entity(frame_world, "plan", ns);
        if self.dense.len() >= 2 {
            e.lines
                .push(line(&self.dense, plot_rgb(plot::ASTAR), 0.8, 2.0));
        }
        if self.trajectory.len() >= 2 {
            let rgb = color.unwrap_or_else(|| plot_rgb(plot::REFERENCE));
            e.lines.push(line(&self.trajectory, rgb, 0.9, 3.0));
        }
        for w in &self.waypoints {
            e.spheres.push(sphere(w, 0.06, plot_rgb(plot::DARK), 1.0));
        }
        for (name, p) in &self.items {
            let rgb = match name.as_str() {
                "start" => plot_rgb(plot::GREEN),
                "goal" => plot_rgb(plot::PURPLE),
                _ => plot_rgb(plot::ORANGE),
            };
            e.spheres.push(sphere(p, 0.12, rgb, 0.9));
            e.texts.push(label(p, name));
        }
        if let Some(h) = &self.home {
            e.cylinders.push(CylinderPrimitive {
                pose: at(&(h + Vector3::new(0.0, 0.0, 0.005))),
                size: v3(&Vector3::new(0.3, 0.3, 0.01)),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: rgba(plot_rgb(plot::GREEN), 0.7),
            });
            e.texts.push(label(h, "home"));
        }
        if let Some(h) = &self.hold {
            // A ring around the held point, and its label: where the reference stays.
            e.spheres.push(sphere(h, 0.08, plot_rgb(plot::RED), 0.9));
            e.cylinders.push(CylinderPrimitive {
                pose: at(h),
                size: v3(&Vector3::new(0.5, 0.5, 0.01)),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: rgba(plot_rgb(plot::RED), 0.35),
            });
            e.texts.push(label(h, "hold"));
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities: vec![e],
        }
    }
}

/// One moment of a vehicle, as the view shows it: what [`VehicleView::log_sample`] takes, from a
/// flown tick or from the commander's telemetry snapshot.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Simulated time, s (the vehicle's clock): the log time.
    pub time: f64,
    /// The state shown (the truth where known, else what the autopilot observed).
    pub state: VehicleState,
    /// The reference being tracked, if any.
    pub reference: Option<FlatOutput>,
    /// Commanded collective thrust, N, if known.
    pub thrust: Option<f64>,
    /// Whether the controller saturated this tick.
    pub saturated: bool,
    pub battery: Option<crate::vehicle::Battery>,
    pub armed: bool,
    pub mode: &'static str,
}

impl Sample {
    /// A tick of a flight by `fly` (mode `fly`, always armed; no battery in the tick log).
    pub fn of_tick(tick: &Tick) -> Sample {
        let state = tick.truth.unwrap_or(tick.state);
        Sample {
            time: tick.state.time.secs(),
            state,
            reference: Some(tick.reference),
            thrust: Some(tick.output.thrust.0),
            saturated: tick.output.saturated,
            battery: None,
            armed: true,
            mode: "fly",
        }
    }
}

/// A point in the JSON telemetry.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Xyz {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl From<Vector3<f64>> for Xyz {
    fn from(v: Vector3<f64>) -> Self {
        Xyz {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

/// `{p}/state`: one JSON object per tick, the time series a plot panel reads
/// (`/vehicle/state.error_m`, `/vehicle/state.position.x`, …).
#[derive(Debug, Clone, Serialize)]
pub struct Telemetry {
    /// Simulated time, s.
    pub t: f64,
    /// ENU, m.
    pub position: Xyz,
    pub velocity: Xyz,
    /// The reference position (absent when nothing is tracked).
    pub reference: Option<Xyz>,
    /// Position minus reference, m, and its norm.
    pub error: Option<Xyz>,
    pub error_m: Option<f64>,
    /// Yaw, ENU, degrees.
    pub yaw_deg: f64,
    /// Commanded collective thrust and the vehicle's maximum, N.
    pub thrust_n: Option<f64>,
    pub thrust_limit_n: f64,
    pub saturated: bool,
    /// Rotor speeds, rad/s (zeros when the link does not carry them).
    pub rotor_speeds: [f64; 4],
    pub battery_v: Option<f64>,
    pub battery_remaining: Option<f64>,
    pub armed: bool,
    pub mode: &'static str,
}

impl Telemetry {
    fn of(s: &Sample, thrust_limit_n: f64) -> Self {
        let p = s.state.position;
        let error = s.reference.map(|r| p - r.pos);
        Telemetry {
            t: s.time,
            position: p.into(),
            velocity: s.state.velocity.into(),
            reference: s.reference.map(|r| r.pos.into()),
            error: error.map(Xyz::from),
            error_m: error.map(|e| e.norm()),
            yaw_deg: s.state.attitude.euler_angles().2.to_degrees(),
            thrust_n: s.thrust,
            thrust_limit_n,
            saturated: s.saturated,
            rotor_speeds: s.state.rotor_speeds,
            battery_v: s.battery.map(|b| b.voltage),
            battery_remaining: s.battery.map(|b| b.remaining),
            armed: s.armed,
            mode: s.mode,
        }
    }
}

fn json_schema() -> serde_json::Value {
    let num = serde_json::json!({"type": "number"});
    let opt_num = serde_json::json!({"type": ["number", "null"]});
    let xyz = serde_json::json!({"type": "object", "properties": {"x": num, "y": num, "z": num}});
    let opt_xyz = serde_json::json!({"type": ["object", "null"], "properties": {"x": num, "y": num, "z": num}});
    serde_json::json!({
        "title": "quadpilot.VehicleTelemetry",
        "type": "object",
        "properties": {
            "t": num, "position": xyz, "velocity": xyz, "reference": opt_xyz, "error": opt_xyz,
            "error_m": opt_num, "yaw_deg": num, "thrust_n": opt_num, "thrust_limit_n": num,
            "saturated": {"type": "boolean"},
            "rotor_speeds": {"type": "array", "items": num, "minItems": 4, "maxItems": 4},
            "battery_v": opt_num, "battery_remaining": opt_num,
            "armed": {"type": "boolean"}, "mode": {"type": "string"}
        }
    })
}

impl Encode for Telemetry {
    type Error = serde_json::Error;
    fn get_schema() -> Option<Schema> {
        Some(Schema::new(
            "quadpilot.VehicleTelemetry",
            "jsonschema",
            serde_json::to_vec(&json_schema()).expect("schema serialises"),
        ))
    }
    fn get_message_encoding() -> String {
        "json".into()
    }
    fn encode(&self, buf: &mut impl foxglove::bytes::BufMut) -> Result<(), Self::Error> {
        serde_json::to_writer(foxglove::bytes::BufMut::writer(&mut *buf), self)
    }
}

/// The last message of each "on change" topic, encoded, for a client that subscribes later
/// (the live view sends it to that client alone; a log needs none).
#[derive(Default)]
pub struct Latch {
    last: Mutex<BTreeMap<u64, Latched>>,
}

/// A latched channel: its channel and the messages a late client needs, in order (their
/// bytes and log times): the latest alone, or for an incremental topic (`known_map`) the last
/// full update and every update since.
type Latched = (Arc<RawChannel>, Vec<(Vec<u8>, u64)>);

impl Latch {
    /// Log `msg` on `ch` at `ns` and keep it as the channel's latest.
    fn log<T: Encode>(&self, raw: &Arc<RawChannel>, msg: &T, ns: u64) {
        self.log_kept(raw, msg, ns, false);
    }

    /// Log `msg` on `ch` at `ns`; keep it after those kept (`append`) or instead of them.
    fn log_kept<T: Encode>(&self, raw: &Arc<RawChannel>, msg: &T, ns: u64, append: bool) {
        let mut buf = Vec::new();
        if msg.encode(&mut buf).is_err() {
            return;
        }
        raw.log_with_meta(&buf, foxglove::PartialMetadata::with_log_time(ns));
        let mut last = self.last.lock().expect("latch lock");
        let kept = last
            .entry(u64::from(raw.id()))
            .or_insert_with(|| (raw.clone(), Vec::new()));
        if !append {
            kept.1.clear();
        }
        kept.1.push((buf, ns));
    }

    /// Send the latched messages of `channel` (if any) to `sink` alone.
    pub fn replay(&self, channel: foxglove::ChannelId, sink: Option<foxglove::SinkId>) {
        let last = self.last.lock().expect("latch lock");
        if let Some((raw, kept)) = last.get(&u64::from(channel)) {
            for (buf, ns) in kept {
                raw.log_with_meta_to_sink(buf, foxglove::PartialMetadata::with_log_time(*ns), sink);
            }
        }
    }
}

/// A typed channel and its raw handle (the latch logs raw bytes).
struct Chan<T: Encode> {
    typed: Channel<T>,
    raw: Arc<RawChannel>,
}

impl<T: Encode> Chan<T> {
    fn new(ctx: &Arc<Context>, topic: String) -> Self {
        // An identical channel already in the context (the map of a second vehicle) is reused.
        let raw = ctx
            .channel_builder(topic)
            .message_encoding(T::get_message_encoding())
            .schema(T::get_schema())
            .build_raw()
            .expect("the message encoding is set");
        let typed = Channel::from_raw_channel(raw.clone());
        Chan { typed, raw }
    }
    fn log(&self, msg: &T, ns: u64) {
        self.typed.log_with_time(msg, ns);
    }
    fn latched(&self, latch: &Latch, msg: &T, ns: u64) {
        latch.log(&self.raw, msg, ns);
    }
    /// Latched after the messages latched before it (a late client gets them all, in order).
    fn latched_after(&self, latch: &Latch, msg: &T, ns: u64) {
        latch.log_kept(&self.raw, msg, ns, true);
    }
    fn has_sinks(&self) -> bool {
        self.typed.has_sinks()
    }
}

/// The map's channel: one per run, whatever the number of vehicles.
pub struct MapView {
    map: Chan<SceneUpdate>,
    latch: Arc<Latch>,
}

impl MapView {
    pub fn new(ctx: &Arc<Context>, latch: Arc<Latch>) -> Self {
        MapView {
            map: Chan::new(ctx, MAP_TOPIC.to_string()),
            latch,
        }
    }
    /// Log the map (blocks, bounds) at `ns`.
    pub fn log(&self, world: &World, colors: &[[f64; 3]], ns: u64) {
        self.map
            .latched(&self.latch, &map_update(world, colors, ns), ns);
    }
}

/// One vehicle's channels in a [`Context`] (a log file's or a live server's), under its
/// [`Topics`] prefix, and the state the view keeps between samples (the flown track).
pub struct VehicleView {
    topics: Topics,
    pose: Chan<FrameTransform>,
    model: Chan<SceneUpdate>,
    plan: Chan<SceneUpdate>,
    track: Chan<SceneUpdate>,
    setpoint: Chan<SceneUpdate>,
    state: Chan<Telemetry>,
    latch: Arc<Latch>,
    thrust_limit_n: f64,
    /// The flown track (thinned: every `stride`-th sample past [`TRACK_MAX_POINTS`]).
    track_points: Vec<Vector3<f64>>,
    stride: usize,
    samples: usize,
    last_plan: Option<Plan>,
    /// A discovering flight's `known_map` and `replans` (see [`VehicleView::discovering`]).
    discovery: Option<(Chan<SceneUpdate>, Chan<SceneUpdate>)>,
    /// What `known_map` has sent (it sends only what changed).
    known_sent: KnownMapSent,
    /// The hold `plan` shows, if the reference holds.
    hold_shown: Option<Vector3<f64>>,
    /// A swarm vehicle's own colour for its reference, track and body (`None`: the plots'
    /// reference and flown colours).
    color: Option<[f64; 3]>,
    ctx: Arc<Context>,
}

impl VehicleView {
    /// The channels of the vehicle `vehicle` under `topics` in `ctx`.
    pub fn new(
        ctx: &Arc<Context>,
        topics: Topics,
        vehicle: &VehicleParams,
        latch: Arc<Latch>,
    ) -> Self {
        VehicleView {
            pose: Chan::new(ctx, topics.pose()),
            model: Chan::new(ctx, topics.model()),
            plan: Chan::new(ctx, topics.plan()),
            track: Chan::new(ctx, topics.track()),
            setpoint: Chan::new(ctx, topics.setpoint()),
            state: Chan::new(ctx, topics.state()),
            topics,
            latch,
            thrust_limit_n: vehicle.max_thrust().0,
            track_points: Vec::new(),
            stride: 1,
            samples: 0,
            last_plan: None,
            discovery: None,
            known_sent: KnownMapSent::default(),
            hold_shown: None,
            color: None,
            ctx: ctx.clone(),
        }
    }

    /// Draw this vehicle's reference, track and body in `rgb` (a swarm: [`fleet_rgb`]).
    pub fn with_color(mut self, rgb: [f64; 3]) -> Self {
        self.color = Some(rgb);
        self
    }

    /// Add the topics of a flight that discovers its map (`known_map`, `replans`).
    pub fn discovering(&mut self) {
        if self.discovery.is_none() {
            self.discovery = Some((
                Chan::new(&self.ctx, self.topics.known_map()),
                Chan::new(&self.ctx, self.topics.replans()),
            ));
        }
    }

    /// Log a change of what a replanning flight knows and flies: the learned map, and after a
    /// repair the new plan and the replan points (all latched).
    pub fn log_scene(&mut self, c: &crate::flight::scene::SceneChange) {
        self.discovering();
        let ns = nanos(c.time);
        let Some((known, replans)) = &self.discovery else {
            return;
        };
        if let Some(u) = self.known_sent.update(&c.learned, ns) {
            if KnownMapSent::is_full(&u) {
                known.latched(&self.latch, &u, ns);
            } else {
                known.latched_after(&self.latch, &u, ns);
            }
        }
        if let Some(r) = &c.repair {
            replans.latched(&self.latch, &replans_update(&c.replans, ns), ns);
            let (items, home) = self
                .last_plan
                .as_ref()
                .map_or((Vec::new(), None), |p| (p.items.clone(), p.home));
            let plan = Plan::of_repair(r, items, home);
            if c.hold.is_none() {
                self.log_plan(&plan, ns);
            }
        }
        // After a hold, the plan is no longer flown: show the hold instead.
        if c.hold != self.hold_shown {
            if let Some(h) = c.hold {
                let (items, home) = self
                    .last_plan
                    .as_ref()
                    .map_or((Vec::new(), None), |p| (p.items.clone(), p.home));
                let plan = Plan {
                    items,
                    home,
                    hold: Some(h),
                    ..Plan::default()
                };
                self.log_plan(&plan, ns);
            }
            self.hold_shown = c.hold;
        }
    }

    pub fn topics(&self) -> &Topics {
        &self.topics
    }

    /// The vehicle model, in the vehicle's own frame: a body, four rotors on `arm` m arms (X
    /// configuration), an arrow along +x (the heading) and a translucent sphere of the robot
    /// radius (what the collision check uses).
    pub fn log_model(&self, arm: f64, robot_radius: f64, ns: u64) {
        let f = self.topics.frame();
        let mut e = entity(f, "model", ns);
        e.frame_locked = true;
        let body = self.color.unwrap_or([0.2, 0.2, 0.25]);
        e.cubes.push(CubePrimitive {
            pose: at(&Vector3::zeros()),
            size: v3(&Vector3::new(arm, arm, 0.02)),
            color: rgba(body, 1.0),
        });
        for k in 0..4 {
            let a = std::f64::consts::FRAC_PI_4 + k as f64 * std::f64::consts::FRAC_PI_2;
            let c = Vector3::new(a.cos(), a.sin(), 0.0) * arm;
            e.cylinders.push(CylinderPrimitive {
                pose: at(&(c + Vector3::new(0.0, 0.0, 0.012))),
                size: v3(&Vector3::new(arm * 0.9, arm * 0.9, 0.004)),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: rgba(if k < 2 { [0.85, 0.2, 0.2] } else { body }, 0.8),
            });
        }
        e.arrows.push(ArrowPrimitive {
            pose: at(&Vector3::zeros()),
            shaft_length: 2.0 * arm,
            shaft_diameter: 0.012,
            head_length: arm,
            head_diameter: 0.035,
            color: rgba([1.0, 0.55, 0.0], 1.0),
        });
        if robot_radius > 0.0 {
            e.spheres.push(sphere(
                &Vector3::zeros(),
                2.0 * robot_radius,
                [0.3, 0.5, 0.9],
                0.15,
            ));
        }
        let u = SceneUpdate {
            deletions: Vec::new(),
            entities: vec![e],
        };
        self.model.latched(&self.latch, &u, ns);
    }

    /// Log the plan, if it differs from the one last logged.
    pub fn log_plan(&mut self, plan: &Plan, ns: u64) {
        if self.last_plan.as_ref() == Some(plan) {
            return;
        }
        self.plan.latched(
            &self.latch,
            &plan.update_in(WORLD_FRAME, ns, self.color),
            ns,
        );
        self.last_plan = Some(plan.clone());
    }

    /// Log one sample: the pose, the setpoint and the telemetry, and every [`TRACK_EVERY`]
    /// samples the track. With nobody listening (no sink on a channel), that channel's message
    /// is not even built; the track's points are kept regardless, for a client that comes later.
    pub fn log_sample(&mut self, s: &Sample) {
        self.log_sample_drawn(s, true);
    }

    /// Whether a client listens to any of the per-tick channels (pose, setpoint, telemetry).
    pub fn watched(&self) -> bool {
        self.pose.has_sinks() || self.setpoint.has_sinks() || self.state.has_sinks()
    }

    /// [`VehicleView::log_sample`], the setpoint drawn only if `setpoint` (the live view draws
    /// the last of each batch it sends: a scene shows only its latest drawing).
    pub fn log_sample_drawn(&mut self, s: &Sample, setpoint: bool) {
        let ns = nanos(s.time);
        self.samples += 1;
        if self.samples.is_multiple_of(self.stride) {
            self.track_points.push(s.state.position);
            if self.track_points.len() > TRACK_MAX_POINTS {
                self.track_points = self.track_points.iter().step_by(2).copied().collect();
                self.stride *= 2;
            }
        }
        if self.pose.has_sinks() {
            self.pose.log(
                &FrameTransform {
                    timestamp: stamp(ns),
                    parent_frame_id: WORLD_FRAME.into(),
                    child_frame_id: self.topics.frame().into(),
                    translation: v3(&s.state.position),
                    rotation: quat(&s.state.attitude),
                },
                ns,
            );
        }
        if setpoint && self.setpoint.has_sinks() {
            let mut e = entity(WORLD_FRAME, "setpoint", ns);
            if let Some(r) = &s.reference {
                use crate::report::plot;
                e.spheres
                    .push(sphere(&r.pos, 0.05, plot_rgb(plot::REFERENCE), 0.9));
                if r.vel.norm() > 1e-3 {
                    let dir = UnitQuaternion::rotation_between(&Vector3::x(), &r.vel)
                        .unwrap_or_else(|| {
                            UnitQuaternion::from_axis_angle(
                                &Vector3::z_axis(),
                                std::f64::consts::PI,
                            )
                        });
                    e.arrows.push(ArrowPrimitive {
                        pose: pose_at(&r.pos, &dir),
                        shaft_length: 0.3 * r.vel.norm(),
                        shaft_diameter: 0.01,
                        head_length: 0.05,
                        head_diameter: 0.03,
                        color: rgba(plot_rgb(plot::REFERENCE), 0.9),
                    });
                }
                e.lines.push(line(
                    &[s.state.position, r.pos],
                    plot_rgb(plot::FLOWN),
                    0.6,
                    1.0,
                ));
            }
            self.setpoint.log(
                &SceneUpdate {
                    deletions: Vec::new(),
                    entities: vec![e],
                },
                ns,
            );
        }
        if self.state.has_sinks() {
            self.state.log(&Telemetry::of(s, self.thrust_limit_n), ns);
        }
        // Nobody listening: the track is kept but not drawn (a client that subscribes gets the
        // whole of it within a TRACK_EVERY).
        if (self.samples - 1).is_multiple_of(TRACK_EVERY) && self.track.has_sinks() {
            self.log_track(s.state.position, ns);
        }
    }

    /// Log the track so far (and `now`, the latest position) at `ns`; latched, so a client that
    /// comes later sees the whole track at once.
    pub fn log_track(&self, now: Vector3<f64>, ns: u64) {
        let mut pts = self.track_points.clone();
        if pts.last() != Some(&now) {
            pts.push(now);
        }
        if pts.len() < 2 {
            return;
        }
        let mut e = entity(WORLD_FRAME, "track", ns);
        let rgb = self
            .color
            .unwrap_or_else(|| plot_rgb(crate::report::plot::FLOWN));
        e.lines.push(line(&pts, rgb, 0.9, 2.0));
        self.track.latched(
            &self.latch,
            &SceneUpdate {
                deletions: Vec::new(),
                entities: vec![e],
            },
            ns,
        );
    }
}

/// `traj` sampled every 20 ms (at most 20 000 samples), as the plots sample it.
pub fn sample_trajectory(traj: &crate::trajectory::Trajectory) -> Vec<Vector3<f64>> {
    let n = ((traj.duration() / 0.02).ceil() as usize).clamp(2, 20_000);
    (0..=n)
        .map(|i| traj.sample(traj.duration() * i as f64 / n as f64).pos)
        .collect()
}

/// The arm length the model is drawn with: the vehicle's, else a Crazyflie's.
pub fn arm_length(vehicle: &VehicleParams) -> f64 {
    let a = vehicle.arm_length;
    if a.is_finite() && a > 0.0 {
        a
    } else {
        0.046
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_live_under_their_prefix_and_the_frame_is_the_prefix() {
        let t = Topics::new("vehicle/2/");
        assert_eq!(t.prefix(), "/vehicle/2");
        assert_eq!(t.frame(), "vehicle/2");
        assert_eq!(t.pose(), "/vehicle/2/pose");
        assert_eq!(Topics::new("").prefix(), DEFAULT_PREFIX);
        assert_eq!(Topics::default().all()[0], MAP_TOPIC);
        assert!(Topics::default().all()[1..]
            .iter()
            .all(|x| x.starts_with("/vehicle/")));
    }

    #[test]
    fn the_bounds_are_twelve_edges_and_the_track_is_thinned_not_unbounded() {
        let b = Aabb {
            min: Vector3::zeros(),
            max: Vector3::new(1.0, 2.0, 3.0),
        };
        assert_eq!(box_edges(&b, [0.0; 3], 1.0).points.len(), 24);
        let ctx = Context::new();
        let mut v = VehicleView::new(
            &ctx,
            Topics::default(),
            &VehicleParams::preset("crazyflie").unwrap(),
            Arc::new(Latch::default()),
        );
        let mut s = Sample {
            time: 0.0,
            state: VehicleState::at_rest(Vector3::zeros()),
            reference: None,
            thrust: None,
            saturated: false,
            battery: None,
            armed: true,
            mode: "fly",
        };
        for k in 0..3 * TRACK_MAX_POINTS {
            s.time = k as f64 * 0.01;
            s.state.position.x = k as f64;
            v.log_sample(&s);
        }
        assert!(v.track_points.len() <= TRACK_MAX_POINTS);
        assert!(v.track_points.len() >= TRACK_MAX_POINTS / 2);
        assert_eq!(v.track_points[0].x, 0.0);
    }

    #[test]
    fn the_learned_map_is_sent_as_what_changed_and_a_client_draws_exactly_the_learned_boxes() {
        // A map that grows as a flight's does: new boxes appended, earlier ones grown in place.
        let mut learned: Vec<Aabb> = Vec::new();
        let mut sent = KnownMapSent::default();
        // What a client draws: entity id -> boxes (a full update deletes everything first).
        let mut drawn: BTreeMap<String, Vec<Aabb>> = BTreeMap::new();
        let (mut total, mut changes) = (0usize, 0usize);
        let mut seed = 7u64;
        let mut rnd = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as usize
        };
        for step in 0..200u64 {
            for _ in 0..rnd() % 40 {
                let p = Vector3::new((rnd() % 100) as f64, (rnd() % 100) as f64, 0.0) * 0.1;
                learned.push(Aabb { min: p, max: p });
                changes += 1;
            }
            for _ in 0..rnd() % 20 {
                if !learned.is_empty() {
                    let k = rnd() % learned.len();
                    learned[k].max += Vector3::new(0.01, 0.0, 0.02);
                    changes += 1;
                }
            }
            let Some(u) = sent.update(&learned, step) else {
                continue;
            };
            if KnownMapSent::is_full(&u) {
                drawn.clear();
            }
            for e in u.entities {
                total += e.cubes.len();
                let boxes = e
                    .cubes
                    .iter()
                    .map(|c| {
                        let p = c.pose.as_ref().unwrap().position.as_ref().unwrap();
                        let s = c.size.as_ref().unwrap();
                        let (p, s) = (Vector3::new(p.x, p.y, p.z), Vector3::new(s.x, s.y, s.z));
                        Aabb {
                            min: p - s / 2.0,
                            max: p + s / 2.0,
                        }
                    })
                    .collect();
                drawn.insert(e.id, boxes);
            }
            // Every learned box is drawn, and everything drawn lies inside a learned box.
            let all: Vec<&Aabb> = drawn.values().flatten().collect();
            let inside = |b: &Aabb, o: &Aabb| {
                (b.min - o.min).min() >= -1e-9 && (o.max - b.max).min() >= -1e-9
            };
            for b in &learned {
                assert!(
                    all.iter().any(|d| inside(d, b) && inside(b, d)),
                    "{b:?} not drawn"
                );
            }
            for d in &all {
                assert!(
                    learned.iter().any(|b| inside(d, b)),
                    "{d:?} drawn, not learned"
                );
            }
            assert!(
                all.len() <= 2 * learned.len(),
                "{} drawn for {}",
                all.len(),
                learned.len()
            );
            assert!(drawn.len() <= 200, "{} entities", drawn.len());
        }
        // Linear in what changed (one map per update would be ~100x the boxes).
        assert!(
            total <= 3 * changes,
            "{total} boxes sent for {changes} changes"
        );
        assert!(
            sent.update(&learned, 1000).is_none(),
            "nothing changed, nothing sent"
        );
    }
}
