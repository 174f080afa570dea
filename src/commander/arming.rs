//! Arming: the prearm checks, arm and disarm requests (carried out as [`Action`]s and adopted
//! only once the vehicle link confirms them), and the auto-disarm timers on the ground (after
//! touchdown, and armed idle — PX4's COM_DISARM_LAND and COM_DISARM_PRFLT).

use super::navigator::Job;
use super::{Action, Commander, FlightMode, Rejection, Severity, WallTime};

impl Commander {
    /// Prearm checks: the reasons arming would be refused at wall time `now`.
    pub fn prearm_failures(&self, now: WallTime) -> Vec<String> {
        let mut out = Vec::new();
        if !self.link_alive(now) {
            out.push("no state from the vehicle".to_string());
        }
        if let Err(e) = self.check_mission(&self.mission) {
            out.push(format!("mission invalid: {e}"));
        }
        if let Some(s) = &self.last_state {
            if !s.position.iter().all(|x| x.is_finite()) {
                out.push("vehicle position not finite".into());
            }
        }
        out
    }

    pub(super) fn arm(&mut self, force: bool, now: WallTime) -> Result<(), Rejection> {
        if self.armed {
            return Ok(());
        }
        if !force {
            let fails = self.prearm_failures(now);
            if !fails.is_empty() {
                let text = format!("Preflight Fail: {}", fails.join("; "));
                self.say(Severity::Critical, text.clone());
                return Err(Rejection::Denied(text));
            }
        }
        if !self.link_alive(now) {
            return Err(Rejection::Temporarily("no vehicle link".into()));
        }
        if !self.landed() {
            return Err(Rejection::Denied("not landed".into()));
        }
        self.actions.push(Action::Arm);
        self.armed_idle_since = Some(now);
        Ok(())
    }

    pub(super) fn disarm(&mut self, force: bool) -> Result<(), Rejection> {
        if !self.armed {
            return Ok(());
        }
        if !force && !self.landed() {
            return Err(Rejection::Denied("in the air: land first".into()));
        }
        self.cancel_planning("disarm");
        self.actions.push(Action::Disarm);
        Ok(())
    }

    /// The vehicle link confirmed (or refused) an action.
    pub fn action_done(&mut self, action: Action, ok: bool) {
        match (action, ok) {
            (Action::Arm, true) => {
                self.armed = true;
                self.say(Severity::Info, "armed");
            }
            (Action::Disarm, true) => {
                self.armed = false;
                self.armed_idle_since = None;
                if !matches!(self.job, Job::Ground) {
                    self.job = Job::Ground;
                }
                self.say(Severity::Info, "disarmed");
            }
            (Action::SetAttitudeGains(_), true) => {}
            (Action::SetAttitudeGains(_), false) => self.attitude_gains_not_sent(),
            (a, false) => self.say(Severity::Critical, format!("vehicle refused {a:?}")),
        }
    }

    /// Disarm `disarm_land_s` after touchdown, and when armed idle on the ground for
    /// `disarm_preflight_s` (0: never; not while offboard waits for its first setpoints).
    pub(super) fn auto_disarm(&mut self, t: f64, now: WallTime) {
        if let Job::TouchedDown { since } = self.job {
            if self.armed && t - since >= self.tuning.disarm_land_s {
                self.actions.push(Action::Disarm);
                self.job = Job::Ground;
                if self.mode == FlightMode::Mission {
                    self.mission_finished = true;
                }
            }
        }
        let idle = matches!(self.job, Job::Ground) && self.planning.is_none();
        if self.armed && idle && self.mode != FlightMode::Offboard {
            // Wall time: this timer waits for a person (or a GCS script) between arming and
            // the takeoff or mission start, who lives in wall time whatever `--speedup` is.
            let since = *self.armed_idle_since.get_or_insert(now);
            let idle_s = now.since(since).as_secs_f64();
            if self.tuning.disarm_preflight_s > 0.0 && idle_s >= self.tuning.disarm_preflight_s {
                self.say(Severity::Notice, "disarming: idle on the ground");
                self.actions.push(Action::Disarm);
                self.armed_idle_since = None;
            }
        } else {
            self.armed_idle_since = None;
        }
    }
}
