//! A campaign of runs split across a cluster: `--shard I/N` (or the index a Slurm job array or a
//! Kubernetes Indexed Job gives each task), the shard files each task writes, and `quadpilot
//! merge`, which puts the shards back together.
//!
//! A command that flies many runs (`batch`, later `compare`) enumerates them in a fixed order and
//! names the [`Campaign`]: a hash of the enumerated runs and of every option that changes a result
//! (not of `--jobs`, `--out` or the clock), so shards of different campaigns cannot be merged. A
//! shard takes the runs whose index is I modulo N (round-robin: neighbouring runs, often of one
//! mission, land on different tasks) and writes into its `--out`:
//! - `runs.jsonl`, one line per run: `kind`, `campaign`, `runs` (the campaign's total), `index`,
//!   `run` (the run's key, for messages) and `row` (the command's table row);
//! - `shard.json`, the same identity once, so that even a shard with no runs is accounted for;
//! - the command's own tables of its share.
//!
//! `merge` refuses directories of different campaigns, a run twice, or a run missing (exit 2) and
//! hands the rows, in index order, to the command that made them, which writes the tables an
//! unsharded run writes. The success rates of those tables come with [`wilson`] intervals.

use super::{ensure_dir, CliError, CliResult};
use clap::Args;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Task `index` of `count` (0-based). The whole campaign is `0/1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`, or why not.
    pub fn new(index: usize, count: usize) -> Result<Shard, String> {
        if count == 0 {
            return Err("the shard count must be at least 1".into());
        }
        if index >= count {
            return Err(format!(
                "shard index {index} is out of range for {count} shards (indices are 0-based: 0 to {})",
                count - 1
            ));
        }
        Ok(Shard { index, count })
    }

    /// Whether run `i` of the campaign is this shard's (round-robin).
    pub fn takes(&self, i: usize) -> bool {
        i % self.count == self.index
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Shard, String> {
        let bad = |why: String| {
            format!("expected I/N with 0 ≤ I < N (0-based, e.g. 0/4), got {s:?}: {why}")
        };
        let (i, n) = s.split_once('/').ok_or_else(|| bad("no '/'".into()))?;
        let num = |x: &str, what: &str| {
            x.trim()
                .parse::<usize>()
                .map_err(|e| bad(format!("{what} {x:?}: {e}")))
        };
        Shard::new(num(i, "index")?, num(n, "count")?).map_err(bad)
    }
}

impl Serialize for Shard {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Shard {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Shard, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

/// The options of a command that can run one shard of its campaign.
#[derive(Args, Debug, Clone, Default)]
pub struct ShardArgs {
    /// Fly only shard I of N of the runs (0-based; runs I, I+N, I+2N, …) and write runs.jsonl
    /// for `quadpilot merge`. Default: from a Slurm job array (SLURM_ARRAY_TASK_ID minus
    /// SLURM_ARRAY_TASK_MIN, over SLURM_ARRAY_TASK_STEP; SLURM_ARRAY_TASK_COUNT) or a Kubernetes
    /// Indexed Job (JOB_COMPLETION_INDEX; the count from --shard-count or
    /// QUADPILOT_SHARD_COUNT), else every run.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// The number of shards when the index comes from the environment (JOB_COMPLETION_INDEX, or
    /// to override SLURM_ARRAY_TASK_COUNT). Default: QUADPILOT_SHARD_COUNT.
    #[arg(long, value_name = "N")]
    pub shard_count: Option<usize>,
}

/// An environment variable that must be a number.
fn env_number(env: &dyn Fn(&str) -> Option<String>, name: &str) -> Result<Option<usize>, CliError> {
    env(name)
        .map(|v| {
            v.trim().parse::<usize>().map_err(|e| {
                CliError::bad(format!("{name}={v:?} is not a non-negative integer: {e}"))
            })
        })
        .transpose()
}

impl ShardArgs {
    /// The shard to run: `--shard`, else the scheduler's environment, else the whole campaign.
    pub fn resolve(&self) -> Result<Shard, CliError> {
        self.resolve_with(&|k| std::env::var(k).ok())
    }

