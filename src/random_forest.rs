//! Seeded random forests: missions for the unknown-map batch of issue 12 item 7, and the
//! million-voxel maps of its repair figures (MPGAA* and D* Lite): the sparse forest, the course
//! window map and a seeded office floor ([`RepairWorld`]), each walked by one [`RepairWalk`]
//! that reveals what the out-of-date map lacks.
//!
//! Why it exists: a handful of course maps cannot say how often discovery flight reaches its
//! goal; hundreds of random ones can, if every one of them is a fair mission. Each forest here
//! is a box of tree trunks (square pillars floor to ceiling) and a few bushes (low blocks), with
//! the start near one end and the goal near the other, both clear of every block by more than
//! the planning inflation, and a path between them on the known map (checked with the planner,
//! whose pruned length becomes the mission's `expected_path_length`: the known-map optimum the
//! flown path is compared with). Same seed, same forest, on every machine (SplitMix64, no
//! dependency).

use crate::dstar::DStarLite;
use crate::mission::{DEFAULT_MARGIN, DEFAULT_RESOLUTION, DEFAULT_ROBOT_RADIUS};
use crate::mpgaa::Mpgaa;
use crate::occupancy::OccupancyGrid;
use crate::planner::{plan, PlanOptions, SearchScratch};
use crate::world::{Aabb, World};
use nalgebra::Vector3;
use serde_json::{json, Value};

/// The shape of the forests [`forest`] draws.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForestSpec {
    /// Bounds from the origin, m.
    pub size: [f64; 3],
    /// Tree trunks (pillars from floor to ceiling).
    pub trees: usize,
    /// Half-widths of a trunk, m (drawn uniformly between).
    pub trunk_half_width: [f64; 2],
    /// Bushes (blocks from the floor up to 0.4–1.2 m).
    pub bushes: usize,
}

impl Default for ForestSpec {
    /// A 12 m × 8 m × 3 m clearing with 22 trunks 0.2–0.5 m wide and 4 bushes: at 0.1 m, 288 000
    /// voxels; a straight line from start to goal is blocked in most of them.
    fn default() -> Self {
        ForestSpec {
            size: [12.0, 8.0, 3.0],
            trees: 22,
            trunk_half_width: [0.1, 0.25],
            bushes: 4,
        }
    }
}

/// One generated forest: its world, endpoints and known-map plan length.
#[derive(Debug, Clone, PartialEq)]
pub struct Forest {
    /// The seed it was drawn from.
    pub seed: u64,
    pub world: World,
    pub start: Vector3<f64>,
    pub goal: Vector3<f64>,
    /// The planner's pruned path length on the known map (0.1 m cells, 0.35 m inflation), m.
    pub known_path_m: f64,
}

impl Forest {
    /// The mission file (the project's JSON format) of this forest, named `forest_<seed>`.
    pub fn mission_json(&self) -> Value {
        let ext = |b: &Aabb| {
            let e = b.extents();
            json!({"extents": e.iter().map(|v| round(*v)).collect::<Vec<f64>>()})
        };
        let p = |v: &Vector3<f64>| json!([round(v.x), round(v.y), round(v.z)]);
        json!({
            "name": format!("forest_{}", self.seed),
            "description": format!(
                "A seeded random forest (issue 12 item 7), seed {}: quadpilot's random_forest generator.",
                self.seed
            ),
            "bounds": ext(&self.world.bounds),
            "blocks": self.world.blocks.iter().map(ext).collect::<Vec<Value>>(),
            "start": p(&self.start),
            "goal": p(&self.goal),
            "expected_path_length": round(self.known_path_m),
        })
    }
}

