//! The airspace a swarm's commanders share: every vehicle's committed motion.
//!
//! Why it exists: `serve SWARM.json` flies several vehicles, each planning its own missions as
//! a GCS uploads them. A plan for one vehicle must not meet the others — so each commander
//! publishes what it will do ([`Motion`]: the stages it flies from an absolute sim time, or
//! where it stands or holds), and a finished plan is checked against everyone else's before it
//! is flown ([`Check`], searched off the loop by the plan job, confirmed on it): at every 10 ms sample ([`separation::SAMPLE_S`]) of the whole
//! horizon, with the downwash-aware measure ([`separation::separation`]) and the mission's
//! `separation_m`. A conflict is repaired by a start delay (the vehicle holds at its start —
//! after its climb when it takes off — before flying) or the plan is refused with the vehicle
//! it meets named; never flown on hope. An accepted plan is committed at once, so the next
//! plan of any vehicle sees it.
//!
//! Stages end on measured arrival, so a vehicle runs a little behind its nominal times; the
//! check allows each other vehicle to be anywhere it will be within [`TIME_TOLERANCE_S`] of
//! the instant (a tube around its motion), so drift of that size cannot bring two vehicles
//! closer than the separation. A vehicle off by more re-publishes (its stage ends late, a
//! failsafe hold, a touchdown): every commit bumps a generation, and on a change each flying
//! commander checks its own committed motion against the others' ([`guard`], one atomic load
//! per tick otherwise); one that would meet another holds and plans again with a delay. Pure:
//! time is sim time passed in; the lock is the only shared state.

use super::navigator::{Stage, StageKind};
use crate::swarm::separation;
use crate::trajectory::Trajectory;
use nalgebra::Vector3;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// How far (s) a vehicle may be off its committed times either way when checked.
pub const TIME_TOLERANCE_S: f64 = 1.0;
/// The tolerance (s) of the guard ([`guard`]): a re-published motion is checked with half the
/// plan check's, so a vehicle up to this late on a plan checked with [`TIME_TOLERANCE_S`] is
/// still inside what that check allowed (no churn from ordinary lateness); more is news.
pub const GUARD_TOLERANCE_S: f64 = 0.5;
/// The longest start delay the repair gives a plan, s.
pub const MAX_DELAY_S: f64 = 30.0;
/// The delay search's step, s.
pub const DELAY_STEP_S: f64 = 0.1;
/// The check never looks further ahead than this, s (a loiter without end stays put).
const HORIZON_S: f64 = 600.0;

/// What a vehicle has committed to: at `rest` until sim time `start`, then `pieces` in order
/// (each a trajectory and a hold at its end, s; ∞: for good), then at the last end.
#[derive(Debug, Clone)]
pub struct Motion {
    pub start: f64,
    pub rest: Vector3<f64>,
    pub pieces: Vec<(Trajectory, f64)>,
}

impl Motion {
    /// Standing (landed, holding) at `p`.
    pub fn at(p: Vector3<f64>) -> Motion {
        Motion {
            start: 0.0,
            rest: p,
            pieces: Vec::new(),
        }
    }

    /// The stages flown from `start` on, from `rest`.
    pub(super) fn of_stages(start: f64, rest: Vector3<f64>, stages: &[Stage]) -> Motion {
        Motion {
            start,
            rest,
            pieces: stages.iter().map(|s| (s.traj.clone(), s.hold_s)).collect(),
        }
    }

    /// Where it is at sim time `t`.
    pub fn position(&self, t: f64) -> Vector3<f64> {
        let mut tau = t - self.start;
        if tau < 0.0 {
            return self.rest;
        }
        let mut last = self.rest;
        for (traj, hold) in &self.pieces {
            let d = traj.duration();
            if tau <= d {
                return traj.position(tau);
            }
            last = traj.position(d);
            tau -= d;
            if tau <= *hold {
                return last;
            }
            tau -= hold;
        }
        last
    }

    /// When it stops moving for good (sim time; the start for a standing one).
    pub fn end(&self) -> f64 {
        let mut t = self.start;
        for (traj, hold) in &self.pieces {
            t += traj.duration();
            if !hold.is_finite() {
                return t;
            }
            t += hold;
        }
        t
    }
}

