//! What the README promises a GCS user of `quadpilot serve`, each flown against the real binary
//! with a real client (pymavlink, from the test venv; scripts in `tests/py/`):
//! - the two-process workflow: `quadpilot sitl --mission M` + `quadpilot serve M --sitl ADDR`,
//!   with DO_REPOSITION and RTL flown (not only decoded);
//! - the vehicle's word on its onboard gains: a gain the vehicle refuses reaches the GCS as the
//!   old value;
//! - the failsafes the other interop scripts turn off: idle auto-disarm and land-at-once on
//!   offboard loss;
//! - `quadpilot upload` against a running `serve`, read back by pymavlink;
//! - a replayed signed command refused and counted.
//!
//! Speedup 4 where the flight's own time is not what is tested (as the other interop tests);
//! every wait is for evidence (a line the process prints, a message), with a bound.

mod common;

use common::{free_udp_port, pymavlink, run, run_script, write_key, Proc};
use std::time::Duration;

fn udpin(port: u16) -> String {
    format!("udpin:127.0.0.1:{port}")
}

/// README "Or with a ground control station in charge": terminal 1 `quadpilot sitl --mission
/// missions/maze.json` (landed below the start), terminal 2 `quadpilot serve missions/maze.json
/// --sitl ADDR`, terminal 3 a GCS. The GCS takes off, sends DO_REPOSITION to a point on the
/// other side of a wall, then RTL.
///
/// Fails if `serve --sitl` does not fly the external SITL; if DO_REPOSITION's lat/lon is not
/// decoded through PX4's projection, not planned around the wall, or not flown to within 3 cm;
/// if RTL does not fly back around it and land within 5 cm of home, on the ground (landed state)
/// and disarmed.
#[test]
fn sitl_and_serve_sitl_fly_a_reposition_and_rtl_for_a_gcs() {
    let (mut sitl, addr) = Proc::sitl(&["--mission", "missions/maze.json"]);
    let gcs = free_udp_port();
    let mut serve = Proc::serve(
        "missions/maze.json",
        gcs,
        &["--sitl", &addr, "--speedup", "4"],
    );
    run_script(
        &pymavlink(),
        "gcs_reposition_rtl.py",
        &[udpin(gcs)],
        Duration::from_secs(150),
        &mut [&mut serve, &mut sitl],
    );
    serve.stop_clean("TERM");
    let log = sitl.stop_clean("INT");
    assert!(log.contains("SITL stopped"), "{log}");
}

/// The onboard attitude gains live on the vehicle; `serve` checks a GCS's set against the loop
/// stability of the vehicle it believes in, and the vehicle checks it again on itself. Here the
/// two differ: `serve` believes the CrazyFlie's 60 ms motor lag, the external SITL's motors
/// take 200 ms. MC_ROLL_P 10 → 40 keeps the linearised attitude loop stable at 60 ms (spectral
/// radius 0.982) but not at 200 ms (1.006; `qp_wire::gains::AttitudeGains::loop_radius`, the
/// rule both ends apply): `serve` passes it on, the vehicle refuses it, and the GCS must be told
/// — the old value in a PARAM_VALUE, a "vehicle refused" STATUSTEXT, the old value read back.
///
/// Fails if a refusal by the vehicle does not reach the GCS, or the GCS is left reading a gain
/// the vehicle does not fly with.
#[test]
fn a_gain_the_vehicle_refuses_reaches_the_gcs_as_the_old_value() {
    let dir = tempfile::tempdir().unwrap();
    let slow = dir.path().join("slow_motors.json");
    std::fs::write(
        &slow,
        r#"{"preset": "crazyflie", "name": "crazyflie_slow_motors",
            "motor_time_constant": 0.2}"#,
    )
    .unwrap();
    let (mut sitl, addr) = Proc::sitl(&[
        "--mission",
        "missions/maze.json",
        "--vehicle",
        slow.to_str().unwrap(),
    ]);
    let gcs = free_udp_port();
    let mut serve = Proc::serve(
        "missions/maze.json",
        gcs,
        &["--sitl", &addr, "--speedup", "4"],
    );
    run_script(
        &pymavlink(),
        "gcs_vehicle_refuses_gain.py",
        &[udpin(gcs), "MC_ROLL_P".into(), "40".into()],
        Duration::from_secs(60),
        &mut [&mut serve, &mut sitl],
    );
    let log = serve.stop_clean("TERM");
    assert!(!log.contains("panicked"), "{log}");
}

