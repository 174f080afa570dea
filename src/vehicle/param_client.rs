//! The autopilot's half of the parameter protocol for the vehicle's onboard attitude gains.
//!
//! Why it exists: [`super::udp::UdpVehicle`] must read the gains at connect and change them in
//! flight over a lossy radio without ever blocking the 100 Hz loop. This is that bookkeeping as
//! a pure state machine — no socket, no clock: every call takes "now" in milliseconds and
//! returns the messages to send — so the vehicle link drives it with *vehicle* (simulated)
//! time, which keeps lockstep runs bit-identical even when sets have to be retried, and tests
//! feed it messages directly.
//!
//! Per the mavlink.io parameter protocol: a `PARAM_SET` is resent until the `PARAM_VALUE` echo
//! arrives (`retries` more times, `timeout` apart); an echo with the requested value confirms
//! it. An echo with another value is the vehicle's "no" (it answers a refused set with the
//! unchanged value) when its `PARAM_ERROR` came with it (the SITL puts the two in one datagram,
//! error first: [`ParamClient::on_error`] pairs with the next [`ParamClient::on_value`] of the
//! same index, nothing else) or when it happens twice — once could be a stale reply to an
//! earlier read or set, so the set is resent at once. A refusal that may be the late answer to
//! an *earlier* set of the same parameter (one that went unanswered, or was retried) counts as
//! such a mismatch, not as a refusal, so it cannot refuse a newer set.
//!
//! **One set at a time.** The vehicle checks each parameter against its current others (range,
//! loop stability), so several sets in flight at once are unsafe: a lost and retried damping
//! set lets the gain arrive first and be refused, and the vehicle ends on a mix nobody asked
//! for. So [`ParamClient::set`] queues the changes and sends the next only once the previous one
//! is decided (echoed, refused or given up), in an order ([`safe_order`]) in which every
//! intermediate set of gains is stable on the vehicle's model ([`StabilityModel`]) — e.g. to
//! lower damping and gain together, the gain goes first. Where no such order exists (the target
//! itself is unstable, or the stable region is not reachable one parameter at a time) the
//! fixed order damping → rate gain → attitude gain → limit is used and a warning logged; the
//! vehicle refuses what it must. A set refused while others of its axis are still queued is
//! tried once more after them (the model may not be the vehicle's).
//!
//! Reads: `PARAM_REQUEST_LIST` first, then `PARAM_REQUEST_READ` by index for whatever did not
//! arrive. Values are keyed by name, as the spec says, and kept in wire units (float32, deg/s for
//! the rate limits).

use super::{GainOutcome, GainReport};
use qp_sitl::params::VehicleParams;
use qp_wire::codec::{self, MavMessage};
use qp_wire::gains::{same_value as same, AttitudeGains, GainKind, ATTITUDE_PARAMS};

const N: usize = ATTITUDE_PARAMS.len();

/// The fallback order of sets: damping first, then rate gains, attitude gains, limits.
const SET_ORDER: [GainKind; 4] = [
    GainKind::KdRate,
    GainKind::KpRate,
    GainKind::KpAtt,
    GainKind::MaxRate,
];

fn rank(i: usize) -> usize {
    let p = &ATTITUDE_PARAMS[i];
    let k = SET_ORDER.iter().position(|&k| k == p.kind).unwrap_or(4);
    k * 3 + p.axis
}

/// What the vehicle checks a live gain change against: its motor lag and attitude-loop period
/// ([`AttitudeGains::check_stability`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilityModel {
    /// Motor time constant, s.
    pub motor_tau: f64,
    /// Attitude controller period, s.
    pub dt: f64,
}

impl StabilityModel {
    /// The model of vehicle `p` (the SITL's attitude loop period).
    pub fn for_vehicle(p: &VehicleParams) -> Self {
        StabilityModel {
            motor_tau: p.motor_time_constant,
            dt: qp_sitl::sim::ATTITUDE_DT,
        }
    }
}

