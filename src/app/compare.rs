//! `quadpilot compare MISSION...`: fly every position controller over the same cases and
//! tabulate them side by side (issue 13 item 2).
//!
//! The runs are controller × case, enumerated in a fixed order (case-major, so one case's
//! controllers are neighbours): the seed's x, y and z steps (Table I figures), Crazyswarm's
//! figure-8 at each `--speeds` average (0.76 m/s is their demo) in an empty room, and on each
//! mission (default `missions/maze.json`) the lab and race profiles and, at the lab profile,
//! sweeps of mass (×0.7 … ×1.3), setpoint latency (0 … 40 ms), motor time constant
//! (×0.5 … ×2 of the vehicle file's) and wind (0 … 6 m/s along +x), plus the combined
//! target case (20 ms and ×1.2 mass). A sweep's case is a [`Case`] of `batch --cases`
//! applied over the command line's options; each flight is an ordinary `fly` in process (a
//! step is `step`'s flight), on `--jobs` threads behind a progress bar.
//!
//! It writes into `--out` (default `out/compare`): `compare.csv` (one row per run),
//! `compare.md` (the targets checked, then one table per family with the controllers
//! as columns), `error_vs_speed.png/svg` and `success_vs_mismatch.png/svg`, and `runs.jsonl` /
//! `shard.json` so that `--shard I/N` campaigns combine with `quadpilot merge`. Exit 0 when
//! every run flew (a collision or a missed goal is a result, not a failure of the command), 1 if
//! some run could not fly, 2 on bad input.

use super::batch::{self, Case};
use super::runs::{self, Align, RunRow};
use super::shard::{self, Campaign, Merged, Record, Shard, ShardArgs};
use super::step::{self, StepArgs};
use super::{CliError, CliResult, CommonArgs, SimArgs};
use crate::control::ControllerKind;
use crate::flight::{self, Metrics};
use crate::mission::{self, Mission};
use crate::report::plot::{self, DrawResult, Figure};
use crate::step_response::{seed_table, Axis};
use crate::trajectory::figure8::Figure8;
use clap::Args;
use nalgebra::Vector3;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// The kind of campaign `compare` writes (what `merge` hands back to [`write_merged`]).
pub const KIND: &str = "compare";

/// The mission flown when none is given.
pub const DEFAULT_MISSION: &str = "missions/maze.json";
/// Mass over the nominal, the mass sweep.
pub const MASS_SCALES: [f64; 7] = [0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3];
/// Setpoint-link latency, ms, the latency sweep.
pub const LATENCIES_MS: [f64; 5] = [0.0, 10.0, 20.0, 30.0, 40.0];
/// Motor time constant over the vehicle file's, the motor sweep.
pub const MOTOR_TAU_FACTORS: [f64; 5] = [0.5, 0.75, 1.0, 1.5, 2.0];
/// Constant wind along +x, m/s, the wind sweep.
pub const WINDS_M_S: [f64; 4] = [0.0, 2.0, 4.0, 6.0];
/// The combined target case: this latency (ms) with this mass scale.
pub const TARGET: (f64, f64) = (20.0, 1.2);
/// Step size of the step cases, m (the seed's Lab 1 and `quadpilot step`'s default).
pub const STEP_SIZE: f64 = 0.5;

