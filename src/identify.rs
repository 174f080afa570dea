//! System identification from a flight log (`quadpilot identify`): fit the SITL's translational
//! model to what a lab records — time, motion-capture position and attitude, and the collective
//! thrust that was commanded.
//!
//! The model is the vehicle's translational dynamics with the thrust the motors really made:
//!
//! ```text
//! a + g e₃ = k · T_τ(t − L) · b₃ − Σᵢ dᵢ (b_i · v) b_i
//! ```
//!
//! with `b_i` the body axes (from the logged attitude), `T_τ(t − L)` the commanded thrust
//! delayed by the end-to-end latency `L` and passed through the first-order motor lag of time
//! constant `τ`, `k = 1/m` (the thrust that arrives per newton commanded, per kilogram) and `dᵢ`
//! the body-frame linear drag per kilogram (the SITL's `F = −c ∘ v_body`, `c = m d`). For fixed
//! `(L, τ)` the model is linear in `(k, d)`, so a grid over `(L, τ)` refined around its best cell
//! with a linear least-squares solve in each is the whole fit.
//!
//! Accelerations come from second differences of the position, smoothed by a Hann window; the
//! model side is filtered by exactly the same operators (the triangle a second difference
//! applies, then the window), so the filter cancels out of the fit instead of biasing it. The
//! motor lag is simulated at a tenth of the log's period so latencies finer than a sample are
//! resolved.
//!
//! No I/O here: [`Samples`] in, [`Fit`] or an [`IdentifyError`] out.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};
use rayon::prelude::*;

/// Unknowns of the linear solve: `k`, the three drags, the trend of `k` over the log, the
/// initial thrust offset.
const P: usize = 6;
type Theta = SVector<f64, P>;
use qp_wire::units::GRAVITY;
use serde::Serialize;

/// A flight log as the fit needs it: one row per sample, time strictly increasing.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    /// s.
    pub t: Vec<f64>,
    /// Motion-capture position, world frame with z up, m.
    pub position: Vec<Vector3<f64>>,
    /// Attitude, body → world (body z along the thrust).
    pub attitude: Vec<UnitQuaternion<f64>>,
    /// Collective thrust commanded at this sample (held until the next), N.
    pub thrust_n: Vec<f64>,
}

/// Search ranges and smoothing.
#[derive(Debug, Clone, Copy)]
pub struct FitOptions {
    /// Largest latency searched, s.
    pub max_latency_s: f64,
    /// Largest motor time constant searched, s.
    pub max_tau_s: f64,
    /// Half-width of the Hann smoothing window, s.
    pub smoothing_s: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            max_latency_s: 0.15,
            max_tau_s: 0.25,
            smoothing_s: 0.1,
        }
    }
}

/// The fitted parameters and how well they explain the log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fit {
    /// Mass that makes the commanded newtons explain the motion, kg (with a mis-scaled thrust
    /// curve this is the true mass divided by the thrust scale: the two cannot be told apart).
    pub mass_kg: f64,
    /// Motor time constant, s.
    pub motor_tau_s: f64,
    /// End-to-end latency from a command to its effect in the logged positions, s.
    pub latency_s: f64,
    /// Body-frame linear drag `[x, y, z]`, N/(m/s) (the vehicle file's `linear_drag`); can come
    /// out slightly negative when the log barely moves along an axis.
    pub drag: [f64; 3],
    pub residuals: Residuals,
    /// Samples used by the fit (after trimming the edges the filters need).
    pub samples: usize,
}

/// Fit quality.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Residuals {
    /// RMS of the acceleration residual over the three axes, m/s².
    pub rms_accel_m_s2: f64,
    /// RMS of the (smoothed) measured acceleration about its mean, m/s²: the signal.
    pub rms_signal_m_s2: f64,
    /// Fraction of the acceleration variance the model explains.
    pub r2: f64,
    /// Per axis `[x, y, z]` R².
    pub r2_axes: [f64; 3],
    /// How much worse the fit gets with the latency forced 10 ms away from the optimum (the
    /// motor lag refitted): the rise of the residual sum of squares over the residual variance
    /// per effectively independent sample (a Δχ²; ≥ 4 is about two standard errors, below 1
    /// the latency is not determined to 10 ms).
    pub latency_chi2: f64,
    /// The same for the motor time constant forced 25 % away (the latency refitted).
    pub tau_chi2: f64,
}