    /// [`ShardArgs::resolve`] reading the environment through `env`.
    pub fn resolve_with(&self, env: &dyn Fn(&str) -> Option<String>) -> Result<Shard, CliError> {
        let shard = |index: usize, count: usize, from: &str| {
            Shard::new(index, count).map_err(|e| CliError::bad(format!("{from}: {e}")))
        };
        if let Some(s) = self.shard {
            if let Some(n) = self.shard_count.filter(|&n| n != s.count) {
                return Err(CliError::bad(format!(
                    "--shard {s} and --shard-count {n} disagree on the number of shards"
                )));
            }
            return Ok(s);
        }
        let count_env = env_number(env, "QUADPILOT_SHARD_COUNT")?;
        if let Some(id) = env_number(env, "SLURM_ARRAY_TASK_ID")? {
            let min = env_number(env, "SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let step = env_number(env, "SLURM_ARRAY_TASK_STEP")?
                .unwrap_or(1)
                .max(1);
            let count = self
                .shard_count
                .or(env_number(env, "SLURM_ARRAY_TASK_COUNT")?)
                .or(count_env)
                .ok_or_else(|| {
                    CliError::bad(
                        "SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not: \
                         give --shard I/N or --shard-count N",
                    )
                })?;
            let from = format!("SLURM_ARRAY_TASK_ID={id} (min {min}, step {step}, count {count})");
            if id < min || (id - min) % step != 0 {
                return Err(CliError::bad(format!(
                    "{from}: not on the array's range min + k × step (an --array list that is \
                     not a range cannot be mapped to shards: give --shard I/N)"
                )));
            }
            return shard((id - min) / step, count, &from);
        }
        if let Some(index) = env_number(env, "JOB_COMPLETION_INDEX")? {
            let count = self.shard_count.or(count_env).ok_or_else(|| {
                CliError::bad(
                    "JOB_COMPLETION_INDEX is set but not the number of shards: give --shard-count N \
                     or QUADPILOT_SHARD_COUNT (the Job's completions)",
                )
            })?;
            return shard(index, count, &format!("JOB_COMPLETION_INDEX={index}"));
        }
        if let Some(n) = self.shard_count {
            return Err(CliError::bad(format!(
                "--shard-count {n} without a shard index (--shard I/N, SLURM_ARRAY_TASK_ID or \
                 JOB_COMPLETION_INDEX)"
            )));
        }
        Ok(Shard::WHOLE)
    }
}

/// The runs of one command's campaign, in their fixed order, and the campaign's identity.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// The command whose rows these are (`batch`): what `merge` hands them back to.
    pub kind: String,
    /// Hex of the SHA-256 of the kind, the build ([`build_identity`]), the options and every
    /// run's key.
    pub id: String,
    /// One key per run, in index order: what the run is, said for people and hashed.
    pub keys: Vec<String>,
}

/// What identifies the code that flies a campaign: the SHA-256 of this executable (read once),
/// else the package version. The version alone is 0.1.0 across every change of behaviour, so
/// shards flown by two builds (say before and after a retune) would merge silently; two builds of
/// the same source may differ too and are then refused — the safe side.
pub fn build_identity() -> &'static str {
    static ID: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    ID.get_or_init(|| {
        use sha2::Digest;
        std::env::current_exe()
            .and_then(std::fs::read)
            .map(|bytes| {
                sha2::Sha256::digest(&bytes)
                    .iter()
                    .map(|b| format!("{b:02x}"))
                    .collect()
            })
            .unwrap_or_else(|_| env!("CARGO_PKG_VERSION").to_string())
    })
}

impl Campaign {
    /// The campaign of `kind` with these run `keys` (in their index order) under `options` (a
    /// description of every option that changes a result, e.g. their `Debug`).
    pub fn new(kind: &str, options: &str, keys: Vec<String>) -> Campaign {
        use sha2::Digest;
        let mut h = sha2::Sha256::new();
        for part in [kind, build_identity(), options] {
            h.update(part.as_bytes());
            h.update([0u8]);
        }
        for k in &keys {
            h.update(k.as_bytes());
            h.update([0u8]);
        }
        let id = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
        Campaign {
            kind: kind.into(),
            id,
            keys,
        }
    }

    /// The indices of the runs `shard` takes, in order.
    pub fn indices(&self, shard: Shard) -> Vec<usize> {
        (0..self.keys.len()).filter(|&i| shard.takes(i)).collect()
    }

