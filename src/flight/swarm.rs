//! A swarm flown in one simulated world: every vehicle its own link (its own SITL harness,
//! model and onboard attitude loop) and its own position loop ([`Tracker`]), all stepped at the
//! same control ticks, each autopilot on its own link's state only; judged on the truth.
//!
//! Why it exists: a deconflicted plan ([`crate::swarm`]) is a promise about references; only
//! flying every vehicle at once, in lockstep, shows the vehicles keep it. The per-vehicle part
//! is the single-vehicle pipeline unchanged — [`Tracker`] is the loop of [`super::track`],
//! [`goal_ending`] its stop rule, [`super::metrics`] its score on a [`Prepared`] of the
//! vehicle's own trajectory — and this adds only what a team has: the lockstep and the
//! separation between vehicles, measured on the truth every tick with the one downwash-aware
//! measure ([`separation::separation`]).
//!
//! The simulated vehicles do not touch each other aerodynamically (the SITL has no downwash
//! model), so a vehicle contact is a verdict on the truth: two vehicles closer than
//! [`CONTACT_M`], downwash-aware.
//!
//! Pure: no clock, no I/O.

use super::prepare::Prepared;
use super::track::{goal_ending, Ending, Flight, FlyConfig, Tracker};
use crate::swarm::separation;
use crate::vehicle::VehicleLink;
use nalgebra::Vector3;

/// Two vehicles are in contact when their downwash-aware separation (truth) is below this, m:
/// two CrazyFlie 2.0 rotor discs (92 mm motor span plus 45 mm propellers, about 0.07 m from
/// the centre) touch side by side at 0.14 m; vertically the same measure is 0.35 m, well
/// inside the downwash that knocks the lower vehicle out of the air.
pub const CONTACT_M: f64 = 0.14;

/// The closest two vehicles came in flight (truth, every control tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    /// Downwash-aware separation, m.
    pub separation: f64,
    /// Flight time, s.
    pub time: f64,
    /// The vehicles (indices).
    pub pair: (usize, usize),
}

/// A flown swarm: each vehicle's flight (all with the same ticks) and the closest approach.
#[derive(Debug, Clone)]
pub struct SwarmFlight {
    pub flights: Vec<Flight>,
    /// `None` with fewer than two vehicles.
    pub closest: Option<Approach>,
}

impl SwarmFlight {
    /// The smallest separation over the whole flight (infinite for one vehicle), m.
    pub fn min_separation(&self) -> f64 {
        self.closest.map_or(f64::INFINITY, |c| c.separation)
    }

    /// Whether two vehicles touched ([`CONTACT_M`]).
    pub fn vehicle_contact(&self) -> bool {
        self.min_separation() < CONTACT_M
    }
}

