//! `quadpilot batch`: fly many missions (× noise seeds) in parallel and tabulate them.
//!
//! Each run is an ordinary `fly` (in-process by default; `--udp` flies each over MAVLink on its
//! own loopback SITL) on a rayon pool of `--jobs` threads (default: every core). A mission that
//! does not load or plan is a row with its error, never the end of the batch. The table goes to
//! stdout and to `batch.csv` and `batch.md` in `--out` (default `out/batch`). Exit 1 if any run
//! failed (error, collision, or goal not reached).
//!
//! All of it is command: a run is `fly` with these options, and the rows are this command's
//! output format, so it lives with the commands rather than as a library module.

use super::runs::{self, number, Align, RunRow};
use super::{CliError, CliResult, CommonArgs, FlyArgs, SimArgs};
use crate::flight::Metrics;
use clap::Args;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `quadpilot batch` options.
#[derive(Args, Debug, Clone)]
pub struct BatchArgs {
    /// Mission files.
    #[arg(required_unless_present = "random_forests")]
    pub missions: Vec<PathBuf>,
    /// Also fly N seeded random forests (seeds --seed … --seed + N − 1; issue 12's unknown-map
    /// batch, with --unknown-map): their mission files are written to OUT/forests/ first, each
    /// with its known-map plan length as `expected_path_length`.
    #[arg(long, value_name = "N")]
    pub random_forests: Option<u64>,
    /// Fly each mission with this many seeds (seed, seed+1, …). Seeds change a flight only with
    /// noise or faults (e.g. --mocap-noise-mm 1).
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Parallel runs (default: the number of cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// Directory for batch.csv and batch.md.
    #[arg(long, default_value = "out/batch")]
    pub out: PathBuf,
    /// Fly each run over MAVLink UDP on its own loopback SITL instead of in-process.
    #[arg(long)]
    pub udp: bool,
    /// Print the table as JSON lines instead.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// One row of the batch table (also a row of `batch.csv`: the field names are its columns).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BatchRow {
    pub mission: String,
    pub file: String,
    pub seed: u64,
    /// `ok`, `failed` (flew but collided or missed the goal) or `error` (did not fly).
    pub status: String,
    pub reached_goal: Option<bool>,
    pub collided: Option<bool>,
    pub min_clearance_m: Option<f64>,
    pub rms_error_m: Option<f64>,
    pub max_error_m: Option<f64>,
    pub flight_time_s: Option<f64>,
    pub planning_ms: Option<f64>,
    pub flown_path_m: Option<f64>,
    /// Flown path over the mission's `expected_path_length` (for a random forest: its
    /// known-map plan length), when the file gives one.
    pub path_ratio: Option<f64>,
    pub wall_time_s: f64,
    pub error: Option<String>,
}

impl BatchRow {
    pub fn ok(&self) -> bool {
        self.status == "ok"
    }

    /// The row of a run that did not fly (yet): every figure empty.
    fn error(path: &Path, seed: u64) -> Self {
        BatchRow {
            mission: mission_name(path),
            file: path.display().to_string(),
            seed,
            status: "error".into(),
            reached_goal: None,
            collided: None,
            min_clearance_m: None,
            rms_error_m: None,
            max_error_m: None,
            flight_time_s: None,
            planning_ms: None,
            flown_path_m: None,
            path_ratio: None,
            wall_time_s: 0.0,
            error: None,
        }
    }