    /// The short form of the id people read (the first 12 hex digits).
    pub fn short_id(&self) -> &str {
        &self.id[..12]
    }

    /// Fly `shard`'s share of the campaign on `jobs` threads (`run` flies the run of an index,
    /// `label` names a finished row on the progress bar): its records, in index order.
    pub fn fly_shard<R: Send>(
        &self,
        shard: Shard,
        jobs: Option<usize>,
        quiet: bool,
        run: impl Fn(usize) -> R + Sync,
        label: impl Fn(&R) -> String + Sync,
    ) -> Result<Vec<Record<R>>, CliError> {
        let mine = self.indices(shard);
        if shard != Shard::WHOLE {
            tracing::info!(
                "shard {shard}: {} of campaign {}'s {} runs",
                mine.len(),
                self.short_id(),
                self.keys.len()
            );
        }
        let rows = super::runs::fly_all(jobs, &mine, "runs", quiet, |&i| run(i), label)
            .map_err(CliError::Failed)?;
        Ok(mine
            .into_iter()
            .zip(rows)
            .map(|(index, row)| Record {
                index,
                key: self.keys[index].clone(),
                row,
            })
            .collect())
    }
}

/// A shard directory's `shard.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    pub kind: String,
    pub campaign: String,
    pub runs: usize,
    pub shard: Shard,
}

/// One line of `runs.jsonl`.
#[derive(Debug, Serialize, Deserialize)]
struct Line<R> {
    kind: String,
    campaign: String,
    runs: usize,
    index: usize,
    run: String,
    row: R,
}

/// A run as a shard file holds it: its index, key and row.
#[derive(Debug, Clone)]
pub struct Record<R> {
    pub index: usize,
    pub key: String,
    pub row: R,
}

/// Write `shard.json` and `runs.jsonl` (one line per record, in the order given) into `dir`.
pub fn write_shard<R: Serialize>(
    dir: &Path,
    campaign: &Campaign,
    shard: Shard,
    records: &[Record<R>],
) -> Result<(), CliError> {
    ensure_dir(dir)?;
    let manifest = Manifest {
        kind: campaign.kind.clone(),
        campaign: campaign.id.clone(),
        runs: campaign.keys.len(),
        shard,
    };
    let mut lines = String::new();
    for r in records {
        let line = Line {
            kind: manifest.kind.clone(),
            campaign: manifest.campaign.clone(),
            runs: manifest.runs,
            index: r.index,
            run: r.key.clone(),
            row: &r.row,
        };
        lines.push_str(&serde_json::to_string(&line).map_err(|e| CliError::Failed(e.into()))?);
        lines.push('\n');
    }
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text)
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", p.display())))
    };
    write(
        "shard.json",
        serde_json::to_string_pretty(&manifest).expect("a manifest serialises") + "\n",
    )?;
    write("runs.jsonl", lines)
}

/// Shards read back and checked: one campaign, every run once.
#[derive(Debug)]
pub struct Merged {
    pub campaign: Campaign,
    /// Every run, in index order (`row` as the shard wrote it).
    pub records: Vec<Record<Value>>,
    /// How many directories they came from.
    pub dirs: usize,
}

impl Merged {
    /// The merged runs as the rows of the command that made them (`what` names it in errors:
    /// a row that is not one is bad input), and the note for the tables' summary line.
    pub fn typed<R: serde::de::DeserializeOwned>(
        self,
        what: &str,
    ) -> Result<(Campaign, Vec<Record<R>>, String), CliError> {
        let records = self
            .records
            .into_iter()
            .map(|r| {
                let row = serde_json::from_value::<R>(r.row).map_err(|e| {
                    CliError::bad(format!(
                        "run {} ({}): not a {what} row: {e}",
                        r.index, r.key
                    ))
                })?;
                Ok(Record {
                    index: r.index,
                    key: r.key,
                    row,
                })
            })
            .collect::<Result<Vec<_>, CliError>>()?;
        let how = format!(", merged from {} directories", self.dirs);
        Ok((self.campaign, records, how))
    }
}

