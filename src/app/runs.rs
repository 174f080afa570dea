//! The machinery shared by the commands that fly many runs and tabulate them (`batch`,
//! `frontier`): one ordinary `fly` a run, a rayon pool with a progress bar, the table files,
//! and the printed table with its ok count and exit code.
//!
//! It exists so that a run is flown, counted and scored the same way in every such command; what
//! differs between them (which runs, the row's columns and how they line up) stays with each.

use super::orchestrate::fly_prepared;
use super::{ensure_dir, CliError, CliResult, FlyArgs};
use crate::flight::{self, FlyConfig, Metrics};
use crate::mission::Mission;
use crate::report::progress;
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::process::ExitCode;

/// A row of a run table: serialisable (CSV and JSON lines) and either ok or not.
pub(super) trait RunRow: Serialize {
    fn ok(&self) -> bool;
}

/// Fly `fly` as `fly` does (the vehicle file's lab realism, the known latency), after `tune`
/// has adjusted the loaded configuration, and score it.
pub(super) fn fly_scored(
    fly: &mut FlyArgs,
    tune: impl FnOnce(&Mission, &mut FlyConfig) -> Result<(), CliError>,
) -> Result<Metrics, CliError> {
    let (mission, mut cfg) = fly.common.load(&fly.mission)?;
    tune(&mission, &mut cfg)?;
    fly_reference(fly, &mission, cfg, |m, cfg| Ok(flight::prepare(m, cfg)?))
}

/// Fly `mission` under `cfg` as `fly` does (the vehicle file's lab realism, the known latency)
/// on the reference `prepare` makes of it, and score it: [`fly_scored`]'s flight for a mission
/// already loaded and configured, whose reference need not be planned (`compare`'s figure-8).
pub(super) fn fly_reference(
    fly: &mut FlyArgs,
    mission: &Mission,
    mut cfg: FlyConfig,
    prepare: impl FnOnce(&Mission, &FlyConfig) -> Result<flight::Prepared, CliError>,
) -> Result<Metrics, CliError> {
    // The vehicle file's lab realism, as `fly` applies it (one rule, SimArgs's).
    fly.sim = fly.sim.with_vehicle_realism(&cfg.vehicle);
    cfg.latency = fly.sim.known_latency();
    let prep = prepare(mission, &cfg)?;
    let flight = fly_prepared(&prep, &cfg, fly)?;
    Ok(flight::metrics(&prep, &flight))
}

/// A flown run's status (`ok`, or `failed` if it collided or missed the goal) and its note
/// (how it ended, when it missed the goal).
pub(super) fn verdict(m: &Metrics) -> (String, Option<String>) {
    let status = if m.reached_goal && !m.collided {
        "ok"
    } else {
        "failed"
    };
    let note = (!m.reached_goal).then(|| format!("{:?}", m.ending).to_lowercase());
    (status.into(), note)
}

/// The note of a run that did not fly: the error on one line.
pub(super) fn error_note(e: &CliError) -> String {
    format!("{e:#}").replace('\n', " ")
}

/// Fly every run on `jobs` threads (default: every core) behind a progress bar counting
/// `unit`s, each bar step labelled by `message`; the rows come back in input order.
pub(super) fn fly_all<T: Sync, R: Send>(
    jobs: Option<usize>,
    runs: &[T],
    unit: &str,
    quiet: bool,
    fly: impl Fn(&T) -> R + Sync,
    message: impl Fn(&R) -> String + Sync,
) -> anyhow::Result<Vec<R>> {
    let jobs = jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| anyhow::anyhow!("cannot start {jobs} worker threads: {e}"))?;
    let bar = progress::bar(runs.len() as u64, unit, quiet);
    let rows = pool.install(|| {
        runs.par_iter()
            .map(|run| {
                let row = fly(run);
                bar.set_message(message(&row));
                bar.inc(1);
                row
            })
            .collect::<Vec<_>>()
    });
    bar.finish_and_clear();
    Ok(rows)
}

/// A figure scaled and rounded for the tables, or `–` for a run that did not fly.
pub(super) fn number(v: Option<f64>, scale: f64, digits: usize) -> String {
    v.map(|x| format!("{:.*}", digits, x * scale))
        .unwrap_or_else(|| "–".into())
}

/// The rows as CSV, one a line (the field names are the columns).
pub(super) fn csv<R: Serialize>(rows: &[R]) -> anyhow::Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    Ok(String::from_utf8(w.into_inner()?)?)
}

/// Write `rows` as `{stem}.csv` and `md` as `{stem}.md` into `dir` (created if need be).
pub(super) fn write_tables<R: Serialize>(
    dir: &Path,
    stem: &str,
    rows: &[R],
    md: String,
) -> Result<(), CliError> {
    ensure_dir(dir)?;
    let write = |name: String, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text)
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", p.display())))
    };
    write(format!("{stem}.csv"), csv(rows).map_err(CliError::Failed)?)?;
    write(format!("{stem}.md"), md)
}

/// Print the rows (JSON lines with `json`, else `table` and then `summary(ok, total)`) and
/// exit 0 if every run was ok, else 1.
pub(super) fn print_and_score<R: RunRow>(
    rows: &[R],
    json: bool,
    table: impl FnOnce(&[R]) -> String,
    summary: impl FnOnce(usize, usize) -> String,
) -> CliResult {
    if json {
        for r in rows {
            outln!("{}", serde_json::to_string(r).expect("rows serialise"));
        }
    } else {
        out!("{}", table(rows));
        let ok = rows.iter().filter(|r| r.ok()).count();
        outln!("{}", summary(ok, rows.len()));
    }
    Ok(if rows.iter().all(R::ok) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// How a column of an [`aligned`] table lines up: padded to the left or to the right, or
/// unpadded and left out of the widths (a free-text note at the end of a line).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Align {
    Left,
    Right,
    Free,
}

/// The table as aligned text: `titles` over `body`, columns two spaces apart, each lined up as
/// `align` says for its index.
pub(super) fn aligned<const N: usize>(
    titles: [&str; N],
    body: &[[String; N]],
    align: impl Fn(usize) -> Align,
) -> String {
    let mut w: Vec<usize> = titles.iter().map(|t| t.chars().count()).collect();
    for r in body {
        for (i, c) in r.iter().enumerate() {
            if align(i) != Align::Free {
                w[i] = w[i].max(c.chars().count());
            }
        }
    }
    let line = |r: &[String]| {
        let mut s = String::new();
        for (i, c) in r.iter().enumerate() {
            match align(i) {
                Align::Free => s.push_str(c),
                Align::Left => s.push_str(&format!("{c:<width$}  ", width = w[i])),
                Align::Right => s.push_str(&format!("{c:>width$}  ", width = w[i])),
            }
        }
        s.trim_end().to_string()
    };
    let mut out = line(&titles.map(String::from));
    out.push('\n');
    for r in body {
        out.push_str(&line(r));
        out.push('\n');
    }
    out
}

/// The table as GitHub Markdown: `titles`, the alignment row `rule`, then `body` with its `|`
/// escaped.
pub(super) fn markdown<const N: usize>(
    titles: [&str; N],
    rule: &str,
    body: impl Iterator<Item = [String; N]>,
) -> String {
    let mut out = format!("| {} |\n{rule}\n", titles.join(" | "));
    for r in body {
        let c = r.map(|c| c.replace('|', "\\|"));
        out.push_str(&format!("| {} |\n", c.join(" | ")));
    }
    out
}
