//! The live view: a Foxglove WebSocket server (`fly --view`, `serve --view`; Foxglove's "Open
//! connection → Foxglove WebSocket" at `ws://127.0.0.1:8765`) with the topics of
//! [`super`], fed from outside the control loop.
//!
//! Never in the way: the flight loop hands each tick to [`FlightFeed`] with a `try_send` into a
//! bounded queue ([`FEED_QUEUE`] ticks; full: the tick is dropped and counted), and a thread of
//! its own drains it at its own pace ([`LIVE_PERIOD`] while watched, [`IDLE_PERIOD`] not: the
//! loop never wakes it) and builds and logs the messages. `serve` is read from the commander's telemetry
//! snapshot by a thread of its own, as the GCS streams read it. The SDK queues each client's
//! messages in a bounded queue of its own and drops the oldest when a client is slow (a
//! client that never reads stays connected, dropping; at the end it is waited for at most
//! [`STOP_WAIT`]). With no client connected, no pose, setpoint or
//! telemetry message is even built (the scene and track are kept for a client that comes).
//! [`Latch`] replays the latest map, plan, model and track to each client as it subscribes, so
//! a late client sees the whole scene.

use super::{
    arm_length, nanos, FenceView, Latch, MapView, Plan, Sample, Topics, TruthView, VehicleView,
};
use crate::flight::scene::SceneChange;
use crate::flight::{Prepared, Tick, TickObserver};
use crate::mission::Mission;
use anyhow::Context as _;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use nalgebra::Vector3;
use qp_sitl::params::VehicleParams;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Where `--view` serves when no address is given.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// Ticks the flight loop may queue for the view thread before it drops them (per vehicle; the
/// thread drains them every [`LIVE_PERIOD`], or [`IDLE_PERIOD`] with no client, well within).
pub const FEED_QUEUE: usize = 256;
/// How often the view thread sends what the loop queued while a client watches (40 Hz: above
/// the 30 Hz a smooth view needs; every tick's pose and telemetry are sent, the setpoint, a
/// scene of which only the latest drawing shows, once a batch).
pub const LIVE_PERIOD: Duration = Duration::from_millis(25);
/// How often it drains the queue while nobody watches (the track is kept for a client to come).
pub const IDLE_PERIOD: Duration = Duration::from_millis(200);
/// Messages the SDK queues per client before it drops the oldest (4 s of a 100 Hz flight's
/// pose, setpoint and telemetry).
pub const CLIENT_BACKLOG: usize = 1200;
/// How long [`LiveView::stop`] waits for the clients' connections to close.
pub const STOP_WAIT: Duration = Duration::from_secs(1);
/// How often `serve --view` reads the commander's snapshot while a client watches (100 Hz:
/// every state at `--speedup 1`, and far above the 30 Hz a smooth view needs); with nobody
/// watching it reads it every [`IDLE_PERIOD`] (the plan, fence and track are kept for a
/// client that comes), as `fly`'s view thread drains its queue.
pub const SNAPSHOT_PERIOD: Duration = Duration::from_millis(10);

/// Split `HOST:PORT` (port 0: any free port).
pub fn parse_addr(addr: &str) -> anyhow::Result<(String, u16)> {
    let a: std::net::SocketAddr = addr
        .parse()
        .with_context(|| format!("--view {addr:?}: not an IP:PORT address"))?;
    Ok((a.ip().to_string(), a.port()))
}

/// Replays the latched scene to each client as it subscribes.
struct Replay(Arc<Latch>);

impl ServerListener for Replay {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        self.0.replay(channel.id(), client.sink_id());
    }
}

/// A running Foxglove WebSocket server and the context its channels live in.
pub struct LiveView {
    ctx: Arc<Context>,
    latch: Arc<Latch>,
    server: WebSocketServerHandle,
    host: String,
    /// Ends the server's runtime thread.
    runtime_stop: tokio::sync::oneshot::Sender<()>,
}

