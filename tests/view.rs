//! Watch it fly (issue 15): `fly --out` writes `flight.mcap`, read back here with the `mcap`
//! crate and with the Python `mcap` reader; `serve --view` speaks the Foxglove WebSocket
//! protocol to a real client (`tests/py/foxglove_live.py`, Python `websockets`) beside a
//! pymavlink GCS. The python comes from `QUADPILOT_PYTHON` or `.venv/bin/python`
//! (`scripts/test.sh` installs tests/requirements.txt there); without one the tests FAIL.

mod common;

use common::{free_udp_port, python_with, run, run_script, Proc};
use foxglove::Decode;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// Every topic a single vehicle's view has, with its schema.
const TOPICS: [(&str, &str); 7] = [
    ("/map", "foxglove.SceneUpdate"),
    ("/vehicle/plan", "foxglove.SceneUpdate"),
    ("/vehicle/pose", "foxglove.FrameTransform"),
    ("/vehicle/model", "foxglove.SceneUpdate"),
    ("/vehicle/track", "foxglove.SceneUpdate"),
    ("/vehicle/setpoint", "foxglove.SceneUpdate"),
    ("/vehicle/state", "quadpilot.VehicleTelemetry"),
];

/// Rows of `flight.csv` (one per control tick).
fn ticks(dir: &Path) -> usize {
    let text = std::fs::read_to_string(dir.join("flight.csv")).unwrap();
    text.lines().count() - 1
}

/// Per topic: schema name, count, log times in file order.
struct Read {
    schema: String,
    encoding: String,
    times: Vec<u64>,
    last: Vec<u8>,
}

fn read_mcap(path: &Path) -> (BTreeMap<String, Read>, mcap::Summary) {
    let buf = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&buf)
        .unwrap()
        .expect("flight.mcap has a summary");
    let mut topics: BTreeMap<String, Read> = BTreeMap::new();
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        let r = topics
            .entry(m.channel.topic.clone())
            .or_insert_with(|| Read {
                schema: m
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                encoding: m.channel.message_encoding.clone(),
                times: Vec::new(),
                last: Vec::new(),
            });
        r.times.push(m.log_time);
        r.last = m.data.into_owned();
    }
    (topics, summary)
}

