//! Link faults and the motion-capture model, both applied in **simulated** time.
//!
//! Why here and not in the socket code: a fault model driven by the wall clock makes every run
//! different, which defeats lockstep. Instead the SITL receives a setpoint (over UDP or
//! in-process), stamps it with the simulated time at which it arrived, and hands it to a
//! [`FaultyChannel`] that decides — from a seeded generator — whether it is lost, duplicated,
//! delayed or overtaken, and when (in simulated milliseconds) it becomes visible to the vehicle.
//! The same seed and the same inputs give the same deliveries, bit for bit, on any machine.
//!
//! The upward path gets the same treatment by [`Mocap`]: what a Vicon-like system reports —
//! sampled at a fixed rate, delayed, with Gaussian noise — computed from ground truth.
//!
//! Time here is integer simulated milliseconds (`u64`): the physics step is 1 ms, so every event
//! lands exactly on a step and nothing depends on floating-point accumulation.

use nalgebra::{UnitQuaternion, Vector3};
use qp_wire::state::VehicleState;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Seconds → whole simulated milliseconds (negative and NaN read as 0).
pub fn secs_to_ms(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e3).round() as u64
    } else {
        0
    }
}

/// Faults injected on one direction of the vehicle link (setpoints, downwards).
///
/// `latency ± jitter` is the one-way delay: each message gets `latency + U(-jitter, +jitter)`
/// seconds (never negative), rounded to the 1 ms physics step. `reorder` is the probability that
/// a message is held back by an extra `reorder_delay` so that a later one overtakes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkFaults {
    /// Fixed one-way latency, seconds.
    pub latency: f64,
    /// Half-width of the uniform jitter added to the latency, seconds.
    pub jitter: f64,
    /// Probability in `[0, 1]` that a message is lost.
    pub loss: f64,
    /// Probability in `[0, 1]` that a message is delivered twice (the copy has its own delay).
    pub duplicate: f64,
    /// Probability in `[0, 1]` that a message is held back so that later ones overtake it.
    pub reorder: f64,
    /// Extra delay of a reordered message, seconds.
    pub reorder_delay: f64,
}

impl Default for LinkFaults {
    fn default() -> Self {
        Self::none()
    }
}

impl LinkFaults {
    /// A perfect link.
    pub const fn none() -> Self {
        LinkFaults {
            latency: 0.0,
            jitter: 0.0,
            loss: 0.0,
            duplicate: 0.0,
            reorder: 0.0,
            reorder_delay: 0.015,
        }
    }

    /// `latency ± jitter` seconds and a loss probability (the acceptance test uses
    /// `with_latency_loss(0.020, 0.005, 0.05)`).
    pub fn with_latency_loss(latency: f64, jitter: f64, loss: f64) -> Self {
        LinkFaults {
            latency,
            jitter,
            loss,
            ..Self::none()
        }
    }

    pub fn is_none(&self) -> bool {
        self.latency <= 0.0
            && self.jitter <= 0.0
            && self.loss <= 0.0
            && self.duplicate <= 0.0
            && self.reorder <= 0.0
    }

    /// Check the numbers: finite, non-negative, probabilities in `[0, 1]`.
    pub fn validate(&self) -> Result<(), String> {
        let times = [
            ("latency", self.latency),
            ("jitter", self.jitter),
            ("reorder_delay", self.reorder_delay),
        ];
        for (name, v) in times {
            if !(0.0..=10.0).contains(&v) {
                return Err(format!("{name} must be in [0, 10] s, got {v}"));
            }
        }
        let probs = [
            ("loss", self.loss),
            ("duplicate", self.duplicate),
            ("reorder", self.reorder),
        ];
        for (name, p) in probs {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("{name} must be a probability in [0, 1], got {p}"));
            }
        }
        Ok(())
    }
}

/// What a [`FaultyChannel`] did, for reports and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultStats {
    /// Messages handed to the channel.
    pub sent: u64,
    /// Messages lost.
    pub lost: u64,
    /// Extra copies created.
    pub duplicated: u64,
    /// Messages held back to be overtaken.
    pub reordered: u64,
    /// Messages (copies included) that came out of the channel.
    pub delivered: u64,
}

