//! The SITL's tick logic: [`Sim`] + the setpoint fault model + the mocap model, advanced one
//! control period at a time.
//!
//! Why it exists: the UDP server ([`crate::link`]) and the in-process path
//! (`quadpilot::vehicle::in_process::InProcessVehicle`) must fly *identically*. Both do only this:
//! read [`Harness::observation`], hand setpoints to [`Harness::deliver`], call
//! [`Harness::advance_tick`]. Everything that shapes what the vehicle sees and feels lives here,
//! in simulated time, so a run is a pure function of its inputs and seed.
//!
//! Time is kept as integer milliseconds (the physics step is 1 ms); the tick stamp is
//! `SimTime(ms / 1000)`, which is also exactly what a `time_boot_ms` decodes to on the wire.
//!
//! # Parameters
//! The onboard attitude gains are parameters ([`ATTITUDE_PARAMS`]). A request
//! ([`ParamRequest`], already resolved from its MAVLink name by [`qp_wire::codec`]) arrives with
//! [`Harness::deliver_param`] and travels the same radio as the setpoints: the link's
//! [`LinkFaults`] apply to it on arrival and to each reply ([`ParamReply`]) on the way back, from
//! their own seeded generators (so param traffic never shifts the setpoint faults). With no
//! latency a request is answered at once — even while lockstep time is frozen — otherwise when
//! it falls due inside [`Harness::advance_tick`]. Param traffic never advances time. A set takes
//! effect on the next attitude tick ([`Sim::set_attitude_gains`]) or is refused, and either way
//! the reply carries the value now in force (the protocol's rule), plus the reason on refusal.

use crate::environment::{Wind, WindConfig};
use crate::faults::{secs_to_ms, FaultStats, FaultyChannel, LinkFaults, Mocap, MocapConfig};
use crate::params::VehicleParams;
use crate::sensor::{RangeReading, RangeSensor, TrueObstacle};
use crate::sim::{ImuSample, Sim, Watchdog, PHYSICS_DT};
use qp_wire::gains::{GainsError, ParamReply, ParamRequest, ATTITUDE_PARAMS};
use qp_wire::state::{AttitudeTarget, VehicleState};
use qp_wire::units::SimTime;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// How the harness runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HarnessConfig {
    /// Control period, seconds (a whole number of 1 ms physics steps; 0.01 = 100 Hz).
    pub control_period: f64,
    /// Faults on the setpoint path (applied on arrival at the vehicle).
    pub faults: LinkFaults,
    /// The mocap model for the state path.
    pub mocap: MocapConfig,
    /// Seed for the fault and mocap generators.
    pub seed: u64,
    /// Wind and gusts.
    #[serde(default)]
    pub wind: WindConfig,
    /// A motor failure: at this simulated time, s, the vehicle cuts its motors and disarms
    /// (reported as [`HarnessEvent::MotorCut`], a STATUSTEXT over MAVLink). A fault for testing
    /// that the autopilot watches its vehicle; `None`: never.
    #[serde(default)]
    pub motor_cut_at: Option<f64>,
}

impl Default for HarnessConfig {
    fn default() -> Self {
        HarnessConfig {
            control_period: 0.01,
            faults: LinkFaults::none(),
            mocap: MocapConfig::default(),
            seed: 0,
            wind: WindConfig::default(),
            motor_cut_at: None,
        }
    }
}

