//! The seed's Lab-1 step-response test (what `quadpilot step` runs): the flight, its figures of
//! merit and its picture. Named for the step *response*: elsewhere "step" is a control tick.
//!
//! The vehicle hovers at rest at a point of an empty world; after a settle time the position
//! reference jumps by a size along one axis (a true step: no feed-forward velocity or
//! acceleration), and the response is recorded for a duration. [`step_metrics`] computes the
//! figures of the seed's Table I, which `quadpilot step` prints beside the seed's own.
//!
//! Definitions (the response `y(t)`, `t` from the step instant, `y0` the reference before the
//! step, `y_ss` the mean of the last 10 % of the window, final change `F = y_ss − y0`):
//! - steady-state error: `|y0 + size − y_ss|` (metres; also as a fraction of the step);
//! - rise time: from the first crossing of `y0 + 0.1 F` to the first of `y0 + 0.9 F`;
//! - settling time: the last time `|y − y_ss|` exceeds `0.02 |F|` (2 % band), from the step;
//! - overshoot: `max(0, (y_peak − y0)/F − 1)`, a fraction;
//! - delay (dead time): the first time the response has moved `0.02 |F|` towards the target.
//!
//! Crossing times are interpolated linearly between samples.
//!
//! Submodules: [`metrics`] (the figures and the seed's table), [`record`] (flying the test and
//! its CSV), [`figure`] (the picture).

pub mod figure;
pub mod metrics;
pub mod record;

pub use figure::StepFigure;
pub use metrics::{seed_table, step_metrics, SeedRow, StepMetrics};
pub use record::{fly_step, write_csv, StepConfig, StepRecord};

use clap::ValueEnum;
use serde::Serialize;

/// The axis a step is applied on (ENU).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }

    pub fn name(self) -> &'static str {
        ["x", "y", "z"][self.index()]
    }
}

/// A time figure as printed in the table and the picture: `0.63 s`, or `not reached`.
pub fn format_time(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.2} s"))
        .unwrap_or_else(|| "not reached".into())
}
