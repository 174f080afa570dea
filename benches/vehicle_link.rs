//! Lockstep control-tick round trips per second: MAVLink over UDP loopback vs in-process.
//!
//! UDP twice: `udp` as shipped (both ends spin-poll a fast peer before blocking,
//! `qp_wire::spin::SpinRecv`), and `udp_blocking` with the spin off on both ends (every
//! hand-over a blocking `recv` and a wake-up), so their ratio is the spin's gain.
//!
//! One tick = `next_state` + a trivial hover controller + `send_target`, i.e. the SITL sends the
//! tick's state datagram, the autopilot answers with `SET_ATTITUDE_TARGET`, the SITL simulates
//! 10 ms (10 physics steps, 5 attitude-controller steps) — everything but the autopilot's real
//! position controller. At 100 Hz, `ticks/s ÷ 100` is the real-time factor.
//!
//! Besides the criterion groups, a plain timed run of the three back to back prints the ticks/s
//! and their ratios in the same run (`cargo bench --bench vehicle_link -- --noplot`).

use criterion::{Criterion, Throughput};
use nalgebra::{UnitQuaternion, Vector3};
use qp_sitl::link::{spawn_sitl, SitlConfig, SitlHandle};
use qp_sitl::params::VehicleParams;
use qp_wire::affinity;
use qp_wire::{AttitudeTarget, Newtons, VehicleState};
use quadpilot::vehicle::in_process::InProcessVehicle;
use quadpilot::vehicle::udp::{UdpVehicle, UdpVehicleConfig};
use quadpilot::vehicle::VehicleLink;
use std::hint::black_box;
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn params() -> VehicleParams {
    let mut p = VehicleParams::preset("crazyflie").unwrap();
    // Hover forever, however many iterations criterion asks for.
    p.battery.enabled = false;
    p
}

fn config(spin: bool) -> SitlConfig {
    let mut cfg = SitlConfig::new(params(), VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0)));
    cfg.bind = "127.0.0.1:0".parse().unwrap();
    cfg.start_in_air = true;
    cfg.ground_height = Some(0.0);
    if !spin {
        cfg.lockstep_spin = Duration::ZERO;
    }
    cfg
}

fn hover(p: &VehicleParams, s: &VehicleState) -> AttitudeTarget {
    let e = Vector3::new(0.0, 0.0, 1.0) - s.position;
    let a = 4.0 * e - 3.0 * s.velocity;
    let f = p.mass * (a + Vector3::new(0.0, 0.0, 9.81));
    AttitudeTarget {
        attitude: Some(
            UnitQuaternion::rotation_between(&Vector3::z(), &f.normalize())
                .unwrap_or_else(UnitQuaternion::identity),
        ),
        body_rates: None,
        thrust: p.normalised_from_thrust(Newtons(f.dot(&(s.attitude * Vector3::z())))),
    }
}

fn tick(v: &mut dyn VehicleLink, p: &VehicleParams) {
    let s = v.next_state().unwrap();
    v.send_target(&hover(p, &s), s.time).unwrap();
    black_box(s);
}

/// A SITL and a vehicle on loopback; `spin`: as shipped, else both ends always block.
/// CPUs for the pinned variant: (autopilot, SITL), if at least two are allowed.
fn two_cpus() -> Option<(usize, usize)> {
    let c = affinity::allowed_cpus();
    (c.len() >= 2).then(|| (c[0], c[1]))
}

/// A lockstep flight with both ends pinned, as `quadpilot fly --pin-cpus` flies it: the SITL
/// on one CPU, the autopilot end on a thread of its own on the other (nothing is ever pinned
/// back, so the bench thread itself stays unpinned). [`PinnedLink::run`] flies `n` ticks there
/// and returns their wall time.
struct PinnedLink {
    jobs: mpsc::Sender<u64>,
    done: mpsc::Receiver<Duration>,
    flyer: Option<std::thread::JoinHandle<()>>,
    sitl: Option<SitlHandle>,
}

impl PinnedLink {
    /// `None` with fewer than two CPUs.
    fn start() -> Option<PinnedLink> {
        let (me, sitl_cpu) = two_cpus()?;
        let mut cfg = config(true);
        cfg.pin_cpu = Some(sitl_cpu);
        let sitl = spawn_sitl(cfg).unwrap();
        let addr = sitl.local_addr();
        let (jobs, rx) = mpsc::channel::<u64>();
        let (tx, done) = mpsc::channel();
        let flyer = std::thread::spawn(move || {
            affinity::pin_current_thread(me);
            let p = params();
            let mut v = UdpVehicle::connect(addr, UdpVehicleConfig::default()).unwrap();
            for n in rx {
                let t0 = Instant::now();
                for _ in 0..n {
                    tick(&mut v, &p);
                }
                tx.send(t0.elapsed()).unwrap();
            }
        });
        Some(PinnedLink {
            jobs,
            done,
            flyer: Some(flyer),
            sitl: Some(sitl),
        })
    }

