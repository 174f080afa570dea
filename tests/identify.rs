//! `quadpilot identify` through the real binary: logs flown by the SITL (over the MAVLink
//! pipeline, as `fly --out` writes them) with secret vehicle parameters are recovered, the fitted
//! vehicle flies the secret vehicle's step response, a lab-layout CSV of the same flight gives the
//! same figures, and bad logs are refused with exit 2.

mod common;

use common::{num, run};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A secret vehicle: the preset with a different mass and motor lag, flown with this setpoint
/// latency.
struct Secret {
    name: &'static str,
    mass_scale: f64,
    tau: f64,
    latency_ms: f64,
}

const SECRETS: [Secret; 2] = [
    Secret {
        name: "heavy_slow",
        mass_scale: 1.2,
        tau: 0.09,
        latency_ms: 20.0,
    },
    Secret {
        name: "light_fast",
        mass_scale: 0.85,
        tau: 0.04,
        latency_ms: 20.0,
    },
];

fn write_secret(dir: &Path, s: &Secret) -> PathBuf {
    let path = dir.join(format!("{}.json", s.name));
    let v = serde_json::json!({
        "preset": "crazyflie",
        "mass": 0.030 * s.mass_scale,
        "motor_time_constant": s.tau,
    });
    std::fs::write(&path, v.to_string()).unwrap();
    path
}

/// Fly the maze with `args` (UDP, the default pipeline) and return the log's path.
fn fly_log(dir: &Path, args: &[&str]) -> PathBuf {
    let out = dir.to_str().unwrap();
    let ran = run(&[&["fly", "missions/maze.json", "--json", "--out", out], args].concat());
    assert_eq!(ran.code, Some(0), "the secret flight must reach the goal");
    dir.join("flight.csv")
}

fn identify_json(log: &Path, extra: &[&str]) -> Value {
    let ran = run(&[&["identify", log.to_str().unwrap(), "--json"], extra].concat());
    assert_eq!(ran.code, Some(0), "identify failed: {}", ran.stderr);
    serde_json::from_str(ran.stdout.trim()).expect("one JSON object")
}

fn assert_recovered(v: &Value, s: &Secret) {
    let mass = num(v, "mass_kg");
    let tau = num(v, "motor_tau_s");
    let lat = num(v, "latency_s");
    assert!(
        (mass / (0.030 * s.mass_scale) - 1.0).abs() < 0.10,
        "{}: mass {mass}",
        s.name
    );
    assert!(
        (num(v, "mass_scale") / s.mass_scale - 1.0).abs() < 0.10,
        "{}: {v}",
        s.name
    );
    assert!((tau / s.tau - 1.0).abs() < 0.25, "{}: tau {tau}", s.name);
    assert!(
        (lat - s.latency_ms / 1e3).abs() < 0.010,
        "{}: latency {lat}",
        s.name
    );
    assert!(num(&v["residuals"], "r2") > 0.99, "{v}");
    assert_eq!(v["drag"].as_array().map(Vec::len), Some(3), "{v}");
}

/// `step --json` metrics.
fn step(args: &[&str]) -> Value {
    let ran = run(&[&["step", "--json"], args].concat());
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let v: Value = serde_json::from_str(ran.stdout.trim()).unwrap();
    v["metrics"].clone()
}

