//! A figure-8 reference at an exact average speed: the curve Crazyswarm's demo flies (there at
//! 0.76 m/s on average), as an ordinary [`Trajectory`] the position loop tracks.
//!
//! The curve is a lemniscate of Bernoulli in the horizontal plane, `x = a sin θ / (1 + cos² θ)`,
//! `y = a sin θ cos θ / (1 + cos² θ)` about a centre, flown `laps` times from the crossing point
//! and back to it. Of the figure-8 curves its curvature is the gentlest for its length: `3r/a²`
//! at distance `r` from the centre, so at most `3/a` at the lobes' tips and none at the
//! crossing (a lemniscate of Gerono as long turns twice as tightly where it is widest). It is traversed by arc length under a time law that starts and ends at rest (a quintic
//! "smootherstep" ramp of speed over the first and last `ramp` fraction of the time, constant
//! speed between), sampled at equal times and interpolated by the rest-to-rest minimum-jerk
//! spline. A rest-to-rest minimum-jerk spline keeps its shape when every duration is scaled by
//! the same factor (only its speed changes), so the samples' times are scaled once, after the
//! fit, so that the fitted trajectory's own length over its duration is the average speed asked
//! for — exactly, not the polyline's or the ideal curve's.
//!
//! Pure: no clock, no I/O.

use super::{Trajectory, TrajectoryError};
use nalgebra::Vector3;

/// The size and placement of a figure-8.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figure8 {
    /// The crossing point (start and end), ENU m.
    pub centre: Vector3<f64>,
    /// Half the extent along x, m (the lobes' tips are at centre ± a x̂; the curve spans
    /// ±a/(2√2) along y).
    pub a: f64,
    /// Times round the curve.
    pub laps: usize,
    /// Fraction of the duration spent speeding up at the start (and as much slowing down at
    /// the end), in (0, 0.5].
    pub ramp: f64,
    /// Spline pieces per lap.
    pub pieces_per_lap: usize,
}

impl Default for Figure8 {
    /// A 3.6 m × 1.27 m figure-8 (9.5 m a lap) at 1 m height, flown twice. Its tightest turn
    /// (the lobes' tips) has a 0.6 m radius: at the cruise of 0.76 m/s on average (0.84 m/s)
    /// the reference tilts 7°, at 1 m/s 12°, at 1.5 m/s 25° and at 2 m/s 40° — the lab
    /// profile's 20° holds up to about 1.2 m/s, the race profile's 40° up to 2 m/s.
    fn default() -> Self {
        Figure8 {
            centre: Vector3::new(0.0, 0.0, 1.0),
            a: 1.8,
            laps: 2,
            ramp: 0.1,
            pieces_per_lap: 48,
        }
    }
}

/// Dense samples per lap of the ideal curve for its arc-length table.
const TABLE_PER_LAP: usize = 4000;

impl Figure8 {
    /// The ideal curve at parameter `theta` (one lap is 2π).
    pub fn point(&self, theta: f64) -> Vector3<f64> {
        let (s, c) = theta.sin_cos();
        let d = 1.0 + c * c;
        self.centre + Vector3::new(self.a * s / d, self.a * s * c / d, 0.0)
    }

    /// The ideal curve's length over all laps, m.
    pub fn length(&self) -> f64 {
        let (_, s) = self.arc_table();
        *s.last().expect("a table")
    }

    /// θ and cumulative arc length at `TABLE_PER_LAP` points per lap.
    fn arc_table(&self) -> (Vec<f64>, Vec<f64>) {
        let n = TABLE_PER_LAP * self.laps.max(1);
        let total = std::f64::consts::TAU * self.laps as f64;
        let theta: Vec<f64> = (0..=n).map(|k| total * k as f64 / n as f64).collect();
        let mut s = Vec::with_capacity(n + 1);
        s.push(0.0);
        for w in theta.windows(2) {
            let d = (self.point(w[1]) - self.point(w[0])).norm();
            s.push(s.last().unwrap() + d);
        }
        (theta, s)
    }