/// `quadpilot compare` options.
#[derive(Args, Debug, Clone)]
pub struct CompareArgs {
    /// Mission files for the profile and sweep cases (default: missions/maze.json).
    pub missions: Vec<PathBuf>,
    /// The controllers to compare, comma-separated (default: all of se3,pid,mellinger,indi).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub controllers: Option<Vec<ControllerKind>>,
    /// Average speeds of the figure-8 cases, m/s, comma-separated (0.76: Crazyswarm's demo).
    #[arg(long, value_delimiter = ',', value_name = "M/S,...", default_values_t = [0.76, 1.0, 1.5, 2.0])]
    pub speeds: Vec<f64>,
    /// Parallel runs (default: the number of cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// Directory for compare.csv, compare.md, the plots and (for `quadpilot merge`) runs.jsonl
    /// and shard.json.
    #[arg(long, default_value = "out/compare")]
    pub out: PathBuf,
    /// Print the rows as JSON lines instead of the summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub shard: ShardArgs,
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// What one run flies.
#[derive(Debug, Clone)]
pub enum What {
    /// `quadpilot step --axis AXIS --size 0.5` from a hover at 1 m.
    Step(Axis),
    /// The figure-8 at this average speed, m/s.
    Figure8(f64),
    /// A mission at a profile, under a case.
    Mission {
        path: PathBuf,
        profile: &'static str,
        case: Box<Case>,
    },
}

/// A case before its controllers: family, case name, mission name, swept value, what it flies
/// and the label its run keys carry.
type CaseSpec = (&'static str, String, String, Option<f64>, What, String);

/// An extra column of a family's table: its title and its cell.
type Column = (&'static str, fn(&CompareRow) -> String);

/// One run of a comparison.
#[derive(Debug, Clone)]
pub struct Run {
    pub controller: ControllerKind,
    /// `step_x`, `step_y`, `step_z`, `figure8`, `profile`, `mass`, `latency`, `motor_tau`,
    /// `wind`, `target`.
    pub family: &'static str,
    pub case: String,
    /// The mission's name (`-` for steps, `figure8` for the figure-8).
    pub mission: String,
    /// The swept value: step size (m), speed (m/s), mass scale, latency (ms), motor time
    /// constant factor, wind (m/s); none for the profiles and the target case.
    pub parameter: Option<f64>,
    pub what: What,
}

/// The mission files a comparison flies: the given ones, else [`DEFAULT_MISSION`].
fn missions(a: &CompareArgs) -> Vec<PathBuf> {
    if a.missions.is_empty() {
        vec![PathBuf::from(DEFAULT_MISSION)]
    } else {
        a.missions.clone()
    }
}

/// The controllers compared, in the order given (default: every one).
fn controllers(a: &CompareArgs) -> Result<Vec<ControllerKind>, CliError> {
    let list = a
        .controllers
        .clone()
        .unwrap_or_else(|| ControllerKind::ALL.to_vec());
    if list.is_empty() {
        return Err(CliError::bad("--controllers: no controller given"));
    }
    for (i, c) in list.iter().enumerate() {
        if list[..i].contains(c) {
            return Err(CliError::bad(format!("--controllers: {c} is given twice")));
        }
    }
    Ok(list)
}

/// Everything wrong with the options that can be said before anything flies (exit 2).
fn check(a: &CompareArgs) -> Result<(), CliError> {
    if a.common.controller != ControllerKind::default() {
        return Err(CliError::bad(
            "compare flies every controller of --controllers LIST; --controller is not for compare",
        ));
    }
    if a.common.profile.is_some() {
        return Err(CliError::bad(
            "compare flies each case at its own profile (the lab, and the race for the race \
             case); --profile is not for compare",
        ));
    }
    if a.speeds.is_empty() {
        return Err(CliError::bad("--speeds: no speed given"));
    }
    for (i, &v) in a.speeds.iter().enumerate() {
        if !(v.is_finite() && v > 0.0 && v <= 5.0) {
            return Err(CliError::bad(format!(
                "--speeds: {v} is not a speed within (0, 5] m/s"
            )));
        }
        if a.speeds[..i].contains(&v) {
            return Err(CliError::bad(format!("--speeds: {v} is given twice")));
        }
    }
    a.sim.harness(0.01)?;
    let vehicle = super::load_vehicle(a.common.vehicle.as_deref().unwrap_or("crazyflie"))?;
    a.common.simulated(&vehicle)?;
    Ok(())
}

/// The sweep cases of a mission whose vehicle file has motor time constant `tau` s, each with
/// its family, name and swept value.
fn sweeps(tau: f64) -> Vec<(&'static str, Case, Option<f64>)> {
    let mut out = Vec::new();
    for m in MASS_SCALES {
        let case = Case {
            name: format!("mass ×{m:.2}"),
            mass_scale: Some(m),
            ..Case::default()
        };
        out.push(("mass", case, Some(m)));
    }
    for l in LATENCIES_MS {
        let case = Case {
            name: format!("latency {l:.0} ms"),
            latency_ms: Some(l),
            ..Case::default()
        };
        out.push(("latency", case, Some(l)));
    }
    for k in MOTOR_TAU_FACTORS {
        let case = Case {
            name: format!("motor τ ×{k:.2} ({:.0} ms)", k * tau * 1e3),
            motor_lag: Some(k * tau),
            ..Case::default()
        };
        out.push(("motor_tau", case, Some(k)));
    }
    for w in WINDS_M_S {
        let case = Case {
            name: format!("wind {w:.0} m/s"),
            wind: Some([w, 0.0, 0.0]),
            ..Case::default()
        };
        out.push(("wind", case, Some(w)));
    }
    let (l, m) = TARGET;
    let case = Case {
        name: format!("latency {l:.0} ms + mass ×{m:.2}"),
        latency_ms: Some(l),
        mass_scale: Some(m),
        ..Case::default()
    };
    out.push(("target", case, None));
    out
}

/// A comparison's campaign: its runs in their fixed order and the campaign's identity (over
/// the runs, the missions' contents and vehicles, and the options that change a result — not
/// `--jobs`, `--out`, `--json` or `--shard`).
pub fn plan(a: &CompareArgs) -> Result<(Campaign, Vec<Run>), CliError> {
    check(a)?;
    let controllers = controllers(a)?;
    // The cases, each flown by every controller in turn.
    let mut cases: Vec<CaseSpec> = Vec::new();
    let step_vehicle = super::load_vehicle(a.common.vehicle.as_deref().unwrap_or("crazyflie"))?;
    let room = batch::short_hash(format!("{step_vehicle:?}").as_bytes());
    for (family, axis) in [
        ("step_x", Axis::X),
        ("step_y", Axis::Y),
        ("step_z", Axis::Z),
    ] {
        cases.push((
            family,
            format!("{STEP_SIZE} m"),
            "-".into(),
            Some(STEP_SIZE),
            What::Step(axis),
            room.clone(),
        ));
    }
    for &v in &a.speeds {
        cases.push((
            "figure8",
            format!("{v} m/s"),
            "figure8".into(),
            Some(v),
            What::Figure8(v),
            room.clone(),
        ));
    }
    for path in missions(a) {
        // A mission that does not load, plan-check or name a known vehicle is bad input here,
        // before anything flies.
        let (m, cfg) = a.common.load(&path)?;
        let content = format!(
            "{} {}",
            batch::content_hash(&path),
            batch::short_hash(format!("{:?}", cfg.vehicle).as_bytes())
        );
        let mut flights = vec![
            ("profile", named("lab"), "lab", None),
            ("profile", named("race"), "race", None),
        ];
        for (family, case, value) in sweeps(cfg.belief().motor_time_constant) {
            flights.push((family, case, "lab", value));
        }
        for (family, case, profile, value) in flights {
            cases.push((
                family,
                case.name.clone(),
                m.name.clone(),
                value,
                What::Mission {
                    path: path.clone(),
                    profile,
                    case: Box::new(case),
                },
                format!("{} [{content}]", path.display()),
            ));
        }
    }
    let mut runs = Vec::new();
    let mut keys = Vec::new();
    for (family, case, mission, parameter, what, label) in &cases {
        for &controller in &controllers {
            keys.push(format!("{controller} {family} {case:?} {label}"));
            runs.push(Run {
                controller,
                family,
                case: case.clone(),
                mission: mission.clone(),
                parameter: *parameter,
                what: what.clone(),
            });
        }
    }
    let options = format!(
        "{:?}\n{:?}\nspeeds={:?}\nfigure8={:?}",
        a.common,
        a.sim,
        a.speeds,
        Figure8::default()
    );
    Ok((Campaign::new(KIND, &options, keys), runs))
}

/// A case that changes nothing, named.
fn named(name: &str) -> Case {
    Case {
        name: name.into(),
        ..Case::default()
    }
}

/// One row of the comparison (also a row of `compare.csv`: the field names are its columns).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CompareRow {
    pub controller: String,
    pub family: String,
    pub case: String,
    pub mission: String,
    /// The profile a mission was timed with (`-` for steps and the figure-8).
    pub profile: String,
    /// The swept value (see [`Run::parameter`]).
    pub parameter: Option<f64>,
    /// `ok`, `failed` (flew but collided, missed the goal or, a step, never settled) or
    /// `error` (did not fly).
    pub status: String,
    pub reached_goal: Option<bool>,
    pub collided: Option<bool>,
    pub min_clearance_m: Option<f64>,
    pub rms_error_m: Option<f64>,
    pub max_error_m: Option<f64>,
    pub flight_time_s: Option<f64>,
    /// Fraction of control ticks whose command saturated (thrust clamp or tilt limit).
    pub saturated_fraction: Option<f64>,
    /// The reference's peak speed and tilt (how hard the case asks).
    pub peak_speed_m_s: Option<f64>,
    pub peak_tilt_deg: Option<f64>,
    /// The flight's peak tilt.
    pub flown_peak_tilt_deg: Option<f64>,
    /// Table I figures of a step.
    pub rise_time_s: Option<f64>,
    pub settling_time_s: Option<f64>,
    pub overshoot: Option<f64>,
    pub delay_s: Option<f64>,
    pub steady_state_error_m: Option<f64>,
    pub wall_time_s: f64,
    pub error: Option<String>,
}

impl RunRow for CompareRow {
    fn ok(&self) -> bool {
        self.status == "ok"
    }
}

impl CompareRow {
    fn new(run: &Run) -> CompareRow {
        CompareRow {
            controller: run.controller.name().into(),
            family: run.family.into(),
            case: run.case.clone(),
            mission: run.mission.clone(),
            profile: match &run.what {
                What::Mission { profile, .. } => (*profile).into(),
                _ => "-".into(),
            },
            parameter: run.parameter,
            status: "error".into(),
            reached_goal: None,
            collided: None,
            min_clearance_m: None,
            rms_error_m: None,
            max_error_m: None,
            flight_time_s: None,
            saturated_fraction: None,
            peak_speed_m_s: None,
            peak_tilt_deg: None,
            flown_peak_tilt_deg: None,
            rise_time_s: None,
            settling_time_s: None,
            overshoot: None,
            delay_s: None,
            steady_state_error_m: None,
            wall_time_s: 0.0,
            error: None,
        }
    }

    fn flown(&mut self, m: &Metrics) {
        let (status, note) = runs::verdict(m);
        self.status = status;
        self.error = note;
        self.reached_goal = Some(m.reached_goal);
        self.collided = Some(m.collided);
        self.min_clearance_m = Some(m.min_clearance_m);
        self.rms_error_m = Some(m.rms_error_m);
        self.max_error_m = Some(m.max_error_m);
        self.flight_time_s = Some(m.flight_time_s);
        self.saturated_fraction = Some(m.saturated_fraction);
        self.peak_speed_m_s = Some(m.peak_speed_m_s);
        self.peak_tilt_deg = Some(m.peak_tilt_deg);
        self.flown_peak_tilt_deg = Some(m.flown_peak_tilt_deg);
    }

    fn stepped(&mut self, s: &step::Measured) {
        let m = &s.metrics;
        let settled = m.settling_time_s.is_some();
        self.status = if settled { "ok" } else { "failed" }.into();
        if !settled {
            self.error = Some("never settled within 2 %".into());
        }
        self.rise_time_s = m.rise_time_s;
        self.settling_time_s = m.settling_time_s;
        self.overshoot = Some(m.overshoot);
        self.delay_s = m.delay_s;
        self.steady_state_error_m = Some(m.steady_state_error);
        self.saturated_fraction = Some(s.rec.saturated_fraction());
        // Tracking error of the step against its (stepped) reference, for the CSV.
        let (rms, max, n) = crate::flight::metrics::rms_and_max(
            s.rec
                .position
                .iter()
                .zip(&s.rec.reference)
                .map(|(p, r)| (p - r).norm()),
        );
        self.rms_error_m = Some(rms);
        self.max_error_m = (n > 0).then_some(max);
        self.flown_peak_tilt_deg = s.rec.tilt_deg.iter().copied().reduce(f64::max);
    }
}

/// The empty room the figure-8 flies in: its bounds 1.5 m beyond the curve, start and goal its
/// crossing point.
pub fn figure8_mission(f: &Figure8) -> Result<Mission, CliError> {
    let c = f.centre;
    let (hx, hy) = (f.a + 1.5, f.a / 8f64.sqrt() + 1.5);
    let json = serde_json::json!({
        "name": "figure8",
        "description": "An empty room for compare's figure-8 (Crazyswarm's demo).",
        "bounds": {"extents": [c.x - hx, c.x + hx, c.y - hy, c.y + hy, 0.0, c.z + 2.0]},
        "blocks": [],
        "start": [c.x, c.y, c.z],
        "goal": [c.x, c.y, c.z],
    });
    Ok(mission::parse(&json.to_string(), Path::new("figure8"))?)
}

/// Fly the figure-8 at `speed` m/s average as `fly` flies a mission (same realism, latency
/// prediction, stop rule and scoring), its reference the figure-8 instead of a planned path.
fn fly_figure8(speed: f64, common: &CommonArgs, sim: &SimArgs) -> Result<Metrics, CliError> {
    let f = Figure8::default();
    let traj = f
        .trajectory(speed)
        .map_err(|e| CliError::bad(format!("figure-8 at {speed} m/s: {e}")))?;
    let (mission, cfg) = common.configure(figure8_mission(&f)?)?;
    let mut fly = batch::fly_args(Path::new("figure8"), sim.seed, None, common, sim, false);
    runs::fly_reference(&mut fly, &mission, cfg, |m, cfg| {
        Ok(flight::prepare::prepared_reference(m, cfg, traj))
    })
}

/// The `step` a step case flies: from a hover at 1 m, the command line's vehicle and gains.
fn step_args(axis: Axis, common: &CommonArgs, sim: &SimArgs) -> StepArgs {
    StepArgs {
        axis,
        size: STEP_SIZE,
        at: Vector3::new(0.0, 0.0, 1.0),
        settle: 1.0,
        duration: 8.0,
        udp: false,
        out: None,
        json: false,
        vehicle: common.vehicle.clone().unwrap_or_else(|| "crazyflie".into()),
        controller: common.controller,
        gains: common.gains.clone().unwrap_or_else(|| "tuned".into()),
        kp: common.kp,
        kd: common.kd,
        ki: common.ki,
        no_latency_compensation: false,
        sim: sim.clone(),
    }
}

/// Fly one run; every failure becomes a row.
pub fn run_one(run: &Run, a: &CompareArgs) -> CompareRow {
    let wall = Instant::now();
    let mut row = CompareRow::new(run);
    let common = CommonArgs {
        controller: run.controller,
        ..a.common.clone()
    };
    let flown = match &run.what {
        What::Step(axis) => match step::measure(&step_args(*axis, &common, &a.sim), true) {
            Ok(s) => {
                row.stepped(&s);
                Ok(())
            }
            Err(e) => Err(e),
        },
        What::Figure8(speed) => fly_figure8(*speed, &common, &a.sim).map(|m| row.flown(&m)),
        What::Mission {
            path,
            profile,
            case,
        } => {
            let common = CommonArgs {
                profile: Some((*profile).into()),
                ..common
            };
            let mut fly = batch::fly_args(path, a.sim.seed, Some(case), &common, &a.sim, false);
            runs::fly_scored(&mut fly, |_, _| Ok(())).map(|m| row.flown(&m))
        }
    };
    if let Err(e) = flown {
        row.error = Some(runs::error_note(&e));
    }
    row.wall_time_s = wall.elapsed().as_secs_f64();
    row
}

/// Fly `shard`'s share of `a`'s comparison on `--jobs` threads: its runs, in index order.
pub fn run_shard(
    a: &CompareArgs,
    shard: Shard,
    quiet: bool,
) -> Result<(Campaign, Vec<Record<CompareRow>>), CliError> {
    let (campaign, plan) = plan(a)?;
    let records = campaign.fly_shard(
        shard,
        a.jobs,
        quiet,
        |i| run_one(&plan[i], a),
        |r| format!("{} {} {}: {}", r.controller, r.family, r.case, r.status),
    )?;
    Ok((campaign, records))
}

// ---------------------------------------------------------------------------------------------
// The targets
// ---------------------------------------------------------------------------------------------

/// One of the targets, checked on the rows: whether it holds and the figures that say
/// so (`None`: the rows do not contain the runs it needs, e.g. a shard).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Target {
    pub target: String,
    pub met: Option<bool>,
    pub evidence: String,
}

/// The controllers of `rows`, in their first-appearance order.
fn controller_names(rows: &[CompareRow]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in rows {
        if !out.contains(&r.controller) {
            out.push(r.controller.clone());
        }
    }
    out
}

fn cm(v: Option<f64>) -> String {
    runs::number(v, 100.0, 2)
}

/// The three targets: every controller flies every mission's nominal lab case clean at
/// RMS ≤ 2 cm; the best controller stays ≤ 3 cm RMS in the target case (20 ms, ×1.2 mass) on
/// every mission; at least two controllers succeed on every mass case within ±20 %.
pub fn targets(rows: &[CompareRow]) -> Vec<Target> {
    let names = controller_names(rows);
    let of = |family: &str, case: Option<&str>| -> Vec<&CompareRow> {
        rows.iter()
            .filter(|r| r.family == family && case.is_none_or(|c| r.case == c))
            .collect()
    };
    let mut out = Vec::new();

    let nominal = of("profile", Some("lab"));
    let mut parts = Vec::new();
    let mut all = !nominal.is_empty();
    for n in &names {
        let mine: Vec<&&CompareRow> = nominal.iter().filter(|r| &r.controller == n).collect();
        let worst = mine
            .iter()
            .filter_map(|r| r.rms_error_m)
            .fold(None, |a: Option<f64>, e| Some(a.map_or(e, |a| a.max(e))));
        let clean = !mine.is_empty()
            && mine
                .iter()
                .all(|r| r.ok() && r.rms_error_m.is_some_and(|e| e <= 0.02));
        all &= clean;
        parts.push(format!(
            "{n} {} cm{}",
            cm(worst),
            if clean { "" } else { " ✗" }
        ));
    }
    out.push(Target {
        target: "every controller flies the nominal mission(s) (lab profile) clean at RMS ≤ 2 cm"
            .into(),
        met: (!nominal.is_empty()).then_some(all),
        evidence: format!("worst RMS per controller: {}", parts.join(", ")),
    });

    let target = of("target", None);
    let mut best: Option<(String, f64)> = None;
    let mut parts = Vec::new();
    for n in &names {
        let mine: Vec<&&CompareRow> = target.iter().filter(|r| &r.controller == n).collect();
        let worst = if !mine.is_empty() && mine.iter().all(|r| r.ok()) {
            mine.iter()
                .filter_map(|r| r.rms_error_m)
                .fold(None, |a: Option<f64>, e| Some(a.map_or(e, |a| a.max(e))))
        } else {
            None
        };
        parts.push(format!(
            "{n} {}",
            worst.map_or("failed".into(), |w| format!("{:.2} cm", w * 100.0))
        ));
        if let Some(w) = worst {
            if best.as_ref().is_none_or(|b| w < b.1) {
                best = Some((n.clone(), w));
            }
        }
    }
    let (l, m) = TARGET;
    out.push(Target {
        target: format!(
            "the best controller stays ≤ 3 cm RMS with {l:.0} ms latency and +{:.0} % mass",
            (m - 1.0) * 100.0
        ),
        met: (!target.is_empty()).then(|| best.as_ref().is_some_and(|b| b.1 <= 0.03)),
        evidence: format!(
            "best {}; {}",
            best.as_ref()
                .map_or("none flew it clean".into(), |b| format!(
                    "{} {:.2} cm",
                    b.0,
                    b.1 * 100.0
                )),
            parts.join(", ")
        ),
    });

    let within: Vec<&CompareRow> = of("mass", None)
        .into_iter()
        .filter(|r| r.parameter.is_some_and(|p| (p - 1.0).abs() <= 0.2 + 1e-9))
        .collect();
    let mut perfect = 0;
    let mut parts = Vec::new();
    for n in &names {
        let mine: Vec<&&CompareRow> = within.iter().filter(|r| &r.controller == n).collect();
        let ok = mine.iter().filter(|r| r.ok()).count();
        if !mine.is_empty() && ok == mine.len() {
            perfect += 1;
        }
        parts.push(format!("{n} {ok}/{}", mine.len()));
    }
    out.push(Target {
        target: "100 % success within ±20 % mass for at least two controllers".into(),
        met: (!within.is_empty()).then_some(perfect >= 2),
        evidence: format!(
            "{perfect} controller(s) at 100 %: {} (mass ×0.8 … ×1.2)",
            parts.join(", ")
        ),
    });
    out
}

// ---------------------------------------------------------------------------------------------
// Tables
// ---------------------------------------------------------------------------------------------

/// A flight's cell: its RMS error (cm), marked when it did not succeed.
fn flight_cell(r: &CompareRow) -> String {
    match r.status.as_str() {
        "ok" => cm(r.rms_error_m),
        "error" => "error".into(),
        _ => {
            let why = if r.collided == Some(true) {
                "collided".to_string()
            } else {
                r.error.clone().unwrap_or_else(|| "failed".into())
            };
            format!("{} ✗ {why}", cm(r.rms_error_m))
        }
    }
}

/// The rows of one family, grouped by (mission, case) in first-appearance order, each group's
/// row per controller.
fn grouped<'a>(
    rows: &'a [CompareRow],
    family: &str,
) -> Vec<((String, String), Vec<&'a CompareRow>)> {
    let mut out: Vec<((String, String), Vec<&CompareRow>)> = Vec::new();
    for r in rows.iter().filter(|r| r.family == family) {
        let key = (r.mission.clone(), r.case.clone());
        match out.iter_mut().find(|g| g.0 == key) {
            Some(g) => g.1.push(r),
            None => out.push((key, vec![r])),
        }
    }
    out
}

