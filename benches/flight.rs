//! Whole flights: simulated seconds per wall second on the maze, in process and over MAVLink UDP
//! in lockstep, measured in the same run so the report is a ratio (and a real-time factor).
//!
//! `cargo bench --bench flight` prints, besides criterion's timings, the real-time factor of each
//! path and the UDP/in-process ratio.

use criterion::{criterion_group, criterion_main, Criterion};
use quadpilot::app::orchestrate::sitl_config_for;
use quadpilot::app::SimArgs;
use quadpilot::flight::{self, FlyConfig, Prepared};
use quadpilot::mission;
use quadpilot::vehicle_link::{InProcessVehicle, UdpVehicle, UdpVehicleConfig};
use std::path::Path;
use std::time::Instant;

fn prepared() -> (Prepared, FlyConfig) {
    let m =
        mission::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/maze.json")).unwrap();
    let cfg = FlyConfig::default();
    let prep = flight::prepare(&m, &cfg).unwrap();
    (prep, cfg)
}

fn in_process(prep: &Prepared, cfg: &FlyConfig) -> f64 {
    let h = SimArgs::default().harness(cfg.control_period()).unwrap();
    let sc = sitl_config_for(&prep.mission, cfg, h, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let f = flight::fly(prep, &mut v, cfg).unwrap();
    assert_eq!(f.ending, flight::Ending::ReachedGoal);
    f.sim_time_s()
}

fn over_udp(prep: &Prepared, cfg: &FlyConfig) -> f64 {
    let h = SimArgs::default().harness(cfg.control_period()).unwrap();
    let sc = sitl_config_for(&prep.mission, cfg, h, false);
    let handle = qp_sitl::link::spawn_sitl(sc).unwrap();
    let mut v = UdpVehicle::connect(handle.local_addr(), UdpVehicleConfig::default()).unwrap();
    let f = flight::fly(prep, &mut v, cfg).unwrap();
    drop(v);
    handle.stop().unwrap();
    assert_eq!(f.ending, flight::Ending::ReachedGoal);
    f.sim_time_s()
}

fn real_time_factors() {
    let (prep, cfg) = prepared();
    let measure = |f: &dyn Fn() -> f64| {
        let mut best = f64::INFINITY;
        let mut sim = 0.0;
        for _ in 0..5 {
            let t = Instant::now();
            sim = f();
            best = best.min(t.elapsed().as_secs_f64());
        }
        sim / best
    };
    let inproc = measure(&|| in_process(&prep, &cfg));
    let udp = measure(&|| over_udp(&prep, &cfg));
    println!(
        "maze flight, best of 5: in-process {inproc:.0}x real time, UDP lockstep {udp:.0}x real time (UDP/in-process = {:.2})",
        udp / inproc
    );
}

fn benches(c: &mut Criterion) {
    real_time_factors();
    let (prep, cfg) = prepared();
    let mut g = c.benchmark_group("maze_flight");
    g.sample_size(10);
    g.bench_function("in_process", |b| b.iter(|| in_process(&prep, &cfg)));
    g.bench_function("udp_lockstep", |b| b.iter(|| over_udp(&prep, &cfg)));
    g.finish();
    let m = prep.mission.clone();
    c.bench_function("prepare_maze (plan + trajectory)", |b| {
        b.iter(|| flight::prepare(&m, &cfg).unwrap())
    });
}

criterion_group! {
    name = flight;
    config = Criterion::default().without_plots();
    targets = benches
}
criterion_main!(flight);