#[derive(Debug, Clone)]
struct InFlight<T> {
    due_ms: u64,
    seq: u64,
    item: T,
}

/// A one-way channel with seeded, simulated-time faults. Push at the time a message arrives at
/// the receiver; pop what is due at each physics step.
#[derive(Debug, Clone)]
pub struct FaultyChannel<T> {
    faults: LinkFaults,
    rng: ChaCha8Rng,
    // Sorted by (due_ms, seq); short (a few entries), so a sorted insert is the cheapest.
    in_flight: VecDeque<InFlight<T>>,
    next_seq: u64,
    stats: FaultStats,
}

impl<T: Clone> FaultyChannel<T> {
    pub fn new(faults: LinkFaults, seed: u64) -> Self {
        FaultyChannel {
            faults,
            rng: ChaCha8Rng::seed_from_u64(seed),
            in_flight: VecDeque::new(),
            next_seq: 0,
            stats: FaultStats::default(),
        }
    }

    pub fn faults(&self) -> &LinkFaults {
        &self.faults
    }

    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    /// Messages still in flight.
    pub fn pending(&self) -> usize {
        self.in_flight.len()
    }

    fn delay_ms(&mut self) -> u64 {
        let f = self.faults;
        let mut d = f.latency;
        if f.jitter > 0.0 {
            d += self.rng.random_range(-f.jitter..=f.jitter);
        }
        if f.reorder > 0.0 && self.rng.random_bool(f.reorder) {
            self.stats.reordered += 1;
            d += f.reorder_delay;
        }
        secs_to_ms(d)
    }

    fn schedule(&mut self, item: T, now_ms: u64) {
        let due_ms = now_ms + self.delay_ms();
        let seq = self.next_seq;
        self.next_seq += 1;
        let pos = self
            .in_flight
            .iter()
            .position(|m| (m.due_ms, m.seq) > (due_ms, seq))
            .unwrap_or(self.in_flight.len());
        self.in_flight.insert(pos, InFlight { due_ms, seq, item });
    }

    /// A message arrives at simulated time `now_ms`.
    pub fn push(&mut self, item: T, now_ms: u64) {
        self.stats.sent += 1;
        // Draw every random number in a fixed order, whatever the outcome, so one message's
        // fate never shifts the stream for the next one.
        let f = self.faults;
        if f.loss > 0.0 && self.rng.random_bool(f.loss) {
            self.stats.lost += 1;
            return;
        }
        let dup = f.duplicate > 0.0 && self.rng.random_bool(f.duplicate);
        if dup {
            self.stats.duplicated += 1;
            self.schedule(item.clone(), now_ms);
        }
        self.schedule(item, now_ms);
    }

    /// The next message due at or before `now_ms`, in delivery order.
    pub fn pop_due(&mut self, now_ms: u64) -> Option<T> {
        if self.in_flight.front().is_some_and(|m| m.due_ms <= now_ms) {
            self.stats.delivered += 1;
            self.in_flight.pop_front().map(|m| m.item)
        } else {
            None
        }
    }
}

/// The motion-capture model: what the offboard computer sees of the vehicle.
///
/// Position is sampled at `rate_hz`, delivered `latency` seconds later, with zero-mean Gaussian
/// noise of standard deviation `position_noise` on each axis (Vicon: < 2 mm). Velocity, attitude
/// and body rates stand for the onboard estimator's output, captured with the same sample and
/// latency, with their own (small) noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MocapConfig {
    /// Delay from capture to delivery, seconds (Vicon + network: 10–30 ms).
    pub latency: f64,
    /// Sample rate, Hz (100 Hz).
    pub rate_hz: f64,
    /// Standard deviation of the position noise per axis, metres (≤ 2 mm).
    pub position_noise: f64,
    /// Standard deviation of the velocity noise per axis, m/s.
    pub velocity_noise: f64,
    /// Standard deviation of the attitude noise (small rotation about each axis), radians.
    pub attitude_noise: f64,
    /// Standard deviation of the body-rate noise per axis, rad/s.
    pub rate_noise: f64,
}

