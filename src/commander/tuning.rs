//! Live tuning: what a GCS may set through the parameter protocol ([`Tuning`]), and the onboard
//! attitude gains, which live on the vehicle — a change travels as an [`Action`] over the
//! vehicle link's parameter service, and the values the vehicle confirms win.

use super::{Action, Commander, Event, Rejection, Severity};
use crate::control::{ControllerKind, Gains};
use crate::mission::Mission;
use crate::vehicle::{GainOutcome, GainReport};
use nalgebra::Vector3;
use qp_wire::gains::AttitudeGains;

/// The finest planning resolution a GCS may fix, m (`QP_PLAN_RES`; 0 = auto).
pub const MIN_PLAN_RESOLUTION: f64 = 0.02;

/// Everything a GCS may tune live (the parameter protocol's table maps onto this).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuning {
    /// The position controller (`QP_CTRL`); switched only while landed and disarmed.
    pub controller: ControllerKind,
    pub gains: Gains,
    /// Largest commanded tilt, rad.
    pub max_tilt: f64,
    /// Trajectory speed limit, m/s.
    pub max_speed: f64,
    /// Trajectory acceleration limit, m/s².
    pub max_accel: f64,
    /// Vertical speed of takeoff and landing, m/s.
    pub climb_speed: f64,
    pub land_speed: f64,
    /// Planner voxel size, m (all axes); 0 (the default) = auto: the mission's resolution, or
    /// the rule for the map's size when that grid would be too large — what `quadpilot fly`
    /// plans at ([`crate::flight::prepare::grid_resolution`]). GCS parameter `QP_PLAN_RES`.
    pub plan_resolution: f64,
    /// Planner margin beyond the robot radius, m.
    pub plan_margin: f64,
    /// Offboard: no setpoint for this long → failsafe, s (PX4 COM_OF_LOSS_T).
    pub offboard_loss_s: f64,
    /// Offboard failsafe: hold this long, then land, s.
    pub offboard_hold_s: f64,
    /// Offboard loss action: 0 = land at once, 1 = hold then land (PX4 COM_OBL_ACT-like).
    pub offboard_loss_action: i32,
    /// Disarm when armed idle on the ground this long, s (0: never).
    pub disarm_preflight_s: f64,
    /// Disarm this long after touchdown, s.
    pub disarm_land_s: f64,
    /// Mission item acceptance radius, m (PX4 NAV_ACC_RAD).
    pub acceptance_radius: f64,
    /// Tracking failsafe: the vehicle this far from its reference, m (`QP_TRK_ERR`)…
    pub track_error_max: f64,
    /// … for this long (sim time), s (`QP_TRK_T`) cannot follow its trajectory.
    pub track_error_s: f64,
    /// Tracking failsafe action: 0 = hold where the vehicle is, 1 = land there (`QP_TRK_ACT`).
    pub track_loss_action: i32,
    /// Default takeoff height above home, m.
    pub takeoff_height: f64,
    /// The onboard attitude/rate gains (they live on the vehicle: a change is sent over the
    /// vehicle link's parameter service; the vehicle's confirmed values win).
    pub attitude: AttitudeGains,
}

impl Tuning {
    /// Defaults for a mission: speed/accel from the mission file or the CrazyFlie limits.
    pub fn for_mission(mission: &Mission, gains: Gains, home: &Vector3<f64>) -> Self {
        let (max_speed, max_accel) = crate::flight::prepare::mission_limits(mission);
        Tuning {
            controller: ControllerKind::Se3,
            gains,
            max_tilt: crate::control::ControlLimits::default().max_tilt,
            max_speed,
            max_accel,
            climb_speed: 0.5,
            land_speed: 0.4,
            plan_resolution: 0.0,
            plan_margin: mission.margin,
            offboard_loss_s: 1.0,
            offboard_hold_s: 3.0,
            offboard_loss_action: 1,
            disarm_preflight_s: 10.0,
            disarm_land_s: 0.5,
            acceptance_radius: 0.2,
            track_error_max: 0.5,
            track_error_s: 1.5,
            track_loss_action: 0,
            takeoff_height: (mission.start.z - home.z).max(0.5),
            attitude: AttitudeGains::default(),
        }
    }

    /// `plan_resolution` as the planning pipeline takes it: `None` for 0 (auto), else the fixed
    /// resolution.
    pub fn fixed_plan_resolution(&self) -> Option<f64> {
        (self.plan_resolution > 0.0).then_some(self.plan_resolution)
    }

