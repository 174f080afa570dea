//! Security and logging of the GCS link against the real `quadpilot serve`, with pymavlink:
//! MAVLink 2 signing (`--signing-key`) and the GCS tlog (`--tlog`, read back by pymavlink's
//! `mavlogdump.py`). Python as in `gcs_pymavlink.rs` (`QUADPILOT_PYTHON` or `.venv`).

use std::io::Read;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn python() -> PathBuf {
    let candidates: Vec<PathBuf> = std::env::var_os("QUADPILOT_PYTHON")
        .map(PathBuf::from)
        .into_iter()
        .chain([root().join(".venv/bin/python")])
        .collect();
    for p in &candidates {
        if p.exists() {
            let ok = Command::new(p)
                .args(["-c", "import pymavlink"])
                .status()
                .map(|s| s.success())
                .unwrap_or(false);
            if ok {
                return p.clone();
            }
        }
    }
    panic!(
        "no python with pymavlink found (tried {candidates:?}): run scripts/test.sh, which \
         installs tests/requirements.txt into .venv and exports QUADPILOT_PYTHON"
    );
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A running `quadpilot serve`, killed on drop.
struct Server {
    child: Child,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    fn stderr(&mut self) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let mut s = String::new();
        if let Some(e) = self.child.stderr.as_mut() {
            let _ = e.read_to_string(&mut s);
        }
        s
    }
}

/// Start `serve` sending to `gcs_port` (and an unused API port) from ephemeral local ports.
fn serve(mission: &str, gcs_port: u16, extra: &[&str]) -> Server {
    let api_port = free_udp_port();
    let child = Command::new(env!("CARGO_BIN_EXE_quadpilot"))
        .current_dir(root())
        .args(["serve", mission])
        .args(["--gcs-port", &gcs_port.to_string()])
        .args(["--api-port", &api_port.to_string()])
        .args(["--gcs-local-port", "0", "--api-local-port", "0"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start quadpilot serve");
    Server { child }
}

/// Run `tests/py/<script>` with `args`; returns its last stdout line (JSON figures).
fn run_script(script: &str, args: &[String], timeout: Duration, server: &mut Server) -> String {
    let py = python();
    let mut child = Command::new(&py)
        .current_dir(root().join("tests/py"))
        .arg(Path::new(script))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start python");
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut out = String::new();
    let mut err = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    match status {
        Some(s) if s.success() => {
            let last = out.lines().last().unwrap_or("").to_string();
            eprintln!("{script}: {last}");
            last
        }
        s => panic!(
            "{script} {}\n--- stdout\n{out}\n--- stderr\n{err}\n--- server stderr\n{}",
            match s {
                Some(s) => format!("failed: {s}"),
                None => format!("timed out after {timeout:?}"),
            },
            server.stderr()
        ),
    }
}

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