impl Default for MocapConfig {
    /// The realistic default: 20 ms latency, 100 Hz, 1 mm position noise.
    fn default() -> Self {
        MocapConfig {
            latency: 0.020,
            rate_hz: 100.0,
            position_noise: 0.001,
            velocity_noise: 0.005,
            attitude_noise: 0.001,
            rate_noise: 0.005,
        }
    }
}

impl MocapConfig {
    /// Perfect state: every physics step, no latency, no noise (unit tests, comparisons with the
    /// course simulator, which has none of it).
    pub fn ideal() -> Self {
        MocapConfig {
            latency: 0.0,
            rate_hz: 1000.0,
            position_noise: 0.0,
            velocity_noise: 0.0,
            attitude_noise: 0.0,
            rate_noise: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if !self.latency.is_finite() || !(0.0..=1.0).contains(&self.latency) {
            return Err(format!(
                "mocap latency must be in [0, 1] s, got {}",
                self.latency
            ));
        }
        if !self.rate_hz.is_finite() || !(1.0..=1000.0).contains(&self.rate_hz) {
            return Err(format!(
                "mocap rate must be in [1, 1000] Hz, got {}",
                self.rate_hz
            ));
        }
        for (name, v) in [
            ("position_noise", self.position_noise),
            ("velocity_noise", self.velocity_noise),
            ("attitude_noise", self.attitude_noise),
            ("rate_noise", self.rate_noise),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(format!("mocap {name} must be finite and >= 0, got {v}"));
            }
        }
        Ok(())
    }

    /// Sample period in whole milliseconds (at least one physics step).
    pub fn period_ms(&self) -> u64 {
        secs_to_ms(1.0 / self.rate_hz).max(1)
    }
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    captured_ms: u64,
    state: VehicleState,
}

/// Stateful mocap: feed it ground truth at every physics step, read the view at any time.
#[derive(Debug, Clone)]
pub struct Mocap {
    cfg: MocapConfig,
    period_ms: u64,
    latency_ms: u64,
    rng: ChaCha8Rng,
    pos: Option<Normal<f64>>,
    vel: Option<Normal<f64>>,
    att: Option<Normal<f64>>,
    rate: Option<Normal<f64>>,
    /// Captured samples not yet superseded, oldest first.
    samples: VecDeque<Sample>,
}

fn normal(sd: f64) -> Option<Normal<f64>> {
    (sd > 0.0).then(|| Normal::new(0.0, sd).expect("validated standard deviation"))
}

impl Mocap {
    /// `initial` is captured at `now_ms` and is what the mocap reports until the first delayed
    /// sample arrives (the vehicle was sitting there before the run started).
    pub fn new(cfg: MocapConfig, seed: u64, initial: &VehicleState, now_ms: u64) -> Self {
        let mut m = Mocap {
            cfg,
            period_ms: cfg.period_ms(),
            latency_ms: secs_to_ms(cfg.latency),
            rng: ChaCha8Rng::seed_from_u64(seed),
            pos: normal(cfg.position_noise),
            vel: normal(cfg.velocity_noise),
            att: normal(cfg.attitude_noise),
            rate: normal(cfg.rate_noise),
            samples: VecDeque::new(),
        };
        let first = m.noisy(initial);
        m.samples.push_back(Sample {
            captured_ms: now_ms,
            state: first,
        });
        m
    }

    pub fn config(&self) -> &MocapConfig {
        &self.cfg
    }

