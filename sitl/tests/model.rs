//! Closed-loop tests of the SITL vehicle model through the public `Sim` API: hover, attitude
//! step response (the tuned figures live here), rate mode, saturation, watchdog, ground contact,
//! battery, and that stepping does not allocate.

use nalgebra::{UnitQuaternion, Vector3};
use qp_sitl::dynamics::level;
use qp_sitl::params::{RotorLayout, VehicleParams};
use qp_sitl::sim::{Sim, Watchdog, PHYSICS_DT};
use qp_wire::state::{AttitudeTarget, VehicleState};
use qp_wire::units::NormThrust;
use qp_wire::units::GRAVITY;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

fn preset(name: &str) -> VehicleParams {
    VehicleParams::preset(name).unwrap()
}

fn airborne(p: VehicleParams, z: f64) -> Sim {
    let mut sim = Sim::new(p, VehicleState::at_rest(Vector3::new(0.0, 0.0, z)));
    sim.arm_in_air();
    sim
}

/// Hold `target`, re-sent at 100 Hz like the offboard loop, for `seconds`.
fn hold(sim: &mut Sim, target: AttitudeTarget, seconds: f64) {
    let n = (seconds / PHYSICS_DT).round() as usize;
    for k in 0..n {
        if k % 10 == 0 {
            sim.set_target(target);
        }
        sim.step();
    }
}

#[test]
fn both_layouts_hover_in_place_on_hover_thrust() {
    let mut cases = Vec::new();
    for layout in [RotorLayout::Plus, RotorLayout::X] {
        let mut p = preset("flightsim");
        p.layout = layout;
        cases.push(p);
    }
    let mut cf = preset("crazyflie");
    cf.battery.enabled = false; // the hover thrust is the fresh-battery figure
    cases.push(cf);
    for p in cases {
        let w_hover = p.hover_rotor_speed();
        let u = p.hover_thrust();
        let mut sim = airborne(p.clone(), 1.0);
        hold(&mut sim, AttitudeTarget::level(0.0, u), 5.0);
        let s = sim.state();
        let drift = (s.position - Vector3::new(0.0, 0.0, 1.0)).norm();
        assert!(drift < 1e-6, "{:?}: drift {drift} m", p.layout);
        assert!(s.velocity.norm() < 1e-6);
        for w in s.rotor_speeds {
            assert!(
                (w - w_hover).abs() < 1e-6 * w_hover,
                "{:?}: {w} vs {w_hover}",
                p.layout
            );
        }
        assert!((sim.thrust().0 - p.mass * GRAVITY).abs() < 1e-9);
        let imu = sim.imu();
        assert!((imu.accel_body - Vector3::new(0.0, 0.0, GRAVITY)).norm() < 1e-6);
        assert!(!sim.saturated());
        assert_eq!(sim.watchdog(), Watchdog::Nominal);
    }
}

#[test]
fn free_fall_through_the_sim() {
    let mut sim = Sim::new(
        preset("flightsim"),
        VehicleState::at_rest(Vector3::new(0.0, 0.0, 20.0)),
    );
    sim.run_for(1.5);
    let t = sim.time().secs();
    assert!((t - 1.5).abs() < 1e-12);
    let z = sim.state().position.z;
    assert!((z - (20.0 - 0.5 * GRAVITY * t * t)).abs() < 1e-9, "{z}");
    assert!(
        sim.imu().accel_body.norm() < 1e-12,
        "free fall reads zero specific force"
    );
}

struct StepResponse {
    /// Last time the error exceeded 5 % / 2 % of the step, s.
    settle5: f64,
    settle2: f64,
    /// Largest excursion past the target along the step axis, % of the step.
    overshoot_pct: f64,
    final_error_deg: f64,
}

/// Start level at hover and command `angle` about body axis `axis` (0 roll, 1 pitch, 2 yaw).
fn attitude_step(p: &VehicleParams, axis: usize, angle: f64) -> StepResponse {
    let mut sim = airborne(p.clone(), 10.0);
    let mut e = [0.0; 3];
    e[axis] = angle;
    let qd = UnitQuaternion::from_euler_angles(e[0], e[1], e[2]);
    let target = AttitudeTarget {
        attitude: Some(qd),
        body_rates: None,
        thrust: p.hover_thrust(),
    };
    let mut r = StepResponse {
        settle5: 0.0,
        settle2: 0.0,
        overshoot_pct: 0.0,
        final_error_deg: 0.0,
    };
    for k in 0..1500 {
        if k % 10 == 0 {
            sim.set_target(target);
        }
        sim.step();
        let q = sim.state().attitude;
        let err = q.angle_to(&qd);
        let past = (qd.inverse() * q).scaled_axis()[axis] * angle.signum();
        r.overshoot_pct = r.overshoot_pct.max(100.0 * past / angle.abs());
        let t = (k + 1) as f64 * PHYSICS_DT;
        if err > 0.05 * angle.abs() {
            r.settle5 = t;
        }
        if err > 0.02 * angle.abs() {
            r.settle2 = t;
        }
        r.final_error_deg = err.to_degrees();
    }
    r
}

