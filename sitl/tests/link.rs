//! The SITL's MAVLink vehicle link: hostile input, wire conventions, lockstep, watchdog, faults.
//!
//! The clients here are deliberately minimal raw-socket MAVLink peers built from `qp_wire`
//! (the autopilot's `UdpVehicle` is tested in the root crate's `tests/vehicle_link.rs`).

use mavlink::dialects::common as mav;
use nalgebra::{UnitQuaternion, Vector3};
use qp_sitl::faults::{LinkFaults, MocapConfig};
use qp_sitl::harness::{Harness, HarnessConfig};
use qp_sitl::link::{spawn_sitl, Pacing, SitlConfig, SitlHandle, SitlReport};
use qp_sitl::params::VehicleParams;
use qp_wire::codec::{self, MavMessage, Setpoint};
use qp_wire::framing::{self, Encoder};
use qp_wire::Counters;
use qp_wire::{AttitudeTarget, NormThrust, SimTime, VehicleState};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

const G: f64 = 9.81;

/// Lockstep grace of the tests that are not about free-running: so long that no stall of a
/// loaded machine makes the SITL free-run (and add ticks, stale setpoints, a free run) by itself.
const NO_FREE_RUN: Pacing = Pacing::Lockstep {
    grace: Duration::from_secs(30),
};

/// How long [`Client::state`] waits for a state newer than the last one at most.
const NEW_STATE_TIMEOUT: Duration = Duration::from_secs(10);

fn params() -> VehicleParams {
    VehicleParams::preset("crazyflie").unwrap()
}

/// A plain PD hover controller on position, level-ish attitude, yaw 0 (ENU).
fn hover_target(p: &VehicleParams, s: &VehicleState, goal: &Vector3<f64>) -> AttitudeTarget {
    let e = goal - s.position;
    let a = Vector3::new(4.0, 4.0, 6.0).component_mul(&e)
        - Vector3::new(3.0, 3.0, 4.0).component_mul(&s.velocity);
    let f = p.mass * (a + Vector3::new(0.0, 0.0, G));
    let b3 = f.normalize();
    let q = UnitQuaternion::rotation_between(&Vector3::z(), &b3)
        .unwrap_or_else(UnitQuaternion::identity);
    let thrust = f.dot(&(s.attitude * Vector3::z())).max(0.0);
    AttitudeTarget {
        attitude: Some(q),
        body_rates: None,
        thrust: p.normalised_from_thrust(qp_wire::Newtons(thrust)),
    }
}

fn sitl_config(start: Vector3<f64>) -> SitlConfig {
    let mut cfg = SitlConfig::new(params(), VehicleState::at_rest(start));
    cfg.bind = "127.0.0.1:0".parse().unwrap();
    cfg.start_in_air = true;
    cfg.ground_height = Some(0.0);
    cfg.record_truth = true;
    cfg.pacing = NO_FREE_RUN;
    cfg
}

/// A raw MAVLink peer of the SITL.
struct Client {
    sock: UdpSocket,
    enc: Encoder,
    counters: Counters,
    buf: Vec<u8>,
    texts: Vec<String>,
    armed: Option<bool>,
    acks: Vec<mav::COMMAND_ACK_DATA>,
    /// `time_boot_ms` of the last state [`Client::state`] returned.
    last_tick: Option<u32>,
}