/// Fly `preps[i]` (vehicle i's mission: its start and goal, and its planned trajectory) on
/// `links[i]`, every vehicle one control tick per round, until every vehicle's flight has
/// ended by the single-vehicle stop rule ([`goal_ending`]) or diverged. A vehicle whose flight
/// has ended keeps flying (holding its goal) while the others finish, so it stays in the world
/// and in the separation measure; its ending and `reached_at` are those of its first ending.
pub fn fly_swarm(
    preps: &[Prepared],
    links: &mut [Box<dyn VehicleLink + '_>],
    cfg: &FlyConfig,
) -> anyhow::Result<SwarmFlight> {
    fly_swarm_observed(preps, links, cfg, &[])
}

/// [`fly_swarm`] with vehicle i's ticks (and scene changes) handed to `observers[i]` (the
/// live view, [`crate::view::live::FlightFeed::observers`]) in the loop, as `cfg.observer`
/// watches a single flight; no observers: `cfg.observer`, if any, watches every vehicle.
pub fn fly_swarm_observed(
    preps: &[Prepared],
    links: &mut [Box<dyn VehicleLink + '_>],
    cfg: &FlyConfig,
    observers: &[super::TickObserver],
) -> anyhow::Result<SwarmFlight> {
    anyhow::ensure!(
        preps.len() == links.len(),
        "{} plans for {} vehicles",
        preps.len(),
        links.len()
    );
    anyhow::ensure!(
        observers.is_empty() || observers.len() == links.len(),
        "{} observers for {} vehicles",
        observers.len(),
        links.len()
    );
    let n = preps.len();
    // Each vehicle's configuration: `cfg` with its own observer.
    let cfgs: Vec<FlyConfig> = (0..n)
        .map(|i| {
            let mut c = cfg.clone();
            if let Some(o) = observers.get(i) {
                c.observer = Some(o.clone());
            }
            c
        })
        .collect();
    let mut trackers = Vec::with_capacity(n);
    for (link, c) in links.iter_mut().zip(&cfgs) {
        trackers.push(Tracker::start(link.as_mut(), c)?);
    }
    let mut refs: Vec<_> = preps.iter().map(|p| p.trajectory.clone()).collect();
    let mut endings: Vec<Option<(Ending, f64)>> = vec![None; n];
    let mut closest: Option<Approach> = None;
    let mut at: Vec<Vector3<f64>> = Vec::with_capacity(n);
    while endings.iter().any(Option::is_none) {
        at.clear();
        let mut t = 0.0;
        for i in 0..n {
            let (tick, diverged) = trackers[i].step(&mut refs[i], links[i].as_mut())?;
            t = tick.t;
            // Separation and contact are verdicts on the truth, never on what a vehicle
            // believes: a link that cannot give it cannot fly a judged swarm.
            let truth = tick
                .truth
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("vehicle {} has no truth to judge by", i + 1))?;
            at.push(truth.position);
            if endings[i].is_none() {
                let e = if diverged {
                    Some(Ending::Diverged)
                } else {
                    let t_end = preps[i].trajectory.duration();
                    goal_ending(&preps[i].mission, cfg, &tick, t_end, false, false)
                };
                endings[i] = e.map(|e| (e, tick.t));
            }
        }
        for a in 0..n {
            for b in a + 1..n {
                let s = separation::separation(&at[a], &at[b]);
                if closest.is_none_or(|c| s < c.separation) {
                    closest = Some(Approach {
                        separation: s,
                        time: t,
                        pair: (a, b),
                    });
                }
            }
        }
    }
    let flights = trackers
        .into_iter()
        .zip(endings)
        .map(|(tr, e)| {
            let (ending, t) = e.expect("the loop ran until every vehicle ended");
            let mut f = tr.finish(ending);
            if ending == Ending::ReachedGoal {
                f.reached_at = Some(t);
            }
            f
        })
        .collect();
    Ok(SwarmFlight { flights, closest })
}

/// Vehicle `i`'s mission within a swarm mission: its start, goal and waypoints as a
/// single-vehicle mission (what its [`Prepared`], metrics and stop rule see).
pub fn vehicle_mission(mission: &crate::mission::Mission, i: usize) -> crate::mission::Mission {
    let v = &mission.vehicles[i];
    let mut m = mission.clone();
    m.start = v.start;
    m.goal = v.goal;
    m.waypoints = v.waypoints.clone();
    m.vehicles = Vec::new();
    m
}

/// Each vehicle of a planned swarm as a [`Prepared`] flight of its own planned trajectory
/// ([`super::prepare::prepared_reference`]: its peaks against the believed thrust).
pub fn prepared_vehicles(
    mission: &crate::mission::Mission,
    plan: &crate::swarm::SwarmPlan,
    cfg: &FlyConfig,
) -> Vec<Prepared> {
    plan.vehicles
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let mut p = super::prepare::prepared_reference(
                &vehicle_mission(mission, i),
                cfg,
                v.trajectory.clone(),
            );
            p.dense_path = v.steps.clone();
            p
        })
        .collect()
}
