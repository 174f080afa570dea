//! Every mission in `missions/` flown end to end through the real code path (mission file →
//! A* → min-jerk → SE(3) → SITL harness), in process, with the default (realistic CrazyFlie)
//! vehicle. The UDP path is exercised by tests/cli.rs.
//!
//! Acceptance (issue #2): goal reached, no collision at the mission's robot radius, RMS tracking
//! error ≤ 2 cm (the seed report's hardware figure).

use quadpilot::flight::{self, FlyConfig, Metrics};
use quadpilot::mission;
use quadpilot::vehicle::in_process::InProcessVehicle;
use std::path::{Path, PathBuf};

fn missions_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("missions")
}

fn fly(name: &str) -> Metrics {
    let path = missions_dir().join(format!("{name}.json"));
    let m = mission::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let cfg = FlyConfig::default();
    let prep = flight::prepare(&m, &cfg).unwrap_or_else(|e| panic!("{e:#}"));
    let harness = quadpilot::app::SimArgs::default()
        .harness(cfg.control_period())
        .unwrap();
    let sc = quadpilot::app::orchestrate::sitl_config_for(&m, &cfg, harness, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let flight = flight::fly(&prep, &mut v, &cfg).unwrap();
    let met = flight::metrics(&prep, &flight);
    println!(
        "{name:>15}: reached {} collided {} clearance {:.3} m  RMS {:.2} cm  max {:.2} cm  flight {:.2} s  path {:.2} m  plan {:.1} ms  traj {:.2} ms  {:.0}x real time",
        met.reached_goal,
        met.collided,
        met.min_clearance_m,
        met.rms_error_m * 100.0,
        met.max_error_m * 100.0,
        met.flight_time_s,
        met.path_length_m,
        met.planning_ms,
        met.trajectory_ms,
        met.real_time_factor
    );
    assert!(met.reached_goal, "{name}: did not reach the goal: {met:?}");
    assert!(
        !met.collided && met.min_clearance_m >= m.robot_radius,
        "{name}: collided (clearance {:.3} m < robot radius {} m)",
        met.min_clearance_m,
        m.robot_radius
    );
    assert!(
        met.rms_error_m <= 0.02,
        "{name}: RMS {:.3} m > 2 cm",
        met.rms_error_m
    );
    // The trajectory and the flight must both be real: a flight that did not move is no flight.
    // (Less the goal tolerance, 5 cm: a straight flight that stops 0.6 mm short of its goal —
    // double_pillar, tracked to 0.1 cm — flies less than the start–goal distance.)
    assert!(met.flown_path_m >= (m.goal - m.start).norm() - 0.05);
    golden::check(name, &met);
    met
}

/// The README's figures, kept to full precision in `tests/golden/missions/NAME.json`: a flight
/// is a pure function of its inputs, so a change of the stack that is meant to leave behaviour
/// alone (a restructure, a faster planner) must reproduce them exactly. A change meant to alter
/// behaviour re-blesses them (`QUADPILOT_BLESS=1 cargo test --release --test missions`) and the
/// diff of the golden files shows, figure by figure, what it changed.
mod golden {
    use quadpilot::flight::Metrics;
    use std::path::PathBuf;

    /// The figures that depend only on the inputs (not planning or wall time).
    fn figures(m: &Metrics) -> serde_json::Value {
        serde_json::json!({
            "reached_goal": m.reached_goal,
            "collided": m.collided,
            "ending": m.ending,
            "min_clearance_m": m.min_clearance_m,
            "rms_error_m": m.rms_error_m,
            "max_error_m": m.max_error_m,
            "flight_time_s": m.flight_time_s,
            "path_length_m": m.path_length_m,
            "flown_path_m": m.flown_path_m,
            "sim_time_s": m.sim_time_s,
            "saturated_fraction": m.saturated_fraction,
        })
    }

    pub fn check(name: &str, m: &Metrics) {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("tests/golden/missions")
            .join(format!("{name}.json"));
        let now = figures(m);
        if std::env::var_os("QUADPILOT_BLESS").is_some() {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            let text = serde_json::to_string_pretty(&now).unwrap() + "\n";
            std::fs::write(&path, text).unwrap();
            return;
        }
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (bless with QUADPILOT_BLESS=1)", path.display()));
        let want: serde_json::Value = serde_json::from_str(&text).unwrap();
        let (want, now) = (want.as_object().unwrap(), now.as_object().unwrap());
        assert_eq!(
            want.keys().collect::<Vec<_>>(),
            now.keys().collect::<Vec<_>>(),
            "{name}: golden fields"
        );
        for (k, w) in want {
            let n = &now[k];
            match (w.as_f64(), n.as_f64()) {
                // Bit-identical on one machine; 1e-9 relative leaves room only for a libm that
                // rounds a last bit differently on another CPU, never for a change of behaviour.
                (Some(w), Some(n)) => assert!(
                    (w - n).abs() <= 1e-9 * w.abs().max(1e-3),
                    "{name}: {k} = {n:?}, golden {w:?} ({})",
                    path.display()
                ),
                _ => assert_eq!(w, n, "{name}: {k} ({})", path.display()),
            }
        }
    }
}

macro_rules! mission_tests {
    ($($name:ident),* $(,)?) => {
        $( #[test] fn $name() { fly(stringify!($name)); } )*
        const LISTED: &[&str] = &[$(stringify!($name)),*];
    };
}

mission_tests!(
    maze,
    window,
    over_under,
    forest,
    saw,
    grid_forest,
    double_pillar,
    custom_pillars
);

#[test]
fn every_mission_file_is_flown_here() {
    let mut on_disk: Vec<String> = std::fs::read_dir(missions_dir())
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "json")
                .then(|| p.file_stem().unwrap().to_string_lossy().into_owned())
        })
        .collect();
    on_disk.sort();
    let mut listed: Vec<String> = LISTED.iter().map(|s| s.to_string()).collect();
    listed.sort();
    assert_eq!(on_disk, listed, "add new missions to mission_tests!");
}

#[test]
fn seed_hardware_gains_track_worse_than_tuned() {
    // The seed's gains are soft (ω_n ≈ 1.3 rad/s); on the same trajectory they must still fly the
    // maze, but with a visibly larger error than the tuned default.
    let path = missions_dir().join("maze.json");
    let m = mission::load(&path).unwrap();
    let run = |gains| {
        let cfg = FlyConfig {
            gains,
            ..FlyConfig::default()
        };
        let prep = flight::prepare(&m, &cfg).unwrap();
        let h = quadpilot::app::SimArgs::default().harness(0.01).unwrap();
        let sc = quadpilot::app::orchestrate::sitl_config_for(&m, &cfg, h, false);
        let mut v = InProcessVehicle::from_config(&sc).unwrap();
        let f = flight::fly(&prep, &mut v, &cfg).unwrap();
        flight::metrics(&prep, &f)
    };
    let tuned = run(quadpilot::control::Gains::tuned());
    let seed = run(quadpilot::control::Gains::seed_hardware());
    println!(
        "tuned RMS {:.3} m, seed RMS {:.3} m",
        tuned.rms_error_m, seed.rms_error_m
    );
    assert!(seed.rms_error_m > 2.0 * tuned.rms_error_m);
}