impl LiveView {
    /// Serve at `addr` (`HOST:PORT`) as `name`.
    ///
    /// The server runs on a single-threaded tokio runtime of its own (thread `qp-view-ws`),
    /// not the SDK's default multi-threaded one: a client's messages are written by one task,
    /// and a second worker only added wakeups (one thread waking another for each message
    /// queued; measured with `cargo bench --bench view_cpu`).
    pub fn start(addr: &str, name: &str) -> anyhow::Result<LiveView> {
        let (host, port) = parse_addr(addr)?;
        let ctx = Context::new();
        let latch = Arc::new(Latch::default());
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .context("--view: a runtime for the server")?;
        let handle = rt.handle().clone();
        let (runtime_stop, stopped) = tokio::sync::oneshot::channel::<()>();
        std::thread::Builder::new()
            .name("qp-view-ws".into())
            .spawn(move || {
                rt.block_on(async {
                    let _ = stopped.await;
                })
            })
            .context("--view: a thread for the server")?;
        // `start` serves on the runtime it runs in: this one.
        let server = handle
            .block_on(
                WebSocketServer::new()
                    .name(name)
                    .bind(host.clone(), port)
                    .context(&ctx)
                    .message_backlog_size(CLIENT_BACKLOG)
                    .listener(Arc::new(Replay(latch.clone())))
                    .start(),
            )
            .with_context(|| format!("--view: cannot serve on {addr}"))?;
        Ok(LiveView {
            ctx,
            latch,
            server,
            host,
            runtime_stop,
        })
    }

    /// The bound port.
    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// The address Foxglove connects to.
    pub fn url(&self) -> String {
        let host = if self.host.contains(':') {
            format!("[{}]", self.host)
        } else {
            self.host.clone()
        };
        format!("ws://{host}:{}", self.port())
    }

    /// The context the view's channels live in (another sink can be added to it).
    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.server.client_count()
    }

    /// Say where to connect (stderr: the line tests wait for).
    pub fn announce(&self) {
        eprintln!(
            "Foxglove view on {} (Open connection → Foxglove WebSocket)",
            self.url()
        );
    }

    /// The map's channel in this server's context.
    pub fn map(&self) -> MapView {
        MapView::new(&self.ctx, self.latch.clone())
    }

    /// A vehicle's channels under `topics`.
    pub fn vehicle(&self, topics: Topics, vehicle: &VehicleParams) -> VehicleView {
        VehicleView::new(&self.ctx, topics, vehicle, self.latch.clone())
    }

    /// Stop serving (clients are disconnected), waiting at most [`STOP_WAIT`] for them: a
    /// client that never reads keeps its connection's task blocked on a full socket, and must
    /// not keep the command from ending.
    pub fn stop(self) {
        let shutdown = self.server.stop();
        let (tx, rx) = mpsc::channel();
        let waiter = std::thread::Builder::new()
            .name("qp-view-stop".into())
            .spawn(move || {
                shutdown.wait_blocking();
                let _ = tx.send(());
            });
        if waiter.is_ok() && rx.recv_timeout(STOP_WAIT).is_err() {
            tracing::warn!(
                "live view: a client did not disconnect within {STOP_WAIT:?} (not reading?); left behind"
            );
            // The runtime is left running under the waiter (it ends with the process).
            std::mem::forget(self.runtime_stop);
            return;
        }
        let _ = self.runtime_stop.send(());
    }
}

/// The map a flight starts with, as the autopilot knows it (an unknown map: its bounds only).
fn known_map(m: &Mission) -> (crate::world::World, Vec<[f64; 3]>) {
    if m.discovers() {
        let colors = if m.map_known {
            m.colors.clone()
        } else {
            Vec::new()
        };
        (m.known_world(), colors)
    } else {
        (m.world.clone(), m.colors.clone())
    }
}

/// The plan of a prepared mission, before it is flown (the reference sampled every 20 ms).
pub fn plan_of_prepared(prep: &Prepared) -> Plan {
    Plan {
        dense: prep.dense_path.clone(),
        waypoints: prep.waypoints.clone(),
        trajectory: super::sample_trajectory(&prep.trajectory),
        items: Plan::items_of(&prep.mission),
        home: None,
        hold: None,
    }
}

/// What the flight loop hands the view thread. A tick travels inline (the queue's slots are
/// allocated once; boxing it would allocate in the loop every tick).
#[allow(clippy::large_enum_variant)]
enum Feed {
    Tick(Tick),
    /// A replanning flight's learned map or repair.
    Scene(Box<SceneChange>),
    End,
}

/// The live view of a flight flown in this process (`fly --view`, and `fly SWARM.json --view`:
/// every vehicle under its own prefix, one server): the observers the flight loop calls each
/// tick, and the one thread that turns every vehicle's ticks into messages.
pub struct FlightFeed {
    /// (vehicle index, what it handed on); one queue for the whole fleet.
    tx: mpsc::SyncSender<(usize, Feed)>,
    dropped: Arc<AtomicU64>,
    vehicles: usize,
    thread: Option<JoinHandle<()>>,
}

