//! The commander's loop on its own thread, and the handle the GCS side holds.
//!
//! [`spawn`] runs one control tick per vehicle state: it serves the queued requests, ticks the
//! [`Commander`], carries out its [`Action`]s on the vehicle link, sends the setpoint, and
//! publishes events and a [`Snapshot`]. This file is the only part of the commander that reads
//! the clock (a [`WallTime`] since the loop started, and the `--speedup` pacing) or touches
//! threads and channels.
//!
//! The thread itself is plain `std`: it blocks on the vehicle link and never awaits. tokio
//! appears only at the hand-over to the async GCS side, as channel types the GCS awaits: each
//! request's reply is a `tokio::sync::oneshot` ([`CommanderHandle::send`] returns its future),
//! and events go out on a `tokio::sync::mpsc` unbounded channel. Sending on either needs no
//! runtime, so the loop runs the same with or without one. Requests come in on a `std` channel,
//! handled in arrival order.
//!
//! Planning never runs on this thread: the commander's [`PlanJob`]s go to one planner thread
//! (`qp-planner`, jobs in order), and their outcomes come back on a channel polled every tick,
//! so the vehicle gets its setpoint every tick however long A* takes. A request whose answer
//! waits for a plan keeps its reply channel here until the commander decides it.

use super::{
    Action, Commander, Event, PlanJob, PlanOutcome, Rejection, Request, Severity, Snapshot,
    WallTime,
};
use crate::vehicle::VehicleLink;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The channel a request's answer goes back on.
type Reply = tokio::sync::oneshot::Sender<Result<(), Rejection>>;

/// A request with the channel its answer goes back on.
pub struct Envelope {
    pub request: Request,
    pub reply: Option<Reply>,
}

/// Work a seat's commander hands off the loop: run on a [`Worker`] thread, its outcome fed back
/// to the seat it came from.
trait SeatJob: Send + 'static {
    type Outcome: Send + 'static;
    fn run(self) -> Self::Outcome;
    /// Jobs of one seat with the same key: one queued behind another supersedes it, which is
    /// then not run (its outcome would be dropped). `None`: every job runs.
    fn key(&self) -> Option<u64> {
        None
    }
}

impl SeatJob for PlanJob {
    type Outcome = PlanOutcome;
    fn run(self) -> PlanOutcome {
        PlanJob::run(self)
    }
    /// A plan with a later one of the same id behind it (the fence changed while it waited)
    /// is skipped, so fence uploads arriving faster than plans finish cannot pile up work.
    fn key(&self) -> Option<u64> {
        Some(self.id())
    }
}

impl SeatJob for super::Repair {
    type Outcome = super::RepairDone;
    fn run(self) -> super::RepairDone {
        super::Repair::run(self)
    }
}

/// One thread (named `name`) that runs every seat's jobs of one kind in order, each tagged with
/// its seat, and the channel their outcomes come back on (polled by the loop every tick).
struct Worker<J: SeatJob> {
    jobs: mpsc::Sender<(usize, J)>,
    outcomes: mpsc::Receiver<(usize, J::Outcome)>,
}

impl<J: SeatJob> Worker<J> {
    fn spawn(name: &str) -> std::io::Result<Worker<J>> {
        let (jobs, job_rx) = mpsc::channel::<(usize, J)>();
        let (out_tx, outcomes) = mpsc::channel();
        std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                while let Ok(first) = job_rx.recv() {
                    // Everything queued meanwhile, so a superseded job is seen as such.
                    let batch: Vec<(usize, J)> =
                        std::iter::once(first).chain(job_rx.try_iter()).collect();
                    let keys: Vec<(usize, Option<u64>)> =
                        batch.iter().map(|(s, j)| (*s, j.key())).collect();
                    for (i, (seat, job)) in batch.into_iter().enumerate() {
                        if keys[i].1.is_some() && keys[i + 1..].contains(&keys[i]) {
                            continue;
                        }
                        if out_tx.send((seat, job.run())).is_err() {
                            return;
                        }
                    }
                }
            })?;
        Ok(Worker { jobs, outcomes })
    }

    /// Queue `job` of `seat`; the job back when the thread is gone.
    fn send(&self, seat: usize, job: J) -> Result<(), J> {
        self.jobs
            .send((seat, job))
            .map_err(|mpsc::SendError((_, job))| job)
    }

    /// The outcomes finished since the last call.
    fn finished(&self) -> mpsc::TryIter<'_, (usize, J::Outcome)> {
        self.outcomes.try_iter()
    }
}

/// The planner thread (`qp-planner`) the loop hands [`PlanJob`]s to, for every seat of the
/// loop, and the replies waiting for a plan.
struct Planner {
    worker: Worker<PlanJob>,
    waiting: HashMap<(usize, u64), Reply>,
}