impl Client {
    fn new(sitl: SocketAddr) -> Client {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.connect(sitl).unwrap();
        sock.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        Client {
            sock,
            enc: Encoder::autopilot(),
            counters: Counters::default(),
            buf: vec![0; 65536],
            texts: Vec::new(),
            armed: None,
            acks: Vec::new(),
            last_tick: None,
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let f = self.enc.frame(msg);
        self.sock.send(&f).unwrap();
    }

    fn hello(&mut self) {
        self.send(&MavMessage::HEARTBEAT(codec::heartbeat_companion()));
    }

    /// Next new state (LPN + AQ of the same tick); panics if none comes in
    /// [`NEW_STATE_TIMEOUT`].
    ///
    /// A state whose tick is not newer than the last one returned is skipped (its other messages
    /// are still taken): in lockstep the SITL re-sends the state of the tick it waits for every
    /// 100 ms of wall time, and a repeat answered as if it were new would be a stale setpoint and
    /// an extra tick in the client's view — after any stall of this thread. The autopilot's
    /// `UdpVehicle` skips repeats too (it re-sends its setpoint for one, against loss; nothing is
    /// lost on loopback, and a re-send would be stale whenever the first copy got through).
    fn state(&mut self) -> VehicleState {
        let deadline = Instant::now() + NEW_STATE_TIMEOUT;
        loop {
            assert!(
                Instant::now() < deadline,
                "no new state from the SITL in {NEW_STATE_TIMEOUT:?} (last tick {:?})",
                self.last_tick
            );
            let n = self.sock.recv(&mut self.buf).expect("state from the SITL");
            if let Some(s) = self.take_state(n) {
                return s;
            }
        }
    }

    /// The newest new state already waiting in the socket, without blocking.
    fn newest_waiting_state(&mut self) -> Option<VehicleState> {
        self.sock.set_nonblocking(true).unwrap();
        let mut newest = None;
        loop {
            match self.sock.recv(&mut self.buf) {
                Ok(n) => newest = self.take_state(n).or(newest),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => panic!("receive from the SITL: {e}"),
            }
        }
        self.sock.set_nonblocking(false).unwrap();
        newest
    }

    /// Handle the datagram in `buf[..n]`; its state, if it has one newer than the last.
    fn take_state(&mut self, n: usize) -> Option<VehicleState> {
        let mut lpn = None;
        let mut aq = None;
        let mut msgs = Vec::new();
        framing::parse_datagram(&self.buf[..n], &mut self.counters, |_, m| msgs.push(m));
        for m in msgs {
            match m {
                MavMessage::LOCAL_POSITION_NED(m) => lpn = Some(m),
                MavMessage::ATTITUDE_QUATERNION(m) => aq = Some(m),
                MavMessage::STATUSTEXT(s) => self.texts.push(codec::statustext_str(&s)),
                MavMessage::HEARTBEAT(h) => self.armed = Some(codec::heartbeat_armed(&h)),
                MavMessage::COMMAND_ACK(a) => self.acks.push(a),
                _ => {}
            }
        }
        let (l, a) = (lpn?, aq?);
        assert_eq!(l.time_boot_ms, a.time_boot_ms, "one tick per datagram");
        if self.last_tick.is_some_and(|t| l.time_boot_ms <= t) {
            return None;
        }
        self.last_tick = Some(l.time_boot_ms);
        Some(codec::state_from_wire(&l, &a, None, &mut self.counters).unwrap())
    }

    fn target(&mut self, t: &AttitudeTarget, tick: SimTime) {
        self.send(&MavMessage::SET_ATTITUDE_TARGET(
            codec::encode_attitude_target(t, tick),
        ));
    }
}

// ----------------------------------------------------------------------------------------------
// Hostile input: a million frames through parse + sanitise, a few hundred through the socket
// ----------------------------------------------------------------------------------------------

fn random_setpoint(rng: &mut ChaCha8Rng) -> mav::SET_ATTITUDE_TARGET_DATA {
    let specials = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -0.0,
        1e30,
        -1e30,
        f32::MIN_POSITIVE,
        1.0,
        -1.0,
    ];
    let f = |rng: &mut ChaCha8Rng| {
        if rng.random_bool(0.2) {
            specials[rng.random_range(0..specials.len())]
        } else {
            rng.random_range(-3.0f32..3.0)
        }
    };
    mav::SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: rng.random(),
        q: [f(rng), f(rng), f(rng), f(rng)],
        body_roll_rate: f(rng),
        body_pitch_rate: f(rng),
        body_yaw_rate: f(rng),
        thrust: f(rng),
        target_system: if rng.random_bool(0.9) {
            1
        } else {
            rng.random()
        },
        target_component: if rng.random_bool(0.9) {
            1
        } else {
            rng.random()
        },
        type_mask: mav::AttitudeTargetTypemask::from_bits_retain(rng.random()),
        thrust_body: [f(rng), f(rng), f(rng)],
    }
}

fn valid_frame(rng: &mut ChaCha8Rng, enc: &mut Encoder) -> Vec<u8> {
    let msg = match rng.random_range(0..4) {
        0 | 1 => MavMessage::SET_ATTITUDE_TARGET(random_setpoint(rng)),
        2 => MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
            param1: rng.random_range(-1.0..2.0),
            command: if rng.random_bool(0.5) {
                mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
            } else {
                mav::MavCmd::MAV_CMD_NAV_TAKEOFF
            },
            target_system: 1,
            target_component: 1,
            ..mav::COMMAND_LONG_DATA::DEFAULT
        }),
        _ => MavMessage::HEARTBEAT(codec::heartbeat_companion()),
    };
    enc.frame(&msg)
}

