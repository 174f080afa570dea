//! The autopilot's half of the parameter protocol for the vehicle's onboard attitude gains.
//!
//! Why it exists: [`super::UdpVehicle`] must read the gains at connect and change them in
//! flight over a lossy radio without ever blocking the 100 Hz loop. This is that bookkeeping as
//! a pure state machine — no socket, no clock: every call takes "now" in milliseconds and
//! returns the messages to send — so the vehicle link drives it with *vehicle* (simulated)
//! time, which keeps lockstep runs bit-identical even when sets have to be retried, and tests
//! feed it messages directly.
//!
//! Per the mavlink.io parameter protocol: a `PARAM_SET` is resent until the `PARAM_VALUE` echo
//! arrives (`retries` more times, `timeout` apart); an echo with the requested value confirms
//! it. An echo with another value is the vehicle's "no" (it answers a refused set with the
//! unchanged value) when a `PARAM_ERROR` came with it or when it happens twice — once could be
//! a stale reply to an earlier read, so the set is resent at once. Reads: `PARAM_REQUEST_LIST`
//! first, then `PARAM_REQUEST_READ` by index for whatever did not arrive. Values are keyed by
//! name, as the spec says, and kept in wire units (float32, deg/s for the rate limits).

use crate::vehicle::{GainOutcome, GainReport};
use qp_sitl::params::{AttitudeGains, GainKind, ATTITUDE_PARAMS};
use qp_sitl::wire::{self, MavMessage};

const N: usize = ATTITUDE_PARAMS.len();

/// The order sets go out in: damping first, then rate gains, attitude gains, limits.
const SET_ORDER: [GainKind; 4] = [
    GainKind::KdRate,
    GainKind::KpRate,
    GainKind::KpAtt,
    GainKind::MaxRate,
];

#[derive(Debug, Clone, Copy)]
struct PendingSet {
    value: f64,
    sent_ms: u64,
    attempts: u32,
    mismatches: u32,
    error: bool,
}

#[derive(Debug, Clone, Copy)]
struct PendingRead {
    sent_ms: u64,
    attempts: u32,
}

/// See the module doc.
#[derive(Debug, Clone)]
pub struct ParamClient {
    timeout_ms: u64,
    retries: u32,
    confirmed: [Option<f64>; N],
    sets: [Option<PendingSet>; N],
    reads: [Option<PendingRead>; N],
    reports: Vec<GainReport>,
}

/// The float32 wire image of a value.
fn wire_value(v: f64) -> f64 {
    v as f32 as f64
}

/// Equal as far as float32 (and a deg ↔ rad round trip on the vehicle) can tell.
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * b.abs().max(1.0)
}

impl ParamClient {
    /// `timeout_ms` between tries, `retries` extra tries after the first.
    pub fn new(timeout_ms: u64, retries: u32) -> Self {
        ParamClient {
            timeout_ms: timeout_ms.max(1),
            retries,
            confirmed: [None; N],
            sets: [None; N],
            reads: [None; N],
            reports: Vec::new(),
        }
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
        vec![MavMessage::PARAM_REQUEST_LIST(wire::param_request_list())]
    }

    /// Queue the sets that take the vehicle to `gains` (see [`crate::vehicle::VehicleLink::
    /// set_attitude_gains`]); returns the first transmission of each.
    pub fn set(&mut self, gains: &AttitudeGains, now_ms: u64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        for kind in SET_ORDER {
            for (i, p) in ATTITUDE_PARAMS.iter().enumerate() {
                if p.kind != kind {
                    continue;
                }
                let v = wire_value(p.get(gains));
                let in_flight = self.sets[i].map(|s| s.value);
                let known = in_flight.or(self.confirmed[i]);
                if known.is_some_and(|k| same(k, v)) {
                    continue;
                }
                self.sets[i] = Some(PendingSet {
                    value: v,
                    sent_ms: now_ms,
                    attempts: 1,
                    mismatches: 0,
                    error: false,
                });
                out.push(MavMessage::PARAM_SET(wire::param_set(i, v)));
            }
        }
        out
    }