/// Idle auto-disarm (COM_DISARM_PRFLT) and the land-at-once offboard-loss action
/// (COM_OBL_ACT = 0), each made to happen and watched (tests/py/gcs_failsafes.py).
///
/// Fails if an armed, idle vehicle does not disarm by itself (or disarms before its time), or if
/// setpoint loss with COM_OBL_ACT = 0 holds instead of landing at once, lands elsewhere than
/// below the vehicle, or leaves it armed.
#[test]
fn idle_disarm_and_land_at_once_on_offboard_loss() {
    let gcs = free_udp_port();
    let mut serve = Proc::serve("missions/maze.json", gcs, &["--speedup", "4"]);
    run_script(
        &pymavlink(),
        "gcs_failsafes.py",
        &[udpin(gcs), "4".into()],
        Duration::from_secs(120),
        &mut [&mut serve],
    );
}

/// `quadpilot upload FILE --to udp:HOST:PORT` against a running `serve` (its `--udpin`
/// listener), then pymavlink downloads the vehicle's mission and compares it point by point
/// with the file. The file is not the mission `serve` started with (its own onboard mission):
/// a detour through the maze to another goal, so only a real upload makes them agree.
///
/// Fails if `upload` does not speak the mission protocol the vehicle speaks, if what the
/// vehicle keeps is not what the file says (positions off by more than degE7's resolution, a
/// missing or extra item), or if the old mission stays.
#[test]
fn upload_to_a_running_serve_is_what_pymavlink_downloads() {
    let dir = tempfile::tempdir().unwrap();
    let mut mission: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(common::root().join("missions/maze.json")).unwrap(),
    )
    .unwrap();
    mission["name"] = "maze_detour".into();
    mission["waypoints"] = serde_json::json!([[3.0, 2.5, 1.0]]);
    mission["goal"] = serde_json::json!([4.0, 7.0, 1.2]);
    let file = dir.path().join("maze_detour.json");
    std::fs::write(&file, mission.to_string()).unwrap();

    let (mut serve, listen) = Proc::serve_listening("missions/maze.json", "4");
    let ran = run(&[
        "upload",
        file.to_str().unwrap(),
        "--to",
        &format!("udp:{listen}"),
        "--land",
    ]);
    assert_eq!(ran.code, Some(0), "{ran:?}\n{}", serve.log());
    assert!(ran.stdout.contains("uploaded"), "{}", ran.stdout);
    run_script(
        &pymavlink(),
        "gcs_download_compare.py",
        &[format!("udpout:{listen}"), file.display().to_string()],
        Duration::from_secs(60),
        &mut [&mut serve],
    );
}

/// A key holder's signed ARM, recorded off the link and sent again later: refused (the vehicle
/// does not arm, it says "refused replayed COMMAND_LONG"), and counted — `serve` reports exactly
/// one replayed frame when it stops — while the key holder's fresh commands still work.
///
/// Fails if a replayed signed frame is acted on, is not said, or is not counted as a replay.
#[test]
fn a_replayed_signed_command_is_refused_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let key = [0x5Au8; 32];
    let key_file = write_key(dir.path(), &key);
    let gcs = free_udp_port();
    let mut serve = Proc::serve(
        "missions/maze.json",
        gcs,
        &[
            "--signing-key",
            key_file.to_str().unwrap(),
            "--speedup",
            "4",
        ],
    );
    run_script(
        &pymavlink(),
        "gcs_replay.py",
        &[udpin(gcs), common::hex(&key)],
        Duration::from_secs(60),
        &mut [&mut serve],
    );
    let log = serve.stop_clean("TERM");
    let counters = log
        .lines()
        .find(|l| l.starts_with("GCS link signing:"))
        .unwrap_or_else(|| panic!("no signing counters when serve stopped:\n{log}"));
    assert!(counters.contains("/ 1 replayed;"), "{counters}");
}
