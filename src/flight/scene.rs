//! What a replanning flight's reference knows and flies, taken in the loop when it changes, for
//! the view ([`crate::view`]: `{p}/known_map`, `{p}/plan`, `{p}/replans`, live and in
//! `flight.mcap`).
//!
//! Why it exists: the learned map and the repaired plans live inside the
//! [`super::replan::Replanner`] and change in flight; the view must show each of them without
//! the loop paying for more than a copy now and then. [`SceneTracker`] asks the reference
//! after every tick whether anything changed ([`super::Reference::picture`]'s revision), and
//! takes a [`SceneChange`] at every repair at once and otherwise at most every
//! [`SCENE_PERIOD_S`] of flight time while the learned map changes (it changes with most
//! range scans). The loop hands the change to the observer (a `try_send`) and, when asked,
//! keeps it in [`super::Flight::scene`] for the log.

use super::replan::Replan;
use super::Tick;
use crate::trajectory::Trajectory;
use crate::world::Aabb;
use nalgebra::Vector3;
use std::sync::Arc;

/// Between two changes of the learned map alone, at least this much flight time, s (5 Hz).
pub const SCENE_PERIOD_S: f64 = 0.2;

/// What a replanning reference knows and flies at one tick (borrowed from it).
#[derive(Debug, Clone, Copy)]
pub struct Picture<'a> {
    /// Changes with every change of the learned map or the plan.
    pub revision: u64,
    pub learned: &'a [Aabb],
    pub replans: &'a [Replan],
    /// The plan flown now: A* path, pruned waypoints, trajectory, flight time it starts at.
    pub dense: &'a [Vector3<f64>],
    pub waypoints: &'a [Vector3<f64>],
    pub trajectory: &'a Trajectory,
    pub t0: f64,
    /// Where the reference holds instead of flying `trajectory` (braking, no path, a
    /// failsafe, a lost sensor), if it does.
    pub hold: Option<Vector3<f64>>,
}

/// A repair of the plan, as the view draws it.
#[derive(Debug, Clone)]
pub struct Repair {
    /// The repair (when, where it started, its cost).
    pub replan: Replan,
    /// Its A* path (from the reference then to the goal) and pruned waypoints.
    pub dense: Vec<Vector3<f64>>,
    pub waypoints: Vec<Vector3<f64>>,
    /// The trajectory flown from the repair on.
    pub trajectory: Trajectory,
}

/// One change of what the reference knows or flies.
#[derive(Debug, Clone)]
pub struct SceneChange {
    /// Flight time, s.
    pub t: f64,
    /// The vehicle's clock at that tick, s (the view's log time).
    pub time: f64,
    /// Every obstacle box learned so far.
    pub learned: Arc<Vec<Aabb>>,
    /// Where each repair so far started (the reference then).
    pub replans: Vec<Vector3<f64>>,
    /// A repair made since the last change (`None`: the learned map alone changed).
    pub repair: Option<Arc<Repair>>,
    /// Where the reference holds now instead of flying the last plan, if it does.
    pub hold: Option<Vector3<f64>>,
}

/// Takes a [`SceneChange`] when the reference's picture changed. See the module doc.
#[derive(Debug, Default)]
pub struct SceneTracker {
    on: bool,
    revision: u64,
    replans: usize,
    last_t: Option<f64>,
    log: Vec<SceneChange>,
    keep: bool,
}

impl SceneTracker {
    /// A tracker that takes changes if `on`, and keeps them for the flight's log if `keep`.
    pub fn new(on: bool, keep: bool) -> Self {
        SceneTracker {
            on: on || keep,
            keep,
            ..SceneTracker::default()
        }
    }

    /// After `tick`: a change if `picture` changed (a repair at once; the learned map alone at
    /// most every [`SCENE_PERIOD_S`], or at once when `last`: the flight's final tick).
    pub fn poll(
        &mut self,
        picture: Option<Picture<'_>>,
        tick: &Tick,
        last: bool,
    ) -> Option<&SceneChange> {
        let p = picture.filter(|_| self.on)?;
        if p.revision == self.revision {
            return None;
        }
        let repaired = p.replans.len() != self.replans;
        let due = self.last_t.is_none_or(|t0| tick.t - t0 >= SCENE_PERIOD_S);
        if !(repaired || due || last) {
            return None;
        }
        self.revision = p.revision;
        self.last_t = Some(tick.t);
        let repair = (repaired && !p.replans.is_empty()).then(|| {
            Arc::new(Repair {
                replan: *p.replans.last().expect("not empty"),
                dense: p.dense.to_vec(),
                waypoints: p.waypoints.to_vec(),
                trajectory: p.trajectory.clone(),
            })
        });
        self.replans = p.replans.len();
        let change = SceneChange {
            t: tick.t,
            time: tick.state.time.secs(),
            learned: Arc::new(p.learned.to_vec()),
            replans: p.replans.iter().map(|r| Vector3::from(r.at)).collect(),
            repair,
            hold: p.hold,
        };
        // Kept for the log, or only the latest (what the observer is handed).
        if !self.keep {
            self.log.clear();
        }
        self.log.push(change);
        self.log.last()
    }

    /// The changes taken (empty unless kept).
    pub fn into_log(mut self) -> Vec<SceneChange> {
        if !self.keep {
            self.log.clear();
        }
        self.log
    }
}