/// The tuned figures (measured, 30° steps, from hover):
///
/// | preset    | axis       | 5 % settle | 2 % settle | overshoot |
/// |-----------|------------|-----------:|-----------:|----------:|
/// | crazyflie | roll/pitch | 0.214 s    | 0.254 s    | 0 %       |
/// | crazyflie | yaw        | 0.448 s    | 0.530 s    | 0 %       |
/// | flightsim | roll/pitch | 0.159 s    | 0.197 s    | 0 %       |
/// | flightsim | yaw        | 0.348 s    | 0.422 s    | 0 %       |
///
/// (crazyflie: τ = 60 ms motor lag; yaw is authority-limited — k_drag/k_thrust is 3.4 mm
/// against a 32.5 mm lever — and saturates, by design behind roll/pitch.)
#[test]
fn attitude_step_response_is_fast_and_well_damped() {
    let cases = [
        ("crazyflie", 0, 0.27, 0.5),
        ("crazyflie", 1, 0.27, 0.5),
        ("crazyflie", 2, 0.60, 0.5),
        ("flightsim", 0, 0.22, 0.5),
        ("flightsim", 1, 0.22, 0.5),
        ("flightsim", 2, 0.47, 0.5),
    ];
    for (name, axis, max_settle2, max_overshoot) in cases {
        for sign in [1.0, -1.0] {
            let r = attitude_step(&preset(name), axis, sign * 30f64.to_radians());
            eprintln!(
                "{name} axis {axis} {sign:+}: settle 5% {:.3} s, 2% {:.3} s, overshoot {:.2} %",
                r.settle5, r.settle2, r.overshoot_pct
            );
            assert!(
                r.settle2 <= max_settle2,
                "{name} axis {axis}: {:.3}",
                r.settle2
            );
            assert!(r.settle5 < r.settle2 || r.settle2 == 0.0);
            assert!(r.overshoot_pct <= max_overshoot, "{name} axis {axis}");
            assert!(r.final_error_deg < 0.01, "{name} axis {axis}");
        }
    }
}

#[test]
fn recovers_from_a_30_degree_tilt() {
    for name in VehicleParams::PRESETS {
        let p = preset(name);
        let mut sim = airborne(p.clone(), 10.0);
        let mut s = sim.state();
        // 30° about a horizontal diagonal, tumbling a little.
        let axis = nalgebra::Unit::new_normalize(Vector3::new(1.0, -0.7, 0.0));
        s.attitude = UnitQuaternion::from_axis_angle(&axis, 30f64.to_radians());
        s.body_rates = Vector3::new(0.5, 0.3, -0.2);
        sim.set_state(s);
        let target = AttitudeTarget::level(0.0, p.hover_thrust());
        let mut max_tilt: f64 = 0.0;
        let mut t_in = None;
        for k in 0..1000 {
            if k % 10 == 0 {
                sim.set_target(target);
            }
            sim.step();
            let up = sim.state().attitude * Vector3::z();
            let tilt = up.z.clamp(-1.0, 1.0).acos().to_degrees();
            max_tilt = max_tilt.max(tilt);
            if tilt > 0.6 {
                t_in = None;
            } else if t_in.is_none() {
                t_in = Some(k as f64 * PHYSICS_DT);
            }
        }
        let t_in = t_in.expect("levelled");
        eprintln!("{name}: max tilt {max_tilt:.1}°, within 0.6° after {t_in:.3} s");
        assert!(t_in < 0.35, "{name}: {t_in}");
        assert!(max_tilt < 32.0, "{name}: {max_tilt}");
        assert!(sim.state().attitude.angle_to(&level(&sim.state().attitude)) < 1e-4);
    }
}

