//! Hostile GCS traffic never panics (issue 4 item 8).
//!
//! 1. The pure path: over a million frames — valid-but-hostile messages (random payloads of
//!    every message the dialect knows, decoded by the crate, aimed at us; bad enum values,
//!    NaN/inf, nonsense commands, random parameter names and values, mission protocol out of
//!    order), MAVLink 1 and 2, random bytes, truncations, bit flips, several frames per
//!    datagram — through `Gcs::feed` (the link's receive path, signing, dispatch to the
//!    services and a real commander thread), with and without signing. No panic anywhere
//!    (a panic hook also catches panics inside spawned tasks), the counters add up, and a
//!    PARAM_REQUEST_READ is still answered afterwards.
//! 2. The socket path: a few thousand of the same datagrams at a running `quadpilot serve`,
//!    which afterwards still answers a PARAM_REQUEST_READ.
//!
//! `QP_FUZZ_FRAMES` scales part 1 (default 1,400,000 frames built, of which over a million
//! survive the mangling as valid frames).

use mavlink::dialects::common as mav;
use mavlink::{MavHeader, MavlinkVersion, Message};
use nalgebra::Vector3;
use qp_wire::codec::MavMessage;
use qp_wire::framing::{self, Encoder};
use qp_wire::Counters;
use quadpilot::commander::{self, Commander, LoopConfig, Tuning};
use quadpilot::control::Gains;
use quadpilot::gcs::link::{LinkOptions, PeerId};
use quadpilot::gcs::signing::{self, Signer, SigningKey};
use quadpilot::gcs::Gcs;
use quadpilot::vehicle::in_process::InProcessVehicle;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

static PANICS: AtomicUsize = AtomicUsize::new(0);

fn count_panics() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        default(info);
    }));
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// xorshift64*: deterministic, seeded, dependency-free.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
    fn hostile_f32(&mut self) -> f32 {
        match self.below(8) {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => f32::NEG_INFINITY,
            3 => 0.0,
            4 => f32::MAX,
            5 => -1e9,
            _ => (self.next() as i32) as f32 / 1e4,
        }
    }
}

/// The messages the GCS task handles (ids), drawn half of the time.
const HANDLED: &[u32] = &[
    0, 11, 20, 21, 23, 37, 38, 39, 40, 41, 43, 44, 45, 47, 51, 73, 75, 76, 84,
];

struct Gen {
    rng: Rng,
    known: Vec<u32>,
    param_names: Vec<[u8; 16]>,
    enc: Encoder,
}

impl Gen {
    fn new(seed: u64, param_names: Vec<[u8; 16]>) -> Gen {
        let known = (0..65_536u32)
            .filter(|&id| MavMessage::default_message_from_id(id).is_some())
            .collect();
        Gen {
            rng: Rng(seed | 1),
            known,
            param_names,
            enc: Encoder::new(255, 190),
        }
    }

    /// A valid message with random content: a random payload decoded by the crate (retried
    /// when an enum field decodes to nothing), then aimed at us and made nastier.
    fn message(&mut self) -> MavMessage {
        loop {
            let id = if self.rng.chance(0.5) {
                HANDLED[self.rng.below(HANDLED.len())]
            } else {
                self.known[self.rng.below(self.known.len())]
            };
            let n = self.rng.below(256);
            let payload = self.rng.bytes(n);
            if let Ok(mut m) = MavMessage::parse(MavlinkVersion::V2, id, &payload) {
                self.aim(&mut m);
                return m;
            }
        }
    }