/// Every vehicle's committed motion, shared by their commanders (cheap to clone).
#[derive(Debug, Clone)]
pub struct Airspace {
    slots: Arc<Mutex<Vec<Motion>>>,
    /// Bumped on every commit: a commander re-checks its own motion when it changed.
    generation: Arc<AtomicU64>,
}

impl Airspace {
    /// An airspace for `n` vehicles (each commander commits its own on joining).
    pub fn new(n: usize) -> Airspace {
        Airspace {
            slots: Arc::new(Mutex::new(vec![Motion::at(Vector3::zeros()); n])),
            generation: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Commit vehicle `i`'s motion.
    pub fn commit(&self, i: usize, m: Motion) {
        let mut s = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(slot) = s.get_mut(i) {
            *slot = m;
        }
        self.generation.fetch_add(1, Ordering::Release);
    }

    /// How many commits there have been (one atomic load: cheap on every tick).
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }

    /// Every vehicle's motion but `i`'s, with its index.
    pub fn others(&self, i: usize) -> Vec<(usize, Motion)> {
        let s = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        s.iter()
            .enumerate()
            .filter(|(k, _)| *k != i)
            .map(|(k, m)| (k, m.clone()))
            .collect()
    }

    /// Vehicle `i`'s committed motion.
    pub fn motion(&self, i: usize) -> Option<Motion> {
        let s = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        s.get(i).cloned()
    }
}

/// Where a plan meets another vehicle: which (index), how close (m, downwash-aware) and when
/// (s after the plan's start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conflict {
    pub other: usize,
    pub separation: f64,
    pub time: f64,
}

/// A ball in downwash-scaled space: centre and radius.
type Ball = (Vector3<f64>, f64);

/// How many of `stages` a start delay comes after: a climb (the vehicle takes off, then
/// waits in the air), else none.
pub(super) fn delay_index(stages: &[Stage]) -> usize {
    usize::from(stages.first().is_some_and(|s| s.kind == StageKind::Climb))
}

/// Samples of the tube around another vehicle's motion are built from boxes of this many
/// samples (the tube is then up to this many samples wider: conservative).
const TUBE_BLOCK: usize = 10;

/// A plan (`mine`: the pieces of a [`Motion`] starting at `now`) against every other vehicle's
/// committed motion, ready to be asked about any start delay: the plan's 10 ms samples, and
/// each other vehicle as a tube — per sample, the box of where it is within
/// [`TIME_TOLERANCE_S`] of that instant (downwash-scaled), as centre and half-diagonal. The
/// delay goes after the first `after` pieces (a climb). The horizon reaches past the end of
/// everyone's motion (a plan that parks where another will later pass meets it).
pub struct Check {
    prefix: Vec<Vector3<f64>>,
    wait_at: Vector3<f64>,
    suffix: Vec<Vector3<f64>>,
    tubes: Vec<(usize, Vec<Ball>)>,
    required: f64,
}

fn steps(s: f64) -> usize {
    (s / separation::SAMPLE_S).round().max(0.0) as usize
}

fn scaled(p: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(p.x, p.y, p.z / separation::VERTICAL_SCALE)
}

impl Check {
    pub fn new(
        now: f64,
        rest: Vector3<f64>,
        mine: &[(Trajectory, f64)],
        after: usize,
        others: &[(usize, Motion)],
        required: f64,
    ) -> Check {
        Check::build(
            now,
            rest,
            mine,
            after,
            others,
            required,
            TIME_TOLERANCE_S,
            MAX_DELAY_S,
        )
    }

