//! The autopilot side of the vehicle link: `UdpVehicle` against the real SITL over loopback,
//! `InProcessVehicle` on the same harness, and how the two compare.

use nalgebra::{UnitQuaternion, Vector3};
use qp_sitl::faults::{LinkFaults, MocapConfig};
use qp_sitl::link::{spawn_sitl, Pacing, SitlConfig, SitlReport};
use qp_sitl::params::VehicleParams;
use qp_wire::{AttitudeTarget, Counters, Newtons, SimTime, VehicleState};
use quadpilot::vehicle::in_process::InProcessVehicle;
use quadpilot::vehicle::udp::{UdpVehicle, UdpVehicleConfig};
use quadpilot::vehicle::VehicleLink;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

fn params() -> VehicleParams {
    VehicleParams::preset("crazyflie").unwrap()
}

/// PD position hover, yaw 0 (ENU).
fn hover_target(p: &VehicleParams, s: &VehicleState, goal: &Vector3<f64>) -> AttitudeTarget {
    let e = goal - s.position;
    let a = Vector3::new(4.0, 4.0, 6.0).component_mul(&e)
        - Vector3::new(3.0, 3.0, 4.0).component_mul(&s.velocity);
    let f = p.mass * (a + Vector3::new(0.0, 0.0, 9.81));
    let q = UnitQuaternion::rotation_between(&Vector3::z(), &f.normalize())
        .unwrap_or_else(UnitQuaternion::identity);
    let thrust = f.dot(&(s.attitude * Vector3::z())).max(0.0);
    AttitudeTarget {
        attitude: Some(q),
        body_rates: None,
        thrust: p.normalised_from_thrust(Newtons(thrust)),
    }
}

/// Lockstep grace of the tests' SITLs. None of these tests is about free-running (the SITL's own
/// tests are), and a loaded CI machine can stall either thread for longer than the default
/// 0.5 s: the SITL would then free-run and the flight stop being a pure function of its inputs.
const GRACE: Duration = Duration::from_secs(30);

fn config(start: Vector3<f64>) -> SitlConfig {
    let mut cfg = SitlConfig::new(params(), VehicleState::at_rest(start));
    cfg.bind = "127.0.0.1:0".parse().unwrap();
    cfg.start_in_air = true;
    cfg.ground_height = Some(0.0);
    cfg.record_truth = true;
    cfg.pacing = Pacing::Lockstep { grace: GRACE };
    cfg
}

/// A link whose connect waits (wall clock) until all twelve attitude gains are in, as they
/// are at once over a radio without latency or loss: connect returns as soon as they are, and
/// the default 50 ms is a scheduling bet a loaded machine can lose. Only where every answer can
/// come while lockstep time is frozen — otherwise connect would sit out the whole wait.
fn reading_gains_at_connect() -> UdpVehicleConfig {
    UdpVehicleConfig {
        param_connect_timeout: Duration::from_secs(10),
        ..UdpVehicleConfig::default()
    }
}

/// What the SITL dropped of what it received, leaving out `stale` setpoints: a stall of either
/// thread longer than the SITL's 100 ms re-send makes it repeat a state the autopilot already
/// answered, which the autopilot answers again with the same setpoint, and that late duplicate
/// is (rightly) dropped as stale. Everything else must be zero on a clean loopback link.
fn dropped_but_stale(c: &Counters) -> u64 {
    Counters { stale: 0, ..*c }.dropped()
}

/// Nothing lost or refused on a clean link: every tick was released by exactly one accepted
/// setpoint (no free run, no tick without its answer), and nothing but late duplicates dropped.
fn assert_clean_lockstep(r: &SitlReport) {
    assert_eq!(r.free_runs, 0, "lockstep all along");
    assert_eq!(r.counters.setpoints, r.ticks, "{:?}", r.counters);
    assert_eq!(dropped_but_stale(&r.counters), 0, "{:?}", r.counters);
    // Each late duplicate needs a re-send, and a re-send 100 ms of waiting: an autopilot that
    // answered every re-sent state would show far more.
    let resends_possible = r.wall_time.as_millis() as u64 / 100 + 1;
    assert!(
        r.counters.stale <= resends_possible,
        "{} stale setpoints in {:?} of wall time",
        r.counters.stale,
        r.wall_time
    );
    if r.counters.stale > 0 {
        eprintln!("{} late duplicate setpoint(s) (a stall)", r.counters.stale);
    }
}