fn md_row(cells: &[String]) -> String {
    let c: Vec<String> = cells.iter().map(|c| c.replace('|', "\\|")).collect();
    format!("| {} |\n", c.join(" | "))
}

fn md_head(titles: &[String], left: usize) -> String {
    let rule: Vec<&str> = (0..titles.len())
        .map(|i| if i < left { "---" } else { "---:" })
        .collect();
    format!("{}|{}|\n", md_row(titles), rule.join("|"))
}

/// The step figures (Table I) per axis, controllers as columns, the seed's hardware row beside.
fn steps_markdown(rows: &[CompareRow], names: &[String]) -> String {
    let mut titles = vec!["step".to_string(), "figure".to_string()];
    titles.extend(names.iter().cloned());
    titles.push("seed Table I (hardware)".into());
    let mut out = md_head(&titles, 2);
    let time = |v: Option<f64>| v.map_or("–".into(), |t| format!("{t:.2} s"));
    for (family, axis) in [
        ("step_x", Axis::X),
        ("step_y", Axis::Y),
        ("step_z", Axis::Z),
    ] {
        let mine: Vec<&CompareRow> = rows.iter().filter(|r| r.family == family).collect();
        if mine.is_empty() {
            continue;
        }
        let seed = seed_table(axis);
        type Figure = (&'static str, fn(&CompareRow) -> String, String);
        let figures: [Figure; 5] = [
            (
                "rise time (10–90 %)",
                |r| time_cell(r.rise_time_s),
                time(Some(seed.rise_time_s)),
            ),
            (
                "settling time (2 %)",
                |r| time_cell(r.settling_time_s),
                time(Some(seed.settling_time_s)),
            ),
            (
                "overshoot",
                |r| {
                    r.overshoot
                        .map_or("–".into(), |o| format!("{:.1} %", o * 100.0))
                },
                format!("{:.0} %", seed.overshoot * 100.0),
            ),
            (
                "delay (to 2 %)",
                |r| time_cell(r.delay_s),
                time(Some(seed.delay_s)),
            ),
            (
                "steady-state error",
                |r| {
                    r.steady_state_error_m
                        .map_or("–".into(), |e| format!("{:.1} mm", e * 1e3))
                },
                format!("{}", seed.steady_state),
            ),
        ];
        for (name, cell, seed_cell) in figures {
            let mut cells = vec![format!("{} {STEP_SIZE} m", &family[5..]), name.to_string()];
            for n in names {
                cells.push(
                    mine.iter()
                        .find(|r| &r.controller == n)
                        .map_or("–".into(), |r| {
                            if r.status == "error" {
                                "error".into()
                            } else {
                                cell(r)
                            }
                        }),
                );
            }
            cells.push(seed_cell);
            out.push_str(&md_row(&cells));
        }
    }
    out
}

fn time_cell(v: Option<f64>) -> String {
    v.map_or("–".into(), |t| format!("{t:.2} s"))
}

/// A flight family's table: one line per (mission, case), the controllers' cells as columns;
/// `extra` adds columns after the case (the reference's demands).
fn family_markdown(
    rows: &[CompareRow],
    family: &str,
    names: &[String],
    extra: &[Column],
) -> String {
    let mut titles = vec!["mission".to_string(), "case".to_string()];
    titles.extend(extra.iter().map(|e| e.0.to_string()));
    titles.extend(names.iter().map(|n| format!("{n} RMS (cm)")));
    let mut out = md_head(&titles, 2);
    for ((mission, case), group) in grouped(rows, family) {
        let mut cells = vec![mission, case];
        for (_, f) in extra {
            cells.push(group.first().map_or("–".into(), |r| f(r)));
        }
        for n in names {
            cells.push(
                group
                    .iter()
                    .find(|r| &r.controller == n)
                    .map_or("–".into(), |r| flight_cell(r)),
            );
        }
        out.push_str(&md_row(&cells));
    }
    out
}

/// Success per controller over each sweep family, with 95 % Wilson intervals.
fn success_markdown(rows: &[CompareRow], names: &[String]) -> String {
    let mut titles = vec!["family".to_string()];
    titles.extend(names.iter().cloned());
    let mut out = md_head(&titles, 1);
    for family in ["profile", "mass", "latency", "motor_tau", "wind", "target"] {
        let mine: Vec<&CompareRow> = rows.iter().filter(|r| r.family == family).collect();
        if mine.is_empty() {
            continue;
        }
        let mut cells = vec![family.to_string()];
        for n in names {
            let of: Vec<&&CompareRow> = mine.iter().filter(|r| &r.controller == n).collect();
            let ok = of.iter().filter(|r| r.ok()).count();
            cells.push(format!("{ok}/{} {}", of.len(), shard::rate(ok, of.len())));
        }
        out.push_str(&md_row(&cells));
    }
    out
}

/// `compare.md`: the campaign, the targets, then a table per family.
pub fn markdown(rows: &[CompareRow], campaign: &Campaign, shard: Shard) -> String {
    let names = controller_names(rows);
    let mut out = String::from("# quadpilot compare\n\n");
    if shard == Shard::WHOLE {
        out.push_str(&format!(
            "Campaign `{}` ({} runs).\n\n",
            campaign.short_id(),
            campaign.keys.len()
        ));
    } else {
        out.push_str(&format!(
            "Shard {shard} of campaign `{}` ({} of its {} runs; `quadpilot merge` puts the \
             shards together).\n\n",
            campaign.short_id(),
            rows.len(),
            campaign.keys.len()
        ));
    }
    out.push_str("## Targets (issue 13)\n\n");
    for t in targets(rows) {
        let verdict = match t.met {
            Some(true) => "**met**",
            Some(false) => "**NOT met**",
            None => "not flown here",
        };
        out.push_str(&format!("- {}: {verdict} — {}\n", t.target, t.evidence));
    }
    out.push_str(
        "\nCells are RMS tracking error (cm) over the reference's duration; ✗ marks a run that \
         collided or missed the goal.\n",
    );
    let pct = |v: Option<f64>| v.map_or("–".into(), |p| format!("{:.1} %", p * 100.0));
    let sections: [(&str, &str, Vec<Column>); 7] = [
        (
            "figure8",
            "Figure-8 (3.6 m × 1.27 m lemniscate, two laps, from and to rest), by average speed",
            vec![
                ("reference peak speed (m/s)", |r| {
                    runs::number(r.peak_speed_m_s, 1.0, 2)
                }),
                ("reference peak tilt (°)", |r| {
                    runs::number(r.peak_tilt_deg, 1.0, 1)
                }),
            ],
        ),
        (
            "profile",
            "Missions at the lab and race profiles",
            vec![
                ("reference peak speed (m/s)", |r| {
                    runs::number(r.peak_speed_m_s, 1.0, 2)
                }),
                ("flight (s)", |r| runs::number(r.flight_time_s, 1.0, 2)),
            ],
        ),
        (
            "mass",
            "Mass mismatch (the controller believes the vehicle file's mass)",
            vec![],
        ),
        (
            "latency",
            "Setpoint latency (predicted over, as `fly` does)",
            vec![],
        ),
        (
            "motor_tau",
            "Motor time constant (the controller believes the vehicle file's)",
            vec![],
        ),
        ("wind", "Constant wind along +x", vec![]),
        ("target", "The issue's target case", vec![]),
    ];
    if rows.iter().any(|r| r.family.starts_with("step_")) {
        out.push_str("\n## Steps (Table I figures)\n\n");
        out.push_str(&steps_markdown(rows, &names));
    }
    for (family, title, extra) in sections {
        if rows.iter().any(|r| r.family == family) {
            out.push_str(&format!("\n## {title}\n\n"));
            out.push_str(&family_markdown(rows, family, &names, &extra));
        }
    }
    let saturated: Vec<&CompareRow> = rows
        .iter()
        .filter(|r| r.saturated_fraction.is_some_and(|s| s > 0.0))
        .collect();
    if !saturated.is_empty() {
        out.push_str("\nRuns whose command saturated (thrust clamp or tilt limit) on some ticks: ");
        let list: Vec<String> = saturated
            .iter()
            .map(|r| {
                format!(
                    "{} {} {} {}",
                    r.controller,
                    r.family,
                    r.case,
                    pct(r.saturated_fraction)
                )
            })
            .collect();
        out.push_str(&list.join("; "));
        out.push_str(".\n");
    }
    out.push_str(
        "\n## Success (reached the goal without collision), with 95 % Wilson intervals\n\n",
    );
    out.push_str(&success_markdown(rows, &names));
    out
}

/// The terminal summary: the targets, then the nominal and race missions per controller.
fn text_summary(rows: &[CompareRow]) -> String {
    let names = controller_names(rows);
    let mut out = String::new();
    for t in targets(rows) {
        let verdict = match t.met {
            Some(true) => "met",
            Some(false) => "NOT MET",
            None => "not flown",
        };
        out.push_str(&format!("{verdict:>9}  {} — {}\n", t.target, t.evidence));
    }
    let mut titles = vec!["family".to_string(), "mission".into(), "case".into()];
    titles.extend(names.iter().map(|n| format!("{n} RMS (cm)")));
    let mut body: Vec<Vec<String>> = Vec::new();
    for family in ["figure8", "profile", "target"] {
        for ((mission, case), group) in grouped(rows, family) {
            let mut cells = vec![family.to_string(), mission, case];
            for n in &names {
                cells.push(
                    group
                        .iter()
                        .find(|r| &r.controller == n)
                        .map_or("–".into(), |r| flight_cell(r)),
                );
            }
            body.push(cells);
        }
    }
    if !body.is_empty() {
        // `aligned` takes arrays; pad to a fixed width of 3 + 8 controller columns.
        const W: usize = 11;
        let fix = |v: &[String]| -> [String; W] {
            std::array::from_fn(|i| v.get(i).cloned().unwrap_or_default())
        };
        let t = fix(&titles);
        let titles: [&str; W] = std::array::from_fn(|i| t[i].as_str());
        let body: Vec<[String; W]> = body.iter().map(|b| fix(b)).collect();
        out.push('\n');
        out.push_str(&runs::aligned(titles, &body, |i| {
            if i < 3 {
                Align::Left
            } else {
                Align::Right
            }
        }));
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Plots
// ---------------------------------------------------------------------------------------------

const COLORS: [RGBColor; 6] = [
    plot::BLUE,
    plot::ORANGE,
    plot::GREEN,
    plot::PURPLE,
    plot::RED,
    plot::GREY,
];

/// Tracking error of the figure-8 against its average speed, one line per controller (RMS
/// solid, max dashed).
pub struct ErrorVsSpeed<'a> {
    pub rows: &'a [CompareRow],
}

impl Figure for ErrorVsSpeed<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 650)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let root = root.titled(
            "figure-8 tracking error vs average speed",
            plot::title_font(),
        )?;
        let pts: Vec<&CompareRow> = self
            .rows
            .iter()
            .filter(|r| r.family == "figure8" && r.rms_error_m.is_some())
            .collect();
        let x = plot::padded_range(pts.iter().filter_map(|r| r.parameter), 0.05, 0.5);
        // Log scale: the controllers differ by orders of magnitude at the fast end.
        let errors = || {
            pts.iter()
                .flat_map(|r| [r.rms_error_m, r.max_error_m])
                .flatten()
                .map(|e| e * 100.0)
                .filter(|e| *e > 0.0)
        };
        let lo = errors().fold(f64::INFINITY, f64::min).min(1.0) / 1.5;
        let hi = errors().fold(0.0, f64::max).max(lo * 10.0) * 1.5;
        let mut chart = ChartBuilder::on(&root)
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(x, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("average speed (m/s)")
            .y_desc("tracking error (cm, log scale): RMS solid, max dashed")
            .y_label_formatter(&|v: &f64| {
                if *v >= 1.0 {
                    format!("{v:.0}")
                } else {
                    format!("{v:.2}")
                }
            })
            .label_style(plot::label_font())
            .axis_desc_style(plot::label_font())
            .light_line_style(plot::GREY.mix(0.08))
            .draw()?;
        for (i, n) in controller_names(self.rows).iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            let mut mine: Vec<&&CompareRow> = pts.iter().filter(|r| &r.controller == n).collect();
            mine.sort_by(|a, b| {
                let key = |r: &CompareRow| r.parameter.unwrap_or(f64::NEG_INFINITY);
                key(a).total_cmp(&key(b))
            });
            let rms: Vec<(f64, f64)> = mine
                .iter()
                .filter_map(|r| Some((r.parameter?, r.rms_error_m? * 100.0)))
                .collect();
            let max: Vec<(f64, f64)> = mine
                .iter()
                .filter_map(|r| Some((r.parameter?, r.max_error_m? * 100.0)))
                .collect();
            chart
                .draw_series(LineSeries::new(rms.iter().copied(), color.stroke_width(2)))?
                .label(n.clone())
                .legend(plot::legend_line(color.stroke_width(3)));
            chart.draw_series(rms.iter().map(|p| Circle::new(*p, 4, color.filled())))?;
            chart.draw_series(DashedLineSeries::new(max, 6, 4, color.stroke_width(1)))?;
        }
        plot::legend(&mut chart, SeriesLabelPosition::UpperLeft)
    }
}

