//! Shared by the real-client interop tests (`gcs_mavsdk`, `gcs_mavproxy`): find the venv
//! python with the client installed, start `quadpilot serve` on free ports, run one script of
//! `tests/py/` against it with a hard timeout. Without the python or the package the tests FAIL
//! and say to run `scripts/test.sh` — they never skip silently.

#![allow(dead_code)] // each test binary uses its own subset

use std::io::Read;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `QUADPILOT_PYTHON` (exported by `scripts/test.sh`) or `.venv/bin/python`, if it can
/// `import <module>`; else panic with what to do.
pub fn python_with(module: &str, requirement: &str) -> PathBuf {
    let candidates: Vec<PathBuf> = std::env::var_os("QUADPILOT_PYTHON")
        .map(PathBuf::from)
        .into_iter()
        .chain([root().join(".venv/bin/python")])
        .collect();
    for p in &candidates {
        if p.exists() {
            let ok = Command::new(p)
                .args(["-W", "ignore", "-c", &format!("import {module}")])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .map(|s| s.success())
                .unwrap_or(false);
            if ok {
                return p.clone();
            }
        }
    }
    panic!(
        "no python with `{module}` ({requirement}) found (tried {candidates:?}): run \
         scripts/test.sh, which installs tests/requirements.txt into .venv and exports \
         QUADPILOT_PYTHON"
    );
}

pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A running `quadpilot serve`, killed on drop.
pub struct Server {
    pub child: Child,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    /// Start `serve MISSION` sending telemetry to `gcs_port` and `api_port` on loopback from
    /// ephemeral local ports (so tests run in parallel), with `extra` options.
    pub fn start(mission: &str, gcs_port: u16, api_port: u16, extra: &[&str]) -> Server {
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

    /// Stop it and return what it printed.
    pub fn stderr(&mut self) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let mut s = String::new();
        if let Some(e) = self.child.stderr.as_mut() {
            let _ = e.read_to_string(&mut s);
        }
        s
    }
}

/// Run `tests/py/<script> args` with `python`, killed after `timeout`; panics with its output
/// and the server's on failure. Returns the script's last stdout line (JSON figures).
pub fn run_script(
    python: &Path,
    script: &str,
    args: &[String],
    timeout: Duration,
    server: &mut Server,
) -> String {
    use std::os::unix::process::CommandExt;
    // Its own process group, so a timeout also ends the clients it started (mavsdk_server,
    // mavproxy.py) rather than orphaning them.
    let mut child = Command::new(python)
        .current_dir(root().join("tests/py"))
        .arg(script)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .expect("start python");
    // Drain both pipes in threads so a chatty client never blocks on a full pipe.
    let drain = |r: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            if let Some(mut r) = r {
                let _ = r.read_to_string(&mut s);
            }
            s
        })
    };
    let out = drain(
        child
            .stdout
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    let err = drain(
        child
            .stderr
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if t0.elapsed() > timeout {
            let _ = Command::new("kill")
                .args(["-KILL", "--", &format!("-{}", child.id())])
                .status();
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = out.join().unwrap_or_default();
    let err = err.join().unwrap_or_default();
    match status {
        Some(s) if s.success() => {
            let last = out.lines().last().unwrap_or("").to_string();
            eprintln!("{script} ({:.1} s): {last}", t0.elapsed().as_secs_f64());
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