    fn check(&self, avg_speed: f64) -> Result<(), TrajectoryError> {
        let bad = |name: &'static str, reason: String| {
            Err(TrajectoryError::InvalidOption { name, reason })
        };
        if !(avg_speed.is_finite() && avg_speed > 0.0) {
            return bad("speed", format!("must be positive, got {avg_speed}"));
        }
        if !(self.a.is_finite() && self.a > 0.0) {
            return bad("size", format!("a must be positive, got {}", self.a));
        }
        if self.laps == 0 || self.pieces_per_lap < 8 {
            return bad(
                "laps",
                format!(
                    "need at least 1 lap of 8 pieces, got {} of {}",
                    self.laps, self.pieces_per_lap
                ),
            );
        }
        if !(self.ramp > 0.0 && self.ramp <= 0.5) {
            return bad(
                "ramp",
                format!("must be within (0, 0.5], got {}", self.ramp),
            );
        }
        if !self.centre.iter().all(|c| c.is_finite()) {
            return bad("centre", "is not finite".into());
        }
        Ok(())
    }

    /// The fraction of the length covered at normalised time `u ∈ [0, 1]` under the time law:
    /// speed ∝ smootherstep(u / ramp) up, 1, smootherstep((1 − u) / ramp) down.
    pub fn progress(&self, u: f64) -> f64 {
        let r = self.ramp;
        // ∫₀ˣ (6x⁵ − 15x⁴ + 10x³) dx = x⁶ − 3x⁵ + 2.5x⁴; its value at 1 is ½.
        let ramp_integral = |x: f64| r * (x.powi(6) - 3.0 * x.powi(5) + 2.5 * x.powi(4));
        let total = 1.0 - r; // 2 ramps of r/2 each, 1 − 2r at full speed
        let u = u.clamp(0.0, 1.0);
        let covered = if u <= r {
            ramp_integral(u / r)
        } else if u >= 1.0 - r {
            total - ramp_integral((1.0 - u) / r)
        } else {
            0.5 * r + (u - r)
        };
        covered / total
    }

    /// The figure-8 as a rest-to-rest minimum-jerk trajectory whose length over its duration is
    /// `avg_speed` m/s. Its peak speed is `avg_speed / (1 − ramp)` (the cruise), a little more
    /// where the spline rounds the samples.
    pub fn trajectory(&self, avg_speed: f64) -> Result<Trajectory, TrajectoryError> {
        self.check(avg_speed)?;
        let (theta, s) = self.arc_table();
        let length = *s.last().expect("a table");
        let n = self.pieces_per_lap * self.laps;
        let at_length = |target: f64| {
            let i = s.partition_point(|&x| x < target).clamp(1, s.len() - 1);
            let f = ((target - s[i - 1]) / (s[i] - s[i - 1]).max(1e-15)).clamp(0.0, 1.0);
            self.point(theta[i - 1] + f * (theta[i] - theta[i - 1]))
        };
        let mut points: Vec<Vector3<f64>> = (0..=n)
            .map(|k| at_length(length * self.progress(k as f64 / n as f64)))
            .collect();
        // Start and end exactly at the crossing point.
        points[0] = self.centre;
        points[n] = self.centre;
        let first = Trajectory::min_jerk(&points, &vec![length / (avg_speed * n as f64); n])?;
        let fitted = sampled_length(&first, 20_000);
        let dt = fitted / (avg_speed * n as f64);
        Trajectory::min_jerk(&points, &vec![dt; n])
    }
}