    fn draw(rng: &mut ChaCha8Rng, d: &Option<Normal<f64>>) -> Vector3<f64> {
        match d {
            Some(n) => Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng)),
            None => Vector3::zeros(),
        }
    }

    fn noisy(&mut self, truth: &VehicleState) -> VehicleState {
        let mut s = *truth;
        s.position += Self::draw(&mut self.rng, &self.pos);
        s.velocity += Self::draw(&mut self.rng, &self.vel);
        if self.att.is_some() {
            let e = Self::draw(&mut self.rng, &self.att);
            s.attitude *= UnitQuaternion::from_scaled_axis(e);
        }
        s.body_rates += Self::draw(&mut self.rng, &self.rate);
        s
    }

    /// Ground truth at simulated time `now_ms` (call at every physics step; only sample
    /// instants are kept).
    pub fn record(&mut self, truth: &VehicleState, now_ms: u64) {
        if !now_ms.is_multiple_of(self.period_ms) {
            return;
        }
        if self.samples.back().is_some_and(|s| s.captured_ms >= now_ms) {
            return;
        }
        let state = self.noisy(truth);
        self.samples.push_back(Sample {
            captured_ms: now_ms,
            state,
        });
        // Drop samples superseded by a newer one that is already visible.
        while self.samples.len() > 1 && self.samples[1].captured_ms + self.latency_ms <= now_ms {
            self.samples.pop_front();
        }
    }

    /// The newest sample visible at `now_ms` (captured at least `latency` earlier). Its `time`
    /// is the capture time; callers stamp it as they need.
    pub fn view(&self, now_ms: u64) -> VehicleState {
        let mut best = &self.samples[0];
        for s in self.samples.iter() {
            if s.captured_ms + self.latency_ms <= now_ms {
                best = s;
            } else {
                break;
            }
        }
        best.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_channel_delivers_immediately_in_order() {
        let mut ch = FaultyChannel::new(LinkFaults::none(), 1);
        ch.push(1, 10);
        ch.push(2, 10);
        assert_eq!(ch.pop_due(9), None);
        assert_eq!(ch.pop_due(10), Some(1));
        assert_eq!(ch.pop_due(10), Some(2));
        assert_eq!(ch.pop_due(10), None);
    }

    #[test]
    fn latency_jitter_loss_are_seeded_and_bounded() {
        let f = LinkFaults::with_latency_loss(0.020, 0.005, 0.05);
        let run = |seed| {
            let mut ch = FaultyChannel::new(f, seed);
            let mut out = Vec::new();
            for k in 0..10_000u64 {
                ch.push(k, k * 10);
                for t in k * 10..(k + 1) * 10 {
                    while let Some(m) = ch.pop_due(t) {
                        out.push((m, t));
                    }
                }
            }
            (out, ch.stats())
        };
        let (a, sa) = run(7);
        let (b, _) = run(7);
        assert_eq!(a, b, "same seed, same deliveries");
        let (c, _) = run(8);
        assert_ne!(a, c);
        let lost = sa.lost as f64 / sa.sent as f64;
        assert!((0.04..0.06).contains(&lost), "loss {lost}");
        for &(k, t) in &a {
            let d = t - k * 10;
            assert!((15..=25).contains(&d), "delay {d} ms");
        }
    }

    #[test]
    fn reorder_and_duplicate() {
        let f = LinkFaults {
            duplicate: 0.5,
            reorder: 0.5,
            reorder_delay: 0.015,
            ..LinkFaults::none()
        };
        let mut ch = FaultyChannel::new(f, 3);
        let mut out = Vec::new();
        for k in 0..1000u64 {
            ch.push(k, k * 10);
            for t in k * 10..(k + 1) * 10 {
                while let Some(m) = ch.pop_due(t) {
                    out.push(m);
                }
            }
        }
        let s = ch.stats();
        assert!(s.duplicated > 400 && s.reordered > 400);
        assert!(out.windows(2).any(|w| w[1] < w[0]), "something overtaken");
        assert!(out.len() > 1000);
    }

    #[test]
    fn mocap_delays_and_noises() {
        let cfg = MocapConfig {
            latency: 0.020,
            position_noise: 0.002,
            ..MocapConfig::default()
        };
        let at = |x: f64| VehicleState::at_rest(Vector3::new(x, 0.0, 0.0));
        let mut m = Mocap::new(cfg, 5, &at(0.0), 0);
        let mut errs = Vec::new();
        for t in 1..=5000u64 {
            m.record(&at(t as f64), t);
            let v = m.view(t);
            // Newest visible capture: the last multiple of 10 ms at least 20 ms old.
            if t >= 20 {
                let expect = ((t - 20) / 10 * 10) as f64;
                errs.push(v.position.x - expect);
            }
        }
        assert!(errs.iter().all(|e| e.abs() < 0.012));
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        assert!((0.0015..0.0025).contains(&rms), "rms {rms}");
    }
}
