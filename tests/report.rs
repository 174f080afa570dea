//! Flight reports, logs, step tests and batches, as a user gets them from the real binary: the
//! files exist and parse, and their content agrees with the run.

use mavlink::dialects::common::MavMessage;
use quadpilot::report::csv::COLUMNS;
use quadpilot::step_response::step_metrics;
use quadpilot::tlog::TlogReader;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_quadpilot"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn run(args: &[&str]) -> std::process::Output {
    let out = bin()
        .args(args)
        .output()
        .expect("the quadpilot binary runs");
    eprintln!(
        "$ quadpilot {}\n{}{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn assert_png(p: &Path) {
    let bytes = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert!(bytes.len() > 5_000, "{} is suspiciously small", p.display());
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        p.display()
    );
}

fn assert_svg(p: &Path) {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert!(text.contains("<svg"), "{} has no <svg>", p.display());
    assert!(
        text.trim_end().ends_with("</svg>"),
        "{} is truncated",
        p.display()
    );
    assert!(
        text.contains("<text"),
        "{} has no text (titles, labels)",
        p.display()
    );
}

/// ENU position from a LOCAL_POSITION_NED's x, y, z (x_ned = y_enu, y_ned = x_enu, z_ned = −z).
fn enu(x: f64, y: f64, z: f64) -> [f64; 3] {
    [y, x, -z]
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

/// The Python with pymavlink: `QUADPILOT_PYTHON` (set by scripts/test.sh), else a `python3` that
/// imports pymavlink. Neither is a failure, not a skip: the tlog must be proven readable.
fn python_with_pymavlink() -> PathBuf {
    let candidates: Vec<PathBuf> = std::env::var_os("QUADPILOT_PYTHON")
        .map(PathBuf::from)
        .into_iter()
        .chain([
            Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"),
            PathBuf::from("python3"),
        ])
        .collect();
    for py in &candidates {
        let ok = Command::new(py)
            .args(["-c", "import pymavlink"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if ok {
            return py.clone();
        }
    }
    panic!(
        "no Python with pymavlink (tried {candidates:?}): run scripts/test.sh, which installs \
         tests/requirements.txt into .venv and sets QUADPILOT_PYTHON"
    );
}

struct FlownReport {
    dir: tempfile::TempDir,
    summary: Value,
}

fn fly_with_report(args: &[&str]) -> FlownReport {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().to_str().unwrap().to_string();
    let mut a = vec!["fly"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--out", &out_dir]);
    let out = run(&a);
    assert_eq!(out.status.code(), Some(0), "fly failed");
    let summary = read_json(&dir.path().join("summary.json"));
    FlownReport { dir, summary }
}

fn check_report_files(r: &FlownReport) {
    for stem in ["map_top", "map_side", "map_3d", "tracking", "actuators"] {
        assert_png(&r.dir.path().join(format!("{stem}.png")));
        assert_svg(&r.dir.path().join(format!("{stem}.svg")));
    }
    let files = r.summary["report_files"].as_array().expect("report_files");
    assert!(files.len() >= 12, "{files:?}");
}

/// Rows of flight.csv as numbers, checking the header.
fn read_csv(p: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header, COLUMNS, "CSV header");
    lines
        .map(|l| {
            let row: Vec<f64> = l.split(',').map(|c| c.parse::<f64>().unwrap()).collect();
            assert_eq!(row.len(), COLUMNS.len(), "row {l}");
            row
        })
        .collect()
}

fn col(name: &str) -> usize {
    COLUMNS.iter().position(|c| *c == name).unwrap()
}

fn check_csv_and_tlog(r: &FlownReport) {
    let summary = &r.summary;
    let final_pos: Vec<f64> = summary["final_position_m"]
        .as_array()
        .expect("final_position_m in summary.json")
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let final_pos = [final_pos[0], final_pos[1], final_pos[2]];

    // CSV: one row per control tick (100 Hz from t = 0 to the end of the flight).
    let rows = read_csv(&r.dir.path().join("flight.csv"));
    let sim_time = summary["sim_time_s"].as_f64().unwrap();
    let expected_rows = (sim_time / 0.01).round() as usize + 1;
    assert_eq!(rows.len(), expected_rows, "rows vs sim_time_s {sim_time}");
    let t = col("t_s");
    for w in rows.windows(2) {
        let dt = w[1][t] - w[0][t];
        assert!(
            (dt - 0.01).abs() < 1e-6,
            "tick spacing {dt} at t = {}",
            w[0][t]
        );
    }
    let last = rows.last().unwrap();
    let truth = [
        last[col("x_true_m")],
        last[col("y_true_m")],
        last[col("z_true_m")],
    ];
    assert!(close(truth, final_pos, 1e-9), "{truth:?} vs {final_pos:?}");
    if summary["reached_goal"] == true {
        let e = last[col("error_m")];
        assert!(e < 0.06, "final tracking error {e}");
    }

    // The tlog, read back by our reader: one state per tick, ending where summary.json says.
    let tlog = r.dir.path().join("vehicle.tlog");
    let recs = TlogReader::open(&tlog).unwrap().read_all().unwrap();
    let mut positions = Vec::new();
    let mut setpoints = 0;
    let mut last_us = 0;
    for rec in &recs {
        assert!(rec.time_us >= last_us, "timestamps go back");
        last_us = rec.time_us;
        match &rec.message {
            MavMessage::LOCAL_POSITION_NED(p) => {
                positions.push(enu(p.x as f64, p.y as f64, p.z as f64))
            }
            MavMessage::SET_ATTITUDE_TARGET(_) => setpoints += 1,
            _ => {}
        }
    }
    assert_eq!(positions.len(), rows.len());
    assert_eq!(setpoints, rows.len());
    let replayed = *positions.last().unwrap();
    // float32 on the wire; no mocap noise in these flights.
    assert!(
        close(replayed, final_pos, 1e-4),
        "tlog ends at {replayed:?}, summary {final_pos:?}"
    );

    // pymavlink's mavlogdump reads the same file and ends at the same place.
    let py = python_with_pymavlink();
    let out = Command::new(&py)
        .env("MAVLINK20", "1")
        .args(["-m", "pymavlink.tools.mavlogdump", "--format", "json"])
        .args(["--types", "LOCAL_POSITION_NED"])
        .arg(&tlog)
        .output()
        .expect("mavlogdump runs");
    assert!(
        out.status.success(),
        "mavlogdump failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let dumped: Vec<Value> = stdout
        .lines()
        .filter(|l| l.trim_start().starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        dumped.len(),
        rows.len(),
        "mavlogdump LOCAL_POSITION_NED count"
    );
    let d = &dumped.last().unwrap()["data"];
    let from_py = enu(
        d["x"].as_f64().unwrap(),
        d["y"].as_f64().unwrap(),
        d["z"].as_f64().unwrap(),
    );
    assert!(
        close(from_py, final_pos, 1e-4),
        "mavlogdump ends at {from_py:?}, summary {final_pos:?}"
    );
    let ts = dumped.last().unwrap()["meta"]["timestamp"]
        .as_f64()
        .unwrap();
    assert!(ts > 0.0 && ts < sim_time + 1.0, "sim-time stamp {ts}");
}

#[test]
fn fly_out_over_udp_writes_plots_csv_and_a_tlog_that_replays() {
    let r = fly_with_report(&["missions/double_pillar.json"]);
    check_report_files(&r);
    check_csv_and_tlog(&r);
}

#[test]
fn fly_out_in_process_maze_report() {
    let r = fly_with_report(&["missions/maze.json", "--in-process"]);
    check_report_files(&r);
    check_csv_and_tlog(&r);
}

/// Issue 12 item 9: the map pictures of a flight over an out-of-date map show what the
/// autopilot learned against the truth it did not know, and where it replanned.
///
/// Fails if the pictures show the plan instead of what was discovered: the replan markers
/// (teal) must be exactly one per replan in `summary.json` plus the legend's, the learned
/// cells (orange) and the outline of the unknown wall (purple) must be drawn.
#[test]
fn the_map_of_a_discovering_flight_shows_what_was_learned_and_the_replans() {
    let r = fly_with_report(&[
        "tests/fixtures/unknown/double_pillar_outdated.json",
        "--in-process",
    ]);
    check_report_files(&r);
    let replans = r.summary["replans"]
        .as_u64()
        .expect("replans in summary.json");
    assert!(replans >= 1, "{}", r.summary);
    // The side views have two panels (x–z and y–z).
    for (stem, panels) in [("map_top", 1), ("map_side", 2), ("map_3d", 1)] {
        let svg = std::fs::read_to_string(r.dir.path().join(format!("{stem}.svg"))).unwrap();
        assert!(svg.contains("discovered in flight"), "{stem}: title");
        assert!(svg.contains("learned in flight"), "{stem}: legend");
        let count = |colour: &str| svg.matches(&format!("fill=\"{colour}\"")).count();
        assert_eq!(
            count("#009696") as u64,
            panels * replans + 1,
            "{stem}: replan markers"
        );
        assert!(count("#EC9628") > 10, "{stem}: learned cells");
        assert!(
            svg.contains("#781E78"),
            "{stem}: the unknown wall's outline"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Step metrics against analytic responses
// ---------------------------------------------------------------------------------------------

/// Bisection for the root of `f` in `[a, b]` (f(a), f(b) of opposite signs).
fn bisect(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let fa = f(a);
    assert!(fa * f(b) <= 0.0, "no sign change in [{a}, {b}]");
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if (f(m) > 0.0) == (fa > 0.0) {
            a = m;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}

/// Unit step response of ω²/(s² + 2ζωs + ω²), 0 < ζ < 1.
fn second_order(zeta: f64, wn: f64) -> impl Fn(f64) -> f64 {
    let wd = wn * (1.0 - zeta * zeta).sqrt();
    let k = zeta / (1.0 - zeta * zeta).sqrt();
    move |t: f64| {
        if t < 0.0 {
            0.0
        } else {
            1.0 - (-zeta * wn * t).exp() * ((wd * t).cos() + k * (wd * t).sin())
        }
    }
}

fn sample(f: &dyn Fn(f64) -> f64, dt: f64, t_end: f64) -> (Vec<f64>, Vec<f64>) {
    let n = (t_end / dt).round() as usize;
    let t: Vec<f64> = (0..=n).map(|i| i as f64 * dt).collect();
    let y = t.iter().map(|t| f(*t)).collect();
    (t, y)
}

/// The exact 2 % settling time of a unit response: the last time |y − 1| = 0.02, found on a
/// fine grid and refined by bisection on the closed form.
fn exact_settling(f: &dyn Fn(f64) -> f64, t_end: f64) -> f64 {
    let h = 1e-4;
    let mut t = t_end;
    while t > 0.0 && (f(t) - 1.0).abs() <= 0.02 {
        t -= h;
    }
    bisect(|x| (f(x) - 1.0).abs() - 0.02, t, t + h)
}

#[test]
fn step_metrics_of_a_second_order_system_match_the_analytic_values() {
    for (zeta, wn) in [(0.3, 4.0), (0.5, 5.0), (0.7, 3.0), (0.59, 6.5)] {
        let f = second_order(zeta, wn);
        let (t, y) = sample(&f, 1e-3, 20.0);
        let m = step_metrics(&t, &y, 0.0, 1.0);

        let overshoot = (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let t_peak = std::f64::consts::PI / wd;
        let t10 = bisect(|x| f(x) - 0.1, 0.0, t_peak);
        let t90 = bisect(|x| f(x) - 0.9, 0.0, t_peak);
        let t2 = bisect(|x| f(x) - 0.02, 0.0, t_peak);
        let ts = exact_settling(&f, 20.0);
        // Envelope bound: the response is inside the band once e^{-ζωt}/√(1-ζ²) ≤ 0.02.
        let envelope = -(0.02 * (1.0 - zeta * zeta).sqrt()).ln() / (zeta * wn);

        let ctx = format!("ζ = {zeta}, ω = {wn}: {m:?}");
        assert!(
            (m.overshoot - overshoot).abs() < 1e-4,
            "overshoot {overshoot}; {ctx}"
        );
        assert!(
            (m.peak_time_s - t_peak).abs() < 1.5e-3,
            "peak {t_peak}; {ctx}"
        );
        let rise = m.rise_time_s.unwrap();
        assert!(
            (rise - (t90 - t10)).abs() < 1e-4,
            "rise {}; {ctx}",
            t90 - t10
        );
        let settle = m.settling_time_s.unwrap();
        assert!((settle - ts).abs() < 2e-4, "settling {ts}; {ctx}");
        assert!(
            settle <= envelope + 1e-9,
            "settling beyond the envelope bound {envelope}"
        );
        assert!((m.delay_s.unwrap() - t2).abs() < 1e-4, "delay {t2}; {ctx}");
        assert!(m.steady_state_error < 1e-6, "{ctx}");
    }
}

#[test]
fn step_metrics_of_first_order_and_delayed_responses() {
    // y = 1 − e^{−t/τ}: rise τ ln 9, settling τ ln 50, no overshoot, 2 % after τ ln(1/0.98).
    let tau = 0.3;
    let f = move |t: f64| 1.0 - (-t / tau).exp();
    let (t, y) = sample(&f, 1e-3, 5.0);
    let m = step_metrics(&t, &y, 0.0, 1.0);
    assert!(
        (m.rise_time_s.unwrap() - tau * 9f64.ln()).abs() < 1e-4,
        "{m:?}"
    );
    // The final value is measured (mean of the last 10 %), so allow its tiny offset.
    assert!(
        (m.settling_time_s.unwrap() - tau * 50f64.ln()).abs() < 2e-3,
        "{m:?}"
    );
    // No overshoot (the measured final value is the mean of the last 10 %, a hair below 1).
    assert!(m.overshoot < 1e-5, "{m:?}");
    assert!((m.delay_s.unwrap() - tau * (1.0f64 / 0.98).ln()).abs() < 1e-4);

    // The same second-order response delayed by 0.23 s, stepping 1.0 → 0.5 (downwards), with a
    // 10 % steady-state offset: times shift by the delay; the error is measured from the target.
    let base = second_order(0.6, 5.0);
    let delay = 0.23;
    let g = |t: f64| 1.0 - 0.45 * base(t - delay);
    let (t, y) = sample(&g, 1e-3, 12.0);
    let m = step_metrics(&t, &y, 1.0, 0.5);
    let (tb, yb) = sample(&base, 1e-3, 12.0);
    let mb = step_metrics(&tb, &yb, 0.0, 1.0);
    assert!((m.rise_time_s.unwrap() - mb.rise_time_s.unwrap()).abs() < 1e-3);
    assert!((m.settling_time_s.unwrap() - mb.settling_time_s.unwrap() - delay).abs() < 2e-3);
    assert!((m.delay_s.unwrap() - mb.delay_s.unwrap() - delay).abs() < 1e-3);
    assert!((m.overshoot - mb.overshoot).abs() < 1e-4);
    assert!((m.steady_state_error - 0.05).abs() < 1e-4, "{m:?}");
    assert!((m.steady_state_fraction - 0.1).abs() < 1e-3);
}

#[test]
fn step_metrics_report_an_unsettled_response() {
    // Still ringing at the end of the window.
    let f = second_order(0.02, 3.0);
    let (t, y) = sample(&f, 1e-3, 5.0);
    let m = step_metrics(&t, &y, 0.0, 1.0);
    assert_eq!(m.settling_time_s, None, "{m:?}");
}

// ---------------------------------------------------------------------------------------------
// The step command and batches
// ---------------------------------------------------------------------------------------------

#[test]
fn step_command_prints_metrics_and_writes_the_plot() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    for axis in ["z", "y"] {
        let out = run(&[
            "step", "--axis", axis, "--size", "0.5", "--json", "--out", d,
        ]);
        assert_eq!(out.status.code(), Some(0));
        let v: Value =
            serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap())
                .unwrap();
        let m = &v["metrics"];
        let rise = m["rise_time_s"].as_f64().expect("rise time");
        assert!(rise > 0.05 && rise < 2.0, "{v}");
        assert!(m["settling_time_s"].as_f64().is_some(), "settles: {v}");
        assert!(m["steady_state_error"].as_f64().unwrap() < 0.02, "{v}");
        assert!(v["seed_table_i"]["rise_time_s"].as_f64().unwrap() == 0.4);
        assert_png(&dir.path().join(format!("step_{axis}.png")));
        assert_svg(&dir.path().join(format!("step_{axis}.svg")));
    }
    // The human table names the seed's figures.
    let out = run(&["step", "--axis", "y"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("seed Table I") && text.contains("0.23 s"),
        "{text}"
    );
}

#[test]
fn batch_flies_in_parallel_and_reports_bad_missions_in_their_row() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let out = run(&[
        "batch",
        "missions/double_pillar.json",
        "tests/fixtures/typo.json",
        "missions/saw.json",
        "--seeds",
        "2",
        "--mocap-noise-mm",
        "1",
        "--jobs",
        "2",
        "--out",
        d,
    ]);
    // A bad mission fails the batch (exit 1) but not the other runs.
    assert_eq!(out.status.code(), Some(1));
    let csv = std::fs::read_to_string(dir.path().join("batch.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 6, "{csv}");
    let bad: Vec<&&str> = rows.iter().filter(|r| r.contains("typo")).collect();
    assert_eq!(bad.len(), 2);
    assert!(bad.iter().all(|r| r.contains(",error,")), "{csv}");
    let good = rows.iter().filter(|r| r.contains(",ok,")).count();
    assert_eq!(good, 4, "{csv}");
    let md = std::fs::read_to_string(dir.path().join("batch.md")).unwrap();
    // The table (title, rule, a row per run), then a blank line and the success rates.
    let table = md.lines().take_while(|l| !l.is_empty()).count();
    assert_eq!(table, 2 + 6, "{md}");
    assert!(
        md.contains("| all | | 6 | 4 | 66.7 % (30.0–90.3 %) |"),
        "{md}"
    );
    assert!(md.starts_with("| mission |"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("4/6 runs ok"), "{stdout}");
}
