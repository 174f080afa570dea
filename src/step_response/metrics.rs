//! The figures of the seed's Table I for one step response (definitions in the
//! [module doc](super)), and the seed's own row to print beside them. Pure functions of the
//! sampled response.

use super::Axis;
use serde::Serialize;

/// The figures of the seed's Table I for one step response.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepMetrics {
    /// `|target − y_ss|`, in the response's unit (m).
    pub steady_state_error: f64,
    /// The same as a fraction of the commanded step.
    pub steady_state_fraction: f64,
    /// 10–90 % rise time, s.
    pub rise_time_s: Option<f64>,
    /// 2 % settling time from the step, s (`None`: never settled in the window).
    pub settling_time_s: Option<f64>,
    /// Peak overshoot beyond the final value, fraction.
    pub overshoot: f64,
    /// Dead time until the response first moves 2 %, s.
    pub delay_s: Option<f64>,
    /// Time of the peak, s.
    pub peak_time_s: f64,
    /// The final value `y_ss`.
    pub final_value: f64,
}

/// First time `s` (a normalised response) reaches `level`, interpolated; `None` if it never does.
pub(crate) fn first_crossing(t: &[f64], s: &[f64], level: f64) -> Option<f64> {
    if s.first().is_some_and(|v| *v >= level) {
        return t.first().copied();
    }
    for i in 1..s.len() {
        if s[i] >= level {
            let (a, b) = (s[i - 1], s[i]);
            let f = if b > a { (level - a) / (b - a) } else { 1.0 };
            return Some(t[i - 1] + f * (t[i] - t[i - 1]));
        }
    }
    None
}

/// Step-response figures of `y` sampled at times `t` (seconds from the step instant; only
/// `t ≥ 0` is used), starting from `y0` towards `target`.
pub fn step_metrics(t: &[f64], y: &[f64], y0: f64, target: f64) -> StepMetrics {
    let (t, y): (Vec<f64>, Vec<f64>) = t
        .iter()
        .zip(y)
        .filter(|(t, y)| **t >= 0.0 && y.is_finite())
        .map(|(t, y)| (*t, *y))
        .unzip();
    let n = y.len();
    let tail = (n / 10).max(1).min(n);
    let y_ss = if n == 0 {
        y0
    } else {
        y[n - tail..].iter().sum::<f64>() / tail as f64
    };
    let step = target - y0;
    let sse = (target - y_ss).abs();
    let f = y_ss - y0;
    let none = StepMetrics {
        steady_state_error: sse,
        steady_state_fraction: if step != 0.0 { sse / step.abs() } else { 0.0 },
        rise_time_s: None,
        settling_time_s: None,
        overshoot: 0.0,
        delay_s: None,
        peak_time_s: 0.0,
        final_value: y_ss,
    };
    if n < 2 || f.abs() < 1e-9 {
        return none;
    }
    let s: Vec<f64> = y.iter().map(|v| (v - y0) / f).collect();
    let t10 = first_crossing(&t, &s, 0.1);
    let t90 = first_crossing(&t, &s, 0.9);
    let delay = first_crossing(&t, &s, 0.02);
    let (i_peak, s_peak) =
        s.iter()
            .copied()
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |acc, (i, v)| {
                    if v > acc.1 {
                        (i, v)
                    } else {
                        acc
                    }
                },
            );
    StepMetrics {
        rise_time_s: t10.zip(t90).map(|(a, b)| b - a),
        settling_time_s: settling_time(&t, &s),
        overshoot: (s_peak - 1.0).max(0.0),
        delay_s: delay,
        peak_time_s: t[i_peak],
        ..none
    }
}

/// The 2 % settling time of a normalised response: the last sample outside the band, then
/// interpolated to the band edge; `None` if it is still outside at the end.
fn settling_time(t: &[f64], s: &[f64]) -> Option<f64> {
    let n = s.len();
    let band = 0.02;
    let outside = |v: f64| (v - 1.0).abs() > band;
    match (0..n).rev().find(|&i| outside(s[i])) {
        None => Some(t[0]),
        Some(i) if i + 1 >= n => None,
        Some(i) => {
            let (a, b) = ((s[i] - 1.0).abs(), (s[i + 1] - 1.0).abs());
            let frac = if a > b { (a - band) / (a - b) } else { 1.0 };
            Some(t[i] + frac.clamp(0.0, 1.0) * (t[i + 1] - t[i]))
        }
    }
}

/// The seed report's Table I (hardware, K_p = [1.8, 1.8, 2.5], K_d = [4, 4, 3]); the seed has no
/// x step (x and y are symmetric, so x is compared with y).
pub fn seed_table(axis: Axis) -> SeedRow {
    match axis {
        Axis::X | Axis::Y => SeedRow {
            steady_state: 0.1,
            rise_time_s: 0.4,
            settling_time_s: 1.5,
            overshoot: 0.15,
            delay_s: 0.23,
        },
        Axis::Z => SeedRow {
            steady_state: 0.0,
            rise_time_s: 0.4,
            settling_time_s: 1.5,
            overshoot: 0.1,
            delay_s: 0.0,
        },
    }
}

/// One row of the seed's Table I.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeedRow {
    /// As printed in the seed (unit not given there).
    pub steady_state: f64,
    pub rise_time_s: f64,
    pub settling_time_s: f64,
    pub overshoot: f64,
    pub delay_s: f64,
}