/// Fly a goal sequence through any VehicleLink, the way the runner does.
fn fly(v: &mut dyn VehicleLink, p: &VehicleParams, ticks: usize) -> Vec<VehicleState> {
    v.arm().unwrap();
    let mut seen = Vec::with_capacity(ticks);
    for k in 0..ticks {
        let s = v.next_state().unwrap();
        let goal = if k < ticks / 2 {
            Vector3::new(0.5, 0.0, 1.0)
        } else {
            Vector3::new(0.5, 0.5, 1.3)
        };
        v.send_target(&hover_target(p, &s, &goal), s.time).unwrap();
        seen.push(s);
    }
    seen
}

fn fly_udp(cfg: SitlConfig, ticks: usize) -> (Vec<VehicleState>, SitlReport) {
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut v = UdpVehicle::connect(sitl.local_addr(), UdpVehicleConfig::default()).unwrap();
    let seen = fly(&mut v, &p, ticks);
    // Answer the last tick and wait for the next state, so the SITL has simulated all ticks.
    let _ = v.next_state().unwrap();
    (seen, sitl.stop().unwrap())
}

#[test]
fn udp_vehicle_flies_in_lockstep_and_is_deterministic() {
    let start = Vector3::new(0.0, 0.0, 1.0);
    let t0 = Instant::now();
    let (a, ra) = fly_udp(config(start), 1000);
    let wall = t0.elapsed();
    let (b, rb) = fly_udp(config(start), 1000);
    eprintln!(
        "UDP lockstep: 10 s simulated in {wall:?} ({:.0}x)",
        10.0 / wall.as_secs_f64()
    );
    assert_eq!(a, b, "same mission twice: bit-identical states");
    assert_eq!(ra.truth_log, rb.truth_log);
    // Time stamps are the ticks, 10 ms apart.
    for (k, s) in a.iter().enumerate() {
        assert_eq!(s.time, SimTime(k as f64 * 10.0 / 1e3));
    }
    let end = ra.truth.unwrap();
    assert!(
        (end.position - Vector3::new(0.5, 0.5, 1.3)).norm() < 0.03,
        "{:?}",
        end.position
    );
    assert_eq!(ra.ticks, 1000);
    assert_clean_lockstep(&ra);
    assert_clean_lockstep(&rb);
}

#[test]
fn udp_and_in_process_agree() {
    let start = Vector3::new(0.0, 0.0, 1.0);
    let cfg = config(start);
    let p = cfg.params.clone();
    let ticks = 1000;
    let (udp, _) = fly_udp(cfg.clone(), ticks);

    // Direct f64 path: the same within float32 wire quantisation.
    let mut direct = InProcessVehicle::from_config(&cfg).unwrap();
    let inproc = fly(&mut direct, &p, ticks);
    let mut max_dp: f64 = 0.0;
    let mut max_da: f64 = 0.0;
    for (u, i) in udp.iter().zip(inproc.iter()) {
        assert_eq!(u.time, i.time);
        max_dp = max_dp.max((u.position - i.position).norm());
        max_da = max_da.max(u.attitude.angle_to(&i.attitude));
    }
    eprintln!("UDP vs in-process: max |dp| {max_dp:.2e} m, max attitude {max_da:.2e} rad");
    assert!(max_dp < 1e-4, "{max_dp}");
    assert!(max_da < 1e-4, "{max_da}");

    // Wire-exact in-process path: bit for bit.
    let mut exact = InProcessVehicle::wire_exact(cfg.build_harness().unwrap());
    let exact_seen = fly(&mut exact, &p, ticks);
    assert_eq!(udp, exact_seen);
}

