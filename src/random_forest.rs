//! Seeded random forests: missions for the unknown-map batch of issue 12 item 7, and the
//! million-voxel map of its repair figures (MPGAA* and D* Lite).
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
use crate::planner::{plan, PlanOptions};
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
    /// How many blocks were revealed (1–5).
    pub revealed: usize,
    /// The vehicle's (start) cell and the goal cell, and their centres.
    pub start: usize,
    pub goal: usize,
    pub start_pos: Vector3<f64>,
    pub goal_pos: Vector3<f64>,
}

/// A vehicle walking a known forest from start to goal along D* Lite's path, and learning on
/// the way of trunks the map lacked: every few metres 1–5 new trunks, the first across its path
/// 1.5–4 m ahead, the others anywhere within the sensor's 5 m. [`RepairWalk::next_case`] gives
/// the next repair to measure, then [`RepairWalk::apply`] (the same repair, done) moves on.
/// Deterministic by seed: the bench and the expansion test see the same repairs.
pub struct RepairWalk {
    rng: SplitMix64,
    world: World,
    grid: OccupancyGrid,
    dstar: DStarLite,
    mpgaa: Mpgaa,
    start_cell: usize,
    goal_cell: usize,
}

impl RepairWalk {
    /// The walk on forest `seed` of [`million_voxel_spec`] (inflation 0.35 m at 0.1 m): the
    /// first search is done here.
    pub fn new(seed: u64) -> Option<Self> {
        let spec = million_voxel_spec();
        let f = forest(seed, &spec)?;
        let grid = OccupancyGrid::build(
            &f.world,
            Vector3::repeat(DEFAULT_RESOLUTION),
            DEFAULT_ROBOT_RADIUS + DEFAULT_MARGIN,
        );
        let cell = |p: &Vector3<f64>| grid.index_of(p).map(|i| grid.plin(i));
        let (s, t) = (cell(&f.start)?, cell(&f.goal)?);
        let mut dstar = DStarLite::new(&grid, s, t);
        dstar.compute(&grid)?;
        let mut mpgaa = Mpgaa::new(&grid, s, t);
        mpgaa.compute(&grid)?;
        Some(RepairWalk {
            rng: SplitMix64::new(seed ^ 0x5EED_F0E5),
            world: f.world,
            grid,
            dstar,
            mpgaa,
            start_cell: s,
            goal_cell: t,
        })
    }

    /// The grid as the vehicle knows it now.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// Walk 1–3 m further along the path and reveal 1–5 trunks; `None` when the goal is near
    /// (or no longer reachable).
    pub fn next_case(&mut self) -> Option<RepairCase> {
        let path = self.dstar.path(&self.grid)?;
        let res = DEFAULT_RESOLUTION;
        let step = (self.rng.range(1.0, 3.0) / res) as usize;
        if path.len() < step + (5.0 / res) as usize {
            return None;
        }
        let here = path[step];
        self.dstar.move_start(here);
        self.mpgaa.move_start(here);
        let at = self.grid.center(self.grid.unplin(here));
        let mut grid = self.grid.clone();
        let mut world = self.world.clone();
        let mut changed = Vec::new();
        let revealed = 1 + (self.rng.next_u64() % 5) as usize;
        for k in 0..revealed {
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
            let b = Aabb::from_extents([c.x - hx, c.x + hx, c.y - hy, c.y + hy, 0.0, 2.5]);
            // A trunk on the vehicle's own cell would have been seen long before.
            if b.distance(&at) <= grid.inflation() + res {
                continue;
            }
            changed.extend(grid.mark_block(&b));
            world.blocks.push(b);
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
