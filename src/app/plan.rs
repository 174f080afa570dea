//! `quadpilot plan MISSION.json`: plan only — the path A* finds, the waypoints left after
//! pruning, the trajectory fitted through them and how long each took — as text or one JSON
//! object. Nothing flies.

use super::{CliResult, CommonArgs};
use crate::flight;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// `quadpilot plan` options.
#[derive(Args, Debug, Clone)]
pub struct PlanArgs {
    pub mission: PathBuf,
    /// Print one JSON object instead of a summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `quadpilot plan`.
pub fn plan(a: &PlanArgs) -> CliResult {
    let (mission, cfg) = a.common.load(&a.mission)?;
    let prep = flight::prepare(&mission, &cfg)?;
    let dense: usize = prep.legs.iter().map(|l| l.dense_path.len()).sum();
    let expanded: usize = prep.legs.iter().map(|l| l.expanded).sum();
    if a.json {
        let v = serde_json::json!({
            "mission": mission.name,
            "path_length_m": prep.path_length(),
            "expected_path_length_m": mission.expected_path_length,
            "dense_points": dense,
            "waypoints": prep.waypoints.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
            "expanded": expanded,
            "grid_dims": prep.legs.first().map(|l| l.grid_dims),
            "planning_ms": prep.planning_ms,
            "trajectory_ms": prep.trajectory_ms,
            "trajectory_duration_s": prep.trajectory.duration(),
            "trajectory_segments": prep.trajectory.segments().len(),
            "min_trajectory_clearance_m": prep.fit.min_clearance,
            "profile": prep.profile,
            "objective": prep.objective.name(),
            "peak_thrust_fraction": prep.peaks.thrust_fraction,
            "peak_tilt_deg": prep.peaks.tilt_deg,
            "peak_body_rate_rad_s": prep.peaks.body_rate_rad_s,
            "peak_speed_m_s": prep.peaks.speed_m_s,
        });
        outln!("{v}");
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "{}: path {:.2} m through {} waypoints ({} A* cells, {} expanded){}",
        mission.name,
        prep.path_length(),
        prep.waypoints.len(),
        dense,
        expanded,
        mission
            .expected_path_length
            .map(|e| format!("; the course expects {e:.2} m"))
            .unwrap_or_default()
    );
    outln!(
        "  trajectory: {} segments, {:.2} s, min clearance {:.3} m",
        prep.trajectory.segments().len(),
        prep.trajectory.duration(),
        prep.fit.min_clearance
    );
    outln!(
        "  profile {}, minimum {}: peak thrust {:.0} % of maximum, tilt {:.1}°, body rate {:.2} rad/s, speed {:.2} m/s",
        prep.profile,
        prep.objective,
        prep.peaks.thrust_fraction * 100.0,
        prep.peaks.tilt_deg,
        prep.peaks.body_rate_rad_s,
        prep.peaks.speed_m_s
    );
    outln!(
        "  planning {:.2} ms, trajectory {:.3} ms",
        prep.planning_ms,
        prep.trajectory_ms
    );
    for p in &prep.waypoints {
        outln!("  [{:.3}, {:.3}, {:.3}]", p.x, p.y, p.z);
    }
    Ok(ExitCode::SUCCESS)
}