/// A datagram from one of the hostile families.
fn hostile_datagram(rng: &mut ChaCha8Rng, enc: &mut Encoder) -> Vec<u8> {
    let mut f = valid_frame(rng, enc);
    match rng.random_range(0..8) {
        // pure garbage, sometimes starting with a marker
        0 => {
            let n = rng.random_range(0..300);
            let mut g: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            if n > 0 && rng.random_bool(0.5) {
                g[0] = if rng.random_bool(0.5) {
                    framing::STX_V2
                } else {
                    framing::STX_V1
                };
            }
            g
        }
        // truncated
        1 => {
            let cut = rng.random_range(0..f.len());
            f.truncate(cut);
            f
        }
        // bad CRC (flip a bit anywhere after the marker)
        2 => {
            let i = rng.random_range(1..f.len());
            f[i] ^= 1 << rng.random_range(0..8);
            f
        }
        // unknown id
        3 => {
            for i in framing::V2_MSG_ID {
                f[i] = rng.random();
            }
            f
        }
        // random byte mutations
        4 => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(0..f.len());
                f[i] = rng.random();
            }
            f
        }
        // several frames, some junk between
        5 => {
            let mut d = f;
            for _ in 0..rng.random_range(0..4) {
                d.extend((0..rng.random_range(0..5)).map(|_| rng.random::<u8>()));
                d.extend(valid_frame(rng, enc));
            }
            d
        }
        // length byte lies
        6 => {
            f[framing::PAYLOAD_LEN_AT] = rng.random();
            f
        }
        // valid (hostile only in content)
        _ => f,
    }
}

/// What the SITL does with a datagram, minus the socket: parse, sanitise.
fn parse_and_sanitise(d: &[u8], c: &mut Counters, prev: &mut Option<AttitudeTarget>) {
    let mut msgs = Vec::new();
    framing::parse_datagram(d, c, |_, m| msgs.push(m));
    for m in msgs {
        match m {
            MavMessage::SET_ATTITUDE_TARGET(m) => {
                if let Setpoint::Target(t) = codec::decode_attitude_target(&m, prev.as_ref(), c) {
                    assert!(t.thrust.0.is_finite() && (0.0..=1.0).contains(&t.thrust.0));
                    if let Some(q) = t.attitude {
                        assert!(q.coords.iter().all(|x| x.is_finite()));
                        assert!((q.coords.norm() - 1.0).abs() < 1e-9);
                    }
                    if let Some(w) = t.body_rates {
                        assert!(w
                            .iter()
                            .all(|x| x.is_finite() && x.abs() <= codec::MAX_BODY_RATE));
                    }
                    *prev = Some(t);
                }
            }
            MavMessage::COMMAND_LONG(m) => {
                let _ = codec::decode_command(&m, c);
            }
            _ => {}
        }
    }
}

#[test]
fn a_million_hostile_frames_are_dropped_or_clamped_and_counted() {
    let mut rng = ChaCha8Rng::seed_from_u64(0xF022);
    let mut enc = Encoder::autopilot();
    let mut c = Counters::default();
    let mut prev = None;
    let n = 1_000_000;
    let t0 = Instant::now();
    for _ in 0..n {
        let d = hostile_datagram(&mut rng, &mut enc);
        parse_and_sanitise(&d, &mut c, &mut prev);
    }
    let dt = t0.elapsed();
    eprintln!("{n} datagrams in {dt:?}: {c:#?}");
    assert_eq!(c.datagrams, n);
    // Every family was seen and counted.
    for (name, v) in [
        ("junk_bytes", c.junk_bytes),
        ("truncated", c.truncated),
        ("bad_crc", c.bad_crc),
        ("unknown_id", c.unknown_id),
        ("thrust_rejected", c.thrust_rejected),
        ("thrust_clamped", c.thrust_clamped),
        ("quaternion_rejected", c.quaternion_rejected),
        ("quaternion_normalised", c.quaternion_normalised),
        ("rates_rejected", c.rates_rejected),
        ("rates_clamped", c.rates_clamped),
        ("not_for_us", c.not_for_us),
        ("setpoint_unsupported", c.setpoint_unsupported),
        ("commands_rejected", c.commands_rejected),
        ("setpoints", c.setpoints),
    ] {
        assert!(v > 0, "{name} never counted");
    }
}

