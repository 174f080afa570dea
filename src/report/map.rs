//! The map pictures (the seed's figs. 2–4): blocks, the A* path, the pruned waypoints, the
//! reference trajectory and the flown path, seen from above (x–y), from the side (x–z and y–z)
//! and in 3D.
//!
//! Block faces are shaded by their orientation to a light from above-left (3D) or by height
//! (top view), so the shape of the world reads at a glance; side views are translucent, so walls
//! behind walls show darker.

use super::plot::{self, DrawResult, Figure};
use crate::flight::{Flight, Prepared};
use crate::world::{Aabb, World};
use nalgebra::Vector3;
use plotters::coord::ranged3d::Cartesian3d;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

/// Everything the map pictures show.
#[derive(Debug, Clone)]
pub struct MapScene {
    pub title: String,
    pub world: World,
    /// Per-block colour, `[r, g, b]` in 0–1 (grey when missing).
    pub colors: Vec<[f64; 3]>,
    pub dense: Vec<Vector3<f64>>,
    pub waypoints: Vec<Vector3<f64>>,
    pub trajectory: Vec<Vector3<f64>>,
    pub flown: Vec<Vector3<f64>>,
    pub start: Vector3<f64>,
    pub goal: Vector3<f64>,
    /// What a discovering flight knew at the end against the truth (`None`: a known map).
    pub discovery: Option<DiscoveryLayer>,
    /// A swarm's vehicles, each in its own colour (empty for one vehicle, whose route is the
    /// fields above).
    pub fleet: Vec<FleetTrack>,
}

/// One vehicle of a swarm in the map pictures: its reference, its flown path, start and goal.
#[derive(Debug, Clone)]
pub struct FleetTrack {
    pub trajectory: Vec<Vector3<f64>>,
    pub flown: Vec<Vector3<f64>>,
    pub start: Vector3<f64>,
    pub goal: Vector3<f64>,
}

