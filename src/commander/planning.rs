//! Planning off the control loop.
//!
//! Why it exists: planning a mission, a reposition or a return to launch runs A* over the map
//! and fits trajectories — milliseconds on a course map, seconds on a large outdoor field at a
//! fine resolution. The control loop must never wait for it: a vehicle without setpoints for
//! 0.5 s levels, and one on the ground has its motors cut by its watchdog. So a request that
//! needs a plan does not plan: the commander hands out a [`PlanJob`] (everything planning reads,
//! owned, so it can run on any thread), holds the vehicle where it is meanwhile (hover in the
//! air, armed idle on the ground), and takes the [`PlanOutcome`] when it comes back
//! ([`Commander::plan_finished`]). The request's answer waits for the outcome (the GCS link
//! sends COMMAND_ACK IN_PROGRESS meanwhile); a mode change, a landing or a disarm while planning
//! cancels it (its answer: cancelled), and a late outcome of a cancelled plan is dropped.
//!
//! The commander itself stays a pure state machine: who runs the job (a worker thread in
//! `thread.rs`, inline in the tests) is the caller's business.

use super::navigator::{MapContext, NavContext, Stage, Start};
use super::{Commander, FlightMode, MissionStep, Rejection, Severity, Tuning};
use crate::fence::Fence;
use crate::trajectory::FlatOutput;
use nalgebra::Vector3;
use qp_sitl::params::VehicleParams;
use std::sync::Arc;

/// What a plan is for.
#[derive(Debug, Clone)]
pub(super) enum Purpose {
    /// The mission from `steps` (the mission from its current item), flown in AUTO.MISSION.
    Mission(Vec<MissionStep>),
    /// Fly to `goal` and hold there (DO_REPOSITION), in AUTO.LOITER.
    Reposition(Vector3<f64>),
    /// Return to launch and land (AUTO.RTL): to `to`, home or the rally point of index
    /// `rally` (the nearest when RTL began).
    Rtl {
        to: Vector3<f64>,
        rally: Option<usize>,
    },
}

impl Purpose {
    fn name(&self) -> &'static str {
        match self {
            Purpose::Mission(_) => "mission",
            Purpose::Reposition(_) => "reposition",
            Purpose::Rtl { .. } => "return to launch",
        }
    }

    /// The mode the vehicle flies the plan in.
    fn mode(&self) -> FlightMode {
        match self {
            Purpose::Mission(_) => FlightMode::Mission,
            Purpose::Reposition(_) => FlightMode::Loiter,
            Purpose::Rtl { .. } => FlightMode::Rtl,
        }
    }
}

/// One planning job: everything stage building reads, owned, so it runs on any thread.
pub struct PlanJob {
    id: u64,
    map: Arc<MapContext>,
    /// The fence generation the plan is made with, and — when `map` does not have it yet —
    /// the fence to put into `map` first (off the loop: it copies the grid).
    fence_gen: u64,
    fence: Option<Arc<Fence>>,
    tuning: Tuning,
    vehicle: VehicleParams,
    home: Vector3<f64>,
    rally: Vec<Vector3<f64>>,
    start: Start,
    purpose: Purpose,
    /// In a swarm's airspace: the others' committed motion when the job was made.
    traffic: Option<super::airspace::Traffic>,
}

/// The stages a [`PlanJob`] built, or why it could not.
pub struct PlanOutcome {
    id: u64,
    stages: Result<Vec<Stage>, String>,
    fence_gen: u64,
    /// The map with the fence, when the job built it.
    map: Option<Arc<MapContext>>,
    /// In a swarm's airspace: when the job was made (sim time) and the start delay it found
    /// against the others (or the conflict no delay repairs).
    delay: Option<(f64, Result<f64, super::airspace::Conflict>)>,
}