/// The length of `traj`'s path, sampled at `samples` equal times.
pub fn sampled_length(traj: &Trajectory, samples: usize) -> f64 {
    let d = traj.duration();
    let points: Vec<_> = (0..=samples)
        .map(|k| traj.position(d * k as f64 / samples as f64))
        .collect();
    crate::world::polyline_length(&points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_average_speed_is_exact_and_it_starts_and_ends_at_rest() {
        let f = Figure8::default();
        for v in [0.76, 1.0, 1.5, 2.0] {
            let t = f.trajectory(v).unwrap();
            // Sampled more finely than the fit's own measurement.
            let avg = sampled_length(&t, 200_000) / t.duration();
            assert!((avg - v).abs() < 1e-4 * v, "{v}: average {avg}");
            for at in [0.0, t.duration()] {
                let s = t.sample(at);
                assert!((s.pos - f.centre).norm() < 1e-12, "{at}: {:?}", s.pos);
                assert!(s.vel.norm() < 1e-9 && s.acc.norm() < 1e-9, "{at}: {s:?}");
            }
            // The cruise is the average over (1 − ramp), within the spline's rounding.
            let peak = (0..=20_000)
                .map(|k| t.sample(t.duration() * k as f64 / 20_000.0).vel.norm())
                .fold(0.0, f64::max);
            let cruise = v / (1.0 - f.ramp);
            assert!(
                peak > 0.99 * cruise && peak < 1.05 * cruise,
                "{v}: peak {peak}"
            );
        }
        // The same curve at a higher speed is the same path, only faster.
        let (slow, fast) = (f.trajectory(0.76).unwrap(), f.trajectory(1.52).unwrap());
        assert!((slow.duration() - 2.0 * fast.duration()).abs() < 1e-9);
        for k in 0..=100 {
            let u = k as f64 / 100.0;
            let d = slow.position(u * slow.duration()) - fast.position(u * fast.duration());
            assert!(d.norm() < 1e-9, "{u}: {d:?}");
        }
    }

    #[test]
    fn it_follows_the_ideal_curve_smoothly() {
        let f = Figure8::default();
        let t = f.trajectory(0.76).unwrap();
        // The ideal length over 2 laps (the lemniscate of half-length a is 5.2441 a a lap) and
        // the fitted path within a millimetre of it.
        let ideal = f.length();
        assert!((ideal - 2.0 * 5.244_115 * f.a).abs() < 1e-3, "{ideal}");
        assert!((sampled_length(&t, 100_000) - ideal).abs() < 1e-3 * ideal);
        // Every sample within 2 mm of the ideal curve (nearest point of a dense table).
        let (theta, _) = f.arc_table();
        let curve: Vec<Vector3<f64>> = theta.iter().map(|&th| f.point(th)).collect();
        let mut worst: f64 = 0.0;
        for k in 0..=2000 {
            let p = t.position(t.duration() * k as f64 / 2000.0);
            let d = curve
                .iter()
                .map(|c| (c - p).norm())
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
        }
        assert!(worst < 2e-3, "{worst}");
        // Continuous in position, velocity and acceleration across every knot.
        for &k in &t.knot_times()[1..t.knot_times().len() - 1] {
            let (a, b) = (t.sample(k - 1e-9), t.sample(k + 1e-9));
            assert!((a.pos - b.pos).norm() < 1e-7, "{k}");
            assert!((a.vel - b.vel).norm() < 1e-6, "{k}");
            assert!((a.acc - b.acc).norm() < 1e-4, "{k}");
        }
        // Flat in z, both lobes visited.
        let xs: Vec<f64> = (0..=1000)
            .map(|k| t.position(t.duration() * k as f64 / 1000.0).x)
            .collect();
        assert!(xs.iter().cloned().fold(f64::MIN, f64::max) > 0.99 * f.a);
        assert!(xs.iter().cloned().fold(f64::MAX, f64::min) < -0.99 * f.a);
        assert!((0..=100).all(|k| (t.position(k as f64 * 0.1).z - 1.0).abs() < 1e-12));
    }

    #[test]
    fn the_time_law_covers_the_length_monotonically() {
        let f = Figure8::default();
        assert_eq!(f.progress(0.0), 0.0);
        assert!((f.progress(1.0) - 1.0).abs() < 1e-15);
        assert!((f.progress(0.5) - 0.5).abs() < 1e-15);
        let mut last = 0.0;
        for k in 1..=1000 {
            let p = f.progress(k as f64 / 1000.0);
            assert!(p > last, "{k}");
            last = p;
        }
    }

    #[test]
    fn nonsense_is_refused() {
        let f = Figure8::default();
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(f.trajectory(v).is_err(), "{v}");
        }
        for bad in [
            Figure8 { a: 0.0, ..f },
            Figure8 { laps: 0, ..f },
            Figure8 { ramp: 0.0, ..f },
            Figure8 { ramp: 0.6, ..f },
            Figure8 {
                pieces_per_lap: 3,
                ..f
            },
        ] {
            assert!(bad.trajectory(1.0).is_err(), "{bad:?}");
        }
    }
}
