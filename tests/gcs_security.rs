//! Security and logging of the GCS link against the real `quadpilot serve`, with pymavlink:
//! MAVLink 2 signing (`--signing-key`, a passphrase, SETUP_SIGNING at runtime, the persisted
//! `--signing-state` across restarts) and the GCS tlog (`--tlog`, read back by pymavlink's
//! `mavlogdump.py`). Python as in `gcs_pymavlink.rs` (`QUADPILOT_PYTHON` or `.venv`).

mod pymavlink_harness;
use pymavlink_harness::*;
use qp_wire::codec::{self, MavMessage};
use qp_wire::framing::{self, Encoder};
use qp_wire::Counters;
use quadpilot::gcs::signing::{self, Signer, SigningKey, SigningState};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `serve` as the harness starts it, with extra environment variables.
fn serve_env(gcs_port: u16, extra: &[&str], env: &[(&str, &str)]) -> Server {
    let child = Command::new(env!("CARGO_BIN_EXE_quadpilot"))
        .current_dir(root())
        .args(["serve", "missions/maze.json"])
        .args(["--gcs-port", &gcs_port.to_string()])
        .args(["--api-port", &free_udp_port().to_string()])
        .args(["--gcs-local-port", "0", "--api-local-port", "0"])
        .args(extra)
        .env_remove(quadpilot::app::serve::PASSPHRASE_ENV)
        .envs(env.iter().copied())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start quadpilot serve");
    Server { child }
}

/// SIGTERM (a clean stop: the state file is written), wait for the exit; its stderr.
fn stop_clean(server: &mut Server) -> String {
    let pid = server.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = server.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "serve did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let err = server.stderr();
    assert!(status.success(), "serve exited with {status}: {err}");
    err
}

/// The signing timestamp of a signed MAVLink 2 frame (one frame per datagram, as the link
/// sends them; `None`: the first frame is unsigned, or there is none).
fn stamp_of(d: &[u8]) -> Option<u64> {
    let mut first = None;
    framing::walk_frames(d, &mut Counters::default(), |raw, _, _| {
        first.get_or_insert(framing::signature(raw).map(|s| s.timestamp));
    });
    first.flatten()
}

/// The stamps of the signed datagrams received within `dur` (an unsigned one fails), and
/// where they came from.
fn stamps_for(sock: &UdpSocket, dur: Duration) -> (Vec<u64>, Option<SocketAddr>) {
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let (mut out, mut from) = (Vec::new(), None);
    let t0 = Instant::now();
    while t0.elapsed() < dur {
        if let Ok((n, src)) = sock.recv_from(&mut buf) {
            out.push(stamp_of(&buf[..n]).expect("an unsigned frame from a signing vehicle"));
            from = Some(src);
        }
    }
    (out, from)
}

/// The first signed datagram's stamp (waits for serve to start) and its source.
fn first_stamp(sock: &UdpSocket) -> (u64, SocketAddr) {
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(60), "serve never sent");
        if let Ok((n, src)) = sock.recv_from(&mut buf) {
            return (stamp_of(&buf[..n]).expect("unsigned first frame"), src);
        }
    }
}

fn drain(sock: &UdpSocket) {
    sock.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    let mut buf = [0u8; 2048];
    while sock.recv_from(&mut buf).is_ok() {}
}

/// `msg` signed from 255/190 (link 0) stamped `ts`.
fn signed(key: [u8; 32], ts: u64, msg: &mavlink::dialects::common::MavMessage) -> Vec<u8> {
    let s = Signer::new(SigningKey(key));
    let h = mavlink::MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    signing::serialise(h, msg, Some((&s, 0, ts)))
        .raw_bytes()
        .to_vec()
}

/// A signed HEARTBEAT from 255/190 (link 0) stamped `ts`.
fn signed_heartbeat(key: [u8; 32], ts: u64) -> Vec<u8> {
    use mavlink::dialects::common as mav;
    signed(
        key,
        ts,
        &mav::MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA::default()),
    )
}

