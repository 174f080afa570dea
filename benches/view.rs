//! "Never in the way" (issue 15): what the live view costs a flight, against the flight's own
//! cost, measured in the same run so the report is a ratio.
//!
//! - `maze_flight/*`: the whole lockstep maze flight in process, with no view, with the view's
//!   observer feeding a live server with no client, and with one subscriber on every topic.
//!   The view thread runs beside the loop; the difference is what the loop pays (a `try_send`
//!   per tick).
//! - printed only: what the loop itself pays per tick, the observer's `try_send` of the tick
//!   into the view's queue (batches shorter than the queue, drained between batches).
//! - `view_thread/*`: what the view thread spends per tick turning it into messages
//!   (`VehicleView::log_sample`), with no subscriber (nothing is built) and with one (every
//!   message built, encoded and handed to it). The subscriber is an in-process sink that takes
//!   every message and keeps only a byte count: the SDK's own per-client WebSocket framing and
//!   queueing is not in it.
//!
//! `cargo bench --bench view` prints, besides criterion's timings, the ratios.

use criterion::{criterion_group, criterion_main, Criterion};
use foxglove::{Context, RawChannel, Sink, SinkId};
use quadpilot::app::orchestrate::sitl_config_for;
use quadpilot::app::SimArgs;
use quadpilot::flight::{self, Flight, FlyConfig, Prepared};
use quadpilot::mission;
use quadpilot::vehicle::in_process::InProcessVehicle;
use quadpilot::view::live::{FlightFeed, LiveView};
use quadpilot::view::{Latch, Sample, Topics, VehicleView};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A subscriber to every channel that keeps only the bytes' count.
struct Counting {
    id: SinkId,
    bytes: AtomicU64,
}

impl Sink for Counting {
    fn id(&self) -> SinkId {
        self.id
    }
    fn log(
        &self,
        _channel: &RawChannel,
        msg: &[u8],
        _metadata: &foxglove::Metadata,
    ) -> Result<(), foxglove::FoxgloveError> {
        self.bytes.fetch_add(msg.len() as u64, Ordering::Relaxed);
        Ok(())
    }
}

fn counting() -> Arc<Counting> {
    Arc::new(Counting {
        id: SinkId::next(),
        bytes: AtomicU64::new(0),
    })
}

fn prepared() -> (Prepared, FlyConfig) {
    let m =
        mission::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/maze.json")).unwrap();
    let cfg = FlyConfig::default();
    let prep = flight::prepare(&m, &cfg).unwrap();
    (prep, cfg)
}