#[test]
fn udp_with_link_faults_still_hovers_deterministically() {
    let mut cfg = config(Vector3::new(0.0, 0.0, 1.0));
    cfg.harness.faults = LinkFaults::with_latency_loss(0.020, 0.005, 0.05);
    cfg.harness.mocap = MocapConfig::default();
    cfg.harness.seed = 5;
    let (a, ra) = fly_udp(cfg.clone(), 800);
    let (b, _) = fly_udp(cfg, 800);
    assert_eq!(a, b);
    assert!(ra.faults.lost > 0);
    let end = ra.truth.unwrap();
    assert!(
        (end.position - Vector3::new(0.5, 0.5, 1.3)).norm() < 0.08,
        "{:?}",
        end.position
    );
}

#[test]
fn connect_without_sitl_fails_clearly_and_fast() {
    // A port nobody listens on.
    let addr = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let timeout = Duration::from_millis(300);
    let t0 = Instant::now();
    let err = UdpVehicle::connect(
        addr,
        UdpVehicleConfig {
            connect_timeout: timeout,
            ..UdpVehicleConfig::default()
        },
    )
    .err()
    .expect("no SITL there");
    let waited = t0.elapsed();
    let msg = format!("{err:#}");
    assert!(msg.contains("no HEARTBEAT"), "{msg}");
    // Fast = bounded by the configured timeout (not the default 5 s), which the error names;
    // the wall-clock bound only catches a hang: a loaded machine may stall us for a while.
    assert!(msg.contains("within 0.3 s"), "{msg}");
    assert!(waited >= timeout, "gave up after {waited:?}");
    assert!(waited < Duration::from_secs(30), "{waited:?}");
}

#[test]
fn next_state_times_out_when_the_sitl_stops() {
    let sitl = spawn_sitl(config(Vector3::new(0.0, 0.0, 1.0))).unwrap();
    // Long enough for the first state to come on a loaded machine, short against the 5 s
    // default (which the error message would name).
    let timeout = Duration::from_secs(1);
    let mut v = UdpVehicle::connect(
        sitl.local_addr(),
        UdpVehicleConfig {
            state_timeout: timeout,
            ..UdpVehicleConfig::default()
        },
    )
    .unwrap();
    let s = v.next_state().unwrap();
    sitl.stop().unwrap();
    v.send_target(&AttitudeTarget::level(0.0, params().hover_thrust()), s.time)
        .unwrap();
    let t0 = Instant::now();
    let err = v.next_state().expect_err("SITL gone");
    let waited = t0.elapsed();
    let msg = format!("{err:#}");
    assert!(msg.contains("no state from the SITL"), "{msg}");
    assert!(msg.contains("for 1.0 s"), "{msg}");
    assert!(waited >= timeout, "gave up after {waited:?}");
    // Only a hang bound: a stall of this thread can stretch the wait, never shorten it.
    assert!(waited < Duration::from_secs(30), "{waited:?}");
    let err = v.arm().expect_err("no ack");
    assert!(format!("{err:#}").contains("no COMMAND_ACK"), "{err:#}");
}

#[test]
fn arm_disarm_over_udp() {
    let mut cfg = config(Vector3::zeros());
    cfg.start_in_air = false;
    let sitl = spawn_sitl(cfg).unwrap();
    let mut v = UdpVehicle::connect(sitl.local_addr(), UdpVehicleConfig::default()).unwrap();
    assert!(!v.is_armed());
    v.arm().unwrap();
    v.arm().unwrap(); // idempotent
    let s = v.next_state().unwrap();
    v.send_target(
        &AttitudeTarget::level(0.0, qp_wire::NormThrust(0.3)),
        s.time,
    )
    .unwrap();
    let _ = v.next_state().unwrap();
    v.disarm().unwrap();
    let report = sitl.stop().unwrap();
    assert!(report.status_texts.iter().any(|t| t == "armed"));
    assert!(report.status_texts.iter().any(|t| t == "disarmed"));
}