    /// [`Check::new`] with the time tolerance and the longest delay asked about.
    #[allow(clippy::too_many_arguments)]
    fn build(
        now: f64,
        rest: Vector3<f64>,
        mine: &[(Trajectory, f64)],
        after: usize,
        others: &[(usize, Motion)],
        required: f64,
        tolerance: f64,
        max_delay: f64,
    ) -> Check {
        let dt = separation::SAMPLE_S;
        let sample_pieces = |pieces: &[(Trajectory, f64)], from: Vector3<f64>| {
            let m = Motion {
                start: 0.0,
                rest: from,
                pieces: pieces.to_vec(),
            };
            let n = steps(m.end().min(HORIZON_S)) + 1;
            (0..=n)
                .map(|k| m.position(k as f64 * dt))
                .collect::<Vec<_>>()
        };
        let after = after.min(mine.len());
        let prefix = sample_pieces(&mine[..after], rest);
        let wait_at = *prefix.last().unwrap_or(&rest);
        let suffix = sample_pieces(&mine[after..], wait_at);
        let others_end = others
            .iter()
            .map(|(_, m)| m.end() - now)
            .fold(0.0, f64::max)
            .min(HORIZON_S);
        let horizon =
            (prefix.len() + steps(max_delay) + suffix.len()).max(steps(others_end) + 1) + 1;
        let w = steps(tolerance);
        let tubes = others
            .iter()
            .map(|(i, m)| {
                let pos: Vec<Vector3<f64>> = (0..horizon + 2 * w)
                    .map(|k| scaled(m.position(now + (k as f64 - w as f64) * dt)))
                    .collect();
                let blocks: Vec<(Vector3<f64>, Vector3<f64>)> = pos
                    .chunks(TUBE_BLOCK)
                    .map(|c| {
                        let lo = c.iter().fold(c[0], |a, p| a.inf(p));
                        let hi = c.iter().fold(c[0], |a, p| a.sup(p));
                        (lo, hi)
                    })
                    .collect();
                let tube = (0..horizon)
                    .map(|k| {
                        let win = &blocks[k / TUBE_BLOCK..=((k + 2 * w) / TUBE_BLOCK)];
                        let lo = win.iter().fold(win[0].0, |a, b| a.inf(&b.0));
                        let hi = win.iter().fold(win[0].1, |a, b| a.sup(&b.1));
                        ((lo + hi) / 2.0, (hi - lo).norm() / 2.0)
                    })
                    .collect();
                (*i, tube)
            })
            .collect();
        Check {
            prefix,
            wait_at,
            suffix,
            tubes,
            required,
        }
    }

    fn mine_at(&self, k: usize, d: usize) -> Vector3<f64> {
        if k < self.prefix.len() {
            return self.prefix[k];
        }
        let k = k - self.prefix.len();
        if k < d {
            return self.wait_at;
        }
        self.suffix[(k - d).min(self.suffix.len() - 1)]
    }

    /// The conflict of the plan delayed `delay_s` (whole samples), if it has one: the other
    /// vehicle whose tube it comes within the separation of — with `closest`, the closest
    /// approach to the first such vehicle; else the first sample found (a yes/no answer).
    pub fn conflict(&self, delay_s: f64, closest: bool) -> Option<Conflict> {
        self.conflict_from(delay_s, closest, 0)
    }

    /// [`Check::conflict`] from sample `from` on (what comes before is flown already).
    fn conflict_from(&self, delay_s: f64, closest: bool, from: usize) -> Option<Conflict> {
        let d = steps(delay_s);
        let dt = separation::SAMPLE_S;
        let mut found: Option<Conflict> = None;
        for (i, tube) in &self.tubes {
            for (k, (c, r)) in tube.iter().enumerate().skip(from) {
                let s = (scaled(self.mine_at(k, d)) - c).norm() - r;
                if s < self.required && found.is_none_or(|f| f.other == *i && s < f.separation) {
                    found = Some(Conflict {
                        other: *i,
                        separation: s.max(0.0),
                        time: k as f64 * dt,
                    });
                    if !closest {
                        return found;
                    }
                }
            }
            if found.is_some() {
                return found;
            }
        }
        found
    }

    /// The smallest start delay (a multiple of [`DELAY_STEP_S`], at most [`MAX_DELAY_S`]) with
    /// no conflict; Err: the closest conflict without a delay.
    pub fn search(&self) -> Result<f64, Conflict> {
        if self.conflict(0.0, false).is_none() {
            return Ok(0.0);
        }
        let n = (MAX_DELAY_S / DELAY_STEP_S).round() as usize;
        (1..=n)
            .map(|j| j as f64 * DELAY_STEP_S)
            .find(|&d| self.conflict(d, false).is_none())
            .ok_or_else(|| self.conflict(0.0, true).expect("a conflict without delay"))
    }
}