/// Why a log cannot be fitted. Every message says what to change.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("too few samples: {got} (need at least {need}, about {need_s:.1} s of flight)")]
    TooFewSamples {
        got: usize,
        need: usize,
        need_s: f64,
    },
    #[error("time is not strictly increasing at sample {index} ({prev} s then {next} s)")]
    NonMonotonicTime { index: usize, prev: f64, next: f64 },
    #[error("sample {index}: {what} is not a finite number")]
    NotFinite { index: usize, what: &'static str },
    #[error("the columns have different lengths")]
    Ragged,
    #[error("the parameters are not identifiable from this log: {0}")]
    NotIdentifiable(String),
}

/// The smallest log: 2 s at the log's rate, and never fewer than this many samples.
pub const MIN_SAMPLES: usize = 100;

/// Substeps per sample of the motor-lag simulation (latency resolution = period / this).
const SUB: usize = 10;

impl Samples {
    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Lengths agree, everything finite, time strictly increasing.
    pub fn validate(&self) -> Result<(), IdentifyError> {
        let n = self.t.len();
        if self.position.len() != n || self.attitude.len() != n || self.thrust_n.len() != n {
            return Err(IdentifyError::Ragged);
        }
        for i in 0..n {
            let bad = |what| Err(IdentifyError::NotFinite { index: i, what });
            if !self.t[i].is_finite() {
                return bad("time");
            }
            if !self.position[i].iter().all(|c| c.is_finite()) {
                return bad("position");
            }
            if !self.attitude[i].coords.iter().all(|c| c.is_finite()) {
                return bad("attitude");
            }
            if !self.thrust_n[i].is_finite() {
                return bad("thrust command");
            }
            if i > 0 && self.t[i] <= self.t[i - 1] {
                return Err(IdentifyError::NonMonotonicTime {
                    index: i,
                    prev: self.t[i - 1],
                    next: self.t[i],
                });
            }
        }
        Ok(())
    }

    /// The median sample period, s.
    fn median_period(&self) -> f64 {
        let mut d: Vec<f64> = self.t.windows(2).map(|w| w[1] - w[0]).collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    }

    /// The position at `t` (between samples `j` and `j + 1`) from the cubic through the four
    /// samples around it (a straight line would put kinks in the second differences).
    fn cubic_position(&self, j: usize, t: f64) -> Vector3<f64> {
        let n = self.len();
        let lo = j.saturating_sub(1).min(n.saturating_sub(4));
        let idx: Vec<usize> = (lo..(lo + 4).min(n)).collect();
        let mut p = Vector3::zeros();
        for &a in &idx {
            let mut w = 1.0;
            for &b in &idx {
                if a != b {
                    w *= (t - self.t[b]) / (self.t[a] - self.t[b]);
                }
            }
            p += self.position[a] * w;
        }
        p
    }

    /// The same log on a uniform grid of period `dt`: position cubic, attitude nlerp, the
    /// command held (zero-order hold, as it was sent).
    fn resampled(&self, dt: f64) -> Samples {
        let t0 = self.t[0];
        let n = ((self.t[self.len() - 1] - t0) / dt).floor() as usize + 1;
        let mut out = Samples::default();
        let mut j = 0;
        for i in 0..n {
            let t = t0 + i as f64 * dt;
            // A grid time within rounding of a sample is that sample (its command, not the
            // previous one).
            let eps = 1e-6 * dt;
            while j + 2 < self.len() && self.t[j + 1] <= t + eps {
                j += 1;
            }
            let (ta, tb) = (self.t[j], self.t[j + 1]);
            let s = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
            out.t.push(t);
            out.position.push(self.cubic_position(j, t));
            out.attitude
                .push(self.attitude[j].nlerp(&self.attitude[j + 1], s));
            out.thrust_n.push(if s >= 1.0 {
                self.thrust_n[j + 1]
            } else {
                self.thrust_n[j]
            });
        }
        out
    }
}

