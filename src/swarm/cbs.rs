//! Conflict-Based Search: the fallback when prioritised planning fails (complete in principle;
//! here bounded by its node budget and by each low-level search's horizon and expansions, so a
//! failure is "none found within them", not a proof that none exists).
//!
//! Why it exists: a fixed priority order can leave a vehicle with no path although the team has
//! one (a corridor swap where the first-planned vehicle runs straight through the only place the
//! other could step aside). CBS (Sharon et al. 2015; the structure of libMultiRobotPlanning's
//! `CBS::search`) plans every vehicle alone, takes the cheapest node of a constraint tree, finds
//! its earliest conflict and splits it into two children, each forbidding one of the two
//! vehicles its part of the conflict and replanning that vehicle alone.
//!
//! Conflicts are the separation ellipsoid's ([`separation::moves_conflict`]) between two moves of
//! one step, so a constraint forbids one vehicle one move (state → state at step t): whatever a
//! solution does, it cannot make both conflicting moves, so the split loses no solution — CBS
//! stays complete (within its node budget) with geometric conflicts, as with "same cell" ones.
//! A constraint on staying at the goal (a move goal → goal) makes the vehicle arrive for good
//! only after it (libMultiRobotPlanning's `lastGoalConstraint`).

use super::separation;
use super::spacetime::{self, IntMap, Rules, Sid, StPath, SwarmGrid, Task};
use nalgebra::Vector3;
use std::collections::BinaryHeap;

/// One vehicle's constraints: moves (step, from, to) it may not make.
#[derive(Debug, Clone, Default)]
struct Constraints {
    moves: IntMap<(u32, Sid, Sid), ()>,
    last_goal: Option<u32>,
    latest: u32,
}

struct ConstraintRules<'a> {
    c: &'a Constraints,
    slack: u32,
}

impl Rules for ConstraintRules<'_> {
    fn allowed(&self, t: u32, from: Sid, _a0: &Vector3<f64>, to: Sid, _a1: &Vector3<f64>) -> bool {
        !self.c.moves.contains_key(&(t, from, to))
    }
    fn earliest_finish(&self) -> Option<u32> {
        Some(self.c.last_goal.map_or(0, |t| t + 1))
    }
    fn horizon_slack(&self) -> u32 {
        self.slack + self.c.latest
    }
}

/// The outcome of [`solve`].
#[derive(Debug, Clone)]
pub struct CbsOutcome {
    pub paths: Vec<StPath>,
    /// Constraint-tree nodes expanded.
    pub nodes: usize,
    /// Low-level states expanded, in total.
    pub expanded: usize,
}

/// Why CBS found nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CbsFailure {
    /// A vehicle has no path even alone (or under its constraints, for every node).
    NoSolution,
    /// The node budget ran out.
    Budget,
}

struct Node {
    cost: u32,
    id: usize,
    paths: Vec<StPath>,
    constraints: Vec<Constraints>,
}

/// Solve for every task at once; `required` is the planning separation, `max_nodes` the
/// constraint-tree budget, `slack` the low-level search's look-ahead beyond its static
/// distance, `weight` its heuristic weight ([`spacetime::search`]; still complete).
pub fn solve(
    grid: &SwarmGrid,
    tasks: &[Task],
    required: f64,
    slack: u32,
    max_nodes: usize,
    weight: f64,
) -> Result<CbsOutcome, (CbsFailure, usize)> {
    let n = tasks.len();
    let mut expanded = 0usize;
    let mut root = Node {
        cost: 0,
        id: 0,
        paths: Vec::with_capacity(n),
        constraints: vec![Constraints::default(); n],
    };
    for (i, task) in tasks.iter().enumerate() {
        let mut rules = ConstraintRules {
            c: &root.constraints[i],
            slack,
        };
        match spacetime::search(grid, task, &mut rules, weight) {
            Ok((p, e)) => {
                expanded += e;
                root.cost += p.arrival();
                root.paths.push(p);
            }
            Err((_, e)) => return Err((CbsFailure::NoSolution, expanded + e)),
        }
    }
    // Max-heap on (−cost, −id): cheapest first, then oldest.
    let mut open: BinaryHeap<(std::cmp::Reverse<u32>, std::cmp::Reverse<usize>)> =
        BinaryHeap::new();
    let mut store: IntMap<usize, Node> = IntMap::default();
    open.push((std::cmp::Reverse(root.cost), std::cmp::Reverse(0)));
    store.insert(0, root);
    let mut next_id = 1;
    let mut nodes = 0;
    while let Some((_, std::cmp::Reverse(id))) = open.pop() {
        let node = store.remove(&id).expect("queued nodes are stored");
        nodes += 1;
        let Some((t, i, j)) = first_conflict(tasks, &node.paths, required) else {
            return Ok(CbsOutcome {
                paths: node.paths,
                nodes,
                expanded,
            });
        };
        if nodes >= max_nodes {
            return Err((CbsFailure::Budget, expanded));
        }
        for agent in [i, j] {
            let mut child = Node {
                cost: node.cost,
                id: next_id,
                paths: node.paths.clone(),
                constraints: node.constraints.clone(),
            };
            next_id += 1;
            let (from, to) = (
                node.paths[agent].state_at(t),
                node.paths[agent].state_at(t + 1),
            );
            let c = &mut child.constraints[agent];
            c.moves.insert((t, from, to), ());
            c.latest = c.latest.max(t + 1);
            let goal = tasks[agent].goal_sid();
            if from == goal && to == goal {
                c.last_goal = Some(c.last_goal.map_or(t, |g| g.max(t)));
            }
            let mut rules = ConstraintRules {
                c: &child.constraints[agent],
                slack,
            };
            match spacetime::search(grid, &tasks[agent], &mut rules, weight) {
                Ok((p, e)) => {
                    expanded += e;
                    child.cost = child.cost - child.paths[agent].arrival() + p.arrival();
                    child.paths[agent] = p;
                    open.push((std::cmp::Reverse(child.cost), std::cmp::Reverse(child.id)));
                    store.insert(child.id, child);
                }
                Err((_, e)) => expanded += e,
            }
        }
    }
    Err((CbsFailure::NoSolution, expanded))
}

/// The earliest conflict among `paths` (each held at its end): (step, i, j), i < j.
pub fn first_conflict(
    tasks: &[Task],
    paths: &[StPath],
    required: f64,
) -> Option<(u32, usize, usize)> {
    let horizon = paths.iter().map(StPath::arrival).max().unwrap_or(0);
    for t in 0..horizon {
        for i in 0..paths.len() {
            let (a0, a1) = (paths[i].at(t), paths[i].at(t + 1));
            for j in i + 1..paths.len() {
                if t >= paths[i].arrival() && t >= paths[j].arrival() {
                    continue;
                }
                let (b0, b1) = (paths[j].at(t), paths[j].at(t + 1));
                if separation::moves_conflict(
                    (&a0, &a1),
                    (&b0, &b1),
                    (&tasks[i].goal(), &tasks[j].goal()),
                    required,
                ) {
                    return Some((t, i, j));
                }
            }
        }
    }
    None
}
