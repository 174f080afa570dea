//! SITL physics cost at hover: one `Sim` step (rigid body + motors by RK4 at 1 kHz, the onboard
//! attitude loop and watchdog on every second step) and one 10 ms autopilot tick's worth (a
//! target + 10 steps), against two same-run baselines: the bare RK4 step (`Dynamics::step`,
//! four derivative evaluations, no controller) and the attitude loop alone
//! (`AttitudeController::update`).
//!
//! Group `sim_hover`: `rk4_step`, `attitude_update`, `sim_step`, `tick_10ms`. Throughput is in
//! physics steps (10 for a tick), so `elem/s ÷ 1000` is the real-time factor of the model alone.
//!
//! Besides criterion's timings, a plain timed run of the four, interleaved so that load changes
//! on the machine hit them alike, prints ns per call, the ratios and the real-time factor
//! (`cargo bench --bench sim`). It is skipped when the binary runs as a test
//! (`cargo test --all-targets`, no `--bench` argument).
//!
//! The CrazyFlie preset with the battery model off, as in `benches/vehicle_link.rs`: with it on,
//! hover thrust sags over criterion's millions of steps and the vehicle sinks and lands, and the
//! bench would time the resting branch instead. After each bench the vehicle is checked to be
//! still hovering where it started.

use criterion::{Criterion, Throughput};
use nalgebra::Vector3;
use qp_sitl::attitude::AttitudeController;
use qp_sitl::dynamics::Dynamics;
use qp_sitl::params::VehicleParams;
use qp_sitl::sim::{Sim, Watchdog, ATTITUDE_DT, PHYSICS_DT};
use qp_wire::{AttitudeTarget, VehicleState};
use std::hint::black_box;
use std::time::Instant;

/// Physics steps per 10 ms autopilot tick (100 Hz).
const STEPS_PER_TICK: u32 = 10;
const HOVER_POINT: [f64; 3] = [0.0, 0.0, 1.0];

fn params() -> VehicleParams {
    let mut p = VehicleParams::preset("crazyflie").unwrap();
    p.battery.enabled = false;
    p
}

/// Armed in the air at rest at the hover point, and the level hover-thrust target that holds it.
fn hovering() -> (Sim, AttitudeTarget) {
    let p = params();
    let target = AttitudeTarget::level(0.0, p.hover_thrust());
    let mut sim = Sim::new(p, VehicleState::at_rest(Vector3::from(HOVER_POINT)));
    sim.arm_in_air();
    (sim, target)
}

/// The bench timed hover, not a fall, a landing or the watchdog.
fn assert_hovering(what: &str, s: &VehicleState) {
    let drift = (s.position - Vector3::from(HOVER_POINT)).norm();
    assert!(
        drift < 1e-3 && s.velocity.norm() < 1e-3,
        "{what}: left hover (drift {drift} m, speed {} m/s)",
        s.velocity.norm()
    );
}

fn assert_sim_hovering(what: &str, sim: &Sim) {
    assert_hovering(what, &sim.state());
    assert!(sim.is_armed() && !sim.is_landed(), "{what}: not flying");
    assert_eq!(sim.watchdog(), Watchdog::Nominal, "{what}");
}

/// The four cases, each timing one call per `run()`.
struct Cases {
    sim: Sim,
    target: AttitudeTarget,
    /// Steps since the last target in `sim_step` (a target every `STEPS_PER_TICK` steps, as the
    /// autopilot sends them, so the watchdog stays nominal).
    since_target: u32,
    dynamics: Dynamics,
    body: VehicleState,
    hover_cmd: [f64; 4],
    controller: AttitudeController,
    controller_state: VehicleState,
}

impl Cases {
    fn new() -> Cases {
        let (sim, target) = hovering();
        let p = sim.params().clone();
        Cases {
            dynamics: sim.dynamics().clone(),
            body: sim.state(),
            hover_cmd: [p.hover_rotor_speed(); 4],
            controller: AttitudeController::new(&p, ATTITUDE_DT),
            controller_state: sim.state(),
            sim,
            target,
            since_target: 0,
        }
    }

