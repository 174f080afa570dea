//! The SITL's parameter service on a real UDP socket: list / read / set, refusals answered with
//! the old value, hostile parameter packets, the live effect of a gain on the flown attitude,
//! and lockstep: parameter traffic never advances or perturbs simulated time.

use mavlink::dialects::common as mav;
use nalgebra::{UnitQuaternion, Vector3};
use qp_sitl::link::{spawn_sitl, Pacing, SitlConfig, SitlReport};
use qp_sitl::params::VehicleParams;
use qp_wire::codec::{self, MavMessage};
use qp_wire::framing::{self, Encoder};
use qp_wire::gains::{AttitudeGains, ATTITUDE_PARAMS};
use qp_wire::Counters;
use qp_wire::{AttitudeTarget, NormThrust, VehicleState};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// How long a reply that must come may take: generous, a loaded CI machine can stall for
/// seconds; a passing test never waits it out.
const PATIENCE: Duration = Duration::from_secs(10);

fn params() -> VehicleParams {
    VehicleParams::preset("crazyflie").unwrap()
}

fn sitl_config() -> SitlConfig {
    let mut cfg = SitlConfig::new(params(), VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0)));
    cfg.bind = "127.0.0.1:0".parse().unwrap();
    cfg.start_in_air = true;
    cfg.ground_height = Some(0.0);
    cfg.record_truth = true;
    // None of these tests is about free-running: a stalled test thread must not start one.
    cfg.pacing = Pacing::Lockstep {
        grace: Duration::from_secs(30),
    };
    cfg
}

/// A raw MAVLink peer that keeps every message it has seen.
struct Peer {
    sock: UdpSocket,
    enc: Encoder,
    counters: Counters,
    buf: Vec<u8>,
    values: Vec<mav::PARAM_VALUE_DATA>,
    errors: Vec<mav::PARAM_ERROR_DATA>,
    texts: Vec<String>,
    /// Newest state tick seen (ms).
    tick: Option<u32>,
    /// Largest datagram received, bytes.
    max_len: usize,
    /// Sync reads sent (each one an unknown parameter to the SITL).
    syncs: usize,
    /// Sync markers used.
    sync_marks: usize,
}

/// First parameter index [`Peer::sync`] asks for.
const SYNC_INDEX: i16 = 30_000;

impl Peer {
    fn new(sitl: SocketAddr) -> Peer {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.connect(sitl).unwrap();
        sock.set_read_timeout(Some(PATIENCE)).unwrap();
        Peer {
            sock,
            enc: Encoder::autopilot(),
            counters: Counters::default(),
            buf: vec![0; 65536],
            values: Vec::new(),
            errors: Vec::new(),
            texts: Vec::new(),
            tick: None,
            max_len: 0,
            syncs: 0,
            sync_marks: 0,
        }
    }

    fn send(&mut self, m: &MavMessage) {
        let f = self.enc.frame(m);
        self.sock.send(&f).unwrap();
    }

    /// Receive one datagram (false on timeout).
    fn pump(&mut self) -> bool {
        let Ok(n) = self.sock.recv(&mut self.buf) else {
            return false;
        };
        self.max_len = self.max_len.max(n);
        let mut msgs = Vec::new();
        framing::parse_datagram(&self.buf[..n], &mut self.counters, |_, m| msgs.push(m));
        for m in msgs {
            match m {
                MavMessage::PARAM_VALUE(v) => self.values.push(v),
                MavMessage::PARAM_ERROR(e) => self.errors.push(e),
                MavMessage::STATUSTEXT(s) => self.texts.push(codec::statustext_str(&s)),
                MavMessage::LOCAL_POSITION_NED(l) => self.tick = Some(l.time_boot_ms),
                _ => {}
            }
        }
        true
    }

    /// Pump until `n` PARAM_VALUEs have arrived (or [`PATIENCE`] passed); returns them.
    fn values(&mut self, n: usize) -> Vec<mav::PARAM_VALUE_DATA> {
        self.values_within(n, PATIENCE)
    }