impl PlanJob {
    /// The plan this job answers (the id [`Commander::plan_finished`] matches).
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Plan. Pure: the same job gives the same stages on any thread.
    pub fn run(self) -> PlanOutcome {
        let built = self.fence.as_ref().map(|f| Arc::new(self.map.fenced(f)));
        let map = built.as_ref().unwrap_or(&self.map);
        let nav = NavContext {
            map,
            tuning: &self.tuning,
            vehicle: &self.vehicle,
            home: self.home,
            rally: &self.rally,
        };
        let stages = match &self.purpose {
            Purpose::Mission(steps) => nav.mission(&self.start, steps),
            Purpose::Reposition(goal) => nav
                .fly(self.start.reference, &nav.leg(*goal))
                .map(|s| vec![s]),
            Purpose::Rtl { to, .. } => nav.rtl(self.start.reference, *to),
        };
        // The delay search runs here, off the loop; the loop only confirms it.
        let delay = match (&stages, &self.traffic) {
            (Ok(st), Some(tr)) => {
                let pieces: Vec<_> = st.iter().map(|s| (s.traj.clone(), s.hold_s)).collect();
                let after = super::airspace::delay_index(st);
                let rest = self.start.reference;
                let found = super::airspace::find_delay(
                    tr.now,
                    rest,
                    &pieces,
                    after,
                    &tr.others,
                    tr.required,
                );
                Some((tr.now, found))
            }
            _ => None,
        };
        PlanOutcome {
            id: self.id,
            stages,
            fence_gen: self.fence_gen,
            map: built,
            delay,
        }
    }
}

/// The plan being made now.
#[derive(Debug, Clone)]
pub(super) struct Planning {
    pub id: u64,
    pub purpose: Purpose,
}

impl Commander {
    /// Start planning `purpose` from where the vehicle is now: the job goes out through
    /// [`Commander::take_plan_jobs`]; meanwhile the vehicle holds (in the air) or idles (on the
    /// ground), and the mode is already the plan's, as PX4 switches mode at once. A plan still
    /// being made is cancelled.
    pub(super) fn start_planning(&mut self, purpose: Purpose) -> u64 {
        self.cancel_planning("replaced by a new request");
        self.next_plan_id += 1;
        let id = self.next_plan_id;
        if !self.landed() {
            self.hold_here();
        }
        self.refresh_learned_map();
        let job = self.plan_job(id, purpose.clone());
        self.set_mode(purpose.mode());
        self.planning = Some(Planning { id, purpose });
        self.plan_jobs.push(job);
        self.started_plan = Some(id);
        id
    }

    /// The job that plans `purpose` from where the vehicle is now, on the map with the current
    /// fence (built by the job when the commander's map does not have it yet).
    fn plan_job(&self, id: u64, purpose: Purpose) -> PlanJob {
        let stale = self.map_fence_gen != self.fence_gen;
        PlanJob {
            id,
            map: if stale {
                self.base_map.clone()
            } else {
                self.map.clone()
            },
            fence_gen: self.fence_gen,
            fence: stale.then(|| self.fence.clone()),
            tuning: self.tuning,
            vehicle: self.vehicle.clone(),
            home: self.home,
            rally: self.rally.clone(),
            start: self.start(),
            purpose,
            traffic: self
                .airspace
                .as_ref()
                .map(|(air, me, sep)| super::airspace::Traffic {
                    now: self.last_tick_sim.unwrap_or(0.0),
                    others: air.others(*me),
                    required: *sep,
                }),
        }
    }

    /// The fence changed while `planning` was being made: plan it again (same id, so its
    /// request's answer waits for this one) with the new fence; the outcome of the old job
    /// is dropped ([`Commander::plan_finished`] checks the fence generation).
    pub(super) fn replan_for_fence(&mut self) {
        self.refresh_learned_map();
        if let Some(p) = &self.planning {
            let job = self.plan_job(p.id, p.purpose.clone());
            self.plan_jobs.push(job);
        }
    }

    /// Planning jobs to run (off the control loop) since the last call.
    pub fn take_plan_jobs(&mut self) -> Vec<PlanJob> {
        std::mem::take(&mut self.plan_jobs)
    }

