//! What the integration tests share, so that each says only what it checks:
//! - the binary and the repository: [`bin`], [`run`], [`root`]; campaign commands with no
//!   scheduler variable but the test's ([`run_unscheduled`]) and their `runs.jsonl`
//!   ([`runs_without`]);
//! - flights through the command line and their figures: [`fly_json`], [`golden`] (the eight
//!   missions' exact figures, `tests/golden/missions/`), [`assert_near_golden`] (bounds near what
//!   the stack measurably does, not far above it);
//! - helper processes — `quadpilot sitl`, `quadpilot serve` — on free ports, each waited for on
//!   evidence that it is up (its own line on stderr, its port bound), never a fixed sleep, with
//!   a clean SIGTERM stop that returns what it printed: [`Proc`];
//! - real-client scripts (`tests/py/`) against those processes: [`run_script`], on the python
//!   and free-port harness of `tests/interop/` (re-exported);
//! - signing keys on disk: [`write_key`], [`hex`];
//! - a reference against a flight profile's limits at every millisecond: [`assert_within`];
//! - a Foxglove WebSocket client, and the `ws://` address a view's start line announces:
//!   [`foxglove`] ([`foxglove::ws_url`]).
//!
//! Each test binary uses its own subset: `mod common;` at its top.

#![allow(dead_code)]

pub mod foxglove;
#[path = "../interop/mod.rs"]
mod interop;

pub use interop::{free_udp_port, python_with, root, Server};
use serde_json::Value;
use std::io::Read;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `quadpilot` (the binary under test), run in the repository root.
pub fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_quadpilot"));
    c.current_dir(root());
    c
}