    /// Pump until `n` PARAM_VALUEs have arrived or `within` passed; returns them.
    fn values_within(&mut self, n: usize, within: Duration) -> Vec<mav::PARAM_VALUE_DATA> {
        let t0 = Instant::now();
        while self.values.len() < n && t0.elapsed() < within {
            let left = within
                .saturating_sub(t0.elapsed())
                .max(Duration::from_millis(1));
            self.sock.set_read_timeout(Some(left)).unwrap();
            self.pump();
        }
        self.sock.set_read_timeout(Some(PATIENCE)).unwrap();
        std::mem::take(&mut self.values)
    }

    /// Take whatever is already queued, without waiting.
    fn drain(&mut self) {
        self.sock.set_nonblocking(true).unwrap();
        while self.pump() {}
        self.sock.set_nonblocking(false).unwrap();
    }

    /// Pump until the state of `ms` has arrived (lockstep: time waits for our setpoints).
    fn await_tick(&mut self, ms: u32) {
        let t0 = Instant::now();
        while self.tick != Some(ms) {
            assert!(
                self.tick.is_none_or(|t| t < ms),
                "time ran past {ms} ms to {:?}",
                self.tick
            );
            assert!(t0.elapsed() < PATIENCE, "no state of {ms} ms");
            self.pump();
        }
    }

    /// Announce ourselves and wait for the first state (the SITL sends to whoever it heard).
    fn hello(&mut self) {
        self.send(&MavMessage::HEARTBEAT(codec::heartbeat_companion()));
        let t0 = Instant::now();
        while self.tick.is_none() {
            assert!(t0.elapsed() < PATIENCE, "no state from the SITL");
            self.pump();
        }
        self.drain();
    }

    /// Everything the SITL sent in answer to what we sent so far has arrived: it handles
    /// datagrams in order, so once the answer to a read sent now is here, so is the rest. The
    /// read asks for an index no vehicle has (a marker of its own, answered with PARAM_ERROR
    /// DOES_NOT_EXIST carrying that index; counted as unknown by the SITL, see `syncs`) and
    /// its error is taken out of `errors`. The read is repeated every 200 ms: after a flood
    /// our own socket buffer may have overflowed with the SITL's answers, taking it along.
    fn sync(&mut self) {
        let marker = SYNC_INDEX + self.sync_marks as i16;
        self.sync_marks += 1;
        let t0 = Instant::now();
        let mut sent: Option<Instant> = None;
        loop {
            if sent.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
                self.send(&MavMessage::PARAM_REQUEST_READ(
                    mav::PARAM_REQUEST_READ_DATA {
                        param_index: marker,
                        target_system: 1,
                        target_component: 1,
                        param_id: "".into(),
                    },
                ));
                self.syncs += 1;
                sent = Some(Instant::now());
                self.sock
                    .set_read_timeout(Some(Duration::from_millis(50)))
                    .unwrap();
            }
            if let Some(i) = self.errors.iter().position(|e| e.param_index == marker) {
                self.errors.remove(i);
                break;
            }
            assert!(t0.elapsed() < PATIENCE, "the sync read was not answered");
            self.pump();
        }
        self.sock.set_read_timeout(Some(PATIENCE)).unwrap();
        self.drain();
        // Answers to repeated reads that came after ours.
        self.errors.retain(|e| e.param_index != marker);
    }

    fn set(&mut self, name: &str, v: f32, ty: mav::MavParamType) {
        self.send(&MavMessage::PARAM_SET(mav::PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: ty,
        }));
    }

    fn set_real(&mut self, name: &str, v: f32) -> mav::PARAM_VALUE_DATA {
        self.set(name, v, mav::MavParamType::MAV_PARAM_TYPE_REAL32);
        let mut got = self.values(1);
        assert_eq!(got.len(), 1, "one PARAM_VALUE for the set of {name}");
        got.remove(0)
    }
}

fn name(v: &mav::PARAM_VALUE_DATA) -> &str {
    codec::param_id_str(&v.param_id).unwrap()
}

