//! Watch it fly (issue 15): `fly --out` writes `flight.mcap`, read back here with the `mcap`
//! crate and with the Python `mcap` reader; `serve --view` speaks the Foxglove WebSocket
//! protocol to a real client (`tests/py/foxglove_live.py`, Python `websockets`) beside a
//! pymavlink GCS. The python comes from `QUADPILOT_PYTHON` or `.venv/bin/python`
//! (`scripts/test.sh` installs tests/requirements.txt there); without one the tests FAIL.

mod common;

use common::foxglove::{message, ws_url, FoxgloveClient, Frame};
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

/// The topics a flight that discovers its map adds.
const DISCOVERY_TOPICS: [(&str, &str); 3] = [
    ("/truth", "foxglove.SceneUpdate"),
    ("/vehicle/known_map", "foxglove.SceneUpdate"),
    ("/vehicle/replans", "foxglove.SceneUpdate"),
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

/// What the Python `mcap` reader (`tests/py/mcap_read.py`) makes of the file at `path`.
fn mcap_read_py(path: &std::path::Path) -> Value {
    let py = python_with("mcap", "mcap");
    let mut c = std::process::Command::new(&py);
    c.arg(common::root().join("tests/py/mcap_read.py"))
        .arg(path);
    let ran = common::run_command(c, "mcap_read.py");
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    serde_json::from_str(&ran.stdout).unwrap()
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
    let v = mcap_read_py(&mcap_path);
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

/// Fly `args` with `--out` into a fresh directory; the summary and the directory.
fn fly_out(args: &[&str]) -> (Value, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut a: Vec<&str> = vec!["fly"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--in-process", "--json", "--out", out.to_str().unwrap()]);
    let ran = run(&a);
    assert!(ran.code.is_some(), "{}", ran.stderr);
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    (summary, dir)
}

/// A cube primitive as the box it draws.
fn cube_box(c: &foxglove::messages::CubePrimitive) -> quadpilot::world::Aabb {
    let p = c.pose.as_ref().unwrap().position.as_ref().unwrap();
    let s = c.size.as_ref().unwrap();
    quadpilot::world::Aabb {
        min: nalgebra::Vector3::new(p.x - s.x / 2.0, p.y - s.y / 2.0, p.z - s.z / 2.0),
        max: nalgebra::Vector3::new(p.x + s.x / 2.0, p.y + s.y / 2.0, p.z + s.z / 2.0),
    }
}

fn scene(r: &Read) -> foxglove::messages::SceneUpdate {
    foxglove::messages::SceneUpdate::decode(&r.last[..]).unwrap()
}

/// Every message of `topic`, decoded as scene updates, in file order.
fn scenes(path: &Path, topic: &str) -> Vec<(u64, foxglove::messages::SceneUpdate)> {
    let buf = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&buf)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| {
            (
                m.log_time,
                foxglove::messages::SceneUpdate::decode(&m.data[..]).unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_replanning_flight_logs_its_learned_map_every_repair_and_the_truth_it_did_not_know() {
    // The course maze with no map at all: it learns the maze and repairs its plan many times.
    let (summary, dir) = fly_out(&["missions/maze.json", "--unknown-map"]);
    let replans = summary["replans"].as_u64().unwrap() as usize;
    assert!(replans >= 5, "{summary}");
    let path = dir.path().join("run/flight.mcap");
    let (topics, _) = read_mcap(&path);
    for (topic, schema) in TOPICS.iter().chain(&DISCOVERY_TOPICS) {
        let r = topics.get(*topic).unwrap_or_else(|| panic!("no {topic}"));
        assert_eq!(&r.schema, schema, "{topic}");
        assert!(r.times.windows(2).all(|w| w[0] <= w[1]), "{topic}");
    }
    // The map before take-off is its bounds alone; the truth it did not know is every block.
    let mission = quadpilot::mission::load(common::root().join("missions/maze.json")).unwrap();
    let map = scene(&topics["/map"]);
    assert_eq!(map.entities.iter().map(|e| e.cubes.len()).sum::<usize>(), 0);
    let truth = scene(&topics["/truth"]);
    assert_eq!(topics["/truth"].times.len(), 1, "no dynamic block: once");
    assert_eq!(truth.entities[0].cubes.len(), mission.world.blocks.len());
    // One plan before take-off and one per repair; one replan-points update per repair, the
    // last with every replan point.
    assert_eq!(topics["/vehicle/plan"].times.len(), replans + 1);
    assert_eq!(topics["/vehicle/replans"].times.len(), replans);
    let points = scene(&topics["/vehicle/replans"]);
    assert_eq!(points.entities[0].spheres.len(), replans);
    // Each repair's plan starts where that repair's replan point is (the reference then),
    // and every one is a different reference.
    let plans = scenes(&path, "/vehicle/plan");
    let marks = scenes(&path, "/vehicle/replans");
    for (k, ((_, plan), (t_mark, mark))) in plans[1..].iter().zip(&marks).enumerate() {
        let at = mark.entities[0].spheres[k].pose.as_ref().unwrap();
        let at = at.position.as_ref().unwrap();
        let reference = plan.entities[0]
            .lines
            .iter()
            .find(|l| l.points.len() > 2 && l.thickness == 3.0)
            .expect("a reference line");
        let p0 = &reference.points[0];
        let d = ((p0.x - at.x).powi(2) + (p0.y - at.y).powi(2) + (p0.z - at.z).powi(2)).sqrt();
        assert!(
            d < 1e-6,
            "repair {k} at {t_mark}: starts {d} m from its replan point"
        );
    }
    let firsts: std::collections::BTreeSet<String> = plans
        .iter()
        .map(|(_, p)| format!("{:?}", p.entities[0].lines.last().unwrap().points[1]))
        .collect();
    assert_eq!(firsts.len(), replans + 1, "every plan a new reference");
    // The learned map: on change, never every tick (at most 5 Hz of flight time besides the
    // repairs), growing to what it learned; every learned box touches a block of the truth.
    let known = &topics["/vehicle/known_map"];
    let sim = summary["sim_time_s"].as_f64().unwrap();
    assert!(
        known.times.len() >= replans,
        "{} updates",
        known.times.len()
    );
    assert!(
        known.times.len() <= (sim / 0.2).ceil() as usize + replans + 1,
        "{} learned-map updates over {sim} s",
        known.times.len()
    );
    assert!(known.times.len() * 10 < ticks(&dir.path().join("run")));
    // Sent incrementally (issue 15's open end: every change re-sent every box, quadratic):
    // what a client draws after every update is each learned box at most twice (a grown box
    // again, around its earlier drawing), and all updates together carry a few times the
    // boxes of the final map, not one map per update.
    let updates = scenes(&path, "/vehicle/known_map");
    let mut drawn: BTreeMap<String, Vec<quadpilot::world::Aabb>> = BTreeMap::new();
    let mut sent = 0usize;
    let mut fulls = 0usize;
    for (_, u) in &updates {
        if u.deletions.iter().any(|d| d.r#type == 1) {
            drawn.clear();
            fulls += 1;
        }
        for e in &u.entities {
            sent += e.cubes.len();
            drawn.insert(e.id.clone(), e.cubes.iter().map(cube_box).collect());
        }
    }
    assert!(
        fulls >= 1 && fulls < updates.len() / 2,
        "{fulls} full updates"
    );
    let all: Vec<quadpilot::world::Aabb> = drawn.into_values().flatten().collect();
    // The learned boxes: those drawn that lie inside no other.
    let learned: Vec<&quadpilot::world::Aabb> = all
        .iter()
        .enumerate()
        .filter(|(i, b)| {
            let inside = |o: &quadpilot::world::Aabb| {
                (b.min - o.min).min() >= -1e-12 && (o.max - b.max).min() >= -1e-12
            };
            // (Of equal drawings, the first counts.)
            !all.iter()
                .enumerate()
                .any(|(j, o)| j != *i && inside(o) && (o != *b || j < *i))
        })
        .map(|(_, b)| b)
        .collect();
    assert!(learned.len() > 50, "{} learned boxes", learned.len());
    assert!(
        all.len() <= 2 * learned.len(),
        "{} drawn for {}",
        all.len(),
        learned.len()
    );
    assert!(
        sent <= 4 * learned.len(),
        "{sent} boxes sent for a map of {}",
        learned.len()
    );
    let truth = mission.truth_world();
    for b in learned {
        let near = truth
            .blocks
            .iter()
            .any(|t| t.distance(&((b.min + b.max) / 2.0)) <= (b.max - b.min).norm() / 2.0 + 0.05);
        assert!(near, "a learned box {b:?} is nowhere near the truth");
    }
}

#[test]
fn a_dynamic_block_shows_on_the_truth_topic_when_it_appears() {
    // A wall pops up across the route 1 s after take-off; the map is known otherwise.
    let (summary, dir) = fly_out(&["tests/fixtures/unknown/popup.json"]);
    assert!(summary["replans"].as_u64().unwrap() >= 1, "{summary}");
    let path = dir.path().join("run/flight.mcap");
    let truth = scenes(&path, "/truth");
    assert_eq!(truth.len(), 2, "before the wall and when it appears");
    let dynamic = |u: &foxglove::messages::SceneUpdate| {
        u.entities
            .iter()
            .find(|e| e.id == "dynamic")
            .map_or(0, |e| e.cubes.len())
    };
    assert_eq!(dynamic(&truth[0].1), 0);
    assert_eq!(dynamic(&truth[1].1), 1);
    let appeared = (truth[1].0 - truth[0].0) as f64 * 1e-9;
    assert!(
        (appeared - 1.0).abs() <= 0.011,
        "appeared after {appeared} s"
    );
    // What the autopilot learned of it comes after it appeared.
    let known = scenes(&path, "/vehicle/known_map");
    assert!(!known.is_empty());
    assert!(known[0].0 >= truth[1].0);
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
    let url = ws_url(&p.wait_for("Foxglove view on ", Duration::from_secs(10)));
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

/// A client of a two-vehicle swarm's view (server `name`): each vehicle's pose channel is
/// advertised as a FrameTransform, the single vehicle's is not, and both are subscribed.
fn swarm_pose_client(url: &str, name: &str, poses: &[&str]) -> FoxgloveClient {
    let mut c = FoxgloveClient::connect(url, poses, Duration::from_secs(10));
    assert_eq!(c.server.as_ref().unwrap()["name"], name);
    assert!(
        !c.channels.contains_key("/vehicle/pose"),
        "{:?}",
        c.channels.keys()
    );
    for t in poses {
        assert_eq!(c.channels[*t].1, "foxglove.FrameTransform", "{t}");
    }
    c.subscribe(poses);
    c
}

#[test]
fn serve_view_of_a_swarm_streams_each_vehicle_under_its_own_prefix() {
    let mut p = Proc::serve(PAIR, free_udp_port(), &["--view=127.0.0.1:0"]);
    let url = ws_url(&p.wait_for("Foxglove view on ", Duration::from_secs(10)));
    let poses = ["/vehicle/1/pose", "/vehicle/2/pose"];
    let mut c = swarm_pose_client(&url, "quadpilot serve", &poses);
    // Each vehicle sits at its own start (pair.json: (1, 1) and (2, 2)), in its own frame.
    let mut got = [0usize; 2];
    let t0 = std::time::Instant::now();
    while got.iter().any(|n| *n < 10) {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "poses per vehicle {got:?}\n{}",
            p.log()
        );
        if let Some(Frame::Binary(b)) = c.frame() {
            if let Some((sub @ 1..=2, _, payload)) = message(&b) {
                let i = sub as usize - 1;
                let tf = foxglove::messages::FrameTransform::decode(payload).unwrap();
                assert_eq!(tf.child_frame_id, format!("vehicle/{sub}"));
                let t = tf.translation.unwrap();
                let home = (i + 1) as f64;
                assert!(
                    (t.x - home).hypot(t.y - home) < 0.3,
                    "vehicle {sub} at {t:?}"
                );
                got[i] += 1;
            }
        }
    }
    p.stop_clean("TERM");
}

/// `/fence` of a served swarm: each vehicle's fence is its own entity (`fence/vehicle/N`), so a
/// fence a GCS uploads to vehicle 2 (by its system id, over the link both share) shows as
/// vehicle 2's and leaves vehicle 1's empty.
#[test]
fn serve_view_of_a_swarm_shows_each_vehicles_fence_as_its_own() {
    let py = python_with("pymavlink", "pymavlink");
    let gcs_port = free_udp_port();
    let mut p = Proc::serve(PAIR, gcs_port, &["--view=127.0.0.1:0"]);
    let url = ws_url(&p.wait_for("Foxglove view on ", Duration::from_secs(10)));
    let fence = quadpilot::view::FENCE_TOPIC;
    let mut c = FoxgloveClient::connect(&url, &[fence], Duration::from_secs(10));
    c.subscribe(&[fence]);
    // Entity id → its circles, as the last update of that entity left them.
    let mut shown: BTreeMap<String, usize> = BTreeMap::new();
    let mut read_until =
        |c: &mut FoxgloveClient, what: &str, done: &dyn Fn(&BTreeMap<String, usize>) -> bool| {
            let t0 = std::time::Instant::now();
            while !done(&shown) {
                assert!(t0.elapsed() < Duration::from_secs(30), "{what}: {shown:?}");
                if let Some(Frame::Binary(b)) = c.frame() {
                    if let Some((1, _, payload)) = message(&b) {
                        let u = foxglove::messages::SceneUpdate::decode(payload).unwrap();
                        for e in u.entities {
                            shown.insert(e.id, e.cylinders.len());
                        }
                    }
                }
            }
            shown.clone()
        };
    let ids = ["fence/vehicle/1", "fence/vehicle/2"];
    let first = read_until(&mut c, "both (empty) fences on subscribe", &|s| {
        ids.iter().all(|id| s.contains_key(*id))
    });
    assert_eq!(first.values().sum::<usize>(), 0, "{first:?}");
    // An exclusion circle in a corner of the room, out of both vehicles' way, to vehicle 2.
    let last = run_script(
        &py,
        "swarm_fence.py",
        &[
            format!("udpin:127.0.0.1:{gcs_port}"),
            "2".into(),
            "2.8".into(),
            "0.2".into(),
            "0.15".into(),
        ],
        Duration::from_secs(60),
        &mut [&mut p],
    );
    let fig: Value = serde_json::from_str(&last).unwrap();
    assert_eq!(fig["sysid"], 2, "{fig}");
    let after = read_until(&mut c, "vehicle 2's uploaded fence", &|s| {
        s.get(ids[1]) == Some(&1)
    });
    assert_eq!(after[ids[0]], 0, "vehicle 1 has no fence: {after:?}");
    p.stop_clean("TERM");
}

#[test]
fn the_foxglove_layout_shows_only_topics_the_view_publishes() {
    let text = std::fs::read_to_string(common::root().join("docs/foxglove-layout.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    let mut known: Vec<&str> = TOPICS.iter().map(|t| t.0).collect();
    known.extend(DISCOVERY_TOPICS.iter().map(|t| t.0));
    known.push(quadpilot::view::FENCE_TOPIC);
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
    all.extend(quadpilot::view::Topics::default().discovery());
    all.push(quadpilot::view::FENCE_TOPIC.to_string());
    all.sort();
    let mut want: Vec<String> = known.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(all, want);
}

/// `fly MISSION --in-process --view=127.0.0.1:0 --json --out DIR` running, with the SDK's
/// own log on (it says when a client's outbox is full), and its stderr.
struct FlyView {
    child: std::process::Child,
    log: tempfile::NamedTempFile,
}

impl FlyView {
    /// Start it (with `extra` options); it and the ws:// address it announced.
    fn start(mission: &str, extra: &[&str], out: &Path) -> (FlyView, String) {
        let log = tempfile::NamedTempFile::new().unwrap();
        let child = common::bin()
            .args([
                "fly",
                mission,
                "--in-process",
                "--view=127.0.0.1:0",
                "--json",
                "--out",
            ])
            .arg(out)
            .args(extra)
            .env("RUST_LOG", "warn,foxglove=info")
            .stdout(std::process::Stdio::null())
            .stderr(log.reopen().unwrap())
            .spawn()
            .unwrap();
        let mut f = FlyView { child, log };
        let t0 = std::time::Instant::now();
        let url = loop {
            let log = f.log();
            if let Some(l) = log.lines().find(|l| l.contains("Foxglove view on ")) {
                break ws_url(l);
            }
            assert!(f.child.try_wait().unwrap().is_none(), "fly exited:\n{log}");
            assert!(t0.elapsed() < Duration::from_secs(30), "no view:\n{log}");
            std::thread::sleep(Duration::from_millis(20));
        };
        (f, url)
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }

    /// Wait for the exit (at most `timeout`); the exit code.
    fn exit_code(&mut self, timeout: Duration) -> i32 {
        let t0 = std::time::Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s.code().unwrap_or(-1);
            }
            assert!(t0.elapsed() < timeout, "fly did not end:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for FlyView {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The poses of `flight.mcap`: log time → ENU translation.
fn mcap_poses(path: &Path) -> BTreeMap<u64, [f64; 3]> {
    let buf = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&buf)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/vehicle/pose")
        .map(|m| {
            let tf = foxglove::messages::FrameTransform::decode(&m.data[..]).unwrap();
            let t = tf.translation.unwrap();
            (m.log_time, [t.x, t.y, t.z])
        })
        .collect()
}

#[test]
fn fly_view_streams_poses_at_100_hz_of_simulated_time_that_are_the_logged_flight() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("maze");
    let (mut p, url) = FlyView::start("missions/maze.json", &[], &out);
    let mut c = FoxgloveClient::connect(&url, &[TOPICS[2].0, TOPICS[6].0], Duration::from_secs(10));
    assert_eq!(c.server.as_ref().unwrap()["name"], "quadpilot fly");
    assert_eq!(c.channels["/vehicle/pose"].1, "foxglove.FrameTransform");
    c.subscribe(&["/vehicle/pose", "/vehicle/state"]);
    // Every pose until the flight ends and the server closes the connection.
    let (mut poses, mut states) = (Vec::new(), 0usize);
    let t0 = std::time::Instant::now();
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the view never closed"
        );
        match c.frame() {
            Some(Frame::Binary(b)) => match message(&b) {
                Some((1, ns, payload)) => {
                    let tf = foxglove::messages::FrameTransform::decode(payload).unwrap();
                    let t = tf.translation.unwrap();
                    poses.push((ns, [t.x, t.y, t.z]));
                }
                Some((2, _, payload)) => {
                    let v: Value = serde_json::from_slice(payload).unwrap();
                    assert!(v["thrust_n"].as_f64().unwrap() > 0.0, "{v}");
                    states += 1;
                }
                _ => {}
            },
            Some(Frame::Closed) => break,
            _ => {}
        }
    }
    assert_eq!(p.exit_code(Duration::from_secs(30)), 0, "{}", p.log());
    assert!(poses.len() >= 300, "{} poses", poses.len());
    assert!(states >= 300, "{states} telemetry messages");
    // At the loop's rate in simulated time (one pose per 10 ms tick, none lost).
    let span = (poses.last().unwrap().0 - poses[0].0) as f64 * 1e-9;
    let hz = (poses.len() - 1) as f64 / span;
    assert!(hz >= 30.0, "{hz:.1} Hz");
    assert!((hz - 100.0).abs() <= 1.0, "{hz:.1} Hz: poses were dropped");
    // Each is the pose `flight.mcap` logged at the same simulated time, exactly.
    let logged = mcap_poses(&out.join("flight.mcap"));
    for (ns, xyz) in &poses {
        let want = logged
            .get(ns)
            .unwrap_or_else(|| panic!("no logged pose at {ns}"));
        assert_eq!(xyz, want, "at {ns}");
    }
    // …and its last pose is where the flight ended.
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let end = summary["final_position_m"].as_array().unwrap();
    let last = poses.last().unwrap().1;
    for (got, want) in last.iter().zip(end) {
        assert!(
            (got - want.as_f64().unwrap()).abs() < 1e-9,
            "{last:?} vs {end:?}"
        );
    }
}

/// Fill the server's queue for `hostile` (subscribed to `topics`, never reading) while the
/// flight `p` runs. Its 4 KiB receive buffer is the client's side; the server's send buffer on
/// loopback starts at megabytes (the kernel sizes it from the 64 KiB loopback segment), which a
/// short or light flight's stream need not fill. So it re-subscribes, each time making the
/// server replay the latched scene to it, until the server says its outbox is full (it then
/// drops the oldest messages for it: the SDK's log, `outbox for client ADDR full`).
fn fill_outbox(hostile: &mut FoxgloveClient, topics: &[&str], p: &mut FlyView) {
    let full = format!("outbox for client {} full", hostile.local_addr());
    let t0 = std::time::Instant::now();
    let mut resubscribed = 0;
    while !p.log().contains(&full) {
        assert!(
            p.child.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(60),
            "no {full:?} after {resubscribed} re-subscriptions:\n{}",
            p.log()
        );
        hostile
            .resubscribe(topics)
            .unwrap_or_else(|e| panic!("the server is gone ({e}):\n{}", p.log()));
        resubscribed += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    eprintln!(
        "{full} after {resubscribed} re-subscriptions, {:.2} s",
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn a_client_that_never_reads_does_not_stall_the_flight() {
    // The maze with no map (18 s, its learned map redrawn at 5 Hz: a heavy stream), first
    // lockstep with no view: the reference figures.
    let (code, lockstep) =
        common::fly_json(&["missions/maze.json", "--in-process", "--unknown-map"]);
    assert_eq!(code, 0, "{lockstep}");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("maze");
    let (mut p, url) = FlyView::start("missions/maze.json", &["--unknown-map"], &out);
    // Hostile: subscribes to every topic, then never reads again, and makes sure the server's
    // queue for it fills (not only the kernel's buffers) whatever the flight streams.
    let all: Vec<&str> = TOPICS
        .iter()
        .chain(&DISCOVERY_TOPICS)
        .map(|t| t.0)
        .collect();
    let mut hostile = FoxgloveClient::connect_with(&url, &all, Duration::from_secs(10), Some(4096));
    hostile.subscribe(&all);
    // A well-behaved client beside it still gets the poses.
    let mut good = FoxgloveClient::connect(&url, &all[2..3], Duration::from_secs(10));
    good.subscribe(&["/vehicle/pose"]);
    fill_outbox(&mut hostile, &all, &mut p);
    let mut poses = Vec::new();
    let t0 = std::time::Instant::now();
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the view never closed"
        );
        match good.frame() {
            Some(Frame::Binary(b)) => {
                if let Some((1, ns, _)) = message(&b) {
                    poses.push(ns);
                }
            }
            Some(Frame::Closed) => break,
            _ => {}
        }
    }
    assert_eq!(p.exit_code(Duration::from_secs(30)), 0, "{}", p.log());
    let log = p.log();
    assert!(!log.contains("ticks dropped"), "{log}");
    let viewed: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    // The flight is the lockstep one, tick for tick: nothing stalled the loop or its time.
    for k in [
        "sim_time_s",
        "rms_error_m",
        "max_error_m",
        "flown_path_m",
        "min_clearance_m",
        "ending",
    ] {
        assert_eq!(viewed[k], lockstep[k], "{k}");
    }
    // Paced, it kept to the wall clock.
    let (wall, sim) = (
        viewed["wall_time_s"].as_f64().unwrap(),
        viewed["sim_time_s"].as_f64().unwrap(),
    );
    assert!(
        wall <= sim * 1.05 + 0.5,
        "{wall} s of wall time for {sim} s"
    );
    let span = (poses.last().unwrap() - poses[0]) as f64 * 1e-9;
    let hz = (poses.len() - 1) as f64 / span;
    assert!(
        poses.len() >= 300 && hz >= 30.0,
        "{} poses at {hz:.1} Hz",
        poses.len()
    );
    drop(hostile);
}

/// The small two-vehicle swarm of the swarm view tests (a few seconds of flight).
const PAIR: &str = "tests/fixtures/swarm/pair.json";

/// The topics of swarm vehicle `id` (system id), with their schemas: a single vehicle's
/// under `/vehicle/{id}` instead of `/vehicle`.
fn swarm_topics(id: usize) -> Vec<(String, &'static str)> {
    TOPICS[1..]
        .iter()
        .map(|(t, s)| (t.replacen("/vehicle", &format!("/vehicle/{id}"), 1), *s))
        .collect()
}

/// Per vehicle of a swarm's `flight.csv` (its `vehicle` column): the rows, i.e. its ticks,
/// and its last position (ENU).
fn swarm_ticks(dir: &Path) -> BTreeMap<String, (usize, [f64; 3])> {
    let text = std::fs::read_to_string(dir.join("flight.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (x, y, z) = (col("x_m"), col("y_m"), col("z_m"));
    let mut out: BTreeMap<String, (usize, [f64; 3])> = BTreeMap::new();
    for l in lines {
        let c: Vec<&str> = l.split(',').collect();
        let e = out.entry(c[0].to_string()).or_insert((0, [0.0; 3]));
        e.0 += 1;
        e.1 = [x, y, z].map(|i| c[i].parse().unwrap());
    }
    out
}

#[test]
fn a_swarm_out_writes_flight_mcap_with_every_vehicle_under_its_own_prefix() {
    let (summary, dir) = fly_out(&[PAIR]);
    assert_eq!(summary["reached_goal"], true, "{summary}");
    let out = dir.path().join("run");
    let per = swarm_ticks(&out);
    assert_eq!(per.keys().collect::<Vec<_>>(), ["1", "2"]);
    let path = out.join("flight.mcap");
    let (topics, sum) = read_mcap(&path);
    // The shared map once, every vehicle's own topics, nothing under the single prefix.
    let mut want: Vec<String> = vec!["/map".into()];
    for id in 1..=2 {
        want.extend(swarm_topics(id).into_iter().map(|t| t.0));
    }
    want.sort();
    assert_eq!(topics.keys().cloned().collect::<Vec<_>>(), want);
    assert!(sum.chunk_indexes.iter().all(|c| c.compression == "zstd"));
    assert_eq!(topics["/map"].times.len(), 1);
    let mission = quadpilot::mission::load(common::root().join(PAIR)).unwrap();
    let mut colours = Vec::new();
    for id in 1..=2 {
        let (n, end) = per[&id.to_string()];
        assert!(n > 300, "vehicle {id}: {n} ticks");
        for (topic, schema) in swarm_topics(id) {
            let r = &topics[&topic];
            assert_eq!(r.schema, schema, "{topic}");
            assert!(r.times.windows(2).all(|w| w[0] <= w[1]), "{topic}");
        }
        let p = format!("/vehicle/{id}");
        // One pose, setpoint and telemetry message per tick of the vehicle (within 1 %).
        for t in ["pose", "setpoint", "state"] {
            let c = topics[&format!("{p}/{t}")].times.len();
            assert!(
                (c as f64 - n as f64).abs() <= 0.01 * n as f64,
                "{p}/{t}: {c} messages for {n} ticks"
            );
        }
        for t in ["plan", "model"] {
            assert_eq!(topics[&format!("{p}/{t}")].times.len(), 1, "{p}/{t}");
        }
        // Its own frame, and its last pose is where its flight ended.
        let tf = foxglove::messages::FrameTransform::decode(&topics[&format!("{p}/pose")].last[..])
            .unwrap();
        assert_eq!(tf.child_frame_id, format!("vehicle/{id}"));
        let t = tf.translation.unwrap();
        for (got, want) in [t.x, t.y, t.z].iter().zip(end) {
            assert!((got - want).abs() < 1e-6, "vehicle {id}: {t:?} vs {end:?}");
        }
        // Its plan: its own start and goal, its reference in a colour of its own.
        let plan = scene(&topics[&format!("{p}/plan")]);
        let v = &mission.vehicles[id - 1];
        let labelled = |name: &str| {
            let e = &plan.entities[0];
            let k = e.texts.iter().position(|x| x.text == name).unwrap();
            let q = e.texts[k].pose.as_ref().unwrap().position.as_ref().unwrap();
            nalgebra::Vector3::new(q.x, q.y, q.z - 0.15)
        };
        assert!((labelled("start") - v.start).norm() < 1e-9);
        assert!((labelled("goal") - v.goal).norm() < 1e-9);
        let reference = plan.entities[0]
            .lines
            .iter()
            .find(|l| l.thickness == 3.0)
            .expect("a reference line");
        colours.push(format!("{:?}", reference.color));
        assert!(reference.points.len() > 100, "{}", reference.points.len());
    }
    assert_ne!(colours[0], colours[1], "each vehicle in its own colour");
    // The whole file is in simulated-time order (tick by tick, every vehicle in turn).
    let buf = std::fs::read(&path).unwrap();
    let all: Vec<u64> = mcap::MessageStream::new(&buf)
        .unwrap()
        .map(|m| m.unwrap().log_time)
        .collect();
    assert!(all.windows(2).all(|w| w[0] <= w[1]), "log times go back");

    // The Python reader sees the same.
    let v = mcap_read_py(&path);
    for (topic, r) in &topics {
        let t = &v["topics"][topic];
        assert_eq!(t["schema"], r.schema.as_str(), "{topic}: {v}");
        assert_eq!(t["count"], r.times.len(), "{topic}");
        assert_eq!(t["monotonic"], true, "{topic}");
    }
    assert_eq!(v["metadata"]["quadpilot.swarm"]["vehicles"], "2");
}

#[test]
fn a_swarm_view_streams_every_vehicle_and_a_client_that_never_reads_stalls_nothing() {
    let (code, lockstep) = common::fly_json(&[PAIR]);
    assert_eq!(code, 0, "{lockstep}");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pair");
    let (mut p, url) = FlyView::start(PAIR, &[], &out);
    let poses = ["/vehicle/1/pose", "/vehicle/2/pose"];
    // Hostile: the map and every topic of both vehicles, then never reads again; its outbox
    // is made to fill (this short flight's own stream fits in the kernel's buffers).
    let all: Vec<String> = std::iter::once("/map".to_string())
        .chain((1..=2).flat_map(|id| swarm_topics(id).into_iter().map(|t| t.0)))
        .collect();
    let all: Vec<&str> = all.iter().map(|s| s.as_str()).collect();
    let mut hostile = FoxgloveClient::connect_with(&url, &all, Duration::from_secs(10), Some(4096));
    hostile.subscribe(&all);
    let mut c = swarm_pose_client(&url, "quadpilot fly", &poses);
    fill_outbox(&mut hostile, &all, &mut p);
    let mut got: [Vec<(u64, [f64; 3], String)>; 2] = [Vec::new(), Vec::new()];
    let t0 = std::time::Instant::now();
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the view never closed"
        );
        match c.frame() {
            Some(Frame::Binary(b)) => {
                if let Some((sub @ 1..=2, ns, payload)) = message(&b) {
                    let tf = foxglove::messages::FrameTransform::decode(payload).unwrap();
                    let t = tf.translation.unwrap();
                    got[sub as usize - 1].push((ns, [t.x, t.y, t.z], tf.child_frame_id));
                }
            }
            Some(Frame::Closed) => break,
            _ => {}
        }
    }
    assert_eq!(p.exit_code(Duration::from_secs(30)), 0, "{}", p.log());
    let log = p.log();
    assert!(!log.contains("ticks dropped"), "{log}");
    let viewed: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    // The flight is the lockstep one: nothing stalled the loop or its time.
    for k in [
        "sim_time_s",
        "rms_error_m",
        "max_error_m",
        "min_separation_m",
        "ending",
    ] {
        assert_eq!(viewed[k], lockstep[k], "{k}");
    }
    for (a, b) in viewed["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .zip(lockstep["vehicles"].as_array().unwrap())
    {
        assert_eq!(a["rms_error_m"], b["rms_error_m"]);
    }
    // Paced to the wall clock, and kept up with it.
    let (wall, sim) = (
        viewed["wall_time_s"].as_f64().unwrap(),
        viewed["sim_time_s"].as_f64().unwrap(),
    );
    assert!(
        wall >= sim * 0.95 && wall <= sim * 1.05 + 0.5,
        "{wall} s of wall time for {sim} s"
    );
    // Each vehicle's poses at the loop's rate, in its own frame, each the pose flight.mcap
    // logged for that vehicle at the same simulated time.
    let buf = std::fs::read(out.join("flight.mcap")).unwrap();
    for (i, g) in got.iter().enumerate() {
        let id = i + 1;
        assert!(g.len() >= 300, "vehicle {id}: {} poses", g.len());
        assert!(g.iter().all(|x| x.2 == format!("vehicle/{id}")));
        let span = (g.last().unwrap().0 - g[0].0) as f64 * 1e-9;
        let hz = (g.len() - 1) as f64 / span;
        assert!((hz - 100.0).abs() <= 1.0, "vehicle {id}: {hz:.1} Hz");
        let topic = format!("/vehicle/{id}/pose");
        let logged: BTreeMap<u64, [f64; 3]> = mcap::MessageStream::new(&buf)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == topic)
            .map(|m| {
                let t = foxglove::messages::FrameTransform::decode(&m.data[..])
                    .unwrap()
                    .translation
                    .unwrap();
                (m.log_time, [t.x, t.y, t.z])
            })
            .collect();
        for (ns, xyz, _) in g {
            assert_eq!(logged.get(ns), Some(xyz), "vehicle {id} at {ns}");
        }
    }
    drop(hostile);
}

#[test]
fn after_a_final_hold_the_plan_shows_the_hold_not_the_last_trajectory() {
    // The goal is sealed off: the flight learns it, holds where its reference is and ends
    // as no_path. The view's last plan is that hold, not the trajectory no longer flown.
    let (summary, dir) = fly_out(&["tests/fixtures/unknown/sealed_goal.json"]);
    assert_eq!(summary["ending"], "no_path", "{summary}");
    let plans = scenes(&dir.path().join("run/flight.mcap"), "/vehicle/plan");
    assert!(plans.len() >= 2, "{} plans", plans.len());
    let has_reference = |u: &foxglove::messages::SceneUpdate| {
        u.entities[0]
            .lines
            .iter()
            .any(|l| l.thickness == 3.0 && l.points.len() >= 2)
    };
    assert!(
        has_reference(&plans[0].1),
        "the first plan flies a trajectory"
    );
    let (_, last) = plans.last().unwrap();
    assert!(!has_reference(last), "the hold still draws a trajectory");
    let e = &last.entities[0];
    let k = e
        .texts
        .iter()
        .position(|t| t.text == "hold")
        .expect("a hold label");
    let at = e.texts[k].pose.as_ref().unwrap().position.as_ref().unwrap();
    // The mission's items stay; the hold is where the vehicle ended (it brakes onto it).
    assert!(e.texts.iter().any(|t| t.text == "goal"));
    let end = summary["final_position_m"].as_array().unwrap();
    let d = ((at.x - end[0].as_f64().unwrap()).powi(2)
        + (at.y - end[1].as_f64().unwrap()).powi(2)
        + (at.z - 0.15 - end[2].as_f64().unwrap()).powi(2))
    .sqrt();
    assert!(d < 0.2, "hold {d} m from where the flight ended");
}