/// The colours of a swarm's first eight vehicles, in order (then [`fleet_color`]).
pub const FLEET_COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// The colour of a swarm's vehicle `i` (0-based): [`FLEET_COLORS`] for the first eight, then
/// hues a golden angle apart (no two vehicles alike, however many; medium
/// saturation and lightness, so they read on white and against the blocks' blue-greys).
pub fn fleet_color(i: usize) -> RGBColor {
    if let Some(c) = FLEET_COLORS.get(i) {
        return *c;
    }
    let h = ((i - FLEET_COLORS.len()) as f64 * 137.507_764 + 15.0) % 360.0;
    let (s, l) = (0.7, if i.is_multiple_of(2) { 0.42 } else { 0.55 });
    let c = (1.0 - (2.0 * l - 1.0f64).abs()) * s;
    let x = c * (1.0 - ((h / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (h / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = l - c / 2.0;
    let to = |v: f64| ((v + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    RGBColor(to(r), to(g), to(b))
}

/// At most this many vehicles are named in a swarm's legend (one line each); the rest are
/// summed up in one line ("… N more").
pub const FLEET_LEGEND_MAX: usize = 16;
/// The layers of a flight over an unknown or changing map: `world` is then only what the
/// autopilot knew at take-off.
#[derive(Debug, Clone, Default)]
pub struct DiscoveryLayer {
    /// Blocks of the truth the autopilot did not know at take-off (drawn as outlines).
    pub unknown: Vec<Aabb>,
    /// What it learned in flight: the obstacle cells of its range returns.
    pub learned: Vec<Aabb>,
    /// Where each repair of the plan started (the reference then).
    pub replans: Vec<Vector3<f64>>,
}

impl MapScene {
    /// The scene of a flown mission (trajectory sampled every 20 ms). Over an unknown or
    /// changing map the trajectory is the reference the flight followed (every repair
    /// included), the A* path is the first plan, and the discovery layer shows what was
    /// learned against the truth.
    pub fn from_flight(prep: &Prepared, flight: &Flight) -> Self {
        let m = &prep.mission;
        let traj = &prep.trajectory;
        let n = ((traj.duration() / 0.02).ceil() as usize).clamp(2, 20_000);
        let mut trajectory: Vec<Vector3<f64>> = (0..=n)
            .map(|i| traj.sample(traj.duration() * i as f64 / n as f64).pos)
            .collect();
        let flown: Vec<Vector3<f64>> = flight.ticks.iter().map(|k| k.position()).collect();
        let (mut title, mut world, mut colors) =
            (m.name.clone(), m.world.clone(), m.colors.clone());
        let discovery = flight.discovery.as_ref().map(|d| {
            // Every other tick's reference: the 100 Hz loop, at the 20 ms of the known case.
            let followed: Vec<Vector3<f64>> = flight
                .ticks
                .iter()
                .step_by(2)
                .map(|k| k.reference.pos)
                .collect();
            if followed.len() >= 2 {
                trajectory = followed;
            }
            let known = m.known_world();
            let unknown: Vec<Aabb> = m
                .truth_world()
                .blocks
                .into_iter()
                .filter(|b| !known.blocks.contains(b))
                .chain(m.dynamic_blocks.iter().map(|b| b.block))
                .collect();
            if !m.map_known {
                colors.clear();
            }
            world = known;
            title = format!("{title} (discovered in flight)");
            DiscoveryLayer {
                unknown,
                learned: d.learned_boxes.clone(),
                replans: d.replans.iter().map(|r| Vector3::from(r.at)).collect(),
            }
        });
        MapScene {
            title,
            world,
            colors,
            dense: prep.dense_path.clone(),
            waypoints: prep.waypoints.clone(),
            trajectory,
            flown: plot::decimate(&flown, 5000),
            start: m.start,
            goal: m.goal,
            discovery,
            fleet: Vec::new(),
        }
    }

    /// The scene of a flown swarm (`preps[i]` and `flights[i]` are vehicle i's): every
    /// vehicle's reference (every 20 ms) and flown path in its own colour ([`fleet_color`]).
    pub fn from_swarm(title: &str, preps: &[Prepared], flights: &[Flight]) -> Self {
        let fleet = preps
            .iter()
            .zip(flights)
            .map(|(p, f)| {
                let traj = &p.trajectory;
                let n = ((traj.duration() / 0.02).ceil() as usize).clamp(2, 20_000);
                let flown: Vec<Vector3<f64>> = f.ticks.iter().map(|k| k.position()).collect();
                FleetTrack {
                    trajectory: (0..=n)
                        .map(|i| traj.position(traj.duration() * i as f64 / n as f64))
                        .collect(),
                    flown: plot::decimate(&flown, 5000),
                    start: p.mission.start,
                    goal: p.mission.goal,
                }
            })
            .collect();
        let m = &preps[0].mission;
        MapScene {
            title: title.to_string(),
            world: m.world.clone(),
            colors: m.colors.clone(),
            dense: Vec::new(),
            waypoints: Vec::new(),
            trajectory: Vec::new(),
            flown: Vec::new(),
            start: m.start,
            goal: m.goal,
            discovery: None,
            fleet,
        }
    }

    fn color(&self, i: usize) -> [f64; 3] {
        block_rgb(&self.colors, i)
    }
}

/// Block `i`'s colour from a mission's `colors` (grey when missing).
fn block_rgb(colors: &[[f64; 3]], i: usize) -> [f64; 3] {
    colors.get(i).copied().unwrap_or([0.62, 0.66, 0.76])
}

/// The top view's fill of block `i`: its colour, darker the higher its top within `bounds`
/// (also the 3D view's cube colour in [`crate::view`]).
pub fn top_view_color(colors: &[[f64; 3]], i: usize, blk: &Aabb, bounds: &Aabb) -> RGBColor {
    let zspan = bounds.size().z.max(1e-9);
    let h = ((blk.max.z - bounds.min.z) / zspan).clamp(0.0, 1.0);
    plot::shaded(block_rgb(colors, i), 1.05 - 0.45 * h)
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// One entry of a legend drawn beside a plot.
enum Key {
    Line(ShapeStyle, &'static str),
    Dashed(RGBColor, &'static str),
    Dot(RGBColor, u32, &'static str),
    Cross(RGBColor, &'static str),
    Block(RGBColor, &'static str),
    Outline(RGBColor, &'static str),
    Triangle(RGBColor, &'static str),
    /// Swarm vehicle `i` (0-based) in its colour, "vehicle i+1".
    Fleet(usize),
    /// "… N more" vehicles than the legend names.
    More(usize),
}

/// Learned obstacle cells.
pub(crate) const LEARNED: RGBColor = RGBColor(236, 150, 40);
/// Outlines of the truth the autopilot did not know.
pub(crate) const UNKNOWN: RGBColor = RGBColor(120, 30, 120);
/// Replan markers.
pub(crate) const REPLAN: RGBColor = RGBColor(0, 150, 150);

fn scene_keys(scene: &MapScene) -> Vec<Key> {
    if !scene.fleet.is_empty() {
        let mut keys = vec![Key::Block(RGBColor(158, 168, 194), "blocks")];
        let n = scene.fleet.len();
        keys.extend((0..n.min(FLEET_LEGEND_MAX)).map(Key::Fleet));
        if n > FLEET_LEGEND_MAX {
            keys.push(Key::More(n - FLEET_LEGEND_MAX));
        }
        keys.push(Key::Line(
            plot::GREY.mix(0.6).stroke_width(3),
            "reference (light)",
        ));
        keys.push(Key::Dot(plot::GREEN, 7, "start"));
        keys.push(Key::Cross(plot::PURPLE, "goal"));
        return keys;
    }
    let mut keys = vec![
        Key::Block(RGBColor(158, 168, 194), "blocks"),
        Key::Dashed(plot::ASTAR, "A* path (dense)"),
        Key::Dot(plot::DARK, 4, "pruned waypoints"),
        Key::Line(plot::REFERENCE.stroke_width(4), "trajectory (reference)"),
        Key::Line(plot::FLOWN.stroke_width(2), "flown path"),
        Key::Dot(plot::GREEN, 7, "start"),
        Key::Cross(plot::PURPLE, "goal"),
    ];
    if scene.discovery.is_some() {
        keys[0] = Key::Block(RGBColor(158, 168, 194), "known at take-off");
        keys[1] = Key::Dashed(plot::ASTAR, "first A* path");
        keys[2] = Key::Dot(plot::DARK, 4, "first waypoints");
        keys[3] = Key::Line(plot::REFERENCE.stroke_width(4), "reference, repairs incl.");
        keys.insert(1, Key::Block(LEARNED, "learned in flight"));
        keys.insert(2, Key::Outline(UNKNOWN, "truth, unknown before"));
        keys.insert(3, Key::Triangle(REPLAN, "replan"));
    }
    keys
}

fn draw_keys<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    keys: &[Key],
    top: i32,
) -> DrawResult<DB> {
    let font = plot::label_font();
    let x0 = 8;
    for (i, k) in keys.iter().enumerate() {
        let y = top + 24 * i as i32;
        let (x1, xm) = (x0 + 26, x0 + 13);
        match k {
            Key::Line(style, _) => {
                area.draw(&PathElement::new(vec![(x0, y), (x1, y)], *style))?;
            }
            Key::Dashed(c, _) => {
                for s in 0..3 {
                    let a = x0 + 10 * s;
                    area.draw(&PathElement::new(
                        vec![(a, y), (a + 6, y)],
                        c.stroke_width(2),
                    ))?;
                }
            }
            Key::Dot(c, r, _) => {
                area.draw(&Circle::new((xm, y), *r as i32, c.filled()))?;
            }
            Key::Cross(c, _) => {
                area.draw(&Cross::new((xm, y), 6, c.stroke_width(3)))?;
            }
            Key::Block(c, _) => {
                area.draw(&Rectangle::new(
                    [(x0 + 2, y - 7), (x1 - 2, y + 7)],
                    c.mix(0.8).filled(),
                ))?;
                area.draw(&Rectangle::new(
                    [(x0 + 2, y - 7), (x1 - 2, y + 7)],
                    plot::DARK.stroke_width(1),
                ))?;
            }
            Key::Outline(c, _) => {
                area.draw(&Rectangle::new(
                    [(x0 + 2, y - 7), (x1 - 2, y + 7)],
                    c.stroke_width(2),
                ))?;
            }
            Key::Triangle(c, _) => {
                area.draw(&TriangleMarker::new((xm, y), 7, c.filled()))?;
            }
            Key::Fleet(i) => {
                let style = fleet_color(*i).stroke_width(2);
                area.draw(&PathElement::new(vec![(x0, y), (x1, y)], style))?;
            }
            Key::More(_) => {}
        }
        let label = match k {
            Key::Line(_, l) | Key::Dashed(_, l) | Key::Dot(_, _, l) | Key::Cross(_, l) => {
                l.to_string()
            }
            Key::Block(_, l) | Key::Outline(_, l) | Key::Triangle(_, l) => l.to_string(),
            Key::Fleet(i) => format!("vehicle {}", i + 1),
            Key::More(n) => format!("… {n} more"),
        };
        area.draw(&Text::new(label, (x1 + 8, y - 8), font.clone()))?;
    }
    Ok(())
}

/// Width of the legend column beside the maps.
const LEGEND_W: u32 = 210;
/// Room for axis labels and margins around a projection panel.
const PANEL_PAD_X: u32 = 85;
const PANEL_PAD_Y: u32 = 75;

/// A projection of the scene onto the plane of world axes `(a, b)`, seen from the side opposite
/// to axis `d` (the remaining one).
struct Projection {
    a: usize,
    b: usize,
    scale: f64,
}

impl Projection {
    fn depth_axis(&self) -> usize {
        3 - self.a - self.b
    }

    fn plot_size(&self, world: &World) -> (u32, u32) {
        let s = world.bounds.size();
        (
            (s[self.a] * self.scale).round() as u32,
            (s[self.b] * self.scale).round() as u32,
        )
    }

    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        scene: &MapScene,
        caption: &str,
    ) -> DrawResult<DB> {
        let (a, b, d) = (self.a, self.b, self.depth_axis());
        let bounds = &scene.world.bounds;
        let mut chart = ChartBuilder::on(area)
            .caption(caption, plot::caption_font())
            .margin(8)
            .margin_right(16)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(bounds.min[a]..bounds.max[a], bounds.min[b]..bounds.max[b])?;
        chart
            .configure_mesh()
            .x_desc(format!("{} (m)", AXES[a]))
            .y_desc(format!("{} (m)", AXES[b]))
            .label_style(plot::label_font())
            .axis_desc_style(plot::label_font())
            .light_line_style(plot::GREY.mix(0.08))
            .max_light_lines(2)
            .bold_line_style(plot::GREY.mix(0.25))
            .draw()?;

        // Blocks: top view, lower first and lighter; side views, farthest first, translucent.
        let top_view = d == 2;
        let mut order: Vec<usize> = (0..scene.world.blocks.len()).collect();
        if top_view {
            order.sort_by(|&i, &j| {
                scene.world.blocks[i]
                    .max
                    .z
                    .total_cmp(&scene.world.blocks[j].max.z)
            });
        } else {
            order.sort_by(|&i, &j| {
                scene.world.blocks[j].min[d].total_cmp(&scene.world.blocks[i].min[d])
            });
        }
        for i in order {
            let blk: &Aabb = &scene.world.blocks[i];
            let rect = [(blk.min[a], blk.min[b]), (blk.max[a], blk.max[b])];
            let (fill, alpha) = if top_view {
                (top_view_color(&scene.colors, i, blk, bounds), 0.9)
            } else {
                (plot::shaded(scene.color(i), 0.85), 0.3)
            };
            chart.draw_series(std::iter::once(Rectangle::new(
                rect,
                fill.mix(alpha).filled(),
            )))?;
            chart.draw_series(std::iter::once(Rectangle::new(
                rect,
                plot::DARK.mix(0.45).stroke_width(1),
            )))?;
        }

        let pr = |p: &Vector3<f64>| (p[a], p[b]);
        if let Some(layer) = &scene.discovery {
            self.draw_discovery(&mut chart, layer)?;
        }
        draw_route(&mut chart, scene, &scene.trajectory, pr)?;
        if let Some(layer) = &scene.discovery {
            chart.draw_series(
                layer
                    .replans
                    .iter()
                    .map(|p| TriangleMarker::new(pr(p), 7, REPLAN.filled())),
            )?;
        }
        Ok(())
    }

    /// The learned cells, one rectangle per column of the view (the one nearest the viewer),
    /// and the outlines of the truth the autopilot did not know.
    fn draw_discovery<'a, DB: DrawingBackend + 'a>(
        &self,
        chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
        layer: &DiscoveryLayer,
    ) -> DrawResult<DB> {
        let (a, b, d) = (self.a, self.b, self.depth_axis());
        let mut columns: std::collections::BTreeMap<(i64, i64), &Aabb> = Default::default();
        // Snap each cell to a lattice of its own size (the planning grid's, for learned
        // cells), so a wall seen a hundred times is drawn once.
        let key = |c: &Aabb, axis: usize| {
            let size = (c.max[axis] - c.min[axis]).max(1e-3);
            (0.5 * (c.min[axis] + c.max[axis]) / size).floor() as i64
        };
        for c in &layer.learned {
            let nearer = |o: &Aabb| {
                if d == 2 {
                    c.max.z > o.max.z
                } else {
                    c.min[d] < o.min[d]
                }
            };
            columns
                .entry((key(c, a), key(c, b)))
                .and_modify(|o| {
                    if nearer(o) {
                        *o = c;
                    }
                })
                .or_insert(c);
        }
        // Opaque from above; translucent from the side, where walls seen face-on would
        // otherwise cover the picture.
        let alpha = if d == 2 { 0.85 } else { 0.3 };
        chart.draw_series(columns.values().map(|c| {
            Rectangle::new(
                [(c.min[a], c.min[b]), (c.max[a], c.max[b])],
                LEARNED.mix(alpha).filled(),
            )
        }))?;
        for blk in &layer.unknown {
            let (lo, hi) = ((blk.min[a], blk.min[b]), (blk.max[a], blk.max[b]));
            chart.draw_series(DashedLineSeries::new(
                [lo, (hi.0, lo.1), hi, (lo.0, hi.1), lo],
                6,
                3,
                UNKNOWN.stroke_width(2),
            ))?;
        }
        Ok(())
    }
}

/// The route over the map, in any projection `at`: the dense A* path (dashed), `trajectory`
/// (the reference), the flown path, the waypoints, the start and the goal.
fn draw_route<'a, DB, CT, C>(
    chart: &mut ChartContext<'a, DB, CT>,
    scene: &MapScene,
    trajectory: &[Vector3<f64>],
    at: impl Fn(&Vector3<f64>) -> C,
) -> DrawResult<DB>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate<From = C>,
    C: Clone + 'static,
{
    chart.draw_series(DashedLineSeries::new(
        scene.dense.iter().map(&at),
        6,
        4,
        plot::ASTAR.stroke_width(2),
    ))?;
    chart.draw_series(LineSeries::new(
        trajectory.iter().map(&at),
        plot::REFERENCE.stroke_width(4),
    ))?;
    chart.draw_series(LineSeries::new(
        scene.flown.iter().map(&at),
        plot::FLOWN.stroke_width(2),
    ))?;
    chart.draw_series(
        scene
            .waypoints
            .iter()
            .map(|p| Circle::new(at(p), 4, plot::DARK.filled())),
    )?;
    if scene.fleet.is_empty() {
        chart.draw_series(std::iter::once(Circle::new(
            at(&scene.start),
            7,
            plot::GREEN.filled(),
        )))?;
        chart.draw_series(std::iter::once(Cross::new(
            at(&scene.goal),
            7,
            plot::PURPLE.stroke_width(3),
        )))?;
        return Ok(());
    }
    // A swarm: every vehicle's reference (light, wide), flown path, start and goal, in its
    // colour.
    for (i, v) in scene.fleet.iter().enumerate() {
        let c = fleet_color(i);
        let reference = plot::decimate(&v.trajectory, 400);
        chart.draw_series(LineSeries::new(
            reference.iter().map(&at),
            c.mix(0.3).stroke_width(4),
        ))?;
        chart.draw_series(LineSeries::new(v.flown.iter().map(&at), c.stroke_width(2)))?;
        chart.draw_series(std::iter::once(Circle::new(at(&v.start), 6, c.filled())))?;
        chart.draw_series(std::iter::once(Circle::new(
            at(&v.start),
            7,
            plot::GREEN.stroke_width(2),
        )))?;
        chart.draw_series(std::iter::once(Cross::new(
            at(&v.goal),
            7,
            c.stroke_width(3),
        )))?;
    }
    Ok(())
}

fn fit_scale(spans: &[(f64, f64)], max_w: f64, max_h: f64) -> f64 {
    let w = spans.iter().map(|s| s.0).fold(0.0, f64::max).max(1e-6);
    let h: f64 = spans.iter().map(|s| s.1).sum::<f64>().max(1e-6);
    (max_w / w).min(max_h / h)
}

/// Top view (x–y): the seed's map figures.
pub struct TopView<'a>(pub &'a MapScene);

impl TopView<'_> {
    fn projection(&self) -> Projection {
        let s = self.0.world.bounds.size();
        Projection {
            a: 0,
            b: 1,
            scale: fit_scale(&[(s.x, s.y)], 760.0, 700.0),
        }
    }
}

impl Figure for TopView<'_> {
    fn size(&self) -> (u32, u32) {
        let (w, h) = self.projection().plot_size(&self.0.world);
        (w + PANEL_PAD_X + LEGEND_W, h + PANEL_PAD_Y + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let (w, _) = self.size();
        let root = root.titled(
            &format!("{}: top view (x–y)", self.0.title),
            plot::title_font(),
        )?;
        let (left, right) = root.split_horizontally(w - LEGEND_W);
        self.projection()
            .draw(&left, self.0, "looking down; blocks darker = taller")?;
        draw_keys(&right, &scene_keys(self.0), 60)
    }
}

/// Side views: x–z (looking along +y) above y–z (looking along −x).
pub struct SideView<'a>(pub &'a MapScene);

impl SideView<'_> {
    fn projections(&self) -> [Projection; 2] {
        let s = self.0.world.bounds.size();
        let scale = fit_scale(&[(s.x, s.z), (s.y, s.z)], 900.0, 620.0);
        [
            Projection { a: 0, b: 2, scale },
            Projection { a: 1, b: 2, scale },
        ]
    }
}

impl Figure for SideView<'_> {
    fn size(&self) -> (u32, u32) {
        let [p, q] = self.projections();
        let (w1, h1) = p.plot_size(&self.0.world);
        let (w2, h2) = q.plot_size(&self.0.world);
        (
            w1.max(w2) + PANEL_PAD_X + LEGEND_W,
            h1 + h2 + 2 * PANEL_PAD_Y + 40,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let (w, _) = self.size();
        let root = root.titled(&format!("{}: side views", self.0.title), plot::title_font())?;
        let (left, right) = root.split_horizontally(w - LEGEND_W);
        let [p, q] = self.projections();
        let (_, h1) = p.plot_size(&self.0.world);
        let (upper, lower) = left.split_vertically(h1 + PANEL_PAD_Y);
        p.draw(&upper, self.0, "x–z (from −y; translucent blocks)")?;
        q.draw(&lower, self.0, "y–z (from +x; translucent blocks)")?;
        draw_keys(&right, &scene_keys(self.0), 60)
    }
}

/// The 3D view.
pub struct View3d<'a> {
    pub scene: &'a MapScene,
    /// Rotation about the vertical axis, radians (plotters' convention).
    pub yaw: f64,
    /// Elevation, radians.
    pub pitch: f64,
}

impl<'a> View3d<'a> {
    pub fn new(scene: &'a MapScene) -> Self {
        View3d {
            scene,
            yaw: 0.6,
            pitch: 0.75,
        }
    }
}

/// World (ENU) point → plotters' 3D guest coordinates (x, up, −y): plotters' second axis is
/// vertical and its third points towards the viewer, so y is negated to keep the picture
/// right-handed (x right, y away, z up), not mirrored.
fn to_guest(p: &Vector3<f64>) -> (f64, f64, f64) {
    (p.x, p.z, -p.y)
}

/// A block face ready to draw: projected depth, corners (guest coordinates), colour.
type Face3d = (i32, Vec<(f64, f64, f64)>, RGBColor);

/// The 3D chart (guest coordinates, see [`to_guest`]).
type Chart3d<'a, DB> =
    ChartContext<'a, DB, Cartesian3d<RangedCoordf64, RangedCoordf64, RangedCoordf64>>;

/// The six faces of a box, low then high side along x, y, z: each face's corners as a loop
/// around it, and its outward normal.
fn faces(b: &Aabb) -> [([Vector3<f64>; 4], Vector3<f64>); 6] {
    std::array::from_fn(|f| {
        let (k, high) = (f / 2, f % 2 == 1);
        // The two in-plane axes, in increasing order; the loop starts along the first of them
        // on the low x and z faces and the high y face, along the second on the others.
        let (u, v) = match k {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let loop_uv = if high == (k == 1) {
            [(false, false), (true, false), (true, true), (false, true)]
        } else {
            [(false, false), (false, true), (true, true), (true, false)]
        };
        let pick = |hi: bool, axis: usize| if hi { b.max[axis] } else { b.min[axis] };
        let corners = loop_uv.map(|(hu, hv)| {
            let mut c = Vector3::zeros();
            c[k] = pick(high, k);
            c[u] = pick(hu, u);
            c[v] = pick(hv, v);
            c
        });
        let mut normal = Vector3::zeros();
        normal[k] = if high { 1.0 } else { -1.0 };
        (corners, normal)
    })
}

impl Figure for View3d<'_> {
    fn size(&self) -> (u32, u32) {
        (1000 + LEGEND_W, 800)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let scene = self.scene;
        root.fill(&WHITE)?;
        let root = root.titled(&format!("{}: 3D view", scene.title), plot::title_font())?;
        let (left, right) = root.split_horizontally(1000);
        let bounds = &scene.world.bounds;
        let s = bounds.size();
        let mut chart = ChartBuilder::on(&left).margin(20).build_cartesian_3d(
            bounds.min.x..bounds.max.x,
            bounds.min.z..bounds.max.z,
            -bounds.max.y..-bounds.min.y,
        )?;
        // Equal metres on every axis (before the projection: setting the range resets it).
        let longest = s.x.max(s.y).max(s.z).max(1e-9);
        let px = |v: f64| ((v / longest) * 600.0).round().max(1.0) as i32;
        chart.set_3d_pixel_range((px(s.x), px(s.z), px(s.y)));
        let (yaw, pitch) = (self.yaw, self.pitch);
        chart.with_projection(|mut pb| {
            pb.yaw = yaw;
            pb.pitch = pitch;
            pb.scale = 0.85;
            pb.into_matrix()
        });
        draw_axes_3d(&mut chart, bounds)?;
        draw_blocks_3d(&mut chart, scene, 0.05 * longest)?;
        if let Some(layer) = &scene.discovery {
            draw_discovery_3d(&mut chart, layer)?;
        }
        draw_paths_3d(&mut chart, scene)?;
        let mut keys = scene_keys(scene);
        keys.insert(
            5,
            Key::Line(
                plot::GREY.mix(0.5).stroke_width(1),
                "flown path, floor shadow",
            ),
        );
        draw_keys(&right, &keys, 60)
    }
}

/// The 3D axes, grid and panels, with the axis names at the middle of three bounding-box edges.
fn draw_axes_3d<DB: DrawingBackend>(chart: &mut Chart3d<'_, DB>, bounds: &Aabb) -> DrawResult<DB> {
    let neg = |v: &f64| format!("{:.1}", -v + 0.0);
    let pos = |v: &f64| format!("{v:.1}");
    chart
        .configure_axes()
        .x_formatter(&pos)
        .y_formatter(&pos)
        .z_formatter(&neg)
        .label_style(plot::small_font())
        .light_grid_style(plot::GREY.mix(0.12))
        .bold_grid_style(plot::GREY.mix(0.3))
        .axis_panel_style(RGBColor(245, 245, 248).mix(0.9))
        .max_light_lines(2)
        .draw()?;
    let (lo, hi) = (bounds.min, bounds.max);
    let font = plot::label_font();
    for (text, p) in [
        ("x (m)", Vector3::new(0.5 * (lo.x + hi.x), lo.y, lo.z)),
        ("y (m)", Vector3::new(hi.x, 0.5 * (lo.y + hi.y), lo.z)),
        ("z (m)", Vector3::new(lo.x, hi.y, 0.5 * (lo.z + hi.z))),
    ] {
        chart.draw_series(std::iter::once(Text::new(text, to_guest(&p), font.clone())))?;
    }
    Ok(())
}

/// Block faces: drop the ones facing away (stepping `probe` out along the normal must come
/// nearer), draw far to near, shade by a light from above-left.
fn draw_blocks_3d<DB: DrawingBackend>(
    chart: &mut Chart3d<'_, DB>,
    scene: &MapScene,
    probe: f64,
) -> DrawResult<DB> {
    let light = Vector3::new(-0.35, -0.55, 1.0).normalize();
    let coord = chart.as_coord_spec();
    let depth = |p: &Vector3<f64>| {
        let (x, y, z) = to_guest(p);
        coord.projected_depth(&x, &y, &z)
    };
    let mut polys: Vec<Face3d> = Vec::new();
    for (i, blk) in scene.world.blocks.iter().enumerate() {
        for (corners, n) in faces(blk) {
            let c = corners.iter().fold(Vector3::zeros(), |acc, p| acc + p) / 4.0;
            if depth(&(c + n * probe)) >= depth(&c) {
                continue;
            }
            let shade = 0.4 + 0.6 * n.dot(&light).max(0.0);
            polys.push((
                depth(&c),
                corners.iter().map(to_guest).collect(),
                plot::shaded(scene.color(i), shade),
            ));
        }
    }
    polys.sort_by_key(|p| std::cmp::Reverse(p.0));
    for (_, pts, color) in &polys {
        chart.draw_series(std::iter::once(Polygon::new(
            pts.clone(),
            color.mix(0.7).filled(),
        )))?;
        let mut edge = pts.clone();
        edge.push(pts[0]);
        chart.draw_series(std::iter::once(PathElement::new(
            edge,
            plot::DARK.mix(0.35).stroke_width(1),
        )))?;
    }
    Ok(())
}

/// The learned cells as dots at their centres (boxes by the thousand would hide the route),
/// the truth the autopilot did not know as wire frames, and the replan points.
fn draw_discovery_3d<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart3d<'a, DB>,
    layer: &DiscoveryLayer,
) -> DrawResult<DB> {
    let centres: Vec<Vector3<f64>> = layer
        .learned
        .iter()
        .map(|c| (c.min + c.max) / 2.0)
        .collect();
    chart.draw_series(
        plot::decimate(&centres, 4000)
            .iter()
            .map(|p| Circle::new(to_guest(p), 2, LEARNED.mix(0.8).filled())),
    )?;
    for blk in &layer.unknown {
        for (corners, _) in faces(blk) {
            let mut edge: Vec<_> = corners.iter().map(to_guest).collect();
            edge.push(edge[0]);
            chart.draw_series(std::iter::once(PathElement::new(
                edge,
                UNKNOWN.mix(0.7).stroke_width(1),
            )))?;
        }
    }
    chart.draw_series(
        layer
            .replans
            .iter()
            .map(|p| TriangleMarker::new(to_guest(p), 6, REPLAN.filled())),
    )?;
    Ok(())
}

/// The shadow of the flown path on the floor, then the paths, waypoints, start and goal.
fn draw_paths_3d<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart3d<'a, DB>,
    scene: &MapScene,
) -> DrawResult<DB> {
    let floor = scene.world.bounds.min.z;
    for flown in std::iter::once(&scene.flown).chain(scene.fleet.iter().map(|v| &v.flown)) {
        chart.draw_series(LineSeries::new(
            flown
                .iter()
                .map(|p| to_guest(&Vector3::new(p.x, p.y, floor))),
            plot::GREY.mix(0.5).stroke_width(1),
        ))?;
    }
    // Thick 3D lines of many tiny segments render ragged: fewer, longer segments.
    let trajectory = plot::decimate(&scene.trajectory, 400);
    draw_route(chart, scene, &trajectory, to_guest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_large_swarm_has_a_colour_of_its_own_for_every_vehicle_and_a_bounded_legend() {
        let colours: Vec<RGBColor> = (0..64).map(fleet_color).collect();
        assert_eq!(&colours[..8], &FLEET_COLORS[..]);
        for (i, a) in colours.iter().enumerate() {
            for b in &colours[..i] {
                let d = (a.0 as i32 - b.0 as i32).abs()
                    + (a.1 as i32 - b.1 as i32).abs()
                    + (a.2 as i32 - b.2 as i32).abs();
                assert!(d > 0, "vehicle {} repeats a colour: {a:?}", i + 1);
            }
        }
        let track = FleetTrack {
            trajectory: Vec::new(),
            flown: Vec::new(),
            start: Vector3::zeros(),
            goal: Vector3::zeros(),
        };
        let b = crate::world::Aabb {
            min: Vector3::zeros(),
            max: Vector3::repeat(1.0),
        };
        let scene = MapScene {
            title: String::new(),
            world: World {
                bounds: b,
                blocks: Vec::new(),
            },
            colors: Vec::new(),
            dense: Vec::new(),
            waypoints: Vec::new(),
            trajectory: Vec::new(),
            flown: Vec::new(),
            start: Vector3::zeros(),
            goal: Vector3::zeros(),
            discovery: None,
            fleet: vec![track; 20],
        };
        let keys = scene_keys(&scene);
        let named = keys.iter().filter(|k| matches!(k, Key::Fleet(_))).count();
        assert_eq!(named, FLEET_LEGEND_MAX);
        assert!(keys.iter().any(|k| matches!(k, Key::More(4))));
    }
}
