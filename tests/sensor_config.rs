//! Issue 12 item 1: the range sensor's parameters come from the vehicle file, the mission's
//! `"sensor"` object and the `--sensor-*` flags, in that order; what the SITL sends over MAVLink
//! (`DISTANCE_SENSOR` in the tlog) is what they say. Impossible sensors are refused before
//! anything flies (exit 2), and `quadpilot sitl --mission M` simulates the sensor against the
//! mission's truth for a `fly --sitl` in another process.

mod common;

use common::{distance_sensors, fly_json, num, run, Proc};
use std::collections::BTreeSet;
use std::path::PathBuf;

/// The out-of-date double pillar (`tests/fixtures/unknown/`), with `sensor` set, written to a
/// temporary file named after `tag`.
fn outdated_with_sensor(tag: &str, sensor: serde_json::Value) -> PathBuf {
    let text = std::fs::read_to_string(
        common::root().join("tests/fixtures/unknown/double_pillar_outdated.json"),
    )
    .unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["sensor"] = sensor;
    let dir = std::env::temp_dir().join(format!("qp-sensor-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("mission.json");
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    p
}

#[test]
fn the_flags_beat_the_mission_which_beats_the_vehicle_file_on_the_wire() {
    // The mission asks for 8 rays per ring and a 3 m range; the flags for 2.5 m and three
    // rings. Over the UDP SITL the tlog shows 2.5 m and 8 × 3 = 24 sensor ids.
    let mission = outdated_with_sensor("wire", serde_json::json!({"range_m": 3.0, "azimuths": 8}));
    let out = mission.parent().unwrap().join("out");
    let (code, v) = fly_json(&[
        mission.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--sensor-range",
        "2.5",
        "--sensor-elevations",
        "-20,0,20",
    ]);
    assert_eq!(code, 0, "{v}");
    assert!(!v["collided"].as_bool().unwrap(), "{v}");
    assert!(num(&v, "replans") >= 1.0, "{v}");
    let ranges = distance_sensors(&out.join("vehicle_wire.tlog"));
    assert!(ranges.len() > 100, "{} DISTANCE_SENSOR", ranges.len());
    let max: BTreeSet<u16> = ranges.iter().map(|d| d.max_distance).collect();
    assert_eq!(max, BTreeSet::from([250]), "max_distance (cm) on the wire");
    let ids: BTreeSet<u8> = ranges.iter().map(|d| d.id).collect();
    assert_eq!(ids, (0..24).collect::<BTreeSet<u8>>(), "sensor ids");
    // Returns within the range; no return is sent as max + 1.
    assert!(ranges.iter().all(|d| d.current_distance <= 251));
    assert!(ranges.iter().any(|d| d.current_distance <= 250));
    let _ = std::fs::remove_dir_all(mission.parent().unwrap());
}

#[test]
fn an_impossible_sensor_is_refused_before_flight_with_exit_2() {
    // From the command line: a range below the nearest return.
    let ran = run(&[
        "fly",
        "tests/fixtures/unknown/double_pillar_outdated.json",
        "--in-process",
        "--sensor-range",
        "0.01",
    ]);
    assert_eq!(ran.code, Some(2), "{ran:?}");
    assert!(ran.stderr.contains("range_sensor"), "{}", ran.stderr);
    // One ray a second: legal for the SITL, but the autopilot would take its silences for a
    // stopped sensor.
    let ran = run(&[
        "fly",
        "tests/fixtures/unknown/double_pillar_outdated.json",
        "--in-process",
        "--sensor-azimuths",
        "1",
        "--sensor-elevations",
        "0",
        "--sensor-rate",
        "1",
    ]);
    assert_eq!(ran.code, Some(2), "{ran:?}");
    assert!(ran.stderr.contains("too sparse"), "{}", ran.stderr);
    // From the mission: a misspelt field, and a ring outside ±90°.
    for (tag, sensor, says) in [
        ("typo", serde_json::json!({"rnage_m": 3.0}), "rnage_m"),
        (
            "ring",
            serde_json::json!({"elevations_deg": [0.0, 120.0]}),
            "elevations_deg",
        ),
    ] {
        let mission = outdated_with_sensor(tag, sensor);
        let ran = run(&["fly", mission.to_str().unwrap(), "--in-process"]);
        assert_eq!(ran.code, Some(2), "{tag}: {ran:?}");
        assert!(ran.stderr.contains("sensor"), "{tag}: {}", ran.stderr);
        assert!(ran.stderr.contains(says), "{tag}: {}", ran.stderr);
        let _ = std::fs::remove_dir_all(mission.parent().unwrap());
    }
}

#[test]
fn a_sitl_in_another_process_senses_the_missions_truth() {
    // Terminal 1: `quadpilot sitl --mission M --in-air` (M's map is out of date: the SITL
    // simulates the sensor by itself against M's truth). Terminal 2: `fly M --sitl ADDR`.
    let m = "tests/fixtures/unknown/double_pillar_outdated.json";
    let (mut sitl, addr) = Proc::sitl(&["--mission", m, "--in-air"]);
    let (code, v) = fly_json(&[m, "--sitl", &addr]);
    sitl.stop_clean("INT");
    assert_eq!(code, 0, "{v}");
    // It saw the wall its map lacked and went around a pillar (straight through: 6.0 m).
    assert!(num(&v, "replans") >= 1.0, "{v}");
    assert!(num(&v, "flown_path_m") > 7.0, "{v}");
}