/// Hann window of half-width `m` samples, normalised to sum 1.
fn hann(m: usize) -> Vec<f64> {
    let w: Vec<f64> = (-(m as isize)..=m as isize)
        .map(|i| 0.5 * (1.0 + (std::f64::consts::PI * i as f64 / (m as f64 + 1.0)).cos()))
        .collect();
    let s: f64 = w.iter().sum();
    w.into_iter().map(|x| x / s).collect()
}

/// Everything about a log that does not depend on `(L, τ)`.
struct Prepared {
    dt: f64,
    /// Sample indices the fit uses.
    range: std::ops::Range<usize>,
    /// Smoothed `a + g e₃` at each used sample.
    lhs: Vec<Vector3<f64>>,
    /// Smoothed drag regressors (three per sample, `−(b_i·v) b_i`).
    drag: Vec<[Vector3<f64>; 3]>,
    /// Each used sample's time, from −½ (first) to ½ (last).
    trend: Vec<f64>,
    /// Body z axis at each substep (`SUB` per sample, linear between samples).
    b3_sub: Vec<Vector3<f64>>,
    thrust: Vec<f64>,
    window: Vec<f64>,
}

impl Prepared {
    fn new(s: &Samples, opts: &FitOptions) -> Prepared {
        let dt = s.median_period();
        let n = s.len();
        let m = ((opts.smoothing_s / dt).round() as usize).max(1);
        let window = hann(m);
        // Unsmoothed second differences and central-difference velocities.
        let mut acc = vec![Vector3::zeros(); n];
        let mut drag_raw = vec![[Vector3::zeros(); 3]; n];
        for k in 1..n - 1 {
            let p = &s.position;
            acc[k] = (p[k + 1] - 2.0 * p[k] + p[k - 1]) / (dt * dt) + Vector3::z() * GRAVITY;
            let v = (p[k + 1] - p[k - 1]) / (2.0 * dt);
            let r = s.attitude[k].to_rotation_matrix();
            for (i, d) in drag_raw[k].iter_mut().enumerate() {
                let b = r.matrix().column(i).into_owned();
                *d = -b * b.dot(&v);
            }
        }
        let lead = (opts.max_latency_s / dt).ceil() as usize + 2;
        let start = (m + 1).max(lead + m);
        let end = n.saturating_sub(m + 2);
        let range = start..end.max(start);
        let smooth = |k: usize, f: &dyn Fn(usize) -> Vector3<f64>| -> Vector3<f64> {
            window
                .iter()
                .enumerate()
                .map(|(j, w)| f(k + j - m) * *w)
                .sum()
        };
        let lhs = range.clone().map(|k| smooth(k, &|i| acc[i])).collect();
        let span = (range.len().max(2) - 1) as f64;
        let trend = range
            .clone()
            .map(|k| (k - range.start) as f64 / span - 0.5)
            .collect();
        let drag = range
            .clone()
            .map(|k| [0, 1, 2].map(|a| smooth(k, &|i| drag_raw[i][a])))
            .collect();
        let b3: Vec<Vector3<f64>> = s
            .attitude
            .iter()
            .map(|q| q.transform_vector(&Vector3::z()))
            .collect();
        let mut b3_sub = Vec::with_capacity(n * SUB);
        for k in 0..n {
            let next = b3[(k + 1).min(n - 1)];
            for j in 0..SUB {
                b3_sub.push(b3[k].lerp(&next, j as f64 / SUB as f64));
            }
        }
        Prepared {
            dt,
            range,
            lhs,
            drag,
            trend,
            b3_sub,
            thrust: s.thrust_n.clone(),
            window,
        }
    }