/// How a campaign's tables came to be, for their summary line: the shard (if not the whole
/// campaign) and the wall time since `wall`.
pub fn how_flown(shard: Shard, wall: std::time::Instant) -> String {
    let how = if shard == Shard::WHOLE {
        String::new()
    } else {
        format!(" in shard {shard}")
    };
    format!("{how} in {:.1} s wall", wall.elapsed().as_secs_f64())
}

/// Read the shard directories `dirs` and check that together they are one whole campaign:
/// every directory of the same campaign, no run twice, none missing. Every refusal is bad input
/// (exit 2) and says which directories and runs.
pub fn read_shards(dirs: &[PathBuf]) -> Result<Merged, CliError> {
    if dirs.is_empty() {
        return Err(CliError::bad("merge: no shard directories given"));
    }
    let mut first: Option<(Manifest, &Path)> = None;
    // By index; a map, not a vector of `runs` slots: `runs` is read from a file and may be
    // anything (a crafted 10¹² must be an error, not an allocation abort).
    let mut slots: std::collections::BTreeMap<usize, (Record<Value>, &Path)> = Default::default();
    for dir in dirs {
        let manifest_path = dir.join("shard.json");
        let text = std::fs::read_to_string(&manifest_path).map_err(|e| {
            CliError::bad(format!(
                "{}: {e} (not the --out of a sharded run: it writes shard.json and runs.jsonl)",
                manifest_path.display()
            ))
        })?;
        let m: Manifest = serde_json::from_str(&text)
            .map_err(|e| CliError::bad(format!("{}: {e}", manifest_path.display())))?;
        match &first {
            None => first = Some((m.clone(), dir)),
            Some((f, fdir)) if f.kind != m.kind || f.campaign != m.campaign || f.runs != m.runs => {
                return Err(CliError::bad(format!(
                    "cannot merge shards of different campaigns: {} is {} campaign {} ({} runs), \
                     {} is {} campaign {} ({} runs) — shards must come from the same command with \
                     the same missions, seeds, cases and options",
                    fdir.display(),
                    f.kind,
                    &f.campaign[..12.min(f.campaign.len())],
                    f.runs,
                    dir.display(),
                    m.kind,
                    &m.campaign[..12.min(m.campaign.len())],
                    m.runs
                )))
            }
            Some(_) => {}
        }
        let runs_path = dir.join("runs.jsonl");
        let text = std::fs::read_to_string(&runs_path)
            .map_err(|e| CliError::bad(format!("{}: {e}", runs_path.display())))?;
        for (n, l) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let at = || format!("{} line {}", runs_path.display(), n + 1);
            let line: Line<Value> =
                serde_json::from_str(l).map_err(|e| CliError::bad(format!("{}: {e}", at())))?;
            if line.campaign != m.campaign || line.kind != m.kind || line.runs != m.runs {
                return Err(CliError::bad(format!(
                    "{}: a run of another campaign ({}) than its shard.json says ({})",
                    at(),
                    line.campaign,
                    m.campaign
                )));
            }
            if line.index >= m.runs {
                return Err(CliError::bad(format!(
                    "{}: run index {} is outside the campaign's {} runs",
                    at(),
                    line.index,
                    m.runs
                )));
            }
            if let Some((_, other)) = slots.get(&line.index) {
                return Err(CliError::bad(format!(
                    "run {} ({}) is in both {} and {}: a shard was merged twice or overlaps another",
                    line.index,
                    line.run,
                    other.display(),
                    dir.display()
                )));
            }
            slots.insert(
                line.index,
                (
                    Record {
                        index: line.index,
                        key: line.run,
                        row: line.row,
                    },
                    dir,
                ),
            );
        }
    }
    let (manifest, _) = first.expect("at least one directory");
    let missing = manifest.runs - slots.len();
    if missing > 0 {
        let shown: Vec<String> = (0..manifest.runs)
            .filter(|i| !slots.contains_key(i))
            .take(10)
            .map(|i| i.to_string())
            .collect();
        return Err(CliError::bad(format!(
            "missing {} of the campaign's {} runs (indices {}{}): is a shard missing or unfinished?",
            missing,
            manifest.runs,
            shown.join(", "),
            if missing > shown.len() { ", …" } else { "" }
        )));
    }
    let records: Vec<Record<Value>> = slots.into_values().map(|(r, _)| r).collect();
    Ok(Merged {
        campaign: Campaign {
            kind: manifest.kind,
            id: manifest.campaign,
            keys: records.iter().map(|r| r.key.clone()).collect(),
        },
        records,
        dirs: dirs.len(),
    })
}

