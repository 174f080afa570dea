//! Batches across a cluster (issue 13 item 4), through the real binary: `batch --shard I/N` (or
//! the scheduler's environment) flies its share of a campaign, `quadpilot merge` puts the shards
//! back into the tables one unsharded run writes — the same apart from the wall-clock columns —
//! and refuses shards that do not make one whole campaign. The Slurm script of `docs/cluster/`
//! runs as its array tasks would, with the variables Slurm sets.

mod common;

use common::{arg as path, run_command, runs_without, Ran, SCHEDULER_VARS};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// `quadpilot ARGS` with only the scheduler variables `env`.
fn quadpilot(args: &[&str], env: &[(&str, &str)]) -> Ran {
    common::run_unscheduled(args, env)
}

/// Two cases, so that the runs are mission × case × seed.
fn cases_file(dir: &Path) -> PathBuf {
    let p = dir.join("cases.json");
    std::fs::write(
        &p,
        r#"[{"name": "nominal"}, {"name": "+20 % mass", "mass_scale": 1.2}]"#,
    )
    .unwrap();
    p
}

/// The batch.csv of `dir` with the wall-clock columns (`planning_ms`, `wall_time_s`) blanked.
fn csv_without_wall_clock(dir: &Path) -> Vec<Vec<String>> {
    let mut r = csv::Reader::from_path(dir.join("batch.csv")).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    let wall: Vec<usize> = ["planning_ms", "wall_time_s"]
        .iter()
        .map(|c| header.iter().position(|h| h == c).unwrap())
        .collect();
    let mut rows = vec![header];
    for rec in r.records() {
        let mut row: Vec<String> = rec.unwrap().iter().map(String::from).collect();
        for &i in &wall {
            row[i].clear();
        }
        rows.push(row);
    }
    rows
}

