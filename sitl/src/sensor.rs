//! A range sensor against the simulator's true world: a small array of time-of-flight rays
//! around the vehicle, the way a CrazyFlie Multi-ranger deck or an 8×8 ToF zone sensor sees.
//!
//! Why it exists: an autopilot that must discover its map (issue "unknown and changing maps")
//! needs measurements, and it must never read the simulator's world directly. The sensor casts
//! its rays from the vehicle's *true* pose against the *true* obstacles at this instant (blocks
//! that appear and disappear included); the readings then cross the vehicle link as MAVLink
//! `DISTANCE_SENSOR` messages, one per ray with its direction as a body-frame quaternion
//! (`MAV_SENSOR_ROTATION_CUSTOM`).
//!
//! Rays are laid out on rings: `elevations_deg` × `azimuths` rays evenly spaced around the body
//! z axis (every other scan turned by half a step, so two scans cover twice the directions). A
//! scan takes `1 / rate_hz`; its rays are fired in order spread evenly over the control ticks of
//! that time, so each tick carries a handful of readings rather than a burst. A ray that meets
//! nothing within `max_range_m` reports "no return" (the MAVLink convention: a distance above
//! `max_distance`). Noise is Gaussian on the distance, deterministic from the harness seed.

use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

pub use qp_wire::state::RangeReading;
use qp_wire::units::SimTime;

/// The sensor's parameters (a vehicle file's `range_sensor`). Off by default: the course
/// missions know their map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RangeSensorParams {
    /// Simulate the sensor at all (the autopilot's `--unknown-map` turns it on).
    pub enabled: bool,
    /// Complete scans per second.
    pub rate_hz: f64,
    /// Farthest return, m.
    pub max_range_m: f64,
    /// Nearest return, m.
    pub min_range_m: f64,
    /// Ring elevations above the body x-y plane, degrees.
    pub elevations_deg: Vec<f64>,
    /// Rays per ring, evenly spaced over 360°.
    pub azimuths: usize,
    /// Standard deviation of the distance noise, m.
    pub noise_sd_m: f64,
    /// A fault: the sensor sends nothing from this simulated time on, s (`None`: never).
    pub stops_after_s: Option<f64>,
}

impl Default for RangeSensorParams {
    fn default() -> Self {
        RangeSensorParams {
            enabled: false,
            rate_hz: 10.0,
            max_range_m: 5.0,
            min_range_m: 0.05,
            elevations_deg: vec![-60.0, -30.0, -10.0, 10.0, 30.0, 60.0],
            azimuths: 24,
            noise_sd_m: 0.01,
            stops_after_s: None,
        }
    }
}

impl RangeSensorParams {
    /// Rays per scan.
    pub fn rays(&self) -> usize {
        self.elevations_deg.len() * self.azimuths
    }

    /// A clear message for parameters that cannot work.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !self.enabled {
            return Ok(());
        }
        if !ok(self.rate_hz) || self.rate_hz > 1000.0 {
            return Err(format!(
                "range_sensor.rate_hz {} must be in (0, 1000]",
                self.rate_hz
            ));
        }
        if !(ok(self.max_range_m) && self.min_range_m.is_finite() && self.min_range_m >= 0.0) {
            return Err("range_sensor: ranges must be finite, max > 0, min ≥ 0".into());
        }
        if self.min_range_m >= self.max_range_m || self.max_range_m > 600.0 {
            return Err(format!(
                "range_sensor: min {} must be below max {} (≤ 600 m, the wire's centimetres)",
                self.min_range_m, self.max_range_m
            ));
        }
        if self
            .stops_after_s
            .is_some_and(|s| !(s.is_finite() && s >= 0.0))
        {
            return Err("range_sensor.stops_after_s must be a finite time ≥ 0".into());
        }
        if self.azimuths == 0 || self.elevations_deg.is_empty() || self.rays() > 256 {
            return Err(format!(
                "range_sensor: {} rays; need 1 to 256 (one MAVLink sensor id each)",
                self.rays()
            ));
        }
        if self
            .elevations_deg
            .iter()
            .any(|e| !(e.is_finite() && e.abs() <= 90.0))
        {
            return Err("range_sensor.elevations_deg must be within ±90°".into());
        }
        if !(self.noise_sd_m.is_finite() && self.noise_sd_m >= 0.0) {
            return Err("range_sensor.noise_sd_m must be finite and ≥ 0".into());
        }
        Ok(())
    }
}