    /// The plan the request just handled started, if it did: its answer comes later, through
    /// [`Commander::take_answers`] under this id.
    pub fn take_started_plan(&mut self) -> Option<u64> {
        self.started_plan.take()
    }

    /// Final answers to requests whose plan has finished or was cancelled, by plan id.
    pub fn take_answers(&mut self) -> Vec<(u64, Result<(), Rejection>)> {
        std::mem::take(&mut self.answers)
    }

    /// Whether a plan is being made.
    pub fn is_planning(&self) -> bool {
        self.planning.is_some()
    }

    /// Drop the plan being made (its answer: cancelled, and a STATUSTEXT says why).
    pub(super) fn cancel_planning(&mut self, why: &str) {
        if let Some(p) = self.planning.take() {
            self.say(
                Severity::Notice,
                format!("{} planning cancelled: {why}", p.purpose.name()),
            );
            self.answers
                .push((p.id, Err(Rejection::Cancelled(why.to_string()))));
        }
    }

    /// A planning job came back: fly it (if it is still wanted) and answer its request.
    pub fn plan_finished(&mut self, outcome: PlanOutcome) {
        if outcome.fence_gen != self.fence_gen {
            return; // made with an older fence: its replacement is on its way
        }
        if let Some(m) = outcome.map {
            self.map = m;
            self.map_fence_gen = outcome.fence_gen;
        }
        let Some(p) = self.planning.take_if(|p| p.id == outcome.id) else {
            return; // cancelled or replaced meanwhile
        };
        let stages = match outcome.stages {
            Ok(s) => s,
            Err(e) => {
                let text = if self.fence.is_empty() {
                    format!("{} plan failed: {e}", p.purpose.name())
                } else {
                    format!(
                        "no path with the fence ({} zones): {} plan failed: {e}; holding",
                        self.fence.zones.len(),
                        p.purpose.name()
                    )
                };
                self.say(Severity::Critical, text);
                if !self.landed() {
                    self.hold_here();
                }
                self.set_mode(FlightMode::Loiter);
                self.answers.push((p.id, Err(Rejection::Denied(e))));
                return;
            }
        };
        let stages = match self.deconflict(stages, outcome.delay) {
            Ok(s) => s,
            Err(text) => {
                self.say(Severity::Critical, text.clone());
                if !self.landed() {
                    self.hold_here();
                }
                self.set_mode(FlightMode::Loiter);
                self.commit_job();
                self.answers.push((p.id, Err(Rejection::Denied(text))));
                return;
            }
        };
        let total: f64 = stages.iter().map(|s| s.traj.duration() + s.hold_s).sum();
        match &p.purpose {
            Purpose::Mission(_) => {
                self.say(
                    Severity::Info,
                    format!("mission planned: {} stages, {:.1} s", stages.len(), total),
                );
                self.mission_finished = false;
            }
            Purpose::Reposition(goal) => self.say(
                Severity::Info,
                format!(
                    "reposition to [{:.2}, {:.2}, {:.2}]: {:.1} s",
                    goal.x, goal.y, goal.z, total
                ),
            ),
            Purpose::Rtl { rally, .. } => self.say(
                Severity::Info,
                // Short enough for one STATUSTEXT (50 characters).
                match rally {
                    None => format!("return to launch planned: {total:.1} s"),
                    Some(i) => format!("return to rally point {i} planned: {total:.1} s"),
                },
            ),
        }
        self.job = super::navigator::Job::Stages(stages);
        self.track_bad_since = None;
        self.set_mode(p.purpose.mode());
        self.flying = Some(p.purpose.clone());
        self.commit_job();
        self.answers.push((p.id, Ok(())));
    }