    fn report(&mut self, i: usize, requested: f64, outcome: GainOutcome) {
        self.sets[i] = None;
        self.reports.push(GainReport {
            name: ATTITUDE_PARAMS[i].name,
            requested,
            outcome,
        });
    }

    /// A `PARAM_VALUE` for parameter `i` (wire units) arrived.
    pub fn on_value(&mut self, i: usize, value: f64, now_ms: u64) -> Vec<MavMessage> {
        if i >= N {
            return Vec::new();
        }
        self.confirmed[i] = Some(value);
        self.reads[i] = None;
        let Some(mut p) = self.sets[i] else {
            return Vec::new();
        };
        if same(value, p.value) {
            self.report(i, p.value, GainOutcome::Accepted);
            return Vec::new();
        }
        p.mismatches += 1;
        if p.error || p.mismatches >= 2 || p.attempts > self.retries {
            self.report(i, p.value, GainOutcome::Refused { current: value });
            return Vec::new();
        }
        p.attempts += 1;
        p.sent_ms = now_ms;
        self.sets[i] = Some(p);
        vec![MavMessage::PARAM_SET(wire::param_set(i, p.value))]
    }

    /// A `PARAM_ERROR` about parameter `i` arrived: a pending set is refused (its
    /// `PARAM_VALUE` with the value kept follows).
    pub fn on_error(&mut self, i: usize) {
        if let Some(Some(p)) = self.sets.get_mut(i) {
            p.error = true;
        }
    }

    /// Resend what has waited `timeout` since its last try; give up after the last one.
    pub fn poll(&mut self, now_ms: u64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        for i in 0..N {
            if let Some(mut p) = self.sets[i] {
                if now_ms.saturating_sub(p.sent_ms) >= self.timeout_ms {
                    if p.error {
                        // PARAM_ERROR without its PARAM_VALUE: refused, value as last known.
                        let current = self.confirmed[i].unwrap_or(f64::NAN);
                        self.report(i, p.value, GainOutcome::Refused { current });
                    } else if p.attempts > self.retries {
                        self.report(i, p.value, GainOutcome::NoAnswer);
                    } else {
                        p.attempts += 1;
                        p.sent_ms = now_ms;
                        self.sets[i] = Some(p);
                        out.push(MavMessage::PARAM_SET(wire::param_set(i, p.value)));
                    }
                }
            }
            if let Some(mut r) = self.reads[i] {
                if now_ms.saturating_sub(r.sent_ms) >= self.timeout_ms {
                    if r.attempts > self.retries {
                        self.reads[i] = None;
                    } else {
                        r.attempts += 1;
                        r.sent_ms = now_ms;
                        self.reads[i] = Some(r);
                        out.push(MavMessage::PARAM_REQUEST_READ(wire::param_request_read(i)));
                    }
                }
            }
        }
        out
    }

    /// Restart every timer at `now_ms` (the caller switches clocks, e.g. from the wall clock
    /// of connect to vehicle time).
    pub fn rebase(&mut self, now_ms: u64) {
        for p in self.sets.iter_mut().flatten() {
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

    /// Sets and reads still waiting.
    pub fn pending(&self) -> usize {
        self.sets.iter().flatten().count() + self.reads.iter().flatten().count()
    }

    /// Reads still waiting.
    pub fn reads_pending(&self) -> usize {
        self.reads.iter().flatten().count()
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
                    wire::param_id_str(&s.param_id).unwrap().to_string(),
                    s.param_value,
                )),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn only_changes_go_out_damping_first_and_echo_confirms() {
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
            vec![("MC_ROLLRATE_D".into(), 5.0), ("MC_ROLL_P".into(), 12.0)]
        );
        assert!(c.set(&g, 11).is_empty(), "already in flight");
        assert_eq!(c.pending(), 2);
        let i = AttitudeGains::param_index("MC_ROLL_P").unwrap();
        c.on_value(i, 12.0, 12);
        let r = c.take_reports();
        assert_eq!(r.len(), 1);
        assert_eq!(
            (r[0].name, r[0].outcome),
            ("MC_ROLL_P", GainOutcome::Accepted)
        );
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
