//! Discovering the map in `serve`: the commander's one learned map, and its fly stages that
//! repair their path in flight.
//!
//! Why it exists: a mission with `"map_known": false`, `"unknown_blocks"` or `"dynamic_blocks"`
//! must be flown on what the autopilot knows, as `quadpilot fly` flies it
//! ([`crate::flight::replan`]). The commander keeps ONE [`LearnedMap`] for the whole session —
//! take-off, mission legs, RTL, repositions, a new upload — fed with every tick's range readings
//! (placed from the believed state). Every plan is made on it ([`MapContext::from_learned`],
//! refreshed when a plan job starts, the fence put in off the loop as for any map), and every
//! fly stage over it carries a [`Replanner`] (made in the planning job: its first search seeds
//! the heuristic over the whole grid). When the stage becomes the one flown, the replanner
//! adopts a copy of the commander's map as it is then (what was learned while the plan was
//! made, and while the stages before it flew), and from then on learns the same readings and
//! repairs the path inline, in the tick, as in `fly` (a repair on the course maze takes well
//! under a control period: see the README). What it does is told to the ground (rate-limited):
//! a repair, braking for a refit from rest, a refit, a failsafe, a lost sensor, and no path —
//! then the vehicle holds where it is.

use super::navigator::{Job, MapContext, Stage, StageKind};
use super::{Commander, FlightMode, Severity};
use crate::flight::prepare::Route;
use crate::flight::replan::{RepairJob, RepairOutcome, Replanner, RouteLeg, RouteParts};
use crate::mapping::LearnedMap;
use crate::mission::Mission;
use crate::trajectory::{Trajectory, TrajectoryOptions};
use nalgebra::Vector3;
use qp_wire::state::RangeReading;
use qp_wire::VehicleState;

/// After the range sensor stops in a repaired stage: hold this long, then descend, s (`fly`'s
/// default).
pub const SENSOR_LOST_HOLD_S: f64 = 2.0;

/// Repairs are told at most once in this much simulated time (the rest are counted into the
/// next text), s.
pub const REPAIR_TEXT_EVERY_S: f64 = 2.0;

/// The commander's knowledge of a discovering map.
#[derive(Debug, Clone)]
pub(super) struct Discovering {
    /// The mission (its `world` is the truth's map: never planned on).
    mission: Mission,
    /// The one learned map: what was known before take-off and what the sensor has shown since.
    learned: LearnedMap,
    /// Bumped whenever `learned` learns something; `planned` is the revision the commander's
    /// base map was built at.
    revision: u64,
    planned: u64,
    /// The readings the loop handed in for the next tick.
    ranges: Vec<RangeReading>,
    /// Repairs not told yet, and when the last was told (sim time).
    untold: usize,
    told_at: Option<f64>,
    /// Repairs to run off the loop, and the id the next activated stage gets (a repair's
    /// outcome goes back only to the stage that made it).
    repairs: Vec<Repair>,
    next_stage: u64,
}

/// A repair of the stage flown now, to run off the control loop (as [`super::PlanJob`]s
/// are): the vehicle flies the old trajectory meanwhile.
#[derive(Debug, Clone)]
pub struct Repair {
    stage: u64,
    job: RepairJob,
}

/// A finished [`Repair`], for [`Commander::repair_finished`].
#[derive(Debug, Clone)]
pub struct RepairDone {
    stage: u64,
    outcome: RepairOutcome,
}

impl Repair {
    /// Search, prune and fit. Pure: runs on any thread.
    pub fn run(self) -> RepairDone {
        RepairDone {
            stage: self.stage,
            outcome: self.job.run(),
        }
    }
}

impl Discovering {
    /// For a discovering `mission` planned on `map` (its known map).
    pub fn new(mission: &Mission, map: &MapContext) -> Option<Self> {
        if !mission.discovers() {
            return None;
        }
        let g = &map.grid.opts;
        Some(Discovering {
            mission: mission.clone(),
            learned: LearnedMap::new(mission.known_world(), g.resolution, g.inflation),
            revision: 0,
            planned: 0,
            ranges: Vec::new(),
            untold: 0,
            told_at: None,
            repairs: Vec::new(),
            next_stage: 0,
        })
    }