#[test]
fn unanswered_ticks_pass_without_a_setpoint_and_the_watchdog_acts() {
    // Both paths: calling next_state without send_target lets time pass; the watchdog sees no
    // setpoint and levels, then lands. Same sequence in both paths.
    let cfg = config(Vector3::new(0.0, 0.0, 0.5));
    let sitl = spawn_sitl(cfg.clone()).unwrap();
    let mut udp = UdpVehicle::connect(sitl.local_addr(), UdpVehicleConfig::default()).unwrap();
    let mut inproc = InProcessVehicle::wire_exact(cfg.build_harness().unwrap());
    let mut last = None;
    for _ in 0..500 {
        let a = udp.next_state().unwrap();
        let b = inproc.next_state().unwrap();
        assert_eq!(a, b);
        last = Some(a);
    }
    assert!(
        last.unwrap().position.z < 0.05,
        "landed: {:?}",
        last.unwrap().position
    );
    let texts_udp = udp.take_status_texts();
    let texts_in = inproc.take_status_texts();
    assert!(
        texts_udp.iter().any(|t| t.contains("landing")),
        "{texts_udp:?}"
    );
    assert!(
        texts_in.iter().any(|t| t.contains("landing")),
        "{texts_in:?}"
    );
    let r = sitl.stop().unwrap();
    assert_eq!(r.free_runs, 0, "lockstep all along");
    // One empty setpoint per unanswered tick (a re-sent one would be stale, not counted here).
    assert_eq!(r.counters.setpoints_empty, 499);
}

// ----------------------------------------------------------------------------------------------
// Onboard attitude gains over the parameter protocol
// ----------------------------------------------------------------------------------------------

use qp_wire::gains::AttitudeGains;
use quadpilot::vehicle::GainOutcome;

/// Softer roll/pitch gains (stable on the crazyflie model) used mid-flight.
fn soft_gains() -> AttitudeGains {
    let mut g = params().attitude;
    g.kp_att = [6.0, 6.0, 5.0];
    g.kp_rate = [80.0, 80.0, 40.5];
    g.max_rate[0] = 300f64.to_radians();
    g
}

/// `fly`, but asking for `gains` at tick `at`; returns the states and the gain reports.
fn fly_with_set(
    v: &mut dyn VehicleLink,
    p: &VehicleParams,
    ticks: usize,
    at: usize,
    gains: AttitudeGains,
) -> (Vec<VehicleState>, Vec<quadpilot::vehicle::GainReport>) {
    v.arm().unwrap();
    let mut seen = Vec::with_capacity(ticks);
    let mut reports = Vec::new();
    for k in 0..ticks {
        let s = v.next_state().unwrap();
        if k == at {
            v.set_attitude_gains(gains).unwrap();
        }
        let goal = if k < ticks / 2 {
            Vector3::new(0.5, 0.0, 1.0)
        } else {
            Vector3::new(0.5, 0.5, 1.3)
        };
        v.send_target(&hover_target(p, &s, &goal), s.time).unwrap();
        reports.extend(v.take_gain_reports());
        seen.push(s);
    }
    (seen, reports)
}

fn fly_udp_with_set(cfg: SitlConfig, ticks: usize, at: usize) -> (Vec<VehicleState>, SitlReport) {
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut v = UdpVehicle::connect(sitl.local_addr(), reading_gains_at_connect()).unwrap();
    assert_eq!(
        v.attitude_gains(),
        Some(wire_image(&p.attitude)),
        "read at connect"
    );
    assert_eq!(v.connect_param_requests(), 1, "one PARAM_REQUEST_LIST");
    let (seen, reports) = fly_with_set(&mut v, &p, ticks, at, soft_gains());
    assert_eq!(v.gains_pending(), 0);
    assert!(reports.iter().all(|r| r.outcome == GainOutcome::Accepted));
    assert_eq!(reports.len(), 5, "only the changed parameters: {reports:?}");
    let _ = v.next_state().unwrap();
    (seen, sitl.stop().unwrap())
}