/// [`Check::search`] of a plan starting at `now` from `rest`.
pub fn find_delay(
    now: f64,
    rest: Vector3<f64>,
    mine: &[(Trajectory, f64)],
    after: usize,
    others: &[(usize, Motion)],
    required: f64,
) -> Result<f64, Conflict> {
    Check::new(now, rest, mine, after, others, required).search()
}

/// The guard: a vehicle's committed motion `mine` (flown since `mine.start`), from sim time
/// `now` on, against every other vehicle's — as the plan check does, with
/// [`GUARD_TOLERANCE_S`]. The closest approach to the first vehicle it meets (time: s from
/// `now`), if it meets one.
pub fn guard(
    mine: &Motion,
    now: f64,
    others: &[(usize, Motion)],
    required: f64,
) -> Option<Conflict> {
    let check = Check::build(
        mine.start,
        mine.rest,
        &mine.pieces,
        0,
        others,
        required,
        GUARD_TOLERANCE_S,
        0.0,
    );
    let from = steps(now - mine.start);
    check.conflict_from(0.0, true, from).map(|c| Conflict {
        time: c.time - from as f64 * separation::SAMPLE_S,
        ..c
    })
}

/// What a plan job needs to check its plan against the others: when it was made (sim time),
/// their committed motion then, and the separation.
#[derive(Debug, Clone)]
pub struct Traffic {
    pub now: f64,
    pub others: Vec<(usize, Motion)>,
    pub required: f64,
}

#[cfg(test)]
mod tests {
    //! Two commanders of one swarm file in one airspace, each on its own in-process vehicle,
    //! stepped tick for tick (as the loop's seats), planning inline.
    use super::super::tests::{reached, request, run, texts};
    use super::super::*;
    use super::Airspace;
    use crate::control::Gains;
    use crate::swarm::separation::separation;
    use crate::vehicle::in_process::InProcessVehicle;
    use crate::vehicle::VehicleLink;
    use qp_sitl::link::SitlConfig;

