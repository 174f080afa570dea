//! Interop: `quadpilot serve SWARM.json` — every vehicle of a swarm mission on one GCS link
//! (system id i + 1), each with its own API link (PX4 multi-instance ports), against real
//! clients: pymavlink on the GCS link (`tests/py/serve_swarm.py`: every system id, per-vehicle
//! requests, two crossing missions flown apart) and MAVSDK through one mavsdk_server per API
//! link (`tests/py/serve_swarm_mavsdk.py`: each sees its own system), and MAVProxy's console
//! detecting systems 1–3 on its one master link. The python comes from
//! `QUADPILOT_PYTHON` or `.venv/bin/python` (see `tests/interop/`).

mod interop;

use interop::{free_udp_port, python_with, run_script, Server};

use std::net::UdpSocket;
use std::sync::Mutex;
use std::time::Duration;

/// The two tests one after the other: each server sends to three API ports picked free but not
/// held, and one test's vehicle 2 sending to the other's vehicle 1 port would be a false
/// failure (seen once in parallel).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Three vehicles; 1 and 2 cross at the map's centre, 3 waits in a corner.
const CROSS3: &str = "tests/fixtures/serve_swarm/cross3.json";

/// A port p with p .. p + n all free now (vehicle i's API link sends to p + i; the GCS port
/// after them, so that none is another's).
fn free_run(n: u16) -> u16 {
    loop {
        let p = free_udp_port();
        let socks: Vec<_> = (0..n)
            .map_while(|k| p.checked_add(k))
            .map_while(|q| UdpSocket::bind(("127.0.0.1", q)).ok())
            .collect();
        if socks.len() == n as usize {
            return p;
        }
    }
}

#[test]
fn pymavlink_sees_every_vehicle_on_one_link_and_two_crossing_missions_keep_apart() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let py = python_with("pymavlink", "pymavlink");
    let api = free_run(4);
    let gcs = api + 3;
    let mut server = Server::start(CROSS3, gcs, api, &["--speedup", "2"]);
    let figures = run_script(
        &py,
        "serve_swarm.py",
        &[format!("udpin:127.0.0.1:{gcs}"), "3".into(), "0.5".into()],
        Duration::from_secs(240),
        &mut server,
    );
    eprintln!("{figures}");
}

#[test]
fn mavsdk_two_systems_through_two_servers_each_see_their_own() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let py = python_with("mavsdk", "mavsdk==3.17.*");
    let api = free_run(4);
    let mut server = Server::start(CROSS3, api + 3, api, &["--speedup", "2"]);
    let figures = run_script(
        &py,
        "serve_swarm_mavsdk.py",
        &[api.to_string(), "1,1".into(), "1,5".into()],
        Duration::from_secs(120),
        &mut server,
    );
    eprintln!("{figures}");
}

#[test]
fn mavproxy_detects_every_vehicle_on_the_one_link() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let py = python_with("MAVProxy", "MAVProxy");
    let api = free_run(4);
    let gcs = api + 3;
    let mut server = Server::start(CROSS3, gcs, api, &["--speedup", "2"]);
    let exe = py.parent().expect("the venv's bin").join("mavproxy.py");
    // Its stdin held open (MAVProxy quits at its end); its console read line by line.
    let mut mp = Command::new(&py)
        .arg(exe)
        .arg(format!("--master=udpin:127.0.0.1:{gcs}"))
        .args(["--no-state", "--non-interactive"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start mavproxy.py");
    let (tx, rx) = std::sync::mpsc::channel();
    let out = mp.stdout.take().expect("its stdout");
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    let mut console = Vec::new();
    let wanted = |s: &[u8]| (1..=3).all(|i| s.contains(&i));
    while !wanted(&seen) {
        let Ok(line) = rx.recv_timeout(Duration::from_secs(60)) else {
            break;
        };
        // "Detected vehicle 2:1 on link 0": system 2, component 1, the one master link.
        if let Some(rest) = line.strip_prefix("Detected vehicle ") {
            if let Some((sys, "1 on link 0")) = rest.split_once(':') {
                seen.extend(sys.parse::<u8>());
            }
        }
        console.push(line);
    }
    let _ = mp.kill();
    let _ = mp.wait();
    assert!(
        wanted(&seen),
        "MAVProxy saw systems {seen:?} on its link:\n{}\nserver:\n{}",
        console.join("\n"),
        server.stderr()
    );
}