#[test]
fn gains_set_mid_flight_keep_lockstep_bit_identical_and_match_in_process() {
    let cfg = config(Vector3::new(0.0, 0.0, 1.0));
    let (a, ra) = fly_udp_with_set(cfg.clone(), 600, 150);
    let (b, rb) = fly_udp_with_set(cfg.clone(), 600, 150);
    assert_eq!(
        a, b,
        "two identical runs with a set mid-flight: bit-identical"
    );
    assert_eq!(ra.truth_log, rb.truth_log);
    assert_eq!(ra.params.sets_applied, 5);
    assert_clean_lockstep(&ra);
    assert_clean_lockstep(&rb);
    // The set changed the flight (so the comparison above can fail) ...
    let (plain, _) = fly_udp(cfg.clone(), 600);
    assert_eq!(plain[..151], a[..151], "nothing changes before the set");
    assert_ne!(plain[151..], a[151..], "the set acts from the next tick");
    // ... exactly as the in-process path applies it (same tick, same float32 values).
    let p = cfg.params.clone();
    let mut exact = InProcessVehicle::wire_exact(cfg.build_harness().unwrap());
    let (inproc, reports) = fly_with_set(&mut exact, &p, 600, 150, soft_gains());
    assert_eq!(reports.len(), 5);
    assert_eq!(a, inproc, "UDP = wire-exact in-process, set included");
    let g = exact.attitude_gains().unwrap();
    assert_eq!(g.kp_rate[0], 80.0);
}

#[test]
fn gains_set_through_a_lossy_radio_are_still_confirmed() {
    // 20 % of every radio message is lost: setpoints, parameter requests and replies alike.
    let mut cfg = config(Vector3::new(0.0, 0.0, 1.0));
    cfg.harness.faults = LinkFaults::with_latency_loss(0.0, 0.0, 0.2);
    cfg.harness.seed = 11;
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let t0 = Instant::now();
    let mut v = UdpVehicle::connect(sitl.local_addr(), UdpVehicleConfig::default()).unwrap();
    let connect = t0.elapsed();
    v.arm().unwrap();
    let mut worst_tick = Duration::ZERO;
    let mut reports = Vec::new();
    // Back and forth between two gain sets, four times; each batch must be confirmed.
    let mut delays = Vec::new();
    let mut asked = 0;
    for k in 0..800 {
        let t = Instant::now();
        let s = v.next_state().unwrap();
        if k % 200 == 20 {
            let g = if k % 400 == 20 {
                soft_gains()
            } else {
                p.attitude
            };
            v.set_attitude_gains(g).unwrap();
            assert_eq!(v.gains_pending(), 5);
            asked = k;
        }
        v.send_target(&hover_target(&p, &s, &Vector3::new(0.0, 0.0, 1.0)), s.time)
            .unwrap();
        worst_tick = worst_tick.max(t.elapsed());
        reports.extend(v.take_gain_reports());
        if asked > 0 && v.gains_pending() == 0 {
            delays.push(k - asked);
            asked = 0;
        }
    }
    let _ = v.next_state().unwrap();
    let r = sitl.stop().unwrap();
    eprintln!(
        "20 % loss: connect {connect:?}, sets confirmed after {delays:?} ticks, worst tick \
         {worst_tick:?}, radio: requests {:?}, replies {:?}",
        r.params.request_faults, r.params.reply_faults
    );
    assert_eq!(delays.len(), 4, "every batch confirmed: {delays:?}");
    assert!(delays.iter().any(|&d| d > 0), "some set needed a retry");
    assert!(
        r.params.request_faults.lost + r.params.reply_faults.lost > 0,
        "the radio did lose parameter traffic"
    );
    assert_eq!(
        v.attitude_gains(),
        Some(wire_image(&p.attitude)),
        "confirmed"
    );
    assert_eq!(reports.len(), 20, "{reports:?}");
    assert!(reports.iter().all(|r| r.outcome == GainOutcome::Accepted));
    // Non-blocking is shown structurally above (the set returns with all five still pending and
    // the loop kept ticking); the worst wall-clock tick is printed, not asserted, because a
    // loaded CI machine can stall any tick.
}