    /// Vehicles 1 and 2 of the crossing fixture cross at the map's centre.
    fn cross() -> Mission {
        crate::mission::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/serve_swarm/cross3.json"
        ))
        .unwrap()
    }

    struct Seat {
        c: Commander,
        v: InProcessVehicle,
        events: Vec<Event>,
    }

    /// Vehicles 0 and 1 of the fixture, landed at their homes, in one airspace.
    fn two() -> (Vec<Seat>, f64) {
        let m = cross();
        let air = Airspace::new(2);
        let seats = (0..2)
            .map(|i| {
                let m = crate::flight::swarm::vehicle_mission(&m, i);
                let params = VehicleParams::preset("crazyflie").unwrap();
                let ground = m.world.bounds.min.z;
                let home = Vector3::new(m.start.x, m.start.y, ground);
                let mut sc = SitlConfig::new(params.clone(), VehicleState::at_rest(home));
                sc.ground_height = Some(ground);
                let t = Tuning::for_mission(&m, Gains::tuned(), &home);
                let steps = Commander::file_mission(&m);
                let mut c = Commander::new(&m, params, t, home, ground, steps);
                c.join_airspace(air.clone(), i, m.separation_m);
                Seat {
                    c,
                    v: InProcessVehicle::from_config(&sc).unwrap(),
                    events: Vec::new(),
                }
            })
            .collect();
        (seats, m.separation_m)
    }

    /// Step every seat `ticks` ticks, tick for tick; the closest the two came (truth).
    fn step(seats: &mut [Seat], ticks: usize) -> f64 {
        let mut closest = f64::INFINITY;
        for _ in 0..ticks {
            for s in seats.iter_mut() {
                let e = run(&mut s.c, &mut s.v, WallTime::ZERO, 1);
                s.events.extend(e);
                // Plans a tick started (the guard's) run inline, as requests' do.
                for job in s.c.take_plan_jobs() {
                    s.c.plan_finished(job.run());
                }
                s.events.extend(s.c.take_events());
            }
            let p: Vec<_> = seats
                .iter()
                .map(|s| s.v.truth().unwrap().position)
                .collect();
            closest = closest.min(separation(&p[0], &p[1]));
        }
        closest
    }

    /// [`two`], a few ticks on the ground, then both armed.
    fn two_armed() -> (Vec<Seat>, f64) {
        let (mut seats, sep) = two();
        step(&mut seats, 5);
        for s in seats.iter_mut() {
            ask(s, Request::Arm { force: false }).unwrap();
        }
        (seats, sep)
    }

    /// Step a second at a time until `done`, at most `seconds`; the closest the two came
    /// meanwhile (truth).
    fn fly_until(seats: &mut [Seat], seconds: usize, done: impl Fn(&[Seat]) -> bool) -> f64 {
        let mut closest = f64::INFINITY;
        for _ in 0..seconds {
            closest = closest.min(step(seats, 100));
            if done(seats) {
                break;
            }
        }
        closest
    }

    /// [`fly_until`] every vehicle has disarmed.
    fn fly_out(seats: &mut [Seat], seconds: usize) -> f64 {
        fly_until(seats, seconds, |seats| {
            seats.iter().all(|s| !s.c.is_armed())
        })
    }

    /// Every vehicle reached each of its items in order, landed and disarmed.
    fn assert_all_flown(seats: &[Seat]) {
        for s in seats {
            let n = s.c.mission.len() as u16;
            assert_eq!(reached(&s.events), (0..n).collect::<Vec<_>>());
            assert!(!s.c.is_armed(), "landed and disarmed");
        }
    }

    fn ask(s: &mut Seat, r: Request) -> Result<(), Rejection> {
        let r = request(&mut s.c, &mut s.v, WallTime::ZERO, r);
        s.events.extend(s.c.take_events());
        r
    }

    #[test]
    fn a_crossing_mission_is_delayed_behind_the_committed_one_and_both_keep_apart() {
        let (mut seats, sep) = two_armed();
        ask(&mut seats[0], Request::MissionStart { first: None }).unwrap();
        let first = texts(&seats[0].events);
        assert!(
            !first.iter().any(|t| t.contains("delayed")),
            "vehicle 1 had nobody in its way: {first:?}"
        );
        let mut closest = step(&mut seats, 20);
        // Vehicle 2's straight path crosses vehicle 1's at the centre at the same time.
        ask(&mut seats[1], Request::MissionStart { first: None }).unwrap();
        let second = texts(&seats[1].events);
        assert!(
            second.iter().any(|t| t.starts_with("start delayed")),
            "{second:?}"
        );
        closest = closest.min(fly_out(&mut seats, 60));
        assert_all_flown(&seats);
        eprintln!("closest {closest:.3} m (required {sep} m); vehicle 2: {second:?}");
        assert!(closest >= sep, "closest {closest:.3} m < {sep} m");
    }

    #[test]
    fn a_vehicle_running_late_into_a_committed_one_holds_and_both_keep_apart() {
        use super::super::navigator::{Job, StageKind};
        let (mut seats, sep) = two_armed();
        ask(&mut seats[0], Request::MissionStart { first: None }).unwrap();
        let mut closest = step(&mut seats, 20);
        ask(&mut seats[1], Request::MissionStart { first: None }).unwrap();
        let second = texts(&seats[1].events);
        let delayed: f64 = second
            .iter()
            .find_map(|t| t.strip_prefix("start delayed "))
            .and_then(|t| t.split(' ').next())
            .and_then(|d| d.parse().ok())
            .unwrap_or_else(|| panic!("vehicle 2 waits behind vehicle 1: {second:?}"));
        // Vehicle 1 runs late by vehicle 2's delay: it hovers that much longer at the top of
        // its climb (as after a hold), which the others learn only when the climb ends —
        // vehicle 2's delay, checked against the old times, then puts both at the crossing.
        let Job::Stages(st) = &mut seats[0].c.job else {
            panic!("vehicle 1 flies its mission")
        };
        assert_eq!(st[0].kind, StageKind::Climb);
        st[0].hold_s += delayed;
        closest = closest.min(fly_out(&mut seats, 80));
        let first = texts(&seats[0].events);
        eprintln!(
            "closest {closest:.3} m (required {sep} m); vehicle 1: {first:?}; vehicle 2: {:?}",
            texts(&seats[1].events)
        );
        assert!(
            first
                .iter()
                .any(|t| t.starts_with("holding: would meet sysid 2 (")),
            "vehicle 1, late, holds: {first:?}"
        );
        assert_all_flown(&seats);
        assert!(closest >= sep, "closest {closest:.3} m < {sep} m");
    }

    /// The guard's replan that finds no delay: vehicle 1, running a minute late (as after a
    /// long hold nobody was told of), would fly through the centre where vehicle 2 has since
    /// parked for good (its reposition checked against vehicle 1's on-time motion). The guard
    /// holds vehicle 1, no delay within the search clears vehicle 2, so the replan is refused
    /// with the reason — and vehicle 1 keeps holding where it was, armed, never nearer.
    #[test]
    fn a_late_vehicle_whose_way_is_parked_on_for_good_is_refused_and_keeps_holding() {
        use super::super::navigator::{Job, StageKind};
        let (mut seats, sep) = two_armed();
        ask(&mut seats[0], Request::MissionStart { first: None }).unwrap();
        let Job::Stages(st) = &mut seats[0].c.job else {
            panic!("vehicle 1 flies its mission")
        };
        assert_eq!(st[0].kind, StageKind::Climb);
        st[0].hold_s += 60.0;
        ask(&mut seats[1], Request::Takeoff { z: Some(1.0) }).unwrap();
        // By vehicle 1's committed (on-time) motion it has crossed and landed by 20 s.
        let mut closest = step(&mut seats, 2000);
        ask(
            &mut seats[1],
            Request::Reposition {
                target: [Some(3.0), Some(3.0), Some(1.0)],
            },
        )
        .unwrap();
        closest = closest.min(step(&mut seats, 1000));
        let parked = seats[1].v.truth().unwrap().position;
        assert!(
            (parked - Vector3::new(3.0, 3.0, 1.0)).norm() < 0.1,
            "vehicle 2 parked at the centre: {parked:?}"
        );
        let refused = |s: &Seat| {
            texts(&s.events)
                .iter()
                .any(|t| t.starts_with("plan refused: meets sysid 2 ("))
        };
        // Vehicle 1's climb ends at about 62 s.
        closest = closest.min(fly_until(&mut seats, 60, |seats| refused(&seats[0])));
        let first = texts(&seats[0].events);
        assert!(
            first
                .iter()
                .any(|t| t.starts_with("holding: would meet sysid 2 (")),
            "vehicle 1, late, holds: {first:?}"
        );
        assert!(
            refused(&seats[0]),
            "no delay clears a vehicle parked for good: {first:?}"
        );
        let held = seats[0].v.truth().unwrap().position;
        closest = closest.min(step(&mut seats, 1000));
        let now = seats[0].v.truth().unwrap().position;
        eprintln!(
            "closest {closest:.3} m (required {sep} m); vehicle 1 held at {held:?}: {first:?}"
        );
        assert!(
            (now - held).norm() < 0.05,
            "kept holding: {held:?} -> {now:?}"
        );
        assert!(seats[0].c.is_armed() && !seats[0].c.landed());
        assert!(closest >= sep, "closest {closest:.3} m < {sep} m");
    }

    #[test]
    fn a_mission_through_a_vehicle_holding_for_good_is_refused_naming_it() {
        let (mut seats, _) = two();
        step(&mut seats, 5);
        ask(&mut seats[0], Request::Arm { force: false }).unwrap();
        ask(&mut seats[0], Request::Takeoff { z: Some(1.0) }).unwrap();
        step(&mut seats, 400);
        // Vehicle 1 parks on vehicle 2's path and stays.
        let r = ask(
            &mut seats[0],
            Request::Reposition {
                target: [Some(3.0), Some(3.0), Some(1.0)],
            },
        );
        r.unwrap();
        step(&mut seats, 800);
        ask(&mut seats[1], Request::Arm { force: false }).unwrap();
        let r = ask(&mut seats[1], Request::MissionStart { first: None });
        assert!(matches!(r, Err(Rejection::Denied(_))), "{r:?}");
        let t = texts(&seats[1].events);
        let refusal = t
            .iter()
            .find(|t| t.contains("meets sysid 1 ("))
            .unwrap_or_else(|| panic!("the refusal names the vehicle: {t:?}"));
        // The closest approach, through the point vehicle 1 holds.
        let m: f64 = refusal
            .split('(')
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(m < 0.2, "{refusal}");
        step(&mut seats, 100);
        assert!(seats[1].c.landed(), "never flown on hope");
        assert!(seats[1].v.truth().unwrap().position.z < 0.05);
    }
}