#[test]
fn hostile_datagrams_through_the_real_socket() {
    let sitl = spawn_sitl(sitl_config(Vector3::new(0.0, 0.0, 1.0))).unwrap();
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    raw.connect(sitl.local_addr()).unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut enc = Encoder::new(1, 191);
    let mut expect = Counters::default();
    let mut prev = None;
    let n = 500;
    let mut buf = vec![0u8; 65536];
    let mut scratch = Counters::default();
    for i in 0..n {
        let d = hostile_datagram(&mut rng, &mut enc);
        // Stamps never match tick 0 unless by chance; they are parsed and counted either way.
        parse_and_sanitise(&d, &mut expect, &mut prev);
        raw.send(&d).unwrap();
        if i % 10 == 9 {
            // Sync: the SITL handles datagrams in order, so once this command is answered,
            // everything before it has been processed (and the socket buffer cannot overflow).
            let sync = enc.frame(&MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
                command: mav::MavCmd::MAV_CMD_REQUEST_MESSAGE,
                target_system: 1,
                target_component: 1,
                ..mav::COMMAND_LONG_DATA::DEFAULT
            }));
            parse_and_sanitise(&sync, &mut expect, &mut prev);
            raw.send(&sync).unwrap();
            let mut synced = false;
            while !synced {
                let k = raw.recv(&mut buf).expect("the SITL answers");
                framing::parse_datagram(&buf[..k], &mut scratch, |_, m| {
                    if let MavMessage::COMMAND_ACK(a) = m {
                        synced |= a.command == mav::MavCmd::MAV_CMD_REQUEST_MESSAGE;
                    }
                });
            }
        }
    }
    let got = sitl.stop().unwrap().counters;
    eprintln!("{got:#?}");
    assert_eq!(got.datagrams, expect.datagrams);
    assert_eq!(got.frames, expect.frames);
    assert_eq!(got.bad_crc, expect.bad_crc);
    assert_eq!(got.truncated, expect.truncated);
    assert_eq!(got.unknown_id, expect.unknown_id);
    assert_eq!(got.junk_bytes, expect.junk_bytes);
    assert_eq!(got.bad_payload, expect.bad_payload);
    assert_eq!(got.commands, expect.commands);
    assert!(got.frames_dropped() > 100, "{got:?}");
    assert!(got.stale > 0);
}

#[test]
fn still_flies_after_hostile_input() {
    let sitl = spawn_sitl(sitl_config(Vector3::new(0.0, 0.0, 1.0))).unwrap();
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut enc = Encoder::new(1, 191);
    for _ in 0..200 {
        let d = hostile_datagram(&mut rng, &mut enc);
        raw.send_to(&d, sitl.local_addr()).unwrap();
        std::thread::sleep(Duration::from_micros(200));
    }
    std::thread::sleep(Duration::from_millis(50));
    assert!(!sitl.is_finished());
    let p = params();
    let mut c = Client::new(sitl.local_addr());
    c.hello();
    let goal = Vector3::new(0.0, 0.0, 1.0);
    for _ in 0..100 {
        let s = c.state();
        c.target(&hover_target(&p, &s, &goal), s.time);
    }
    let _ = c.state();
    let r = sitl.stop().unwrap();
    assert!(r.ticks >= 100);
    // The garbage (this seed's) holds no valid disarm: refused frames must have left the vehicle
    // armed, as its HEARTBEAT says, and it held the 1 m it was flown at (measured 0.6 mm off;
    // a vehicle that fell, or stopped obeying the setpoints, is far outside 1 cm).
    assert_eq!(c.armed, Some(true), "texts {:?}", c.texts);
    let z = r.truth.unwrap().position.z;
    assert!((z - 1.0).abs() < 0.01, "z {z} after hovering at 1 m");
}

// ----------------------------------------------------------------------------------------------
// Wire conventions, read as pymavlink would
// ----------------------------------------------------------------------------------------------

/// pymavlink `mavextra`/`quaternion` conventions: q = [w, x, y, z], ZYX Euler angles.
fn pymavlink_euler(q: [f32; 4]) -> (f64, f64, f64) {
    let [w, x, y, z] = q.map(|v| v as f64);
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    (roll, pitch, yaw)
}