/// Gains as the vehicle confirms them: every value through float32 (and deg/s).
fn wire_image(gains: &AttitudeGains) -> AttitudeGains {
    let mut g = AttitudeGains::default();
    for p in qp_wire::gains::ATTITUDE_PARAMS.iter() {
        p.put(&mut g, p.get(gains) as f32 as f64);
    }
    g
}

#[test]
fn refused_gains_are_reported_with_the_value_kept() {
    let sitl = spawn_sitl(config(Vector3::new(0.0, 0.0, 1.0))).unwrap();
    // The gains must be known before the set (else every unread one is set too, one per tick,
    // and five ticks might not reach MC_ROLL_P).
    let mut v = UdpVehicle::connect(sitl.local_addr(), reading_gains_at_connect()).unwrap();
    assert_eq!(v.attitude_gains(), Some(wire_image(&params().attitude)));
    let mut bad = params().attitude;
    bad.kd_rate[0] = 0.0;
    bad.kp_att[0] = 40.0; // 1 + kd < τ kp_att: the roll loop would diverge
    v.set_attitude_gains(bad).unwrap();
    let mut reports = Vec::new();
    for _ in 0..5 {
        let s = v.next_state().unwrap();
        v.send_target(&AttitudeTarget::level(0.0, params().hover_thrust()), s.time)
            .unwrap();
        reports.extend(v.take_gain_reports());
    }
    // MC_ROLLRATE_D = 0 alone is still stable and is taken; MC_ROLL_P = 40 then is not.
    let by_name = |n: &str| reports.iter().find(|r| r.name == n).map(|r| r.outcome);
    assert_eq!(by_name("MC_ROLLRATE_D"), Some(GainOutcome::Accepted));
    assert_eq!(
        by_name("MC_ROLL_P"),
        Some(GainOutcome::Refused { current: 10.0 })
    );
    let g = v.attitude_gains().unwrap();
    assert_eq!((g.kd_rate[0], g.kp_att[0]), (0.0, 10.0));
    let _ = v.next_state().unwrap();
    let r = sitl.stop().unwrap();
    assert!(
        r.status_texts
            .iter()
            .any(|t| t.contains("roll loop unstable")),
        "{:?}",
        r.status_texts
    );
}

/// One lockstep run over a radio with latency, jitter, loss and duplication, with a gain set
/// mid-flight: the truth log, what connect sent, and the SITL's report.
fn fly_faulty_with_set(ticks: usize, at: usize) -> (Vec<VehicleState>, u32, usize, SitlReport) {
    let mut cfg = config(Vector3::new(0.0, 0.0, 1.0));
    cfg.harness.faults = LinkFaults {
        duplicate: 0.05,
        ..LinkFaults::with_latency_loss(0.02, 0.005, 0.2)
    };
    cfg.harness.seed = 5;
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut v = UdpVehicle::connect(sitl.local_addr(), UdpVehicleConfig::default()).unwrap();
    let connect_requests = v.connect_param_requests();
    // With latency no answer can come while lockstep time is frozen: connect did not wait for
    // them (nor retry on the wall clock); they come with the first ticks.
    let unread_at_connect = v.gains_pending();
    let (seen, reports) = fly_with_set(&mut v, &p, ticks, at, soft_gains());
    assert!(
        reports.iter().all(|r| r.outcome == GainOutcome::Accepted),
        "{reports:?}"
    );
    assert_eq!(v.gains_pending(), 0, "every set decided, every gain read");
    assert_eq!(v.attitude_gains(), Some(wire_image(&soft_gains())));
    let _ = v.next_state().unwrap();
    let r = sitl.stop().unwrap();
    (seen, connect_requests, unread_at_connect, r)
}