impl Default for StabilityModel {
    /// The default vehicle's (`crazyflie`).
    fn default() -> Self {
        Self::for_vehicle(&VehicleParams::preset("crazyflie").expect("built-in preset"))
    }
}

/// The order to apply the sets `wanted` (index, wire value) to `current`, one at a time, so
/// that every intermediate set of gains is stable on `model`; the flag says whether one was
/// found (else: the fallback order, see the module doc). Axes are independent (each axis' loop
/// has only its own three gains), so each is ordered on its own: out-of-range values first (the
/// vehicle refuses them, nothing changes), then roll, pitch, yaw, then the rate limits (no
/// effect on stability).
pub fn safe_order(
    current: &AttitudeGains,
    wanted: &[(usize, f64)],
    model: &StabilityModel,
) -> (Vec<usize>, bool) {
    let mut sorted: Vec<(usize, f64)> = wanted.to_vec();
    sorted.sort_by_key(|&(i, _)| rank(i));
    let in_range = |&(i, v): &(usize, f64)| ATTITUDE_PARAMS[i].check(v).is_ok();
    let mut order: Vec<usize> = sorted
        .iter()
        .filter(|w| !in_range(w))
        .map(|w| w.0)
        .collect();
    let mut safe = true;
    for axis in 0..3 {
        let items: Vec<(usize, f64)> = sorted
            .iter()
            .copied()
            .filter(|w| {
                let p = &ATTITUDE_PARAMS[w.0];
                in_range(w) && p.axis == axis && p.kind != GainKind::MaxRate
            })
            .collect();
        match safe_axis_order(current, &items, axis, model) {
            Some(seq) => order.extend(seq),
            None => {
                safe = false;
                order.extend(items.iter().map(|w| w.0));
            }
        }
    }
    order.extend(
        sorted
            .iter()
            .filter(|w| in_range(w) && ATTITUDE_PARAMS[w.0].kind == GainKind::MaxRate)
            .map(|w| w.0),
    );
    (order, safe)
}

fn axis_stable(g: &AttitudeGains, axis: usize, m: &StabilityModel) -> bool {
    let r = g.loop_radius(m.motor_tau, m.dt)[axis];
    r.is_finite() && r < 1.0 - 1e-9
}

/// The first permutation of `items` (at most three: one axis' gains), in the fallback order's
/// preference, that keeps the axis stable after every step.
fn safe_axis_order(
    current: &AttitudeGains,
    items: &[(usize, f64)],
    axis: usize,
    m: &StabilityModel,
) -> Option<Vec<usize>> {
    fn go(
        g: &AttitudeGains,
        left: &[(usize, f64)],
        axis: usize,
        m: &StabilityModel,
        out: &mut Vec<usize>,
    ) -> bool {
        if left.is_empty() {
            return true;
        }
        for k in 0..left.len() {
            let (i, v) = left[k];
            let mut next = *g;
            ATTITUDE_PARAMS[i].put(&mut next, v);
            if !axis_stable(&next, axis, m) {
                continue;
            }
            let rest: Vec<(usize, f64)> = left
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != k)
                .map(|(_, w)| *w)
                .collect();
            out.push(i);
            if go(&next, &rest, axis, m, out) {
                return true;
            }
            out.pop();
        }
        false
    }
    let mut out = Vec::new();
    go(current, items, axis, m, &mut out).then_some(out)
}

#[derive(Debug, Clone, Copy)]
struct PendingSet {
    index: usize,
    value: f64,
    sent_ms: u64,
    attempts: u32,
    mismatches: u32,
}

#[derive(Debug, Clone, Copy)]
struct PendingRead {
    sent_ms: u64,
    attempts: u32,
}

/// Late answers to earlier sets of one parameter that may still arrive, at most.
const STALE_MAX: u32 = 64;