#[test]
fn known_attitude_and_position_read_with_pymavlink_conventions() {
    // ENU: 1 m east, 2 m north, 3 m up, moving north at 0.5 m/s, nose pointing north (ENU yaw
    // +90°), nose 0.2 rad up (FLU pitch −0.2 about y-left), rolling right wing down 0.1 rad,
    // yawing left (counter-clockwise seen from above) at 0.3 rad/s.
    let yaw_enu = std::f64::consts::FRAC_PI_2;
    let att = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_enu)
        * UnitQuaternion::from_euler_angles(0.0, -0.2, 0.0)
        * UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
    let s = VehicleState {
        time: SimTime(12.34),
        position: Vector3::new(1.0, 2.0, 3.0),
        velocity: Vector3::new(0.0, 0.5, 0.0),
        attitude: att,
        body_rates: Vector3::new(0.0, 0.0, 0.3),
        rotor_speeds: [0.0; 4],
    };
    // As the SITL sends it: framed bytes.
    let mut enc = Encoder::sitl();
    let mut d = Vec::new();
    enc.push(
        &mut d,
        &MavMessage::LOCAL_POSITION_NED(codec::local_position_ned(&s)),
    );
    enc.push(
        &mut d,
        &MavMessage::ATTITUDE_QUATERNION(codec::attitude_quaternion(&s)),
    );
    let mut c = Counters::default();
    let mut msgs = Vec::new();
    framing::parse_datagram(&d, &mut c, |h, m| {
        assert_eq!((h.system_id, h.component_id), (1, 1));
        msgs.push(m)
    });
    let (MavMessage::LOCAL_POSITION_NED(l), MavMessage::ATTITUDE_QUATERNION(a)) =
        (&msgs[0], &msgs[1])
    else {
        panic!("{msgs:?}")
    };
    assert_eq!(l.time_boot_ms, 12340);
    // NED: x north 2, y east 1, z down −3; vx north 0.5.
    assert_eq!((l.x, l.y, l.z), (2.0, 1.0, -3.0));
    assert_eq!((l.vx, l.vy, l.vz), (0.5, 0.0, 0.0));
    // pymavlink: yaw from north clockwise = 0 (nose north), pitch +0.2 (nose up), roll +0.1
    // (right wing down).
    let (roll, pitch, yaw) = pymavlink_euler([a.q1, a.q2, a.q3, a.q4]);
    assert!((roll - 0.1).abs() < 1e-6, "roll {roll}");
    assert!((pitch - 0.2).abs() < 1e-6, "pitch {pitch}");
    assert!(yaw.abs() < 1e-6, "yaw {yaw}");
    // FRD rates: yawing left = negative yawspeed.
    assert!((a.yawspeed + 0.3).abs() < 1e-6 && a.rollspeed.abs() < 1e-7);
    // And back.
    let back = codec::state_from_wire(l, a, None, &mut c).unwrap();
    assert!((back.position - s.position).norm() < 1e-6);
    assert!(back.attitude.angle_to(&s.attitude) < 1e-6);
    assert!((back.body_rates - s.body_rates).norm() < 1e-6);
}

#[test]
fn level_facing_east_is_ned_yaw_90_on_the_wire() {
    let s = VehicleState::at_rest(Vector3::zeros());
    let a = codec::attitude_quaternion(&s);
    let (r, p, y) = pymavlink_euler([a.q1, a.q2, a.q3, a.q4]);
    assert!(r.abs() < 1e-6 && p.abs() < 1e-6);
    assert!((y.to_degrees() - 90.0).abs() < 1e-4);
}