/// Coordinates in the files are rounded to the millimetre (the forest is drawn rounded too, so
/// the file and [`Forest`] are the same world).
fn round(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// The forest of `seed` under `spec`: drawn again (from the next sub-seed) until its start and
/// goal are clear and the known map has a path between them; `None` after 100 draws (a spec too
/// dense to cross).
pub fn forest(seed: u64, spec: &ForestSpec) -> Option<Forest> {
    (0..100u64).find_map(|attempt| draw(seed, attempt, spec))
}

fn draw(seed: u64, attempt: u64, spec: &ForestSpec) -> Option<Forest> {
    let mut rng = SplitMix64::new(seed ^ attempt.wrapping_mul(0xA076_1D64_78BD_642F));
    let [sx, sy, sz] = spec.size;
    let bounds = Aabb::from_extents([0.0, sx, 0.0, sy, 0.0, sz]);
    let inflation = DEFAULT_ROBOT_RADIUS + DEFAULT_MARGIN;
    let start = Vector3::new(
        round(1.0),
        round(rng.range(1.0, sy - 1.0)),
        round(rng.range(0.8, (sz - 0.8).max(0.8))),
    );
    let goal = Vector3::new(
        round(sx - 1.0),
        round(rng.range(1.0, sy - 1.0)),
        round(rng.range(0.8, (sz - 0.8).max(0.8))),
    );
    let mut blocks = Vec::with_capacity(spec.trees + spec.bushes);
    for k in 0..spec.trees + spec.bushes {
        let (hx, hy) = (
            rng.range(spec.trunk_half_width[0], spec.trunk_half_width[1]),
            rng.range(spec.trunk_half_width[0], spec.trunk_half_width[1]),
        );
        let (cx, cy) = (rng.range(0.0, sx), rng.range(0.0, sy));
        let top = if k < spec.trees {
            sz
        } else {
            rng.range(0.4, 1.2)
        };
        let b = Aabb::from_extents([
            round((cx - hx).max(0.0)),
            round((cx + hx).min(sx)),
            round((cy - hy).max(0.0)),
            round((cy + hy).min(sy)),
            0.0,
            round(top),
        ]);
        // Keep the endpoints clear with room to spare: the vehicle must be able to start and
        // stop there with the planner's whole inflation, and turn.
        if b.distance(&start) > inflation + 0.3 && b.distance(&goal) > inflation + 0.3 {
            blocks.push(b);
        }
    }
    let world = World { bounds, blocks };
    let opts = PlanOptions::uniform(DEFAULT_RESOLUTION, inflation);
    let p = plan(&world, start, goal, &opts).ok()?;
    Some(Forest {
        seed,
        world,
        start,
        goal,
        known_path_m: p.path_length,
    })
}

/// The million-voxel forest of the repair figures (issue 12 item 7): 20 m × 20 m × 2.5 m
/// at 0.1 m (200 × 200 × 25 = 1 000 000 voxels), 70 trunks 0.2–0.5 m wide, corner to corner.
pub fn million_voxel_spec() -> ForestSpec {
    ForestSpec {
        size: [20.0, 20.0, 2.5],
        trees: 70,
        trunk_half_width: [0.1, 0.25],
        bushes: 0,
    }
}

/// The worlds of the repair figures (issue 12 item 7: "a map is out of date, a door closes"),
/// each at 0.1 m with the planner's 0.35 m inflation, each walked by a [`RepairWalk`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RepairWorld {
    /// The sparse forest of [`million_voxel_spec`] (1 000 000 voxels); the map lacks trunks.
    Forest,
    /// The course window map (`missions/window.json`, 10 m × 25 m × 6 m: 1 500 000 voxels);
    /// the map lacks pillars, boxes and a pane closing half of the window.
    Window,
    /// A seeded office floor ([`office_floor`], 20 m × 20 m × 2.5 m: 1 000 000 voxels); the
    /// map lacks closed doors, pillars and boxes.
    Office,
}

impl RepairWorld {
    pub const ALL: [RepairWorld; 3] = [
        RepairWorld::Forest,
        RepairWorld::Window,
        RepairWorld::Office,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RepairWorld::Forest => "forest",
            RepairWorld::Window => "window",
            RepairWorld::Office => "office",
        }
    }
}

/// A known map, its endpoints, and the openings of it the truth may have closed.
struct Scene {
    world: World,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    /// Blocks that close an opening of the known map (a door, half a window).
    doors: Vec<Aabb>,
}

fn scene(kind: RepairWorld, seed: u64) -> Option<Scene> {
    match kind {
        RepairWorld::Forest => {
            let f = forest(seed, &million_voxel_spec())?;
            Some(Scene {
                world: f.world,
                start: f.start,
                goal: f.goal,
                doors: Vec::new(),
            })
        }
        RepairWorld::Window => {
            let m = crate::mission::parse(
                include_str!("../missions/window.json"),
                std::path::Path::new("missions/window.json"),
            )
            .ok()?;
            // The window (x 3–7 m, z 1.5–4.5 m in the wall at y 2–2.5 m), half closed by a pane.
            let pane = |x0: f64, x1: f64| Aabb::from_extents([x0, x1, 2.0, 2.5, 1.5, 4.5]);
            Some(Scene {
                world: m.world,
                start: m.start,
                goal: m.goal,
                doors: vec![pane(3.0, 5.0), pane(5.0, 7.0)],
            })
        }
        RepairWorld::Office => {
            let o = office_floor(seed)?;
            Some(Scene {
                world: o.world,
                start: o.start,
                goal: o.goal,
                doors: o.doors,
            })
        }
    }
}

