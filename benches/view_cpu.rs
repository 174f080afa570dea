//! "The view adds ≤ 5 % to a `--realtime` flight's CPU" (issue 15), measured as the issue says
//! it: from outside, on the `quadpilot` process, in the same run. Each repetition flies the
//! mission three times, in turn:
//!
//! - `fly MISSION --realtime` (no view: the baseline);
//! - `fly MISSION --view=127.0.0.1:0` (paced to real time as `--realtime` is) with no client;
//! - the same with one Foxglove WebSocket client (`tests/common/foxglove.rs`, a thread of this
//!   bench) subscribed to every channel from the first advertise, reading everything.
//!
//! The CPU of a run is the child's user + system time as `wait4` reports it (every thread of
//! the process: the flight loop and its pacing, the SITL it spawns on loopback, the view
//! thread, the SDK's runtime; the client's CPU is this process's, not counted). Printed: each
//! run, then per mode the median CPU and the added CPU against the same repetition's baseline
//! (median, min and max of the paired ratios), the load average before and after.
//!
//! `cargo bench --bench view_cpu [-- [--reps N] [MISSION.json] [FLY OPTIONS…]]` (default: 5
//! repetitions of `missions/maze.json`; e.g. `-- --in-process` flies the SITL in the loop's
//! thread, `-- --unknown-map` the maze with no map, whose learned map streams at 5 Hz).
//! `QUADPILOT_BIN=PATH` flies another build's binary (a before/after comparison).

#[path = "../tests/common/foxglove.rs"]
#[allow(dead_code)]
mod foxglove;

use foxglove::{FoxgloveClient, Frame};
use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Mode {
    Realtime,
    ViewNoClient,
    ViewOneClient,
}

impl Mode {
    const ALL: [Mode; 3] = [Mode::Realtime, Mode::ViewNoClient, Mode::ViewOneClient];
    fn name(self) -> &'static str {
        match self {
            Mode::Realtime => "--realtime, no view",
            Mode::ViewNoClient => "--view, no client",
            Mode::ViewOneClient => "--view, one client",
        }
    }
}

/// One flight as seen from outside.
struct Run {
    cpu_s: f64,
    user_s: f64,
    sys_s: f64,
    wall_s: f64,
    /// Voluntary context switches (sleeps, blocking waits).
    nvcsw: i64,
    sim_s: f64,
    ending: String,
    /// Messages and bytes the client received (one client only).
    messages: u64,
    bytes: u64,
}

fn tv(t: libc::timeval) -> f64 {
    t.tv_sec as f64 + t.tv_usec as f64 * 1e-6
}

