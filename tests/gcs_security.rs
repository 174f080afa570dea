//! Security and logging of the GCS link against the real `quadpilot serve`, with pymavlink:
//! MAVLink 2 signing (`--signing-key`) and the GCS tlog (`--tlog`, read back by pymavlink's
//! `mavlogdump.py`). Python as in `gcs_pymavlink.rs` (`QUADPILOT_PYTHON` or `.venv`).

mod pymavlink_harness;
use pymavlink_harness::*;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn pymavlink_signing_only_the_key_holder_sets_params_and_arms() {
    let port = free_udp_port();
    let udpin = free_udp_port();
    let dir = tempfile::tempdir().unwrap();
    let key = "3f".repeat(16) + &"a1".repeat(16);
    let key_file = dir.path().join("gcs.key");
    std::fs::write(&key_file, format!("{key}\n")).unwrap();
    let listen = format!("127.0.0.1:{udpin}");
    let mut server = serve(
        "missions/maze.json",
        port,
        &[
            "--speedup",
            "4",
            "--udpin",
            &listen,
            "--signing-key",
            key_file.to_str().unwrap(),
        ],
    );
    run_script(
        "gcs_signing.py",
        &[format!("udpout:127.0.0.1:{udpin}"), key],
        Duration::from_secs(120),
        &mut server,
    );
}

#[test]
fn serve_rejects_a_malformed_signing_key() {
    let dir = tempfile::tempdir().unwrap();
    let key_file = dir.path().join("bad.key");
    std::fs::write(&key_file, "my passphrase").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_quadpilot"))
        .current_dir(root())
        .args([
            "serve",
            "missions/maze.json",
            "--no-udpout",
            "--udpin",
            "127.0.0.1:0",
        ])
        .args([
            "--signing-key",
            key_file.to_str().unwrap(),
            "--duration",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("64 hexadecimal"), "{err}");
}

#[test]
fn gcs_tlog_reads_back_with_mavlogdump() {
    let port = free_udp_port();
    let dir = tempfile::tempdir().unwrap();
    let tlog = dir.path().join("gcs.tlog");
    let t_start = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let mut server = serve(
        "missions/maze.json",
        port,
        &[
            "--speedup",
            "4",
            "--tlog",
            tlog.to_str().unwrap(),
            "--duration",
            "8",
        ],
    );
    run_script(
        "gcs_tlog_client.py",
        &[format!("udpin:127.0.0.1:{port}")],
        Duration::from_secs(60),
        &mut server,
    );
    // Let serve finish on its own (--duration), so the file is complete.
    let t0 = Instant::now();
    while server.child.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let py = python();
    let dump = py.parent().unwrap().join("mavlogdump.py");
    assert!(dump.exists(), "{} missing", dump.display());
    let out = Command::new(&py)
        .arg(&dump)
        .args(["--dialect", "common", "--format", "json"])
        .arg(&tlog)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut types = std::collections::HashMap::<String, usize>::new();
    let mut stamps = Vec::new();
    let mut command_long = 0;
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        let ty = v["meta"]["type"].as_str().unwrap_or("").to_string();
        if ty == "COMMAND_LONG" && v["data"]["command"] == 512 {
            command_long += 1;
        }
        if let Some(t) = v["meta"]["timestamp"].as_f64() {
            stamps.push(t);
        }
        *types.entry(ty).or_default() += 1;
    }
    eprintln!("tlog: {} records, {types:?}", stamps.len());
    assert!(
        types.get("HEARTBEAT").copied().unwrap_or(0) >= 4,
        "{types:?}"
    );
    assert!(
        command_long >= 1,
        "the test's COMMAND_LONG is in the tlog: {types:?}"
    );
    assert!(types.contains_key("COMMAND_ACK"), "{types:?}");
    // Wall-clock stamps (UNIX seconds), within the test's run, non-decreasing.
    assert!(stamps.windows(2).all(|w| w[0] <= w[1]));
    assert!(
        stamps
            .iter()
            .all(|t| *t >= t_start - 1.0 && *t <= t_start + 120.0),
        "{:?}",
        &stamps[..3.min(stamps.len())]
    );
}