    /// The learned map.
    pub fn learned(&self) -> &LearnedMap {
        &self.learned
    }
}

/// A fly stage's repairing reference, and what of it was told to the ground.
#[derive(Debug, Clone)]
pub struct StageReplan {
    pub(super) replanner: Replanner,
    /// Whether it has adopted the commander's map (at the stage's first tick), and the id it
    /// got then.
    adopted: bool,
    id: u64,
    told: Told,
}

#[derive(Debug, Clone, Copy, Default)]
struct Told {
    replans: usize,
    refits: usize,
    braking: bool,
    ended: bool,
}

impl StageReplan {
    /// The repairing reference of a fly stage from `from` through the ends of `legs` planned
    /// on `map` (`route`: its plan, leg by leg): its trajectory `traj`, fitted with `opts`
    /// along `route`. Runs the first searches: off the loop.
    pub(super) fn new(
        map: &MapContext,
        from: Vector3<f64>,
        legs: &[crate::flight::prepare::Leg],
        traj: &Trajectory,
        opts: TrajectoryOptions,
        route: &Route,
    ) -> Self {
        let g = &map.grid.opts;
        let legs = legs
            .iter()
            .zip(&route.legs)
            .map(|(leg, plan)| RouteLeg {
                to: leg.to,
                speed: leg.speed,
                dense_path: plan.dense_path.clone(),
            })
            .collect();
        let replanner = Replanner::for_route(RouteParts {
            map: LearnedMap::new(map.world().clone(), g.resolution, g.inflation),
            extra: map.fence_boxes.clone(),
            start: from,
            legs,
            trajectory: traj.clone(),
            fit_options: opts,
            dense_path: route.dense_path.clone(),
            waypoints: route.waypoints.clone(),
            robot_radius: map.mission.robot_radius,
            floor: map.floor,
            sensor_lost_hold_s: SENSOR_LOST_HOLD_S,
        });
        StageReplan {
            replanner,
            adopted: false,
            id: 0,
            told: Told::default(),
        }
    }
}

impl Commander {
    /// The range readings that arrived with the next vehicle state (the loop hands them in
    /// before [`Commander::tick`]). Ignored unless the mission discovers its map.
    pub fn give_ranges(&mut self, readings: Vec<RangeReading>) {
        if let Some(d) = &mut self.discover {
            d.ranges.extend(readings);
        }
    }

    /// The learned map (`None`: the mission's map is known).
    pub fn learned_map(&self) -> Option<&LearnedMap> {
        self.discover.as_ref().map(|d| d.learned())
    }

    /// The tick's learning, before the reference is sampled: the readings go into the learned
    /// map and into the repairing reference of the stage flown now (which adopts the learned
    /// map first, at its first tick); what it did is told, and a stage that found no path, or
    /// cannot go on, ends in a hold.
    pub(super) fn discover_tick(&mut self, state: &VehicleState, t: f64) {
        let Some(d) = &mut self.discover else {
            return;
        };
        let ranges = std::mem::take(&mut d.ranges);
        let stage = match &mut self.job {
            Job::Stages(s) => s.first_mut().filter(|s| s.replan.is_some()),
            _ => None,
        };
        if let Some(st) = stage {
            let r = st.replan.as_mut().expect("filtered");
            if !r.adopted {
                r.adopted = true;
                d.next_stage += 1;
                r.id = d.next_stage;
                r.replanner.adopt(d.learned.clone());
                r.replanner.set_offload(true);
            }
        }
        if !ranges.is_empty() && !self.job.is_landed() {
            let learned = d.learned.integrate(state, &ranges);
            if !learned.is_empty() {
                d.revision += 1;
            }
        }
        let Job::Stages(stages) = &mut self.job else {
            return;
        };
        let Some(st) = stages.first_mut().filter(|s| s.replan.is_some()) else {
            return;
        };
        let t0 = *st.t0.get_or_insert(t);
        let r = st.replan.as_mut().expect("filtered");
        r.replanner.observe(t - t0, state, &ranges);
        if let Some(job) = r.replanner.take_repair_job() {
            let stage = r.id;
            if let Some(d) = &mut self.discover {
                d.repairs.push(Repair { stage, job });
            }
        }
        self.tell_replans(t);
    }