#[test]
fn secret_vehicles_are_recovered_and_fly_the_same_step() {
    let tmp = tempfile::tempdir().unwrap();
    for s in &SECRETS {
        let secret = write_secret(tmp.path(), s);
        let dir = tmp.path().join(s.name);
        let latency = s.latency_ms.to_string();
        let log = fly_log(
            &dir,
            &[
                "--vehicle",
                secret.to_str().unwrap(),
                "--latency-ms",
                &latency,
            ],
        );
        let fitted = dir.join("fitted.json");
        let v = identify_json(&log, &["--out", fitted.to_str().unwrap()]);
        assert_recovered(&v, s);
        assert_eq!(v["layout"], "quadpilot");
        let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "drag",
                "latency_s",
                "layout",
                "mass_kg",
                "mass_scale",
                "motor_tau_s",
                "residuals",
                "samples"
            ]
        );

        // The fitted vehicle file flies, and its step is the secret vehicle's. The seed's gains
        // make the step slow enough for the latency and lag to show (the tuned gains' step
        // barely depends on them).
        for axis in ["x", "z"] {
            let truth = step(&[
                "--axis",
                axis,
                "--gains",
                "seed",
                "--vehicle",
                secret.to_str().unwrap(),
                "--latency-ms",
                &latency,
            ]);
            let fit = step(&[
                "--axis",
                axis,
                "--gains",
                "seed",
                "--vehicle",
                fitted.to_str().unwrap(),
            ]);
            // Within 1 % on rise time, 3 % on delay, half a point of overshoot; the nominal
            // vehicle, flown without the latency, misses by more (so the match is the fit's).
            let nominal = step(&["--axis", axis, "--gains", "seed"]);
            let close = |x: &Value, y: &Value| {
                let rel = |m: &str| (num(x, m) / num(y, m) - 1.0).abs();
                rel("rise_time_s") < 0.01
                    && rel("delay_s") < 0.03
                    && (num(x, "overshoot") - num(y, "overshoot")).abs() < 0.005
            };
            assert!(
                close(&fit, &truth),
                "{} {axis}: secret {truth} fitted {fit}",
                s.name
            );
            assert!(
                !close(&nominal, &truth),
                "{} {axis}: nominal {nominal}",
                s.name
            );
        }
    }
}

/// The model-mismatch flags (the controller believes the nominal vehicle, the simulator flies
/// another): the fit recovers what was flown, not what was believed.
#[test]
fn a_mismatched_belief_does_not_fool_the_fit() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Secret {
        name: "believed_nominal",
        mass_scale: 1.2,
        tau: 0.09,
        latency_ms: 20.0,
    };
    let log = fly_log(
        tmp.path(),
        &[
            "--mass-scale",
            "1.2",
            "--motor-lag",
            "0.09",
            "--latency-ms",
            "20",
        ],
    );
    assert_recovered(&identify_json(&log, &[]), &s);
}

/// Rewrite a `flight.csv` in the lab layout (README, "Identify your lab"): the motion capture,
/// the gyro and what was sent, with the normalised thrust only.
fn to_lab_layout(flight_csv: &Path, out: &Path, euler: bool) {
    let mut rd = csv::Reader::from_path(flight_csv).unwrap();
    let h = rd.headers().unwrap().clone();
    let col = |n: &str| h.iter().position(|c| c == n).unwrap();
    let pick = [
        "t_s",
        "x_m",
        "y_m",
        "z_m",
        if euler { "roll_rad" } else { "qw_1" },
        if euler { "pitch_rad" } else { "qx_1" },
        if euler { "yaw_rad" } else { "qy_1" },
        "qz_1",
        "p_rad_s",
        "q_rad_s",
        "r_rad_s",
        "thrust_norm_1",
        "r_des_rad_s",
    ];
    let mut text = String::new();
    let names = if euler {
        "time_s,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad,gx_rad_s,gy_rad_s,gz_rad_s,cmd_thrust_norm,cmd_yaw_rate_rad_s"
    } else {
        "time_s,x_m,y_m,z_m,qw,qx,qy,qz,gx_rad_s,gy_rad_s,gz_rad_s,cmd_thrust_norm,cmd_yaw_rate_rad_s"
    };
    writeln!(text, "{names}").unwrap();
    for rec in rd.records() {
        let rec = rec.unwrap();
        let row: Vec<&str> = pick
            .iter()
            .filter(|n| !(euler && **n == "qz_1"))
            .map(|n| &rec[col(n)])
            .collect();
        writeln!(text, "{}", row.join(",")).unwrap();
    }
    std::fs::write(out, text).unwrap();
}