impl FlightFeed {
    /// Log the map, the plan and the model of `prep` on `view` now, and start the thread that
    /// logs each tick the observer hands it.
    pub fn start(view: &LiveView, prep: &Prepared, vehicle: &VehicleParams) -> FlightFeed {
        FlightFeed::start_as(view, Topics::default(), prep, vehicle)
    }

    /// [`FlightFeed::start`] under `topics`.
    pub fn start_as(
        view: &LiveView,
        topics: Topics,
        prep: &Prepared,
        vehicle: &VehicleParams,
    ) -> FlightFeed {
        FlightFeed::start_fleet(view, vec![(topics, prep, None)], vehicle)
    }

    /// A swarm's feed: vehicle i (`preps[i]`, system id i + 1) under
    /// [`Topics::of_vehicle`]`(i + 1)` in its own colour ([`super::fleet_rgb`]); the map once.
    /// [`FlightFeed::observers`] gives each vehicle's observer.
    pub fn start_swarm(view: &LiveView, preps: &[Prepared], vehicle: &VehicleParams) -> FlightFeed {
        let fleet = preps
            .iter()
            .enumerate()
            .map(|(i, p)| (Topics::of_vehicle(i + 1), p, Some(super::fleet_rgb(i))))
            .collect();
        FlightFeed::start_fleet(view, fleet, vehicle)
    }

