//! `fly --realtime --in-process`: a [`VehicleLink`] decorator that keeps simulated time no
//! faster than the wall clock, so a person (or a GCS) can watch an in-process flight. Over UDP
//! the SITL paces itself; in process nothing else would. Everything but `next_state` passes
//! straight through.

use crate::vehicle::{Battery, GainReport, VehicleLink, VehicleReport};
use qp_wire::gains::AttitudeGains;
use qp_wire::{AttitudeTarget, SimTime, VehicleState};
use std::time::{Duration, Instant};

/// A [`VehicleLink`] that keeps simulated time no faster than the wall clock.
pub struct Paced<V> {
    inner: V,
    /// The wall clock and simulated time at the first state.
    start: Option<(Instant, f64)>,
}

impl<V> Paced<V> {
    pub fn new(inner: V) -> Self {
        Paced { inner, start: None }
    }
}

impl<V: VehicleLink> VehicleLink for Paced<V> {
    fn arm(&mut self) -> anyhow::Result<()> {
        self.inner.arm()
    }
    fn disarm(&mut self) -> anyhow::Result<()> {
        self.inner.disarm()
    }
    fn next_state(&mut self) -> anyhow::Result<VehicleState> {
        let s = self.inner.next_state()?;
        let (wall0, sim0) = *self.start.get_or_insert((Instant::now(), s.time.secs()));
        let ahead = (s.time.secs() - sim0) - wall0.elapsed().as_secs_f64();
        if ahead > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(ahead));
        }
        Ok(s)
    }
    fn send_target(&mut self, target: &AttitudeTarget, for_tick: SimTime) -> anyhow::Result<()> {
        self.inner.send_target(target, for_tick)
    }
    fn truth(&self) -> Option<VehicleState> {
        self.inner.truth()
    }
    fn battery(&self) -> Option<Battery> {
        self.inner.battery()
    }
    fn imu(&self) -> Option<qp_wire::state::ImuReading> {
        self.inner.imu()
    }
    fn set_attitude_gains(&mut self, gains: AttitudeGains) -> anyhow::Result<()> {
        self.inner.set_attitude_gains(gains)
    }
    fn attitude_gains(&self) -> Option<AttitudeGains> {
        self.inner.attitude_gains()
    }
    fn gains_pending(&self) -> usize {
        self.inner.gains_pending()
    }
    fn take_report(&mut self) -> VehicleReport {
        self.inner.take_report()
    }

    fn take_ranges(&mut self) -> Vec<qp_wire::state::RangeReading> {
        self.inner.take_ranges()
    }

    fn take_gain_reports(&mut self) -> Vec<GainReport> {
        self.inner.take_gain_reports()
    }
}