/// A signed PARAM_REQUEST_READ of `name` to 1/1 from 255/190 (link 0) stamped `ts`.
fn signed_param_request(key: [u8; 32], ts: u64, name: &str) -> Vec<u8> {
    use mavlink::dialects::common as mav;
    let req = mav::PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
    };
    signed(key, ts, &mav::MavMessage::PARAM_REQUEST_READ(req))
}

/// The messages of a datagram.
fn messages_of(d: &[u8]) -> Vec<MavMessage> {
    let mut out = Vec::new();
    framing::parse_datagram(d, &mut Counters::default(), |_, m| out.push(m));
    out
}

/// A socket bound to a loopback port of the kernel's choosing, and the port: serve is pointed
/// at a socket that already exists (no window for a parallel test to take the port).
fn gcs_socket() -> (UdpSocket, u16) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    (sock, port)
}

#[cfg(unix)]
fn mode_of(p: &std::path::Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).unwrap().permissions().mode() & 0o777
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
    assert_eq!(out.status.code(), Some(2), "bad input exits 2");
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
        &["--speedup", "4", "--tlog", tlog.to_str().unwrap()],
    );
    let started = Instant::now();
    run_script(
        "gcs_tlog_client.py",
        &[format!("udpin:127.0.0.1:{port}")],
        Duration::from_secs(60),
        &mut server,
    );
    // Running until its own 1 Hz HEARTBEATs (system 1) are in the file four times, for the
    // count below, then a clean stop: SIGTERM ends serve as --duration does (the same stop
    // flag), and every record is written to the file as it happens. No --duration and no
    // fixed wait: wall-clock budgets that python's start and the connect must fit in.
    let vehicle_heartbeats = || {
        let Ok(f) = std::fs::File::open(&tlog) else {
            return 0;
        };
        let mut r = quadpilot::tlog::TlogReader::new(std::io::BufReader::new(f));
        let mut n = 0;
        // The last record may be half-written: stop at the first that does not read.
        while let Ok(Some(rec)) = r.next_record() {
            n += (rec.header.system_id == 1
                && matches!(
                    rec.message,
                    mavlink::dialects::common::MavMessage::HEARTBEAT(_)
                )) as usize;
        }
        n
    };
    while vehicle_heartbeats() < 4 {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "serve's heartbeats did not reach the tlog"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    stop_clean(&mut server);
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

#[test]
fn pymavlink_setup_signing_gives_an_unsigned_vehicle_a_key_that_is_persisted() {
    let port = free_udp_port();
    let udpin = free_udp_port();
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("signing.bin");
    let key = "5c".repeat(8) + &"e7".repeat(24);
    let other = "11".repeat(32);
    let listen = format!("127.0.0.1:{udpin}");
    let t_start = signing::now_timestamp();
    let mut server = serve(
        "missions/maze.json",
        port,
        &[
            "--speedup",
            "4",
            "--udpin",
            &listen,
            "--signing-state",
            state.to_str().unwrap(),
        ],
    );
    run_script(
        "gcs_setup_signing.py",
        &[format!("udpout:127.0.0.1:{udpin}"), key.clone(), other],
        Duration::from_secs(120),
        &mut server,
    );
    let err = stop_clean(&mut server);
    // Two keys installed (setup, re-enable), one disable, three refusals (a stamp at the
    // 48-bit ceiling, unsigned, wrong key).
    assert!(
        err.contains("SETUP_SIGNING 2 installed, 1 disabled, 3 refused"),
        "{err}"
    );
    assert!(!err.contains(&key), "the key was printed: {err}");
    // The key set over the link is in the state file, with a stamp at least the first
    // SETUP_SIGNING's initial one (an hour ahead of the clock).
    let st = SigningState::load(&state).unwrap().expect("state file");
    assert_eq!(st.key, Some(SigningKey::parse(&key).unwrap()));
    assert!(
        st.timestamp >= t_start + 3500 * 100_000,
        "stored stamp {} not an hour ahead of {t_start}",
        st.timestamp
    );
    #[cfg(unix)]
    assert_eq!(mode_of(&state), 0o600);
}

#[test]
fn pymavlink_signing_with_a_passphrase_key_from_the_environment() {
    let port = free_udp_port();
    let udpin = free_udp_port();
    let passphrase = "correct horse battery staple";
    let listen = format!("127.0.0.1:{udpin}");
    let mut server = serve_env(
        port,
        &["--speedup", "4", "--udpin", &listen],
        &[(quadpilot::app::serve::PASSPHRASE_ENV, passphrase)],
    );
    // pymavlink derives the key itself (hashlib.sha256), as MAVProxy's `signing setup` does.
    run_script(
        "gcs_signing.py",
        &[
            format!("udpout:127.0.0.1:{udpin}"),
            format!("passphrase:{passphrase}"),
        ],
        Duration::from_secs(120),
        &mut server,
    );
    let err = stop_clean(&mut server);
    assert!(
        err.contains("signing on (key from QUADPILOT_SIGNING_PASSPHRASE)"),
        "{err}"
    );
    assert!(
        !err.contains(passphrase),
        "the passphrase was printed: {err}"
    );
}

#[test]
fn restart_with_the_signing_state_never_stamps_behind_clean_or_killed() {
    let key = [0x6Bu8; 32];
    let (sock, port, dir, key_file) = signing_setup(&key);
    let state = dir.path().join("signing.bin");
    let args = [
        "--speedup",
        "4",
        "--signing-key",
        key_file.to_str().unwrap(),
        "--signing-state",
        state.to_str().unwrap(),
    ];
    // Run 1: a peer an hour ahead of the clock pulls our stamps ahead (the local stamp follows
    // the newest accepted one); without the state file a restart would fall back to the clock.
    let mut run1 = serve("missions/maze.json", port, &args);
    let (_, vehicle) = first_stamp(&sock);
    let ahead = signing::now_timestamp() + 3600 * 100_000;
    sock.send_to(&signed_heartbeat(key, ahead), vehicle)
        .unwrap();
    // Until a frame stamped at or past the peer's has come (not a fixed window: on a loaded
    // machine serve may take a while to get to the heartbeat).
    let mut s1 = Vec::new();
    let t_follow = Instant::now();
    while s1.iter().all(|&t| t < ahead) {
        assert!(
            t_follow.elapsed() < Duration::from_secs(10),
            "our stamps did not follow the peer's: {:?} < {ahead}",
            s1.iter().max()
        );
        s1.extend(stamps_for(&sock, Duration::from_millis(20)).0);
    }
    let last1 = *s1.iter().max().unwrap();
    assert!(s1.windows(2).all(|w| w[0] < w[1]), "stamps not increasing");
    stop_clean(&mut run1);
    let st = SigningState::load(&state).unwrap().unwrap();
    assert!(
        st.timestamp >= last1,
        "stored {} < sent {last1}",
        st.timestamp
    );
    assert_eq!(st.key, Some(SigningKey(key)));
    #[cfg(unix)]
    assert_eq!(mode_of(&state), 0o600);
    drain(&sock);

    // Run 2 after a clean stop: the very first frame is stamped after the last one sent.
    let run2_start = Instant::now();
    let mut run2 = serve("missions/maze.json", port, &args);
    let (first2, vehicle) = first_stamp(&sock);
    assert!(
        first2 > last1,
        "first stamp after restart {first2} <= last before {last1}"
    );
    eprintln!(
        "clean restart: first stamp {:.1} s after the last before",
        (first2 - last1) as f64 / 1e5
    );
    // Pulled ahead once more (far more than the restart margin), then killed (SIGKILL: no
    // shutdown write) as soon as the jump is on disk and a frame past it was sent: the jump is
    // written at once, not at the next periodic write. The poll's bound is run 2's start plus
    // one write period: its first periodic write is a full period after it started, so only
    // the early write can land before that.
    let ahead2 = signing::now_timestamp() + 7200 * 100_000;
    let t_jump = Instant::now();
    sock.send_to(&signed_heartbeat(key, ahead2), vehicle)
        .unwrap();
    let stored_now = || {
        SigningState::load(&state)
            .ok()
            .flatten()
            .map_or(0, |s| s.timestamp)
    };
    while stored_now() < ahead2 {
        assert!(
            run2_start.elapsed() < signing::STATE_WRITE_PERIOD,
            "the jump to {ahead2} was not written at once (file: {})",
            stored_now()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let written_after = t_jump.elapsed();
    // The file may be on disk before any frame stamped after the jump has left (the write
    // happens on receipt); wait for the first such frame so the kill comes after stamps beyond
    // the jump were really sent, then kill.
    let mut s2 = Vec::new();
    let t_follow = Instant::now();
    while s2.iter().all(|&t| t < ahead2) {
        assert!(
            t_follow.elapsed() < Duration::from_secs(10),
            "our stamps did not follow the peer's: {:?}",
            s2.iter().max()
        );
        s2.extend(stamps_for(&sock, Duration::from_millis(20)).0);
    }
    run2.child.kill().unwrap();
    run2.child.wait().unwrap();
    // Everything run 2 sent up to the kill is in the socket's buffer.
    s2.extend(stamps_for(&sock, Duration::from_millis(500)).0);
    let last2 = *s2.iter().max().unwrap();
    let st2 = SigningState::load(&state).unwrap().unwrap();
    assert!(st2.timestamp >= ahead2);
    eprintln!(
        "jump written {:.0} ms after it was sent",
        written_after.as_secs_f64() * 1e3
    );

    // Run 3 after the kill.
    let mut run3 = serve("missions/maze.json", port, &args);
    let (first3, _) = first_stamp(&sock);
    assert!(
        first3 > last2,
        "first stamp after a kill {first3} <= last before {last2}"
    );
    eprintln!(
        "killed restart: stored stamp {} units (10 us) behind the last sent, first stamp {:.1} s \
         after it",
        last2.saturating_sub(st2.timestamp),
        (first3 - last2) as f64 / 1e5
    );
    stop_clean(&mut run3);
}

#[test]
fn serve_rejects_a_corrupt_signing_state_and_conflicting_key_options() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("signing.bin");
    std::fs::write(&state, b"0123456789").unwrap();
    let run = |extra: &[&str], env: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_quadpilot"));
        c.current_dir(root())
            .args(["serve", "missions/maze.json", "--no-udpout"])
            .args(["--udpin", "127.0.0.1:0", "--duration", "1"])
            .args(extra)
            .env_remove(quadpilot::app::serve::PASSPHRASE_ENV);
        if let Some(v) = env {
            c.env(quadpilot::app::serve::PASSPHRASE_ENV, v);
        }
        let out = c.output().unwrap();
        (out.status, String::from_utf8_lossy(&out.stderr).to_string())
    };
    let (status, err) = run(&["--signing-state", state.to_str().unwrap()], None);
    assert_eq!(status.code(), Some(2), "bad input exits 2: {err}");
    assert!(
        err.contains("signing state") && err.contains("10 bytes, expected 40"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // The corrupt file is left alone for the operator to look at.
    assert_eq!(std::fs::read(&state).unwrap(), b"0123456789");

    let key_file = dir.path().join("gcs.key");
    std::fs::write(&key_file, "ab".repeat(32)).unwrap();
    let (status, err) = run(
        &[
            "--signing-key",
            key_file.to_str().unwrap(),
            "--signing-passphrase",
            "x",
        ],
        None,
    );
    assert_eq!(status.code(), Some(2), "bad input exits 2: {err}");
    assert!(err.contains("cannot be used with"), "{err}");
    let (status, err) = run(&[], Some(""));
    assert_eq!(status.code(), Some(2), "bad input exits 2: {err}");
    assert!(
        err.contains("QUADPILOT_SIGNING_PASSPHRASE") && err.contains("empty"),
        "{err}"
    );
    // A good state file with a key: serve signs with it without any key option.
    SigningState {
        key: Some(SigningKey([3; 32])),
        timestamp: 5,
    }
    .save(&state)
    .unwrap();
    let (status, err) = run(&["--signing-state", state.to_str().unwrap()], None);
    assert!(status.success(), "{err}");
    assert!(err.contains("key from --signing-state"), "{err}");
}

#[test]
fn a_poisoned_signing_state_does_not_outlive_a_restart_with_the_key_given() {
    // A state file at the 48-bit ceiling (an older version took one unsigned SETUP_SIGNING):
    // with the key given on the command line it is ignored, stamps start from the clock, and a
    // GCS joining with a correct clock is accepted (before, every new stream was "more than a
    // minute behind" and every outgoing stamp was the ceiling).
    let key = [0x3Cu8; 32];
    let (sock, port, dir, key_file) = signing_setup(&key);
    let state = dir.path().join("signing.bin");
    SigningState {
        key: Some(SigningKey(key)),
        timestamp: signing::MAX_TIMESTAMP - 5,
    }
    .save(&state)
    .unwrap();
    let mut server = serve(
        "missions/maze.json",
        port,
        &[
            "--speedup",
            "4",
            "--signing-key",
            key_file.to_str().unwrap(),
            "--signing-state",
            state.to_str().unwrap(),
        ],
    );
    let (first, vehicle) = first_stamp(&sock);
    let now = signing::now_timestamp();
    assert!(
        first < now + signing::FUTURE_WINDOW,
        "first stamp {first} still poisoned (clock {now})"
    );
    // A GCS stream at the clock: a HEARTBEAT (its verdict is counted either way), then on the
    // same stream, stamped later, a PARAM_REQUEST_READ. Its PARAM_VALUE is the evidence that
    // serve took both (in order, from one socket) before it is stopped; it comes only if the
    // request was accepted as signed.
    sock.send_to(&signed_heartbeat(key, now), vehicle).unwrap();
    sock.send_to(
        &signed_param_request(key, now + 100, "COM_OF_LOSS_T"),
        vehicle,
    )
    .unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let mut later = Vec::new();
    let t_ask = Instant::now();
    loop {
        assert!(
            t_ask.elapsed() < Duration::from_secs(10),
            "no PARAM_VALUE for the signed PARAM_REQUEST_READ within 10 s"
        );
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            let d = &buf[..n];
            later.push(stamp_of(d).expect("an unsigned frame from a signing vehicle"));
            if messages_of(d)
                .iter()
                .any(|m| matches!(m, MavMessage::PARAM_VALUE(_)))
            {
                break;
            }
        }
    }
    assert!(
        later
            .iter()
            .all(|&t| t > first && t < signing::MAX_TIMESTAMP - 5),
        "stamps after the first {first}: {later:?}"
    );
    let err = stop_clean(&mut server);
    assert!(err.contains("days ahead of the clock: ignored"), "{err}");
    // Both frames, and nothing else, were received signed; neither was taken for a replay.
    assert!(
        err.contains("GCS link signing: 2 signed") && err.contains("0 replayed"),
        "{err}"
    );
    let st = SigningState::load(&state).unwrap().unwrap();
    assert!(
        st.timestamp < now + signing::FUTURE_WINDOW,
        "{}",
        st.timestamp
    );
}

/// What a test of a signing vehicle starts from: a GCS socket and its port, a temporary
/// directory, and `key` written there as the `--signing-key` file.
fn signing_setup(key: &[u8; 32]) -> (UdpSocket, u16, tempfile::TempDir, std::path::PathBuf) {
    let (sock, port) = gcs_socket();
    let dir = tempfile::tempdir().unwrap();
    let key_file = write_key(dir.path(), key);
    (sock, port, dir, key_file)
}

/// `key` as 64 hex characters in `dir/gcs.key` (the `--signing-key` file); its path.
fn write_key(dir: &std::path::Path, key: &[u8; 32]) -> std::path::PathBuf {
    let p = dir.join("gcs.key");
    std::fs::write(&p, hex(key)).unwrap();
    p
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// An unsigned SETUP_SIGNING from 255/190 for 1/1 carrying `key`.
fn unsigned_setup(key: [u8; 32]) -> Vec<u8> {
    use mavlink::dialects::common as mav;
    let m = mav::MavMessage::SETUP_SIGNING(mav::SETUP_SIGNING_DATA {
        initial_timestamp: signing::now_timestamp(),
        target_system: 1,
        target_component: 1,
        secret_key: key,
    });
    Encoder::new(255, 190).frame(&m)
}

/// Receive until a STATUSTEXT containing `needle` arrives (10 s at most); how many datagrams
/// on the way (that one included) were (unsigned, signed).
fn await_text(sock: &UdpSocket, needle: &str) -> (usize, usize) {
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let mut seen = (0, 0);
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(10), "no {needle:?}");
        let Ok(n) = sock.recv(&mut buf) else { continue };
        if stamp_of(&buf[..n]).is_some() {
            seen.1 += 1;
        } else {
            seen.0 += 1;
        }
        let mut found = false;
        framing::parse_datagram(&buf[..n], &mut Counters::default(), |_, m| {
            if let MavMessage::STATUSTEXT(t) = m {
                found |= codec::statustext_str(&t).contains(needle);
            }
        });
        if found {
            return seen;
        }
    }
}

#[test]
fn setup_signing_policy_signed_keeps_an_unsigned_vehicle_out_of_a_strangers_hands() {
    let (sock, port) = gcs_socket();
    let mut server = serve(
        "missions/maze.json",
        port,
        &["--speedup", "4", "--setup-signing", "signed"],
    );
    let (_, vehicle) = {
        sock.set_read_timeout(Some(Duration::from_secs(30)))
            .unwrap();
        let mut buf = [0u8; 2048];
        sock.recv_from(&mut buf).expect("serve never sent")
    };
    // A stranger on the network tries to give the vehicle a key (and lock its operator out).
    sock.send_to(&unsigned_setup([0x77; 32]), vehicle).unwrap();
    let (_, signed) = await_text(&sock, "SETUP_SIGNING refused (policy: signed) 255/190 #1");
    assert_eq!(signed, 0, "signed frames from a vehicle without a key");
    // The vehicle still sends unsigned (HEARTBEAT arrives at 1 Hz; 1.5 s sees one).
    let (mut unsigned, t0) = (0, Instant::now());
    let mut buf = [0u8; 2048];
    while t0.elapsed() < Duration::from_millis(1500) {
        if let Ok(n) = sock.recv(&mut buf) {
            assert!(
                stamp_of(&buf[..n]).is_none(),
                "a signed frame after a refusal"
            );
            unsigned += 1;
        }
    }
    assert!(unsigned > 0);
    let err = stop_clean(&mut server);
    assert!(
        err.contains("signing off (SETUP_SIGNING not taken)"),
        "{err}"
    );
    assert!(
        err.contains("SETUP_SIGNING 0 installed, 0 disabled, 1 refused"),
        "{err}"
    );
}

#[test]
fn setup_signing_policy_refuse_keeps_the_configured_key() {
    let key = [0x3Cu8; 32];
    let (sock, port, _dir, key_file) = signing_setup(&key);
    let mut server = serve(
        "missions/maze.json",
        port,
        &[
            "--speedup",
            "4",
            "--signing-key",
            key_file.to_str().unwrap(),
            "--setup-signing",
            "refuse",
        ],
    );
    let (_, vehicle) = first_stamp(&sock);
    // The key holder itself may not turn signing off: the key is the operator's, on the
    // command line.
    use mavlink::dialects::common as mav;
    let off = mav::MavMessage::SETUP_SIGNING(mav::SETUP_SIGNING_DATA {
        initial_timestamp: 0,
        target_system: 1,
        target_component: 1,
        secret_key: [0; 32],
    });
    sock.send_to(&signed(key, signing::now_timestamp(), &off), vehicle)
        .unwrap();
    // Still signing: every frame up to the refusal and after it is signed with the key.
    let (unsigned, _) = await_text(&sock, "SETUP_SIGNING refused (policy: refuse)");
    assert_eq!(unsigned, 0, "an unsigned frame");
    let (after, _) = stamps_for(&sock, Duration::from_millis(1200));
    assert!(!after.is_empty(), "signed frames after the refusal");
    let err = stop_clean(&mut server);
    assert!(err.contains("1 refused"), "{err}");
}