/// A seeded office floor: the known map of [`RepairWorld::Office`].
#[derive(Debug, Clone, PartialEq)]
pub struct OfficeFloor {
    pub world: World,
    pub start: Vector3<f64>,
    pub goal: Vector3<f64>,
    /// The door leaves, open in the map: each fills its doorway when closed.
    pub doors: Vec<Aabb>,
}

/// An office floor of `seed`: 20 m × 20 m × 2.5 m, 5 × 5 rooms of 4 m with 0.1 m walls; the
/// doors (1.2 m × 2.1 m, lintel above) join the rooms as a random spanning tree (a maze: one
/// way between any two rooms) plus a quarter of the other walls (loops, so that a closed door
/// has a way round); 0–2 desks or cabinets a room (0.6–1.6 m across, 0.75–1.8 m high), clear
/// of the doorways. Start in the room at one corner, goal in the opposite one, 1 m up. Drawn
/// again until the known map has a path; `None` after 100 draws.
pub fn office_floor(seed: u64) -> Option<OfficeFloor> {
    (0..100u64).find_map(|attempt| draw_office(seed, attempt))
}

fn draw_office(seed: u64, attempt: u64) -> Option<OfficeFloor> {
    const N: usize = 5;
    const ROOM: f64 = 4.0;
    const WALL: f64 = 0.05; // half thickness
    const DOOR_HALF: f64 = 0.6;
    const DOOR_TOP: f64 = 2.1;
    const CEILING: f64 = 2.5;
    let mut rng = SplitMix64::new(seed ^ 0x0FF1_CE00 ^ attempt.wrapping_mul(0xA076_1D64_78BD_642F));
    let size = N as f64 * ROOM;
    let bounds = Aabb::from_extents([0.0, size, 0.0, size, 0.0, CEILING]);
    // Interior walls: (vertical?, line index 1..N, room along it 0..N).
    let mut walls: Vec<(bool, usize, usize)> = Vec::new();
    for line in 1..N {
        for along in 0..N {
            walls.push((true, line, along));
            walls.push((false, line, along));
        }
    }
    for i in (1..walls.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        walls.swap(i, j);
    }
    // The rooms either side of a wall, as union-find ids `x + N y`.
    let rooms = |&(vertical, line, along): &(bool, usize, usize)| {
        if vertical {
            (line - 1 + N * along, line + N * along)
        } else {
            (along + N * (line - 1), along + N * line)
        }
    };
    let mut parent: Vec<usize> = (0..N * N).collect();
    fn root(p: &mut [usize], mut a: usize) -> usize {
        while p[a] != a {
            p[a] = p[p[a]];
            a = p[a];
        }
        a
    }
    let mut blocks = Vec::new();
    let mut doors = Vec::new();
    for w in &walls {
        let (a, b) = rooms(w);
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        let joins = ra != rb;
        let door = joins || rng.unit() < 0.25;
        if joins {
            parent[ra] = rb;
        }
        let &(vertical, line, along) = w;
        let at = line as f64 * ROOM;
        let (lo, hi) = (along as f64 * ROOM, (along + 1) as f64 * ROOM);
        // A wall piece from `u0` to `u1` along the wall, `z0` to `z1` high.
        let piece = |u0: f64, u1: f64, z0: f64, z1: f64| {
            if vertical {
                Aabb::from_extents([at - WALL, at + WALL, u0, u1, z0, z1])
            } else {
                Aabb::from_extents([u0, u1, at - WALL, at + WALL, z0, z1])
            }
        };
        if door {
            let c = round(rng.range(lo + 0.8, hi - 0.8));
            let (d0, d1) = (c - DOOR_HALF, c + DOOR_HALF);
            blocks.push(piece(lo, d0, 0.0, CEILING));
            blocks.push(piece(d1, hi, 0.0, CEILING));
            blocks.push(piece(d0, d1, DOOR_TOP, CEILING));
            doors.push(piece(d0, d1, 0.0, DOOR_TOP));
        } else {
            blocks.push(piece(lo, hi, 0.0, CEILING));
        }
    }
    let start = Vector3::new(ROOM / 2.0, ROOM / 2.0, 1.0);
    let goal = Vector3::new(size - ROOM / 2.0, size - ROOM / 2.0, 1.0);
    let inflation = DEFAULT_ROBOT_RADIUS + DEFAULT_MARGIN;
    for room in 0..N * N {
        let (x0, y0) = ((room % N) as f64 * ROOM, (room / N) as f64 * ROOM);
        for _ in 0..rng.next_u64() % 3 {
            let (hx, hy) = (rng.range(0.3, 0.8), rng.range(0.3, 0.8));
            let (cx, cy) = (
                rng.range(x0 + WALL + hx, x0 + ROOM - WALL - hx),
                rng.range(y0 + WALL + hy, y0 + ROOM - WALL - hy),
            );
            let b = Aabb::from_extents([
                round(cx - hx),
                round(cx + hx),
                round(cy - hy),
                round(cy + hy),
                0.0,
                round(rng.range(0.75, 1.8)),
            ]);
            // Furniture stands clear of the doorways and of the endpoints.
            let clear_of_doors = doors.iter().all(|d: &Aabb| !b.intersects(&d.inflated(1.0)));
            if clear_of_doors
                && b.distance(&start) > inflation + 0.3
                && b.distance(&goal) > inflation + 0.3
            {
                blocks.push(b);
            }
        }
    }
    let world = World { bounds, blocks };
    let opts = PlanOptions::uniform(DEFAULT_RESOLUTION, inflation);
    plan(&world, start, goal, &opts).ok()?;
    Some(OfficeFloor {
        world,
        start,
        goal,
        doors,
    })
}