    #[allow(deprecated)]
    fn aim(&mut self, m: &mut MavMessage) {
        let r = &mut self.rng;
        let sys = if r.chance(0.9) { 1 } else { r.next() as u8 };
        let comp = if r.chance(0.5) { 1 } else { 0 };
        macro_rules! aim {
            ($d:expr) => {{
                $d.target_system = sys;
                $d.target_component = comp;
            }};
        }
        match m {
            MavMessage::COMMAND_LONG(d) => {
                aim!(d);
                for p in [
                    &mut d.param1,
                    &mut d.param2,
                    &mut d.param3,
                    &mut d.param4,
                    &mut d.param5,
                    &mut d.param6,
                    &mut d.param7,
                ] {
                    if r.chance(0.3) {
                        *p = r.hostile_f32();
                    }
                }
            }
            MavMessage::COMMAND_INT(d) => aim!(d),
            MavMessage::PARAM_SET(d) => {
                aim!(d);
                if r.chance(0.5) && !self.param_names.is_empty() {
                    d.param_id = self.param_names[r.below(self.param_names.len())].into();
                    d.param_value = r.hostile_f32();
                }
            }
            MavMessage::PARAM_REQUEST_READ(d) => aim!(d),
            MavMessage::PARAM_REQUEST_LIST(d) => aim!(d),
            MavMessage::MISSION_COUNT(d) => {
                aim!(d);
                d.count %= 40;
            }
            MavMessage::MISSION_ITEM_INT(d) => {
                aim!(d);
                d.seq %= 40;
            }
            MavMessage::MISSION_ITEM(d) => {
                aim!(d);
                d.seq %= 40;
            }
            MavMessage::MISSION_REQUEST_LIST(d) => aim!(d),
            MavMessage::MISSION_REQUEST_INT(d) => aim!(d),
            MavMessage::MISSION_REQUEST(d) => aim!(d),
            MavMessage::MISSION_ACK(d) => aim!(d),
            MavMessage::MISSION_CLEAR_ALL(d) => aim!(d),
            MavMessage::MISSION_SET_CURRENT(d) => aim!(d),
            MavMessage::MISSION_REQUEST_PARTIAL_LIST(d) => aim!(d),
            MavMessage::MISSION_WRITE_PARTIAL_LIST(d) => aim!(d),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => {
                aim!(d);
                d.x = r.hostile_f32();
                d.vz = r.hostile_f32();
            }
            MavMessage::SET_MODE(d) => d.target_system = sys,
            _ => {}
        }
    }

    fn frame(&mut self, msg: &MavMessage) -> Vec<u8> {
        if self.rng.chance(0.1) {
            let mut out = Vec::new();
            let h = MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: self.rng.next() as u8,
            };
            // MAVLink 1 cannot carry ids > 255 or extensions; the crate says so.
            if mavlink::write_v1_msg(&mut out, h, msg).is_ok() {
                return out;
            }
        }
        self.enc.frame(msg)
    }

    /// One datagram, the number of intact frames in it and the number of frames built.
    fn datagram(
        &mut self,
        sign: &mut dyn FnMut(&mut Rng, &MavMessage) -> Vec<u8>,
    ) -> (Vec<u8>, u64, u64) {
        let mut d = Vec::new();
        let mut intact = 0;
        let frames = 1 + self.rng.below(3);
        for _ in 0..frames {
            let m = self.message();
            let f = sign(&mut self.rng, &m);
            let f = if f.is_empty() { self.frame(&m) } else { f };
            d.extend(f);
            intact += 1;
        }
        match self.rng.below(10) {
            0 => {
                // Pure garbage, sometimes starting with a marker.
                let n = self.rng.below(300);
                d = self.rng.bytes(n);
                if !d.is_empty() && self.rng.chance(0.5) {
                    d[0] = if self.rng.chance(0.5) {
                        framing::STX_V2
                    } else {
                        framing::STX_V1
                    };
                }
                intact = 0;
            }
            1 => {
                let i = self.rng.below(d.len());
                d[i] ^= 1 << self.rng.below(8);
                intact = 0;
            }
            2 => {
                d.truncate(self.rng.below(d.len()));
                intact = 0;
            }
            3 => {
                let k = self.rng.below(8);
                let junk = self.rng.bytes(k);
                d.splice(0..0, junk);
                intact = 0;
            }
            _ => {}
        }
        (d, intact, frames as u64)
    }
}

fn setup() -> (
    commander::CommanderThread,
    quadpilot::gcs::mission_items::ItemContext,
    [f64; 2],
) {
    let mission = quadpilot::mission::load(root().join("missions/maze.json")).unwrap();
    let params = qp_sitl::params::VehicleParams::preset("crazyflie").unwrap();
    let ground = mission.world.surface_below(&mission.start);
    let home = Vector3::new(mission.start.x, mission.start.y, ground);
    let tuning = Tuning::for_mission(&mission, Gains::tuned(), &home);
    let mut sc =
        qp_sitl::link::SitlConfig::new(params.clone(), qp_wire::VehicleState::at_rest(home));
    sc.ground_height = Some(ground);
    sc.start_in_air = false;
    let v = InProcessVehicle::from_config(&sc).unwrap();
    let c = Commander::new(
        &mission,
        params,
        tuning,
        home,
        ground,
        Commander::file_mission(&mission),
    );
    let thread = commander::spawn(c, Box::new(v), LoopConfig { speedup: Some(1.0) }).unwrap();
    let items = quadpilot::gcs::mission_items::ItemContext {
        world: mission.world.clone(),
        origin: mission.origin,
        home,
        inflation: mission.robot_radius + tuning.plan_margin,
        default_speed: tuning.max_speed,
    };
    (thread, items, [mission.goal.x, mission.goal.y])
}