#[test]
fn the_lab_layout_gives_the_same_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let s = &SECRETS[0];
    let secret = write_secret(tmp.path(), s);
    let log = fly_log(
        &tmp.path().join("flight"),
        &["--vehicle", secret.to_str().unwrap(), "--latency-ms", "20"],
    );
    let ours = identify_json(&log, &[]);
    let human = run(&["identify", log.to_str().unwrap()]);
    assert_eq!(human.code, Some(0));
    for needle in ["mass", "motor time const", "latency", "linear drag", "R²"] {
        assert!(human.stdout.contains(needle), "{needle}: {}", human.stdout);
    }
    for euler in [false, true] {
        let lab = tmp.path().join(format!("lab_{euler}.csv"));
        to_lab_layout(&log, &lab, euler);
        let v = identify_json(&lab, &[]);
        assert_eq!(v["layout"], "lab");
        assert_recovered(&v, s);
        for f in ["mass_kg", "motor_tau_s"] {
            assert!(
                (num(&v, f) / num(&ours, f) - 1.0).abs() < 0.02,
                "{f}: lab {v} ours {ours}"
            );
        }
        assert!((num(&v, "latency_s") - num(&ours, "latency_s")).abs() <= 0.002);
    }
}

/// A lab log written by the test: `rows` of (t, z, thrust_norm), level attitude.
fn lab_csv(rows: impl Iterator<Item = (f64, f64, f64)>) -> String {
    let mut s = String::from("time_s,x_m,y_m,z_m,qw,qx,qy,qz,cmd_thrust_norm\n");
    for (t, z, u) in rows {
        writeln!(s, "{t},0,0,{z},1,0,0,0,{u}").unwrap();
    }
    s
}

#[test]
fn bad_logs_exit_2_with_a_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let hover_u = 0.030 * 9.81 / 0.575;
    let hover = |n: usize| (0..n).map(move |i| (i as f64 * 0.01, 1.0, hover_u));
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "missing_column",
            "time_s,x_m,y_m,qw,qx,qy,qz,cmd_thrust_norm\n0,0,0,1,0,0,0,0.5\n".into(),
            "missing column `z_m`",
        ),
        (
            "no_thrust",
            "time_s,x_m,y_m,z_m,qw,qx,qy,qz\n0,0,0,1,1,0,0,0\n".into(),
            "cmd_thrust_N",
        ),
        (
            "no_time",
            "when,x_m,y_m,z_m\n0,0,0,0\n".into(),
            "no time column",
        ),
        ("too_few", lab_csv(hover(40)), "too few samples"),
        (
            "backwards",
            lab_csv(
                hover(600)
                    .enumerate()
                    .map(|(i, (t, z, u))| (if i == 300 { 2.5 } else { t }, z, u)),
            ),
            "not strictly increasing",
        ),
        (
            "nan",
            lab_csv(hover(600)).replacen(",1,1,0,0,0,", ",NaN,1,0,0,0,", 1),
            "not finite",
        ),
        (
            "not_a_number",
            lab_csv(hover(600)).replacen(",1,1,0,0,0,", ",one,1,0,0,0,", 1),
            "not a number",
        ),
        ("hover_only", lab_csv(hover(1000)), "not identifiable"),
    ];
    for (name, text, needle) in cases {
        let path = tmp.path().join(format!("{name}.csv"));
        std::fs::write(&path, text).unwrap();
        let ran = run(&["identify", path.to_str().unwrap(), "--json"]);
        assert_eq!(ran.code, Some(2), "{name}: {}", ran.stderr);
        assert!(ran.stderr.contains(needle), "{name}: {}", ran.stderr);
        assert!(ran.stdout.is_empty(), "{name}: {}", ran.stdout);
    }
    let ran = run(&["identify", "no/such/log.csv"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
}