/// See the module doc.
#[derive(Debug, Clone)]
pub struct ParamClient {
    timeout_ms: u64,
    retries: u32,
    model: StabilityModel,
    confirmed: [Option<f64>; N],
    /// Values asked for and not sent yet.
    wanted: [Option<f64>; N],
    /// Refused once while others were queued: tried again last, and final the second time.
    deferred: [bool; N],
    /// The one set in flight.
    current: Option<PendingSet>,
    /// Answers to earlier sets of each parameter that may still come (unanswered tries).
    stale: [u32; N],
    /// A PARAM_ERROR about this index just arrived (pairs with its PARAM_VALUE).
    error_for: Option<usize>,
    reads: [Option<PendingRead>; N],
    reports: Vec<GainReport>,
    /// Sets planned with no stable order found (see [`safe_order`]).
    unsafe_plans: u64,
}

/// The float32 wire image of a value.
fn wire_value(v: f64) -> f64 {
    v as f32 as f64
}

impl ParamClient {
    /// `timeout_ms` between tries, `retries` extra tries after the first; sets ordered for the
    /// default vehicle's stability (see [`Self::with_model`]).
    pub fn new(timeout_ms: u64, retries: u32) -> Self {
        ParamClient {
            timeout_ms: timeout_ms.max(1),
            retries,
            model: StabilityModel::default(),
            confirmed: [None; N],
            wanted: [None; N],
            deferred: [false; N],
            current: None,
            stale: [0; N],
            error_for: None,
            reads: [None; N],
            reports: Vec::new(),
            unsafe_plans: 0,
        }
    }

    /// Order sets for the stability of this vehicle model.
    pub fn with_model(mut self, model: StabilityModel) -> Self {
        self.model = model;
        self
    }

    /// Start reading every parameter not known yet: one `PARAM_REQUEST_LIST`.
    pub fn read_all(&mut self, now_ms: u64) -> Vec<MavMessage> {
        for i in 0..N {
            if self.confirmed[i].is_none() {
                self.reads[i] = Some(PendingRead {
                    sent_ms: now_ms,
                    attempts: 1,
                });
            }
        }
        vec![MavMessage::PARAM_REQUEST_LIST(codec::param_request_list())]
    }

    /// Queue the sets that take the vehicle to `gains` (see [`crate::vehicle::VehicleLink::
    /// set_attitude_gains`]), replacing what was queued before; returns the first transmission
    /// if no set is in flight (the others follow one by one as each is decided).
    pub fn set(&mut self, gains: &AttitudeGains, now_ms: u64) -> Vec<MavMessage> {
        for (i, p) in ATTITUDE_PARAMS.iter().enumerate() {
            let v = wire_value(p.get(gains));
            let in_flight = self.current.filter(|c| c.index == i).map(|c| c.value);
            let known = in_flight.or(self.confirmed[i]);
            self.deferred[i] = false;
            self.wanted[i] = (!known.is_some_and(|k| same(k, v))).then_some(v);
        }
        if self.current.is_none() {
            self.start_next(now_ms)
        } else {
            Vec::new()
        }
    }

    /// Send the next queued set, in a stable order from the confirmed gains (or the fallback
    /// order while they are not all known).
    fn start_next(&mut self, now_ms: u64) -> Vec<MavMessage> {
        debug_assert!(self.current.is_none());
        for i in 0..N {
            if let (Some(w), Some(c)) = (self.wanted[i], self.confirmed[i]) {
                if same(c, w) {
                    self.wanted[i] = None;
                    self.deferred[i] = false;
                }
            }
        }
        let queued: Vec<(usize, f64)> = (0..N)
            .filter_map(|i| self.wanted[i].map(|v| (i, v)))
            .collect();
        if queued.is_empty() {
            return Vec::new();
        }
        let fresh: Vec<(usize, f64)> = queued
            .iter()
            .copied()
            .filter(|w| !self.deferred[w.0])
            .collect();
        let pick = if fresh.is_empty() { &queued } else { &fresh };
        let next = match self.gains() {
            Some(g) => {
                let (order, safe) = safe_order(&g, pick, &self.model);
                if !safe {
                    self.unsafe_plans += 1;
                    tracing::warn!(
                        target: "vehicle",
                        "no order of the attitude-gain sets keeps every step stable; the \
                         vehicle may refuse some"
                    );
                }
                order[0]
            }
            None => pick
                .iter()
                .min_by_key(|w| rank(w.0))
                .map(|w| w.0)
                .expect("non-empty"),
        };
        let v = self.wanted[next].take().expect("queued");
        self.current = Some(PendingSet {
            index: next,
            value: v,
            sent_ms: now_ms,
            attempts: 1,
            mismatches: 0,
        });
        vec![MavMessage::PARAM_SET(codec::param_set(next, v))]
    }