    fn run(&self, n: u64) -> Duration {
        self.jobs.send(n).unwrap();
        self.done.recv().unwrap()
    }

    fn stop(mut self) {
        let (jobs, _) = mpsc::channel();
        drop(std::mem::replace(&mut self.jobs, jobs));
        self.flyer.take().unwrap().join().unwrap();
        self.sitl.take().unwrap().stop().unwrap();
    }
}

fn udp(spin: bool) -> (SitlHandle, UdpVehicle) {
    let sitl = spawn_sitl(config(spin)).unwrap();
    let mut vc = UdpVehicleConfig::default();
    if !spin {
        vc.lockstep_spin = Duration::ZERO;
    }
    let v = UdpVehicle::connect(sitl.local_addr(), vc).unwrap();
    (sitl, v)
}

fn in_process() -> InProcessVehicle {
    InProcessVehicle::from_config(&config(true)).unwrap()
}

fn ticks_per_second(v: &mut dyn VehicleLink, p: &VehicleParams, dur: Duration) -> f64 {
    for _ in 0..500 {
        tick(v, p);
    }
    let t0 = Instant::now();
    let mut n = 0u64;
    while t0.elapsed() < dur {
        for _ in 0..100 {
            tick(v, p);
        }
        n += 100;
    }
    n as f64 / t0.elapsed().as_secs_f64()
}

/// [`ticks_per_second`] for the pinned link: the same warm-up and blocks of 100 ticks.
fn pinned_ticks_per_second(link: &PinnedLink, dur: Duration) -> f64 {
    link.run(500);
    let (mut n, mut t) = (0u64, Duration::ZERO);
    while t < dur {
        t += link.run(100);
        n += 100;
    }
    n as f64 / t.as_secs_f64()
}

fn bench(c: &mut Criterion) {
    let p = params();
    let mut g = c.benchmark_group("lockstep_tick");
    g.throughput(Throughput::Elements(1));
    for (name, spin) in [("udp", true), ("udp_blocking", false)] {
        let (sitl, mut v) = udp(spin);
        g.bench_function(name, |b| b.iter(|| tick(&mut v, &p)));
        drop(v);
        sitl.stop().unwrap();
    }
    if let Some(link) = PinnedLink::start() {
        g.bench_function("udp_pinned", |b| b.iter_custom(|n| link.run(n)));
        link.stop();
    }
    {
        let mut v = in_process();
        g.bench_function("in_process", |b| b.iter(|| tick(&mut v, &p)));
    }
    g.finish();
}

fn udp_ticks_per_second(spin: bool, p: &VehicleParams, dur: Duration) -> f64 {
    let (sitl, mut v) = udp(spin);
    let tps = ticks_per_second(&mut v, p, dur);
    drop(v);
    sitl.stop().unwrap();
    tps
}

fn ratio() {
    let p = params();
    let dur = Duration::from_secs(3);
    let line = |name: &str, tps: f64| {
        format!(
            "{name} {tps:.0} ({:.0}x real time at 100 Hz, {:.1} us/tick)",
            tps / 100.0,
            1e6 / tps
        )
    };
    // Alternate the UDP variants so that load changes on the machine hit them alike.
    let (mut spin, mut block, mut pin) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..3 {
        spin.push(udp_ticks_per_second(true, &p, dur / 3));
        block.push(udp_ticks_per_second(false, &p, dur / 3));
        if let Some(link) = PinnedLink::start() {
            pin.push(pinned_ticks_per_second(&link, dur / 3));
            link.stop();
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (spin, block, pin) = (mean(&spin), mean(&block), mean(&pin));
    if pin > 0.0 {
        println!(
            "lockstep control ticks/s, both threads pinned to two CPUs: {}; pinned/unpinned = \
             {:.2}",
            line("UDP pinned", pin),
            pin / spin
        );
    }
    let mut v = in_process();
    let inproc = ticks_per_second(&mut v, &p, dur);
    println!(
        "lockstep control ticks/s: {}; {}; {}; UDP spin/blocking = {:.2}, in-process/UDP = {:.2}",
        line("UDP", spin),
        line("UDP blocking", block),
        line("in-process", inproc),
        spin / block,
        inproc / spin
    );
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
    c.final_summary();
    ratio();
}