#[test]
fn thrust_curve_on_the_wire() {
    // u on the wire → newtons in the vehicle, through VehicleParams::thrust_from_normalised.
    let p = params();
    let tmax = p.max_thrust().0;
    assert!((tmax - 0.575).abs() < 0.001, "T_max {tmax}");
    for u in [0.2f32, 0.51, 0.8, 1.0] {
        let mut h = Harness::new(
            p.clone(),
            VehicleState::at_rest(Vector3::new(0.0, 0.0, 50.0)),
            HarnessConfig {
                mocap: MocapConfig::ideal(),
                ..HarnessConfig::default()
            },
        )
        .unwrap();
        h.sim_mut().set_ground_height(-1000.0);
        h.sim_mut().arm_in_air();
        let mut enc = Encoder::autopilot();
        let mut c = Counters::default();
        for _ in 0..100 {
            // level attitude, thrust u, as bytes on the wire
            let m = mav::SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: h.now_ms() as u32,
                thrust: u,
                ..codec::encode_attitude_target(
                    &AttitudeTarget::level(0.0, NormThrust(0.0)),
                    h.time(),
                )
            };
            let bytes = enc.frame(&MavMessage::SET_ATTITUDE_TARGET(m));
            let mut got = None;
            framing::parse_datagram(&bytes, &mut c, |_, m| got = Some(m));
            let Some(MavMessage::SET_ATTITUDE_TARGET(m)) = got else {
                panic!()
            };
            let Setpoint::Target(t) = codec::decode_attitude_target(&m, None, &mut c) else {
                panic!()
            };
            h.deliver(t, h.time());
            h.advance_tick();
        }
        let newtons = h.sim().thrust().0;
        let expect = p.thrust_from_normalised(NormThrust(u as f64)).0;
        assert!((expect - u as f64 * tmax).abs() < 1e-6);
        assert!(
            (newtons - expect).abs() < 0.01 * tmax,
            "u {u}: {newtons} N, expected {expect} N"
        );
    }
    let hover = p.hover_thrust().0;
    assert!((hover - p.mass * 9.81 / tmax).abs() < 1e-3 && (0.50..0.53).contains(&hover));
}

// ----------------------------------------------------------------------------------------------
// Lockstep over UDP
// ----------------------------------------------------------------------------------------------

/// Hover at `goal` for `ticks` lockstep ticks with the raw client, answering every new state
/// once; returns the SITL report and the states the client saw. `cfg` should not free-run
/// ([`NO_FREE_RUN`], as [`sitl_config`] sets): a free run would add ticks of its own.
fn fly_hover(cfg: SitlConfig, goal: Vector3<f64>, ticks: usize) -> (SitlReport, Vec<VehicleState>) {
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut c = Client::new(sitl.local_addr());
    c.hello();
    let mut seen = Vec::new();
    for _ in 0..ticks {
        let s = c.state();
        seen.push(s);
        c.target(&hover_target(&p, &s, &goal), s.time);
    }
    let _ = c.state();
    (sitl.stop().unwrap(), seen)
}

#[test]
fn hover_over_udp_in_lockstep_is_bit_identical() {
    // Speed is measured by benches/vehicle_link.rs, not here.
    let start = Vector3::new(0.0, 0.0, 1.0);
    let goal = Vector3::new(0.3, -0.2, 1.2);
    let (a, seen_a) = fly_hover(sitl_config(start), goal, 1000);
    let (b, seen_b) = fly_hover(sitl_config(start), goal, 1000);
    assert_eq!(a.ticks, 1000);
    assert_eq!(a.sim_time, SimTime(10.0));
    assert_eq!(
        a.truth_log, b.truth_log,
        "same inputs, same flight, bit for bit"
    );
    assert_eq!(seen_a, seen_b);
    let end = a.truth.unwrap();
    assert!((end.position - goal).norm() < 0.02, "{:?}", end.position);
    assert_eq!(a.free_runs, 0);
    // Every setpoint answered a new state, once, in order: none is stale or otherwise dropped.
    assert_eq!(a.counters.setpoints, 1000, "{:?}", a.counters);
    assert_eq!(a.counters.dropped(), 0, "{:?}", a.counters);
}

#[test]
fn link_faults_are_applied_deterministically() {
    let start = Vector3::new(0.0, 0.0, 1.0);
    let goal = Vector3::new(0.5, 0.5, 1.0);
    let faulty = || {
        let mut cfg = sitl_config(start);
        cfg.harness.faults = LinkFaults::with_latency_loss(0.020, 0.005, 0.05);
        cfg.harness.seed = 1234;
        cfg
    };
    let (a, _) = fly_hover(faulty(), goal, 800);
    let (b, _) = fly_hover(faulty(), goal, 800);
    assert_eq!(a.truth_log, b.truth_log);
    assert_eq!(a.faults, b.faults);
    let loss = a.faults.lost as f64 / a.faults.sent as f64;
    assert!((0.03..0.07).contains(&loss), "loss {loss}");
    // A different seed flies (slightly) differently, and still gets there.
    let mut cfg = faulty();
    cfg.harness.seed = 99;
    let (c, _) = fly_hover(cfg, goal, 800);
    assert_ne!(a.truth_log, c.truth_log);
    for r in [&a, &c] {
        let end = r.truth.unwrap();
        assert!((end.position - goal).norm() < 0.05, "{:?}", end.position);
    }
}