    /// In a swarm's airspace: `stages`, flown from now, checked against every other
    /// vehicle's committed motion as it is now ([`super::airspace::Check`]). The job's delay
    /// (found off the loop against the others as they were) is kept to the same absolute
    /// schedule when it still holds — one check here; else the search runs again here. A
    /// conflict is repaired by holding at the start (after the climb, when taking off) first,
    /// or the plan is refused naming the vehicle it meets (system id = index + 1). Outside an
    /// airspace: `stages` as they are.
    fn deconflict(
        &mut self,
        mut stages: Vec<Stage>,
        job: Option<(f64, Result<f64, super::airspace::Conflict>)>,
    ) -> Result<Vec<Stage>, String> {
        let Some((air, me, sep)) = self.airspace.clone() else {
            return Ok(stages);
        };
        let now = self.last_tick_sim.unwrap_or(0.0);
        let rest = self.reference_position();
        let pieces: Vec<_> = stages.iter().map(|s| (s.traj.clone(), s.hold_s)).collect();
        let after = super::airspace::delay_index(&stages);
        let check = super::airspace::Check::new(now, rest, &pieces, after, &air.others(me), sep);
        let kept = match job {
            Some((made, Ok(d))) => {
                let d = d - (now - made);
                (d >= 0.0 && check.conflict(d, false).is_none()).then_some(d)
            }
            _ => None,
        };
        match kept.map_or_else(|| check.search(), Ok) {
            Ok(d) if d > 0.0 => {
                let at = if after > 0 {
                    stages[after - 1]
                        .traj
                        .position(stages[after - 1].traj.duration())
                } else {
                    rest
                };
                let mut stay = Stage::stay(at);
                stay.hold_s = d;
                stages.insert(after, stay);
                self.say(
                    Severity::Info,
                    format!("start delayed {d:.1} s for traffic"),
                );
                Ok(stages)
            }
            Ok(_) => Ok(stages),
            Err(c) => Err(format!(
                "plan refused: meets sysid {} ({:.2} m at +{:.1} s)",
                c.other + 1,
                c.separation,
                c.time
            )),
        }
    }

    /// In a swarm's airspace, after any vehicle re-published its motion (a stage ended late,
    /// a failsafe hold, a touchdown, a new plan): this vehicle's committed stages, from now,
    /// against the others' ([`super::airspace::guard`]). When they would meet another, this
    /// vehicle — it is moving, so holding repairs it; a standing one cannot move aside —
    /// holds where it is and plans what it was flying again from there, the plan's delay
    /// searched against the airspace as it is ([`Self::deconflict`]): it resumes when one is
    /// found, else the plan is refused and it keeps holding. The vehicle whose change caused
    /// the conflict checks first (its own commit), so it is the one that holds when it can.
    pub(super) fn guard_airspace(&mut self) {
        let Some((air, me, sep)) = self.airspace.clone() else {
            return;
        };
        if self.planning.is_some() || !matches!(self.job, super::navigator::Job::Stages(_)) {
            return;
        }
        let Some(mine) = air.motion(me) else {
            return;
        };
        let now = self.last_tick_sim.unwrap_or(0.0);
        let Some(c) = super::airspace::guard(&mine, now, &air.others(me), sep) else {
            return;
        };
        // Short enough for one STATUSTEXT (50 characters).
        self.say(
            Severity::Warning,
            format!(
                "holding: would meet sysid {} ({:.2} m, +{:.1} s)",
                c.other + 1,
                c.separation,
                c.time
            ),
        );
        let again = match (self.mode, self.flying.clone()) {
            (FlightMode::Mission, _) => {
                super::navigator::unroll(&self.mission, self.mission_current as usize)
                    .ok()
                    .map(Purpose::Mission)
            }
            (FlightMode::Rtl, Some(p @ Purpose::Rtl { .. })) => Some(p),
            (FlightMode::Loiter, Some(p @ Purpose::Reposition(_))) => Some(p),
            _ => None,
        };
        match again {
            Some(p) => {
                self.start_planning(p);
            }
            None => self.hold_here(),
        }
        self.commit_job();
        self.airspace_seen = air.generation();
    }

    /// Hold the reference where it is now (zero velocity).
    pub(super) fn hold_here(&mut self) {
        let p = self.reference_position();
        let yaw = self.reference.map(|r| r.yaw).unwrap_or(0.0);
        self.job = super::navigator::Job::Hold(FlatOutput::hold(p, yaw));
    }
}
