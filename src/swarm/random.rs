//! Seeded random swarms in a map, for `batch --random-swarms`: vehicles with starts and goals
//! drawn uniformly in the map's bounds where the map leaves room.
//!
//! Why it exists: zero separation violations is a claim over many teams, not a few hand-made
//! ones; this draws them the same way on every machine (the crate's [`SplitMix64`]). Pure.

use super::separation;
use crate::mission::SwarmVehicle;
use crate::random_forest::SplitMix64;
use crate::world::World;
use nalgebra::Vector3;

/// How many points a draw tries before it gives up on a map too full for the team.
pub const MAX_TRIES: usize = 100_000;

/// `n` vehicles in `world` from `seed`: each start and goal with at least `clearance` to the
/// map (blocks and bounds), the starts (and the goals) pairwise at least `spacing` apart
/// (downwash-aware). `None` when the map has no room for them.
pub fn random_swarm(
    world: &World,
    n: usize,
    seed: u64,
    clearance: f64,
    spacing: f64,
) -> Option<Vec<SwarmVehicle>> {
    let mut rng = SplitMix64::new(seed);
    let b = world.bounds;
    let mut tries = 0;
    let mut point = |taken: &[Vector3<f64>]| {
        while tries < MAX_TRIES {
            tries += 1;
            let p = Vector3::new(
                rng.range(b.min.x, b.max.x),
                rng.range(b.min.y, b.max.y),
                rng.range(b.min.z, b.max.z),
            );
            if world.clearance(&p) >= clearance
                && taken
                    .iter()
                    .all(|q| separation::separation(&p, q) >= spacing)
            {
                return Some(p);
            }
        }
        None
    };
    let (mut starts, mut goals) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        starts.push(point(&starts)?);
        goals.push(point(&goals)?);
    }
    Some(
        starts
            .into_iter()
            .zip(goals)
            .map(|(start, goal)| SwarmVehicle {
                start,
                goal,
                waypoints: Vec::new(),
            })
            .collect(),
    )
}