#[test]
fn watchdog_over_udp_lands_and_reports() {
    let mut cfg = sitl_config(Vector3::new(0.0, 0.0, 0.6));
    // Long enough that no stall of this thread while it still answers starts a free run of its
    // own (that would be a second one); the watchdog acts in simulated time, after it.
    cfg.pacing = Pacing::Lockstep {
        grace: Duration::from_secs(1),
    };
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut c = Client::new(sitl.local_addr());
    c.hello();
    let goal = Vector3::new(0.0, 0.0, 0.6);
    for _ in 0..200 {
        let s = c.state();
        c.target(&hover_target(&p, &s, &goal), s.time);
    }
    // The autopilot dies. The SITL free-runs in real time; watch it come down (about 3 s of
    // simulated time after the grace; the cap only bounds a failing run).
    let t0 = Instant::now();
    let mut max_z: f64 = 0.0;
    let mut last = c.state();
    while t0.elapsed() < Duration::from_secs(20) {
        last = c.state();
        max_z = max_z.max(last.position.z);
        if c.texts.iter().any(|t| t.contains("motors cut")) && c.armed == Some(false) {
            break;
        }
    }
    let texts = c.texts.join(" | ");
    assert!(texts.contains("free-running"), "{texts}");
    assert!(texts.contains("levelling"), "{texts}");
    assert!(texts.contains("landing"), "{texts}");
    assert!(texts.contains("motors cut"), "{texts}");
    assert!(max_z < 0.7, "did not fly away: {max_z}");
    assert!(last.position.z < 0.05, "on the ground: {:?}", last.position);
    // Let one more heartbeat arrive.
    let t1 = Instant::now();
    while c.armed != Some(false) && t1.elapsed() < Duration::from_secs(2) {
        c.state();
    }
    assert_eq!(c.armed, Some(false));
    let report = sitl.stop().unwrap();
    assert_eq!(report.free_runs, 1);
    assert!(report.truth.unwrap().position.z < 0.05);
}

#[test]
fn arm_disarm_commands_are_acked() {
    let mut cfg = sitl_config(Vector3::new(0.0, 0.0, 0.0));
    cfg.start_in_air = false;
    let sitl = spawn_sitl(cfg).unwrap();
    let mut c = Client::new(sitl.local_addr());
    c.hello();
    let _ = c.state();
    for (arm, expect) in [(true, true), (true, true), (false, false)] {
        c.send(&MavMessage::COMMAND_LONG(codec::arm_disarm_command(arm, 0)));
        let t0 = Instant::now();
        while c.acks.is_empty() && t0.elapsed() < Duration::from_secs(2) {
            let n = c.sock.recv(&mut c.buf).unwrap();
            let mut msgs = Vec::new();
            framing::parse_datagram(&c.buf[..n], &mut c.counters, |_, m| msgs.push(m));
            for m in msgs {
                if let MavMessage::COMMAND_ACK(a) = m {
                    c.acks.push(a)
                }
            }
        }
        let ack = c.acks.remove(0);
        assert_eq!(ack.command, mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!(ack.result, mav::MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!((ack.target_system, ack.target_component), (1, 191));
        let _ = expect;
    }
    // Unsupported command: answered, not obeyed.
    c.send(&MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
        command: mav::MavCmd::MAV_CMD_NAV_TAKEOFF,
        target_system: 1,
        target_component: 1,
        ..mav::COMMAND_LONG_DATA::DEFAULT
    }));
    let t0 = Instant::now();
    let mut result = None;
    while result.is_none() && t0.elapsed() < Duration::from_secs(2) {
        let n = c.sock.recv(&mut c.buf).unwrap();
        framing::parse_datagram(&c.buf[..n], &mut c.counters, |_, m| {
            if let MavMessage::COMMAND_ACK(a) = m {
                result = Some(a.result)
            }
        });
    }
    assert_eq!(result, Some(mav::MavResult::MAV_RESULT_UNSUPPORTED));
    let report = sitl.stop().unwrap();
    assert_eq!(report.counters.commands, 4);
    assert!(report.status_texts.iter().any(|t| t == "armed"));
    assert!(report.status_texts.iter().any(|t| t == "disarmed"));
}

