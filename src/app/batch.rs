//! `quadpilot batch`: fly many missions (× noise seeds) in parallel and tabulate them.
//!
//! Each run is an ordinary `fly` (in-process by default; `--udp` flies each over MAVLink on its
//! own loopback SITL) on a rayon pool of `--jobs` threads (default: every core). A mission that
//! does not load or plan is a row with its error, never the end of the batch. The table goes to
//! stdout and to `batch.csv` and `batch.md` (with success rates and their 95 % Wilson intervals)
//! in `--out` (default `out/batch`), and every run to `runs.jsonl` for `quadpilot merge`. Exit 1
//! if any run failed (error, collision, or goal not reached).
//!
//! The runs are mission × case (`--cases FILE`, named conditions) × seed, in that order; their
//! index in that order is what `--shard I/N` splits on (see [`super::shard`]).
//!
//! All of it is command: a run is `fly` with these options, and the rows are this command's
//! output format, so it lives with the commands rather than as a library module.

use super::runs::{self, number, Align, RunRow};
use super::shard::{self, Campaign, Merged, Record, Shard, ShardArgs};
use super::{CliError, CliResult, CommonArgs, FlyArgs, SimArgs};
use crate::control::ControllerKind;
use crate::flight::Metrics;
use clap::Args;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The kind of campaign `batch` writes (what `merge` hands back to [`write_merged`]).
pub const KIND: &str = "batch";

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
    /// Fly N seeded random swarms instead of the missions (seeds --seed … --seed + N − 1; issue
    /// 14): swarm s draws 2 + s mod 7 vehicles with random starts and goals in the map of
    /// mission s mod (the number of missions); their files are written to OUT/swarms/ first.
    #[arg(long, value_name = "N", requires = "missions")]
    pub random_swarms: Option<u64>,
    /// Fly each mission with this many seeds (seed, seed+1, …). Seeds change a flight only with
    /// noise or faults (e.g. --mocap-noise-mm 1).
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Fly every mission under each named case of this JSON file: a list of objects with a
    /// `name` and any of `mass_scale`, `thrust_scale`, `motor_lag`, `battery_endurance`,
    /// `latency_ms`, `jitter_ms`, `loss`, `duplicate`, `reorder`, `mocap_latency_ms`,
    /// `mocap_noise_mm`, `wind` ([x, y, z]), `gust_std`, `motor_cut_at` (the flags of the same
    /// names, over the command line's), `seed_offset` (added to each run's seed, so a case can
    /// keep its own noise draw: `--seed 0` flies it with seed `seed_offset`).
    #[arg(long, value_name = "FILE")]
    pub cases: Option<PathBuf>,
    /// Parallel runs (default: the number of cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// Directory for batch.csv, batch.md and (for `quadpilot merge`) runs.jsonl and shard.json.
    #[arg(long, default_value = "out/batch")]
    pub out: PathBuf,
    /// Fly each run over MAVLink UDP on its own loopback SITL instead of in-process.
    #[arg(long)]
    pub udp: bool,
    /// Print the table as JSON lines instead.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub shard: ShardArgs,
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// One named condition of `--cases FILE`: the options it sets over the command line's.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Case {
    pub name: String,
    pub mass_scale: Option<f64>,
    pub thrust_scale: Option<f64>,
    pub motor_lag: Option<f64>,
    pub battery_endurance: Option<f64>,
    pub latency_ms: Option<f64>,
    pub jitter_ms: Option<f64>,
    pub loss: Option<f64>,
    pub duplicate: Option<f64>,
    pub reorder: Option<f64>,
    pub mocap_latency_ms: Option<f64>,
    pub mocap_noise_mm: Option<f64>,
    pub wind: Option<[f64; 3]>,
    pub gust_std: Option<f64>,
    pub motor_cut_at: Option<f64>,
    pub seed_offset: Option<u64>,
}