/// One repair of a [`RepairWalk`]: D* Lite as it stands when the vehicle has moved and before
/// it hears of the change, the grid after the change, and the changed cells.
pub struct RepairCase {
    /// The search before the change (the start already moved to the vehicle's cell).
    pub dstar: DStarLite,
    /// MPGAA* through the same walk, before the change (start moved likewise).
    pub mpgaa: Mpgaa,
    /// The learned grid after the change (what [`DStarLite::update`] and a fresh A* see).
    pub grid: OccupancyGrid,
    /// The known world after the change (the grid's world).
    pub world: World,
    /// The cells the revealed blocks occupied (padded ids).
    pub changed: Vec<usize>,
    /// How many blocks were revealed (1–5: of 1–5 drawn, those on the vehicle's cell, inside
    /// what the map has, or that would cut it off from the goal are not).
    pub revealed: usize,
    /// The vehicle's (start) cell and the goal cell, and their centres.
    pub start: usize,
    pub goal: usize,
    pub start_pos: Vector3<f64>,
    pub goal_pos: Vector3<f64>,
}

/// A vehicle walking a known map from start to goal along D* Lite's path, and learning on the
/// way of blocks the map lacked: every 1–3 m, 1–5 of them, the first across its path ahead,
/// the others anywhere within the sensor's 5 m. In the forest those are trunks (the first
/// 1.5–4 m ahead). Indoors ([`RepairWorld::Window`], [`RepairWorld::Office`]) the first is the
/// first door (or window pane) the path goes through 1.5–5 m ahead, closed, and if there is
/// none a pillar or a stack of boxes on the path 1.5–4 m ahead; each other one is a door within
/// 5 m closed (one in three, while there are any), else a pillar (0.3–0.6 m across, floor to
/// ceiling) or a box on the floor (0.4–1 m across, 0.4–1.2 m high). A block that would seal the
/// goal off is not revealed (a sealed goal is item 6's case, not a repair's).
/// [`RepairWalk::next_case`] gives the next repair to measure, then [`RepairWalk::apply`] (the
/// same repair, done) moves on. Deterministic by seed: the bench and the expansion tests see
/// the same repairs.
pub struct RepairWalk {
    kind: RepairWorld,
    rng: SplitMix64,
    world: World,
    grid: OccupancyGrid,
    dstar: DStarLite,
    mpgaa: Mpgaa,
    start_cell: usize,
    goal_cell: usize,
    /// The openings still open.
    doors: Vec<Aabb>,
    scratch: SearchScratch,
}