/// Changes to a vehicle file's sensor for one run: a mission's `"sensor"` object
/// (`{"range_m": 5.0, ...}`, every field optional) and the `--sensor-*` flags. Applied in that
/// order over the vehicle file, so a flag beats the mission, which beats the vehicle file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorOverrides {
    /// Farthest return, m (`max_range_m`).
    pub range_m: Option<f64>,
    /// Nearest return, m.
    pub min_range_m: Option<f64>,
    /// Complete scans per second.
    pub rate_hz: Option<f64>,
    /// Ring elevations, degrees.
    pub elevations_deg: Option<Vec<f64>>,
    /// Rays per ring.
    pub azimuths: Option<usize>,
    /// Standard deviation of the distance noise, m.
    pub noise_sd_m: Option<f64>,
    /// A fault: the sensor goes silent from this simulated time on, s.
    pub stops_after_s: Option<f64>,
}

impl SensorOverrides {
    /// Whether it changes nothing.
    pub fn is_empty(&self) -> bool {
        *self == SensorOverrides::default()
    }

    /// `params` with every field given here replaced.
    pub fn apply(&self, params: &mut RangeSensorParams) {
        let set = |dst: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        set(&mut params.max_range_m, self.range_m);
        set(&mut params.min_range_m, self.min_range_m);
        set(&mut params.rate_hz, self.rate_hz);
        set(&mut params.noise_sd_m, self.noise_sd_m);
        if let Some(e) = &self.elevations_deg {
            params.elevations_deg = e.clone();
        }
        if let Some(n) = self.azimuths {
            params.azimuths = n;
        }
        if self.stops_after_s.is_some() {
            params.stops_after_s = self.stops_after_s;
        }
    }

    /// `other`'s fields over these (`other` wins where both are given).
    pub fn then(&self, other: &SensorOverrides) -> SensorOverrides {
        SensorOverrides {
            range_m: other.range_m.or(self.range_m),
            min_range_m: other.min_range_m.or(self.min_range_m),
            rate_hz: other.rate_hz.or(self.rate_hz),
            elevations_deg: other
                .elevations_deg
                .clone()
                .or_else(|| self.elevations_deg.clone()),
            azimuths: other.azimuths.or(self.azimuths),
            noise_sd_m: other.noise_sd_m.or(self.noise_sd_m),
            stops_after_s: other.stops_after_s.or(self.stops_after_s),
        }
    }
}

/// An obstacle of the true world, with the simulated times it exists between (after the
/// flight starts; `None`: always).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrueObstacle {
    /// `[xmin, xmax, ymin, ymax, zmin, zmax]`, ENU, m.
    pub extents: [f64; 6],
    pub appear_s: Option<f64>,
    pub disappear_s: Option<f64>,
}

impl TrueObstacle {
    /// A block that is always there.
    pub fn fixed(extents: [f64; 6]) -> Self {
        TrueObstacle {
            extents,
            appear_s: None,
            disappear_s: None,
        }
    }

    /// Whether it exists at simulated time `t`.
    pub fn present(&self, t: f64) -> bool {
        self.appear_s.is_none_or(|a| t >= a) && self.disappear_s.is_none_or(|d| t < d)
    }
}

/// The sensor's state: which ray fires next, and the noise generator.
#[derive(Debug, Clone)]
pub struct RangeSensor {
    params: RangeSensorParams,
    /// Ray directions in the body frame for even and odd scans.
    rays: [Vec<UnitQuaternion<f64>>; 2],
    next: usize,
    scan: u64,
    /// Rays fired so far, times the control period, kept in integer milliseconds·rays to avoid
    /// drift: ray `k` of the flight fires at `k · 1000 / (rays · rate)` ms.
    fired: u64,
    noise: Normal<f64>,
    rng: ChaCha8Rng,
}