/// What a finished command said.
#[derive(Debug)]
pub struct Ran {
    /// The exit code (`None`: killed by a signal).
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

/// Run `quadpilot ARGS` to its end; its output also goes to the test's log.
pub fn run(args: &[&str]) -> Ran {
    let mut c = bin();
    c.args(args);
    run_command(c, &format!("quadpilot {args:?}"))
}

/// Run the prepared command `c` (said as `what` in the log) to its end.
pub fn run_command(mut c: std::process::Command, what: &str) -> Ran {
    let out = c.output().expect("run quadpilot");
    let ran = Ran {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    };
    eprintln!(
        "{what} → {:?}\n--- stdout\n{}--- stderr\n{}",
        ran.code, ran.stdout, ran.stderr
    );
    ran
}

/// Every variable a scheduler sets that `batch`, `compare` and `merge` read. [`run_unscheduled`]
/// clears them, so that a test run inside a Slurm array or a Kubernetes Job still says only what
/// the test gives it.
pub const SCHEDULER_VARS: [&str; 7] = [
    "SLURM_ARRAY_TASK_ID",
    "SLURM_ARRAY_TASK_MIN",
    "SLURM_ARRAY_TASK_MAX",
    "SLURM_ARRAY_TASK_STEP",
    "SLURM_ARRAY_TASK_COUNT",
    "JOB_COMPLETION_INDEX",
    "QUADPILOT_SHARD_COUNT",
];

/// `quadpilot ARGS` to its end, with no scheduler variable but those of `env`.
pub fn run_unscheduled(args: &[&str], env: &[(&str, &str)]) -> Ran {
    let mut c = bin();
    for v in SCHEDULER_VARS {
        c.env_remove(v);
    }
    c.args(args).envs(env.iter().copied());
    run_command(c, &format!("quadpilot {args:?} {env:?}"))
}

/// A path as a command-line argument.
pub fn arg(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// The `runs.jsonl` of a campaign directory, each line without the wall-clock `fields` of its
/// row (they differ between any two runs).
pub fn runs_without(dir: &Path, fields: &[&str]) -> Vec<Value> {
    std::fs::read_to_string(dir.join("runs.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            let row = v["row"].as_object_mut().expect("a row object");
            for f in fields {
                row.remove(*f);
            }
            v
        })
        .collect()
}

/// `quadpilot fly ARGS --json`: the exit code and the figures (its last stdout line).
pub fn fly_json(args: &[&str]) -> (i32, Value) {
    let ran = run(&[&["fly"], args, &["--json"]].concat());
    let line = ran
        .stdout
        .lines()
        .last()
        .unwrap_or_else(|| panic!("fly {args:?}: no output; stderr: {}", ran.stderr));
    let v = serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("fly {args:?}: {e}: {line:?}; stderr: {}", ran.stderr));
    (ran.code.expect("fly exited by a signal"), v)
}

/// The `DISTANCE_SENSOR` messages of the tlog at `path` (a flight's `vehicle_wire.tlog`), in
/// the order they crossed the link.
pub fn distance_sensors(path: &Path) -> Vec<mavlink::dialects::common::DISTANCE_SENSOR_DATA> {
    quadpilot::tlog::TlogReader::open(path)
        .unwrap()
        .read_all()
        .unwrap()
        .into_iter()
        .filter_map(|r| match r.message {
            qp_wire::codec::MavMessage::DISTANCE_SENSOR(d) => Some(d),
            _ => None,
        })
        .collect()
}

/// The golden figures of mission `name` (`tests/golden/missions/NAME.json`, kept exact by
/// `tests/missions.rs`).
pub fn golden(name: &str) -> Value {
    let p = root().join(format!("tests/golden/missions/{name}.json"));
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

/// How far a flight may be from its mission's golden figures.
#[derive(Debug, Clone, Copy)]
pub struct Near {
    /// Tracking error RMS and max at most this, m.
    pub rms_m: f64,
    pub max_m: f64,
    /// Flight time, planned and flown path length within this fraction of the golden ones.
    pub rel: f64,
}

/// The figure `f` of `v` as a number.
pub fn num(v: &Value, f: &str) -> f64 {
    v[f].as_f64()
        .unwrap_or_else(|| panic!("no number {f} in {v}"))
}

/// A flight `v` (`fly --json` figures) reached the goal without collision, tracked within
/// `near`'s RMS and max, and took the golden flight time and path lengths of mission `name`
/// within `near.rel`.
pub fn assert_near_golden(name: &str, v: &Value, near: Near) {
    let g = golden(name);
    assert_eq!(v["reached_goal"], true, "{name}: {v}");
    assert_eq!(v["collided"], false, "{name}: {v}");
    assert!(
        num(v, "rms_error_m") <= near.rms_m,
        "{name}: RMS over {near:?}: {v}"
    );
    assert!(
        num(v, "max_error_m") <= near.max_m,
        "{name}: max over {near:?}: {v}"
    );
    for f in ["flight_time_s", "path_length_m", "flown_path_m"] {
        let (got, want) = (num(v, f), num(&g, f));
        assert!(
            (got - want).abs() <= near.rel * want,
            "{name}: {f} {got} vs golden {want} (±{} %): {v}",
            near.rel * 100.0
        );
    }
}

/// A `quadpilot` process that runs until stopped (`sitl`, `serve`): its stderr goes to a file
/// so that a test can wait for a line while it runs, and shows it when something fails. Killed
/// on drop.
pub struct Proc {
    /// The child, in the interop harness's wrapper (what [`run_script`] needs).
    pub server: Server,
    log: tempfile::NamedTempFile,
    what: String,
}

impl Proc {
    /// Start `quadpilot ARGS`.
    pub fn spawn(args: &[&str]) -> Proc {
        let log = tempfile::NamedTempFile::new().unwrap();
        let child = bin()
            .args(args)
            .stdout(Stdio::null())
            .stderr(log.reopen().unwrap())
            .spawn()
            .expect("start quadpilot");
        Proc {
            server: Server { child },
            log,
            what: format!("quadpilot {}", args.join(" ")),
        }
    }

    /// `quadpilot serve MISSION` sending telemetry to `gcs_port` and an unused API port, from
    /// ephemeral local ports (tests run in parallel), with `extra` options; returned once it
    /// says it is serving (every GCS link bound, the vehicle connected).
    pub fn serve(mission: &str, gcs_port: u16, extra: &[&str]) -> Proc {
        let (gcs, api) = (gcs_port.to_string(), free_udp_port().to_string());
        let mut args = vec!["serve", mission, "--gcs-port", &gcs, "--api-port", &api];
        args.extend(["--gcs-local-port", "0", "--api-local-port", "0"]);
        args.extend(extra);
        let mut p = Proc::spawn(&args);
        p.wait_for("quadpilot serving", Duration::from_secs(30));
        p
    }

    /// [`Proc::serve`] of `mission` at `speedup` that sends nothing first and listens for its
    /// GCS (`--no-udpout --udpin`) at a free 127.0.0.1 port: what `quadpilot upload --to
    /// udp:ADDR` and a pymavlink `udpout:ADDR` then talk to. The process and ADDR.
    pub fn serve_listening(mission: &str, speedup: &str) -> (Proc, String) {
        let listen = format!("127.0.0.1:{}", free_udp_port());
        let p = Proc::serve(
            mission,
            free_udp_port(),
            &["--no-udpout", "--udpin", &listen, "--speedup", speedup],
        );
        (p, listen)
    }

    /// `quadpilot sitl ARGS` on 127.0.0.1 at a free port; returned once that port is bound.
    /// The address, as `fly --sitl` and `serve --sitl` take it, is the second value.
    pub fn sitl(args: &[&str]) -> (Proc, String) {
        let addr = format!("127.0.0.1:{}", free_udp_port());
        let mut p = Proc::spawn(&[&["sitl", "--bind", &addr], args].concat());
        p.wait_for("SITL listening", Duration::from_secs(30));
        // The line comes just before the bind: wait for the port to be taken.
        let t0 = Instant::now();
        while UdpSocket::bind(&addr).is_ok() {
            p.assert_running();
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "{}: {addr} not bound within 30 s\n{}",
                p.what,
                p.log()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        (p, addr)
    }

    /// What it printed on stderr so far.
    pub fn log(&self) -> String {
        let mut s = String::new();
        let _ = std::fs::File::open(self.log.path()).and_then(|mut f| f.read_to_string(&mut s));
        s
    }

    fn assert_running(&mut self) {
        if let Some(st) = self.server.child.try_wait().unwrap() {
            panic!("{} exited ({st}):\n{}", self.what, self.log());
        }
    }

    /// The first stderr line containing `needle`, waited for up to `timeout`; panics with the
    /// log if the process exits or the line does not come.
    pub fn wait_for(&mut self, needle: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.log().lines().find(|l| l.contains(needle)) {
                return l.to_string();
            }
            self.assert_running();
            assert!(
                t0.elapsed() < timeout,
                "{} did not say {needle:?} within {timeout:?}:\n{}",
                self.what,
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stop it cleanly with `signal` (`"TERM"` for `serve`, `"INT"`, Ctrl-C, for `sitl`), wait
    /// for the exit (at most 20 s), require success; the log.
    pub fn stop_clean(&mut self, signal: &str) -> String {
        let pid = self.server.child.id().to_string();
        let sent = Command::new("kill")
            .args([&format!("-{signal}"), &pid])
            .status()
            .unwrap();
        assert!(sent.success(), "kill -{signal} {pid}");
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.server.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "{} did not stop on SIG{signal}:\n{}",
                self.what,
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let log = self.log();
        assert!(
            status.success(),
            "{} exited with {status}:\n{log}",
            self.what
        );
        log
    }
}

/// Run `tests/py/<script> ARGS` with `python` against `procs`, killed after `timeout`; panics
/// with its output and every process's log on failure. Returns the script's last stdout line
/// (its JSON figures).
pub fn run_script(
    python: &Path,
    script: &str,
    args: &[String],
    timeout: Duration,
    procs: &mut [&mut Proc],
) -> String {
    let first = &mut procs.first_mut().expect("a process to run against").server;
    let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        interop::run_script(python, script, args, timeout, first)
    }));
    match ran {
        Ok(last) => last,
        Err(e) => {
            let what = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            let logs: Vec<String> = procs
                .iter()
                .map(|p| format!("--- {}\n{}", p.what, p.log()))
                .collect();
            panic!("{what}\n{}", logs.join("\n"))
        }
    }
}

/// The venv's python with pymavlink (see `tests/interop/`).
pub fn pymavlink() -> PathBuf {
    python_with("pymavlink", "pymavlink")
}

/// QGroundControl's way from outside, through the real binaries: `quadpilot serve FIELD
/// --speedup 50` running, `quadpilot upload PLAN` to it (must exit 0), then pymavlink
/// (tests/py/gcs_field_square.py) arms, starts and judges the flight of the plan over the
/// field. The upload's stdout and the script's figures.
pub fn fly_plan_over_field(field: &str, plan: &Path) -> (String, String) {
    let (serve, listen) = Proc::serve_listening(field, "50");
    upload_and_fly(
        serve,
        &listen,
        field,
        plan,
        &[],
        "gcs_field_square.py",
        Duration::from_secs(300),
    )
}

/// `quadpilot upload PLAN` (with `upload_args`) to `serve` listening at `listen`, then the
/// pymavlink `script` (given the link, the plan and the field) flies it within `timeout`;
/// `serve` is stopped cleanly after. The upload's stdout and the script's output.
pub fn upload_and_fly(
    mut serve: Proc,
    listen: &str,
    field: &str,
    plan: &Path,
    upload_args: &[&str],
    script: &str,
    timeout: Duration,
) -> (String, String) {
    let to = format!("udp:{listen}");
    let mut args = vec!["upload", plan.to_str().unwrap(), "--to", &to];
    args.extend_from_slice(upload_args);
    let ran = run(&args);
    assert_eq!(ran.code, Some(0), "{ran:?}\n{}", serve.log());
    let flown = run_script(
        &pymavlink(),
        script,
        &[
            format!("udpout:{listen}"),
            plan.display().to_string(),
            root().join(field).display().to_string(),
        ],
        timeout,
        &mut [&mut serve],
    );
    println!("{flown}");
    serve.stop_clean("TERM");
    (ran.stdout, flown)
}

/// `key` as 64 hex characters in `dir/gcs.key` (what `serve --signing-key` reads).
pub fn write_key(dir: &Path, key: &[u8; 32]) -> PathBuf {
    let p = dir.join("gcs.key");
    std::fs::write(&p, hex(key)).unwrap();
    p
}

/// Lower-case hex of `b`.
pub fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Every limit of the profile, by sampling the reference every millisecond independently of
/// the allocator's own check: speed, thrust window (`ttm` is the believed thrust-to-mass),
/// tilt of a + g e3, body rate |j_⊥|/|a + g|.
pub fn assert_within(
    traj: &quadpilot::trajectory::Trajectory,
    p: &qp_sitl::params::FlightProfile,
    ttm: f64,
    what: &str,
) {
    let n = (traj.duration() / 0.001).ceil() as usize;
    for k in 0..=n {
        let t = (k as f64 * 0.001).min(traj.duration());
        let f = traj.sample(t);
        let thrust = f.acc + nalgebra::Vector3::new(0.0, 0.0, qp_wire::units::GRAVITY);
        let c = thrust.norm();
        let b3 = thrust / c;
        let tilt = b3.z.acos().to_degrees();
        let rate = (f.jerk - b3 * b3.dot(&f.jerk)).norm() / c;
        let tol = 1e-6;
        assert!(f.vel.norm() <= p.max_speed + tol, "{what} t={t}: speed");
        assert!(
            c <= p.thrust_fraction * ttm + tol,
            "{what} t={t}: thrust {c}"
        );
        assert!(
            c >= p.min_thrust_fraction * ttm - tol,
            "{what} t={t}: thrust {c} below the minimum"
        );
        assert!(tilt <= p.max_tilt_deg + tol, "{what} t={t}: tilt {tilt}°");
        assert!(
            rate <= p.max_body_rate + tol,
            "{what} t={t}: body rate {rate}"
        );
    }
}