impl RepairWalk {
    /// The walk on forest `seed` of [`million_voxel_spec`] (inflation 0.35 m at 0.1 m): the
    /// first search is done here.
    pub fn new(seed: u64) -> Option<Self> {
        Self::on(RepairWorld::Forest, seed)
    }

    /// The walk of `seed` on `kind` (for [`RepairWorld::Office`] the seed draws the floor too).
    pub fn on(kind: RepairWorld, seed: u64) -> Option<Self> {
        let sc = scene(kind, seed)?;
        let grid = OccupancyGrid::build(
            &sc.world,
            Vector3::repeat(DEFAULT_RESOLUTION),
            DEFAULT_ROBOT_RADIUS + DEFAULT_MARGIN,
        );
        let cell = |p: &Vector3<f64>| grid.index_of(p).map(|i| grid.plin(i));
        let (s, t) = (cell(&sc.start)?, cell(&sc.goal)?);
        let mut dstar = DStarLite::new(&grid, s, t);
        dstar.compute(&grid)?;
        let mut mpgaa = Mpgaa::new(&grid, s, t);
        mpgaa.compute(&grid)?;
        let salt = match kind {
            RepairWorld::Forest => 0x5EED_F0E5,
            RepairWorld::Window => 0x5EED_714D,
            RepairWorld::Office => 0x5EED_0FF1,
        };
        Some(RepairWalk {
            kind,
            rng: SplitMix64::new(seed ^ salt),
            world: sc.world,
            grid,
            dstar,
            mpgaa,
            start_cell: s,
            goal_cell: t,
            doors: sc.doors,
            scratch: SearchScratch::new(),
        })
    }

    /// The grid as the vehicle knows it now.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// Walk 1–3 m further along the path and reveal 1–5 blocks; `None` when the goal is near
    /// (or no longer reachable).
    pub fn next_case(&mut self) -> Option<RepairCase> {
        loop {
            let path = self.dstar.path(&self.grid)?;
            let res = DEFAULT_RESOLUTION;
            let step = (self.rng.range(1.0, 3.0) / res) as usize;
            if path.len() < step + (5.0 / res) as usize {
                return None;
            }
            let here = path[step];
            self.dstar.move_start(here);
            self.mpgaa.move_start(here);
            if let Some(case) = self.reveal(&path, step) {
                return Some(case);
            }
            // Nothing it did not know: no repair, walk on.
            self.dstar.compute(&self.grid)?;
            self.mpgaa.compute(&self.grid)?;
        }
    }

