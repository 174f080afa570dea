//! Space-time A* on the voxel grid: one vehicle's path through the map *and* time, against
//! the rules the others impose ([`Rules`]: the prioritised planner's reservation table, or
//! CBS's constraints).
//!
//! Why it exists: both planners of [`super`] search the same graph — states (cell, targets
//! reached) at integer time steps; each step moves to one of the 26 neighbours or waits, at
//! cost 1 — and differ only in what a move may not do. The structure follows
//! libMultiRobotPlanning's `a_star` over `State{time, x, y}` with `isSolution` requiring the
//! arrival to come after the last constraint at the goal (`lastGoalConstraint`), extended
//! with the mission's waypoints as a count of targets reached.
//!
//! The grid is the project's conservative [`OccupancyGrid`] (a free cell's whole box clears the
//! inflated blocks, so the segment between two neighbouring free centres does too); the
//! heuristic is the exact static distance in steps (a breadth-first field per target), so
//! a search away from other vehicles expands little more than its path.

use crate::occupancy::OccupancyGrid;
use crate::world::World;
use nalgebra::Vector3;
use std::collections::{BinaryHeap, HashMap};
use std::hash::{BuildHasherDefault, Hasher};

/// A small fast hasher for integer keys (multiply-rotate; keys are ours, not an attacker's).
#[derive(Default, Clone, Copy)]
pub struct IntHasher(u64);

impl Hasher for IntHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.write_u64(*b as u64);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    fn write_u32(&mut self, v: u32) {
        self.write_u64(v as u64)
    }
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64)
    }
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64)
    }
}

/// A `HashMap` with [`IntHasher`].
pub type IntMap<K, V> = HashMap<K, V, BuildHasherDefault<IntHasher>>;

/// The swarm's graph: a voxel grid and its free cells' neighbour offsets.
#[derive(Debug, Clone)]
pub struct SwarmGrid {
    pub grid: OccupancyGrid,
    dims: [usize; 3],
    free: Vec<bool>,
    /// The 26 neighbour offsets in linear index.
    offsets: [i64; 26],
}

/// A grid cell, as a linear index `i + nx (j + ny k)`.
pub type Cell = u32;

impl SwarmGrid {
    pub fn new(grid: OccupancyGrid) -> Self {
        let dims = grid.dims();
        let mut free = vec![false; dims[0] * dims[1] * dims[2]];
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    free[i + dims[0] * (j + dims[1] * k)] = grid.is_free([i, j, k]);
                }
            }
        }
        let mut offsets = [0i64; 26];
        let mut n = 0;
        for dk in -1i64..=1 {
            for dj in -1i64..=1 {
                for di in -1i64..=1 {
                    if (di, dj, dk) != (0, 0, 0) {
                        offsets[n] = di + dims[0] as i64 * (dj + dims[1] as i64 * dk);
                        n += 1;
                    }
                }
            }
        }
        SwarmGrid {
            grid,
            dims,
            free,
            offsets,
        }
    }

    pub fn len(&self) -> usize {
        self.free.len()
    }

    pub fn is_empty(&self) -> bool {
        self.free.is_empty()
    }

    pub fn is_free(&self, c: Cell) -> bool {
        self.free[c as usize]
    }

    pub fn cell(&self, idx: [usize; 3]) -> Cell {
        (idx[0] + self.dims[0] * (idx[1] + self.dims[1] * idx[2])) as Cell
    }

    pub fn idx(&self, c: Cell) -> [usize; 3] {
        let c = c as usize;
        let (nx, ny) = (self.dims[0], self.dims[1]);
        [c % nx, (c / nx) % ny, c / (nx * ny)]
    }

    pub fn center(&self, c: Cell) -> Vector3<f64> {
        self.grid.center(self.idx(c))
    }

    /// The free cell a legal point joins the grid at (the single-vehicle planner's rule).
    pub fn connect(&self, world: &World, p: &Vector3<f64>) -> Option<Cell> {
        crate::planner::connect(&self.grid, world, p, self.grid.inflation()).map(|i| self.cell(i))
    }

    /// The free 26-neighbours of `c`, then `c` itself (the wait), into `out`.
    pub fn successors(&self, c: Cell, out: &mut Vec<Cell>) {
        out.clear();
        let [i, j, k] = self.idx(c);
        let d = self.dims;
        if (1..d[0] - 1).contains(&i) && (1..d[1] - 1).contains(&j) && (1..d[2] - 1).contains(&k) {
            // Interior: every neighbour exists; only freeness decides.
            for &o in &self.offsets {
                let n = (c as i64 + o) as Cell;
                if self.free[n as usize] {
                    out.push(n);
                }
            }
            out.push(c);
            return;
        }
        for dk in -1i64..=1 {
            for dj in -1i64..=1 {
                for di in -1i64..=1 {
                    if di == 0 && dj == 0 && dk == 0 {
                        continue;
                    }
                    let (a, b, e) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                    if a < 0 || b < 0 || e < 0 {
                        continue;
                    }
                    let (a, b, e) = (a as usize, b as usize, e as usize);
                    if a >= d[0] || b >= d[1] || e >= d[2] {
                        continue;
                    }
                    let n = self.cell([a, b, e]);
                    if self.free[n as usize] {
                        out.push(n);
                    }
                }
            }
        }
        out.push(c);
    }

    /// Steps from every cell to `target` (breadth first over free cells; `u32::MAX`:
    /// unreachable).
    pub fn distance_field(&self, target: Cell) -> Vec<u32> {
        let mut dist = vec![u32::MAX; self.free.len()];
        let mut queue = std::collections::VecDeque::new();
        dist[target as usize] = 0;
        queue.push_back(target);
        let mut next = Vec::with_capacity(27);
        while let Some(c) = queue.pop_front() {
            let dc = dist[c as usize];
            self.successors(c, &mut next);
            for &n in &next {
                if dist[n as usize] == u32::MAX {
                    dist[n as usize] = dc + 1;
                    queue.push_back(n);
                }
            }
        }
        dist
    }
}