    fn rk4_step(&mut self) {
        black_box(self.dynamics.step(
            black_box(&mut self.body),
            black_box(&self.hover_cmd),
            PHYSICS_DT,
        ));
    }

    fn attitude_update(&mut self) {
        black_box(self.controller.update(
            black_box(&self.target),
            black_box(&self.controller_state),
            self.dynamics.mixer(),
        ));
    }

    fn sim_step(&mut self) {
        if self.since_target == 0 {
            self.sim.set_target(self.target);
        }
        self.since_target = (self.since_target + 1) % STEPS_PER_TICK;
        black_box(&mut self.sim).step();
    }

    fn tick(&mut self) {
        self.sim.set_target(black_box(self.target));
        for _ in 0..STEPS_PER_TICK {
            black_box(&mut self.sim).step();
        }
    }

    fn check(&self) {
        assert_hovering("rk4_step", &self.body);
        assert_sim_hovering("sim", &self.sim);
    }
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim_hover");
    g.throughput(Throughput::Elements(1));
    let mut k = Cases::new();
    g.bench_function("rk4_step", |b| b.iter(|| k.rk4_step()));
    g.bench_function("attitude_update", |b| b.iter(|| k.attitude_update()));
    g.bench_function("sim_step", |b| b.iter(|| k.sim_step()));
    k.check();
    let mut k = Cases::new();
    g.throughput(Throughput::Elements(STEPS_PER_TICK as u64));
    g.bench_function("tick_10ms", |b| b.iter(|| k.tick()));
    k.check();
    g.finish();
}

/// ns per call of `f`, over `n` calls.
fn ns_per_call(n: u32, mut f: impl FnMut()) -> f64 {
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    t.elapsed().as_secs_f64() * 1e9 / n as f64
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Interleaved rounds; every figure is the median over rounds, a ratio the median of the
/// per-round ratios (both sides timed back to back under the same load).
fn ratios() {
    const ROUNDS: usize = 41;
    const N: u32 = 20_000;
    let mut k = Cases::new();
    let (mut rk4, mut att, mut step, mut tick) = (vec![], vec![], vec![], vec![]);
    for _ in 0..3 {
        // Warm-up, discarded.
        ns_per_call(N, || k.rk4_step());
        ns_per_call(N, || k.sim_step());
    }
    for _ in 0..ROUNDS {
        rk4.push(ns_per_call(N, || k.rk4_step()));
        att.push(ns_per_call(N, || k.attitude_update()));
        step.push(ns_per_call(N, || k.sim_step()));
        tick.push(ns_per_call(N / STEPS_PER_TICK, || k.tick()));
    }
    k.check();
    let per = |a: &[f64], b: &[f64]| median(a.iter().zip(b).map(|(x, y)| x / y).collect());
    let step_over_rk4 = per(&step, &rk4);
    let att_over_rk4 = per(&att, &rk4);
    let tick_over_step = per(&tick, &step);
    let (rk4, att, step, tick) = (median(rk4), median(att), median(step), median(tick));
    println!(
        "SITL at hover, median of {ROUNDS} interleaved rounds: RK4 step {rk4:.0} ns, attitude \
         update {att:.0} ns, Sim step {step:.0} ns ({:.0}x real time at 1 kHz), 10 ms tick \
         {tick:.0} ns ({:.0}x real time); Sim step / RK4 step = {step_over_rk4:.2}, attitude \
         update / RK4 step = {att_over_rk4:.2}, tick / Sim step = {tick_over_step:.2} (10 steps)",
        PHYSICS_DT * 1e9 / step,
        1e7 / tick,
    );
}

fn main() {
    let mut c = Criterion::default().without_plots().configure_from_args();
    bench(&mut c);
    c.final_summary();
    if std::env::args().any(|a| a == "--bench") {
        ratios();
    }
}