#[test]
fn list_read_and_set_over_udp() {
    let sitl = spawn_sitl(sitl_config()).unwrap();
    let mut c = Peer::new(sitl.local_addr());
    c.hello();
    let tick0 = c.tick;
    // List: all twelve, param_count and param_index right, REAL32, the preset's values.
    c.send(&MavMessage::PARAM_REQUEST_LIST(codec::param_request_list()));
    let all = c.values(12);
    assert_eq!(all.len(), 12);
    let g = params().attitude;
    for (i, v) in all.iter().enumerate() {
        assert_eq!((v.param_count, v.param_index as usize), (12, i));
        assert_eq!(name(v), ATTITUDE_PARAMS[i].name);
        assert_eq!(v.param_type, mav::MavParamType::MAV_PARAM_TYPE_REAL32);
        assert_eq!(v.param_value, ATTITUDE_PARAMS[i].get(&g) as f32);
    }
    let by = |n: &str| all.iter().find(|v| name(v) == n).unwrap().param_value;
    assert_eq!(by("MC_ROLLRATE_P"), 162.0);
    assert_eq!(by("MC_ROLL_P"), 10.0);
    assert_eq!(by("MC_YAWRATE_D"), 1.7);
    assert!((by("MC_ROLLRATE_MAX") - 687.549_4).abs() < 1e-3, "deg/s");
    // Read by name (index −1) and by index (the id ignored).
    c.send(&MavMessage::PARAM_REQUEST_READ(
        mav::PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: "MC_PITCHRATE_MAX".into(), // 16 characters, no NUL
        },
    ));
    let v = c.values(1);
    assert_eq!((name(&v[0]), v[0].param_index), ("MC_PITCHRATE_MAX", 1));
    c.send(&MavMessage::PARAM_REQUEST_READ(codec::param_request_read(
        11,
    )));
    assert_eq!(name(&c.values(1)[0]), "MC_YAW_P");
    // Set: echoed with the new value, in force on the vehicle.
    let v = c.set_real("MC_ROLLRATE_MAX", 360.0);
    assert_eq!(
        (name(&v), v.param_value, v.param_index),
        ("MC_ROLLRATE_MAX", 360.0, 5)
    );
    c.set_real("MC_ROLLRATE_P", 120.0);
    c.send(&MavMessage::PARAM_REQUEST_READ(codec::param_request_read(
        6,
    )));
    assert_eq!(c.values(1)[0].param_value, 120.0);
    c.sync();
    assert_eq!(
        c.tick, tick0,
        "parameter traffic does not advance lockstep time"
    );
    let r = sitl.stop().unwrap();
    assert_eq!(r.ticks, 0);
    assert_eq!(r.params.sets_applied, 2);
    // Nothing dropped but the sync read's unknown index.
    // (A sync read repeated after a stall may still be unanswered at the stop.)
    assert!((c.sync_marks as u64..=c.syncs as u64).contains(&r.counters.params_unknown));
    assert_eq!(
        r.counters.dropped(),
        r.counters.params_unknown,
        "{:?}",
        r.counters
    );
}