impl RangeSensor {
    /// A sensor with `params` (validated by the caller), noise seeded by `seed`.
    pub fn new(params: RangeSensorParams, seed: u64) -> Self {
        let mut rays = [Vec::new(), Vec::new()];
        let n = params.azimuths.max(1);
        for (parity, set) in rays.iter_mut().enumerate() {
            for &el in &params.elevations_deg {
                for k in 0..n {
                    let az = (k as f64 + 0.5 * parity as f64) * std::f64::consts::TAU / n as f64;
                    // Yaw about body z, then pitch down by −elevation about the new y.
                    let q = UnitQuaternion::from_euler_angles(0.0, -el.to_radians(), az);
                    set.push(q);
                }
            }
        }
        RangeSensor {
            noise: Normal::new(0.0, params.noise_sd_m.max(0.0)).expect("sd is finite, ≥ 0"),
            params,
            rays,
            next: 0,
            scan: 0,
            fired: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    pub fn params(&self) -> &RangeSensorParams {
        &self.params
    }

    /// Fire the rays due by simulated time `now_ms` from the true pose (`position`, FLU→ENU
    /// `attitude`) against the obstacles present `flight_s` after the flight's start (the
    /// clock of `appear_s`, `disappear_s` and the `stops_after_s` fault); returns their
    /// readings, stamped `now_ms`.
    pub fn sample(
        &mut self,
        now_ms: u64,
        flight_s: f64,
        position: &Vector3<f64>,
        attitude: &UnitQuaternion<f64>,
        obstacles: &[TrueObstacle],
    ) -> Vec<RangeReading> {
        if !self.params.enabled {
            return Vec::new();
        }
        let per_scan = self.params.rays() as u64;
        // Rays due by now: floor(now · rays · rate / 1000).
        let due = (now_ms as f64 * per_scan as f64 * self.params.rate_hz / 1000.0).floor() as u64;
        let t = now_ms as f64 / 1000.0;
        if self.params.stops_after_s.is_some_and(|s| flight_s >= s) {
            return Vec::new();
        }
        let mut out = Vec::new();
        while self.fired < due {
            let id = self.next;
            let dir = self.rays[(self.scan % 2) as usize][id];
            let world_dir = attitude * (dir * Vector3::x());
            let hit = cast(
                position,
                &world_dir,
                obstacles,
                flight_s,
                self.params.max_range_m,
            );
            let noise = self.noise.sample(&mut self.rng);
            let distance = hit
                .map(|d| (d + noise).max(self.params.min_range_m))
                .filter(|d| *d <= self.params.max_range_m);
            out.push(RangeReading {
                time: SimTime(t),
                id: id as u8,
                direction: dir,
                distance,
                min_range: self.params.min_range_m,
                max_range: self.params.max_range_m,
            });
            self.fired += 1;
            self.next += 1;
            if self.next == per_scan as usize {
                self.next = 0;
                self.scan += 1;
            }
        }
        out
    }
}

/// Distance along the unit ray `o + s·d` to the nearest obstacle present at `t`, if within
/// `max` (slab method; a ray starting inside a box hits it at 0).
pub fn cast(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    obstacles: &[TrueObstacle],
    t: f64,
    max: f64,
) -> Option<f64> {
    let mut best = max;
    let mut found = false;
    for ob in obstacles.iter().filter(|b| b.present(t)) {
        let e = &ob.extents;
        let (mut lo, mut hi) = (0.0f64, best);
        let mut hit = true;
        for a in 0..3 {
            let (bmin, bmax) = (e[2 * a], e[2 * a + 1]);
            if d[a].abs() < 1e-12 {
                if o[a] < bmin || o[a] > bmax {
                    hit = false;
                    break;
                }
            } else {
                let (t1, t2) = ((bmin - o[a]) / d[a], (bmax - o[a]) / d[a]);
                let (t1, t2) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                lo = lo.max(t1);
                hi = hi.min(t2);
                if lo > hi {
                    hit = false;
                    break;
                }
            }
        }
        if hit && lo <= best {
            best = lo;
            found = true;
        }
    }
    found.then_some(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor(noise: f64) -> RangeSensor {
        RangeSensor::new(
            RangeSensorParams {
                enabled: true,
                noise_sd_m: noise,
                ..RangeSensorParams::default()
            },
            7,
        )
    }

    /// The fault `stops_after_s`: scans until then, nothing after (the autopilot's lost-sensor
    /// failsafe is tested on it); a time that is not one is refused.
    #[test]
    fn a_sensor_with_a_stop_fault_goes_silent_at_its_time() {
        let wall = [TrueObstacle::fixed([3.0, 3.2, -10.0, 10.0, -10.0, 10.0])];
        let params = RangeSensorParams {
            enabled: true,
            stops_after_s: Some(0.2),
            ..RangeSensorParams::default()
        };
        assert_eq!(params.validate(), Ok(()));
        let mut s = RangeSensor::new(params.clone(), 7);
        let (p, q) = (Vector3::zeros(), UnitQuaternion::identity());
        assert_eq!(s.sample(100, 0.1, &p, &q, &wall).len(), 144);
        assert!(!s.sample(190, 0.19, &p, &q, &wall).is_empty());
        assert!(s.sample(200, 0.2, &p, &q, &wall).is_empty());
        assert!(s.sample(5000, 5.0, &p, &q, &wall).is_empty());
        for bad in [f64::NAN, -1.0, f64::INFINITY] {
            let p = RangeSensorParams {
                stops_after_s: Some(bad),
                ..params.clone()
            };
            assert!(p.validate().is_err(), "{bad}");
        }
    }

    #[test]
    fn a_wall_ahead_is_seen_at_its_distance_and_nothing_behind() {
        let wall = [TrueObstacle::fixed([3.0, 3.2, -10.0, 10.0, -10.0, 10.0])];
        let mut s = sensor(0.0);
        // One full scan: 144 rays over 100 ms.
        let r = s.sample(
            100,
            0.1,
            &Vector3::zeros(),
            &UnitQuaternion::identity(),
            &wall,
        );
        assert_eq!(r.len(), 144);
        for x in &r {
            let d = x.body_direction();
            match x.distance {
                Some(dist) => {
                    assert!(d.x > 0.0, "a return from behind: {d:?}");
                    // The wall plane x = 3 along the ray.
                    assert!((dist - 3.0 / d.x).abs() < 1e-9, "{dist} vs {}", 3.0 / d.x);
                }
                None => assert!(d.x <= 0.0 || 3.0 / d.x > 5.0, "missed the wall at {d:?}"),
            }
        }
    }

    #[test]
    fn rays_turn_with_the_vehicle_and_obstacles_come_and_go() {
        let ob = [TrueObstacle {
            extents: [-0.5, 0.5, 2.0, 2.5, -5.0, 5.0],
            appear_s: Some(1.0),
            disappear_s: Some(2.0),
        }];
        let yaw90 = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let p = Vector3::zeros();
        let hits = |s: &mut RangeSensor, until: u64| {
            s.sample(until, until as f64 / 1000.0, &p, &yaw90, &ob)
                .iter()
                .filter(|r| r.distance.is_some())
                .count()
        };
        let mut s = sensor(0.0);
        assert_eq!(hits(&mut s, 900), 0, "not there yet");
        let seen = hits(&mut s, 1100);
        assert!(seen > 0, "present between 1 s and 2 s");
        // With the body turned 90°, what is seen lies along body +x (world +y).
        let mut s2 = sensor(0.0);
        let r = s2.sample(1100, 10.1, &p, &yaw90, &ob);
        assert!(r
            .iter()
            .filter(|r| r.distance.is_some())
            .all(|r| r.body_direction().x > 0.3));
        let _ = hits(&mut s, 2000);
        assert_eq!(hits(&mut s, 2200), 0, "gone after 2 s");
    }

    #[test]
    fn noise_is_deterministic_by_seed_and_rays_are_spread_over_ticks() {
        let wall = [TrueObstacle::fixed([1.0, 1.1, -10.0, 10.0, -10.0, 10.0])];
        let run = || {
            let mut s = sensor(0.02);
            (1..=20)
                .flat_map(|k| {
                    s.sample(
                        k * 10,
                        k as f64 / 100.0,
                        &Vector3::zeros(),
                        &UnitQuaternion::identity(),
                        &wall,
                    )
                })
                .collect::<Vec<_>>()
        };
        let (a, b) = (run(), run());
        assert_eq!(a, b);
        assert_eq!(a.len(), 288, "two scans in 200 ms");
        let mut s = sensor(0.0);
        let per_tick: Vec<usize> = (1..=10)
            .map(|k| {
                s.sample(
                    k * 10,
                    k as f64 / 100.0,
                    &Vector3::zeros(),
                    &UnitQuaternion::identity(),
                    &wall,
                )
                .len()
            })
            .collect();
        assert!(per_tick.iter().all(|&n| n == 14 || n == 15), "{per_tick:?}");
    }

    #[test]
    fn bad_parameters_are_refused() {
        let bad = |f: fn(&mut RangeSensorParams)| {
            let mut p = RangeSensorParams {
                enabled: true,
                ..RangeSensorParams::default()
            };
            f(&mut p);
            p.validate().is_err()
        };
        assert!(bad(|p| p.rate_hz = f64::NAN));
        assert!(bad(|p| p.max_range_m = 0.0));
        assert!(bad(|p| p.min_range_m = 6.0));
        assert!(bad(|p| p.azimuths = 0));
        assert!(bad(|p| p.azimuths = 100));
        assert!(bad(|p| p.elevations_deg = vec![120.0]));
        assert!(RangeSensorParams::default().validate().is_ok());
    }
}