impl Case {
    /// These options over `common` and `sim`.
    pub fn apply(&self, common: &mut CommonArgs, sim: &mut SimArgs) {
        let set = |to: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *to = v;
            }
        };
        set(&mut common.mass_scale, self.mass_scale);
        set(&mut common.thrust_scale, self.thrust_scale);
        common.motor_lag = self.motor_lag.or(common.motor_lag);
        common.battery_endurance = self.battery_endurance.or(common.battery_endurance);
        set(&mut sim.latency_ms, self.latency_ms);
        set(&mut sim.jitter_ms, self.jitter_ms);
        set(&mut sim.loss, self.loss);
        set(&mut sim.duplicate, self.duplicate);
        set(&mut sim.reorder, self.reorder);
        set(&mut sim.mocap_latency_ms, self.mocap_latency_ms);
        set(&mut sim.mocap_noise_mm, self.mocap_noise_mm);
        sim.wind = self.wind.map(Vector3::from).or(sim.wind);
        set(&mut sim.gust_std, self.gust_std);
        sim.motor_cut_at = self.motor_cut_at.or(sim.motor_cut_at);
        if let Some(off) = self.seed_offset {
            sim.seed = sim.seed.wrapping_add(off);
        }
    }
}

/// The cases of a `--cases` file: at least one, each with its own non-empty name.
pub fn load_cases(path: &Path) -> Result<Vec<Case>, CliError> {
    let at = |e: String| CliError::bad(format!("--cases {}: {e}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| at(e.to_string()))?;
    let cases: Vec<Case> = serde_json::from_str(&text).map_err(|e| at(e.to_string()))?;
    if cases.is_empty() {
        return Err(at("no cases".into()));
    }
    for (i, c) in cases.iter().enumerate() {
        if c.name.trim().is_empty() {
            return Err(at(format!("case {i} has no name")));
        }
        if cases[..i].iter().any(|d| d.name == c.name) {
            return Err(at(format!("two cases are named {:?}", c.name)));
        }
    }
    Ok(cases)
}

/// One run of a batch: a mission file, a case (index into the cases) and a seed.
#[derive(Debug, Clone)]
pub struct Run {
    pub path: PathBuf,
    /// The mission as its rows name it (`file`): the path as given, or for a random forest
    /// `forests/NAME.json` under `--out`, so that shards with other `--out`s name it alike.
    pub file: String,
    pub case: Option<usize>,
    pub seed: u64,
    /// Whether the mission is a swarm (flown by `fly SWARM.json`'s path), as loaded when the
    /// campaign was enumerated: a run does not load its mission a second time to find out.
    pub swarm: bool,
}

/// A batch's campaign: its runs in their fixed order (mission × case × seed), their cases and
/// the campaign's identity (over the runs, the missions' contents and the options that change a
/// result — not `--jobs`, `--out`, `--json` or `--shard`).
pub fn plan(a: &BatchArgs) -> Result<(Campaign, Vec<Run>, Vec<Case>), CliError> {
    let cases = a.cases.as_deref().map(load_cases).transpose()?;
    // A case's values are checked as `fly` checks its flags, before anything flies: a loss of 5
    // or a negative mass is bad input (exit 2), not a campaign of error rows.
    if let (Some(cs), Some(file)) = (&cases, &a.cases) {
        let nominal = super::load_vehicle("crazyflie")?;
        for c in cs {
            let (mut common, mut sim) = (a.common.clone(), a.sim.clone());
            c.apply(&mut common, &mut sim);
            common
                .simulated(&nominal)
                .and_then(|_| sim.harness(0.01))
                .map_err(|e| {
                    CliError::bad(format!(
                        "--cases {}: case {:?}: {e}",
                        file.display(),
                        c.name
                    ))
                })?;
        }
    }
    // Each mission with its label in the run keys and the rows' `file`: the path as given, or
    // for a random forest (written under --out, which differs between shards) its path under
    // --out.
    let mut missions: Vec<(PathBuf, String)> = a
        .missions
        .iter()
        .map(|m| (m.clone(), m.display().to_string()))
        .collect();
    if let Some(n) = a.random_swarms {
        let maps: Vec<PathBuf> = missions.drain(..).map(|m| m.0).collect();
        for p in write_swarms(&a.out.join("swarms"), &maps, a.sim.seed, n)? {
            let label = format!(
                "swarms/{}",
                p.file_name().unwrap_or_default().to_string_lossy()
            );
            missions.push((p, label));
        }
    }
    if let Some(n) = a.random_forests {
        for p in write_forests(&a.out.join("forests"), a.sim.seed, n).map_err(CliError::Failed)? {
            let label = format!(
                "forests/{}",
                p.file_name().unwrap_or_default().to_string_lossy()
            );
            missions.push((p, label));
        }
    }
    let case_list: Vec<Option<usize>> = match &cases {
        Some(c) => (0..c.len()).map(Some).collect(),
        None => vec![None],
    };
    let seeds: Vec<u64> = (0..a.seeds.max(1))
        .map(|s| {
            a.sim.seed.checked_add(s).ok_or_else(|| {
                CliError::bad(format!(
                    "--seed {} + --seeds {} overflows",
                    a.sim.seed, a.seeds
                ))
            })
        })
        .collect::<Result<_, _>>()?;
    let cases = cases.unwrap_or_default();
    let mut runs = Vec::new();
    let mut keys = Vec::new();
    for (path, label) in &missions {
        // The mission file's bytes and the vehicle it flies (a vehicle file's mass, lag, drag and
        // lab realism change results as much as the mission does).
        let loaded = a.common.load_any(path).ok();
        let swarm = loaded.as_ref().is_some_and(|(m, _)| m.is_swarm());
        let vehicle = loaded.map_or_else(
            || "unloadable".into(),
            |(_, cfg)| format!("{:?}", cfg.vehicle),
        );
        let content = format!("{} {}", content_hash(path), short_hash(vehicle.as_bytes()));
        for &case in &case_list {
            for &seed in &seeds {
                let case_name = case.map_or("-", |c| cases[c].name.as_str());
                keys.push(format!("{label} [{content}] case {case_name} seed {seed}"));
                runs.push(Run {
                    path: path.clone(),
                    file: label.clone(),
                    case,
                    seed,
                    swarm,
                });
            }
        }
    }
    let options = format!(
        "{:?}\n{:?}\nudp={}\ncases={:?}",
        a.common, a.sim, a.udp, cases
    );
    Ok((Campaign::new(KIND, &options, keys), runs, cases))
}

/// The first 12 hex digits of the SHA-256 of a file (`unreadable` if it cannot be read: that run
/// will be an error row).
pub(super) fn content_hash(path: &Path) -> String {
    match std::fs::read(path) {
        Ok(bytes) => short_hash(&bytes),
        Err(_) => "unreadable".into(),
    }
}

/// The first 12 hex digits of the SHA-256 of `bytes`.
pub(super) fn short_hash(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .take(6)
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// One row of the batch table (also a row of `batch.csv`: the field names are its columns).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BatchRow {
    pub mission: String,
    pub file: String,
    pub seed: u64,
    /// The `--cases` case's name (empty without `--cases`).
    pub case: String,
    /// The position controller that flew it (`--controller`).
    pub controller: String,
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
    /// A swarm's vehicle count and the closest two of them came (truth, every tick); empty
    /// for one vehicle.
    #[serde(default)]
    pub vehicle_count: Option<usize>,
    #[serde(default)]
    pub min_separation_m: Option<f64>,
    /// Whether two vehicles came closer than the mission's separation (truth, every tick).
    #[serde(default)]
    pub separation_violated: Option<bool>,
}

impl BatchRow {
    pub fn ok(&self) -> bool {
        self.status == "ok"
    }

    /// The row of a run that did not fly (yet): every figure empty.
    fn error(path: &Path, seed: u64, case: &str, controller: ControllerKind) -> Self {
        BatchRow {
            mission: mission_name(path),
            file: path.display().to_string(),
            seed,
            case: case.into(),
            controller: controller.name().into(),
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
            vehicle_count: None,
            min_separation_m: None,
            separation_violated: None,
        }
    }

    /// Fill in a flown swarm's figures (the aggregate; `ok` also needs the separation kept).
    fn flown_swarm(&mut self, m: &super::swarm::SwarmMetrics) {
        self.mission = m.mission.clone();
        self.status = if m.ok() { "ok" } else { "failed" }.into();
        self.reached_goal = Some(m.reached_goal);
        self.collided = Some(m.collided);
        self.min_clearance_m = Some(m.min_clearance_m);
        self.rms_error_m = Some(m.rms_error_m);
        self.max_error_m = Some(m.max_error_m);
        self.flight_time_s = Some(m.flight_time_s);
        self.planning_ms = Some(m.planning_ms);
        self.flown_path_m = Some(m.vehicles.iter().map(|v| v.metrics.flown_path_m).sum());
        self.vehicle_count = Some(m.vehicles.len());
        self.min_separation_m = m.min_separation_m.is_finite().then_some(m.min_separation_m);
        self.separation_violated = Some(m.separation_violated);
        if !m.reached_goal || m.ending == crate::flight::Ending::Collision {
            self.error = Some(format!("{:?}", m.ending).to_lowercase());
        } else if m.separation_violated {
            self.error = Some("separation violated".into());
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

/// The `fly` of one run of a campaign: `mission` with `seed`, `case` over `common` and `sim`,
/// in process unless `udp` (batch's runs, and compare's).
pub fn fly_args(
    mission: &Path,
    seed: u64,
    case: Option<&Case>,
    common: &CommonArgs,
    sim: &SimArgs,
    udp: bool,
) -> FlyArgs {
    let mut common = common.clone();
    let mut sim = SimArgs {
        seed,
        ..sim.clone()
    };
    if let Some(c) = case {
        c.apply(&mut common, &mut sim);
    }
    FlyArgs {
        mission: mission.to_path_buf(),
        json: false,
        out: None,
        realtime: false,
        in_process: !udp,
        sitl: None,
        no_latency_compensation: false,
        pin_cpus: false,
        common,
        sim,
    }
}

/// Fly one run (its case over `a`'s options); every failure becomes a row.
pub fn run_one(run: &Run, case: Option<&Case>, a: &BatchArgs) -> BatchRow {
    let wall = Instant::now();
    let mut fly = fly_args(&run.path, run.seed, case, &a.common, &a.sim, a.udp);
    let mut row = BatchRow::error(
        &run.path,
        run.seed,
        case.map_or("", |c| &c.name),
        fly.common.controller,
    );
    row.file = run.file.clone();
    if run.swarm {
        match super::swarm::fly_scored(&fly) {
            Ok(m) => row.flown_swarm(&m),
            Err(e) => row.error = Some(runs::error_note(&e)),
        }
        row.wall_time_s = wall.elapsed().as_secs_f64();
        return row;
    }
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

/// Fly `shard`'s share of `a`'s campaign on `--jobs` threads: its runs, in index order.
pub fn run_shard(
    a: &BatchArgs,
    shard: Shard,
    quiet: bool,
) -> Result<(Campaign, Vec<Record<BatchRow>>), CliError> {
    let (campaign, plan, cases) = plan(a)?;
    let records = campaign.fly_shard(
        shard,
        a.jobs,
        quiet,
        |i| run_one(&plan[i], plan[i].case.map(|c| &cases[c]), a),
        |row| format!("{} seed {}: {}", row.mission, row.seed, row.status),
    )?;
    Ok((campaign, records))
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

/// Write the mission files of random swarms `seed .. seed + n` into `dir`: swarm s in the map
/// of `maps[s mod len]` (its blocks, bounds, resolution and margins; its start, goal,
/// waypoints and expected length dropped) with 2 + s mod 7 vehicles
/// ([`crate::swarm::random::random_swarm`]: 5 cm beyond the inflation from the map, 0.6 m
/// apart). Their paths.
fn write_swarms(dir: &Path, maps: &[PathBuf], seed: u64, n: u64) -> Result<Vec<PathBuf>, CliError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::failed(format!("cannot create {}: {e}", dir.display())))?;
    let end = seed
        .checked_add(n)
        .ok_or_else(|| CliError::bad(format!("--seed {seed} + --random-swarms {n} overflows")))?;
    let mut bases = Vec::with_capacity(maps.len());
    for m in maps {
        let mission = crate::mission::load(m)?;
        let text = std::fs::read_to_string(m)
            .map_err(|e| CliError::bad(format!("{}: {e}", m.display())))?;
        let mut json: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| CliError::bad(format!("{}: {e}", m.display())))?;
        let obj = json
            .as_object_mut()
            .ok_or_else(|| CliError::bad(format!("{}: not a JSON object", m.display())))?;
        for k in [
            "start",
            "goal",
            "waypoints",
            "expected_path_length",
            "vehicles",
        ] {
            obj.remove(k);
        }
        bases.push((mission, json));
    }
    let mut out = Vec::new();
    for s in seed..end {
        let (mission, base) = &bases[(s % bases.len() as u64) as usize];
        let count = 2 + (s % 7) as usize;
        let world = mission.known_world();
        let round = |p: Vector3<f64>| [p.x, p.y, p.z].map(|c| (c * 1000.0).round() / 1000.0);
        let vehicles =
            crate::swarm::random::random_swarm(&world, count, s, mission.inflation() + 0.05, 0.6)
                .ok_or_else(|| {
                CliError::bad(format!(
                    "random swarm {s}: no room for {count} vehicles in {}",
                    mission.source.display()
                ))
            })?;
        let mut json = base.clone();
        json["vehicles"] = serde_json::json!(vehicles
            .iter()
            .map(|v| serde_json::json!({"start": round(v.start), "goal": round(v.goal)}))
            .collect::<Vec<_>>());
        let path = dir.join(format!("swarm_{s}.json"));
        let text = serde_json::to_string_pretty(&json).expect("JSON values serialise");
        std::fs::write(&path, text + "\n")
            .map_err(|e| CliError::failed(format!("cannot write {}: {e}", path.display())))?;
        out.push(path);
    }
    Ok(out)
}

/// The swarm figures of rows that flew a swarm: runs, all reached, collisions, separation
/// violations, the smallest separation, the worst RMS.
fn swarm_summary(rows: &[BatchRow]) -> Option<String> {
    let with: Vec<&BatchRow> = rows.iter().filter(|r| r.vehicle_count.is_some()).collect();
    let tried = rows
        .iter()
        .filter(|r| r.file.starts_with("swarms/"))
        .count();
    if tried == 0 {
        return None;
    }
    let reached = with.iter().filter(|r| r.reached_goal == Some(true)).count();
    let collided = with.iter().filter(|r| r.collided == Some(true)).count();
    let violated = with
        .iter()
        .filter(|r| r.separation_violated == Some(true))
        .count();
    let min_sep = with
        .iter()
        .filter_map(|r| r.min_separation_m)
        .fold(f64::INFINITY, f64::min);
    let worst_rms = with
        .iter()
        .filter_map(|r| r.rms_error_m)
        .fold(0.0, f64::max);
    let vehicles: usize = with.iter().filter_map(|r| r.vehicle_count).sum();
    Some(format!(
        "\nSwarms: {} of {tried} flown ({vehicles} vehicles; the rest refused before flight), {reached} all reached, {collided} collided, {violated} separation violations; min separation {:.3} m, worst RMS {:.2} cm.\n",
        with.len(),
        min_sep,
        worst_rms * 100.0
    ))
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

/// Column titles of the human and Markdown tables (`case` only when the batch has cases).
const TITLES: [&str; 15] = [
    "mission",
    "case",
    "controller",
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

fn cells(r: &BatchRow) -> [String; 15] {
    [
        r.mission.clone(),
        r.case.clone(),
        r.controller.clone(),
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

fn has_cases(rows: &[BatchRow]) -> bool {
    rows.iter().any(|r| !r.case.is_empty())
}

/// A line of the table without its `case` column.
fn without_case<T>(line: [T; 15]) -> [T; 14] {
    let v: Vec<T> = line
        .into_iter()
        .enumerate()
        .filter(|(i, _)| *i != 1)
        .map(|(_, c)| c)
        .collect();
    v.try_into().ok().expect("14 of 15 columns")
}

/// The table as aligned text.
pub fn text_table(rows: &[BatchRow]) -> String {
    let body: Vec<[String; 15]> = rows.iter().map(cells).collect();
    if has_cases(rows) {
        runs::aligned(TITLES, &body, |i| match i {
            0 | 1 | 2 | 4 => Align::Left,
            14 => Align::Free,
            _ => Align::Right,
        })
    } else {
        let body: Vec<[String; 14]> = body.into_iter().map(without_case).collect();
        runs::aligned(without_case(TITLES), &body, |i| match i {
            0 | 1 | 3 => Align::Left,
            13 => Align::Free,
            _ => Align::Right,
        })
    }
}

/// The table as GitHub Markdown.
pub fn markdown_table(rows: &[BatchRow]) -> String {
    if has_cases(rows) {
        runs::markdown(
            TITLES,
            "|---|---|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
            rows.iter().map(cells),
        )
    } else {
        runs::markdown(
            without_case(TITLES),
            "|---|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
            rows.iter().map(|r| without_case(cells(r))),
        )
    }
}

/// The table as CSV (SI units; empty cells where a run did not fly), one [`BatchRow`] a line.
pub fn csv_table(rows: &[BatchRow]) -> anyhow::Result<String> {
    runs::csv(rows)
}

/// The campaign and its success rates with 95 % Wilson score intervals, per mission and case
/// (in the order they first appear) and over all runs, as Markdown.
pub fn summary_markdown(rows: &[BatchRow], campaign: &Campaign, shard: Shard) -> String {
    let mut out = if shard == Shard::WHOLE {
        format!(
            "Campaign `{}` ({} runs).\n\n",
            campaign.short_id(),
            campaign.keys.len()
        )
    } else {
        format!(
            "Shard {shard} of campaign `{}` ({} of its {} runs; `quadpilot merge` puts the \
             shards together).\n\n",
            campaign.short_id(),
            rows.len(),
            campaign.keys.len()
        )
    };
    let mut groups: Vec<((&str, &str), usize, usize)> = Vec::new();
    for r in rows {
        let key = (r.mission.as_str(), r.case.as_str());
        let at = match groups.iter().position(|g| g.0 == key) {
            Some(i) => i,
            None => {
                groups.push((key, 0, 0));
                groups.len() - 1
            }
        };
        groups[at].1 += usize::from(r.ok());
        groups[at].2 += 1;
    }
    let ok = rows.iter().filter(|r| r.ok()).count();
    out.push_str("Success rates (ok: reached the goal without collision), with 95 % Wilson score intervals:\n\n");
    out.push_str(
        "| mission | case | runs | ok | success (95 % interval) |\n|---|---|---:|---:|---|\n",
    );
    for ((mission, case), k, n) in &groups {
        let case = if case.is_empty() { "–" } else { case };
        out.push_str(&format!(
            "| {} | {} | {n} | {k} | {} |\n",
            mission.replace('|', "\\|"),
            case.replace('|', "\\|"),
            shard::rate(*k, *n)
        ));
    }
    out.push_str(&format!(
        "| all | | {} | {ok} | {} |\n",
        rows.len(),
        shard::rate(ok, rows.len())
    ));
    out
}

/// Write a campaign's (or a shard's) files into `out` — `runs.jsonl` and `shard.json`, then
/// `batch.csv` and `batch.md` of `records`, which are in index order — print the table and
/// score it. The one ending of `batch` and of `merge`, so that both write the same files.
fn finish(
    out: &Path,
    campaign: &Campaign,
    shard: Shard,
    records: &[Record<BatchRow>],
    json: bool,
    how: String,
) -> CliResult {
    shard::write_shard(out, campaign, shard, records)?;
    let rows: Vec<BatchRow> = records.iter().map(|r| r.row.clone()).collect();
    let md = format!(
        "{}\n{}{}",
        markdown_table(&rows),
        summary_markdown(&rows, campaign, shard),
        swarm_summary(&rows).unwrap_or_default()
    );
    runs::write_tables(out, "batch", &rows, md)?;
    runs::print_and_score(&rows, json, text_table, |ok, total| {
        format!(
            "{ok}/{total} runs ok, {}{how}; tables in {}{}{}",
            shard::rate(ok, total),
            out.display(),
            forest_summary(&rows).unwrap_or_default(),
            swarm_summary(&rows).unwrap_or_default().trim_end()
        )
    })
}

/// `quadpilot batch`.
pub fn run(a: &BatchArgs, quiet: bool) -> CliResult {
    if a.seeds > 1 && !a.sim.seeded() {
        tracing::warn!(
            "--seeds {} without noise or faults: every seed flies the same (add e.g. --mocap-noise-mm 1)",
            a.seeds
        );
    }
    let shard = a.shard.resolve()?;
    let wall = Instant::now();
    let (campaign, records) = run_shard(a, shard, quiet)?;
    let how = shard::how_flown(shard, wall);
    finish(&a.out, &campaign, shard, &records, a.json, how)
}

/// The end of `quadpilot merge` for batch shards: the tables an unsharded batch writes.
pub fn write_merged(m: Merged, out: &Path, json: bool) -> CliResult {
    let (campaign, records, how) = m.typed::<BatchRow>("batch")?;
    finish(out, &campaign, Shard::WHOLE, &records, json, how)
}