impl Planner {
    fn spawn() -> std::io::Result<Planner> {
        Ok(Planner {
            worker: Worker::spawn("qp-planner")?,
            waiting: HashMap::new(),
        })
    }

    /// Hand the new jobs of seat `seat`'s commander to the planner thread.
    fn submit(&mut self, seat: usize, commander: &mut Commander) {
        for job in commander.take_plan_jobs() {
            let id = job.id();
            if self.worker.send(seat, job).is_err() {
                self.waiting
                    .remove(&(seat, id))
                    .map(|r| r.send(Err(Rejection::Failed("the planner thread stopped".into()))));
            }
        }
    }

    /// Feed finished plans to their commanders, and send every decided answer.
    fn collect(&mut self, seats: &mut [SeatState]) {
        for (seat, outcome) in self.worker.finished() {
            if let Some(s) = seats.get_mut(seat) {
                s.commander.plan_finished(outcome);
            }
        }
        for (i, s) in seats.iter_mut().enumerate() {
            for (id, result) in s.commander.take_answers() {
                if let Some(reply) = self.waiting.remove(&(i, id)) {
                    let _ = reply.send(result);
                }
            }
        }
    }
}

/// The repair thread (`qp-repair`) the loop hands a discovering stage's in-flight repairs to
/// ([`super::Repair`]: search, prune, fit — tens of milliseconds on the course maze, more than a
/// control period), for every seat of the loop; the stage flies its old trajectory until the
/// outcome is back.
struct Repairer(Worker<super::Repair>);

impl Repairer {
    fn spawn() -> std::io::Result<Repairer> {
        Worker::spawn("qp-repair").map(Repairer)
    }

    /// Hand out the new repairs of seat `seat`'s commander.
    fn submit(&mut self, seat: usize, commander: &mut Commander) {
        for job in commander.take_repair_jobs() {
            if let Err(job) = self.0.send(seat, job) {
                // The thread is gone: repair here rather than never.
                commander.repair_finished(job.run());
            }
        }
    }

    /// Feed finished repairs to their commanders.
    fn collect(&mut self, seats: &mut [SeatState]) {
        for (seat, done) in self.0.finished() {
            if let Some(s) = seats.get_mut(seat) {
                s.commander.repair_finished(done);
            }
        }
    }
}

/// The GCS side's handle on a running commander.
#[derive(Clone)]
pub struct CommanderHandle {
    tx: mpsc::Sender<Envelope>,
    snapshot: Arc<Mutex<Snapshot>>,
    started: Instant,
}

impl CommanderHandle {
    /// Queue a request now (requests are handled in the order queued) and return a future of
    /// its answer.
    pub fn send(
        &self,
        request: Request,
    ) -> impl std::future::Future<Output = Result<(), Rejection>> + Send + 'static {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let queued = self.tx.send(Envelope {
            request,
            reply: Some(tx),
        });
        async move {
            queued.map_err(|_| Rejection::Failed("the commander has stopped".into()))?;
            rx.await
                .unwrap_or_else(|_| Err(Rejection::Failed("the commander has stopped".into())))
        }
    }

    /// Send a request and wait (async) for its answer.
    pub async fn request(&self, request: Request) -> Result<(), Rejection> {
        self.send(request).await
    }

    /// Send a request without waiting for an answer (offboard setpoints).
    pub fn tell(&self, request: Request) {
        let _ = self.tx.send(Envelope {
            request,
            reply: None,
        });
    }

    pub fn snapshot(&self) -> Snapshot {
        self.snapshot.lock().expect("snapshot lock").clone()
    }

    /// Wall time since the commander started (time_boot_ms).
    pub fn uptime(&self) -> Duration {
        self.started.elapsed()
    }
}

/// How the loop paces simulated time against the wall clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Simulated seconds per wall second; `None`: as fast as the vehicle goes (lockstep).
    pub speedup: Option<f64>,
}

/// The loop's thread: stopped (and joined) on [`LoopThread::stop`] or drop.
pub struct LoopThread {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl LoopThread {
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| anyhow::anyhow!("the commander thread panicked"))?,
            None => Ok(()),
        }
    }

    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }
}

impl Drop for LoopThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A running commander thread (one seat).
pub struct CommanderThread {
    pub handle: CommanderHandle,
    pub events: tokio::sync::mpsc::UnboundedReceiver<Event>,
    thread: LoopThread,
}

impl CommanderThread {
    pub fn stop(self) -> anyhow::Result<()> {
        self.thread.stop()
    }

    pub fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }
}