    /// The smoothed thrust regressor `T_τ(t − L) b₃` at each used sample. The second difference
    /// of the position is the acceleration weighted by a triangle of half-width one period, so
    /// the model's acceleration is weighted the same way (on the substeps) before the window.
    ///
    /// The second regressor is the lag's free response `e^{−t/τ} b₃`: the thrust the log
    /// started with is unknown (a vehicle can start at rest at its true hover thrust while the
    /// controller, believing another mass, commands something else), so its offset is fitted.
    fn thrust_regressor(&self, latency: f64, tau: f64) -> Vec<[Vector3<f64>; 2]> {
        let n = self.thrust.len();
        let h = self.dt / SUB as f64;
        let decay = if tau > 0.0 { (-h / tau).exp() } else { 0.0 };
        // Lagged thrust at every substep; the command at time s is the one sent at s − L.
        let mut y = self.thrust[0];
        let mut free = 1.0;
        let mut lagged = Vec::with_capacity(n * SUB);
        for i in 0..n * SUB {
            let s = (i as f64 + 0.5) * h - latency;
            let k = (s / self.dt).floor();
            let u = if k < 0.0 {
                self.thrust[0]
            } else {
                self.thrust[(k as usize).min(n - 1)]
            };
            lagged.push((y, free));
            y += (1.0 - decay) * (u - y);
            free *= decay;
        }
        // Triangle-weighted force at each sample k (substeps k·SUB ± SUB).
        let tri = |k: usize| -> [Vector3<f64>; 2] {
            let c = k * SUB;
            let mut f = [Vector3::zeros(); 2];
            for j in 0..=2 * SUB {
                let idx = (c + j).saturating_sub(SUB).min(n * SUB - 1);
                let w = 1.0 - (j as f64 - SUB as f64).abs() / SUB as f64;
                let (forced, homogeneous) = lagged[idx];
                f[0] += self.b3_sub[idx] * (forced * w);
                f[1] += self.b3_sub[idx] * (homogeneous * w);
            }
            f.map(|v| v / SUB as f64)
        };
        let m = self.window.len() / 2;
        let lo = self.range.start - m;
        let hi = self.range.end + m;
        let raw: Vec<[Vector3<f64>; 2]> = (lo..hi).map(tri).collect();
        self.range
            .clone()
            .map(|k| {
                let mut out = [Vector3::zeros(); 2];
                for (j, w) in self.window.iter().enumerate() {
                    let r = &raw[k - lo + j - m];
                    out[0] += r[0] * *w;
                    out[1] += r[1] * *w;
                }
                out
            })
            .collect()
    }

    /// The regressors of used sample `i`: thrust, the three drags, thrust × normalised time
    /// (the battery's sag: thrust per command falls slowly over a flight).
    fn columns(&self, thrust: &[[Vector3<f64>; 2]], i: usize) -> [Vector3<f64>; P] {
        [
            thrust[i][0],
            self.drag[i][0],
            self.drag[i][1],
            self.drag[i][2],
            thrust[i][0] * self.trend[i],
            thrust[i][1],
        ]
    }

    /// Least squares for `(k, d)` at this `(L, τ)`: the parameters and the residual sum of
    /// squares.
    fn solve(&self, latency: f64, tau: f64) -> (Theta, f64) {
        let thrust = self.thrust_regressor(latency, tau);
        let mut ata = SMatrix::<f64, P, P>::zeros();
        let mut atb = Theta::zeros();
        let mut btb = 0.0;
        for (i, y) in self.lhs.iter().enumerate() {
            let cols = self.columns(&thrust, i);
            for a in 0..P {
                atb[a] += cols[a].dot(y);
                for b in a..P {
                    ata[(a, b)] += cols[a].dot(&cols[b]);
                }
            }
            btb += y.norm_squared();
        }
        for a in 0..P {
            for b in 0..a {
                ata[(a, b)] = ata[(b, a)];
            }
        }
        // A whisker of ridge keeps an unexcited drag axis from blowing up the solve.
        let scale = ata.trace() / P as f64;
        let reg = ata + SMatrix::<f64, P, P>::identity() * (scale * 1e-9);
        let theta = reg
            .cholesky()
            .map(|c| c.solve(&atb))
            .unwrap_or_else(Theta::zeros);
        let sse = (btb - 2.0 * theta.dot(&atb) + theta.dot(&(ata * theta))).max(0.0);
        (theta, sse)
    }
}