    /// Fill in a flown run's figures.
    fn flown(&mut self, m: &Metrics) {
        self.mission = m.mission.clone();
        let (status, note) = runs::verdict(m);
        self.status = status;
        self.reached_goal = Some(m.reached_goal);
        self.collided = Some(m.collided);
        self.min_clearance_m = Some(m.min_clearance_m);
        self.rms_error_m = Some(m.rms_error_m);
        self.max_error_m = Some(m.max_error_m);
        self.flight_time_s = Some(m.flight_time_s);
        self.planning_ms = Some(m.planning_ms);
        self.flown_path_m = Some(m.flown_path_m);
        if note.is_some() {
            self.error = note;
        }
    }
}

impl RunRow for BatchRow {
    fn ok(&self) -> bool {
        BatchRow::ok(self)
    }
}

fn mission_name(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// Fly one mission with one seed; every failure becomes a row.
pub fn run_one(path: &Path, seed: u64, a: &BatchArgs) -> BatchRow {
    let wall = Instant::now();
    let mut fly = FlyArgs {
        mission: path.to_path_buf(),
        json: false,
        out: None,
        realtime: false,
        in_process: !a.udp,
        sitl: None,
        no_latency_compensation: false,
        pin_cpus: false,
        common: a.common.clone(),
        sim: SimArgs {
            seed,
            ..a.sim.clone()
        },
    };
    let mut row = BatchRow::error(path, seed);
    let mut expected = None;
    match runs::fly_scored(&mut fly, |m, _| {
        expected = m.expected_path_length;
        Ok(())
    }) {
        Ok(m) => {
            row.flown(&m);
            row.path_ratio = expected.map(|e| m.flown_path_m / e);
        }
        Err(e) => row.error = Some(runs::error_note(&e)),
    }
    row.wall_time_s = wall.elapsed().as_secs_f64();
    row
}

/// Fly every (mission, seed) pair of `a` on `jobs` threads, in input order.
pub fn run_all(a: &BatchArgs, quiet: bool) -> anyhow::Result<Vec<BatchRow>> {
    let mut missions = a.missions.clone();
    if let Some(n) = a.random_forests {
        missions.extend(write_forests(&a.out.join("forests"), a.sim.seed, n)?);
    }
    let pairs: Vec<(PathBuf, u64)> = missions
        .iter()
        .flat_map(|m| (0..a.seeds.max(1)).map(move |s| (m.clone(), a.sim.seed + s)))
        .collect();
    runs::fly_all(
        a.jobs,
        &pairs,
        "runs",
        quiet,
        |(path, seed)| run_one(path, *seed, a),
        |row| format!("{} seed {}: {}", row.mission, row.seed, row.status),
    )
}

/// Write the mission files of random forests `seed .. seed + n` into `dir`; their paths.
fn write_forests(dir: &Path, seed: u64, n: u64) -> anyhow::Result<Vec<PathBuf>> {
    use crate::random_forest::{forest, ForestSpec};
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
    let spec = ForestSpec::default();
    let end = seed
        .checked_add(n)
        .ok_or_else(|| anyhow::anyhow!("--seed {seed} + --random-forests {n} overflows"))?;
    (seed..end)
        .map(|s| {
            let f = forest(s, &spec)
                .ok_or_else(|| anyhow::anyhow!("random forest {s}: no crossable draw"))?;
            let path = dir.join(format!("forest_{s}.json"));
            let text = serde_json::to_string_pretty(&f.mission_json())?;
            std::fs::write(&path, text + "\n")
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
            Ok(path)
        })
        .collect()
}

/// The unknown-map figures of rows that have a path ratio: reached, collided, and the ratio's
/// median, 95th percentile and maximum over the rows that reached the goal.
fn forest_summary(rows: &[BatchRow]) -> Option<String> {
    let with: Vec<&BatchRow> = rows.iter().filter(|r| r.path_ratio.is_some()).collect();
    if with.is_empty() {
        return None;
    }
    let reached = with.iter().filter(|r| r.reached_goal == Some(true)).count();
    let collided = with.iter().filter(|r| r.collided == Some(true)).count();
    let mut q: Vec<f64> = with
        .iter()
        .filter(|r| r.reached_goal == Some(true))
        .filter_map(|r| r.path_ratio)
        .collect();
    q.sort_by(f64::total_cmp);
    let at = |f: f64| {
        q.get(((f * q.len() as f64).ceil() as usize).clamp(1, q.len().max(1)) - 1)
            .copied()
            .unwrap_or(f64::NAN)
    };
    Some(format!(
        "; {reached}/{} reached, {collided} collided, flown/expected path p50 {:.3} p95 {:.3} max {:.3}",
        with.len(),
        at(0.5),
        at(0.95),
        at(1.0)
    ))
}

fn yes_no(v: Option<bool>) -> &'static str {
    match v {
        Some(true) => "yes",
        Some(false) => "no",
        None => "–",
    }
}

/// Column titles of the human and Markdown tables.
const TITLES: [&str; 13] = [
    "mission",
    "seed",
    "status",
    "reached",
    "collided",
    "clearance (m)",
    "RMS (cm)",
    "max (cm)",
    "flight (s)",
    "planning (ms)",
    "flown (m)",
    "× expected",
    "note",
];

fn cells(r: &BatchRow) -> [String; 13] {
    [
        r.mission.clone(),
        r.seed.to_string(),
        r.status.clone(),
        yes_no(r.reached_goal).into(),
        yes_no(r.collided).into(),
        number(r.min_clearance_m, 1.0, 3),
        number(r.rms_error_m, 100.0, 2),
        number(r.max_error_m, 100.0, 2),
        number(r.flight_time_s, 1.0, 2),
        number(r.planning_ms, 1.0, 1),
        number(r.flown_path_m, 1.0, 2),
        number(r.path_ratio, 1.0, 3),
        r.error.clone().unwrap_or_default(),
    ]
}

/// The table as aligned text.
pub fn text_table(rows: &[BatchRow]) -> String {
    let body: Vec<[String; 13]> = rows.iter().map(cells).collect();
    runs::aligned(TITLES, &body, |i| match i {
        0 | 2 => Align::Left,
        12 => Align::Free,
        _ => Align::Right,
    })
}

/// The table as GitHub Markdown.
pub fn markdown_table(rows: &[BatchRow]) -> String {
    runs::markdown(
        TITLES,
        "|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
        rows.iter().map(cells),
    )
}

/// The table as CSV (SI units; empty cells where a run did not fly), one [`BatchRow`] a line.
pub fn csv_table(rows: &[BatchRow]) -> anyhow::Result<String> {
    runs::csv(rows)
}

/// `quadpilot batch`.
pub fn run(a: &BatchArgs, quiet: bool) -> CliResult {
    if a.seeds > 1 && !a.sim.seeded() {
        tracing::warn!(
            "--seeds {} without noise or faults: every seed flies the same (add e.g. --mocap-noise-mm 1)",
            a.seeds
        );
    }
    let wall = Instant::now();
    let rows = run_all(a, quiet).map_err(CliError::Failed)?;
    runs::write_tables(&a.out, "batch", &rows, markdown_table(&rows))?;
    runs::print_and_score(&rows, a.json, text_table, |ok, total| {
        format!(
            "{ok}/{total} runs ok in {:.1} s wall; tables in {}{}",
            wall.elapsed().as_secs_f64(),
            a.out.display(),
            forest_summary(&rows).unwrap_or_default()
        )
    })
}