    /// Check every value is usable; the parameter service also range-checks per parameter.
    pub fn validate(&self) -> Result<(), String> {
        let g = &self.gains;
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite() && *x >= 0.0);
        if !(finite(&g.kp) && finite(&g.kd) && finite(&g.ki) && finite(&g.integral_limit)) {
            return Err("gains must be finite and non-negative".into());
        }
        for (name, v) in [
            ("max_tilt", self.max_tilt),
            ("max_speed", self.max_speed),
            ("max_accel", self.max_accel),
            ("climb_speed", self.climb_speed),
            ("land_speed", self.land_speed),
            ("offboard_loss_s", self.offboard_loss_s),
            ("acceptance_radius", self.acceptance_radius),
            ("takeoff_height", self.takeoff_height),
            ("track_error_max", self.track_error_max),
            ("track_error_s", self.track_error_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be positive, got {v}"));
            }
        }
        for (name, v) in [
            ("plan_margin", self.plan_margin),
            ("offboard_hold_s", self.offboard_hold_s),
            ("disarm_preflight_s", self.disarm_preflight_s),
            ("disarm_land_s", self.disarm_land_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be non-negative, got {v}"));
            }
        }
        if !(self.plan_resolution == 0.0 || self.plan_resolution >= MIN_PLAN_RESOLUTION) {
            return Err(format!(
                "plan_resolution must be 0 (auto) or at least {MIN_PLAN_RESOLUTION} m, got {}",
                self.plan_resolution
            ));
        }
        if self.max_tilt >= std::f64::consts::FRAC_PI_2 {
            return Err("max_tilt must be below 90°".into());
        }
        if !(0..=1).contains(&self.offboard_loss_action) {
            return Err("offboard_loss_action must be 0 or 1".into());
        }
        if !(0..=1).contains(&self.track_loss_action) {
            return Err("track_loss_action must be 0 or 1".into());
        }
        Ok(())
    }
}

impl Commander {
    /// A GCS's new tuning: validated as a whole; new attitude gains must also leave the
    /// vehicle's attitude loop stable (the vehicle applies the same rule; refusing here answers
    /// at once).
    pub(super) fn tune(&mut self, t: Tuning) -> Result<(), Rejection> {
        t.validate().map_err(Rejection::Denied)?;
        if let Some(r) = t.fixed_plan_resolution() {
            // A fixed resolution overrides the rule for the map's size, up to a grid of
            // `FIXED_MAX_CELLS` cells.
            crate::flight::prepare::check_fixed_resolution(self.map.world(), r)
                .map_err(Rejection::Denied)?;
        }
        if t.controller != self.tuning.controller && self.armed {
            return Err(Rejection::Temporarily(format!(
                "controller stays {} while armed: land and disarm to switch to {}",
                self.tuning.controller, t.controller
            )));
        }
        if t.attitude != self.tuning.attitude {
            t.attitude
                .validate_for(&self.vehicle, qp_sitl::sim::ATTITUDE_DT)
                .map_err(|e| Rejection::Denied(format!("attitude gains: {e}")))?;
        }
        self.apply_tuning(t);
        Ok(())
    }

    fn apply_tuning(&mut self, t: Tuning) {
        let replan = t.plan_resolution != self.tuning.plan_resolution
            || t.plan_margin != self.tuning.plan_margin;
        if t.attitude != self.tuning.attitude {
            self.actions.push(Action::SetAttitudeGains(t.attitude));
        }
        if t.controller != self.ctrl.kind() {
            self.ctrl = crate::control::Controller::new(
                t.controller,
                t.gains,
                &self.vehicle.controllers,
                *self.ctrl.belief(),
            );
            self.say(Severity::Info, format!("controller {}", t.controller));
        }
        self.tuning = t;
        self.ctrl.set_se3_gains(t.gains);
        self.ctrl.limits_mut().max_tilt = t.max_tilt;
        if replan {
            self.map = std::sync::Arc::new(super::navigator::MapContext::new(
                &self.map.mission,
                &t,
                self.map.floor,
            ));
        }
    }

    /// A set of attitude gains could not be sent (no parameter service): the vehicle keeps what
    /// it has, and so does the tuning.
    pub(super) fn attitude_gains_not_sent(&mut self) {
        let back = self.attitude_confirmed.unwrap_or(self.vehicle.attitude);
        self.tuning.attitude = back;
        self.say(
            Severity::Warning,
            "attitude gains not sent: no parameter service",
        );
        self.events.push(Event::AttitudeGains(back));
    }

    /// What the vehicle link says of the onboard gains: its confirmed values (`None`: not all
    /// known yet), how many requests still wait, and the answers to the sets since last time.
    /// Refusals are told to the ground; once nothing waits, the vehicle's values are the
    /// tuning (a refused or unanswered set falls back to what the vehicle really flies with).
    pub fn vehicle_gains(
        &mut self,
        confirmed: Option<AttitudeGains>,
        pending: usize,
        reports: &[GainReport],
    ) {
        for r in reports {
            match r.outcome {
                GainOutcome::Accepted => {}
                GainOutcome::Refused { current } => self.say(
                    Severity::Warning,
                    format!(
                        "vehicle refused {} = {} (kept {current})",
                        r.name, r.requested
                    ),
                ),
                GainOutcome::NoAnswer => self.say(
                    Severity::Warning,
                    format!("vehicle did not answer {} = {}", r.name, r.requested),
                ),
            }
        }
        let Some(g) = confirmed else { return };
        self.attitude_confirmed = Some(g);
        if pending == 0 && !g.same_as(&self.tuning.attitude) {
            self.tuning.attitude = g;
            self.events.push(Event::AttitudeGains(g));
        }
    }
}