#[test]
fn lockstep_with_latency_loss_jitter_and_dup_and_a_gain_set_is_bit_identical() {
    let (a, ca, ua, ra) = fly_faulty_with_set(700, 100);
    let (b, cb, ub, rb) = fly_faulty_with_set(700, 100);
    assert_eq!(
        (ca, cb),
        (1, 1),
        "connect sends one PARAM_REQUEST_LIST, no wall-clock retries"
    );
    assert_eq!(
        (ua, ub),
        (12, 12),
        "connect did not wait for answers that cannot come"
    );
    assert_eq!(ra.truth_log, rb.truth_log, "bit-identical truth");
    assert_eq!(a, b);
    assert_eq!(
        ra.params, rb.params,
        "the same parameter traffic, fault for fault"
    );
    assert!(ra.params.request_faults.lost + ra.params.reply_faults.lost > 0);
    // Five changed parameters; a set whose echo was lost is applied again by its retry.
    assert!(ra.params.sets_applied >= 5, "{:?}", ra.params);
    assert_eq!(ra.free_runs, 0);
}

#[test]
fn lowering_damping_and_gain_together_over_a_lossy_radio_ends_on_the_target() {
    let mut cfg = config(Vector3::new(0.0, 0.0, 1.0));
    cfg.harness.faults = LinkFaults::with_latency_loss(0.01, 0.0, 0.25);
    cfg.harness.seed = 3;
    let p = cfg.params.clone();
    let sitl = spawn_sitl(cfg).unwrap();
    let mut v = UdpVehicle::connect(sitl.local_addr(), UdpVehicleConfig::default()).unwrap();
    v.arm().unwrap();
    // Stiff roll and pitch first, then back to soft ones with less damping than before: sent
    // damping first (or all at once, reordered by loss), the damping would be refused.
    let mut stiff = p.attitude;
    stiff.kp_att[0] = 40.0;
    stiff.kp_att[1] = 40.0;
    let mut soft = p.attitude;
    soft.kd_rate = [0.5, 0.5, p.attitude.kd_rate[2]];
    let dt = qp_sitl::sim::ATTITUDE_DT;
    let mut damping_first = stiff;
    damping_first.kd_rate = soft.kd_rate;
    assert!(damping_first.validate_for(&p, dt).is_err());
    soft.validate_for(&p, dt).unwrap();
    let mut reports = Vec::new();
    for k in 0..1500 {
        let s = v.next_state().unwrap();
        if k == 5 {
            v.set_attitude_gains(stiff).unwrap();
        }
        if k == 700 {
            assert_eq!(v.gains_pending(), 0, "stiff gains decided");
            v.set_attitude_gains(soft).unwrap();
        }
        v.send_target(&hover_target(&p, &s, &Vector3::new(0.0, 0.0, 1.0)), s.time)
            .unwrap();
        reports.extend(v.take_gain_reports());
    }
    let _ = v.next_state().unwrap();
    let r = sitl.stop().unwrap();
    assert!(
        r.params.request_faults.lost + r.params.reply_faults.lost > 0,
        "the radio lost some"
    );
    assert!(
        reports.iter().all(|r| r.outcome == GainOutcome::Accepted),
        "{reports:?}"
    );
    // (Gains not yet read when the first set went out are set too, to the same value.)
    let pos = |n: &str, v: f64| reports.iter().position(|r| r.name == n && r.requested == v);
    assert!(
        pos("MC_ROLL_P", 10.0) < pos("MC_ROLLRATE_D", 0.5),
        "{reports:?}"
    );
    assert!(
        pos("MC_PITCH_P", 10.0) < pos("MC_PITCHRATE_D", 0.5),
        "{reports:?}"
    );
    assert!(pos("MC_ROLLRATE_D", 0.5).is_some());
    assert_eq!(
        v.attitude_gains(),
        Some(wire_image(&soft)),
        "on the target, not a mix"
    );
}
