//! Progress bars for long work (batch runs, step tests, report rendering).
//!
//! Drawn on stderr, and only when someone is watching: hidden when stderr is not a terminal
//! (pipes, CI, tests), with `-q`, or when logging is filtered down to errors.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// Whether bars should be drawn at all.
pub fn visible(quiet: bool) -> bool {
    !quiet && std::io::stderr().is_terminal() && tracing::enabled!(tracing::Level::WARN)
}

fn target(quiet: bool) -> ProgressDrawTarget {
    if visible(quiet) {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    }
}

/// A bar over `len` items of work (`runs`, `missions`…), with elapsed time and ETA.
pub fn bar(len: u64, what: &str, quiet: bool) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), target(quiet));
    let style = ProgressStyle::with_template(&format!(
        "{{spinner}} [{{elapsed_precise}}] {{bar:32.cyan/blue}} {{pos}}/{{len}} {what} (eta {{eta}}) {{msg}}"
    ))
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    pb.set_style(style);
    pb
}

/// A bar over a few named steps (its message names the current one).
pub fn steps(len: u64, what: &str, quiet: bool) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), target(quiet));
    let style = ProgressStyle::with_template(&format!(
        "{{spinner}} {what} {{bar:20}} {{pos}}/{{len}} {{msg}}"
    ))
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    pb.set_style(style);
    pb
}

/// A bar over simulated seconds.
pub fn sim_time(total_s: f64, what: &str, quiet: bool) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some((total_s * 100.0).ceil() as u64), target(quiet));
    let style =
        ProgressStyle::with_template(&format!("{{spinner}} {what} {{bar:32.cyan/blue}} {{msg}}"))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
    pb.set_style(style);
    pb
}
