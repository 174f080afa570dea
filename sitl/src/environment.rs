//! The air the vehicle flies in: a constant wind plus seeded random gusts.
//!
//! Gusts are an Ornstein–Uhlenbeck process on the wind velocity (standard deviation
//! `gust_std`, correlation time `gust_time_constant`), a common first-order stand-in for the
//! Dryden model. The force on the vehicle is the body drag acting on the wind:
//! `F = R diag(c) Rᵀ v_wind`, with `c` the vehicle's `linear_drag` (the drag against the
//! vehicle's own velocity is already in the dynamics, so together they act on the airspeed).
//! A vehicle without drag (the `flightsim` preset) feels no wind.

use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Wind configuration (ENU, m/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindConfig {
    /// Mean wind velocity, ENU, m/s.
    pub mean: [f64; 3],
    /// Standard deviation of the gust velocity per axis, m/s.
    pub gust_std: f64,
    /// Gust correlation time, s.
    pub gust_time_constant: f64,
}

impl Default for WindConfig {
    fn default() -> Self {
        WindConfig {
            mean: [0.0; 3],
            gust_std: 0.0,
            gust_time_constant: 1.0,
        }
    }
}

impl WindConfig {
    pub fn is_calm(&self) -> bool {
        self.mean.iter().all(|&w| w == 0.0) && self.gust_std == 0.0
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.mean.iter().any(|w| !w.is_finite()) {
            return Err("wind.mean must be finite".into());
        }
        if !(self.gust_std.is_finite() && self.gust_std >= 0.0) {
            return Err(format!("wind.gust_std must be ≥ 0, got {}", self.gust_std));
        }
        if !(self.gust_time_constant.is_finite() && self.gust_time_constant > 0.0) {
            return Err(format!(
                "wind.gust_time_constant must be > 0, got {}",
                self.gust_time_constant
            ));
        }
        Ok(())
    }
}

/// The wind state: mean + gust, advanced in simulated time.
#[derive(Debug, Clone)]
pub struct Wind {
    cfg: WindConfig,
    rng: ChaCha8Rng,
    gust: Vector3<f64>,
}

impl Wind {
    pub fn new(cfg: WindConfig, seed: u64) -> Self {
        Wind {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
            gust: Vector3::zeros(),
        }
    }

    /// Advance the gust process by `dt` seconds (exact OU discretisation).
    pub fn step(&mut self, dt: f64) {
        if self.cfg.gust_std == 0.0 {
            return;
        }
        let a = (-dt / self.cfg.gust_time_constant).exp();
        let s = self.cfg.gust_std * (1.0 - a * a).sqrt();
        for i in 0..3 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            self.gust[i] = a * self.gust[i] + s * n;
        }
    }

    /// Wind velocity now, ENU.
    pub fn velocity(&self) -> Vector3<f64> {
        Vector3::from(self.cfg.mean) + self.gust
    }

    /// The force the wind puts on a vehicle with body drag `c` at `attitude`.
    pub fn force(&self, attitude: &UnitQuaternion<f64>, c: &[f64; 3]) -> Vector3<f64> {
        let v_body = attitude.inverse() * self.velocity();
        attitude * Vector3::new(c[0] * v_body.x, c[1] * v_body.y, c[2] * v_body.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calm_air_has_no_force() {
        let w = Wind::new(WindConfig::default(), 1);
        assert_eq!(
            w.force(&UnitQuaternion::identity(), &[0.01; 3]),
            Vector3::zeros()
        );
    }

    #[test]
    fn constant_wind_pushes_along_itself() {
        let w = Wind::new(
            WindConfig {
                mean: [2.0, 0.0, 0.0],
                ..WindConfig::default()
            },
            1,
        );
        let f = w.force(
            &UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
            &[0.01, 0.01, 0.02],
        );
        assert!((f - Vector3::new(0.02, 0.0, 0.0)).norm() < 1e-12, "{f}");
    }

    #[test]
    fn gusts_have_the_configured_spread_and_are_seeded() {
        let cfg = WindConfig {
            gust_std: 0.5,
            gust_time_constant: 0.5,
            ..WindConfig::default()
        };
        let run = |seed| {
            let mut w = Wind::new(cfg, seed);
            let mut sq = 0.0;
            let n = 200_000;
            for _ in 0..n {
                w.step(0.01);
                sq += w.velocity().x.powi(2);
            }
            (sq / n as f64).sqrt()
        };
        let s = run(3);
        assert!((s - 0.5).abs() < 0.05, "std {s}");
        assert_eq!(run(3), s);
        assert_ne!(run(4), s);
    }
}