/// What the GCS side holds of one seat of the loop: its handle and its events.
pub struct SeatIo {
    pub handle: CommanderHandle,
    pub events: tokio::sync::mpsc::UnboundedReceiver<Event>,
}

/// One seat of the loop: a commander, its vehicle link, its request channel, its events and
/// its snapshot.
struct SeatState {
    commander: Commander,
    vehicle: Box<dyn VehicleLink + Send>,
    rx: mpsc::Receiver<Envelope>,
    etx: tokio::sync::mpsc::UnboundedSender<Event>,
    snapshot: Arc<Mutex<Snapshot>>,
    link_errors: u32,
}

/// Run `commander` against `vehicle` on a new thread, one control tick per vehicle state, until
/// [`CommanderThread::stop`] (or drop); a vehicle still armed then is disarmed.
pub fn spawn(
    commander: Commander,
    vehicle: Box<dyn VehicleLink + Send>,
    cfg: LoopConfig,
) -> std::io::Result<CommanderThread> {
    let (mut seats, thread) = spawn_seats(vec![(commander, vehicle)], cfg)?;
    let SeatIo { handle, events } = seats.remove(0);
    Ok(CommanderThread {
        handle,
        events,
        thread,
    })
}

/// Run every (commander, vehicle link) seat in one loop on a new thread: each loop step takes
/// one state from every vehicle, in seat order, and ticks its commander, so lockstep vehicles
/// advance together and their sim times agree (a swarm's committed trajectories mean the same
/// instant to all). One planner thread serves every seat. Pacing follows the first seat's sim
/// time. Until [`LoopThread::stop`] (or drop); vehicles still armed then are disarmed.
pub fn spawn_seats(
    seats: Vec<(Commander, Box<dyn VehicleLink + Send>)>,
    cfg: LoopConfig,
) -> std::io::Result<(Vec<SeatIo>, LoopThread)> {
    let started = Instant::now();
    let clock = move || WallTime::from_start(started.elapsed());
    let mut io = Vec::with_capacity(seats.len());
    let mut states = Vec::with_capacity(seats.len());
    for (commander, vehicle) in seats {
        let snapshot = Arc::new(Mutex::new(commander.snapshot(WallTime::ZERO)));
        let (tx, rx) = mpsc::channel::<Envelope>();
        let (etx, erx) = tokio::sync::mpsc::unbounded_channel();
        io.push(SeatIo {
            handle: CommanderHandle {
                tx,
                snapshot: snapshot.clone(),
                started,
            },
            events: erx,
        });
        states.push(SeatState {
            commander,
            vehicle,
            rx,
            etx,
            snapshot,
            link_errors: 0,
        });
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let mut planner = Planner::spawn()?;
    let mut repairer = Repairer::spawn()?;
    let thread = std::thread::Builder::new()
        .name("qp-commander".into())
        .spawn(move || -> anyhow::Result<()> {
            let mut seats = states;
            let mut pace: Option<(Instant, f64)> = None;
            // Seats whose sim time left the first seat's (said once each).
            let mut drifted = vec![false; seats.len()];
            while !flag.load(Ordering::Relaxed) {
                let mut lost = false;
                let mut step_time = None;
                for i in 0..seats.len() {
                    let state = match seats[i].vehicle.next_state() {
                        Ok(s) => {
                            let seat = &mut seats[i];
                            seat.link_errors = 0;
                            seat.commander.battery = seat.vehicle.battery();
                            s
                        }
                        Err(e) => {
                            let seat = &mut seats[i];
                            seat.link_errors += 1;
                            if seat.link_errors == 1 {
                                tracing::error!(target: "commander", "vehicle link: {e:#}");
                                let _ = seat.etx.send(Event::Text(
                                    Severity::Critical,
                                    "vehicle link lost".into(),
                                ));
                            }
                            serve_requests(i, &mut seats, &mut planner, clock);
                            let seat = &mut seats[i];
                            *seat.snapshot.lock().expect("snapshot lock") =
                                seat.commander.snapshot(clock());
                            lost = true;
                            continue;
                        }
                    };
                    // Lockstep: every seat's vehicle is at the first seat's sim time.
                    let t0 = *step_time.get_or_insert(state.time);
                    if state.time != t0 && !drifted[i] {
                        drifted[i] = true;
                        let text = format!(
                            "vehicle {} out of lockstep: sim time {:.3} s, vehicle 1 at {:.3} s",
                            i + 1,
                            state.time.secs(),
                            t0.secs()
                        );
                        tracing::warn!(target: "commander", "{text}");
                        let _ = seats[i].etx.send(Event::Text(Severity::Warning, text));
                    }
                    if i == 0 {
                        if let Some(speedup) = cfg.speedup {
                            let (w0, s0) = *pace.get_or_insert((Instant::now(), state.time.secs()));
                            let ahead =
                                (state.time.secs() - s0) / speedup - w0.elapsed().as_secs_f64();
                            if ahead > 0.0 {
                                std::thread::sleep(Duration::from_secs_f64(ahead.min(0.5)));
                            } else if ahead < -1.0 {
                                pace = None; // fell behind (planning, a stall): restart
                            }
                        }
                    }
                    {
                        let seat = &mut seats[i];
                        let report = seat.vehicle.take_report();
                        seat.commander.vehicle_report(report);
                    }
                    serve_requests(i, &mut seats, &mut planner, clock);
                    let seat = &mut seats[i];
                    if let Some(imu) = seat.vehicle.imu() {
                        seat.commander.observe_imu(&imu);
                    }
                    let ranges = seat.vehicle.take_ranges();
                    seat.commander.give_ranges(ranges);
                    let out = seat.commander.tick(&state, clock());
                    run_actions(&mut seat.commander, &mut *seat.vehicle);
                    planner.submit(i, &mut seat.commander);
                    repairer.submit(i, &mut seat.commander);
                    planner.collect(&mut seats);
                    repairer.collect(&mut seats);
                    let seat = &mut seats[i];
                    if let Some(t) = out.target {
                        seat.vehicle.send_target(&t, state.time)?;
                    }
                    // The snapshot first: a GCS that hears an event and asks at once (a gain
                    // the vehicle refused, then a read of it) is answered from a snapshot at
                    // least as new as the event.
                    *seat.snapshot.lock().expect("snapshot lock") =
                        seat.commander.snapshot(clock());
                    for e in seat.commander.take_events() {
                        let _ = seat.etx.send(e);
                    }
                }
                if lost {
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
            for seat in &mut seats {
                if seat.commander.is_armed() {
                    let _ = seat.vehicle.disarm();
                }
            }
            Ok(())
        })?;
    Ok((
        io,
        LoopThread {
            stop,
            thread: Some(thread),
        },
    ))
}

/// Handle every queued request of seat `i` in arrival order, each at the wall time it is
/// handled, and carry out its actions at once: its answer waits for the vehicle's. Then take
/// in the plans the planner thread has finished.
fn serve_requests(
    i: usize,
    seats: &mut [SeatState],
    planner: &mut Planner,
    clock: impl Fn() -> WallTime,
) {
    while let Ok(env) = seats[i].rx.try_recv() {
        let seat = &mut seats[i];
        let commander = &mut seat.commander;
        let mut result = commander.handle(env.request, clock());
        // A request whose plan is being made is answered when the commander decides it.
        let deferred = commander.take_started_plan().filter(|_| result.is_ok());
        // Arming/disarming is only done once the vehicle says so.
        let actions = commander.take_actions();
        for a in actions {
            let ok = perform(&mut *seat.vehicle, a);
            if let Err(e) = &ok {
                result = Err(Rejection::Failed(format!("vehicle: {e:#}")));
            }
            commander.action_done(a, ok.is_ok());
        }
        // What the request changed is in the snapshot before its answer and events go out.
        *seat.snapshot.lock().expect("snapshot lock") = commander.snapshot(clock());
        for e in commander.take_events() {
            let _ = seat.etx.send(e);
        }
        match (env.reply, deferred) {
            (Some(reply), Some(id)) => {
                planner.waiting.insert((i, id), reply);
            }
            (Some(reply), None) => {
                let _ = reply.send(result);
            }
            (None, _) => {}
        }
        planner.submit(i, commander);
        // Answers a request decided at once (a plan it cancelled).
        planner.collect(seats);
    }
    // Plans the planner thread finished meanwhile.
    planner.collect(seats);
}

/// Carry out one action on the vehicle.
fn perform(vehicle: &mut dyn VehicleLink, a: Action) -> anyhow::Result<()> {
    match a {
        Action::Arm => vehicle.arm(),
        Action::Disarm => vehicle.disarm(),
        Action::SetAttitudeGains(g) => vehicle.set_attitude_gains(g),
    }
}

/// Carry out the tick's actions, then tell the commander what the vehicle says of its gains.
pub(super) fn run_actions(commander: &mut Commander, vehicle: &mut dyn VehicleLink) {
    for a in commander.take_actions() {
        let ok = perform(vehicle, a);
        commander.action_done(a, ok.is_ok());
    }
    let reports = vehicle.take_gain_reports();
    commander.vehicle_gains(vehicle.attitude_gains(), vehicle.gains_pending(), &reports);
}