#[test]
fn stop_returns_and_handle_reports() {
    let sitl: SitlHandle = spawn_sitl(sitl_config(Vector3::new(0.0, 0.0, 1.0))).unwrap();
    // The SITL checks the stop flag every 50 ms; what matters is that `stop` does not hang
    // (then this test fails instead of hanging the suite), not how long it takes.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        // Fails only once this test has given up waiting.
        let _ = tx.send(sitl.stop());
    });
    let r = rx
        .recv_timeout(Duration::from_secs(10))
        .expect("stop returns")
        .unwrap();
    assert_eq!(r.ticks, 0, "frozen until the first setpoint");
}

#[test]
fn real_time_pacing_follows_the_wall_clock() {
    let mut cfg = sitl_config(Vector3::new(0.0, 0.0, 1.0));
    cfg.pacing = Pacing::RealTime;
    cfg.rates.odometry = 100.0;
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut c = Client::new(sitl.local_addr());
    // Nothing goes to a peer before it has talked: every state seen left the SITL after `t0`.
    let t0 = Instant::now();
    c.hello();
    let goal = Vector3::new(0.0, 0.0, 1.0);
    let first = c.state();
    let mut last = first;
    while t0.elapsed() < Duration::from_millis(1500) {
        last = c.state();
        c.target(&hover_target(&p, &last, &goal), last.time);
    }
    // This loop may lag behind the stream (a stalled test thread reads old states): take the
    // newest state sent so far.
    last = c.newest_waiting_state().unwrap_or(last);
    let wall = t0.elapsed().as_secs_f64();
    let sim = last.time.0 - first.time.0;
    // Never ahead of the wall clock: after a stall of its thread the real-time SITL catches up
    // at most 10 control periods (0.1 s), else it drops the backlog. In lockstep against this
    // client it would be some 100 times ahead.
    assert!(sim <= wall + 0.2, "sim {sim} s ahead of wall {wall} s");
    // And it runs on its own, not frozen or waiting for setpoints: only stalls of its thread
    // longer than 0.1 s each are lost.
    assert!(sim >= 0.7 * wall, "sim {sim} s behind wall {wall} s");
    let r = sitl.stop().unwrap();
    assert!((r.truth.unwrap().position - goal).norm() < 0.05);
    assert_eq!(r.free_runs, 0);
}

#[test]
fn lockstep_resumes_after_a_free_run() {
    // The grace is long against accidental stalls of this thread (each would start a free run
    // of its own); the free run below is made by not answering, and its length is counted in
    // simulated ticks, not wall time.
    let grace = Duration::from_secs(1);
    let mut cfg = sitl_config(Vector3::new(0.0, 0.0, 1.0));
    cfg.pacing = Pacing::Lockstep { grace };
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut c = Client::new(sitl.local_addr());
    c.hello();
    let goal = Vector3::new(0.0, 0.0, 1.0);
    for _ in 0..49 {
        let s = c.state();
        c.target(&hover_target(&p, &s, &goal), s.time);
    }
    let s = c.state();
    // The autopilot stalls after this setpoint; the SITL starts waiting for the next one only
    // once it has arrived, so after `stalled`.
    let stalled = Instant::now();
    c.target(&hover_target(&p, &s, &goal), s.time);
    // The state of the next tick, not answered: the SITL re-sends it (the client skips the
    // repeats) and, after the grace, free-runs in real time.
    let held = c.state();
    let free = c.state();
    assert!(
        stalled.elapsed() >= grace,
        "a new tick {:?} after {:?}, within the grace",
        free.time,
        stalled.elapsed()
    );
    // Stay silent for 0.2 s of simulated free run: well short of the watchdog's 0.5 s level
    // time, so the vehicle keeps flying on the last setpoint.
    let mut s = free;
    while s.time.0 < held.time.0 + 0.2 {
        s = c.state();
    }
    assert!(
        c.texts.iter().any(|t| t.contains("free-running")),
        "{:?}",
        c.texts
    );
    // Catch up from the newest state waiting (the free run went on in real time while we
    // read the backlog); any stale answers are dropped until one matches the tick.
    let s = c.newest_waiting_state().unwrap_or(s);
    c.target(&hover_target(&p, &s, &goal), s.time);
    for _ in 0..300 {
        let s = c.state();
        c.target(&hover_target(&p, &s, &goal), s.time);
    }
    let _ = c.state();
    let r = sitl.stop().unwrap();
    assert_eq!(r.free_runs, 1);
    assert!(
        r.status_texts.iter().any(|t| t.contains("resumed")),
        "{:?}",
        r.status_texts
    );
    assert!((r.truth.unwrap().position - goal).norm() < 0.05);
}
