//! The harness shared by the pymavlink interop tests (gcs_pymavlink.rs, gcs_security.rs): find
//! the venv's python, start `quadpilot serve` on free ports, run one `tests/py/` script against it
//! with a timeout, and report the server's stderr on failure.
#![allow(dead_code)]

use std::io::Read;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn python() -> PathBuf {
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
pub fn serve(mission: &str, gcs_port: u16, extra: &[&str]) -> Server {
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
pub fn run_script(script: &str, args: &[String], timeout: Duration, server: &mut Server) -> String {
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
