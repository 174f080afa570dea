//! Failsafes on the two streams the commander depends on, both timed in [`WallTime`]: the
//! vehicle link (states fresher than [`LINK_TIMEOUT`], or no arming) and the offboard setpoint
//! stream (entering offboard needs a fresh setpoint; losing it for `offboard_loss_s` holds, then
//! lands after `offboard_hold_s` — or lands at once, per `offboard_loss_action`, as PX4's
//! COM_OF_LOSS_T / COM_OBL_ACT).

use super::navigator::{Job, StageKind, TOUCHDOWN_HEIGHT};
use super::{Commander, FlightMode, OffboardSetpoint, Rejection, Severity, WallTime};
use crate::trajectory::FlatOutput;
use crate::vehicle::VehicleReport;
use qp_wire::VehicleState;
use std::time::Duration;

/// The state of the vehicle link counts as alive while states are this fresh.
pub const LINK_TIMEOUT: Duration = Duration::from_millis(500);

/// Entering offboard needs a setpoint younger than this (PX4: faster than 2 Hz).
const OFFBOARD_ENTRY_AGE: Duration = Duration::from_millis(500);

impl Commander {
    pub(super) fn link_alive(&self, now: WallTime) -> bool {
        self.last_state_wall
            .is_some_and(|t| now.since(t) <= LINK_TIMEOUT)
    }

    /// An offboard setpoint arrived at `now`.
    pub(super) fn offboard_setpoint(&mut self, sp: OffboardSetpoint, now: WallTime) {
        self.last_offboard = Some(now);
        self.offboard_sp = Some(sp);
    }

    /// Entry as PX4 implements it (HealthAndArmingChecks offboardCheck.cpp): a setpoint younger
    /// than the >2 Hz period is enough, so MAVSDK's "one setpoint, then start" works; staying in
    /// offboard needs the stream (see [`Commander::offboard_failsafe`]).
    pub(super) fn enter_offboard(&mut self, now: WallTime) -> Result<(), Rejection> {
        let fresh = self
            .last_offboard
            .is_some_and(|t| now.since(t) < OFFBOARD_ENTRY_AGE);
        if !fresh {
            return Err(Rejection::Denied(
                "offboard needs a setpoint stream (none in the last 0.5 s)".into(),
            ));
        }
        let p = self.reference_position();
        let yaw = self.reference.map(|r| r.yaw).unwrap_or(0.0);
        self.job = Job::Offboard(FlatOutput::hold(p, yaw));
        self.set_mode(FlightMode::Offboard);
        Ok(())
    }

    /// Offboard setpoint loss at wall time `now` (sim time `t`): hold, then land.
    pub(super) fn offboard_failsafe(&mut self, now: WallTime, t: f64) {
        if self.mode == FlightMode::Offboard && !self.landed() {
            let lost = self
                .last_offboard
                .is_none_or(|l| now.since(l).as_secs_f64() > self.tuning.offboard_loss_s);
            if lost {
                self.say(Severity::Critical, "Failsafe: offboard setpoints lost");
                if self.tuning.offboard_loss_action == 0 {
                    match self.nav().descend(self.reference_position(), None) {
                        Ok(st) => self.job = Job::Stages(vec![st]),
                        Err(_) => self.hold_here(),
                    }
                    self.set_mode(FlightMode::Land);
                } else {
                    self.hold_here();
                    self.set_mode(FlightMode::Loiter);
                    self.failsafe = true;
                    self.failsafe_hold_since = Some(t);
                }
            }
        }
        if let Some(since) = self.failsafe_hold_since {
            if self.mode == FlightMode::Loiter && t - since >= self.tuning.offboard_hold_s {
                self.failsafe_hold_since = None;
                self.say(Severity::Critical, "Failsafe: landing");
                match self.nav().descend(self.reference_position(), None) {
                    Ok(st) => {
                        self.job = Job::Stages(vec![st]);
                        self.set_mode(FlightMode::Land);
                    }
                    Err(e) => self.say(Severity::Critical, format!("cannot land here: {e}")),
                }
            }
        }
    }
}

impl Commander {
    /// The tracking failsafe: while flying stages, a vehicle more than `track_error_max` from
    /// its reference for `track_error_s` (sim time: the vehicle's physics) cannot follow — too
    /// weak, blocked, its motors failing. The mission pauses where the vehicle is (nothing it
    /// did not reach is reported), and it holds there or lands (`track_loss_action`; on the
    /// ground, or already landing for this failsafe, it lands), with a STATUSTEXT saying why.
    pub(super) fn tracking_failsafe(
        &mut self,
        state: &VehicleState,
        reference: Option<&FlatOutput>,
        t: f64,
    ) {
        let (Job::Stages(stages), Some(r), true) = (&self.job, reference, self.armed) else {
            self.track_bad_since = None;
            return;
        };
        let descending = stages.first().is_some_and(|s| s.kind == StageKind::Descend);
        let err = (state.position - r.pos).norm();
        if err <= self.tuning.track_error_max {
            self.track_bad_since = None;
            return;
        }
        let since = *self.track_bad_since.get_or_insert(t);
        if t - since < self.tuning.track_error_s || (descending && self.failsafe) {
            return;
        }
        self.track_bad_since = None;
        let p = state.position;
        let on_ground = p.z <= self.map.surface_below(&p) + 2.0 * TOUCHDOWN_HEIGHT;
        let land = self.tuning.track_loss_action == 1 || on_ground || descending;
        let what = if self.mode == FlightMode::Mission {
            format!(", mission paused at item {}", self.mission_current)
        } else {
            String::new()
        };
        self.say(
            Severity::Critical,
            format!(
                "Failsafe: the vehicle cannot follow its trajectory ({err:.2} m off for {:.1} s){what}: {}",
                t - since,
                if land { "landing" } else { "holding" }
            ),
        );
        self.ctrl.reset();
        let descent = land.then(|| self.nav().descend(p, None));
        match descent {
            Some(Ok(st)) => {
                self.job = Job::Stages(vec![st]);
                self.set_mode(FlightMode::Land);
            }
            _ => {
                self.job = Job::Hold(FlatOutput::hold(p, r.yaw));
                self.set_mode(FlightMode::Loiter);
            }
        }
        self.failsafe = true;
    }

    /// What the vehicle says of itself (its HEARTBEAT's armed flag, its STATUSTEXTs): the
    /// texts go to the ground, and a vehicle that disarmed on its own — its watchdog cut the
    /// motors, a disarm by the vehicle — is disarmed here too: nothing is tracked with motors
    /// off, the mission is paused (nothing more is reached), and the ground is told why.
    pub fn vehicle_report(&mut self, report: VehicleReport) {
        for text in &report.texts {
            self.say(Severity::Warning, format!("vehicle: {text}"));
        }
        if report.armed == Some(false) && self.armed {
            let why = report
                .texts
                .last()
                .map(|t| format!(" ({t})"))
                .unwrap_or_default();
            self.cancel_planning("the vehicle disarmed");
            self.armed = false;
            self.armed_idle_since = None;
            self.job = Job::Ground;
            self.ctrl.reset();
            self.track_bad_since = None;
            let paused = if self.mode == FlightMode::Mission && !self.mission_finished {
                format!(", mission paused at item {}", self.mission_current)
            } else {
                String::new()
            };
            self.say(
                Severity::Critical,
                format!("Disarmed by the vehicle{why}{paused}"),
            );
            self.set_mode(FlightMode::Loiter);
            self.failsafe = true;
        }
    }
}