    /// Repairs to run off the loop since the last call.
    pub fn take_repair_jobs(&mut self) -> Vec<Repair> {
        self.discover
            .as_mut()
            .map(|d| std::mem::take(&mut d.repairs))
            .unwrap_or_default()
    }

    /// A repair came back: the stage that made it flies what it found (a stage no longer
    /// flown drops it).
    pub fn repair_finished(&mut self, done: RepairDone) {
        let Job::Stages(stages) = &mut self.job else {
            return;
        };
        let Some(r) = stages.first_mut().and_then(|s| s.replan.as_mut()) else {
            return;
        };
        if r.id != done.stage {
            return;
        }
        r.replanner.repair_finished(done.outcome);
        let t = self.last_tick_sim.unwrap_or(0.0);
        self.tell_replans(t);
    }

    /// Say what the stage's repairing reference did since the last tick, and end the stage in
    /// a hold when it found no path or cannot go on.
    fn tell_replans(&mut self, t: f64) {
        let Job::Stages(stages) = &mut self.job else {
            return;
        };
        let Some(Stage {
            replan: Some(r),
            kind: StageKind::Fly,
            plan,
            ..
        }) = stages.first_mut()
        else {
            return;
        };
        let rp = &r.replanner;
        let mut texts: Vec<(Severity, String)> = Vec::new();
        let repairs = rp.replans().len();
        let d = self.discover.as_mut().expect("discovering");
        if repairs > r.told.replans {
            d.untold += repairs - r.told.replans;
            r.told.replans = repairs;
            // The live view draws the plan flown now: the repaired one.
            let (dense, waypoints, trajectory, _) = rp.current_plan();
            *plan = std::sync::Arc::new(super::StagePlan {
                kind: plan.kind,
                dense: dense.to_vec(),
                waypoints: waypoints.to_vec(),
                trajectory: trajectory.clone(),
            });
        }
        if d.untold > 0 && d.told_at.is_none_or(|at| t - at >= REPAIR_TEXT_EVERY_S) {
            let last = rp.replans().last().map_or(0.0, |x| x.ms);
            texts.push((
                Severity::Info,
                match d.untold {
                    1 => format!("replanned around an obstacle ({last:.1} ms)"),
                    n => format!("replanned around obstacles: {n} repairs"),
                },
            ));
            d.untold = 0;
            d.told_at = Some(t);
        }
        if rp.braking() && !r.told.braking {
            texts.push((
                Severity::Notice,
                "obstacle: braking to refit from rest".into(),
            ));
        }
        r.told.braking = rp.braking();
        if rp.refits_from_rest() > r.told.refits {
            r.told.refits = rp.refits_from_rest();
            texts.push((Severity::Info, "path refitted from rest: flying on".into()));
        }
        // An ending: hold where the reference is.
        let ending = if r.told.ended {
            None
        } else if rp.no_path() {
            Some("no path to the goal: holding".to_string())
        } else if let Some(why) = rp.stuck_reason() {
            Some(format!("replan failsafe: holding ({why})"))
        } else if rp.sensor_lost() {
            r.told.ended = true;
            texts.push((
                Severity::Critical,
                format!("range sensor lost: holding {SENSOR_LOST_HOLD_S:.0} s, then descending"),
            ));
            None
        } else {
            None
        };
        for (sev, text) in texts {
            self.say(sev, text);
        }
        if let Some(text) = ending {
            self.say(Severity::Critical, text);
            self.hold_here();
            self.set_mode(FlightMode::Loiter);
            self.failsafe = true;
        }
    }

