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

use super::orchestrate::fly_prepared;
use super::{ensure_dir, CliError, CliResult, CommonArgs, FlyArgs, SimArgs};
use crate::flight::{self, Metrics};
use crate::report::progress;
use clap::Args;
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// `quadpilot batch` options.
#[derive(Args, Debug, Clone)]
pub struct BatchArgs {
    /// Mission files.
    #[arg(required = true)]
    pub missions: Vec<PathBuf>,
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
            wall_time_s: 0.0,
            error: None,
        }
    }

    /// Fill in a flown run's figures.
    fn flown(&mut self, m: &Metrics) {
        self.mission = m.mission.clone();
        self.status = if m.reached_goal && !m.collided {
            "ok".into()
        } else {
            "failed".into()
        };
        self.reached_goal = Some(m.reached_goal);
        self.collided = Some(m.collided);
        self.min_clearance_m = Some(m.min_clearance_m);
        self.rms_error_m = Some(m.rms_error_m);
        self.max_error_m = Some(m.max_error_m);
        self.flight_time_s = Some(m.flight_time_s);
        self.planning_ms = Some(m.planning_ms);
        if !m.reached_goal {
            self.error = Some(format!("{:?}", m.ending).to_lowercase());
        }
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
    let result = (|| -> Result<Metrics, CliError> {
        let (mission, mut cfg) = fly.common.load(&fly.mission)?;
        // The vehicle file's lab realism, as `fly` applies it (one rule, SimArgs's).
        fly.sim = fly.sim.with_vehicle_realism(&cfg.vehicle);
        cfg.latency = fly.sim.known_latency();
        let prep = flight::prepare(&mission, &cfg)?;
        let flight = fly_prepared(&prep, &cfg, &fly)?;
        Ok(flight::metrics(&prep, &flight))
    })();
    match result {
        Ok(m) => row.flown(&m),
        Err(e) => row.error = Some(format!("{e:#}").replace('\n', " ")),
    }
    row.wall_time_s = wall.elapsed().as_secs_f64();
    row
}

/// Fly every (mission, seed) pair of `a` on `jobs` threads, in input order.
pub fn run_all(a: &BatchArgs, quiet: bool) -> anyhow::Result<Vec<BatchRow>> {
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let runs: Vec<(PathBuf, u64)> = a
        .missions
        .iter()
        .flat_map(|m| (0..a.seeds.max(1)).map(move |s| (m.clone(), a.sim.seed + s)))
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| anyhow::anyhow!("cannot start {jobs} worker threads: {e}"))?;
    let bar = progress::bar(runs.len() as u64, "runs", quiet);
    let rows = pool.install(|| {
        runs.par_iter()
            .map(|(path, seed)| {
                let row = run_one(path, *seed, a);
                bar.set_message(format!("{} seed {}: {}", row.mission, row.seed, row.status));
                bar.inc(1);
                row
            })
            .collect::<Vec<_>>()
    });
    bar.finish_and_clear();
    Ok(rows)
}

/// A figure scaled and rounded for the tables, or `–` for a run that did not fly.
fn number(v: Option<f64>, scale: f64, digits: usize) -> String {
    v.map(|x| format!("{:.*}", digits, x * scale))
        .unwrap_or_else(|| "–".into())
}

fn yes_no(v: Option<bool>) -> &'static str {
    match v {
        Some(true) => "yes",
        Some(false) => "no",
        None => "–",
    }
}

/// Column titles of the human and Markdown tables.
const TITLES: [&str; 11] = [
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
    "note",
];

fn cells(r: &BatchRow) -> [String; 11] {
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
        r.error.clone().unwrap_or_default(),
    ]
}

/// The table as aligned text.
pub fn text_table(rows: &[BatchRow]) -> String {
    let body: Vec<[String; 11]> = rows.iter().map(cells).collect();
    let mut w: Vec<usize> = TITLES.iter().map(|t| t.chars().count()).collect();
    for r in &body {
        for (i, c) in r.iter().enumerate().take(10) {
            w[i] = w[i].max(c.chars().count());
        }
    }
    let line = |r: &[String]| {
        let mut s = String::new();
        for (i, c) in r.iter().enumerate() {
            if i == 10 {
                s.push_str(c);
            } else if i == 0 || i == 2 {
                s.push_str(&format!("{c:<width$}  ", width = w[i]));
            } else {
                s.push_str(&format!("{c:>width$}  ", width = w[i]));
            }
        }
        s.trim_end().to_string()
    };
    let mut out = line(&TITLES.map(String::from));
    out.push('\n');
    for r in &body {
        out.push_str(&line(r));
        out.push('\n');
    }
    out
}

/// The table as GitHub Markdown.
pub fn markdown_table(rows: &[BatchRow]) -> String {
    let mut out = format!("| {} |\n", TITLES.join(" | "));
    out.push_str("|---|---:|---|---|---|---:|---:|---:|---:|---:|---|\n");
    for r in rows {
        let c = cells(r).map(|c| c.replace('|', "\\|"));
        out.push_str(&format!("| {} |\n", c.join(" | ")));
    }
    out
}

/// The table as CSV (SI units; empty cells where a run did not fly), one [`BatchRow`] a line.
pub fn csv_table(rows: &[BatchRow]) -> anyhow::Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    Ok(String::from_utf8(w.into_inner()?)?)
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
    ensure_dir(&a.out)?;
    let write = |name: &str, text: String| {
        let p = a.out.join(name);
        std::fs::write(&p, text)
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", p.display())))
    };
    write("batch.csv", csv_table(&rows).map_err(CliError::Failed)?)?;
    write("batch.md", markdown_table(&rows))?;
    if a.json {
        for r in &rows {
            println!("{}", serde_json::to_string(r).expect("rows serialise"));
        }
    } else {
        print!("{}", text_table(&rows));
        let ok = rows.iter().filter(|r| r.ok()).count();
        println!(
            "{ok}/{} runs ok in {:.1} s wall; tables in {}",
            rows.len(),
            wall.elapsed().as_secs_f64(),
            a.out.display()
        );
    }
    Ok(if rows.iter().all(BatchRow::ok) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