#[test]
fn holds_a_commanded_attitude() {
    for name in VehicleParams::PRESETS {
        let mut p = preset(name);
        // Drag and battery sag would change the vertical balance this test checks.
        p.linear_drag = [0.0; 3];
        p.battery.enabled = false;
        let mut sim = airborne(p.clone(), 10.0);
        let qd = UnitQuaternion::from_euler_angles(0.35, -0.17, 0.8);
        let target = AttitudeTarget {
            attitude: Some(qd),
            body_rates: None,
            thrust: NormThrust(p.hover_thrust().0 / (0.35f64.cos() * 0.17f64.cos())),
        };
        hold(&mut sim, target, 1.0);
        let vz0 = sim.state().velocity.z;
        let mut worst: f64 = 0.0;
        for _ in 0..10 {
            hold(&mut sim, target, 0.1);
            worst = worst.max(sim.state().attitude.angle_to(&qd).to_degrees());
        }
        assert!(worst < 0.01, "{name}: {worst}°");
        // Tilt-compensated thrust: no vertical acceleration once settled (the transient left
        // some vertical speed), and the vehicle accelerates along the tilted thrust axis.
        let v = sim.state().velocity;
        assert!((v.z - vz0).abs() < 0.01, "{name}: vz {vz0} → {}", v.z);
        let lean = qd * Vector3::z();
        assert!(
            v.xy().dot(&lean.xy()) > 0.5,
            "{name}: drifts along the tilt"
        );
    }
}

#[test]
fn rates_only_mode_tracks_a_rate() {
    for name in VehicleParams::PRESETS {
        let p = preset(name);
        let mut sim = airborne(p.clone(), 10.0);
        let wd = Vector3::new(0.0, 0.0, 2.0);
        let target = AttitudeTarget {
            attitude: None,
            body_rates: Some(wd),
            thrust: p.hover_thrust(),
        };
        hold(&mut sim, target, 1.0);
        let err = (sim.state().body_rates - wd).norm();
        assert!(err < 1e-3, "{name}: yaw rate error {err}");
        let yaw_before = qp_sitl::dynamics::heading(&sim.state().attitude);
        hold(&mut sim, target, 0.5);
        let yaw_after = qp_sitl::dynamics::heading(&sim.state().attitude);
        let turned = qp_wire::frames::wrap_pi(yaw_after - yaw_before);
        assert!(
            (turned - 1.0).abs() < 1e-3,
            "{name}: turned {turned} rad in 0.5 s"
        );
        // A roll rate: reaches 95 % of 3 rad/s within 0.15 s.
        let mut sim = airborne(p.clone(), 10.0);
        let wd = Vector3::new(3.0, 0.0, 0.0);
        let target = AttitudeTarget {
            attitude: None,
            body_rates: Some(wd),
            thrust: p.hover_thrust(),
        };
        hold(&mut sim, target, 0.15);
        let wx = sim.state().body_rates.x;
        assert!(wx > 0.95 * 3.0 && wx < 3.1, "{name}: roll rate {wx}");
    }
}

#[test]
fn saturation_keeps_collective_thrust() {
    let p = preset("crazyflie");
    let weight = p.mass * GRAVITY;
    // A yaw-rate demand far past the yaw authority: yaw gives way, collective does not.
    let mut sim = airborne(p.clone(), 10.0);
    let target = AttitudeTarget {
        attitude: None,
        body_rates: Some(Vector3::new(0.0, 0.0, 6.0)),
        thrust: p.hover_thrust(),
    };
    let mut saw = false;
    let mut worst_cmd: f64 = 0.0;
    let mut worst_actual: f64 = 0.0;
    for k in 0..300 {
        if k % 10 == 0 {
            sim.set_target(target);
        }
        // Undo the battery factor (as applied during this step): the mixer's output.
        let f = sim.battery_factor();
        sim.step();
        saw |= sim.saturated();
        let cmd: f64 = sim
            .commanded_rotor_speeds()
            .iter()
            .map(|w| p.k_thrust * (w / f) * (w / f))
            .sum();
        worst_cmd = worst_cmd.max((cmd - weight).abs() / weight);
        worst_actual = worst_actual.max((sim.thrust().0 - weight).abs() / weight);
    }
    assert!(saw, "the yaw demand must saturate the mixer");
    assert!(
        worst_cmd < 1e-9,
        "commanded collective deviated {worst_cmd}"
    );
    // The actual collective dips while the rotors slew (ω² through a lag on ω: the slowing
    // rotors swing further in ω than the speeding ones), as on the real vehicle: measured
    // 9.7 % at worst, costing ~0.16 m/s of sink over 0.3 s for the outer loop to correct.
    eprintln!(
        "actual collective dip during yaw saturation: {:.1} %, vz {:.3} m/s",
        worst_actual * 100.0,
        sim.state().velocity.z
    );
    assert!(worst_actual < 0.12, "{worst_actual}");
    assert!(
        sim.state().velocity.z.abs() < 0.25,
        "{}",
        sim.state().velocity.z
    );
    // Roll demanded together with the saturating yaw is still tracked (roll/pitch first).
    let mut sim = airborne(p.clone(), 10.0);
    let target = AttitudeTarget {
        attitude: None,
        body_rates: Some(Vector3::new(1.0, 0.0, 6.0)),
        thrust: p.hover_thrust(),
    };
    let mut saw = false;
    for k in 0..150 {
        if k % 10 == 0 {
            sim.set_target(target);
        }
        sim.step();
        saw |= sim.saturated();
    }
    assert!(saw);
    let wx = sim.state().body_rates.x;
    assert!((wx - 1.0).abs() < 0.05, "roll rate {wx}");
}