/// Success (over the missions) and RMS error against each mismatch, one line per controller.
pub struct SuccessVsMismatch<'a> {
    pub rows: &'a [CompareRow],
}

const MISMATCH: [(&str, &str); 4] = [
    ("mass", "mass scale (× nominal)"),
    ("latency", "setpoint latency (ms)"),
    ("motor_tau", "motor time constant (× nominal)"),
    ("wind", "wind (m/s)"),
];

impl SuccessVsMismatch<'_> {
    fn panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        family: &str,
        x_desc: &str,
        success: bool,
    ) -> DrawResult<DB> {
        let mine: Vec<&CompareRow> = self.rows.iter().filter(|r| r.family == family).collect();
        let x = plot::padded_range(mine.iter().filter_map(|r| r.parameter), 0.05, 0.1);
        let y = if success {
            0.0..105.0
        } else {
            let hi = plot::padded_range(
                mine.iter().filter_map(|r| r.rms_error_m).map(|e| e * 100.0),
                0.1,
                0.5,
            );
            0.0..hi.end
        };
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(x, y)?;
        plot::mesh(
            &mut chart,
            x_desc,
            if success {
                "success (%)"
            } else {
                "RMS error (cm)"
            },
        )?;
        let mut values: Vec<f64> = mine.iter().filter_map(|r| r.parameter).collect();
        values.sort_by(f64::total_cmp);
        values.dedup();
        for (i, n) in controller_names(self.rows).iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            let pts: Vec<(f64, f64)> = values
                .iter()
                .filter_map(|&v| {
                    let at: Vec<&&CompareRow> = mine
                        .iter()
                        .filter(|r| &r.controller == n && r.parameter == Some(v))
                        .collect();
                    if at.is_empty() {
                        return None;
                    }
                    let y = if success {
                        100.0 * at.iter().filter(|r| r.ok()).count() as f64 / at.len() as f64
                    } else {
                        let e: Vec<f64> = at.iter().filter_map(|r| r.rms_error_m).collect();
                        if e.is_empty() {
                            return None;
                        }
                        100.0 * e.iter().sum::<f64>() / e.len() as f64
                    };
                    Some((v, y))
                })
                .collect();
            plot::labelled_line(
                &mut chart,
                pts.iter().copied(),
                color.stroke_width(2),
                n.clone(),
                color.stroke_width(3),
            )?;
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, 3, color.filled())))?;
        }
        if !success {
            plot::legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    }
}