fn fly(prep: &Prepared, cfg: &FlyConfig) -> Flight {
    let h = SimArgs::default().harness(cfg.control_period()).unwrap();
    let sc = sitl_config_for(&prep.mission, cfg, h, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let f = flight::fly(prep, &mut v, cfg).unwrap();
    assert_eq!(f.ending, flight::Ending::ReachedGoal);
    f
}

/// The flight with the view's observer on `live` (the feed finished after each flight).
fn fly_viewed(prep: &Prepared, cfg: &FlyConfig, live: &LiveView) -> Flight {
    let feed = FlightFeed::start(live, prep, &cfg.vehicle);
    let mut cfg = cfg.clone();
    cfg.observer = Some(feed.observer());
    let f = fly(prep, &cfg);
    feed.finish();
    f
}

/// Best-of-`n` wall time of `f`.
fn best(n: usize, f: &mut dyn FnMut()) -> Duration {
    (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .min()
        .unwrap()
}

fn benches(c: &mut Criterion) {
    let (prep, cfg) = prepared();
    let ticks = fly(&prep, &cfg).ticks.clone();
    let n = ticks.len();
    let idle = LiveView::start("127.0.0.1:0", "bench").unwrap();
    let watched = LiveView::start("127.0.0.1:0", "bench").unwrap();
    let sink = counting();
    watched.context().add_sink(sink.clone());

    // The same-run ratios first (best of 7 each, interleaved so load drifts hit all three).
    let (mut plain, mut no_client, mut one) = (Duration::MAX, Duration::MAX, Duration::MAX);
    for _ in 0..7 {
        plain = plain.min(best(1, &mut || drop(fly(&prep, &cfg))));
        no_client = no_client.min(best(1, &mut || drop(fly_viewed(&prep, &cfg, &idle))));
        one = one.min(best(1, &mut || drop(fly_viewed(&prep, &cfg, &watched))));
    }
    let vehicle = cfg.vehicle.clone();
    let per_tick = |d: Duration| d.as_secs_f64() / n as f64 * 1e6;
    let build = |with_sink: bool| {
        let ctx = Context::new();
        if with_sink {
            ctx.add_sink(counting());
        }
        let mut v = VehicleView::new(
            &ctx,
            Topics::default(),
            &vehicle,
            Arc::new(Latch::default()),
        );
        let d = best(7, &mut || {
            for t in &ticks {
                v.log_sample(&Sample::of_tick(t));
            }
        });
        per_tick(d)
    };
    let (build0, build1) = (build(false), build(true));
    let tick = per_tick(plain);
    println!(
        "maze flight, {n} ticks, best of 7: {tick:.2} µs/tick without the view; the loop with the \
         view's observer: no client {:.2} µs/tick ({:+.1} %), one subscriber {:.2} µs/tick ({:+.1} %)",
        per_tick(no_client),
        (no_client.as_secs_f64() / plain.as_secs_f64() - 1.0) * 100.0,
        per_tick(one),
        (one.as_secs_f64() / plain.as_secs_f64() - 1.0) * 100.0,
    );
    println!(
        "view thread per tick: no subscriber {build0:.3} µs ({:.2} % of a tick), one subscriber \
         {build1:.2} µs ({:.1} % of a tick); {} bytes to the subscriber over the flights",
        build0 / tick * 100.0,
        build1 / tick * 100.0,
        sink.bytes.load(Ordering::Relaxed)
    );

    // The loop's own share: the observer's try_send, in batches the queue holds, each timed
    // alone, the view thread left 5 ms to drain each (not timed; a batch that overran the
    // queue would time failed sends: the drops are reported). Not a criterion bench: its
    // sleeps would dominate criterion's sampling.
    let feed = FlightFeed::start(&idle, &prep, &cfg.vehicle);
    let obs = feed.observer();
    const BATCH: usize = 200;
    let mut per_call: Vec<f64> = (0..50)
        .map(|_| {
            std::thread::sleep(Duration::from_millis(5));
            let t = Instant::now();
            for tick in ticks.iter().take(BATCH) {
                obs.observe(tick);
            }
            t.elapsed().as_secs_f64() / BATCH as f64 * 1e6
        })
        .collect();
    per_call.sort_by(f64::total_cmp);
    let observe_us = per_call[per_call.len() / 2];
    let dropped = feed.finish();
    println!(
        "the loop's observer (try_send): median {observe_us:.3} µs/tick over 50 batches of \
         {BATCH}, {:.2} % of a tick; {dropped} of {} dropped",
        observe_us / tick * 100.0,
        50 * BATCH
    );

    let mut g = c.benchmark_group("maze_flight");
    g.sample_size(10);
    g.bench_function("no_view", |b| b.iter(|| fly(&prep, &cfg)));
    g.bench_function("view_no_client", |b| {
        b.iter(|| fly_viewed(&prep, &cfg, &idle))
    });
    g.bench_function("view_one_subscriber", |b| {
        b.iter(|| fly_viewed(&prep, &cfg, &watched))
    });
    g.finish();
    let mut g = c.benchmark_group("view_thread");
    for (name, with_sink) in [("no_subscriber", false), ("one_subscriber", true)] {
        let ctx = Context::new();
        if with_sink {
            ctx.add_sink(counting());
        }
        let mut v = VehicleView::new(
            &ctx,
            Topics::default(),
            &vehicle,
            Arc::new(Latch::default()),
        );
        let mut k = 0usize;
        g.bench_function(format!("log_sample_{name}"), |b| {
            b.iter(|| {
                v.log_sample(&Sample::of_tick(&ticks[k % n]));
                k += 1;
            })
        });
    }
    g.finish();
    idle.stop();
    watched.stop();
}

criterion_group! {
    name = view;
    config = Criterion::default().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    targets = benches
}
criterion_main!(view);