#[test]
fn refused_sets_answer_the_old_value_with_param_error() {
    use mav::MavParamError as E;
    use mav::MavParamType as T;
    let sitl = spawn_sitl(sitl_config()).unwrap();
    let mut c = Peer::new(sitl.local_addr());
    c.hello();
    let cases: [(&str, f32, T, E); 6] = [
        (
            "MC_ROLLRATE_P",
            5000.0,
            T::MAV_PARAM_TYPE_REAL32,
            E::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            "MC_ROLLRATE_P",
            -1.0,
            T::MAV_PARAM_TYPE_REAL32,
            E::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            "MC_ROLLRATE_P",
            f32::NAN,
            T::MAV_PARAM_TYPE_REAL32,
            E::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            "MC_ROLLRATE_P",
            100.0,
            T::MAV_PARAM_TYPE_INT32,
            E::MAV_PARAM_ERROR_TYPE_MISMATCH,
        ),
        // In range but destabilising once MC_ROLLRATE_D = 0: 1 + kd < τ kp_att.
        (
            "MC_ROLL_P",
            30.0,
            T::MAV_PARAM_TYPE_REAL32,
            E::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
        (
            "MC_ROLL_P",
            0.0,
            T::MAV_PARAM_TYPE_REAL32,
            E::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
        ),
    ];
    assert_eq!(c.set_real("MC_ROLLRATE_D", 0.0).param_value, 0.0);
    assert!(c.errors.is_empty());
    for (n, v, ty, err) in cases {
        c.set(n, v, ty);
        let got = c.values(1);
        assert_eq!(got.len(), 1, "{n} {v}: answered");
        let old = if n == "MC_ROLL_P" { 10.0 } else { 162.0 };
        assert_eq!(
            (name(&got[0]), got[0].param_value),
            (n, old),
            "{n} {v}: the old value"
        );
        let e = c.errors.pop().expect("PARAM_ERROR with the reason");
        assert_eq!((codec::param_id_str(&e.param_id), e.error), (Some(n), err));
        assert_eq!(e.target_component, codec::AUTOPILOT_COMPONENT);
    }
    // Unknown names and indices: PARAM_ERROR DOES_NOT_EXIST only, no PARAM_VALUE.
    c.set("MC_ROLL_Q", 1.0, T::MAV_PARAM_TYPE_REAL32);
    c.send(&MavMessage::PARAM_REQUEST_READ(codec::param_request_read(
        99,
    )));
    c.sync();
    assert!(c.values.is_empty(), "{:?}", c.values);
    assert_eq!(c.errors.len(), 2);
    assert!(c
        .errors
        .iter()
        .all(|e| e.error == E::MAV_PARAM_ERROR_DOES_NOT_EXIST));
    assert!(c.texts.is_empty() || c.texts.iter().all(|t| t.starts_with("param ")));
    let r = sitl.stop().unwrap();
    assert_eq!(r.params.sets_applied, 1);
    assert_eq!(r.params.sets_refused, 6);
    assert!(
        r.status_texts
            .iter()
            .any(|t| t.contains("roll loop unstable")),
        "{:?}",
        r.status_texts
    );
    // Unknown: the two above, plus the sync reads (one repeated after a stall may still be
    // unanswered at the stop).
    assert_eq!(r.counters.params_malformed, 2);
    let syncs = r.counters.params_unknown - 2;
    assert!(
        (c.sync_marks as u64..=c.syncs as u64).contains(&syncs),
        "{syncs}"
    );
}

#[test]
fn hostile_param_packets_never_panic_and_the_service_still_answers() {
    let sitl = spawn_sitl(sitl_config()).unwrap();
    let mut c = Peer::new(sitl.local_addr());
    c.hello();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let names: Vec<&str> = ATTITUDE_PARAMS.iter().map(|p| p.name).collect();
    for k in 0..3000 {
        let mut id = [0u8; 16];
        match k % 4 {
            0 => rng.fill(&mut id[..]), // random bytes, usually no NUL
            1 => {
                let n = names[rng.random_range(0..names.len())].as_bytes();
                id[..n.len()].copy_from_slice(n);
                id[rng.random_range(0..16)] = rng.random(); // one byte flipped
            }
            2 => id = [b'M'; 16],
            _ => {
                let n = names[rng.random_range(0..names.len())].as_bytes();
                id[..n.len()].copy_from_slice(n);
            }
        }
        let value = match rng.random_range(0..5) {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => f32::from_bits(rng.random()),
            3 => rng.random_range(-1e4..1e4),
            _ => rng.random_range(0.0..50.0),
        };
        let ty: mav::MavParamType = num_type(rng.random_range(1..=10));
        let msg = match rng.random_range(0..3) {
            0 => MavMessage::PARAM_SET(mav::PARAM_SET_DATA {
                param_value: value,
                target_system: rng.random_range(0..3),
                target_component: rng.random_range(0..3),
                param_id: id.into(),
                param_type: ty,
            }),
            1 => MavMessage::PARAM_REQUEST_READ(mav::PARAM_REQUEST_READ_DATA {
                param_index: rng.random(),
                target_system: 1,
                target_component: 1,
                param_id: id.into(),
            }),
            _ => MavMessage::PARAM_REQUEST_LIST(mav::PARAM_REQUEST_LIST_DATA {
                target_system: rng.random_range(0..3),
                target_component: rng.random_range(0..3),
            }),
        };
        let mut frame = c.enc.frame(&msg);
        if k % 7 == 0 {
            // Truncate or corrupt the frame itself.
            let cut = rng.random_range(1..frame.len());
            frame.truncate(cut);
        }
        c.sock.send(&frame).unwrap();
        if k % 100 == 99 {
            c.sync();
        }
    }
    c.sync();
    assert!(!sitl.is_finished(), "the SITL thread is alive");
    // Still answers, and whatever was accepted is a valid, stable set of gains. Lists are
    // rate-limited per peer on the wall clock and the flood asked for many: ask again until
    // one is answered in full.
    let t0 = Instant::now();
    let all = loop {
        assert!(
            t0.elapsed() < PATIENCE,
            "no full list answered after the flood"
        );
        std::thread::sleep(qp_sitl::link::DEFAULT_LIST_INTERVAL + Duration::from_millis(20));
        c.drain();
        c.values.clear();
        c.send(&MavMessage::PARAM_REQUEST_LIST(codec::param_request_list()));
        let got = c.values_within(12, Duration::from_millis(500));
        if got.len() == 12 {
            break got;
        }
    };
    let mut g = AttitudeGains::default();
    for (p, v) in ATTITUDE_PARAMS.iter().zip(all.iter()) {
        assert!(v.param_value.is_finite());
        p.put(&mut g, v.param_value as f64);
    }
    g.validate_for(&params(), qp_sitl::sim::ATTITUDE_DT)
        .unwrap();
    let r = sitl.stop().unwrap();
    eprintln!("hostile params: {:?}, {:?}", r.params, r.counters);
    assert!(r.counters.params_unknown > 0 && r.counters.params_malformed > 0);
    assert!(r.params.sets_refused > 0);
}

fn num_type(v: u32) -> mav::MavParamType {
    use mav::MavParamType as T;
    match v {
        1 => T::MAV_PARAM_TYPE_UINT8,
        2 => T::MAV_PARAM_TYPE_INT8,
        6 => T::MAV_PARAM_TYPE_INT32,
        10 => T::MAV_PARAM_TYPE_REAL64,
        _ => T::MAV_PARAM_TYPE_REAL32,
    }
}

/// Hover 0.2 s, then a 20° roll step; optionally set `MC_ROLLRATE_P` first. Returns the
/// roll angle of every tick and the report.
fn roll_step(rate_p: Option<f32>, spam: bool) -> (Vec<f64>, SitlReport) {
    let p = params();
    let sitl = spawn_sitl(sitl_config()).unwrap();
    let mut c = Peer::new(sitl.local_addr());
    c.hello();
    if let Some(v) = rate_p {
        assert_eq!(c.set_real("MC_ROLLRATE_P", v).param_value, v);
    }
    let step = 20f64.to_radians();
    for k in 0..80u32 {
        // Wait for the state of tick k.
        c.await_tick(k * 10);
        if spam {
            c.send(&MavMessage::PARAM_REQUEST_LIST(codec::param_request_list()));
            c.send(&MavMessage::PARAM_REQUEST_READ(codec::param_request_read(
                3,
            )));
        }
        let roll = if k >= 20 { step } else { 0.0 };
        let thrust = p.hover_thrust().0 / roll.cos();
        let t = AttitudeTarget {
            attitude: Some(UnitQuaternion::from_euler_angles(roll, 0.0, 0.0)),
            body_rates: None,
            thrust: NormThrust(thrust),
        };
        let tick = codec::time_from_millis(k * 10);
        c.send(&MavMessage::SET_ATTITUDE_TARGET(
            codec::encode_attitude_target(&t, tick),
        ));
    }
    c.await_tick(800);
    let r = sitl.stop().unwrap();
    let rolls = r
        .truth_log
        .iter()
        .map(|s| s.attitude.euler_angles().0)
        .collect();
    (rolls, r)
}

/// Ticks after the step until the roll first reaches 90 % of 20°.
fn rise_ticks(rolls: &[f64]) -> usize {
    let target = 0.9 * 20f64.to_radians();
    rolls[20..]
        .iter()
        .position(|&r| r >= target)
        .unwrap_or(usize::MAX)
}

#[test]
fn a_lower_roll_rate_gain_measurably_slows_the_roll_step_and_spam_changes_nothing() {
    let (base, rb) = roll_step(None, false);
    let (soft, rs) = roll_step(Some(20.0), false);
    let (_, rp) = roll_step(None, true);
    let t_base = rise_ticks(&base);
    let t_soft = rise_ticks(&soft);
    let err = |r: &[f64]| (r[25] - 20f64.to_radians()).abs().to_degrees();
    eprintln!(
        "roll step 20°: 90 % rise {} ms with MC_ROLLRATE_P 162, {} ms with 20; \
         error 50 ms after the step {:.1}° vs {:.1}°",
        t_base * 10,
        t_soft * 10,
        err(&base),
        err(&soft)
    );
    assert!(t_base < 20, "default reaches 90 % within 0.2 s: {t_base}");
    assert!(2 * t_soft >= 3 * t_base, "{t_soft} vs {t_base}");
    assert!(err(&soft) > err(&base) + 3.0);
    assert_eq!(
        base[..20],
        soft[..20],
        "the same until the step (level hover)"
    );
    assert_eq!(rs.params.sets_applied, 1);
    // Parameter traffic every tick: not one bit of the flight changes.
    assert_eq!(rb.truth_log, rp.truth_log);
    assert_eq!(rp.ticks, rb.ticks);
    // Every read is answered; lists at most one per peer per `param_list_interval`.
    assert!(rp.params.requests >= 81, "{:?}", rp.params);
}

#[test]
fn real_time_pacing_answers_parameters_too() {
    let mut cfg = sitl_config();
    cfg.pacing = Pacing::RealTime;
    let sitl = spawn_sitl(cfg).unwrap();
    let mut c = Peer::new(sitl.local_addr());
    c.hello();
    c.values.clear();
    assert_eq!(c.set_real("MC_YAW_P", 4.0).param_value, 4.0);
    c.send(&MavMessage::PARAM_REQUEST_LIST(codec::param_request_list()));
    let all = c.values(12);
    assert_eq!(all.len(), 12);
    assert_eq!(all[11].param_value, 4.0);
    let r = sitl.stop().unwrap();
    assert!(r.ticks > 0, "time ran on its own");
    assert_eq!(r.params.sets_applied, 1);
}

/// Answer the states of ticks `from..to` with a level hover, and wait for the state of `to`
/// (so the last setpoint has been consumed before the caller goes on or stops the SITL).
fn fly_ticks(c: &mut Peer, from: u32, to: u32) {
    let p = params();
    for k in from..=to {
        c.await_tick(k * 10);
        if k == to {
            break;
        }
        let t = AttitudeTarget::level(0.0, p.hover_thrust());
        let tick = codec::time_from_millis(k * 10);
        c.send(&MavMessage::SET_ATTITUDE_TARGET(
            codec::encode_attitude_target(&t, tick),
        ));
    }
}

fn nan_set(enc: &mut Encoder, out: &mut Vec<u8>, k: usize) {
    let name = ATTITUDE_PARAMS[k % ATTITUDE_PARAMS.len()].name;
    enc.push(
        out,
        &MavMessage::PARAM_SET(mav::PARAM_SET_DATA {
            param_value: f32::NAN,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: mav::MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
}

#[test]
fn a_flood_of_refused_sets_never_kills_the_sitl_and_its_queues_stay_bounded() {
    let sitl = spawn_sitl(sitl_config()).unwrap();
    let mut c = Peer::new(sitl.local_addr());
    c.hello();
    // The reviewer's datagram: ~63 KB of NaN PARAM_SETs, every one refused with a STATUSTEXT.
    let mut big = Vec::new();
    let mut k = 0;
    while big.len() < 63_000 {
        nan_set(&mut c.enc, &mut big, k);
        k += 1;
    }
    assert!(k >= 1500, "{k} frames");
    c.sock.send(&big).unwrap();
    c.sync();
    fly_ticks(&mut c, 0, 30);
    // Then many datagrams of them, while flying.
    for round in 0..200 {
        let mut d = Vec::new();
        for j in 0..30 {
            nan_set(&mut c.enc, &mut d, round * 30 + j);
        }
        c.sock.send(&d).unwrap();
        if round % 20 == 19 {
            // Let the SITL take them in before sending more: a burst beyond its socket
            // buffer would be dropped by the kernel, not refused by the vehicle.
            c.sync();
        }
    }
    fly_ticks(&mut c, 30, 250);
    assert!(!sitl.is_finished(), "the SITL thread is alive");
    // Still answers.
    c.values.clear();
    c.send(&MavMessage::PARAM_REQUEST_READ(codec::param_request_read(
        3,
    )));
    assert_eq!(c.values(1).len(), 1);
    assert!(
        c.max_len <= qp_sitl::link::MAX_DATAGRAM,
        "a datagram of {} bytes",
        c.max_len
    );
    let r = sitl.stop().expect("the SITL ends cleanly");
    assert!(r.ticks >= 250, "it kept flying: {} ticks", r.ticks);
    assert_eq!(r.send_errors, 0);
    assert!(
        r.params.sets_refused >= k as u64 + 6000,
        "{} refused of {k} + 6000 sent: {:?}",
        r.params.sets_refused,
        r.counters
    );
    assert!(
        r.status_texts.len() <= qp_sitl::link::MAX_REPORT_TEXTS,
        "{}",
        r.status_texts.len()
    );
    // Refusal texts are rate-limited: a few a second of simulated time, plus the "+k more".
    let refusals = c.texts.iter().filter(|t| t.starts_with("param")).count();
    assert!(
        refusals <= 5 * 4,
        "{refusals} refusal texts: {:?}",
        &c.texts[..5]
    );
    assert!(
        c.texts.iter().any(|t| t.contains("more refused")),
        "{:?}",
        c.texts
    );
    assert!(r.status_texts_dropped > 7000);
    let truth = r.truth.unwrap();
    assert!(
        (truth.position.z - 1.0).abs() < 0.2,
        "still hovering: {truth:?}"
    );
}

#[test]
fn delayed_replies_go_to_whoever_asked_and_lists_are_rate_limited() {
    let mut cfg = sitl_config();
    cfg.harness.faults = qp_sitl::faults::LinkFaults::with_latency_loss(0.02, 0.0, 0.0);
    cfg.param_list_interval = Duration::from_secs(3600);
    let sitl = spawn_sitl(cfg).unwrap();
    let mut flyer = Peer::new(sitl.local_addr());
    let mut asker = Peer::new(sitl.local_addr());
    flyer.hello();
    fly_ticks(&mut flyer, 0, 2);
    asker.send(&MavMessage::PARAM_REQUEST_READ(codec::param_request_read(
        3,
    )));
    // The flyer's setpoints make it the SITL's peer again; the reply falls due 40 ms later.
    fly_ticks(&mut flyer, 2, 12);
    flyer.drain();
    assert!(
        flyer.values.is_empty(),
        "not to the flyer: {:?}",
        flyer.values
    );
    let got = asker.values(1);
    assert_eq!(got.len(), 1, "to the asker");
    assert_eq!(got[0].param_index, 3);
    // 100 lists within the interval: one is answered.
    for _ in 0..100 {
        asker.send(&MavMessage::PARAM_REQUEST_LIST(codec::param_request_list()));
    }
    fly_ticks(&mut flyer, 12, 30);
    asker.drain();
    assert_eq!(asker.values.len(), 12, "one list answered");
    let r = sitl.stop().unwrap();
    assert_eq!(r.param_lists_dropped, 99);
}

#[test]
fn a_pinned_lockstep_sitl_flies_bit_identically_and_a_pin_holds_for_its_thread_only() {
    use qp_wire::affinity;
    let cpus = affinity::allowed_cpus();
    assert!(!cpus.is_empty());
    // Pinned on a thread of its own (nothing is ever restored): that thread sees one CPU, the
    // thread that asked for it keeps them all.
    let last = *cpus.last().unwrap();
    let seen = affinity::run_pinned("qp-test-pin", last, affinity::allowed_cpus).unwrap();
    assert_eq!(seen, vec![last]);
    assert_eq!(affinity::allowed_cpus(), cpus);
    let run = |pin: Option<usize>| {
        let mut cfg = sitl_config();
        cfg.pin_cpu = pin;
        let sitl = spawn_sitl(cfg).unwrap();
        let mut c = Peer::new(sitl.local_addr());
        c.hello();
        fly_ticks(&mut c, 0, 100);
        sitl.stop().unwrap()
    };
    let free = run(None);
    let pinned = run(Some(*cpus.last().unwrap()));
    assert_eq!(free.truth_log, pinned.truth_log);
    assert_eq!(pinned.ticks, free.ticks);
}