impl Figure for SuccessVsMismatch<'_> {
    fn size(&self) -> (u32, u32) {
        (1600, 800)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let root = root.titled(
            "success (top; over the missions) and RMS error (bottom; mean over the missions) vs mismatch",
            plot::title_font(),
        )?;
        let panels = root.split_evenly((2, 4));
        for (i, (family, desc)) in MISMATCH.iter().enumerate() {
            self.panel(&panels[i], family, desc, true)?;
            self.panel(&panels[4 + i], family, desc, false)?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// The command
// ---------------------------------------------------------------------------------------------

/// Write a comparison's (or a shard's) files into `out` — `runs.jsonl` and `shard.json`, then
/// `compare.csv`, `compare.md` and the plots of `records`, which are in index order — and print
/// the summary. The one ending of `compare` and of `merge`, so that both write the same files.
fn finish(
    out: &Path,
    campaign: &Campaign,
    shard: Shard,
    records: &[Record<CompareRow>],
    json: bool,
    how: String,
) -> CliResult {
    shard::write_shard(out, campaign, shard, records)?;
    let rows: Vec<CompareRow> = records.iter().map(|r| r.row.clone()).collect();
    runs::write_tables(out, "compare", &rows, markdown(&rows, campaign, shard))?;
    if rows.iter().any(|r| r.family == "figure8") {
        plot::render(out, "error_vs_speed", &ErrorVsSpeed { rows: &rows })
            .map_err(CliError::Failed)?;
    }
    if rows
        .iter()
        .any(|r| MISMATCH.iter().any(|m| m.0 == r.family))
    {
        plot::render(
            out,
            "success_vs_mismatch",
            &SuccessVsMismatch { rows: &rows },
        )
        .map_err(CliError::Failed)?;
    }
    let errors = rows.iter().filter(|r| r.status == "error").count();
    if json {
        for r in &rows {
            outln!("{}", serde_json::to_string(r).expect("rows serialise"));
        }
    } else {
        out!("{}", text_summary(&rows));
        let ok = rows.iter().filter(|r| r.ok()).count();
        outln!(
            "{ok}/{} runs ok ({} did not fly){how}; compare.csv, compare.md, error_vs_speed and \
             success_vs_mismatch (.png/.svg) in {}",
            rows.len(),
            errors,
            out.display()
        );
    }
    Ok(if errors == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// `quadpilot compare`.
pub fn run(a: &CompareArgs, quiet: bool) -> CliResult {
    let shard = a.shard.resolve()?;
    let wall = Instant::now();
    let (campaign, records) = run_shard(a, shard, quiet)?;
    let how = shard::how_flown(shard, wall);
    finish(&a.out, &campaign, shard, &records, a.json, how)
}

/// The end of `quadpilot merge` for compare shards: the files an unsharded comparison writes.
pub fn write_merged(m: Merged, out: &Path, json: bool) -> CliResult {
    let (campaign, records, how) = m.typed::<CompareRow>("compare")?;
    finish(out, &campaign, Shard::WHOLE, &records, json, how)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(
        controller: &str,
        family: &str,
        case: &str,
        p: Option<f64>,
        rms: f64,
        ok: bool,
    ) -> CompareRow {
        let run = Run {
            controller: controller.parse().unwrap(),
            family: match family {
                "profile" => "profile",
                "mass" => "mass",
                _ => "target",
            },
            case: case.into(),
            mission: "maze".into(),
            parameter: p,
            what: What::Figure8(1.0),
        };
        let mut r = CompareRow::new(&run);
        r.status = if ok { "ok" } else { "failed" }.into();
        r.rms_error_m = Some(rms);
        r.collided = Some(!ok);
        r
    }

    #[test]
    fn the_targets_are_judged_on_the_rows() {
        let mut rows = vec![
            row("se3", "profile", "lab", None, 0.005, true),
            row("pid", "profile", "lab", None, 0.019, true),
            row("se3", "target", "t", None, 0.031, true),
            row("pid", "target", "t", None, 0.029, true),
        ];
        for m in MASS_SCALES {
            rows.push(row("se3", "mass", "m", Some(m), 0.01, true));
            // pid fails only outside ±20 %.
            rows.push(row(
                "pid",
                "mass",
                "m",
                Some(m),
                0.01,
                (m - 1.0).abs() < 0.25,
            ));
        }
        let t = targets(&rows);
        assert_eq!(
            t.iter().map(|t| t.met).collect::<Vec<_>>(),
            [Some(true); 3],
            "{t:?}"
        );
        assert!(
            t[1].evidence.starts_with("best pid 2.90 cm"),
            "{}",
            t[1].evidence
        );
        assert!(
            t[2].evidence.contains("se3 5/5, pid 5/5"),
            "{}",
            t[2].evidence
        );
        // One nominal over 2 cm, the best over 3 cm, one controller failing at ×0.8.
        rows[1].rms_error_m = Some(0.021);
        rows[3].rms_error_m = Some(0.0301);
        let at_08 = rows
            .iter()
            .position(|r| r.controller == "pid" && r.parameter == Some(0.8))
            .unwrap();
        rows[at_08].status = "failed".into();
        let t = targets(&rows);
        assert_eq!(
            t.iter().map(|t| t.met).collect::<Vec<_>>(),
            [Some(false); 3],
            "{t:?}"
        );
        assert!(t[0].evidence.contains("pid 2.10 cm ✗"), "{}", t[0].evidence);
        // A shard without the runs a target needs says so rather than judging.
        assert!(targets(&rows[..2]).iter().skip(1).all(|t| t.met.is_none()));
    }

    #[test]
    fn every_controller_flies_every_case_in_a_fixed_order() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            a: CompareArgs,
        }
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let maze = root.join("missions/maze.json");
        let cli = Cli::parse_from([
            "compare",
            maze.to_str().unwrap(),
            "--controllers",
            "pid,indi",
        ]);
        let (c, runs) = plan(&cli.a).unwrap();
        let per = 3
            + 4
            + 2
            + MASS_SCALES.len()
            + LATENCIES_MS.len()
            + MOTOR_TAU_FACTORS.len()
            + WINDS_M_S.len()
            + 1;
        assert_eq!(runs.len(), 2 * per);
        assert_eq!(c.keys.len(), runs.len());
        assert!(runs
            .chunks(2)
            .all(|p| p[0].controller == ControllerKind::Pid
                && p[1].controller == ControllerKind::Indi
                && p[0].case == p[1].case));
        // The motor sweep scales the vehicle file's 60 ms.
        let taus: Vec<f64> = runs
            .iter()
            .filter_map(|r| match &r.what {
                What::Mission { case, .. } => case.motor_lag,
                _ => None,
            })
            .collect();
        assert_eq!(taus.len(), 2 * MOTOR_TAU_FACTORS.len());
        assert!((taus[0] - 0.03).abs() < 1e-12 && (taus[taus.len() - 1] - 0.12).abs() < 1e-12);
        // The same options name the same campaign; another speed list another one.
        assert_eq!(plan(&cli.a).unwrap().0.id, c.id);
        let other = Cli::parse_from([
            "compare",
            maze.to_str().unwrap(),
            "--controllers",
            "pid,indi",
            "--speeds",
            "1",
        ]);
        assert_ne!(plan(&other.a).unwrap().0.id, c.id);
    }

    #[test]
    fn the_figure8_room_holds_the_curve() {
        let f = Figure8::default();
        let m = figure8_mission(&f).unwrap();
        assert_eq!(m.name, "figure8");
        assert_eq!(m.start, f.centre);
        assert_eq!(m.goal, f.centre);
        let t = f.trajectory(2.0).unwrap();
        let world = m.truth_world();
        let c = (0..=1000)
            .map(|k| world.clearance(&t.position(t.duration() * k as f64 / 1000.0)))
            .fold(f64::INFINITY, f64::min);
        assert!(c > 0.9, "{c}");
    }
}