/// Fit the model to a log. See the module doc for the model and the method.
pub fn fit(samples: &Samples, opts: &FitOptions) -> Result<Fit, IdentifyError> {
    samples.validate()?;
    let n = samples.len();
    let min_span = 2.0;
    if n < 3 {
        return Err(IdentifyError::TooFewSamples {
            got: n,
            need: MIN_SAMPLES,
            need_s: min_span,
        });
    }
    let dt = samples.median_period();
    let need = MIN_SAMPLES.max((min_span / dt).ceil() as usize);
    let lead = ((opts.max_latency_s + 2.0 * opts.smoothing_s) / dt).ceil() as usize;
    if n < need + lead {
        return Err(IdentifyError::TooFewSamples {
            got: n,
            need: need + lead,
            need_s: (need + lead) as f64 * dt,
        });
    }
    let irregular = samples
        .t
        .windows(2)
        .any(|w| ((w[1] - w[0]) - dt).abs() > 0.01 * dt);
    let uniform;
    let s = if irregular {
        uniform = samples.resampled(dt);
        &uniform
    } else {
        samples
    };
    let p = Prepared::new(s, opts);

    // Is there anything to fit? Hover leaves the acceleration at noise level and the thrust
    // at its trim: nothing there tells a latency from a lag (or either from zero).
    let mean: Vector3<f64> = p.lhs.iter().sum::<Vector3<f64>>() / p.lhs.len() as f64;
    let var_axes: Vector3<f64> = p
        .lhs
        .iter()
        .map(|y| (y - mean).component_mul(&(y - mean)))
        .sum::<Vector3<f64>>()
        / p.lhs.len() as f64;
    let signal = var_axes.sum().sqrt();
    const MIN_SIGNAL: f64 = 0.1;
    if signal < MIN_SIGNAL {
        return Err(IdentifyError::NotIdentifiable(format!(
            "the smoothed acceleration varies by only {signal:.3} m/s² RMS (need ≥ {MIN_SIGNAL}): \
             a hover or a drift; fly steps or a trajectory"
        )));
    }

    // Coarse grid, then a finer one around its best cell.
    // Every cell is independent: spread them over the cores. The best is the smallest
    // residual, ties to the earlier cell, so the answer does not depend on the thread count.
    let grid = |lat: &[f64], taus: &[f64]| -> (f64, f64, f64) {
        let cells: Vec<(f64, f64)> = lat
            .iter()
            .flat_map(|&l| taus.iter().map(move |&t| (l, t)))
            .collect();
        cells
            .par_iter()
            .map(|&(l, tau)| (p.solve(l, tau).1, l, tau))
            .collect::<Vec<_>>()
            .into_iter()
            .fold((f64::INFINITY, 0.0, 0.0), |best, c| {
                if c.0 < best.0 {
                    c
                } else {
                    best
                }
            })
    };
    let steps = |lo: f64, hi: f64, step: f64| -> Vec<f64> {
        let k = ((hi - lo) / step).round() as usize;
        (0..=k).map(|i| lo + i as f64 * step).collect()
    };
    let (_, l0, t0) = grid(
        &steps(0.0, opts.max_latency_s, 0.005),
        &steps(0.0, opts.max_tau_s, 0.01),
    );
    let lat_fine: Vec<f64> = steps(l0 - 0.006, l0 + 0.006, 0.001)
        .into_iter()
        .filter(|l| (0.0..=opts.max_latency_s).contains(l))
        .collect();
    let tau_fine: Vec<f64> = steps(t0 - 0.012, t0 + 0.012, 0.002)
        .into_iter()
        .filter(|t| (0.0..=opts.max_tau_s).contains(t))
        .collect();
    let (sse, latency, tau) = grid(&lat_fine, &tau_fine);
    let (theta, _) = p.solve(latency, tau);
    if !(theta[0].is_finite() && theta[0] > 0.0) {
        return Err(IdentifyError::NotIdentifiable(
            "the commanded thrust does not explain the measured acceleration (is the thrust \
             column the one that was sent?)"
                .into(),
        ));
    }

    // Contrast: how sharply the optimum is defined, each parameter profiled over the other.
    let profile_tau = |l: f64| -> f64 {
        let taus = steps(0.0, opts.max_tau_s, 0.005);
        grid(&[l], &taus).0
    };
    let lat_off: Vec<f64> = [latency - 0.010, latency + 0.010]
        .into_iter()
        .filter(|l| (0.0..=opts.max_latency_s).contains(l))
        .collect();
    let used = p.lhs.len();
    // Neighbouring samples share the smoothing window: about one independent sample per
    // window length and axis.
    let independent = (3 * used) as f64 / p.window.len() as f64;
    let sigma2 = (sse / independent).max(f64::MIN_POSITIVE);
    let latency_chi2 = (lat_off
        .iter()
        .map(|&l| profile_tau(l))
        .fold(f64::INFINITY, f64::min)
        - sse)
        / sigma2;
    let tau_off: Vec<f64> = [tau * 0.75, tau * 1.25]
        .into_iter()
        .filter(|t| *t <= opts.max_tau_s)
        .collect();
    let tau_chi2 = (tau_off
        .iter()
        .map(|&t| grid(&steps(0.0, opts.max_latency_s, 0.002), &[t]).0)
        .fold(f64::INFINITY, f64::min)
        - sse)
        / sigma2;
    if latency_chi2 < 1.0 && tau_chi2 < 1.0 {
        return Err(IdentifyError::NotIdentifiable(format!(
            "neither the latency nor the motor lag is determined (moving either changes the fit \
             by less than its noise: Δχ² {latency_chi2:.2} and {tau_chi2:.2}; residual \
             {:.3} m/s² RMS): the log is too noisy or too gentle — fly steps, or smooth more \
             (--smoothing-ms)",
            (sse / used as f64).sqrt()
        )));
    }

    let mass = 1.0 / theta[0];
    let drag = [theta[1] * mass, theta[2] * mass, theta[3] * mass];
    // Per-axis residuals.
    let thrust = p.thrust_regressor(latency, tau);
    let mut res_axes = Vector3::zeros();
    for (i, y) in p.lhs.iter().enumerate() {
        let cols = p.columns(&thrust, i);
        let model: Vector3<f64> = (0..P).map(|a| cols[a] * theta[a]).sum();
        let e = y - model;
        res_axes += e.component_mul(&e);
    }
    res_axes /= used as f64;
    let r2_axes = [0, 1, 2].map(|a| {
        if var_axes[a] > 0.0 {
            1.0 - res_axes[a] / var_axes[a]
        } else {
            0.0
        }
    });
    let residuals = Residuals {
        rms_accel_m_s2: (sse / used as f64).sqrt(),
        rms_signal_m_s2: signal,
        r2: 1.0 - res_axes.sum() / var_axes.sum(),
        r2_axes,
        latency_chi2,
        tau_chi2,
    };
    Ok(Fit {
        mass_kg: mass,
        motor_tau_s: tau,
        latency_s: latency,
        drag,
        residuals,
        samples: used,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic log: the model itself (thrust lag and latency exact, at 1 kHz), driven by a
    /// commanded thrust and tilt that wander, sampled at 100 Hz.
    fn synthetic(mass: f64, tau: f64, latency: f64, drag: [f64; 3], hover_only: bool) -> Samples {
        synthetic_held(mass, tau, latency, drag, hover_only, 0.01)
    }

    /// [`synthetic`] with the thrust command changing only every `hold` seconds.
    fn synthetic_held(
        mass: f64,
        tau: f64,
        latency: f64,
        drag: [f64; 3],
        hover_only: bool,
        hold: f64,
    ) -> Samples {
        let h = 0.001;
        let dt = 0.01;
        let n = 1200;
        let mut p = Vector3::new(0.0, 0.0, 1.0);
        let mut v = Vector3::zeros();
        let mut thrust = mass * GRAVITY;
        let mut s = Samples::default();
        let cmd = |t: f64| -> (f64, UnitQuaternion<f64>) {
            if hover_only {
                return (mass * GRAVITY, UnitQuaternion::identity());
            }
            let th = (t / hold + 1e-9).floor() * hold;
            let u = mass * GRAVITY * (1.0 + 0.25 * (2.1 * th).sin() + 0.15 * (7.3 * th).sin());
            let q = UnitQuaternion::from_euler_angles(
                0.2 * (1.3 * t).sin(),
                0.15 * (0.9 * t + 1.0).sin(),
                0.3 * t,
            );
            (u, q)
        };
        let mut cmds: Vec<f64> = Vec::new();
        for k in 0..n {
            let t = k as f64 * dt;
            let (u, q) = cmd(t);
            s.t.push(t);
            s.position.push(p);
            s.attitude.push(q);
            s.thrust_n.push(u);
            cmds.push(u);
            for j in 0..10 {
                let ts = t + j as f64 * h;
                let ks = ((ts - latency) / dt).floor();
                let u_eff = if ks < 0.0 { cmds[0] } else { cmds[ks as usize] };
                thrust += (1.0 - (-h / tau).exp()) * (u_eff - thrust);
                let (_, qs) = cmd(ts);
                let r = qs.to_rotation_matrix();
                let vb = r.inverse() * v;
                let f_drag = r * Vector3::from(drag).component_mul(&vb);
                let a =
                    (qs * Vector3::z()) * (thrust / mass) - f_drag / mass - Vector3::z() * GRAVITY;
                p += v * h + a * (0.5 * h * h);
                v += a * h;
            }
        }
        s
    }

    #[test]
    fn recovers_the_parameters_of_a_synthetic_log() {
        let s = synthetic(0.036, 0.09, 0.027, [0.01, 0.01, 0.02], false);
        let f = fit(&s, &FitOptions::default()).unwrap();
        assert!((f.mass_kg / 0.036 - 1.0).abs() < 0.01, "{f:?}");
        assert!((f.motor_tau_s - 0.09).abs() < 0.005, "{f:?}");
        assert!((f.latency_s - 0.027).abs() < 0.002, "{f:?}");
        for (d, want) in f.drag.iter().zip([0.01, 0.01, 0.02]) {
            assert!((d - want).abs() < 0.003, "{f:?}");
        }
        assert!(f.residuals.r2 > 0.99, "{f:?}");
        assert!(f.residuals.latency_chi2 > 100.0 && f.residuals.tau_chi2 > 100.0);
    }

    #[test]
    fn irregular_sampling_is_resampled() {
        // The command changes every 20 ms; some samples between two changes are missing, so
        // the period is no longer uniform but no command is lost.
        let full = synthetic_held(0.030, 0.05, 0.01, [0.0; 3], false, 0.02);
        let keep: Vec<usize> = (0..full.len()).filter(|i| i % 14 != 3).collect();
        let s = Samples {
            t: keep.iter().map(|&i| full.t[i]).collect(),
            position: keep.iter().map(|&i| full.position[i]).collect(),
            attitude: keep.iter().map(|&i| full.attitude[i]).collect(),
            thrust_n: keep.iter().map(|&i| full.thrust_n[i]).collect(),
        };
        assert!(s.t.windows(2).any(|w| w[1] - w[0] > 0.015));
        let f = fit(&s, &FitOptions::default()).unwrap();
        assert!((f.mass_kg / 0.030 - 1.0).abs() < 0.03, "{f:?}");
        assert!((f.motor_tau_s - 0.05).abs() < 0.015, "{f:?}");
        assert!((f.latency_s - 0.01).abs() < 0.006, "{f:?}");
    }

    #[test]
    fn hover_is_not_identifiable() {
        let s = synthetic(0.030, 0.06, 0.02, [0.0; 3], true);
        let e = fit(&s, &FitOptions::default()).unwrap_err();
        assert!(matches!(e, IdentifyError::NotIdentifiable(_)), "{e}");
    }

    #[test]
    fn bad_samples_are_named() {
        let mut s = synthetic(0.030, 0.06, 0.02, [0.0; 3], false);
        s.t.truncate(50);
        s.position.truncate(50);
        s.attitude.truncate(50);
        s.thrust_n.truncate(50);
        assert!(matches!(
            fit(&s, &FitOptions::default()),
            Err(IdentifyError::TooFewSamples { got: 50, .. })
        ));
        let mut s = synthetic(0.030, 0.06, 0.02, [0.0; 3], false);
        s.t[40] = s.t[39];
        assert!(matches!(
            fit(&s, &FitOptions::default()),
            Err(IdentifyError::NonMonotonicTime { index: 40, .. })
        ));
        let mut s = synthetic(0.030, 0.06, 0.02, [0.0; 3], false);
        s.thrust_n[10] = f64::NAN;
        assert!(matches!(
            fit(&s, &FitOptions::default()),
            Err(IdentifyError::NotFinite {
                index: 10,
                what: "thrust command"
            })
        ));
    }
}
