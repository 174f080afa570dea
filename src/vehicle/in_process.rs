//! [`InProcessVehicle`]: the SITL harness in this process — the same [`Harness`] the UDP server
//! runs — driven directly with the same tick protocol as [`super::udp::UdpVehicle`], so
//! `fly --in-process` and `fly` differ only by the float32 wire quantisation (and not at all
//! with [`InProcessVehicle::wire_exact`]).
//!
//! Attitude-gain sets are applied to the harness by the vehicle's own per-parameter rule
//! ([`Harness::apply_param`]), by the same [`ParamClient`] and in the same order as over UDP,
//! one per tick as the UDP echoes allow without latency, so both paths end up with the same
//! gains at the same tick.

use super::param_client::{self, ParamClient};
use super::{Battery, GainReport, VehicleLink, VehicleReport};
use qp_sitl::harness::{describe_event, Harness};
use qp_sitl::link::SitlConfig;
use qp_wire::codec::{self, MavMessage};
use qp_wire::gains::{AttitudeGains, ATTITUDE_PARAMS};
use qp_wire::{AttitudeTarget, SimTime, VehicleState};

/// The SITL harness in this process, flown with the same tick protocol as
/// [`super::udp::UdpVehicle`].
pub struct InProcessVehicle {
    harness: Harness,
    /// The state of the current tick has been returned (so the next `next_state` advances).
    returned: bool,
    /// ... and answered (a second answer is stale, as over UDP).
    answered: bool,
    wire_exact: bool,
    stale: u64,
    status_texts: Vec<String>,
    /// The same client as over UDP, answered directly by the harness (no radio).
    params: ParamClient,
    /// The gains last asked for (f64; their float32 images with `wire_exact`).
    gain_target: AttitudeGains,
    /// Sets the client has released for the next tick (as over UDP: one set per echo).
    param_tx: Vec<MavMessage>,
}

impl InProcessVehicle {
    /// Drive `harness` directly, in f64 (no wire quantisation).
    pub fn new(harness: Harness) -> Self {
        Self::build(harness, false)
    }

    /// Like [`Self::new`], but states and setpoints go through their float32 MAVLink images, so
    /// the flight is bit-identical to the UDP path in lockstep.
    pub fn wire_exact(harness: Harness) -> Self {
        Self::build(harness, true)
    }

    fn build(harness: Harness, wire_exact: bool) -> Self {
        let model = param_client::StabilityModel::for_vehicle(harness.sim().params());
        let mut params = ParamClient::new(1, 0).with_model(model);
        let gains = *harness.sim().attitude_gains();
        for (i, p) in ATTITUDE_PARAMS.iter().enumerate() {
            let v = p.get(&gains);
            let _ = params.on_value(i, if wire_exact { v as f32 as f64 } else { v }, 0);
        }
        InProcessVehicle {
            harness,
            returned: false,
            answered: false,
            wire_exact,
            stale: 0,
            status_texts: Vec::new(),
            params,
            gain_target: gains,
            param_tx: Vec::new(),
        }
    }

    /// Apply the released sets to the harness and feed its answers to the client (which
    /// releases the next set for the next tick).
    fn apply_param_sets(&mut self, msgs: Vec<MavMessage>) {
        let now = self.harness.now_ms();
        for m in msgs {
            let MavMessage::PARAM_SET(set) = m else {
                continue;
            };
            let Some(i) = codec::param_id_str(&set.param_id).and_then(AttitudeGains::param_index)
            else {
                continue;
            };
            let mut v = ATTITUDE_PARAMS[i].get(&self.gain_target);
            if self.wire_exact {
                v = v as f32 as f64;
            }
            let reply = self.harness.apply_param(i, v);
            if let Some(e) = reply.error {
                self.status_texts.push(format!("param {e}"));
                self.params.on_error(i);
            }
            let next = self.params.on_value(i, reply.value, now);
            self.params.end_datagram();
            self.param_tx.extend(next);
        }
    }

    /// The harness the UDP SITL would run for `config`.
    pub fn from_config(config: &SitlConfig) -> anyhow::Result<Self> {
        Ok(Self::new(config.build_harness()?))
    }

    pub fn harness(&self) -> &Harness {
        &self.harness
    }

    pub fn harness_mut(&mut self) -> &mut Harness {
        &mut self.harness
    }