    /// Reveal 1–5 blocks around the vehicle at `path[step]`; `None` when none of them changes
    /// the known grid.
    fn reveal(&mut self, path: &[usize], step: usize) -> Option<RepairCase> {
        let res = DEFAULT_RESOLUTION;
        let here = path[step];
        let at = self.grid.center(self.grid.unplin(here));
        let mut grid = self.grid.clone();
        let mut world = self.world.clone();
        let mut changed = Vec::new();
        let drawn = 1 + (self.rng.next_u64() % 5) as usize;
        let mut revealed = 0;
        for k in 0..drawn {
            let b = match self.kind {
                RepairWorld::Forest => {
                    let c = if k == 0 {
                        let ahead = step + (self.rng.range(1.5, 4.0) / res) as usize;
                        grid.center(grid.unplin(path[ahead.min(path.len() - 1)]))
                    } else {
                        let (r, a) = (
                            self.rng.range(1.0, 5.0),
                            self.rng.range(0.0, std::f64::consts::TAU),
                        );
                        at + Vector3::new(r * a.cos(), r * a.sin(), 0.0)
                    };
                    let (hx, hy) = (self.rng.range(0.1, 0.25), self.rng.range(0.1, 0.25));
                    Aabb::from_extents([c.x - hx, c.x + hx, c.y - hy, c.y + hy, 0.0, 2.5])
                }
                _ if k == 0 => match self.door_ahead(&grid, path, step) {
                    Some(d) => d,
                    None => {
                        let ahead = step + (self.rng.range(1.5, 4.0) / res) as usize;
                        let c = grid.center(grid.unplin(path[ahead.min(path.len() - 1)]));
                        if self.rng.unit() < 0.5 {
                            self.pillar(c)
                        } else {
                            // A stack of boxes up past the path.
                            let (hx, hy) = (self.rng.range(0.2, 0.5), self.rng.range(0.2, 0.5));
                            let top = c.z + self.rng.range(0.3, 0.8);
                            Aabb::from_extents([c.x - hx, c.x + hx, c.y - hy, c.y + hy, 0.0, top])
                        }
                    }
                },
                _ => {
                    let near: Vec<usize> = (0..self.doors.len())
                        .filter(|&i| door_centre_distance(&self.doors[i], &at) <= 5.0)
                        .collect();
                    if !near.is_empty() && self.rng.unit() < 1.0 / 3.0 {
                        let i = near[(self.rng.next_u64() % near.len() as u64) as usize];
                        self.doors.swap_remove(i)
                    } else {
                        let (r, a) = (
                            self.rng.range(1.0, 5.0),
                            self.rng.range(0.0, std::f64::consts::TAU),
                        );
                        let c = at + Vector3::new(r * a.cos(), r * a.sin(), 0.0);
                        if self.rng.unit() < 0.5 {
                            self.pillar(c)
                        } else {
                            let (hx, hy) = (self.rng.range(0.2, 0.5), self.rng.range(0.2, 0.5));
                            let top = self.rng.range(0.4, 1.2);
                            Aabb::from_extents([c.x - hx, c.x + hx, c.y - hy, c.y + hy, 0.0, top])
                        }
                    }
                }
            };
            // A block on the vehicle's own cell would have been seen long before.
            if b.distance(&at) <= grid.inflation() + res {
                continue;
            }
            let mut learned = grid.clone();
            let cells = learned.mark_block(&b);
            if cells.is_empty() {
                continue; // inside what the map has: nothing learned
            }
            if self.scratch.run(&learned, here, self.goal_cell).is_none() {
                continue; // it would seal the goal off
            }
            grid = learned;
            changed.extend(cells);
            world.blocks.push(b);
            revealed += 1;
        }
        if changed.is_empty() {
            return None;
        }
        Some(RepairCase {
            dstar: self.dstar.clone(),
            mpgaa: self.mpgaa.clone(),
            grid,
            world,
            changed,
            revealed,
            start: here,
            goal: self.goal_cell,
            start_pos: at,
            goal_pos: self.grid.center(self.grid.unplin(self.goal_cell)),
        })
    }

    /// The first open door the path goes through 1.5–5 m ahead of `path[step]`, taken off the
    /// open ones.
    fn door_ahead(&mut self, grid: &OccupancyGrid, path: &[usize], step: usize) -> Option<Aabb> {
        let res = DEFAULT_RESOLUTION;
        let (from, to) = (step + (1.5 / res) as usize, step + (5.0 / res) as usize);
        let cells = path.get(from..to.min(path.len()))?;
        let i = cells.iter().find_map(|&c| {
            let p = grid.center(grid.unplin(c));
            self.doors.iter().position(|d| d.inflated(res).contains(&p))
        })?;
        Some(self.doors.swap_remove(i))
    }

    /// A pillar from the floor to the ceiling centred at `c` (0.3–0.6 m across).
    fn pillar(&mut self, c: Vector3<f64>) -> Aabb {
        let (hx, hy) = (self.rng.range(0.15, 0.3), self.rng.range(0.15, 0.3));
        let (z0, z1) = (self.world.bounds.min.z, self.world.bounds.max.z);
        Aabb::from_extents([c.x - hx, c.x + hx, c.y - hy, c.y + hy, z0, z1])
    }

    /// Carry `case` out (update and compute on its grid, for both searches) and make its grid
    /// the known one. The walk follows D* Lite's path.
    pub fn apply(&mut self, case: RepairCase) -> Option<f64> {
        let RepairCase {
            mut dstar,
            mut mpgaa,
            grid,
            world,
            changed,
            ..
        } = case;
        dstar.update(&grid, &changed);
        let c = dstar.compute(&grid);
        mpgaa.update(&grid, &changed);
        mpgaa.compute(&grid);
        self.dstar = dstar;
        self.mpgaa = mpgaa;
        self.grid = grid;
        self.world = world;
        c
    }

    /// The start cell of the walk.
    pub fn start_cell(&self) -> usize {
        self.start_cell
    }
}