    /// The set in flight is decided: report it, note how many of its tries may still be
    /// answered, and send the next.
    fn decide(&mut self, outcome: GainOutcome, now_ms: u64) -> Vec<MavMessage> {
        let Some(p) = self.current.take() else {
            return Vec::new();
        };
        let answered = u32::from(outcome != GainOutcome::NoAnswer);
        self.stale[p.index] = (self.stale[p.index] + p.attempts - answered).min(STALE_MAX);
        let axis = ATTITUDE_PARAMS[p.index].axis;
        let others_queued = (0..N).any(|j| {
            self.wanted[j].is_some()
                && ATTITUDE_PARAMS[j].axis == axis
                && ATTITUDE_PARAMS[j].kind != GainKind::MaxRate
        });
        if matches!(outcome, GainOutcome::Refused { .. })
            && !self.deferred[p.index]
            && others_queued
            && self.wanted[p.index].is_none()
        {
            // Try it again after the others of its axis (the model may not be the vehicle's).
            self.deferred[p.index] = true;
            self.wanted[p.index] = Some(p.value);
        } else {
            self.deferred[p.index] = false;
            self.reports.push(GainReport {
                name: ATTITUDE_PARAMS[p.index].name,
                requested: p.value,
                outcome,
            });
        }
        self.start_next(now_ms)
    }

    /// A `PARAM_VALUE` for parameter `i` (wire units) arrived.
    pub fn on_value(&mut self, i: usize, value: f64, now_ms: u64) -> Vec<MavMessage> {
        let refused = self.error_for.take() == Some(i);
        if i >= N {
            return Vec::new();
        }
        self.confirmed[i] = Some(value);
        self.reads[i] = None;
        let Some(mut p) = self.current.filter(|c| c.index == i) else {
            self.stale[i] = self.stale[i].saturating_sub(1);
            return Vec::new();
        };
        if same(value, p.value) {
            return self.decide(GainOutcome::Accepted, now_ms);
        }
        if refused && self.stale[i] == 0 {
            return self.decide(GainOutcome::Refused { current: value }, now_ms);
        }
        self.stale[i] = self.stale[i].saturating_sub(1);
        p.mismatches += 1;
        if p.mismatches >= 2 || p.attempts > self.retries {
            return self.decide(GainOutcome::Refused { current: value }, now_ms);
        }
        p.attempts += 1;
        p.sent_ms = now_ms;
        self.current = Some(p);
        vec![MavMessage::PARAM_SET(codec::param_set(i, p.value))]
    }

    /// A `PARAM_ERROR` about parameter `i` arrived: it refers to the `PARAM_VALUE` of `i` that
    /// follows it in the same datagram (see [`Self::end_datagram`]).
    pub fn on_error(&mut self, i: usize) {
        self.error_for = Some(i);
    }

    /// The datagram is over: a `PARAM_ERROR` not followed by its `PARAM_VALUE` pairs with
    /// nothing.
    pub fn end_datagram(&mut self) {
        self.error_for = None;
    }