/// `quadpilot merge` options.
#[derive(Args, Debug, Clone)]
pub struct MergeArgs {
    /// Shard directories (each the --out of one `batch --shard I/N` or `compare --shard I/N`).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Directory for the merged tables (and a runs.jsonl of every run).
    #[arg(long)]
    pub out: PathBuf,
    /// Print the table as JSON lines instead.
    #[arg(long)]
    pub json: bool,
}

/// `quadpilot merge`: check the shards and hand them to the command that made them.
pub fn merge(a: &MergeArgs) -> CliResult {
    let merged = read_shards(&a.dirs)?;
    match merged.campaign.kind.as_str() {
        super::batch::KIND => super::batch::write_merged(merged, &a.out, a.json),
        super::compare::KIND => super::compare::write_merged(merged, &a.out, a.json),
        other => Err(CliError::bad(format!(
            "cannot merge runs of {other:?}: this quadpilot merges {} and {}",
            super::batch::KIND,
            super::compare::KIND
        ))),
    }
}

/// The 95 % Wilson score interval of a success rate of `ok` in `n` trials (`None` for none).
/// Unlike the normal approximation it stays within [0, 1] and is not empty at 0 % or 100 %.
pub fn wilson(ok: usize, n: usize) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    const Z: f64 = 1.959_963_984_540_054; // the standard normal's 97.5 % quantile
    let (k, n) = (ok as f64, n as f64);
    let p = k / n;
    let z2n = Z * Z / n;
    let centre = (p + z2n / 2.0) / (1.0 + z2n);
    let half = Z / (1.0 + z2n) * (p * (1.0 - p) / n + z2n / (4.0 * n)).sqrt();
    // At 0 and n successes the closed form's bound is 0 or 1 exactly, up to rounding.
    let lo = if ok == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if ok as f64 == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    Some((lo, hi))
}