    fn start_fleet(
        view: &LiveView,
        fleet: Vec<(Topics, &Prepared, Option<[f64; 3]>)>,
        vehicle: &VehicleParams,
    ) -> FlightFeed {
        let ns0 = 0;
        let mut truth = None;
        if let Some((_, prep, _)) = fleet.first() {
            // One map and one truth for the run (a swarm's vehicles share its world).
            let (world, colors) = known_map(&prep.mission);
            view.map().log(&world, &colors, ns0);
            truth = TruthView::of_mission(&view.ctx, view.latch.clone(), &prep.mission);
            if let Some(tv) = &mut truth {
                tv.log_at(0.0, ns0);
            }
        }
        let mut views: Vec<VehicleView> = fleet
            .iter()
            .map(|(topics, prep, color)| {
                let mut v = view.vehicle(topics.clone(), vehicle);
                if let Some(c) = color {
                    v = v.with_color(*c);
                }
                if prep.mission.discovers() {
                    v.discovering();
                }
                v.log_model(arm_length(vehicle), prep.mission.robot_radius, ns0);
                v.log_plan(&plan_of_prepared(prep), ns0);
                v
            })
            .collect();
        let n = views.len();
        let (tx, rx) = mpsc::sync_channel::<(usize, Feed)>(FEED_QUEUE * n.max(1));
        let thread = std::thread::Builder::new()
            .name("qp-view".into())
            .spawn(move || {
                let mut last: Vec<Option<Tick>> = vec![None; n];
                let mut batch: Vec<(usize, Feed)> = Vec::with_capacity(FEED_QUEUE * n.max(1));
                // Each vehicle's last tick in the batch (its setpoint is the one drawn).
                let mut latest: Vec<usize> = vec![0; n];
                'run: loop {
                    // At the view's own pace, never the loop's: a receiver blocked in `recv`
                    // would be woken by every tick's send (a wakeup of this thread, and one of
                    // the server's for each message, every 10 ms).
                    let watched = views.iter().any(|v| v.watched());
                    std::thread::park_timeout(if watched { LIVE_PERIOD } else { IDLE_PERIOD });
                    batch.clear();
                    let mut ended = false;
                    loop {
                        match rx.try_recv() {
                            Ok((_, Feed::End)) | Err(mpsc::TryRecvError::Disconnected) => {
                                ended = true;
                                break;
                            }
                            Ok((i, f)) if i < n => batch.push((i, f)),
                            Ok(_) => {}
                            Err(mpsc::TryRecvError::Empty) => break,
                        }
                    }
                    for (k, (i, f)) in batch.iter().enumerate() {
                        if matches!(f, Feed::Tick(_)) {
                            latest[*i] = k;
                        }
                    }
                    for (k, (i, f)) in batch.drain(..).enumerate() {
                        match f {
                            Feed::Tick(tick) => {
                                if i == 0 {
                                    if let Some(tv) = &mut truth {
                                        tv.log_at(tick.t, nanos(tick.state.time.secs()));
                                    }
                                }
                                views[i].log_sample_drawn(&Sample::of_tick(&tick), latest[i] == k);
                                last[i] = Some(tick);
                            }
                            Feed::Scene(c) => views[i].log_scene(&c),
                            Feed::End => {}
                        }
                    }
                    if ended {
                        break 'run;
                    }
                }
                for (v, t) in views.iter().zip(last) {
                    if let Some(t) = t {
                        v.log_track(t.position(), nanos(t.state.time.secs()));
                    }
                }
            })
            .expect("spawn the view thread");
        FlightFeed {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
            vehicles: n,
            thread: Some(thread),
        }
    }

    /// What the flight loop calls each tick (and at each scene change of a replanning flight):
    /// queue a copy, or drop it if the queue is full. (A swarm's: vehicle 1's.)
    pub fn observer(&self) -> TickObserver {
        self.observer_of(0)
    }

    /// Every vehicle's observer, in order (what a swarm's `FlyConfig`s carry).
    pub fn observers(&self) -> Vec<TickObserver> {
        (0..self.vehicles).map(|i| self.observer_of(i)).collect()
    }

    fn observer_of(&self, i: usize) -> TickObserver {
        let (tx, scene_tx) = (self.tx.clone(), self.tx.clone());
        let (dropped, scene_dropped) = (self.dropped.clone(), self.dropped.clone());
        TickObserver::new(move |tick: &Tick| {
            if tx.try_send((i, Feed::Tick(*tick))).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .with_scene(move |c: &SceneChange| {
            if scene_tx
                .try_send((i, Feed::Scene(Box::new(c.clone()))))
                .is_err()
            {
                scene_dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
    }

    /// Ticks dropped because the view thread fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Log what is queued and the final tracks, then end the thread.
    pub fn finish(mut self) -> u64 {
        let _ = self.tx.send((0, Feed::End));
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
        self.dropped()
    }
}

/// The live view of `serve` (`serve --view`): a thread that reads the commander's telemetry
/// snapshot every [`SNAPSHOT_PERIOD`] while a client watches ([`IDLE_PERIOD`] while none
/// does) and logs each new state, the plan when the mission, home
/// or reference changes hands, and the map once.
pub struct SnapshotFeed {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl SnapshotFeed {
    pub fn start(
        view: &LiveView,
        mission: &Mission,
        vehicle: &VehicleParams,
        handle: crate::commander::CommanderHandle,
    ) -> SnapshotFeed {
        SnapshotFeed::start_fleet(
            view,
            mission,
            vehicle,
            vec![(Topics::default(), None, handle)],
        )
    }

    /// A served swarm's feed: vehicle i (`handles[i]`, system id i + 1) under
    /// [`Topics::of_vehicle`]`(i + 1)` in its own colour ([`super::fleet_rgb`]); the map and
    /// every vehicle's fence on the one fence topic, each its own entity
    /// ([`super::fence_entity`]). One thread reads every vehicle's snapshot.
    pub fn start_swarm(
        view: &LiveView,
        mission: &Mission,
        vehicle: &VehicleParams,
        handles: Vec<crate::commander::CommanderHandle>,
    ) -> SnapshotFeed {
        let fleet = handles
            .into_iter()
            .enumerate()
            .map(|(i, h)| (Topics::of_vehicle(i + 1), Some(super::fleet_rgb(i)), h))
            .collect();
        SnapshotFeed::start_fleet(view, mission, vehicle, fleet)
    }

    fn start_fleet(
        view: &LiveView,
        mission: &Mission,
        vehicle: &VehicleParams,
        fleet: Vec<(Topics, Option<[f64; 3]>, crate::commander::CommanderHandle)>,
    ) -> SnapshotFeed {
        let (world, colors) = known_map(mission);
        view.map().log(&world, &colors, 0);
        let bounds = world.bounds;
        let single = fleet.len() == 1;
        let mut seats: Vec<Seat> = fleet
            .into_iter()
            .map(|(topics, color, handle)| {
                let fence_id = if single {
                    super::FENCE_ENTITY.to_string()
                } else {
                    super::fence_entity(&topics)
                };
                let mut v = view.vehicle(topics, vehicle);
                if let Some(c) = color {
                    v = v.with_color(c);
                }
                v.log_model(arm_length(vehicle), mission.robot_radius, 0);
                Seat {
                    view: v,
                    handle,
                    last_time: None,
                    shown: ShownPlan::default(),
                    fence_id,
                    last_fence: None,
                }
            })
            .collect();
        let fence = FenceView::new(&view.ctx, view.latch.clone());
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("qp-view".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    let mut fence_at = None;
                    for seat in seats.iter_mut() {
                        let snap = seat.handle.snapshot();
                        let Some(state) = snap.state else { continue };
                        let t = state.time.secs();
                        if let Some(plan) = seat.shown.changed(&snap) {
                            seat.view.log_plan(&plan, nanos(t));
                        }
                        // Each vehicle's fence (uploaded to its own system id), on change.
                        if seat
                            .last_fence
                            .as_ref()
                            .is_none_or(|f| !Arc::ptr_eq(f, &snap.fence))
                        {
                            seat.last_fence = Some(snap.fence.clone());
                            fence_at = Some(nanos(t));
                        }
                        if seat.last_time != Some(state.time.micros()) {
                            seat.last_time = Some(state.time.micros());
                            seat.view.log_sample(&Sample {
                                time: t,
                                state,
                                reference: snap.reference,
                                thrust: snap.thrust_n,
                                saturated: snap.saturated,
                                battery: snap.battery,
                                armed: snap.armed,
                                mode: mode_name(snap.mode),
                            });
                        }
                    }
                    if let Some(ns) = fence_at {
                        let all: Vec<(String, &crate::fence::Fence)> = seats
                            .iter()
                            .filter_map(|s| Some((s.fence_id.clone(), s.last_fence.as_deref()?)))
                            .collect();
                        fence.log(&all, &bounds, ns);
                    }
                    // Nobody watching: no pose, setpoint or telemetry is built, and the thread
                    // wakes only to keep the plan, fence and track for a client that comes.
                    let watched = seats.iter().any(|s| s.view.watched());
                    std::thread::park_timeout(if watched {
                        SNAPSHOT_PERIOD
                    } else {
                        IDLE_PERIOD
                    });
                }
            })
            .expect("spawn the view thread");
        SnapshotFeed {
            stop,
            thread: Some(thread),
        }
    }

    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

impl Drop for SnapshotFeed {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }
}

/// One vehicle of a [`SnapshotFeed`]: its view, its commander, and what was shown of it.
struct Seat {
    view: VehicleView,
    handle: crate::commander::CommanderHandle,
    last_time: Option<u64>,
    shown: ShownPlan,
    /// Its entity on the fence topic, and the fence last shown there.
    fence_id: String,
    last_fence: Option<Arc<crate::fence::Fence>>,
}

fn mode_name(m: crate::commander::FlightMode) -> &'static str {
    use crate::commander::FlightMode as M;
    match m {
        M::Takeoff => "takeoff",
        M::Mission => "mission",
        M::Loiter => "loiter",
        M::Land => "land",
        M::Rtl => "rtl",
        M::Offboard => "offboard",
    }
}

/// The plan `serve` shows: home, the onboard mission's positioned items, and the stage flown
/// now (its A* path, pruned waypoints and trajectory), rebuilt only when one of them changes.
#[derive(Default)]
struct ShownPlan {
    stage: Option<Arc<crate::commander::StagePlan>>,
    items: Vec<(String, Vector3<f64>)>,
    home: Option<Vector3<f64>>,
    shown: bool,
}

impl ShownPlan {
    /// The plan to log, if the snapshot's differs from the one shown.
    fn changed(&mut self, s: &crate::commander::Snapshot) -> Option<Plan> {
        let items = mission_items(s);
        let same_stage = match (&self.stage, &s.plan) {
            (Some(a), Some(b)) => Arc::ptr_eq(a, b),
            (None, None) => true,
            _ => false,
        };
        if self.shown && same_stage && self.items == items && self.home == Some(s.home) {
            return None;
        }
        self.shown = true;
        self.stage = s.plan.clone();
        self.items = items.clone();
        self.home = Some(s.home);
        let (dense, waypoints, trajectory) = match &s.plan {
            Some(p) => (
                p.dense.clone(),
                p.waypoints.clone(),
                super::sample_trajectory(&p.trajectory),
            ),
            None => Default::default(),
        };
        Some(Plan {
            dense,
            waypoints,
            trajectory,
            items,
            home: Some(s.home),
            hold: None,
        })
    }
}

/// The onboard mission's positioned items, labelled by sequence number.
fn mission_items(s: &crate::commander::Snapshot) -> Vec<(String, Vector3<f64>)> {
    use crate::commander::NavItem;
    s.mission
        .iter()
        .filter_map(|st| {
            let p: Option<Vector3<f64>> = match &st.item {
                NavItem::Waypoint { pos, .. } => Some(*pos),
                NavItem::Loiter { pos, .. } => *pos,
                _ => None,
            };
            p.map(|p| (format!("item {}", st.seq), p))
        })
        .collect()
}