    pub fn into_harness(self) -> Harness {
        self.harness
    }

    /// Setpoints whose `for_tick` was not the current tick (dropped, as lockstep does).
    pub fn stale_setpoints(&self) -> u64 {
        self.stale
    }

    /// Watchdog events since the last call, worded as the SITL's STATUSTEXTs.
    pub fn take_status_texts(&mut self) -> Vec<String> {
        std::mem::take(&mut self.status_texts)
    }
}

impl VehicleLink for InProcessVehicle {
    fn take_report(&mut self) -> VehicleReport {
        VehicleReport {
            armed: Some(self.harness.sim().is_armed()),
            texts: self.take_status_texts(),
        }
    }

    /// The harness's readings; with [`Self::wire_exact`] as their `DISTANCE_SENSOR` images.
    fn take_ranges(&mut self) -> Vec<qp_wire::state::RangeReading> {
        let mut r = self.harness.take_ranges();
        if self.wire_exact {
            r.iter_mut().for_each(|x| *x = codec::quantise_range(x));
        }
        r
    }

    /// The harness's IMU now (what the UDP SITL sends as `HIGHRES_IMU` with this tick's
    /// state); with [`Self::wire_exact`] its wire image.
    fn imu(&self) -> Option<qp_wire::state::ImuReading> {
        let s = self.harness.imu();
        let r = qp_wire::state::ImuReading {
            time: self.harness.time(),
            accel_body: s.accel_body,
            gyro_body: s.gyro_body,
        };
        Some(if self.wire_exact {
            codec::quantise_imu(&r)
        } else {
            r
        })
    }

    fn battery(&self) -> Option<Battery> {
        let sim = self.harness.sim();
        Some(Battery {
            voltage: sim.battery_voltage(),
            remaining: sim.battery_remaining(),
        })
    }

    fn truth(&self) -> Option<VehicleState> {
        Some(self.harness.truth())
    }

    fn arm(&mut self) -> anyhow::Result<()> {
        // As the SITL does: arming an armed vehicle is a no-op.
        if !self.harness.sim().is_armed() {
            self.harness.sim_mut().arm();
        }
        Ok(())
    }

    fn disarm(&mut self) -> anyhow::Result<()> {
        if self.harness.sim().is_armed() {
            self.harness.sim_mut().disarm();
        }
        Ok(())
    }

    fn next_state(&mut self) -> anyhow::Result<VehicleState> {
        if self.returned {
            self.harness.advance_tick();
            for e in self.harness.take_events() {
                let text = describe_event(&e, self.harness.sim().params());
                self.status_texts.push(text);
            }
            if !self.param_tx.is_empty() {
                let msgs = std::mem::take(&mut self.param_tx);
                self.apply_param_sets(msgs);
            }
        }
        self.returned = true;
        self.answered = false;
        let obs = self.harness.observation();
        Ok(if self.wire_exact {
            codec::quantise_state(&obs)
        } else {
            obs
        })
    }

    /// Applied parameter by parameter by the vehicle's rule ([`Harness::apply_param`]; no radio
    /// faults), by the same client and in the same order as over UDP: the first now, each next
    /// one on the next tick (when its predecessor's echo would have arrived over a link without
    /// latency). With [`Self::wire_exact`] the values are their float32 wire images, as over UDP.
    fn set_attitude_gains(&mut self, gains: AttitudeGains) -> anyhow::Result<()> {
        self.gain_target = gains;
        let msgs = self.params.set(&gains, self.harness.now_ms());
        self.apply_param_sets(msgs);
        Ok(())
    }

    fn gains_pending(&self) -> usize {
        self.params.sets_pending()
    }

    fn attitude_gains(&self) -> Option<AttitudeGains> {
        Some(*self.harness.sim().attitude_gains())
    }

    fn take_gain_reports(&mut self) -> Vec<GainReport> {
        self.params.take_reports()
    }

    fn send_target(&mut self, target: &AttitudeTarget, for_tick: SimTime) -> anyhow::Result<()> {
        if !self.returned || self.answered || for_tick.millis() as u64 != self.harness.now_ms() {
            self.stale += 1;
            return Ok(());
        }
        let t = if self.wire_exact {
            codec::quantise_target(target)
        } else {
            *target
        };
        self.harness.deliver(t, for_tick);
        self.answered = true;
        Ok(())
    }
}