/// A success rate with its interval, for the tables: `94.4 % (74.2–99.0 %)`.
pub fn rate(ok: usize, n: usize) -> String {
    match wilson(ok, n) {
        Some((lo, hi)) => format!(
            "{:.1} % ({:.1}–{:.1} %)",
            100.0 * ok as f64 / n as f64,
            100.0 * lo,
            100.0 * hi
        ),
        None => "–".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn wilson_matches_the_known_intervals() {
        // Reference values: p̂ ± the closed form at z = 1.959964 (e.g. Newcombe 1998, and the
        // 18/18 and 9/10 intervals computed to 4 places).
        let near = |(lo, hi): (f64, f64), (elo, ehi): (f64, f64)| {
            assert!(
                (lo - elo).abs() < 5e-4 && (hi - ehi).abs() < 5e-4,
                "{lo} {hi} vs {elo} {ehi}"
            );
        };
        near(wilson(18, 18).unwrap(), (0.8241, 1.0));
        near(wilson(9, 10).unwrap(), (0.5958, 0.9821));
        near(wilson(0, 10).unwrap(), (0.0, 0.2775));
        near(wilson(81, 263).unwrap(), (0.2553, 0.3662)); // Newcombe's example 81/263
        near(wilson(5, 10).unwrap(), (0.2366, 0.7634));
        assert_eq!(wilson(0, 0), None);
        assert_eq!(wilson(18, 18).unwrap().1, 1.0);
        assert_eq!(wilson(10, 10).unwrap().1, 1.0);
        assert_eq!(wilson(0, 7).unwrap().0, 0.0);
        assert_eq!(rate(9, 10), "90.0 % (59.6–98.2 %)");
    }

    #[test]
    fn shard_flags_parse_and_refuse_nonsense() {
        assert_eq!(
            "2/16".parse::<Shard>().unwrap(),
            Shard {
                index: 2,
                count: 16
            }
        );
        for bad in ["3/3", "0/0", "x/3", "1", "-1/3", "1/3/4", ""] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains("expected I/N"), "{bad}: {e}");
        }
        assert!("3/3".parse::<Shard>().unwrap_err().contains("0-based"));
    }

    fn env(vars: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = vars
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn the_schedulers_environment_names_the_shard_and_the_flag_wins() {
        let none = ShardArgs::default();
        assert_eq!(none.resolve_with(&env(&[])).unwrap(), Shard::WHOLE);
        // --array=0-15
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_COUNT", "16"),
        ]);
        assert_eq!(
            none.resolve_with(&slurm).unwrap(),
            Shard {
                index: 5,
                count: 16
            }
        );
        // --array=1-16 and --array=10-40:10 are still shards 0.. of their count
        let one_based = env(&[
            ("SLURM_ARRAY_TASK_ID", "16"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "16"),
        ]);
        assert_eq!(
            none.resolve_with(&one_based).unwrap(),
            Shard {
                index: 15,
                count: 16
            }
        );
        let stepped = env(&[
            ("SLURM_ARRAY_TASK_ID", "30"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_STEP", "10"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        assert_eq!(
            none.resolve_with(&stepped).unwrap(),
            Shard { index: 2, count: 4 }
        );
        let k8s = env(&[
            ("JOB_COMPLETION_INDEX", "2"),
            ("QUADPILOT_SHARD_COUNT", "3"),
        ]);
        assert_eq!(
            none.resolve_with(&k8s).unwrap(),
            Shard { index: 2, count: 3 }
        );
        let counted = ShardArgs {
            shard_count: Some(4),
            ..ShardArgs::default()
        };
        let k8s_bare = env(&[("JOB_COMPLETION_INDEX", "3")]);
        assert_eq!(
            counted.resolve_with(&k8s_bare).unwrap(),
            Shard { index: 3, count: 4 }
        );
        let flag = ShardArgs {
            shard: Some(Shard { index: 1, count: 3 }),
            shard_count: None,
        };
        assert_eq!(
            flag.resolve_with(&slurm).unwrap(),
            Shard { index: 1, count: 3 }
        );

        for (args, vars, says) in [
            (
                &none,
                env(&[("JOB_COMPLETION_INDEX", "3")]),
                "QUADPILOT_SHARD_COUNT",
            ),
            (
                &none,
                env(&[("SLURM_ARRAY_TASK_ID", "3")]),
                "SLURM_ARRAY_TASK_COUNT",
            ),
            (
                &none,
                env(&[
                    ("SLURM_ARRAY_TASK_ID", "x"),
                    ("SLURM_ARRAY_TASK_COUNT", "4"),
                ]),
                "not a non-negative integer",
            ),
            (
                &none,
                env(&[
                    ("SLURM_ARRAY_TASK_ID", "4"),
                    ("SLURM_ARRAY_TASK_COUNT", "4"),
                ]),
                "out of range",
            ),
            (
                &none,
                env(&[
                    ("JOB_COMPLETION_INDEX", "3"),
                    ("QUADPILOT_SHARD_COUNT", "0"),
                ]),
                "at least 1",
            ),
            (&counted, env(&[]), "without a shard index"),
        ] {
            let e = args.resolve_with(&vars).unwrap_err();
            assert_eq!(e.exit_code(), 2);
            assert!(e.to_string().contains(says), "{e}");
        }
    }

    #[test]
    fn shards_take_every_run_once_and_the_id_follows_runs_and_options() {
        let keys: Vec<String> = (0..10).map(|i| format!("run {i}")).collect();
        let c = Campaign::new("batch", "opts", keys.clone());
        for n in [1, 3, 16] {
            let mut all: Vec<usize> = (0..n)
                .flat_map(|i| c.indices(Shard::new(i, n).unwrap()))
                .collect();
            all.sort();
            assert_eq!(all, (0..10).collect::<Vec<_>>(), "N = {n}");
        }
        assert_eq!(c.indices(Shard::new(1, 3).unwrap()), vec![1, 4, 7]);
        assert_eq!(c.id, Campaign::new("batch", "opts", keys.clone()).id);
        assert_ne!(c.id, Campaign::new("batch", "other", keys.clone()).id);
        let mut swapped = keys.clone();
        swapped.swap(0, 1);
        assert_ne!(c.id, Campaign::new("batch", "opts", swapped).id);
        assert_ne!(c.id, Campaign::new("compare", "opts", keys).id);
    }
}