    /// Before a plan job is made: the commander's maps are what the learned map knows now
    /// (rebuilt when it learned something, or when the tuning's planning grid changed); the
    /// fence goes in with the job, off the loop.
    pub(super) fn refresh_learned_map(&mut self) {
        let Some(d) = &mut self.discover else {
            return;
        };
        let m = &d.mission;
        let resolution = crate::flight::prepare::grid_resolution(
            &m.world,
            &m.resolution,
            self.tuning.fixed_plan_resolution(),
        );
        let inflation = m.robot_radius + self.tuning.plan_margin;
        let g = d.learned.grid();
        let regrid = resolution != g.resolution() || inflation != g.inflation();
        if regrid {
            // What was learned is known to the new grid.
            d.learned = LearnedMap::new(d.learned.world().clone(), resolution, inflation);
        }
        if !regrid && d.planned == d.revision && self.base_map.discovers {
            return;
        }
        d.planned = d.revision;
        self.base_map = std::sync::Arc::new(MapContext::from_learned(
            &d.mission,
            &d.learned,
            self.base_map.floor,
        ));
        // Not the commander's map until a job has put the fence into it.
        self.map_fence_gen = self.fence_gen.wrapping_add(1);
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{arm_and_start, request, run};
    use super::super::{Commander, Event, MissionStep, NavItem, Request, Tuning, WallTime};
    use crate::control::Gains;
    use crate::mission::Mission;
    use crate::vehicle::in_process::InProcessVehicle;
    use crate::world::Aabb;
    use nalgebra::Vector3;
    use qp_sitl::params::VehicleParams;

    /// The double-pillar mission whose map lacks the wall across the gap.
    fn outdated() -> Mission {
        crate::mission::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/unknown/double_pillar_outdated.json"
        ))
        .unwrap()
    }

    /// A commander and an in-process vehicle on the truth of `m` (serve's SITL set-up: the
    /// range sensor on), landed below the start.
    fn setup(m: &Mission) -> (Commander, InProcessVehicle) {
        let params = VehicleParams::preset("crazyflie").unwrap();
        let ground = m.world.bounds.min.z;
        let home = Vector3::new(m.start.x, m.start.y, ground);
        let mut sc = crate::app::orchestrate::truth_sitl_config(
            m,
            &params,
            qp_wire::VehicleState::at_rest(home),
        );
        sc.start_in_air = false;
        let v = InProcessVehicle::from_config(&sc).unwrap();
        let t = Tuning::for_mission(m, Gains::tuned(), &home);
        let c = Commander::new(m, params, t, home, ground, Commander::file_mission(m));
        (c, v)
    }

    /// Fly until `seq` is reached and the vehicle has disarmed (at most `ticks`); the items
    /// reached and the texts said.
    fn fly_mission(
        c: &mut Commander,
        v: &mut InProcessVehicle,
        last: u16,
        ticks: usize,
    ) -> (Vec<u16>, Vec<String>) {
        let (mut reached, mut texts) = (Vec::new(), Vec::new());
        for _ in 0..ticks / 100 {
            for e in run(c, v, WallTime::ZERO, 100) {
                match e {
                    Event::ItemReached(s) => reached.push(s),
                    Event::Text(_, t) => texts.push(t),
                    _ => {}
                }
            }
            if reached.contains(&last) && !c.is_armed() {
                break;
            }
        }
        (reached, texts)
    }

    /// A discovering mission's waypoints are flown through, as over a known map: one fly
    /// stage to the goal, and when the wall the map lacks is seen, the repair goes through
    /// the waypoint still ahead (reached where it is, in motion) and then around the pillars.
    #[test]
    fn waypoints_of_a_discovering_mission_are_flown_through_and_repairs_keep_them() {
        let m = outdated();
        let params = VehicleParams::preset("crazyflie").unwrap();
        let ground = m.world.bounds.min.z;
        let home = Vector3::new(m.start.x, m.start.y, ground);
        let mut sc = crate::app::orchestrate::truth_sitl_config(
            &m,
            &params,
            qp_wire::VehicleState::at_rest(home),
        );
        sc.start_in_air = false;
        let mut v = InProcessVehicle::from_config(&sc).unwrap();
        let t = Tuning::for_mission(&m, Gains::tuned(), &home);
        // A waypoint 1.2 m in front of the wall the map lacks, straight on the way to the goal.
        let via = Vector3::new(0.0, -1.2, 1.2);
        let steps = MissionStep::numbered(vec![
            NavItem::Takeoff { z: Some(m.start.z) },
            NavItem::waypoint(via),
            NavItem::waypoint(m.goal),
            NavItem::Land { xy: None },
        ]);
        let mut c = Commander::new(&m, params, t, home, ground, steps);
        run(&mut c, &mut v, WallTime::ZERO, 5);
        arm_and_start(&mut c, &mut v);
        let (mut reached, mut texts) = (Vec::new(), Vec::new());
        let mut speed_at_via = None;
        for _ in 0..8000 {
            for e in run(&mut c, &mut v, WallTime::ZERO, 1) {
                match e {
                    Event::ItemReached(s) => {
                        if s == 1 {
                            speed_at_via = c.last_state.map(|s| s.velocity.norm());
                        }
                        reached.push(s);
                    }
                    Event::Text(_, t) => texts.push(t),
                    _ => {}
                }
            }
            if reached.contains(&3) && !c.is_armed() {
                break;
            }
        }
        assert_eq!(reached, vec![0, 1, 2, 3], "{texts:?}");
        assert!(
            texts.iter().any(|t| t.starts_with("replanned")),
            "{texts:?}"
        );
        // One fly stage through both waypoints (between the climb and the descent), and the
        // waypoint reached in motion, from the measured state (it used to be a stage of its
        // own, flown to rest: 0.017 m/s there, the flight 25.68 s against 24.27 s now).
        assert!(
            texts
                .iter()
                .any(|t| t.starts_with("mission planned: 3 stages")),
            "{texts:?}"
        );
        let v_via = speed_at_via.expect("reached");
        assert!(v_via > 0.3, "stopped at the waypoint: {v_via:.3} m/s");
        let learned: Vec<Aabb> = c.learned_map().unwrap().learned_boxes().to_vec();
        assert!(
            learned.iter().any(|b| in_wall(b, &m)),
            "the wall was not learned"
        );
        let s = c.last_state.unwrap();
        assert!(
            (s.position.xy() - m.goal.xy()).norm() < 0.2,
            "{}",
            s.position
        );
    }

    /// The wall the map lacks, as the learned boxes should find it (its faces within 5 cm).
    fn in_wall(b: &Aabb, m: &Mission) -> bool {
        m.unknown_blocks[0].inflated(0.05).intersects(b)
    }

    /// As the loop runs it, but every repair comes back `delay` ticks after it went out (a
    /// slow repair thread): the setpoints never stop meanwhile, and the reference never jumps.
    #[test]
    fn repairs_out_of_the_loop_leave_the_setpoints_flowing() {
        use super::super::thread::run_actions;
        use crate::vehicle::VehicleLink;
        let m = outdated();
        let (mut c, mut v) = setup(&m);
        run(&mut c, &mut v, WallTime::ZERO, 5);
        arm_and_start(&mut c, &mut v);
        let delay = 3;
        let mut out: Vec<(usize, super::Repair)> = Vec::new();
        let (mut repairs, mut ticks_out, mut max_step) = (0, 0, 0.0f64);
        let mut reached = Vec::new();
        let mut last_ref: Option<Vector3<f64>> = None;
        for k in 0..8000 {
            let s = v.next_state().unwrap();
            let now = WallTime::from_start(std::time::Duration::from_secs_f64(s.time.secs()));
            c.vehicle_report(v.take_report());
            c.give_ranges(v.take_ranges());
            let o = c.tick(&s, now);
            if !out.is_empty() {
                ticks_out += 1;
                assert!(o.target.is_some(), "no setpoint while a repair is out");
            }
            if let (Some(r), Some(p)) = (o.reference, last_ref) {
                max_step = max_step.max((r.pos - p).norm());
            }
            last_ref = o.reference.map(|r| r.pos);
            out.extend(c.take_repair_jobs().into_iter().map(|r| (k, r)));
            while out.first().is_some_and(|(at, _)| k >= at + delay) {
                let (_, r) = out.remove(0);
                c.repair_finished(r.run());
                repairs += 1;
            }
            run_actions(&mut c, &mut v);
            if let Some(t) = o.target {
                v.send_target(&t, s.time).unwrap();
            }
            for e in c.take_events() {
                if let Event::ItemReached(seq) = e {
                    reached.push(seq);
                }
            }
            if reached.contains(&2) && !c.is_armed() {
                break;
            }
        }
        assert!(
            repairs >= 1 && ticks_out >= delay,
            "{repairs} repairs, {ticks_out} ticks"
        );
        assert_eq!(reached, vec![0, 1, 2]);
        // 1 m/s at 100 Hz is 1 cm a tick; a late repair starts where the reference was when
        // it went out, a few ticks of travel behind at most.
        assert!(max_step < 0.05, "the reference jumped {max_step:.3} m");
    }

    #[test]
    fn one_learned_map_across_stages_and_a_new_upload() {
        let m = outdated();
        let (mut c, mut v) = setup(&m);
        // Planned on what it knows: the two pillars, not the wall.
        assert_eq!(c.base_map.world().blocks.len(), 2);
        run(&mut c, &mut v, WallTime::ZERO, 5);
        arm_and_start(&mut c, &mut v);
        let (reached, texts) = fly_mission(&mut c, &mut v, 2, 6000);
        assert_eq!(reached, vec![0, 1, 2], "{texts:?}");
        assert!(
            texts.iter().any(|t| t.starts_with("replanned")),
            "{texts:?}"
        );
        let learned: Vec<Aabb> = c.learned_map().unwrap().learned_boxes().to_vec();
        assert!(
            learned.iter().any(|b| in_wall(b, &m)),
            "the wall was not learned"
        );

        // Landed at the goal: a new mission back to the start. Its plan job carries the map
        // learned on the way here (every box of it), owned.
        let back = MissionStep::numbered(vec![
            NavItem::Takeoff { z: Some(1.0) },
            NavItem::waypoint(m.start),
            NavItem::Land { xy: None },
        ]);
        request(&mut c, &mut v, WallTime::ZERO, Request::SetMission(back)).unwrap();
        request(
            &mut c,
            &mut v,
            WallTime::ZERO,
            Request::Arm { force: false },
        )
        .unwrap();
        c.handle(Request::MissionStart { first: None }, WallTime::ZERO)
            .unwrap();
        let jobs = c.take_plan_jobs();
        assert_eq!(jobs.len(), 1);
        // The job's map: the base map (the fence goes in off the loop).
        let planned_on = &c.base_map.mission.world.blocks;
        assert!(
            learned.iter().all(|b| planned_on.contains(b)),
            "the new plan is not made on what was learned"
        );
        assert!(planned_on.iter().all(|b| !m.unknown_blocks.contains(b)));
        for job in jobs {
            c.plan_finished(job.run());
        }
        let (reached, texts) = fly_mission(&mut c, &mut v, 2, 6000);
        assert_eq!(reached, vec![0, 1, 2], "{texts:?}");
        // The one map kept what it learned (a box may have grown; a box that rays saw
        // through may have been forgotten): the wall is still in it, and most of the rest.
        let now = c.learned_map().unwrap().world();
        let within =
            |b: &Aabb, n: &Aabb| (0..3).all(|i| n.min[i] <= b.min[i] && b.max[i] <= n.max[i]);
        let kept = learned
            .iter()
            .filter(|b| now.blocks.iter().any(|n| within(b, n)))
            .count();
        assert!(
            kept * 10 >= learned.len() * 9,
            "{kept} of {}",
            learned.len()
        );
        assert!(now.blocks.iter().any(|b| in_wall(b, &m)));
        let s = c.last_state.unwrap();
        assert!(
            (s.position.xy() - m.start.xy()).norm() < 0.2,
            "{}",
            s.position
        );
    }
}
