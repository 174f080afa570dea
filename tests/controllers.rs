//! Every position controller (`--controller se3|pid|mellinger|indi`) flies the course maze
//! through the real binary and the real MAVLink link (lab profile, nominal CrazyFlie): goal
//! reached, no collision, RMS ≤ 2 cm (issue 13), at the figures measured when each was tuned
//! (simulated time is deterministic: the margins are for float noise across machines, not for
//! drift). INDI, which measures the achieved acceleration with the vehicle's `HIGHRES_IMU`, is
//! also flown 20 % heavier than it believes: it must stay well under the SE(3) controller's error
//! there, or the IMU is not reaching it.

mod common;

use common::{fly_json, num, run};

/// (controller, RMS m, max m) on `missions/maze.json`, measured over UDP.
const MAZE: [(&str, f64, f64); 4] = [
    ("se3", 0.00181, 0.00465),
    ("pid", 0.01172, 0.03678),
    ("mellinger", 0.00206, 0.00425),
    ("indi", 0.00213, 0.00459),
];

fn near(v: f64, want: f64) -> bool {
    (v - want).abs() <= 0.03 * want + 1e-4
}

#[test]
fn every_controller_flies_the_maze_clean() {
    for (name, rms, max) in MAZE {
        let (code, v) = fly_json(&["missions/maze.json", "--controller", name]);
        assert_eq!(code, 0, "{name}: {v}");
        assert_eq!(v["controller"], name, "{v}");
        assert_eq!(v["reached_goal"], true, "{name}: {v}");
        assert_eq!(v["collided"], false, "{name}: {v}");
        let (r, m) = (num(&v, "rms_error_m"), num(&v, "max_error_m"));
        assert!(r <= 0.02, "{name}: RMS {r}");
        assert!(near(r, rms), "{name}: RMS {r} m, measured {rms} m");
        assert!(near(m, max), "{name}: max {m} m, measured {max} m");
        println!(
            "{name:>9}: RMS {:.2} cm  max {:.2} cm  flight {:.2} s",
            r * 100.0,
            m * 100.0,
            num(&v, "flight_time_s")
        );
    }
}

#[test]
fn indi_measures_a_mass_error_away() {
    let fly = |c: &str| {
        let (code, v) = fly_json(&[
            "missions/maze.json",
            "--controller",
            c,
            "--mass-scale",
            "1.2",
        ]);
        assert_eq!(code, 0, "{c}: {v}");
        num(&v, "rms_error_m")
    };
    let (indi, se3) = (fly("indi"), fly("se3"));
    // Measured: INDI 0.55 cm, SE(3) 1.82 cm.
    assert!(indi < 0.5 * se3, "INDI {indi} m vs SE(3) {se3} m");
    assert!(near(indi, 0.00545), "INDI {indi} m");
}

#[test]
fn an_unknown_controller_is_bad_input() {
    let ran = run(&["fly", "missions/maze.json", "--controller", "lqr"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("lqr"), "{}", ran.stderr);
    assert!(ran.stderr.contains("mellinger"), "{}", ran.stderr);
    let ran = run(&["step", "--controller", "nmpc"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
}