/// Fly once in `mode`; `topics` are the channels the client waits for and subscribes to.
// The child is reaped by `wait4` (for its rusage), which clippy does not see.
#[allow(clippy::zombie_processes)]
fn fly(mission: &str, extra: &[String], mode: Mode, topics: &[String]) -> Run {
    let bin =
        std::env::var("QUADPILOT_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_quadpilot").into());
    let mut c = Command::new(bin);
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["fly", mission, "--json"])
        .args(extra)
        .arg(match mode {
            Mode::Realtime => "--realtime",
            _ => "--view=127.0.0.1:0",
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .stdin(Stdio::null());
    let t0 = Instant::now();
    let mut child = c.spawn().expect("spawn quadpilot");
    let pid = child.id() as libc::pid_t;
    let mut stdout = child.stdout.take().unwrap();
    let stderr = child.stderr.take().unwrap();
    // stderr, line by line (the view's start line is the client's cue).
    let (tx, rx) = mpsc::channel::<String>();
    let err_reader = std::thread::spawn(move || {
        let mut all = String::new();
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(l.clone());
            all.push_str(&l);
            all.push('\n');
        }
        all
    });
    let out_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    let mut client = None;
    if mode != Mode::Realtime {
        let line = loop {
            let l = rx
                .recv_timeout(Duration::from_secs(60))
                .expect("the view's start line");
            if l.contains("Foxglove view on ") {
                break l;
            }
        };
        if mode == Mode::ViewOneClient {
            let url = foxglove::ws_url(&line);
            let topics = topics.to_vec();
            client = Some(std::thread::spawn(move || {
                let want: Vec<&str> = topics.iter().map(|s| s.as_str()).collect();
                let mut c = FoxgloveClient::connect(&url, &want, Duration::from_secs(30));
                c.subscribe(&want);
                let (mut n, mut bytes) = (0u64, 0u64);
                loop {
                    match c.frame() {
                        Some(Frame::Binary(b)) => {
                            n += 1;
                            bytes += b.len() as u64;
                        }
                        Some(Frame::Closed) => break,
                        _ => {}
                    }
                }
                (n, bytes)
            }));
        }
    }
    let mut status = 0;
    // SAFETY: a zeroed rusage is a valid value; `pid` is our own child, not yet reaped.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
    assert_eq!(r, pid, "wait4: {}", std::io::Error::last_os_error());
    let wall_s = t0.elapsed().as_secs_f64();
    let out = out_reader.join().unwrap();
    let err = err_reader.join().unwrap();
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "{mode:?} failed ({status}):\n{err}"
    );
    let (messages, bytes) = client.map_or((0, 0), |c| c.join().unwrap());
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("fly --json");
    let (user_s, sys_s) = (tv(ru.ru_utime), tv(ru.ru_stime));
    Run {
        cpu_s: user_s + sys_s,
        user_s,
        sys_s,
        wall_s,
        nvcsw: ru.ru_nvcsw,
        sim_s: v["sim_time_s"].as_f64().unwrap(),
        ending: v["ending"].as_str().unwrap_or("?").to_string(),
        messages,
        bytes,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

fn main() {
    // `cargo bench` passes `--bench`; anything after `--` is ours.
    let mut args = std::env::args().skip(1).filter(|a| a != "--bench");
    let (mut reps, mut mission, mut extra) = (5usize, None, Vec::new());
    while let Some(a) = args.next() {
        if a == "--reps" {
            reps = args.next().and_then(|n| n.parse().ok()).expect("--reps N");
        } else if mission.is_none() && a.ends_with(".json") {
            mission = Some(a);
        } else {
            extra.push(a);
        }
    }
    let mission = mission.unwrap_or_else(|| "missions/maze.json".to_string());
    let m =
        quadpilot::mission::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(&mission))
            .expect("the mission");
    assert!(!m.is_swarm(), "one vehicle's mission");
    let topics = quadpilot::view::Topics::default();
    let mut want = topics.all();
    if m.discovers() || extra.iter().any(|a| a == "--unknown-map") {
        want.extend(topics.discovery());
    }
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let load0 = loadavg();
    println!(
        "view_cpu: fly {mission} {} ×{reps} per mode, interleaved; {cores} cores, load {load0}",
        extra.join(" ")
    );
    let mut runs: Vec<Vec<Run>> = Mode::ALL.iter().map(|_| Vec::new()).collect();
    for rep in 0..reps {
        for (k, mode) in Mode::ALL.iter().enumerate() {
            let r = fly(&mission, &extra, *mode, &want);
            println!(
                "  rep {rep} {:<20} cpu {:.3} s (user {:.3}, sys {:.3}), wall {:.2} s, sim {:.2} s, \
                 {} voluntary switches, {}{}",
                mode.name(),
                r.cpu_s,
                r.user_s,
                r.sys_s,
                r.wall_s,
                r.sim_s,
                r.nvcsw,
                r.ending,
                if *mode == Mode::ViewOneClient {
                    format!(", client got {} messages, {} bytes", r.messages, r.bytes)
                } else {
                    String::new()
                }
            );
            runs[k].push(r);
        }
    }
    let base: Vec<f64> = runs[0].iter().map(|r| r.cpu_s).collect();
    let sim = median(runs[0].iter().map(|r| r.sim_s).collect());
    println!(
        "median CPU of a {sim:.2} s flight, {reps} repetitions (load {load0} → {}):",
        loadavg()
    );
    for (k, mode) in Mode::ALL.iter().enumerate() {
        let cpu = median(runs[k].iter().map(|r| r.cpu_s).collect());
        let line = format!(
            "  {:<20} {cpu:.3} s ({:.2} % of one core over the flight's wall time)",
            mode.name(),
            cpu / median(runs[k].iter().map(|r| r.wall_s).collect()) * 100.0
        );
        if k == 0 {
            println!("{line}");
            continue;
        }
        let paired: Vec<f64> = runs[k]
            .iter()
            .zip(&base)
            .map(|(r, b)| (r.cpu_s / b - 1.0) * 100.0)
            .collect();
        let lo = paired.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = paired.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        println!(
            "{line}; adds {:+.1} % to the --realtime flight's CPU (median of paired runs; \
             {lo:+.1} … {hi:+.1} %)",
            median(paired)
        );
    }
}