fn param_names(t: &Tuning) -> Vec<[u8; 16]> {
    quadpilot::gcs::params::list(t)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(v) => Some(<[u8; 16]>::from(v.param_id)),
            _ => None,
        })
        .collect()
}

fn param_request_read() -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(mav::PARAM_REQUEST_READ_DATA {
        param_index: 0,
        target_system: 1,
        target_component: 1,
        param_id: [0u8; 16].into(),
    })
}

fn answers_param_read(gcs: &mut Gcs, from: PeerId) -> bool {
    gcs.link().take_outbox();
    let mut enc = Encoder::new(255, 190);
    gcs.feed(from, &enc.frame(&param_request_read()));
    let mut c = Counters::default();
    let mut ok = false;
    for (_, bytes) in gcs.link().take_outbox() {
        framing::parse_datagram(&bytes, &mut c, |_, m| {
            ok |= matches!(m, MavMessage::PARAM_VALUE(v) if v.param_index == 0)
        });
    }
    ok
}

#[test]
fn a_million_hostile_frames_through_receive_and_dispatch() {
    count_panics();
    let target: u64 = std::env::var("QP_FUZZ_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_400_000);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let _guard = rt.enter();
    let (mut thread, items, land) = setup();
    let handle = thread.handle.clone();
    let names = param_names(&handle.snapshot().tuning);
    assert!(!names.is_empty());
    let from = PeerId {
        socket: 0,
        addr: "127.0.0.1:14550".parse().unwrap(),
    };
    let key = SigningKey([0x5A; 32]);
    let mut plain =
        Gcs::detached(LinkOptions::default(), handle.clone(), items.clone(), land).unwrap();
    let mut signed = Gcs::detached(
        LinkOptions {
            signing_key: Some(key.clone()),
            tlog: None,
            ..LinkOptions::default()
        },
        handle.clone(),
        items,
        land,
    )
    .unwrap();
    let mut gen = Gen::new(0xC0FFEE, names);
    let good = Signer::new(key.clone());
    let wrong = Signer::new(SigningKey([0xA5; 32]));
    let mut ts = signing::now_timestamp();
    let mut last_signed: Vec<u8> = Vec::new();

    let t0 = Instant::now();
    let (mut generated, mut intact, mut delivered, mut datagrams) = (0u64, 0u64, 0u64, 0u64);
    // Signing-phase figures: intact frames by kind.
    let (mut s_good, mut s_wrong, mut s_replay) = (0u64, 0u64, 0u64);
    while generated < target {
        let to_signed = datagrams % 5 == 4;
        let d = if to_signed {
            let mut kinds = Vec::new();
            let mut sign = |r: &mut Rng, m: &MavMessage| -> Vec<u8> {
                let h = MavHeader {
                    system_id: 255,
                    component_id: 190,
                    sequence: 0,
                };
                match r.below(4) {
                    0 => {
                        ts += 1;
                        kinds.push(0);
                        let f = signing::serialise(h, m, Some((&good, 0, ts)))
                            .raw_bytes()
                            .to_vec();
                        last_signed = f.clone();
                        f
                    }
                    1 => {
                        ts += 1;
                        kinds.push(1);
                        signing::serialise(h, m, Some((&wrong, 0, ts)))
                            .raw_bytes()
                            .to_vec()
                    }
                    2 if !last_signed.is_empty() => {
                        kinds.push(2);
                        last_signed.clone()
                    }
                    _ => {
                        kinds.push(3);
                        Vec::new() // unsigned
                    }
                }
            };
            let (d, n, built) = gen.datagram(&mut sign);
            if n > 0 {
                s_good += kinds.iter().filter(|k| **k == 0).count() as u64;
                s_wrong += kinds.iter().filter(|k| **k == 1).count() as u64;
                s_replay += kinds.iter().filter(|k| **k == 2).count() as u64;
            }
            (d, n, built)
        } else {
            gen.datagram(&mut |_, _| Vec::new())
        };
        let (d, n, built) = (d.0, d.1, d.2);
        generated += built;
        intact += n;
        datagrams += 1;
        delivered += if to_signed {
            signed.feed(from, &d)
        } else {
            plain.feed(from, &d)
        } as u64;
        if datagrams % 2000 == 0 {
            plain.tick();
            signed.tick();
            // Keep what the commander thread has to chew bounded.
            let _ = plain.link().take_outbox();
            let _ = signed.link().take_outbox();
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    let (p, s) = (plain.link().counters(), signed.link().counters());
    eprintln!(
        "fuzz: {generated} frames ({intact} intact) in {datagrams} datagrams, {dt:.2} s = {:.0} frames/s; \
         plain {:?}; signed {:?}",
        generated as f64 / dt,
        p,
        s
    );
    // Counters add up.
    assert_eq!(p.rx.datagrams + s.rx.datagrams, datagrams);
    assert_eq!(p.rx.frames + s.rx.frames, delivered);
    assert!(
        p.rx.frames + s.rx.frames >= intact,
        "every intact frame is framed"
    );
    assert_eq!(p.auth.total(), p.rx.frames);
    assert_eq!(p.auth.unchecked, p.rx.frames);
    assert_eq!(s.auth.total(), s.rx.frames);
    assert_eq!(s.auth.unchecked, 0);
    assert!(s.auth.signed >= s_good, "{s:?} vs {s_good} good");
    assert!(s.auth.bad_signature >= s_wrong, "{s:?} vs {s_wrong} wrong");
    assert!(s.auth.replayed >= s_replay, "{s:?} vs {s_replay} replays");
    assert!(
        s.auth.unsigned_refused > 0 && s.auth.unsigned_accepted > 0,
        "{s:?}"
    );
    assert!(
        p.rx.bad_crc > 0 && p.rx.truncated > 0 && p.rx.junk_bytes > 0,
        "{p:?}"
    );
    assert!(generated >= target);
    // Still alive and answering.
    assert!(
        answers_param_read(&mut plain, from),
        "plain GCS answers PARAM_REQUEST_READ"
    );
    assert!(
        answers_param_read(&mut signed, from),
        "signed GCS answers PARAM_REQUEST_READ"
    );
    assert!(!thread.is_finished(), "the commander thread survived");
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        PANICS.load(Ordering::SeqCst),
        0,
        "a panic happened somewhere"
    );
    let events = std::mem::replace(&mut thread.events, tokio::sync::mpsc::unbounded_channel().1);
    drop(events);
    thread.stop().unwrap();
}

#[test]
fn thousands_of_hostile_datagrams_at_a_running_server() {
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_quadpilot"))
        .current_dir(root())
        .args(["serve", "missions/maze.json", "--no-udpout"])
        .args(["--udpin", &format!("127.0.0.1:{port}")])
        .args(["--speedup", "4", "--duration", "90"])
        .stdout(Stdio::null())
        .stderr(
            std::fs::File::create(std::env::temp_dir().join(format!("qp_fuzz_serve_{port}.log")))
                .unwrap(),
        )
        .spawn()
        .unwrap();
    eprintln!(
        "serve log: {}",
        std::env::temp_dir()
            .join(format!("qp_fuzz_serve_{port}.log"))
            .display()
    );
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let server = format!("127.0.0.1:{port}");
    let mut enc = Encoder::new(255, 190);
    // Wait until it listens (answers a heartbeat with its own).
    let t0 = Instant::now();
    let mut buf = [0u8; 65536];
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "server never answered"
        );
        let hb = MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA::default());
        sock.send_to(&enc.frame(&hb), &server).unwrap();
        if sock.recv_from(&mut buf).is_ok() {
            break;
        }
    }
    let mut gen = Gen::new(0xBADC0DE, Vec::new());
    let n = 5000;
    let t_send = Instant::now();
    sock.set_nonblocking(true).unwrap();
    for i in 0..n {
        let (d, _, _) = gen.datagram(&mut |_, _| Vec::new());
        let _ = sock.send_to(&d, &server);
        if i % 100 == 0 {
            // Do not outrun the kernel buffers; drain what came back.
            std::thread::sleep(Duration::from_millis(2));
            while sock.recv_from(&mut buf).is_ok() {}
        }
    }
    sock.set_nonblocking(false).unwrap();
    eprintln!(
        "sent {n} hostile datagrams in {:.2} s",
        t_send.elapsed().as_secs_f64()
    );
    assert!(child.try_wait().unwrap().is_none(), "serve died under fuzz");
    let t0 = Instant::now();
    let mut answered = false;
    while !answered && t0.elapsed() < Duration::from_secs(10) {
        sock.send_to(&enc.frame(&param_request_read()), &server)
            .unwrap();
        let t1 = Instant::now();
        while t1.elapsed() < Duration::from_millis(500) && !answered {
            if let Ok((k, _)) = sock.recv_from(&mut buf) {
                let mut c = Counters::default();
                framing::parse_datagram(&buf[..k], &mut c, |h, m| {
                    answered |= h.system_id == 1
                        && matches!(m, MavMessage::PARAM_VALUE(v) if v.param_index == 0)
                });
            }
        }
    }
    assert!(child.try_wait().unwrap().is_none(), "serve died under fuzz");
    let _ = child.kill();
    let _ = child.wait();
    assert!(answered, "no PARAM_VALUE after {n} hostile datagrams");
}