#[test]
fn watchdog_levels_then_lands_and_cuts() {
    for name in VehicleParams::PRESETS {
        let p = preset(name);
        let z0 = 1.5;
        let mut sim = airborne(p.clone(), z0);
        // Last target: tilted 15°, a little climb thrust, then silence.
        let tilted = AttitudeTarget {
            attitude: Some(UnitQuaternion::from_euler_angles(0.26, 0.0, 0.4)),
            body_rates: None,
            thrust: NormThrust(p.hover_thrust().0 * 1.05),
        };
        hold(&mut sim, tilted, 0.5);
        let t_stop = 0.5 - 10.0 * PHYSICS_DT; // the last send
        let mut levelled_at = None;
        let mut landing_at = None;
        let mut cut_at = None;
        let mut max_z: f64 = sim.state().position.z;
        let mut landing_vz = Vec::new();
        for _ in 0..12_000 {
            sim.step();
            let t = sim.time().secs() - t_stop;
            let s = sim.state();
            max_z = max_z.max(s.position.z);
            match sim.watchdog() {
                Watchdog::Nominal => assert!(t < 0.5 + 0.003, "{name}: still nominal at {t}"),
                Watchdog::Levelling => {
                    levelled_at.get_or_insert(t);
                }
                Watchdog::Landing => {
                    landing_at.get_or_insert(t);
                    if t > 3.0 && s.position.z > 0.05 {
                        landing_vz.push(s.velocity.z);
                    }
                }
                Watchdog::Cut => {
                    cut_at.get_or_insert(t);
                }
            }
            if levelled_at.is_some_and(|l| t > l + 0.35) && landing_at.is_none() {
                let tilt = s.attitude.angle_to(&level(&s.attitude)).to_degrees();
                assert!(tilt < 1.0, "{name}: not level while levelling: {tilt}°");
                assert!(s.velocity.z.abs() < 0.2, "{name}: holds height roughly");
            }
        }
        let (l, d, c) = (levelled_at.unwrap(), landing_at.unwrap(), cut_at.unwrap());
        eprintln!(
            "{name}: level at +{l:.3} s, land at +{d:.3} s, cut at +{c:.3} s, max z {max_z:.3}"
        );
        assert!((l - 0.5).abs() < 0.003, "{name}: {l}");
        assert!((d - 2.0).abs() < 0.003, "{name}: {d}");
        assert!(c > d + 2.0 && c < d + 6.0, "{name}: cut at {c}");
        assert!(max_z < z0 + 0.3, "{name}: climbed to {max_z}");
        let mean_vz = landing_vz.iter().sum::<f64>() / landing_vz.len() as f64;
        assert!((mean_vz + 0.5).abs() < 0.05, "{name}: descent {mean_vz}");
        assert!(sim.is_landed());
        assert!(!sim.is_armed());
        assert_eq!(sim.watchdog(), Watchdog::Cut);
        assert!(sim.thrust().0 < 1e-6, "motors spun down");
        // A target now does not re-arm.
        sim.set_target(AttitudeTarget::level(0.0, NormThrust(0.8)));
        sim.run_for(0.5);
        assert!(sim.is_landed() && !sim.is_armed() && sim.watchdog() == Watchdog::Cut);
        sim.arm();
        assert_eq!(sim.watchdog(), Watchdog::Nominal);
        // Arming an armed vehicle changes nothing.
        sim.set_target(AttitudeTarget::level(0.0, NormThrust(0.3)));
        sim.arm();
        assert_eq!(sim.target().thrust, NormThrust(0.3));
    }
}

