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

/// A loopback UDP port free now, for a socket bound later by someone else (a python client's
/// `udpin`, serve's `--udpin`).
///
/// Not one the kernel hands out for port 0 (the old way): until the late bind that port is
/// free again, and parallel tests bind port 0 all the time (serve's local ports, the clients'
/// sockets, mavsdk_server), so one could take it. Ports are taken from the
/// [`RESERVED_SPAN`] ports just below the kernel's ephemeral range
/// (`/proc/sys/net/ipv4/ip_local_port_range`), which port-0 binds never use; from a start
/// that differs by process, never the same one twice in a process, and only one that binds
/// now. Falls back to port 0 where there is no room below the ephemeral range.
pub fn free_udp_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let ephemeral_low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u32>().ok())
        .unwrap_or(32768);
    if ephemeral_low >= 1024 + RESERVED_SPAN {
        let base = ephemeral_low - RESERVED_SPAN;
        let start = std::process::id().wrapping_mul(2_654_435_761) % RESERVED_SPAN;
        for _ in 0..RESERVED_SPAN {
            let i = NEXT.fetch_add(1, Ordering::Relaxed);
            let port = (base + (start + i) % RESERVED_SPAN) as u16;
            if UdpSocket::bind(("127.0.0.1", port)).is_ok() {
                return port;
            }
        }
    }
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// How many ports below the ephemeral range [`free_udp_port`] takes from.
pub const RESERVED_SPAN: u32 = 8000;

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