/// One vehicle's task on the grid: its start, then its targets (waypoints, goal) in order.
#[derive(Debug, Clone)]
pub struct Task {
    pub start: Vector3<f64>,
    pub start_cell: Cell,
    /// Waypoints then the goal, each with its cell.
    pub targets: Vec<(Vector3<f64>, Cell)>,
    /// Per target, steps from every cell ([`SwarmGrid::distance_field`]).
    pub fields: Vec<Vec<u32>>,
    /// Per target k, the static steps from target k to the goal through the later ones.
    pub rest: Vec<u32>,
}

/// A search state: (cell, targets reached), packed.
pub type Sid = u64;

impl Task {
    pub fn goal(&self) -> Vector3<f64> {
        self.targets.last().unwrap().0
    }

    pub fn goal_cell(&self) -> Cell {
        self.targets.last().unwrap().1
    }

    pub fn sid(cell: Cell, reached: usize) -> Sid {
        ((reached as u64) << 32) | cell as u64
    }

    pub fn cell_of(s: Sid) -> Cell {
        s as u32
    }

    pub fn reached_of(s: Sid) -> usize {
        (s >> 32) as usize
    }

    /// Targets reached after a step into `cell` with `reached` reached before: at most one per
    /// step, so two targets in one cell (or a first target in the start cell) are each flown
    /// to — a step that stays in the cell moves the vehicle from one exact position to the next
    /// ([`Task::position`]) — rather than counted as reached on entering it.
    fn advance(&self, cell: Cell, reached: usize) -> usize {
        if reached < self.targets.len() && self.targets[reached].1 == cell {
            reached + 1
        } else {
            reached
        }
    }

    /// At the start, no target reached yet (even one in the start cell: see [`Task::advance`]).
    pub fn start_sid(&self) -> Sid {
        Self::sid(self.start_cell, 0)
    }

    pub fn goal_sid(&self) -> Sid {
        Self::sid(self.goal_cell(), self.targets.len())
    }

    /// Where the vehicle is in state `s`: exactly at the target it has just reached while it
    /// stays in that target's cell, exactly at its start while in the start cell before any
    /// target, else the cell's centre.
    pub fn position(&self, grid: &SwarmGrid, s: Sid) -> Vector3<f64> {
        let (c, r) = (Self::cell_of(s), Self::reached_of(s));
        if r > 0 && self.targets[r - 1].1 == c {
            self.targets[r - 1].0
        } else if r == 0 && c == self.start_cell {
            self.start
        } else {
            grid.center(c)
        }
    }

    /// Admissible (exact without the others) steps to the goal.
    pub fn heuristic(&self, s: Sid) -> u32 {
        let (c, r) = (Self::cell_of(s), Self::reached_of(s));
        if r >= self.targets.len() {
            return self.fields[self.targets.len() - 1][c as usize];
        }
        self.fields[r][c as usize].saturating_add(self.rest[r])
    }

    /// Builds the task (None: a target unreachable on the static grid, with its index).
    pub fn new(
        grid: &SwarmGrid,
        start: Vector3<f64>,
        start_cell: Cell,
        targets: Vec<(Vector3<f64>, Cell)>,
    ) -> Result<Task, usize> {
        let fields: Vec<Vec<u32>> = targets
            .iter()
            .map(|(_, c)| grid.distance_field(*c))
            .collect();
        let mut rest = vec![0u32; targets.len()];
        for k in (0..targets.len().saturating_sub(1)).rev() {
            let d = fields[k + 1][targets[k].1 as usize];
            if d == u32::MAX {
                return Err(k + 1);
            }
            rest[k] = rest[k + 1] + d;
        }
        if fields[0][start_cell as usize] == u32::MAX {
            return Err(0);
        }
        Ok(Task {
            start,
            start_cell,
            targets,
            fields,
            rest,
        })
    }
}