#[test]
fn a_new_target_returns_the_watchdog_to_nominal() {
    let p = preset("crazyflie");
    let mut sim = airborne(p.clone(), 2.0);
    sim.run_for(0.7);
    assert_eq!(sim.watchdog(), Watchdog::Levelling);
    sim.set_target(AttitudeTarget::level(0.0, p.hover_thrust()));
    assert_eq!(sim.watchdog(), Watchdog::Nominal);
    sim.run_for(2.1);
    assert_eq!(sim.watchdog(), Watchdog::Landing);
    sim.set_target(AttitudeTarget::level(0.0, p.hover_thrust()));
    sim.step();
    assert_eq!(sim.watchdog(), Watchdog::Nominal);
    assert!(sim.is_armed());
}

#[test]
fn armed_on_the_ground_without_targets_never_leaves_it() {
    for name in VehicleParams::PRESETS {
        let mut sim = Sim::new(preset(name), VehicleState::at_rest(Vector3::zeros()));
        sim.arm();
        for _ in 0..3000 {
            sim.step();
            assert_eq!(sim.state().position.z, 0.0, "{name}");
        }
        assert!(
            !sim.is_armed(),
            "{name}: the watchdog cuts a vehicle that never took off"
        );
        assert_eq!(sim.watchdog(), Watchdog::Cut);
    }
}

#[test]
fn a_landed_vehicle_stays_put() {
    for name in VehicleParams::PRESETS {
        let p = preset(name);
        let mut sim = Sim::new(
            p.clone(),
            VehicleState::at_rest(Vector3::new(1.0, 2.0, 0.3)),
        );
        sim.set_ground_height(0.3);
        let start = sim.state().position;
        // Disarmed, then armed with sub-hover thrust and a wind push.
        sim.run_for(1.0);
        sim.arm();
        sim.set_external_force(Vector3::new(0.05, -0.02, 0.0));
        let target = AttitudeTarget::level(0.3, NormThrust(0.8 * p.hover_thrust().0));
        hold(&mut sim, target, 5.0);
        let s = sim.state();
        assert_eq!(s.position, start, "{name}");
        assert_eq!(s.velocity, Vector3::zeros(), "{name}");
        assert!(sim.is_landed());
        assert!(sim.is_armed());
        assert!((sim.imu().accel_body - Vector3::new(0.0, 0.0, GRAVITY)).norm() < 1e-12);
        // Enough thrust: it lifts off.
        hold(&mut sim, AttitudeTarget::level(0.0, NormThrust(0.8)), 0.5);
        assert!(sim.state().position.z > 0.4, "{name}");
        assert!(!sim.is_landed());
    }
}

#[test]
fn a_dropped_vehicle_lands_without_sinking_or_bouncing() {
    let mut sim = Sim::new(
        preset("crazyflie"),
        VehicleState::at_rest(Vector3::new(0.0, 0.0, 0.4)),
    );
    let mut landed_at = None;
    for k in 0..2000 {
        sim.step();
        let z = sim.state().position.z;
        assert!(z >= 0.0, "sank to {z}");
        if landed_at.is_none() && sim.is_landed() {
            landed_at = Some(k);
        }
        if landed_at.is_some() {
            assert_eq!(z, 0.0, "bounced");
        }
    }
    assert!(landed_at.is_some());
}

#[test]
fn disarm_spins_the_rotors_down_through_the_lag() {
    let p = preset("crazyflie");
    let mut sim = airborne(p.clone(), 50.0);
    sim.step();
    let w0 = sim.state().rotor_speeds[0];
    sim.disarm();
    assert_eq!(sim.commanded_rotor_speeds(), [0.0; 4]);
    sim.run_for(0.06);
    let w = sim.state().rotor_speeds[0];
    assert!((w / w0 - (-1.0f64).exp()).abs() < 1e-3, "{}", w / w0);
    sim.run_for(1.0);
    assert!(sim.thrust().0 < 1e-6 * p.max_thrust().0);
}