#[test]
fn fly_out_writes_a_zstd_mcap_with_every_topic_one_pose_per_tick_in_simulated_time() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("maze");
    let ran = run(&[
        "fly",
        "missions/maze.json",
        "--in-process",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let files = summary["report_files"].as_array().unwrap();
    assert!(files.iter().any(|f| f == "flight.mcap"), "{summary}");
    let n = ticks(&out);
    assert!(n > 500, "{n} ticks");

    let mcap_path = out.join("flight.mcap");
    let (topics, sum) = read_mcap(&mcap_path);
    let names: Vec<&str> = topics.keys().map(|s| s.as_str()).collect();
    let want: Vec<&str> = {
        let mut v: Vec<&str> = TOPICS.iter().map(|t| t.0).collect();
        v.sort();
        v
    };
    assert_eq!(names, want);
    for (topic, schema) in TOPICS {
        let r = &topics[topic];
        assert_eq!(r.schema, schema, "{topic}");
        let enc = if schema.starts_with("quadpilot.") {
            "json"
        } else {
            "protobuf"
        };
        assert_eq!(r.encoding, enc, "{topic}");
        assert!(
            r.times.windows(2).all(|w| w[0] <= w[1]),
            "{topic}: log times go back"
        );
    }
    // Chunks are zstd.
    assert!(!sum.chunk_indexes.is_empty());
    assert!(sum.chunk_indexes.iter().all(|c| c.compression == "zstd"));
    // One pose, setpoint and telemetry message per tick (within 1 %); the scene once.
    for t in ["/vehicle/pose", "/vehicle/setpoint", "/vehicle/state"] {
        let c = topics[t].times.len();
        assert!(
            (c as f64 - n as f64).abs() <= 0.01 * n as f64,
            "{t}: {c} messages for {n} ticks"
        );
    }
    for t in ["/map", "/vehicle/plan", "/vehicle/model"] {
        assert_eq!(topics[t].times.len(), 1, "{t}");
    }
    // Simulated time: the poses span the flight's simulated seconds (not the wall clock,
    // which a lockstep flight spends a fraction of).
    let pose = &topics["/vehicle/pose"];
    let span = (pose.times.last().unwrap() - pose.times[0]) as f64 * 1e-9;
    let sim = summary["sim_time_s"].as_f64().unwrap();
    assert!(
        (span - sim).abs() <= 0.02,
        "poses span {span} s, flight {sim} s"
    );
    // The last pose is where the flight ended (ENU), in the world frame.
    let tf = foxglove::messages::FrameTransform::decode(&pose.last[..]).unwrap();
    assert_eq!(
        (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
        ("world", "vehicle")
    );
    let t = tf.translation.unwrap();
    let end = summary["final_position_m"].as_array().unwrap();
    for (got, want) in [t.x, t.y, t.z].iter().zip(end) {
        assert!(
            (got - want.as_f64().unwrap()).abs() < 1e-9,
            "{t:?} vs {end:?}"
        );
    }
    // The map: one cube per block of the mission.
    let mission = quadpilot::mission::load(common::root().join("missions/maze.json")).unwrap();
    let map = foxglove::messages::SceneUpdate::decode(&topics["/map"].last[..]).unwrap();
    let cubes: usize = map.entities.iter().map(|e| e.cubes.len()).sum();
    assert_eq!(cubes, mission.world.blocks.len());
    // The track ends where the vehicle did.
    let track =
        foxglove::messages::SceneUpdate::decode(&topics["/vehicle/track"].last[..]).unwrap();
    let last = track.entities[0].lines[0].points.last().unwrap();
    assert!((last.x - t.x).abs() < 1e-9 && (last.z - t.z).abs() < 1e-9);

    // The Python reader sees the same file.
    let py = python_with("mcap", "mcap");
    let out = std::process::Command::new(&py)
        .arg(common::root().join("tests/py/mcap_read.py"))
        .arg(&mcap_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    for (topic, schema) in TOPICS {
        let t = &v["topics"][topic];
        assert_eq!(t["schema"], schema, "{topic}: {v}");
        assert_eq!(t["count"], topics[topic].times.len(), "{topic}");
        assert_eq!(t["monotonic"], true, "{topic}");
    }
    assert_eq!(v["metadata"]["quadpilot.flight"]["ticks"], n.to_string());
    let st = &v["last_state"];
    assert!(
        (st["position"]["x"].as_f64().unwrap() - t.x).abs() < 1e-9,
        "{st}"
    );
    assert!(st["thrust_limit_n"].as_f64().unwrap() > 0.0, "{st}");
}

#[test]
fn serve_view_speaks_foxglove_websocket_with_poses_at_30_hz_that_agree_with_the_gcs_link() {
    let py = python_with("websockets", "websockets");
    let gcs_port = free_udp_port();
    let mut p = Proc::serve(
        "missions/maze.json",
        gcs_port,
        &["--speedup", "2", "--view=127.0.0.1:0"],
    );
    let line = p.wait_for("Foxglove view on ", Duration::from_secs(10));
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap_or_else(|| panic!("no ws:// address in {line:?}"))
        .to_string();
    let mission = quadpilot::mission::load(common::root().join("missions/maze.json")).unwrap();
    let last = run_script(
        &py,
        "foxglove_live.py",
        &[
            url,
            format!("udpin:127.0.0.1:{gcs_port}"),
            mission.world.blocks.len().to_string(),
        ],
        Duration::from_secs(120),
        &mut [&mut p],
    );
    let fig: Value = serde_json::from_str(&last).unwrap();
    assert!(fig["pose_hz"].as_f64().unwrap() >= 30.0, "{fig}");
    assert!(
        fig["worst_lpn_to_pose_m"].as_f64().unwrap() <= 0.01,
        "{fig}"
    );
    p.stop_clean("TERM");
}

#[test]
fn the_foxglove_layout_shows_only_topics_the_view_publishes() {
    let text = std::fs::read_to_string(common::root().join("docs/foxglove-layout.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    let known: Vec<&str> = TOPICS.iter().map(|t| t.0).collect();
    let mut seen = 0;
    for (id, panel) in v["configById"].as_object().unwrap() {
        let mut topics: Vec<String> = panel["topics"]
            .as_object()
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_default();
        for p in panel["paths"].as_array().into_iter().flatten() {
            topics.push(
                p["value"]
                    .as_str()
                    .unwrap()
                    .split('.')
                    .next()
                    .unwrap()
                    .into(),
            );
        }
        if let Some(p) = panel["topicPath"].as_str() {
            topics.push(p.split('.').next().unwrap().into());
        }
        for t in topics {
            assert!(known.contains(&t.as_str()), "{id}: unknown topic {t}");
            seen += 1;
        }
    }
    assert!(seen >= 10, "{seen} topic references");
    let mut all = quadpilot::view::Topics::default().all();
    all.sort();
    let mut want: Vec<String> = known.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(all, want);
}
