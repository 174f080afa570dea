//! The prioritised planner's reservation table: the space-time paths of the vehicles planned
//! so far, as [`Rules`] for the next one.
//!
//! Why it exists: a vehicle planned after others must avoid them at every step — their
//! positions (vertex conflicts) and their moves (edge conflicts, swaps and crossings), with
//! the separation ellipsoid ([`separation::moves_conflict`]) rather than "the same cell" — and
//! must not park on its goal while one of them will still pass by. Lookups are by a spatial
//! hash per time step, with buckets one conflict reach wide, so a move is tested only against
//! the few vehicles that could reach it.

use super::separation::{self, VERTICAL_SCALE};
use super::spacetime::{IntMap, Rules, Sid, StPath};
use nalgebra::Vector3;

/// The paths reserved so far and their spatial index.
#[derive(Debug, Clone)]
pub struct Reservations {
    required: f64,
    bucket: f64,
    paths: Vec<(StPath, Vector3<f64>)>,
    /// (step, bucket) ([`pack`]) → vehicles whose move from that step starts in the bucket.
    moving: IntMap<u64, Vec<u32>>,
    /// bucket ([`pack`]) → vehicles parked there for good (from their arrival on).
    parked: IntMap<u64, Vec<u32>>,
    /// The longest reserved path's arrival.
    longest: u32,
}

/// The search-time view: the reservations, the searching vehicle's goal and its candidates.
pub struct ReservationRules<'a> {
    pub table: &'a Reservations,
    pub goal: Vector3<f64>,
    pub slack: u32,
    candidates: Vec<u32>,
    t: u32,
}

/// A step and a bucket as one hash key (16 bits each; buckets are metres, steps are < 65536
/// for any search within [`super::spacetime::MAX_EXPANSIONS`]).
fn pack(t: u32, k: [i64; 3]) -> u64 {
    let b = |v: i64| (v + (1 << 15)) as u64 & 0xffff;
    ((t as u64 & 0xffff) << 48) | (b(k[0]) << 32) | (b(k[1]) << 16) | b(k[2])
}

impl Reservations {
    /// An empty table for vehicles that must stay `required` apart (downwash-aware) and move
    /// at most `max_step` per step.
    pub fn new(required: f64, max_step: f64) -> Self {
        Reservations {
            required,
            bucket: required + 2.0 * max_step,
            paths: Vec::new(),
            moving: IntMap::default(),
            parked: IntMap::default(),
            longest: 0,
        }
    }

    /// How near (downwash-aware) two vehicles must start a step to possibly conflict in it.
    fn reach(&self) -> f64 {
        self.bucket
    }

    fn key(&self, p: &Vector3<f64>) -> [i64; 3] {
        [
            (p.x / self.bucket).floor() as i64,
            (p.y / self.bucket).floor() as i64,
            (p.z / VERTICAL_SCALE / self.bucket).floor() as i64,
        ]
    }

    /// Reserve `path` (a vehicle with goal `goal`).
    pub fn add(&mut self, path: StPath, goal: Vector3<f64>) {
        let id = self.paths.len() as u32;
        let arrival = path.arrival();
        for t in 0..arrival {
            let k = self.key(&path.positions[t as usize]);
            self.moving.entry(pack(t, k)).or_default().push(id);
        }
        let k = self.key(&path.at(arrival));
        self.parked.entry(pack(0, k)).or_default().push(id);
        self.longest = self.longest.max(arrival);
        self.paths.push((path, goal));
    }

    pub fn len(&self) -> usize {
        self.paths.len()
    }

    pub fn is_empty(&self) -> bool {
        self.paths.is_empty()
    }

    pub fn longest(&self) -> u32 {
        self.longest
    }

    /// Rules for a vehicle with goal `goal`.
    pub fn rules(&self, goal: Vector3<f64>, slack: u32) -> ReservationRules<'_> {
        ReservationRules {
            table: self,
            goal,
            slack,
            candidates: Vec::new(),
            t: u32::MAX,
        }
    }
}

impl Rules for ReservationRules<'_> {
    fn prepare(&mut self, t: u32, a0: &Vector3<f64>) {
        self.t = t;
        self.candidates.clear();
        let k = self.table.key(a0);
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let b = [k[0] + dx, k[1] + dy, k[2] + dz];
                    if let Some(v) = self.table.moving.get(&pack(t, b)) {
                        self.candidates.extend_from_slice(v);
                    }
                    if let Some(v) = self.table.parked.get(&pack(0, b)) {
                        self.candidates.extend(
                            v.iter()
                                .filter(|&&j| self.table.paths[j as usize].0.arrival() <= t),
                        );
                    }
                }
            }
        }
    }

    fn allowed(&self, t: u32, _from: Sid, a0: &Vector3<f64>, _to: Sid, a1: &Vector3<f64>) -> bool {
        debug_assert_eq!(t, self.t);
        let reach = self.table.reach();
        self.candidates.iter().all(|&j| {
            let (path, goal) = &self.table.paths[j as usize];
            let b0 = path.at(t);
            if separation::separation(a0, &b0) >= reach {
                return true;
            }
            let b1 = path.at(t + 1);
            !separation::moves_conflict(
                (a0, a1),
                (&b0, &b1),
                (&self.goal, goal),
                self.table.required,
            )
        })
    }

    fn earliest_finish(&self) -> Option<u32> {
        let g = self.goal;
        let mut earliest = 0;
        for (path, goal) in &self.table.paths {
            for t in (0..path.arrival()).rev() {
                let (b0, b1) = (path.at(t), path.at(t + 1));
                if separation::moves_conflict((&g, &g), (&b0, &b1), (&g, goal), self.table.required)
                {
                    earliest = earliest.max(t + 1);
                    break;
                }
            }
        }
        Some(earliest)
    }

    fn horizon_slack(&self) -> u32 {
        self.slack + self.table.longest
    }
}