/// What the other vehicles forbid a searching vehicle.
pub trait Rules {
    /// Whether the move from state `from` (at `a0`) at step `t` to `to` (at `a1`) at `t + 1`
    /// is allowed.
    fn allowed(&self, t: u32, from: Sid, a0: &Vector3<f64>, to: Sid, a1: &Vector3<f64>) -> bool;
    /// The earliest step from which the vehicle may stay at its goal for ever (`None`: never).
    fn earliest_finish(&self) -> Option<u32>;
    /// Steps the search may look ahead beyond its static distance.
    fn horizon_slack(&self) -> u32;
    /// Called once per expanded state before its moves are tested (to gather candidates).
    fn prepare(&mut self, _t: u32, _a0: &Vector3<f64>) {}
}

/// A space-time path: the state and position at every step 0..=arrival (then it stays).
#[derive(Debug, Clone, PartialEq)]
pub struct StPath {
    pub states: Vec<Sid>,
    pub positions: Vec<Vector3<f64>>,
}

impl StPath {
    /// The step it arrives for good (its cost).
    pub fn arrival(&self) -> u32 {
        (self.states.len() - 1) as u32
    }

    /// The position at step `t` (held at the end).
    pub fn at(&self, t: u32) -> Vector3<f64> {
        self.positions[(t as usize).min(self.positions.len() - 1)]
    }

    pub fn state_at(&self, t: u32) -> Sid {
        self.states[(t as usize).min(self.states.len() - 1)]
    }
}

/// Why a search found nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SearchFailure {
    /// Every state within the horizon was tried.
    Exhausted,
    /// The expansion budget ran out.
    Budget,
}

/// The search's budget of expanded states.
pub const MAX_EXPANSIONS: usize = 150_000;

/// Space-time weighted A* for `task` on `grid` under `rules` (f = t + `weight` · h; 1 is
/// optimal, above 1 at most that factor longer and far fewer states where the others make
/// it wait); returns the path and the states expanded.
pub fn search(
    grid: &SwarmGrid,
    task: &Task,
    rules: &mut dyn Rules,
    weight: f64,
) -> Result<(StPath, usize), (SearchFailure, usize)> {
    // f in eighths of a step.
    let w8 = (weight.max(1.0) * 8.0).round() as u64;
    let f = |t: u32, h: u32| 8 * t as u64 + w8 * h as u64;
    let earliest = rules
        .earliest_finish()
        .ok_or((SearchFailure::Exhausted, 0))?;
    let s0 = task.start_sid();
    let h0 = task.heuristic(s0);
    if h0 == u32::MAX {
        return Err((SearchFailure::Exhausted, 0));
    }
    let horizon = h0.max(earliest) + rules.horizon_slack();
    let goal_sid = task.goal_sid();
    struct Node {
        sid: Sid,
        parent: u32,
        pos: Vector3<f64>,
    }
    let mut nodes: Vec<Node> = vec![Node {
        sid: s0,
        parent: u32::MAX,
        pos: task.start,
    }];
    let mut seen: IntMap<(Sid, u32), ()> = IntMap::default();
    seen.insert((s0, 0), ());
    // Max-heap on (−f, t): lowest f first, then the deepest.
    let mut open: BinaryHeap<(std::cmp::Reverse<u64>, u32, u32)> = BinaryHeap::new();
    open.push((std::cmp::Reverse(f(0, h0)), 0, 0));
    let mut next = Vec::with_capacity(27);
    let mut expanded = 0usize;
    while let Some((_, t, id)) = open.pop() {
        let (sid, pos) = (nodes[id as usize].sid, nodes[id as usize].pos);
        if sid == goal_sid && t >= earliest && pos == task.goal() {
            let mut states = Vec::with_capacity(t as usize + 1);
            let mut positions = Vec::with_capacity(t as usize + 1);
            let mut k = id;
            while k != u32::MAX {
                states.push(nodes[k as usize].sid);
                positions.push(nodes[k as usize].pos);
                k = nodes[k as usize].parent;
            }
            states.reverse();
            positions.reverse();
            return Ok((StPath { states, positions }, expanded));
        }
        expanded += 1;
        if expanded > MAX_EXPANSIONS {
            return Err((SearchFailure::Budget, expanded));
        }
        if t >= horizon {
            continue;
        }
        rules.prepare(t, &pos);
        grid.successors(Task::cell_of(sid), &mut next);
        let reached = Task::reached_of(sid);
        for &n in &next {
            let r = task.advance(n, reached);
            let ns = Task::sid(n, r);
            if seen.contains_key(&(ns, t + 1)) {
                continue;
            }
            let h = task.heuristic(ns);
            if h == u32::MAX || t + 1 + h > horizon {
                continue;
            }
            let npos = task.position(grid, ns);
            if !rules.allowed(t, sid, &pos, ns, &npos) {
                continue;
            }
            seen.insert((ns, t + 1), ());
            let nid = nodes.len() as u32;
            nodes.push(Node {
                sid: ns,
                parent: id,
                pos: npos,
            });
            open.push((std::cmp::Reverse(f(t + 1, h)), t + 1, nid));
        }
    }
    Err((SearchFailure::Exhausted, expanded))
}