impl HarnessConfig {
    pub fn validate(&self) -> Result<(), HarnessError> {
        let steps = self.control_period / PHYSICS_DT;
        if !self.control_period.is_finite()
            || self.control_period < PHYSICS_DT
            || self.control_period > 1.0
            || (steps - steps.round()).abs() > 1e-6
        {
            return Err(HarnessError::Config(format!(
                "control_period must be a whole number of {PHYSICS_DT} s steps in [0.001, 1] s, \
                 got {}",
                self.control_period
            )));
        }
        self.faults.validate().map_err(HarnessError::Config)?;
        self.mocap.validate().map_err(HarnessError::Config)?;
        self.wind.validate().map_err(HarnessError::Config)?;
        if let Some(t) = self.motor_cut_at {
            if !(t.is_finite() && t >= 0.0) {
                return Err(HarnessError::Config(format!(
                    "motor_cut_at must be a time ≥ 0 s, got {t}"
                )));
            }
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    #[error("invalid harness configuration: {0}")]
    Config(String),
    #[error("invalid vehicle: {0}")]
    Sensor(String),
}

/// Something worth reporting that happened during a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HarnessEvent {
    /// The commander watchdog changed state.
    Watchdog { from: Watchdog, to: Watchdog },
    /// The motors failed ([`HarnessConfig::motor_cut_at`]): cut, and the vehicle disarmed.
    MotorCut,
}

/// What the parameter service has done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamStats {
    /// Requests that reached the vehicle (after the fault model).
    pub requests: u64,
    pub sets_applied: u64,
    pub sets_refused: u64,
    /// Faults on the requests and on the replies.
    pub request_faults: FaultStats,
    pub reply_faults: FaultStats,
}

/// Sim + faults + mocap + tick logic. See the module doc.
#[derive(Debug, Clone)]
pub struct Harness {
    sim: Sim,
    cfg: HarnessConfig,
    period_ms: u64,
    now_ms: u64,
    setpoints: FaultyChannel<AttitudeTarget>,
    /// Requests and replies, each with the token of whoever asked ([`Self::deliver_param_from`]).
    param_requests: FaultyChannel<(ParamRequest, u32)>,
    param_replies: FaultyChannel<(ParamReply, u32)>,
    param_out: Vec<(u32, ParamReply)>,
    param_stats: ParamStats,
    mocap: Mocap,
    wind: Wind,
    last_watchdog: Watchdog,
    /// The configured motor failure has happened.
    motors_failed: bool,
    events: Vec<HarnessEvent>,
    /// The range sensor, and the true world it sees (empty: nothing to see).
    sensor: RangeSensor,
    obstacles: Vec<TrueObstacle>,
    /// Readings not yet taken by the link, oldest first (bounded by [`MAX_PENDING_RANGES`]).
    ranges: VecDeque<RangeReading>,
    ranges_dropped: u64,
    /// When the vehicle was first armed (its flight's start: `fly` arms before its first tick,
    /// a GCS when it takes off), the clock of the true world's changes.
    flight_start_ms: Option<u64>,
}

/// Readings the harness keeps for a link that does not take them (a few scans' worth).
pub const MAX_PENDING_RANGES: usize = 1024;