#[test]
fn non_finite_targets_are_ignored() {
    let p = preset("crazyflie");
    let mut sim = airborne(p.clone(), 5.0);
    let good = sim.target();
    for bad in [
        AttitudeTarget::level(0.0, NormThrust(f64::NAN)),
        AttitudeTarget::level(0.0, NormThrust(f64::INFINITY)),
        AttitudeTarget {
            attitude: None,
            body_rates: Some(Vector3::new(f64::NAN, 0.0, 0.0)),
            thrust: NormThrust(0.5),
        },
        AttitudeTarget {
            attitude: Some(UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                f64::NAN,
                0.0,
                0.0,
                0.0,
            ))),
            body_rates: None,
            thrust: NormThrust(0.5),
        },
    ] {
        sim.set_target(bad);
    }
    assert_eq!(sim.rejected_targets(), 4);
    assert_eq!(sim.target(), good);
    // Out-of-range thrust is clamped, not rejected.
    sim.set_target(AttitudeTarget::level(0.0, NormThrust(3.0)));
    assert_eq!(sim.target().thrust, NormThrust(1.0));
    // Ignored targets do not feed the watchdog.
    let mut sim = airborne(p, 5.0);
    for _ in 0..700 {
        sim.set_target(AttitudeTarget::level(0.0, NormThrust(f64::NAN)));
        sim.step();
    }
    assert_eq!(sim.watchdog(), Watchdog::Levelling);
}

#[test]
fn battery_sags_mildly_in_the_crazyflie_preset() {
    let p = preset("crazyflie");
    let mut sim = airborne(p.clone(), 50.0);
    assert_eq!(sim.battery_factor(), 1.0);
    hold(&mut sim, AttitudeTarget::level(0.0, p.hover_thrust()), 30.0);
    let f = sim.battery_factor();
    // ≈ 1 − 0.08 · 30 / 420 at hover load.
    assert!(f < 0.997 && f > 0.992, "{f}");
    assert!(sim.battery_voltage() < 4.2 && sim.battery_remaining() < 1.0);
    // Sagging thrust for the same command: the vehicle sinks without an outer loop.
    assert!(sim.state().velocity.z < -0.05);
    let mut fs = airborne(preset("flightsim"), 50.0);
    fs.run_for(5.0);
    assert_eq!(fs.battery_factor(), 1.0);
}

#[test]
fn the_floor_defaults_to_zero_or_below_the_start() {
    let sim = Sim::new(
        preset("crazyflie"),
        VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0)),
    );
    assert_eq!(sim.ground_height(), 0.0);
    let sim = Sim::new(
        preset("crazyflie"),
        VehicleState::at_rest(Vector3::new(0.0, 0.0, -2.0)),
    );
    assert_eq!(sim.ground_height(), -2.0);
}

/// Stepping's cost is measured by the benches (`benches/sim.rs`, group `sim_hover`: one step
/// and one 10 ms tick against a bare RK4 step in the same run; `benches/vehicle_link.rs`,
/// group `in_process`: a tick of the whole in-process harness), never by a timed test. What is checked here is the structure that keeps a step cheap: fixed-size state and
/// arithmetic, no heap traffic — through hover, the watchdog's levelling and landing, touchdown
/// and the cut.
#[test]
fn stepping_does_not_allocate() {
    let p = preset("crazyflie");
    let mut sim = airborne(p.clone(), 1.0);
    let target = AttitudeTarget::level(0.0, p.hover_thrust());
    let before = allocations();
    hold(&mut sim, target, 1.0);
    // The offboard loop goes silent: level, land, cut.
    sim.run_for(8.0);
    let allocated = allocations() - before;
    // The steps really ran, through every watchdog stage.
    assert!((sim.time().0 - 9.0).abs() < 1e-9, "{:?}", sim.time());
    assert_eq!(sim.watchdog(), Watchdog::Cut);
    assert!(sim.is_landed() && !sim.is_armed());
    assert_eq!(allocated, 0, "heap allocations in 9000 steps");
}

/// Heap allocations made by this thread so far (`CountingAlloc`).
fn allocations() -> u64 {
    ALLOCATIONS.with(|n| n.get())
}

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting allocations per thread (each test runs on its own thread, so
/// a count is not disturbed by tests running alongside).
struct CountingAlloc;

#[global_allocator]
static COUNTING_ALLOC: CountingAlloc = CountingAlloc;

fn count_allocation() {
    // `try_with`: never panic in the allocator, e.g. while the thread is being torn down.
    let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
}

// SAFETY: every call is forwarded unchanged to `System`, which upholds the `GlobalAlloc`
// contract; the counter is a const-initialised thread-local `Cell` (no allocation, no destructor).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        System.alloc(layout)
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        System.alloc_zeroed(layout)
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_allocation();
        System.realloc(ptr, layout, new_size)
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}