    /// Resend what has waited `timeout` since its last try; give up after the last one.
    pub fn poll(&mut self, now_ms: u64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        if let Some(mut p) = self.current {
            if now_ms.saturating_sub(p.sent_ms) >= self.timeout_ms {
                if p.attempts > self.retries {
                    out.extend(self.decide(GainOutcome::NoAnswer, now_ms));
                } else {
                    p.attempts += 1;
                    p.sent_ms = now_ms;
                    self.current = Some(p);
                    out.push(MavMessage::PARAM_SET(codec::param_set(p.index, p.value)));
                }
            }
        }
        for i in 0..N {
            if let Some(mut r) = self.reads[i] {
                if now_ms.saturating_sub(r.sent_ms) >= self.timeout_ms {
                    if r.attempts > self.retries {
                        self.reads[i] = None;
                    } else {
                        r.attempts += 1;
                        r.sent_ms = now_ms;
                        self.reads[i] = Some(r);
                        out.push(MavMessage::PARAM_REQUEST_READ(codec::param_request_read(i)));
                    }
                }
            }
        }
        out
    }

    /// Restart every timer at `now_ms` (the caller switches clocks).
    pub fn rebase(&mut self, now_ms: u64) {
        for p in self.current.iter_mut() {
            p.sent_ms = now_ms;
        }
        for r in self.reads.iter_mut().flatten() {
            r.sent_ms = now_ms;
        }
    }

    /// The confirmed gains, once every parameter is known.
    pub fn gains(&self) -> Option<AttitudeGains> {
        let mut g = AttitudeGains::default();
        for (p, v) in ATTITUDE_PARAMS.iter().zip(self.confirmed.iter()) {
            p.put(&mut g, (*v)?);
        }
        Some(g)
    }

    /// Sets (queued or in flight) and reads still waiting.
    pub fn pending(&self) -> usize {
        self.wanted.iter().flatten().count()
            + usize::from(self.current.is_some())
            + self.reads.iter().flatten().count()
    }

    /// Sets still waiting, queued or in flight.
    pub fn sets_pending(&self) -> usize {
        self.wanted.iter().flatten().count() + usize::from(self.current.is_some())
    }

    /// Reads still waiting.
    pub fn reads_pending(&self) -> usize {
        self.reads.iter().flatten().count()
    }

    /// Times a batch of sets had no order that keeps every step stable (see [`safe_order`]).
    pub fn unsafe_plans(&self) -> u64 {
        self.unsafe_plans
    }