/// Distinct, fixed generator seeds derived from one user seed.
fn derive_seed(seed: u64, stream: u64) -> u64 {
    // splitmix64 finaliser
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Harness {
    /// A disarmed vehicle in `initial` (see [`Sim::new`]); call `sim_mut().arm_in_air()` or
    /// `sim_mut().set_ground_height(..)` before the first tick to choose the start.
    pub fn new(
        params: VehicleParams,
        initial: VehicleState,
        cfg: HarnessConfig,
    ) -> Result<Harness, HarnessError> {
        cfg.validate()?;
        params
            .range_sensor
            .validate()
            .map_err(HarnessError::Sensor)?;
        let sim = Sim::new(params.clone(), initial);
        let mocap = Mocap::new(cfg.mocap, derive_seed(cfg.seed, 2), &sim.state(), 0);
        Ok(Harness {
            period_ms: secs_to_ms(cfg.control_period).max(1),
            now_ms: 0,
            setpoints: FaultyChannel::new(cfg.faults, derive_seed(cfg.seed, 1)),
            param_requests: FaultyChannel::new(cfg.faults, derive_seed(cfg.seed, 4)),
            param_replies: FaultyChannel::new(cfg.faults, derive_seed(cfg.seed, 5)),
            param_out: Vec::new(),
            param_stats: ParamStats::default(),
            mocap,
            wind: Wind::new(cfg.wind, derive_seed(cfg.seed, 3)),
            last_watchdog: sim.watchdog(),
            motors_failed: false,
            events: Vec::new(),
            sensor: RangeSensor::new(params.range_sensor.clone(), derive_seed(cfg.seed, 6)),
            obstacles: Vec::new(),
            ranges: VecDeque::new(),
            ranges_dropped: 0,
            flight_start_ms: None,
            sim,
            cfg,
        })
    }

    pub fn config(&self) -> &HarnessConfig {
        &self.cfg
    }

    /// Simulated time of the current tick.
    pub fn time(&self) -> SimTime {
        SimTime(self.now_ms as f64 / 1e3)
    }

    /// Simulated time of the current tick, whole milliseconds (= `time_boot_ms` on the wire).
    pub fn now_ms(&self) -> u64 {
        self.now_ms
    }

    /// Control period, whole milliseconds.
    pub fn period_ms(&self) -> u64 {
        self.period_ms
    }

    /// What the offboard computer sees this tick: the mocap view (delayed, noisy) stamped with
    /// the tick time, and the current rotor speeds (telemetry, not mocap).
    pub fn observation(&self) -> VehicleState {
        let mut s = self.mocap.view(self.now_ms);
        s.time = self.time();
        s.rotor_speeds = self.sim.state().rotor_speeds;
        s
    }

    /// A setpoint arrives at the vehicle now. It goes through the fault model (lost, duplicated,
    /// delayed from *now*) and reaches the attitude controller when due. `sent_for_tick` is the
    /// tick it answers; lockstep matching happens before this call, so it is informational.
    pub fn deliver(&mut self, target: AttitudeTarget, sent_for_tick: SimTime) {
        let _ = sent_for_tick;
        self.setpoints.push(target, self.now_ms);
    }

    /// Run the physics for one control period, applying setpoints as they fall due and sampling
    /// the mocap, then note watchdog changes.
    pub fn advance_tick(&mut self) {
        if self.flight_start_ms.is_none() && self.sim.is_armed() {
            self.flight_start_ms = Some(self.now_ms);
        }
        if !self.cfg.wind.is_calm() {
            self.wind.step(self.period_ms as f64 * PHYSICS_DT);
            let f = self
                .wind
                .force(&self.sim.state().attitude, &self.sim.params().linear_drag);
            self.sim.set_external_force(f);
        }
        for _ in 0..self.period_ms {
            while let Some(t) = self.setpoints.pop_due(self.now_ms) {
                self.sim.set_target(t);
            }
            self.service_params();
            self.sim.step();
            self.now_ms += 1;
            self.mocap.record(&self.sim.state(), self.now_ms);
        }
        self.service_params();
        if self.sensor.params().enabled {
            let s = self.sim.state();
            let readings = self.sensor.sample(
                self.now_ms,
                self.flight_s(),
                &s.position,
                &s.attitude,
                &self.obstacles,
            );
            for r in readings {
                if self.ranges.len() == MAX_PENDING_RANGES {
                    self.ranges.pop_front();
                    self.ranges_dropped += 1;
                }
                self.ranges.push_back(r);
            }
        }
        if let Some(at) = self.cfg.motor_cut_at {
            let due = self.now_ms as f64 * PHYSICS_DT >= at;
            if due && !self.motors_failed && self.sim.is_armed() {
                self.motors_failed = true;
                self.sim.disarm();
                self.events.push(HarnessEvent::MotorCut);
            }
        }
        let wd = self.sim.watchdog();
        if wd != self.last_watchdog {
            self.events.push(HarnessEvent::Watchdog {
                from: self.last_watchdog,
                to: wd,
            });
            self.last_watchdog = wd;
        }
    }

    /// A parameter request arrives at the vehicle now (see the module doc): through the fault
    /// model, answered at once if it is due now, else during [`Self::advance_tick`]. Collect the
    /// answers with [`Self::take_param_replies`].
    pub fn deliver_param(&mut self, request: ParamRequest) {
        self.deliver_param_from(request, 0);
    }

    /// [`Self::deliver_param`] from the requester `origin` (a token of the caller's choosing,
    /// e.g. a peer-table slot): every reply to it carries the same token, so a reply that falls
    /// due later still goes back to whoever asked ([`Self::take_param_replies_from`]).
    pub fn deliver_param_from(&mut self, request: ParamRequest, origin: u32) {
        self.param_requests.push((request, origin), self.now_ms);
        self.service_params();
    }

    /// Replies that have reached the autopilot's side of the radio, in order.
    pub fn take_param_replies(&mut self) -> Vec<ParamReply> {
        std::mem::take(&mut self.param_out)
            .into_iter()
            .map(|(_, r)| r)
            .collect()
    }

    /// [`Self::take_param_replies`], each with the token of the request it answers.
    pub fn take_param_replies_from(&mut self) -> Vec<(u32, ParamReply)> {
        std::mem::take(&mut self.param_out)
    }

    /// Parameter replies waiting for the caller ([`Self::take_param_replies`]).
    pub fn param_replies_waiting(&self) -> usize {
        self.param_out.len()
    }

    /// Set parameter `index` to `value` (wire units) directly, bypassing the radio (the
    /// in-process link): the same rule and the same answer as a PARAM_SET.
    pub fn apply_param(&mut self, index: usize, value: f64) -> ParamReply {
        let current = *self.sim.attitude_gains();
        let result = current
            .with_param(index, value)
            .and_then(|g| self.sim.set_attitude_gains(g));
        match result {
            Ok(()) => self.param_stats.sets_applied += 1,
            Err(_) => self.param_stats.sets_refused += 1,
        }
        self.reply(index, result.err())
    }

    pub fn param_stats(&self) -> ParamStats {
        ParamStats {
            request_faults: self.param_requests.stats(),
            reply_faults: self.param_replies.stats(),
            ..self.param_stats
        }
    }

    fn reply(&self, index: usize, error: Option<GainsError>) -> ParamReply {
        let value = ATTITUDE_PARAMS
            .get(index)
            .map_or(f64::NAN, |p| p.get(self.sim.attitude_gains()));
        ParamReply {
            index,
            value,
            error,
        }
    }

    /// Handle the requests due now; move the replies due now to the outbox.
    fn service_params(&mut self) {
        while let Some((r, origin)) = self.param_requests.pop_due(self.now_ms) {
            self.param_stats.requests += 1;
            let replies: Vec<ParamReply> = match r {
                ParamRequest::List => (0..ATTITUDE_PARAMS.len())
                    .map(|i| self.reply(i, None))
                    .collect(),
                ParamRequest::Read(i) if i < ATTITUDE_PARAMS.len() => vec![self.reply(i, None)],
                ParamRequest::Set { index, value } if index < ATTITUDE_PARAMS.len() => {
                    vec![self.apply_param(index, value)]
                }
                ParamRequest::Refused { index, error } if index < ATTITUDE_PARAMS.len() => {
                    self.param_stats.sets_refused += 1;
                    vec![self.reply(index, Some(error))]
                }
                _ => Vec::new(),
            };
            for reply in replies {
                self.param_replies.push((reply, origin), self.now_ms);
            }
        }
        while let Some((r, origin)) = self.param_replies.pop_due(self.now_ms) {
            self.param_out.push((origin, r));
        }
    }

    /// Ground truth now.
    pub fn truth(&self) -> VehicleState {
        self.sim.state()
    }

    pub fn imu(&self) -> ImuSample {
        self.sim.imu()
    }

    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    pub fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }

    /// What the setpoint fault model has done so far.
    pub fn fault_stats(&self) -> FaultStats {
        self.setpoints.stats()
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<HarnessEvent> {
        std::mem::take(&mut self.events)
    }

    /// Simulated seconds since the vehicle was first armed (0 until then): the clock of the
    /// obstacles' `appear_s` / `disappear_s` and the sensor's `stops_after_s`, "after take-off"
    /// whenever the take-off comes (a `serve` vehicle waits on the ground for its GCS).
    pub fn flight_s(&self) -> f64 {
        self.flight_start_ms
            .map_or(0.0, |t0| (self.now_ms - t0) as f64 * PHYSICS_DT)
    }

    /// The true world the range sensor sees (blocks, with the times they exist).
    pub fn set_obstacles(&mut self, obstacles: Vec<TrueObstacle>) {
        self.obstacles = obstacles;
    }

    /// The true world the range sensor sees.
    pub fn obstacles(&self) -> &[TrueObstacle] {
        &self.obstacles
    }

    /// The range readings measured since the last call, oldest first.
    pub fn take_ranges(&mut self) -> Vec<RangeReading> {
        self.ranges.drain(..).collect()
    }

    /// Readings dropped because nobody took them in time.
    pub fn ranges_dropped(&self) -> u64 {
        self.ranges_dropped
    }
}

/// A one-line human description of an event (STATUSTEXT, logs).
pub fn describe_event(e: &HarnessEvent, params: &VehicleParams) -> String {
    match e {
        HarnessEvent::Watchdog { to, .. } => match to {
            Watchdog::Nominal => "watchdog: setpoints back, nominal".to_string(),
            Watchdog::Levelling => format!(
                "watchdog: no setpoint for {:.1} s, levelling",
                params.watchdog.level_s
            ),
            Watchdog::Landing => format!(
                "watchdog: no setpoint for {:.1} s, landing",
                params.watchdog.land_s
            ),
            Watchdog::Cut => "watchdog: landed, motors cut".to_string(),
        },
        HarnessEvent::MotorCut => "motor failure: motors cut, disarmed".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use qp_wire::units::NormThrust;

    fn hover_harness(cfg: HarnessConfig) -> Harness {
        let p = VehicleParams::preset("crazyflie").unwrap();
        let mut h =
            Harness::new(p, VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0)), cfg).unwrap();
        h.sim_mut().arm_in_air();
        h
    }

    #[test]
    fn ticks_are_whole_milliseconds() {
        let mut h = hover_harness(HarnessConfig::default());
        for _ in 0..100 {
            h.advance_tick();
        }
        assert_eq!(h.now_ms(), 1000);
        assert_eq!(h.time(), SimTime(1.0));
        assert_eq!(h.observation().time, SimTime(1.0));
    }

    #[test]
    fn deterministic_with_faults() {
        let cfg = HarnessConfig {
            faults: LinkFaults::with_latency_loss(0.02, 0.005, 0.05),
            seed: 42,
            ..HarnessConfig::default()
        };
        let run = || {
            let mut h = hover_harness(cfg);
            let hover = h.sim().params().hover_thrust();
            let mut out = Vec::new();
            for k in 0..300 {
                let obs = h.observation();
                let u = NormThrust(hover.0 + 0.3 * (1.0 - obs.position.z));
                h.deliver(AttitudeTarget::level(0.0, u), h.time());
                h.advance_tick();
                if k % 10 == 0 {
                    out.push(h.truth());
                }
            }
            (out, h.fault_stats())
        };
        let (a, sa) = run();
        let (b, sb) = run();
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        assert!(sa.lost > 0);
    }

    #[test]
    fn watchdog_events_reported() {
        let mut h = hover_harness(HarnessConfig::default());
        for _ in 0..600 {
            h.advance_tick();
        }
        let ev = h.take_events();
        let tos: Vec<_> = ev
            .iter()
            .map(|e| match e {
                HarnessEvent::Watchdog { to, .. } => *to,
                HarnessEvent::MotorCut => unreachable!("no motor failure configured"),
            })
            .collect();
        assert_eq!(
            tos,
            vec![Watchdog::Levelling, Watchdog::Landing, Watchdog::Cut]
        );
    }

    #[test]
    fn params_answer_at_once_without_latency_and_in_sim_time_with_it() {
        let mut h = hover_harness(HarnessConfig::default());
        let i = qp_wire::gains::AttitudeGains::param_index("MC_ROLLRATE_P").unwrap();
        h.deliver_param(ParamRequest::List);
        let all = h.take_param_replies();
        assert_eq!(all.len(), 12);
        assert_eq!(all[i].value, 162.0);
        assert_eq!(h.now_ms(), 0, "param traffic does not advance time");
        h.deliver_param(ParamRequest::Set {
            index: i,
            value: 40.0,
        });
        let r = h.take_param_replies();
        assert_eq!((r[0].index, r[0].value, r[0].error), (i, 40.0, None));
        assert_eq!(h.sim().attitude_gains().kp_rate[0], 40.0);
        assert_eq!(h.sim().params().attitude.kp_rate[0], 40.0);
        // Refused: answered with the value in force, and why.
        h.deliver_param(ParamRequest::Set {
            index: i,
            value: 5000.0,
        });
        let r = h.take_param_replies();
        assert_eq!(r[0].value, 40.0);
        assert!(matches!(r[0].error, Some(GainsError::OutOfRange { .. })));
        assert_eq!(h.param_stats().sets_refused, 1);

        // 20 ms each way: the answer comes 40 ms of simulated time later.
        let cfg = HarnessConfig {
            faults: LinkFaults::with_latency_loss(0.020, 0.0, 0.0),
            ..HarnessConfig::default()
        };
        let mut h = hover_harness(cfg);
        h.deliver_param(ParamRequest::Read(i));
        let mut at = None;
        for _ in 0..10 {
            h.advance_tick();
            if !h.take_param_replies().is_empty() && at.is_none() {
                at = Some(h.now_ms());
            }
        }
        assert_eq!(at, Some(40));
    }

    /// A vehicle that waits on the ground (a `serve` vehicle before its GCS arms it) has not
    /// started its flight: an obstacle that appears 0.3 s after take-off is not there before
    /// then, however long the SITL has run; nor is a sensor stop fault due before then.
    #[test]
    fn the_true_world_changes_on_the_flight_clock_from_the_first_arming() {
        let mut p = VehicleParams::preset("crazyflie").unwrap();
        p.range_sensor.enabled = true;
        p.range_sensor.stops_after_s = Some(2.0);
        let mut h = Harness::new(
            p,
            VehicleState::at_rest(Vector3::new(0.0, 0.0, 0.0)),
            HarnessConfig::default(),
        )
        .unwrap();
        // Walls 1 m ahead and behind, from 0.3 s after take-off.
        h.set_obstacles(vec![
            TrueObstacle {
                extents: [1.0, 1.2, -5.0, 5.0, -5.0, 5.0],
                appear_s: Some(0.3),
                disappear_s: None,
            },
            TrueObstacle {
                extents: [-1.2, -1.0, -5.0, 5.0, -5.0, 5.0],
                appear_s: Some(0.3),
                disappear_s: None,
            },
        ]);
        let hits = |h: &mut Harness| {
            h.take_ranges()
                .iter()
                .filter(|r| r.distance.is_some())
                .count()
        };
        for _ in 0..300 {
            h.advance_tick();
        }
        assert_eq!(h.flight_s(), 0.0);
        assert!(
            !h.take_ranges().is_empty(),
            "the sensor scans on the ground"
        );
        assert_eq!(hits(&mut h), 0);
        h.sim_mut().arm();
        for _ in 0..25 {
            h.advance_tick();
        }
        assert!((h.flight_s() - 0.25).abs() < 1e-9, "{}", h.flight_s());
        assert_eq!(hits(&mut h), 0, "not yet there 0.25 s after arming");
        for _ in 0..10 {
            h.advance_tick();
        }
        assert!(hits(&mut h) > 0, "there 0.35 s after arming");
        // The sensor's stop fault counts from take-off too: it still scans 1.9 s in, at 3 s of
        // SITL time past its 2 s.
        for _ in 0..155 {
            h.advance_tick();
        }
        assert!(!h.take_ranges().is_empty());
        for _ in 0..20 {
            h.advance_tick();
        }
        h.take_ranges();
        h.advance_tick();
        assert!(h.take_ranges().is_empty(), "stopped 2 s after take-off");
    }

    #[test]
    fn a_motor_failure_disarms_the_vehicle_at_its_time_and_says_so() {
        let mut h = hover_harness(HarnessConfig {
            motor_cut_at: Some(0.3),
            ..HarnessConfig::default()
        });
        let mut cut_at = None;
        for _ in 0..100 {
            h.advance_tick();
            let ev = h.take_events();
            if ev.contains(&HarnessEvent::MotorCut) {
                assert!(cut_at.is_none(), "one failure, reported once");
                cut_at = Some(h.sim().time());
                assert!(!h.sim().is_armed());
            }
        }
        let t = cut_at.expect("the failure happened");
        assert!((0.3..0.3 + 0.011).contains(&t.secs()), "at {t:?}");
        assert_eq!(
            describe_event(&HarnessEvent::MotorCut, h.sim().params()),
            "motor failure: motors cut, disarmed"
        );
    }
}