/// Horizontal distance from `p` to the middle of a door.
fn door_centre_distance(d: &Aabb, p: &Vector3<f64>) -> f64 {
    let c = (d.min + d.max) / 2.0;
    ((c.x - p.x).powi(2) + (c.y - p.y).powi(2)).sqrt()
}
/// SplitMix64: a small, well-mixed, seedable generator, the same on every platform.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forests_are_reproducible_fair_and_load_as_missions() {
        let spec = ForestSpec::default();
        let mut blocked_lines = 0;
        for seed in 0..20 {
            let f = forest(seed, &spec).expect("the default spec is crossable");
            assert_eq!(forest(seed, &spec), Some(f.clone()), "seed {seed}");
            let m = crate::mission::parse(
                &f.mission_json().to_string(),
                std::path::Path::new("forest.json"),
            )
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            assert_eq!(m.world, f.world);
            assert_eq!((m.start, m.goal), (f.start, f.goal));
            assert!(f.known_path_m >= (f.goal - f.start).norm() - 1e-9);
            let inflation = m.inflation();
            blocked_lines += usize::from(!crate::planner::segment_is_clear(
                &f.world, &f.start, &f.goal, inflation,
            ));
        }
        // Most forests are forests: the straight line is blocked.
        assert!(
            blocked_lines >= 12,
            "{blocked_lines}/20 straight lines blocked"
        );
    }

    #[test]
    fn office_floors_are_reproducible_mazes_with_doors_and_a_million_voxels() {
        for seed in 0..5 {
            let o = office_floor(seed).expect("an office floor is crossable");
            assert_eq!(office_floor(seed), Some(o.clone()), "seed {seed}");
            // A spanning tree of the 25 rooms has 24 doors; loops add some.
            assert!((24..=40).contains(&o.doors.len()), "{}", o.doors.len());
            let grid = OccupancyGrid::build(
                &o.world,
                Vector3::repeat(DEFAULT_RESOLUTION),
                DEFAULT_ROBOT_RADIUS + DEFAULT_MARGIN,
            );
            assert_eq!(grid.cell_count(), 1_000_000);
            // Every open door is passable: its doorway is free of blocks.
            for d in &o.doors {
                assert!(o
                    .world
                    .blocks
                    .iter()
                    .all(|b| !b.intersects(&d.inflated(-1e-6))));
            }
        }
    }
}

/// The random worlds of the incremental searches' property tests (`dstar.rs`, `mpgaa.rs`): one
/// block shape, one path cost, one free-cell draw for both, on [`SplitMix64`].
#[cfg(test)]
pub(crate) mod test_worlds {
    use super::SplitMix64;
    use crate::occupancy::OccupancyGrid;
    use crate::world::Aabb;

    /// A random block inside a `size` world (half-extents 0.2–1.5 m across, 0.3 m up to the
    /// world's height), cut at the floor.
    pub(crate) fn random_block(rng: &mut SplitMix64, size: [f64; 3]) -> Aabb {
        let c = [
            rng.range(0.0, size[0]),
            rng.range(0.0, size[1]),
            rng.range(0.0, size[2]),
        ];
        let h = [
            rng.range(0.2, 1.5),
            rng.range(0.2, 1.5),
            rng.range(0.3, size[2]),
        ];
        Aabb::from_extents([
            c[0] - h[0],
            c[0] + h[0],
            c[1] - h[1],
            c[1] + h[1],
            (c[2] - h[2]).max(0.0),
            c[2] + h[2],
        ])
    }

    /// The length of a grid path through its cells' centres.
    pub(crate) fn grid_cost(path: &[usize], grid: &OccupancyGrid) -> f64 {
        path.windows(2)
            .map(|w| (grid.center(grid.unplin(w[0])) - grid.center(grid.unplin(w[1]))).norm())
            .sum()
    }

    /// A random free cell of `grid` (None after 200 tries).
    pub(crate) fn free_cell(rng: &mut SplitMix64, grid: &OccupancyGrid) -> Option<usize> {
        let d = grid.dims();
        for _ in 0..200 {
            let idx = [
                (rng.next_u64() % d[0] as u64) as usize,
                (rng.next_u64() % d[1] as u64) as usize,
                (rng.next_u64() % d[2] as u64) as usize,
            ];
            if grid.is_free(idx) {
                return Some(grid.plin(idx));
            }
        }
        None
    }
}