    pub fn take_reports(&mut self) -> Vec<GainReport> {
        std::mem::take(&mut self.reports)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use qp_sitl::params::VehicleParams;

    fn defaults() -> AttitudeGains {
        VehicleParams::preset("crazyflie").unwrap().attitude
    }

    fn know_all(c: &mut ParamClient, g: &AttitudeGains) {
        for (i, p) in ATTITUDE_PARAMS.iter().enumerate() {
            c.on_value(i, wire_value(p.get(g)), 0);
        }
    }

    fn sets(msgs: &[MavMessage]) -> Vec<(String, f32)> {
        msgs.iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_SET(s) => Some((
                    codec::param_id_str(&s.param_id).unwrap().to_string(),
                    s.param_value,
                )),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn only_changes_go_out_one_at_a_time_damping_first_and_echo_confirms() {
        let mut c = ParamClient::new(200, 3);
        assert_eq!(c.gains(), None);
        let g0 = defaults();
        know_all(&mut c, &g0);
        assert_eq!(c.gains().unwrap().kp_rate, g0.kp_rate);
        let mut g = g0;
        g.kp_att[0] = 12.0;
        g.kd_rate[0] = 5.0;
        let out = sets(&c.set(&g, 10));
        assert_eq!(
            out,
            vec![("MC_ROLLRATE_D".into(), 5.0)],
            "one set in flight"
        );
        assert!(c.set(&g, 11).is_empty(), "already queued");
        assert_eq!(c.pending(), 2);
        let d = AttitudeGains::param_index("MC_ROLLRATE_D").unwrap();
        let i = AttitudeGains::param_index("MC_ROLL_P").unwrap();
        // The echo decides the first and releases the next.
        assert_eq!(
            sets(&c.on_value(d, 5.0, 12)),
            vec![("MC_ROLL_P".into(), 12.0)]
        );
        assert!(c.on_value(i, 12.0, 13).is_empty());
        let r = c.take_reports();
        assert_eq!(r.len(), 2);
        assert_eq!(
            (r[1].name, r[1].outcome),
            ("MC_ROLL_P", GainOutcome::Accepted)
        );
        assert_eq!(c.pending(), 0);
    }

    #[test]
    fn lowering_damping_and_gain_together_sends_the_gain_first_every_step_stable() {
        let m = StabilityModel::default();
        let stable = |g: &AttitudeGains| g.check_stability(m.motor_tau, m.dt).is_ok();
        // From a stiff roll (attitude gain 40, stable thanks to the damping) back to the
        // default gain with less damping than now: damping first would be unstable.
        let mut g0 = defaults();
        g0.kp_att[0] = 40.0;
        assert!(stable(&g0));
        let mut target = g0;
        target.kp_att[0] = 10.0;
        let mut kd = g0.kd_rate[0];
        let mut found = None;
        while kd > 0.0 {
            kd -= 0.01 * g0.kd_rate[0].max(0.01);
            let mut t = target;
            t.kd_rate[0] = kd.max(0.0);
            let mut damping_first = g0;
            damping_first.kd_rate[0] = kd.max(0.0);
            if stable(&t) && !stable(&damping_first) {
                found = Some(t);
                break;
            }
        }
        let mut target = found.expect("a damping that needs the lower gain first");
        target.kd_rate[0] = wire_value(target.kd_rate[0]);
        target.kp_att[0] = wire_value(target.kp_att[0]);
        let mut c = ParamClient::new(200, 3);
        know_all(&mut c, &g0);
        let first = sets(&c.set(&target, 0));
        assert_eq!(first.len(), 1);
        assert_eq!(first[0].0, "MC_ROLL_P", "the gain before the damping");
        let (i, d) = (
            AttitudeGains::param_index("MC_ROLL_P").unwrap(),
            AttitudeGains::param_index("MC_ROLLRATE_D").unwrap(),
        );
        let mut mid = g0;
        mid.kp_att[0] = target.kp_att[0];
        assert!(stable(&mid));
        let next = sets(&c.on_value(i, target.kp_att[0], 1));
        assert_eq!(next[0].0, "MC_ROLLRATE_D");
        c.on_value(d, target.kd_rate[0], 2);
        assert!(c
            .take_reports()
            .iter()
            .all(|r| r.outcome == GainOutcome::Accepted));
        assert_eq!(c.unsafe_plans(), 0);
        // An unstable target has no safe order: said, and the fallback order is used.
        let mut bad = g0;
        bad.kd_rate[0] = 0.0;
        bad.kp_att[0] = 40.0;
        let (_, safe) = safe_order(&g0, &[(d, 0.0), (i, 40.0)], &m);
        assert!(!safe || stable(&bad));
    }

    /// A vehicle by the SITL's rule behind a lossy radio: every set checked against its current
    /// gains; requests and answers lost by a fixed pattern.
    #[test]
    fn sets_through_loss_end_on_the_target_never_on_a_mix() {
        let p = VehicleParams::preset("crazyflie").unwrap();
        let dt = qp_sitl::sim::ATTITUDE_DT;
        // From stiff roll and pitch (attitude gain 40) to soft ones with less damping, rate
        // gains changed too: damping first (the old fixed order) is unstable, and with every
        // set in flight at once loss reorders them further.
        let mut g0 = defaults();
        g0.kp_att[0] = 40.0;
        g0.kp_att[1] = 40.0;
        g0.validate_for(&p, dt).unwrap();
        let mut target = g0;
        for a in 0..3 {
            target.kp_att[a] = wire_value(if a < 2 { 10.0 } else { g0.kp_att[a] * 0.5 });
            target.kd_rate[a] = wire_value(if a < 2 { 0.5 } else { g0.kd_rate[a] * 0.3 });
            target.kp_rate[a] = wire_value(g0.kp_rate[a] * 0.8);
        }
        target.validate_for(&p, dt).unwrap();
        let mut damping_first = g0;
        damping_first.kd_rate = target.kd_rate;
        assert!(damping_first.validate_for(&p, dt).is_err());
        for seed in 0..40u64 {
            let mut vehicle = g0;
            let mut c = ParamClient::new(100, 30);
            know_all(&mut c, &g0);
            let mut lcg = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let mut lost = move || {
                lcg = lcg
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (lcg >> 33) % 10 < 3 // 30 % loss
            };
            let mut out = c.set(&target, 0);
            for now in 0..10_000u64 {
                let mut answers = Vec::new();
                for m in out.drain(..) {
                    let MavMessage::PARAM_SET(s) = m else {
                        continue;
                    };
                    if lost() {
                        continue;
                    }
                    let i = AttitudeGains::param_index(codec::param_id_str(&s.param_id).unwrap())
                        .unwrap();
                    let refused = match vehicle.with_param(i, s.param_value as f64) {
                        Ok(g) if g.validate_for(&p, dt).is_ok() => {
                            vehicle = g;
                            false
                        }
                        _ => true,
                    };
                    if !lost() {
                        answers.push((i, ATTITUDE_PARAMS[i].get(&vehicle), refused));
                    }
                }
                for (i, v, refused) in answers {
                    if refused {
                        c.on_error(i);
                    }
                    out.extend(c.on_value(i, wire_value(v), now));
                    c.end_datagram();
                }
                out.extend(c.poll(now));
                if c.pending() == 0 && out.is_empty() {
                    break;
                }
            }
            let reports = c.take_reports();
            assert!(
                reports.iter().all(|r| r.outcome == GainOutcome::Accepted),
                "seed {seed}: {reports:?}"
            );
            for q in ATTITUDE_PARAMS.iter() {
                assert!(
                    same(q.get(&vehicle), q.get(&target)),
                    "seed {seed}: {}",
                    q.name
                );
            }
        }
    }

    #[test]
    fn a_stale_refusal_of_an_older_set_does_not_refuse_a_newer_one() {
        let i = AttitudeGains::param_index("MC_ROLLRATE_P").unwrap();
        let mut c = ParamClient::new(100, 5);
        know_all(&mut c, &defaults());
        let mut bad = defaults();
        bad.kp_rate[0] = 1900.0;
        c.set(&bad, 0);
        // The first try's answer is late; the retry is refused.
        assert_eq!(sets(&c.poll(100)).len(), 1);
        c.on_error(i);
        c.on_value(i, 162.0, 101);
        c.end_datagram();
        assert!(matches!(
            c.take_reports()[0].outcome,
            GainOutcome::Refused { .. }
        ));
        // A new, good set; then the first try's refusal arrives at last.
        let mut good = defaults();
        good.kp_rate[0] = 120.0;
        assert_eq!(sets(&c.set(&good, 200)).len(), 1);
        c.on_error(i);
        let again = c.on_value(i, 162.0, 201);
        c.end_datagram();
        assert_eq!(
            sets(&again),
            vec![("MC_ROLLRATE_P".into(), 120.0)],
            "resent"
        );
        assert!(c.take_reports().is_empty(), "not refused by a stale answer");
        c.on_value(i, 120.0, 202);
        assert_eq!(c.take_reports()[0].outcome, GainOutcome::Accepted);
        // A PARAM_ERROR pairs only with the PARAM_VALUE right after it.
        let mut c = ParamClient::new(100, 5);
        know_all(&mut c, &defaults());
        c.set(&good, 0);
        c.on_error(i);
        c.end_datagram();
        c.on_value(i, 162.0, 1); // a stale read reply, no error with it: resent
        assert!(c.take_reports().is_empty());
    }

    #[test]
    fn retries_on_timeout_then_gives_up() {
        let mut c = ParamClient::new(100, 2);
        know_all(&mut c, &defaults());
        let mut g = defaults();
        g.kp_rate[2] = 30.0;
        assert_eq!(c.set(&g, 0).len(), 1);
        assert!(c.poll(99).is_empty());
        assert_eq!(sets(&c.poll(100)).len(), 1);
        assert_eq!(sets(&c.poll(200)).len(), 1);
        assert!(c.poll(299).is_empty());
        assert!(c.poll(300).is_empty(), "3 tries, then no more");
        let r = c.take_reports();
        assert_eq!(r[0].outcome, GainOutcome::NoAnswer);
        assert_eq!(c.pending(), 0);
    }

    #[test]
    fn refusal_by_error_or_by_two_old_echoes_stale_echo_resends() {
        let i = AttitudeGains::param_index("MC_ROLLRATE_P").unwrap();
        let mut g = defaults();
        g.kp_rate[0] = 1900.0;
        // PARAM_ERROR then PARAM_VALUE(old): refused at once.
        let mut c = ParamClient::new(100, 5);
        know_all(&mut c, &defaults());
        c.set(&g, 0);
        c.on_error(i);
        assert!(c.on_value(i, 162.0, 1).is_empty());
        c.end_datagram();
        assert_eq!(
            c.take_reports()[0].outcome,
            GainOutcome::Refused { current: 162.0 }
        );
        // No PARAM_ERROR: the first old echo may be stale → resend; the second is a refusal.
        let mut c = ParamClient::new(100, 5);
        know_all(&mut c, &defaults());
        c.set(&g, 0);
        assert_eq!(
            sets(&c.on_value(i, 162.0, 1)),
            vec![("MC_ROLLRATE_P".into(), 1900.0)]
        );
        assert!(c.take_reports().is_empty());
        c.on_value(i, 162.0, 2);
        assert_eq!(
            c.take_reports()[0].outcome,
            GainOutcome::Refused { current: 162.0 }
        );
        // Stale echo, then the right one: accepted.
        let mut c = ParamClient::new(100, 5);
        know_all(&mut c, &defaults());
        c.set(&g, 0);
        c.on_value(i, 162.0, 1);
        c.on_value(i, 1900.0, 2);
        assert_eq!(c.take_reports()[0].outcome, GainOutcome::Accepted);
    }

    #[test]
    fn reads_fill_gaps_by_index() {
        let mut c = ParamClient::new(100, 3);
        let msgs = c.read_all(0);
        assert!(matches!(msgs[..], [MavMessage::PARAM_REQUEST_LIST(_)]));
        let g = defaults();
        for (i, p) in ATTITUDE_PARAMS.iter().enumerate().skip(2) {
            c.on_value(i, wire_value(p.get(&g)), 5);
        }
        assert_eq!(c.reads_pending(), 2);
        let again = c.poll(100);
        let idx: Vec<i16> = again
            .iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_REQUEST_READ(r) => Some(r.param_index),
                _ => None,
            })
            .collect();
        assert_eq!(idx, vec![0, 1]);
        c.on_value(0, wire_value(ATTITUDE_PARAMS[0].get(&g)), 101);
        c.on_value(1, wire_value(ATTITUDE_PARAMS[1].get(&g)), 101);
        let back = c.gains().unwrap();
        for (p, v) in ATTITUDE_PARAMS.iter().map(|p| (p, p.get(&back))) {
            assert!(same(v, wire_value(p.get(&g))), "{}", p.name);
        }
        assert_eq!(c.pending(), 0);
    }
}