/// The batch.md of `dir` with the run table's `planning (ms)` column blanked.
fn md_without_wall_clock(dir: &Path) -> String {
    let md = std::fs::read_to_string(dir.join("batch.md")).unwrap();
    let header = md.lines().next().unwrap();
    let col = header
        .split(" | ")
        .position(|c| c == "planning (ms)")
        .expect("a planning column");
    let mut in_table = true;
    md.lines()
        .map(|l| {
            in_table &= !l.is_empty();
            if !in_table {
                return l.to_string();
            }
            // (the rule line `|---|---:|…` has no " | ")
            let mut cells: Vec<&str> = l.split(" | ").collect();
            if let Some(c) = cells.get_mut(col) {
                *c = "";
            }
            cells.join(" | ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The runs.jsonl of `dir`, each line without its row's wall-clock fields.
fn runs_without_wall_clock(dir: &Path) -> Vec<Value> {
    runs_without(dir, &["planning_ms", "wall_time_s"])
}

fn manifest(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("shard.json")).unwrap()).unwrap()
}

/// One campaign — three missions × two cases × two seeds with 1 mm mocap noise, 12 runs — flown
/// unsharded and as 1, 3 and 16 shards (16: four shards with no run) on other `--jobs` and
/// `--out`: each shard flies runs I, I + N, …, and the merge writes the unsharded run's
/// batch.csv, batch.md and runs.jsonl, equal apart from the wall-clock columns.
///
/// Fails if a shard takes another share, if the campaign id depends on --jobs or --out, if the
/// merge loses, repeats or reorders a run, or if its tables differ from the unsharded ones.
#[test]
fn merged_shards_write_the_tables_of_an_unsharded_run() {
    let dir = tempfile::tempdir().unwrap();
    let cases = cases_file(dir.path());
    let campaign = [
        "batch",
        "missions/maze.json",
        "missions/saw.json",
        "missions/double_pillar.json",
        "--cases",
        path(&cases),
        "--seeds",
        "2",
        "--mocap-noise-mm",
        "1",
        "-q",
    ];
    let whole = dir.path().join("whole");
    let unsharded = quadpilot(&[&campaign[..], &["--out", path(&whole)]].concat(), &[]);
    assert!(matches!(unsharded.code, Some(0 | 1)), "{unsharded:?}");
    let runs = runs_without_wall_clock(&whole);
    assert_eq!(runs.len(), 12);
    // The seeds differ (else the comparison below proves less than it says).
    assert_ne!(runs[0]["row"]["rms_error_m"], runs[1]["row"]["rms_error_m"]);
    assert_eq!(runs[2]["row"]["case"], "+20 % mass");
    let md = std::fs::read_to_string(whole.join("batch.md")).unwrap();
    assert!(md.contains("| maze | +20 % mass | 2 |"), "{md}");

    for n in [1usize, 3, 16] {
        let mut dirs = Vec::new();
        for i in 0..n {
            let d = dir.path().join(format!("n{n}/shard-{i}"));
            let shard = format!("{i}/{n}");
            let r = quadpilot(
                &[
                    &campaign[..],
                    &["--shard", &shard, "--jobs", "1", "--out", path(&d)],
                ]
                .concat(),
                &[],
            );
            assert!(matches!(r.code, Some(0 | 1)), "{r:?}");
            assert_eq!(manifest(&d)["shard"], shard.as_str());
            let indices: Vec<u64> = runs_without_wall_clock(&d)
                .iter()
                .map(|l| l["index"].as_u64().unwrap())
                .collect();
            let expected: Vec<u64> = (0..12).filter(|k| k % n as u64 == i as u64).collect();
            assert_eq!(indices, expected, "shard {shard}");
            dirs.push(d);
        }
        let out = dir.path().join(format!("n{n}/merged"));
        let merge_args: Vec<&str> = ["merge"]
            .into_iter()
            .chain(dirs.iter().map(|d| path(d)))
            .chain(["--out", path(&out)])
            .collect();
        let merged = quadpilot(&merge_args, &[]);
        assert_eq!(merged.code, unsharded.code, "N = {n}: {merged:?}");
        assert_eq!(
            csv_without_wall_clock(&out),
            csv_without_wall_clock(&whole),
            "N = {n}: batch.csv"
        );
        assert_eq!(
            md_without_wall_clock(&out),
            md_without_wall_clock(&whole),
            "N = {n}: batch.md"
        );
        assert_eq!(runs_without_wall_clock(&out), runs, "N = {n}: runs.jsonl");
    }
}

/// Random forests are written under each shard's own `--out`; the merged tables still name
/// them as the unsharded run does (`forests/forest_N.json`), so they are equal apart from the
/// wall-clock columns (review S4: the `file` column showed each shard's path).
#[test]
fn merged_random_forest_shards_name_their_forests_as_an_unsharded_run() {
    let dir = tempfile::tempdir().unwrap();
    let campaign = ["batch", "--random-forests", "3", "--seed", "40", "-q"];
    let whole = dir.path().join("whole");
    let unsharded = quadpilot(&[&campaign[..], &["--out", path(&whole)]].concat(), &[]);
    assert!(matches!(unsharded.code, Some(0 | 1)), "{unsharded:?}");
    let rows = csv_without_wall_clock(&whole);
    assert_eq!(rows.len(), 4, "{rows:?}");
    let file = rows[0].iter().position(|h| h == "file").unwrap();
    assert_eq!(rows[1][file], "forests/forest_40.json");
    let mut dirs = Vec::new();
    for i in 0..2 {
        let d = dir.path().join(format!("shard-{i}"));
        let shard = format!("{i}/2");
        let r = quadpilot(
            &[&campaign[..], &["--shard", &shard, "--out", path(&d)]].concat(),
            &[],
        );
        assert!(matches!(r.code, Some(0 | 1)), "{r:?}");
        dirs.push(d);
    }
    let out = dir.path().join("merged");
    let merged = quadpilot(
        &["merge", path(&dirs[0]), path(&dirs[1]), "--out", path(&out)],
        &[],
    );
    assert_eq!(merged.code, unsharded.code, "{merged:?}");
    assert_eq!(csv_without_wall_clock(&out), rows);
    assert_eq!(md_without_wall_clock(&out), md_without_wall_clock(&whole));
}

/// Shards that are not one whole campaign, and shard indices that are not a shard, are bad
/// input (exit 2) with a message that says what is wrong; the scheduler's variables choose the
/// shard when no flag does, and the flag wins over them.
///
/// Fails if a merge with a shard missing or merged twice, or of two campaigns, writes tables;
/// if `--shard` accepts an index out of range, a zero count or garbage; or if a Kubernetes index
/// is read wrongly or overrides `--shard`.
#[test]
fn merge_refuses_what_is_not_one_campaign_and_bad_shards_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let campaign = [
        "batch",
        "missions/saw.json",
        "--seeds",
        "3",
        "--mocap-noise-mm",
        "1",
        "-q",
    ];
    let shard_dir = |name: &str, i: usize| dir.path().join(format!("{name}-{i}"));
    for i in 0..3 {
        let shard = format!("{i}/3");
        let d = shard_dir("a", i);
        let r = quadpilot(
            &[&campaign[..], &["--shard", &shard, "--out", path(&d)]].concat(),
            &[],
        );
        assert_eq!(r.code, Some(0), "{r:?}");
    }
    let a = |i: usize| shard_dir("a", i).to_str().unwrap().to_string();
    let out = dir.path().join("merged");
    let merge = |dirs: &[String]| {
        let args: Vec<&str> = ["merge"]
            .into_iter()
            .chain(dirs.iter().map(String::as_str))
            .chain(["--out", path(&out)])
            .collect();
        quadpilot(&args, &[])
    };
    let refused = |r: Ran, says: &str| {
        assert_eq!(r.code, Some(2), "{r:?}");
        assert!(r.stderr.contains(says), "expected {says:?}: {}", r.stderr);
        assert!(
            !out.join("batch.csv").exists(),
            "a refused merge wrote tables"
        );
    };
    refused(
        merge(&[a(0), a(2)]),
        "missing 1 of the campaign's 3 runs (indices 1)",
    );
    refused(merge(&[a(0), a(1), a(1), a(2)]), "is in both");
    // The same missions and seeds under another option are another campaign.
    let other = shard_dir("b", 1);
    let r = quadpilot(
        &[
            "batch",
            "missions/saw.json",
            "--seeds",
            "3",
            "--mocap-noise-mm",
            "2",
            "-q",
            "--shard",
            "1/3",
            "--out",
            path(&other),
        ],
        &[],
    );
    assert_eq!(r.code, Some(0), "{r:?}");
    refused(
        merge(&[a(0), path(&other).into(), a(2)]),
        "cannot merge shards of different campaigns",
    );
    refused(merge(&[a(0), path(dir.path()).into()]), "shard.json");
    // A crafted manifest claiming 10¹² runs is an error, not an allocation abort.
    let crafted = shard_dir("c", 0);
    std::fs::create_dir_all(&crafted).unwrap();
    let mut m = manifest(&shard_dir("a", 0));
    m["runs"] = serde_json::json!(1_000_000_000_000u64);
    std::fs::write(crafted.join("shard.json"), m.to_string()).unwrap();
    std::fs::copy(
        shard_dir("a", 0).join("runs.jsonl"),
        crafted.join("runs.jsonl"),
    )
    .unwrap();
    refused(merge(&[path(&crafted).into()]), "another campaign");
    // A case whose values `fly` would refuse is refused before anything flies, exit 2.
    for (bad, says) in [
        (
            r#"[{"name": "heavy", "mass_scale": 9}]"#,
            "--mass-scale must be between",
        ),
        (r#"[{"name": "lossy", "loss": 5}]"#, "lossy"),
    ] {
        let f = dir.path().join("bad_cases.json");
        std::fs::write(&f, bad).unwrap();
        let r = quadpilot(
            &[
                "batch",
                "missions/saw.json",
                "--cases",
                path(&f),
                "-q",
                "--out",
                path(&dir.path().join("bad")),
            ],
            &[],
        );
        assert_eq!(r.code, Some(2), "{bad}: {r:?}");
        assert!(r.stderr.contains(says), "{bad}: {}", r.stderr);
        assert!(!dir.path().join("bad/batch.csv").exists(), "{bad}: it flew");
    }
    let whole = merge(&[a(2), a(0), a(1)]);
    assert_eq!(whole.code, Some(0), "{whole:?}");
    assert!(whole.stdout.contains("3/3 runs ok"), "{}", whole.stdout);

    let out_dir = dir.path().join("never");
    let batch = |extra: &[&str], env: &[(&str, &str)]| {
        quadpilot(
            &[&campaign[..], extra, &["--out", path(&out_dir)]].concat(),
            env,
        )
    };
    for bad in ["3/3", "0/0", "x/3", "1", "1/", "-1/3"] {
        let r = batch(&[&format!("--shard={bad}")], &[]);
        assert_eq!(r.code, Some(2), "--shard {bad}: {r:?}");
        assert!(
            r.stderr.contains("expected I/N"),
            "--shard {bad}: {}",
            r.stderr
        );
    }
    for (env, says) in [
        (
            &[("JOB_COMPLETION_INDEX", "1")][..],
            "QUADPILOT_SHARD_COUNT",
        ),
        (
            &[
                ("SLURM_ARRAY_TASK_ID", "3"),
                ("SLURM_ARRAY_TASK_COUNT", "3"),
            ][..],
            "out of range",
        ),
        (
            &[("SLURM_ARRAY_TASK_ID", "1")][..],
            "SLURM_ARRAY_TASK_COUNT",
        ),
    ] {
        let r = batch(&[], env);
        assert_eq!(r.code, Some(2), "{env:?}: {r:?}");
        assert!(r.stderr.contains(says), "{env:?}: {}", r.stderr);
    }
    assert!(!out_dir.exists(), "a refused shard flew");

    // A Kubernetes Indexed Job's pod 1 of 3 is shard 1/3 (the runs of --shard 1/3), and
    // --shard wins over the environment.
    let k8s = [
        ("JOB_COMPLETION_INDEX", "1"),
        ("QUADPILOT_SHARD_COUNT", "3"),
    ];
    let pod = dir.path().join("pod-1");
    assert_eq!(
        quadpilot(&[&campaign[..], &["--out", path(&pod)]].concat(), &k8s).code,
        Some(0)
    );
    assert_eq!(manifest(&pod), manifest(&shard_dir("a", 1)));
    let flagged = dir.path().join("flagged");
    let r = quadpilot(
        &[&campaign[..], &["--shard", "2/3", "--out", path(&flagged)]].concat(),
        &k8s,
    );
    assert_eq!(r.code, Some(0), "{r:?}");
    assert_eq!(manifest(&flagged)["shard"], "2/3");
}

/// `docs/cluster/slurm_robustness.sbatch` as Slurm runs it: its array tasks (here `--array=1-3`,
/// so SLURM_ARRAY_TASK_ID 1, 2, 3 with SLURM_ARRAY_TASK_MIN 1), then its merge step, with one
/// seed; its `local` mode flies the same campaign unsharded. The merge must write the local
/// run's tables: the README's robustness campaign, 3 missions × 6 conditions.
///
/// Fails if the script's tasks do not cover the campaign once (a 1-based array read as
/// 0-based would leave shard 0 out and refuse index 3), or if its merge is not the local table.
#[test]
fn the_slurm_script_flies_the_robustness_campaign_as_an_array() {
    let dir = tempfile::tempdir().unwrap();
    let script = common::root().join("docs/cluster/slurm_robustness.sbatch");
    let run_script = |arg: Option<&str>, out: &Path, env: &[(&str, &str)]| {
        let mut c = std::process::Command::new("bash");
        c.current_dir(common::root()).arg(&script).args(arg);
        for v in SCHEDULER_VARS {
            c.env_remove(v);
        }
        c.env("QUADPILOT", env!("CARGO_BIN_EXE_quadpilot"))
            .env("OUT", out)
            .env("SEEDS", "1")
            .envs(env.iter().copied());
        run_command(c, &format!("slurm_robustness.sbatch {arg:?} {env:?}"))
    };
    let array = dir.path().join("array");
    for id in ["1", "2", "3"] {
        let task = [
            ("SLURM_ARRAY_TASK_ID", id),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_CPUS_PER_TASK", "1"),
        ];
        let r = run_script(None, &array, &task);
        assert_eq!(r.code, Some(0), "task {id}: {r:?}");
        let shard = format!("{}/3", id.parse::<usize>().unwrap() - 1);
        assert_eq!(
            manifest(&array.join(format!("shard-{id}")))["shard"],
            shard.as_str()
        );
    }
    let merged = run_script(Some("merge"), &array, &[]);
    assert_eq!(merged.code, Some(0), "{merged:?}");
    let local = dir.path().join("local");
    let r = run_script(Some("local"), &local, &[]);
    assert_eq!(r.code, Some(0), "{r:?}");
    let table = csv_without_wall_clock(&array);
    assert_eq!(table.len(), 1 + 18, "3 missions × 6 conditions × 1 seed");
    assert_eq!(table, csv_without_wall_clock(&local));
    assert_eq!(md_without_wall_clock(&array), md_without_wall_clock(&local));
    let md = std::fs::read_to_string(array.join("batch.md")).unwrap();
    for case in [
        "nominal",
        "+20 % mass",
        "5 % setpoint loss",
        "wind 1.1 m/s + 0.3 m/s gusts",
    ] {
        assert!(
            md.contains(&format!("| over_under | {case} | 1 | 1 |")),
            "{case}: {md}"
        );
    }
    assert!(
        md.contains("| all | | 18 | 18 | 100.0 % (82.4–100.0 %) |"),
        "{md}"
    );
}

/// `docs/cluster/k8s_robustness.yaml`'s shard pod runs the campaign of the Slurm script: its
/// container command (the folded shell line), run with the variables the Job gives pod 0 —
/// JOB_COMPLETION_INDEX, and QUADPILOT_SHARD_COUNT equal to `completions` — writes the shard the
/// Slurm script's task 0 of as many tasks writes (same campaign id, same runs), into the
/// directory the merge Job reads. (No YAML parser is a dependency: the lines are found as text.)
///
/// Fails if the manifest's count and completions disagree, if its command does not parse or
/// flies another campaign than the Slurm script, or if the merge Job reads other directories.
#[test]
fn the_kubernetes_job_flies_the_campaign_of_the_slurm_script() {
    let yaml =
        std::fs::read_to_string(common::root().join("docs/cluster/k8s_robustness.yaml")).unwrap();
    let lines: Vec<&str> = yaml.lines().collect();
    let value_after = |key: &str| -> String {
        let i = lines
            .iter()
            .position(|l| l.trim() == key)
            .unwrap_or_else(|| panic!("no {key:?}"));
        let v = lines[i + 1].trim();
        v.strip_prefix("value: ")
            .unwrap_or_else(|| panic!("{key:?}: {v:?}"))
            .trim_matches('"')
            .to_string()
    };
    let completions: usize = lines
        .iter()
        .find_map(|l| l.trim().strip_prefix("completions: "))
        .expect("completions")
        .parse()
        .unwrap();
    let count = value_after("- name: QUADPILOT_SHARD_COUNT");
    assert_eq!(
        count,
        completions.to_string(),
        "QUADPILOT_SHARD_COUNT ≠ completions"
    );
    assert!(yaml.contains("completionMode: Indexed"));
    // The shard container's folded command: the lines under `- >-`, joined by spaces.
    let start = lines
        .iter()
        .position(|l| l.trim() == "- >-")
        .expect("a folded command")
        + 1;
    let indent = |l: &str| l.len() - l.trim_start().len();
    let body: Vec<&str> = lines[start..]
        .iter()
        .take_while(|l| indent(l) >= indent(lines[start]) && !l.trim().is_empty())
        .map(|l| l.trim())
        .collect();
    let command = body.join(" ");
    assert!(
        command.contains("--out /results/robustness/shard-$JOB_COMPLETION_INDEX"),
        "{command}"
    );
    assert!(yaml.contains("quadpilot merge /results/robustness/shard-* --out /results/robustness"));

    let dir = tempfile::tempdir().unwrap();
    let command = command
        .replacen(
            "quadpilot ",
            &format!("{} ", env!("CARGO_BIN_EXE_quadpilot")),
            1,
        )
        .replace("/results/", &format!("{}/", path(dir.path())));
    let mut c = std::process::Command::new("sh");
    c.current_dir(common::root()).args(["-c", &command]);
    for v in SCHEDULER_VARS {
        c.env_remove(v);
    }
    c.env("JOB_COMPLETION_INDEX", "0")
        .env("QUADPILOT_SHARD_COUNT", &count);
    let pod = run_command(c, "k8s shard pod 0");
    assert_eq!(pod.code, Some(0), "{pod:?}");

    let mut c = std::process::Command::new("bash");
    c.current_dir(common::root())
        .arg(common::root().join("docs/cluster/slurm_robustness.sbatch"));
    for v in SCHEDULER_VARS {
        c.env_remove(v);
    }
    let slurm_out = dir.path().join("slurm");
    c.env("QUADPILOT", env!("CARGO_BIN_EXE_quadpilot"))
        .env("OUT", &slurm_out)
        .env_remove("SEEDS")
        .env("SLURM_ARRAY_TASK_ID", "0")
        .env("SLURM_ARRAY_TASK_COUNT", &count)
        .env("SLURM_CPUS_PER_TASK", "2");
    let task = run_command(c, "slurm task 0");
    assert_eq!(task.code, Some(0), "{task:?}");

    let pod_dir = dir.path().join("robustness/shard-0");
    let task_dir = slurm_out.join("shard-0");
    assert_eq!(manifest(&pod_dir), manifest(&task_dir));
    assert_eq!(manifest(&pod_dir)["shard"], format!("0/{count}"));
    assert_eq!(
        runs_without_wall_clock(&pod_dir).len(),
        runs_without_wall_clock(&task_dir).len()
    );
}
