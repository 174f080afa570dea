//! Issue #6: the seed report's sim-to-lab problems reproduced in the SITL and handled by the
//! stack: model mismatch (integral action), latency (prediction), and the seed's gain lesson.

use nalgebra::Vector3;
use qp_wire::units::GRAVITY;
use quadpilot::app::orchestrate::sitl_config_for;
use quadpilot::app::{CommonArgs, SimArgs};
use quadpilot::control::Gains;
use quadpilot::flight::{self, Ending, FlyConfig, Metrics};
use quadpilot::mission;
use quadpilot::trajectory::Trajectory;
use quadpilot::vehicle::in_process::InProcessVehicle;
use std::path::Path;

mod common;

fn mission(name: &str) -> mission::Mission {
    mission::load(Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("missions/{name}.json")))
        .unwrap()
}

/// Hover at a point for `secs` with the given options; returns (t, z error) samples (truth).
fn hover(common: &CommonArgs, secs: f64) -> Vec<(f64, f64)> {
    let m = mission("double_pillar");
    let (_, cfg) = common.load(&m.source).unwrap();
    let h = SimArgs::default().harness(cfg.control_period()).unwrap();
    let sc = sitl_config_for(&m, &cfg, h, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let traj = Trajectory::hold(m.start);
    let f = flight::track(&traj, &mut v, &cfg, |t| {
        (t.t >= secs).then_some(Ending::Completed)
    })
    .unwrap();
    assert_eq!(f.ending, Ending::Completed);
    f.ticks
        .iter()
        .map(|k| (k.t, k.position().z - m.start.z))
        .collect()
}

fn worst_after(samples: &[(f64, f64)], t0: f64) -> f64 {
    samples
        .iter()
        .filter(|(t, _)| *t >= t0)
        .map(|(_, e)| e.abs())
        .fold(0.0, f64::max)
}

#[test]
fn integral_action_removes_model_mismatch_in_hover() {
    for (mass, thrust) in [(1.2, 1.0), (1.0, 0.85)] {
        let common = CommonArgs {
            mass_scale: mass,
            thrust_scale: thrust,
            ..CommonArgs::default()
        };
        let with = hover(&common, 6.0);
        let e = worst_after(&with, 3.0);
        println!(
            "mass ×{mass}, thrust ×{thrust}: worst |z error| after 3 s = {:.2} mm (peak {:.1} mm)",
            e * 1e3,
            worst_after(&with, 0.0) * 1e3
        );
        // README: ≤ 2 mm after 3 s (measured 0.47 mm and 0.44 mm).
        assert!(
            e <= 0.0025,
            "mass ×{mass} thrust ×{thrust}: z error {e} m after 3 s"
        );

        // Without the integrator the seed's steady-state error is back: the weight the thrust
        // lacks, Δa = g (1.2 − 1) or g (1/0.85 − 1), over K_p (43.6 and 38.5 mm at K_p,z 45;
        // measured 44.2 mm for the mass).
        let no_i = CommonArgs {
            ki: Some(Vector3::zeros()),
            ..common.clone()
        };
        let e0 = worst_after(&hover(&no_i, 6.0), 3.0);
        println!("   without integral: {:.1} mm", e0 * 1e3);
        let expected = GRAVITY * (mass / thrust - 1.0) / Gains::tuned().kp.z;
        assert!(
            (e0 - expected).abs() <= 0.1 * expected,
            "without integral the error should be Δa / K_p = {expected} m, got {e0}"
        );
    }
}

fn fly_maze(gains: Gains, sim: SimArgs, compensate: bool) -> Metrics {
    let m = mission("maze");
    let mut cfg = FlyConfig {
        gains,
        ..FlyConfig::default()
    };
    if compensate {
        cfg.latency = sim.known_latency();
    }
    let prep = flight::prepare(&m, &cfg).unwrap();
    let h = sim.harness(cfg.control_period()).unwrap();
    let sc = sitl_config_for(&m, &cfg, h, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let f = flight::fly(&prep, &mut v, &cfg).unwrap();
    flight::metrics(&prep, &f)
}

fn lab_latency() -> SimArgs {
    SimArgs {
        mocap_latency_ms: 30.0,
        latency_ms: 10.0,
        mocap_noise_mm: 1.0,
        seed: 7,
        ..SimArgs::default()
    }
}

#[test]
fn maze_with_lab_latency_is_flown_safely_by_prediction() {
    let m = fly_maze(Gains::tuned(), lab_latency(), true);
    println!("maze, 30 ms mocap + 10 ms radio + 1 mm noise, predicted: RMS {:.2} cm, max {:.2} cm, clearance {:.3} m",
        m.rms_error_m * 100.0, m.max_error_m * 100.0, m.min_clearance_m);
    assert!(m.reached_goal && !m.collided, "{m:?}");
    // The robustness batch's maze / latency run, the same flight: README 0.56 cm RMS.
    if let Some(off) = off_measured("maze", &m, 0.56, 1.16, 8.18) {
        panic!("maze with lab latency: {off}: {m:?}");
    }
}

#[test]
fn the_seed_gain_lesson() {
    // With delay and no prediction, the aggressive initial gains saturate and go unstable;
    // the tuned gains fly the same maze.
    let aggressive = fly_maze(Gains::aggressive(), lab_latency(), false);
    let tuned = fly_maze(Gains::tuned(), lab_latency(), false);
    println!(
        "aggressive: RMS {:.2} cm, saturated {:.0} %, {:?}; tuned: RMS {:.2} cm, saturated {:.0} %",
        aggressive.rms_error_m * 100.0,
        aggressive.saturated_fraction * 100.0,
        aggressive.ending,
        tuned.rms_error_m * 100.0,
        tuned.saturated_fraction * 100.0
    );
    assert!(tuned.reached_goal && !tuned.collided, "{tuned:?}");
    // The tuned gains fly it, at 5.1 cm RMS (measured 5.08 cm, max 7.10 cm) at the lab
    // profile's speed (1.9 m/s peak; it was 1.9 cm at the old 1 m/s): prediction matters
    // more the faster the flight.
    if let Some(off) = off_measured("maze", &tuned, 5.08, 7.10, 8.19) {
        panic!("tuned gains, lab latency, no prediction: {off}: {tuned:?}");
    }
    // The aggressive gains saturate most ticks (measured 69 %), wander (twice the path, 26 cm
    // off the reference), come within the robot radius of a wall and never settle: the loop
    // times out, and the ending reported is the collision.
    assert!(aggressive.saturated_fraction > 0.6, "{aggressive:?}");
    assert!(
        !aggressive.reached_goal && aggressive.collided && aggressive.ending == Ending::Collision,
        "{aggressive:?}"
    );
    // And without delay the aggressive gains were fine: it is the delay that breaks them.
    let no_delay = fly_maze(Gains::aggressive(), SimArgs::default(), false);
    assert!(
        no_delay.reached_goal && !no_delay.collided && no_delay.saturated_fraction < 0.05,
        "{no_delay:?}"
    );
    // Measured: 0.12 cm RMS, 0.29 cm max.
    if let Some(off) = off_measured("maze", &no_delay, 0.12, 0.29, 8.18) {
        panic!("aggressive gains without delay: {off}: {no_delay:?}");
    }
}

#[test]
fn link_faults_do_not_stop_the_maze() {
    // Issue #3: 20 ± 5 ms latency and 5 % loss on the setpoint link.
    let sim = SimArgs {
        latency_ms: 20.0,
        jitter_ms: 5.0,
        loss: 0.05,
        seed: 3,
        ..SimArgs::default()
    };
    let m = fly_maze(Gains::tuned(), sim, true);
    println!(
        "maze, 20±5 ms, 5 % loss: RMS {:.2} cm, clearance {:.3} m",
        m.rms_error_m * 100.0,
        m.min_clearance_m
    );
    assert!(m.reached_goal && !m.collided, "{m:?}");
    // Measured: 0.33 cm RMS, 0.69 cm max.
    if let Some(off) = off_measured("maze", &m, 0.33, 0.69, 8.18) {
        panic!("maze with link faults: {off}: {m:?}");
    }
}

/// What each run of [`robustness_batch`] measures (README's robustness table, from these
/// lockstep in-process flights, which are a pure function of their inputs): mission, condition,
/// RMS and max tracking error (cm), flight time (s).
const MEASURED: &[(&str, &str, f64, f64, f64)] = &[
    ("maze", "nominal", 0.18, 0.47, 8.08),
    ("maze", "latency 30+10 ms, 1 mm noise", 0.56, 1.02, 8.08),
    ("maze", "+20 % mass", 1.82, 3.73, 8.19),
    ("maze", "battery sag (60 s pack)", 0.21, 0.46, 8.08),
    ("maze", "wind 1.1 m/s + 0.3 m/s gusts", 0.68, 1.28, 8.08),
    ("maze", "5 % setpoint loss", 0.19, 0.49, 8.08),
    ("window", "nominal", 0.08, 0.33, 14.65),
    ("window", "latency 30+10 ms, 1 mm noise", 0.36, 0.78, 14.65),
    ("window", "+20 % mass", 0.94, 3.52, 14.65),
    ("window", "battery sag (60 s pack)", 0.13, 0.33, 14.65),
    ("window", "wind 1.1 m/s + 0.3 m/s gusts", 0.69, 1.27, 14.65),
    ("window", "5 % setpoint loss", 0.08, 0.33, 14.65),
    ("over_under", "nominal", 0.17, 0.32, 16.96),
    (
        "over_under",
        "latency 30+10 ms, 1 mm noise",
        0.92,
        1.65,
        16.96,
    ),
    // Max measured 3.14 cm, written 3.15 (clippy reads 3.14 as π).
    ("over_under", "+20 % mass", 1.36, 3.15, 17.06),
    ("over_under", "battery sag (60 s pack)", 0.26, 0.55, 16.96),
    (
        "over_under",
        "wind 1.1 m/s + 0.3 m/s gusts",
        0.69,
        1.30,
        16.96,
    ),
    ("over_under", "5 % setpoint loss", 0.17, 0.33, 16.96),
];

/// A flight within reach of what it measured (`rms_cm`, `max_cm`, `flight_s`): tracking errors
/// at most 15 % (and 0.02 cm) worse, flight time within 2 %, and the planned path the mission's
/// golden one (planning does not depend on the condition) within 0.1 %, the flown one within 3 %.
/// `None` if so, else what is off.
fn off_measured(
    name: &str,
    r: &Metrics,
    rms_cm: f64,
    max_cm: f64,
    flight_s: f64,
) -> Option<String> {
    let g = common::golden(name);
    let worse = |got: f64, cm: f64| got * 100.0 > cm * 1.15 + 0.02;
    let mut off = Vec::new();
    if worse(r.rms_error_m, rms_cm) {
        off.push(format!(
            "RMS {:.3} cm (measured {rms_cm})",
            r.rms_error_m * 100.0
        ));
    }
    if worse(r.max_error_m, max_cm) {
        off.push(format!(
            "max {:.3} cm (measured {max_cm})",
            r.max_error_m * 100.0
        ));
    }
    if (r.flight_time_s - flight_s).abs() > 0.02 * flight_s {
        off.push(format!(
            "flight {} s (measured {flight_s})",
            r.flight_time_s
        ));
    }
    let path = common::num(&g, "path_length_m");
    if (r.path_length_m - path).abs() > 1e-3 * path {
        off.push(format!("path {} m (golden {path})", r.path_length_m));
    }
    let flown = common::num(&g, "flown_path_m");
    if (r.flown_path_m - flown).abs() > 0.03 * flown {
        off.push(format!("flown {} m (golden {flown})", r.flown_path_m));
    }
    (!off.is_empty()).then(|| off.join(", "))
}

/// The robustness batch of issue #6: maze, window and over_under × six conditions. Every run
/// must reach the goal without collision, and track, take and fly about what it measured
/// ([`MEASURED`]). Prints the Markdown table that README shows.
#[test]
fn robustness_batch() {
    // The conditions are the cluster campaign's (docs/cluster/robustness_cases.json), each
    // flown as `batch --cases` flies it with --seed 0: one definition for both.
    let cases = quadpilot::app::batch::load_cases(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/cluster/robustness_cases.json"),
    )
    .unwrap();
    let scenarios: Vec<(&str, CommonArgs, SimArgs)> = cases
        .iter()
        .map(|c| {
            let (mut common, mut sim) = (CommonArgs::default(), SimArgs::default());
            c.apply(&mut common, &mut sim);
            (c.name.as_str(), common, sim)
        })
        .collect();
    assert_eq!(scenarios.len(), 6, "the README's six conditions");
    let mut rows = Vec::new();
    let mut failures = Vec::new();
    for name in ["maze", "window", "over_under"] {
        let m = mission(name);
        for (label, common, sim) in &scenarios {
            let (mission, mut cfg) = common.load(&m.source).unwrap();
            cfg.latency = sim.known_latency();
            let prep = flight::prepare(&mission, &cfg).unwrap();
            let h = sim.harness(cfg.control_period()).unwrap();
            let sc = sitl_config_for(&mission, &cfg, h, false);
            let mut v = InProcessVehicle::from_config(&sc).unwrap();
            let f = flight::fly(&prep, &mut v, &cfg).unwrap();
            let r = flight::metrics(&prep, &f);
            rows.push(format!(
                "| {name} | {label} | {} | {} | {:.3} | {:.2} | {:.2} | {:.2} | {:.1} |",
                if r.reached_goal { "yes" } else { "NO" },
                if r.collided { "YES" } else { "no" },
                r.min_clearance_m,
                r.rms_error_m * 100.0,
                r.max_error_m * 100.0,
                r.flight_time_s,
                r.saturated_fraction * 100.0
            ));
            if !r.reached_goal || r.collided {
                failures.push(format!("{name} / {label}: {r:?}"));
            }
            let &(_, _, rms, max, flight) = MEASURED
                .iter()
                .find(|m| m.0 == name && m.1 == *label)
                .unwrap_or_else(|| panic!("no measured figures for {name} / {label}"));
            if let Some(off) = off_measured(name, &r, rms, max, flight) {
                failures.push(format!("{name} / {label}: {off}"));
            }
        }
    }
    println!("| mission | condition | reached | collided | clearance m | RMS cm | max cm | flight s | saturated % |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_lab_is_one_vehicle_file_and_flags_override_it() {
    let lab = Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/vehicles/crazyflie_lab.json");
    let v = qp_sitl::params::VehicleParams::from_file(&lab).unwrap();
    let merged = SimArgs::default().with_vehicle_realism(&v);
    assert_eq!(merged.mocap_latency_ms, 20.0);
    assert_eq!(merged.latency_ms, 10.0);
    assert!((merged.mocap_noise_mm - 1.0).abs() < 1e-12);
    let flagged = SimArgs {
        mocap_latency_ms: 30.0,
        ..SimArgs::default()
    }
    .with_vehicle_realism(&v);
    assert_eq!(flagged.mocap_latency_ms, 30.0);
    assert_eq!(flagged.latency_ms, 10.0);

    // And `fly` honours it: the lab's latency and noise change the flight, which still succeeds.
    let fly = |extra: &[&str]| {
        let out = common::bin()
            .args(["fly", "missions/grid_forest.json", "--in-process", "--json"])
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["rms_error_m"].as_f64().unwrap()
    };
    let nominal = fly(&[]);
    let in_lab = fly(&["--vehicle", lab.to_str().unwrap()]);
    assert_ne!(nominal, in_lab);
}

#[test]
fn battery_sag_reaches_the_autopilot_over_udp() {
    // The SITL's BATTERY_STATUS is what the autopilot (and through it a GCS) sees of the pack.
    use quadpilot::vehicle::udp::{UdpVehicle, UdpVehicleConfig};
    use quadpilot::vehicle::VehicleLink;
    let m = mission("double_pillar");
    let common = CommonArgs {
        battery_endurance: Some(30.0),
        ..CommonArgs::default()
    };
    let (_, cfg) = common.load(&m.source).unwrap();
    let h = SimArgs::default().harness(cfg.control_period()).unwrap();
    let handle = qp_sitl::link::spawn_sitl(sitl_config_for(&m, &cfg, h, false)).unwrap();
    let mut v = UdpVehicle::connect(handle.local_addr(), UdpVehicleConfig::default()).unwrap();
    let traj = Trajectory::hold(m.start);
    flight::track(&traj, &mut v, &cfg, |t| {
        (t.t >= 10.0).then_some(Ending::Completed)
    })
    .unwrap();
    let b = v.battery().expect("BATTERY_STATUS arrived");
    drop(v);
    handle.stop().unwrap();
    println!(
        "after 10 s of hover on a 30 s pack: {:.3} V, {:.0} %",
        b.voltage,
        b.remaining * 100.0
    );
    assert!(b.remaining < 0.8 && b.remaining > 0.4, "{b:?}");
    assert!(b.voltage < 4.1 && b.voltage > 3.5, "{b:?}");
}
