//! `quadpilot plan MISSION.json`: plan only — the path A* finds, the waypoints left after
//! pruning, the trajectory fitted through them and how long each took — as text or one JSON
//! object. Nothing flies. A swarm mission prints each vehicle's deconflicted plan and the
//! planned trajectories' minimum separation ([`crate::swarm`]).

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
    let (mission, cfg) = a.common.load_any(&a.mission)?;
    if mission.is_swarm() {
        return plan_swarm(&mission, &cfg, a.json);
    }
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
        "{}: path {:.2} m through {} waypoints ({} grid cells, {} expanded){}",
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

/// `quadpilot plan SWARM.json`.
fn plan_swarm(
    mission: &crate::mission::Mission,
    cfg: &crate::flight::FlyConfig,
    json: bool,
) -> CliResult {
    let t0 = std::time::Instant::now();
    let plan = crate::swarm::plan_for_flight(mission, cfg)
        .map_err(|e| super::CliError::bad(format!("{}: {e}", mission.source.display())))?;
    let planning_ms = t0.elapsed().as_secs_f64() * 1e3;
    let sep = |x: f64| if x.is_finite() { Some(x) } else { None };
    if json {
        let vehicles: Vec<serde_json::Value> = plan
            .vehicles
            .iter()
            .zip(&mission.vehicles)
            .map(|(p, v)| {
                serde_json::json!({
                    "start": [v.start.x, v.start.y, v.start.z],
                    "goal": [v.goal.x, v.goal.y, v.goal.z],
                    "steps": p.steps.len(),
                    "path_length_m": crate::world::polyline_length(&p.steps),
                    "trajectory_duration_s": p.trajectory.duration(),
                    "trajectory_segments": p.trajectory.segments().len(),
                    "delay_s": p.delay_s,
                    "min_trajectory_clearance_m": p.min_clearance,
                    "waypoints": p.trajectory.waypoints().iter().map(|q| [q.x, q.y, q.z]).collect::<Vec<_>>(),
                })
            })
            .collect();
        let v = serde_json::json!({
            "mission": mission.name,
            "vehicles": vehicles,
            "separation_m": mission.separation_m,
            "min_separation_m": sep(plan.min_separation),
            "planned_separation_m": plan.planned_separation,
            "method": plan.method.name(),
            "reorders": match plan.method { crate::swarm::Method::Prioritized { reorders } => Some(reorders), _ => None },
            "cbs_nodes": match plan.method { crate::swarm::Method::Cbs { nodes } => Some(nodes), _ => None },
            "cell_m": plan.cell,
            "step_s": plan.step_s,
            "profile": cfg.profile_name(),
            "time_scale": plan.time_scale,
            "peak_limit_ratio": plan.peak_ratio,
            "expanded": plan.expanded,
            "delayed_vehicles": plan.delayed,
            "planning_ms": planning_ms,
        });
        outln!("{v}");
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "{}: {} vehicles, {} ({} m cells, {:.2} s steps: {:.2}× the grid's timing for the {} profile, {} states expanded), planning {:.1} ms",
        mission.name,
        plan.vehicles.len(),
        match plan.method {
            crate::swarm::Method::Prioritized { reorders } =>
                format!("prioritised space-time A* after {reorders} reorderings"),
            crate::swarm::Method::Cbs { nodes } => format!("CBS fallback, {nodes} nodes"),
        },
        plan.cell,
        plan.step_s,
        plan.time_scale,
        cfg.profile_name(),
        plan.expanded,
        planning_ms
    );
    for (i, (p, v)) in plan.vehicles.iter().zip(&mission.vehicles).enumerate() {
        outln!(
            "  vehicle {i}: [{:.2}, {:.2}, {:.2}] -> [{:.2}, {:.2}, {:.2}]: {} steps, {:.2} m, trajectory {:.2} s{}, min clearance {:.3} m",
            v.start.x,
            v.start.y,
            v.start.z,
            v.goal.x,
            v.goal.y,
            v.goal.z,
            p.steps.len(),
            crate::world::polyline_length(&p.steps),
            p.trajectory.duration(),
            if p.delay_s > 0.0 {
                format!(" (start delayed {:.2} s)", p.delay_s)
            } else {
                String::new()
            },
            p.min_clearance
        );
    }
    match sep(plan.min_separation) {
        Some(s) => outln!(
            "  minimum separation {:.3} m (required {} m, downwash-aware, every 10 ms)",
            s,
            mission.separation_m
        ),
        None => outln!("  minimum separation: one vehicle"),
    }
    Ok(ExitCode::SUCCESS)
}
