//! Issue 11 item 4, minimum snap beside minimum jerk (`--objective jerk|snap`): the maze and
//! the window fly clean under snap at the lab profile (in process, lockstep: simulated time is
//! deterministic, so the flight times are exact figures), the reference is piecewise septic
//! and within the profile's limits at every millisecond, and `plan`/`fly --json` say which
//! objective they flew.

use quadpilot::app::orchestrate::sitl_config_for;
use quadpilot::app::{CommonArgs, SimArgs};
use quadpilot::flight::{self, Metrics};
use quadpilot::trajectory::Objective;
use quadpilot::vehicle::in_process::InProcessVehicle;
use std::path::PathBuf;

mod common;
use common::{assert_within, fly_json, num, run};

fn mission(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("missions/{name}.json"))
}

/// Plan and fly `name` at the lab profile under `objective`, in process, lockstep.
fn fly(name: &str, objective: &str) -> (flight::Prepared, Metrics) {
    let args = CommonArgs {
        objective: Some(objective.into()),
        ..CommonArgs::default()
    };
    let (m, cfg) = args.load(&mission(name)).unwrap();
    let prep = flight::prepare(&m, &cfg).unwrap_or_else(|e| panic!("{e:#}"));
    let h = SimArgs::default().harness(cfg.control_period()).unwrap();
    let sc = sitl_config_for(&prep.mission, &cfg, h, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let f = flight::fly(&prep, &mut v, &cfg).unwrap();
    let metrics = flight::metrics(&prep, &f);
    (prep, metrics)
}

#[test]
fn maze_and_window_fly_clean_under_min_snap_at_lab() {
    for (name, snap_time) in [("maze", 8.63), ("window", 15.74)] {
        let (prep, snap) = fly(name, "snap");
        let what = format!("{name} snap");
        assert_eq!(prep.objective, Objective::Snap);
        assert_eq!(prep.trajectory.objective(), Objective::Snap);
        assert!(prep.trajectory.segments().iter().all(|s| s.degree() == 7));
        // Against the vehicle file's lab profile.
        let lab = qp_sitl::params::VehicleParams::preset("crazyflie")
            .unwrap()
            .profiles
            .lab;
        assert_within(&prep.trajectory, &lab, prep.thrust_to_mass, &what);
        assert!(snap.reached_goal && !snap.collided, "{what}: {snap:?}");
        assert!(snap.min_clearance_m >= 0.25, "{what}: {snap:?}");
        assert!(snap.rms_error_m <= 0.01, "{what}: {snap:?}");
        assert!(snap.max_error_m <= 0.05, "{what}: {snap:?}");
        assert_eq!(snap.flight_time_s, snap_time, "{what}: {snap:?}");
        assert_eq!(snap.objective, "snap");
        // The default is minimum jerk, quintic, and flies the same mission.
        let (prep, jerk) = fly(name, "jerk");
        assert!(prep.trajectory.segments().iter().all(|s| s.degree() == 5));
        assert_eq!(jerk.objective, "jerk");
        assert!(jerk.reached_goal && !jerk.collided, "{name} jerk: {jerk:?}");
    }
}

#[test]
fn plan_and_fly_json_name_the_objective() {
    let maze = mission("maze");
    let maze = maze.to_str().unwrap();
    let ran = run(&["plan", maze, "--objective", "snap", "--json"]);
    assert_eq!(ran.code, Some(0));
    let v: serde_json::Value = serde_json::from_str(ran.stdout.trim()).unwrap();
    assert_eq!(v["objective"], "snap");
    let ran = run(&["plan", maze, "--json"]);
    let v: serde_json::Value = serde_json::from_str(ran.stdout.trim()).unwrap();
    assert_eq!(v["objective"], "jerk");
    let (code, v) = fly_json(&[maze, "--in-process", "--objective", "snap"]);
    assert_eq!(code, 0, "{v}");
    assert_eq!(v["objective"], "snap");
    assert_eq!(num(&v, "flight_time_s"), 8.63);
    // An unknown objective is bad input.
    let ran = run(&["plan", maze, "--objective", "crackle"]);
    assert_eq!(ran.code, Some(2));
}
