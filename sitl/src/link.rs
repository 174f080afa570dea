//! The SITL as a MAVLink vehicle on UDP (system 1, component 1; default `127.0.0.1:14560`).
//!
//! Up, per control tick, one datagram: `LOCAL_POSITION_NED` + `ATTITUDE_QUATERNION` +
//! `ACTUATOR_OUTPUT_STATUS` (rotor speeds, rad/s) of the same tick (the 100 Hz mocap stream,
//! `time_boot_ms` = the tick), plus whatever is due on the simulated-time schedule: `HEARTBEAT`
//! 1 Hz, `HIGHRES_IMU` 50 Hz, `SYS_STATUS` 2 Hz, `BATTERY_STATUS` and `EXTENDED_SYS_STATE` 1 Hz,
//! and `STATUSTEXT` for watchdog and lockstep events. Down: `SET_ATTITUDE_TARGET` and
//! `COMMAND_LONG` arm/disarm (`MAV_CMD_COMPONENT_ARM_DISARM`), answered by `COMMAND_ACK`. Replies
//! go to the last peer that sent a valid frame; nothing is sent before a peer has talked.
//!
//! # Parameters
//! The onboard attitude gains are parameters (mavlink.io parameter protocol; PX4 names, see
//! [`qp_wire::gains::ATTITUDE_PARAMS`]): `PARAM_REQUEST_LIST` → every `PARAM_VALUE`,
//! `PARAM_REQUEST_READ` (by index, or by name with index −1) → one, `PARAM_SET` → the value in
//! force afterwards — the new one, or on refusal (range, stability, type, NaN) the unchanged
//! old one, preceded by a `PARAM_ERROR` with the reason and said in a `STATUSTEXT`. An unknown
//! name or index gets only `PARAM_ERROR` `DOES_NOT_EXIST` (older PX4 stays silent). Requests
//! and replies cross the simulated radio ([`Harness::deliver_param`]): answered at once without
//! latency, else in simulated time. They never release or advance a lockstep tick, so a run with
//! a set in it is still a pure function of its inputs. Both pacings answer.
//!
//! Hostile or careless parameter traffic is bounded: a reply goes to whoever asked (even when it
//! falls due ticks later), a `PARAM_REQUEST_LIST` is answered at most once per
//! [`SitlConfig::param_list_interval`] per peer, refusal STATUSTEXTs are rate-limited
//! ([`REFUSAL_TEXTS_PER_S`], then one "+k more"), the text queues are capped, no datagram is
//! built over [`MAX_DATAGRAM`] bytes (the rest goes in the next), and a failed send is a lost
//! datagram, never the end of the SITL.
//!
//! # Pacing
//! * **Lockstep** ([`Pacing::Lockstep`]): the SITL sends the state of tick `k` and advances only
//!   once a `SET_ATTITUDE_TARGET` with `time_boot_ms == k` arrives (an all-ignore one releases
//!   the tick without a new setpoint). Stamps of other ticks are stale and dropped. Until the
//!   first setpoint ever arrives, time stays frozen (the autopilot may be planning). If no
//!   setpoint arrives within the wall-clock `grace` after that, the SITL **free-runs in real
//!   time** so the vehicle's watchdog (level, then land — in [`crate::sim::Sim`]) can act, and
//!   says so by `STATUSTEXT`; a setpoint stamped with the current tick resumes lockstep. If the
//!   state datagram of a tick is lost, it is re-sent every 100 ms wall while waiting; the
//!   autopilot answers a repeated state by re-sending its setpoint.
//! * **Real time** ([`Pacing::RealTime`]): one tick per control period of wall time; setpoints
//!   are applied when they arrive, whatever their stamp.
//!
//! Either way the vehicle is a [`Harness`]: the setpoint fault model and the mocap model run in
//! simulated time, so a lockstep run is a pure function of its inputs — flown twice, it gives a
//! bit-identical log.
//!
//! # Why `std` sockets, one thread, and a bounded spin
//! The lockstep hot path is a strict ping-pong: send one datagram, wait for one. The work of a
//! tick is a few µs on each side, so the wall time of a tick is dominated by the two hand-overs.
//! tokio would add a reactor (epoll) round and a task wake-up per datagram, for no concurrency
//! we need — there is one peer and one state machine — so the server is a single thread with a
//! `std` socket and read timeouts (to check the stop flag, re-send state and time the grace).
//! tokio stays at the GCS edge of quadpilot.
//!
//! A blocking `recv` still costs a sleep and a wake-up per datagram, and that wake-up is slow
//! when the CPU is idle (on a VM the idle vCPU halts and the host must schedule it again): tens
//! of µs, up to several times the tick's work, which is why a first run after the machine sat
//! idle was several times slower than a warm one. So lockstep waits go through [`SpinRecv`]:
//! while the peer has lately answered within [`SitlConfig::lockstep_spin`], the socket is polled
//! non-blocking for that long before the blocking `recv` with the usual timeout. Real-time
//! pacing and the free run never spin, and neither does lockstep behind a slow peer (e.g. the
//! commander of `serve`, paced by the wall clock): only a peer that answers fast gets a spin.
//! Measured (`benches/vehicle_link.rs`, 2-vCPU KVM guest otherwise idle): 9.2 µs per lockstep
//! tick spinning, 80 µs with both ends blocking; the maze's first `fly` after 10 s idle went
//! from ~110× to 270–1150× real time (the rest: both threads sharing one CPU, see [`SpinRecv`]).

use crate::faults::FaultStats;
use crate::harness::{
    describe_event, Harness, HarnessConfig, HarnessError, HarnessEvent, ParamStats,
};
use crate::params::VehicleParams;
use crate::sim::Watchdog;
use mavlink::dialects::common as mav;
use mavlink::MavHeader;
use qp_wire::codec::{self, MavMessage, ParamDecoded, Setpoint, VehicleCommand};
use qp_wire::framing::{self, Encoder};
use qp_wire::gains::ParamRequest;
use qp_wire::spin::{SpinRecv, DEFAULT_LOCKSTEP_SPIN};
use qp_wire::state::{AttitudeTarget, VehicleState};
use qp_wire::units::SimTime;
use qp_wire::{affinity, Counters};
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Default SITL address on the vehicle link.
pub const DEFAULT_SITL_ADDR: &str = "127.0.0.1:14560";

/// How simulated time relates to wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Advance only when the setpoint for the current tick has arrived; free-run in real time
    /// after `grace` of wall time without one.
    Lockstep { grace: Duration },
    /// One tick per control period of wall time.
    RealTime,
}

impl Default for Pacing {
    fn default() -> Self {
        Pacing::Lockstep {
            grace: Duration::from_millis(500),
        }
    }
}

/// Telemetry rates on the simulated-time schedule, Hz (0 = off). The state stream goes out
/// every control tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamRates {
    pub heartbeat: f64,
    pub highres_imu: f64,
    pub sys_status: f64,
    pub battery_status: f64,
    pub extended_sys_state: f64,
    /// `ODOMETRY` (the same mocap view as the state stream, one message); off by default.
    pub odometry: f64,
}

impl Default for StreamRates {
    fn default() -> Self {
        StreamRates {
            heartbeat: 1.0,
            highres_imu: 50.0,
            sys_status: 2.0,
            battery_status: 1.0,
            extended_sys_state: 1.0,
            odometry: 0.0,
        }
    }
}

/// Everything that defines one SITL run.
#[derive(Debug, Clone)]
pub struct SitlConfig {
    /// Address to listen on (port 0: any free port; see [`SitlHandle::local_addr`]).
    pub bind: SocketAddr,
    pub params: VehicleParams,
    /// Initial state (position, attitude; at rest normally).
    pub initial: VehicleState,
    /// Start airborne at rest, armed with rotors at hover (`fly`); otherwise disarmed.
    pub start_in_air: bool,
    /// Floor height (ENU z, m); `None` keeps the Sim's default.
    pub ground_height: Option<f64>,
    /// Raised floors (block tops) the vehicle can rest on; empty: a flat floor.
    pub platforms: Vec<crate::dynamics::Platform>,
    pub harness: HarnessConfig,
    pub pacing: Pacing,
    pub rates: StreamRates,
    /// Keep the ground-truth state of every tick in [`SitlReport::truth_log`] (tests).
    pub record_truth: bool,
    /// In lockstep, how long to spin-poll for the setpoint before blocking (see [`SpinRecv`]);
    /// zero: always block.
    pub lockstep_spin: Duration,
    /// A `PARAM_REQUEST_LIST` (14 bytes in, every `PARAM_VALUE` out) is answered at most once
    /// per this much wall time per peer, and at most ten times as often over all peers; the
    /// rest are dropped and counted ([`SitlReport::param_lists_dropped`]). Wall time, not
    /// simulated: a list must still be answered while lockstep time is frozen. The autopilot
    /// lists once, at connect, so this never changes a lockstep run of it.
    pub param_list_interval: Duration,
    /// With lockstep pacing, pin the SITL thread to this CPU (an index as
    /// [`affinity::allowed_cpus`] gives them; it stays pinned through a free run); `None` (the
    /// default), or real-time pacing: leave it to the scheduler. Opt-in for a
    /// single lockstep flight, whose two threads hand over to each other every tick: the
    /// scheduler tends to keep such a pair on one CPU, where every hand-over is a context
    /// switch, while another CPU idles. Never for runs side by side (`batch`) or real time.
    pub pin_cpu: Option<usize>,
}

impl SitlConfig {
    /// The defaults for `vehicle` starting at rest at `initial`: 127.0.0.1:14560, lockstep with a
    /// 0.5 s grace, default harness (100 Hz, realistic mocap, no link faults).
    pub fn new(params: VehicleParams, initial: VehicleState) -> Self {
        SitlConfig {
            bind: DEFAULT_SITL_ADDR.parse().expect("valid default address"),
            params,
            initial,
            start_in_air: false,
            ground_height: None,
            platforms: Vec::new(),
            harness: HarnessConfig::default(),
            pacing: Pacing::default(),
            rates: StreamRates::default(),
            record_truth: false,
            lockstep_spin: DEFAULT_LOCKSTEP_SPIN,
            param_list_interval: DEFAULT_LIST_INTERVAL,
            pin_cpu: None,
        }
    }

    /// The harness this configuration describes, set up for the start (ground height, armed in
    /// the air or not). The UDP server and the in-process path both build it here.
    pub fn build_harness(&self) -> Result<Harness, HarnessError> {
        let mut h = Harness::new(self.params.clone(), self.initial, self.harness)?;
        if let Some(z) = self.ground_height {
            h.sim_mut().set_ground_height(z);
        }
        h.sim_mut().set_platforms(self.platforms.clone());
        if self.start_in_air {
            h.sim_mut().arm_in_air();
        }
        Ok(h)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("socket error on the vehicle link: {0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Harness(#[from] HarnessError),
    #[error("the SITL thread panicked")]
    Panicked,
}

/// What a SITL run did.
#[derive(Debug, Clone, Default)]
pub struct SitlReport {
    /// Parsing and sanitising counters of the downward link.
    pub counters: Counters,
    /// What the setpoint fault model did.
    pub faults: FaultStats,
    /// Control ticks simulated.
    pub ticks: u64,
    pub sim_time: SimTime,
    pub wall_time: Duration,
    /// Times lockstep gave up waiting and free-ran.
    pub free_runs: u64,
    /// STATUSTEXTs sent (or that would have been, without a peer).
    pub status_texts: Vec<String>,
    /// Ground truth at the end.
    pub truth: Option<VehicleState>,
    /// Ground truth after every tick (with [`SitlConfig::record_truth`]).
    pub truth_log: Vec<VehicleState>,
    /// What the parameter service did.
    pub params: ParamStats,
    /// STATUSTEXTs not kept in [`Self::status_texts`] (it keeps the first
    /// [`MAX_REPORT_TEXTS`]) or never sent (the send queue holds [`MAX_PENDING_TEXTS`]; refusal
    /// texts beyond [`REFUSAL_TEXTS_PER_S`] a second are coalesced into one "+k more").
    pub status_texts_dropped: u64,
    /// Datagrams whose send failed (other than "nobody listening" / full buffer): logged and
    /// dropped, as a lost datagram; the SITL keeps running.
    pub send_errors: u64,
    /// `PARAM_REQUEST_LIST`s ignored because the same peer (or any peer) listed less than
    /// [`SitlConfig::param_list_interval`] before (each would answer with every value).
    pub param_lists_dropped: u64,
    /// Parameter replies dropped because their requester had left the peer table.
    pub param_replies_unrouted: u64,
}

/// The largest datagram the SITL builds: below a 1500-byte Ethernet MTU with IP/UDP headers
/// and room to spare; what does not fit goes in the next datagram.
pub const MAX_DATAGRAM: usize = 1400;
/// STATUSTEXTs queued for sending at most; beyond that new ones are dropped (and counted).
pub const MAX_PENDING_TEXTS: usize = 32;
/// STATUSTEXTs kept in [`SitlReport::status_texts`] at most.
pub const MAX_REPORT_TEXTS: usize = 256;
/// Parameter-refusal STATUSTEXTs per second of simulated time at most; the rest are counted
/// and said as one "param: +k more refused" when the next second starts.
pub const REFUSAL_TEXTS_PER_S: u32 = 5;
/// Default of [`SitlConfig::param_list_interval`].
pub const DEFAULT_LIST_INTERVAL: Duration = Duration::from_millis(100);
/// Parameter requesters remembered (address, header, last list) for routing replies.
const MAX_REQUESTERS: usize = 8;

/// A SITL running on its own thread. Dropping it stops the thread too.
pub struct SitlHandle {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<SitlReport, LinkError>>>,
}

impl SitlHandle {
    /// Where the SITL listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Whether the thread has ended (it only ends on stop or on a socket error).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stop the SITL and collect its report.
    pub fn stop(mut self) -> Result<SitlReport, LinkError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| LinkError::Panicked)?,
            None => Err(LinkError::Panicked),
        }
    }
}

impl Drop for SitlHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Bind `config.bind` now (errors surface here) and run the SITL on a new thread.
pub fn spawn_sitl(config: SitlConfig) -> Result<SitlHandle, LinkError> {
    let socket = bind(config.bind)?;
    let addr = socket.local_addr()?;
    let harness = config.build_harness()?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let thread = std::thread::Builder::new()
        .name("qp-sitl".into())
        .spawn(move || {
            if let (Some(cpu), Pacing::Lockstep { .. }) = (config.pin_cpu, config.pacing) {
                if !affinity::pin_current_thread(cpu) {
                    tracing::debug!(target: "sitl", "could not pin the SITL thread to CPU {cpu}");
                }
            }
            Server::new(socket, harness, &config).run(&flag)
        })?;
    Ok(SitlHandle {
        addr,
        stop,
        thread: Some(thread),
    })
}

/// Run the SITL on this thread until `stop` is set (e.g. by a Ctrl-C handler).
pub fn run_sitl(config: SitlConfig, stop: Arc<AtomicBool>) -> Result<SitlReport, LinkError> {
    let socket = bind(config.bind)?;
    let harness = config.build_harness()?;
    Server::new(socket, harness, &config).run(&stop)
}

fn bind(addr: SocketAddr) -> Result<UdpSocket, LinkError> {
    UdpSocket::bind(addr).map_err(|source| LinkError::Bind { addr, source })
}

/// How long to block in one `recv` at most (stop-flag latency).
const POLL: Duration = Duration::from_millis(50);
/// Re-send the current state this often while waiting in lockstep.
const RESEND: Duration = Duration::from_millis(100);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Lockstep, no setpoint received yet: time frozen.
    Frozen,
    Lockstep,
    /// Lockstep timed out: real time until a setpoint for the current tick arrives.
    FreeRun,
    RealTime,
}

/// Period in whole milliseconds for a rate (0 = off).
fn period_ms(hz: f64) -> Option<u64> {
    (hz.is_finite() && hz > 0.0).then(|| ((1000.0 / hz).round() as u64).max(1))
}

struct Schedule {
    period: Option<u64>,
    next: u64,
}

impl Schedule {
    fn new(hz: f64) -> Self {
        Schedule {
            period: period_ms(hz),
            next: 0,
        }
    }
    fn due(&mut self, now: u64) -> bool {
        match self.period {
            Some(p) if now >= self.next => {
                self.next = (now / p + 1) * p;
                true
            }
            _ => false,
        }
    }
}

struct Server {
    socket: UdpSocket,
    harness: Harness,
    enc: Encoder,
    peer: Option<SocketAddr>,
    counters: Counters,
    last_target: Option<AttitudeTarget>,
    mode: Mode,
    grace: Duration,
    period: Duration,
    out: Vec<u8>,
    rx: Vec<u8>,
    frames: Vec<(MavHeader, MavMessage)>,
    hb: Schedule,
    imu: Schedule,
    sys: Schedule,
    batt: Schedule,
    ext: Schedule,
    odom: Schedule,
    pending_text: Vec<(mav::MavSeverity, String)>,
    report: SitlReport,
    record_truth: bool,
    rx_wait: SpinRecv,
    released: bool,
    /// Who asked for parameters lately, newest last: a reply goes back to the address (and its
    /// PARAM_ERROR to the system/component) of the request it answers, even when it falls due
    /// ticks later.
    requesters: Vec<Requester>,
    next_origin: u32,
    list_interval: Duration,
    last_list: Option<Instant>,
    param_out: Vec<u8>,
    /// Refusal STATUSTEXTs in the current second of simulated time, and those held back.
    refusal_window_ms: u64,
    refusals_said: u32,
    refusals_held: u64,
}

/// One peer of the parameter service (see `Server::requesters`).
#[derive(Debug, Clone, Copy)]
struct Requester {
    origin: u32,
    addr: SocketAddr,
    header: MavHeader,
    last_list: Option<Instant>,
}

/// What happened to one received datagram, as far as the tick loop cares.
#[derive(Default)]
struct Rx {
    /// A setpoint for the current tick arrived (lockstep release).
    release: bool,
    /// A new peer talked (send it the state right away).
    new_peer: bool,
}

impl Server {
    fn new(socket: UdpSocket, harness: Harness, cfg: &SitlConfig) -> Self {
        let (mode, grace) = match cfg.pacing {
            Pacing::Lockstep { grace } => (Mode::Frozen, grace),
            Pacing::RealTime => (Mode::RealTime, Duration::ZERO),
        };
        let period = Duration::from_millis(harness.period_ms());
        Server {
            socket,
            harness,
            enc: Encoder::sitl(),
            peer: None,
            counters: Counters::default(),
            last_target: None,
            mode,
            grace,
            period,
            out: Vec::with_capacity(1024),
            rx: vec![0u8; 65536],
            frames: Vec::with_capacity(8),
            hb: Schedule::new(cfg.rates.heartbeat),
            imu: Schedule::new(cfg.rates.highres_imu),
            sys: Schedule::new(cfg.rates.sys_status),
            batt: Schedule::new(cfg.rates.battery_status),
            ext: Schedule::new(cfg.rates.extended_sys_state),
            odom: Schedule::new(cfg.rates.odometry),
            pending_text: Vec::new(),
            report: SitlReport::default(),
            record_truth: cfg.record_truth,
            rx_wait: SpinRecv::new(cfg.lockstep_spin),
            released: false,
            requesters: Vec::with_capacity(MAX_REQUESTERS),
            next_origin: 0,
            list_interval: cfg.param_list_interval,
            last_list: None,
            param_out: Vec::with_capacity(MAX_DATAGRAM),
            refusal_window_ms: 0,
            refusals_said: 0,
            refusals_held: 0,
        }
    }

    fn run(mut self, stop: &AtomicBool) -> Result<SitlReport, LinkError> {
        let started = Instant::now();
        let mut tick_wall = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            self.build_tick_datagram();
            self.send_out()?;
            self.released = false;
            match self.mode {
                Mode::Frozen | Mode::Lockstep => {
                    if !self.wait_lockstep(stop)? {
                        break;
                    }
                    tick_wall = Instant::now();
                }
                Mode::FreeRun | Mode::RealTime => {
                    let deadline = tick_wall + self.period;
                    self.wait_until(deadline, stop)?;
                    let now = Instant::now();
                    // Keep the schedule absolute, but never try to catch up a backlog.
                    tick_wall = if now.duration_since(deadline) > 10 * self.period {
                        now
                    } else {
                        deadline
                    };
                }
            }
            self.advance()?;
        }
        self.report.counters = self.counters;
        self.report.faults = self.harness.fault_stats();
        self.report.sim_time = self.harness.time();
        self.report.wall_time = started.elapsed();
        self.report.truth = Some(self.harness.truth());
        self.report.params = self.harness.param_stats();
        Ok(self.report)
    }

    fn advance(&mut self) -> Result<(), LinkError> {
        self.harness.advance_tick();
        // Parameter replies that fell due during the tick (radio latency) go out first.
        self.send_param_replies();
        self.roll_refusal_window();
        self.report.ticks += 1;
        if self.record_truth {
            self.report.truth_log.push(self.harness.truth());
        }
        for e in self.harness.take_events() {
            let sev = match e {
                HarnessEvent::Watchdog { to, .. } => match to {
                    Watchdog::Nominal => mav::MavSeverity::MAV_SEVERITY_NOTICE,
                    Watchdog::Levelling => mav::MavSeverity::MAV_SEVERITY_WARNING,
                    Watchdog::Landing | Watchdog::Cut => mav::MavSeverity::MAV_SEVERITY_CRITICAL,
                },
            };
            let text = describe_event(&e, self.harness.sim().params());
            self.say(sev, text);
        }
        Ok(())
    }

    /// Send the parameter replies that have reached our side of the radio, each to the peer
    /// whose request it answers: `PARAM_ERROR` right before its `PARAM_VALUE` (so a client sees
    /// the reason first, and can pair them), packed into datagrams of at most [`MAX_DATAGRAM`]
    /// bytes.
    fn send_param_replies(&mut self) {
        if self.harness.param_replies_waiting() == 0 {
            return;
        }
        let replies = self.harness.take_param_replies_from();
        let mut pair = Vec::with_capacity(128);
        let mut to: Option<SocketAddr> = None;
        self.param_out.clear();
        for (origin, r) in &replies {
            let Some(req) = self
                .requesters
                .iter()
                .find(|q| q.origin == *origin)
                .copied()
            else {
                self.report.param_replies_unrouted += 1;
                continue;
            };
            pair.clear();
            if let Some(e) = codec::param_error(r, &req.header) {
                self.enc.push(&mut pair, &MavMessage::PARAM_ERROR(e));
            }
            self.enc
                .push(&mut pair, &MavMessage::PARAM_VALUE(codec::param_value(r)));
            let full = self.param_out.len() + pair.len() > MAX_DATAGRAM;
            if !self.param_out.is_empty() && (full || to != Some(req.addr)) {
                if let Some(addr) = to {
                    send_dgram(&self.socket, &self.param_out, addr, &mut self.report);
                }
                self.param_out.clear();
            }
            to = Some(req.addr);
            self.param_out.extend_from_slice(&pair);
        }
        if let (Some(addr), false) = (to, self.param_out.is_empty()) {
            send_dgram(&self.socket, &self.param_out, addr, &mut self.report);
        }
        for e in replies.iter().filter_map(|(_, r)| r.error) {
            self.say_refusal(format!("param {e}"));
        }
    }

    /// The requester slot for a parameter request from `src` with `header` (new, or refreshed).
    fn requester(&mut self, src: SocketAddr, header: &MavHeader) -> usize {
        if let Some(i) = self.requesters.iter().position(|q| q.addr == src) {
            self.requesters[i].header = *header;
            return i;
        }
        if self.requesters.len() >= MAX_REQUESTERS {
            self.requesters.remove(0);
        }
        self.requesters.push(Requester {
            origin: self.next_origin,
            addr: src,
            header: *header,
            last_list: None,
        });
        self.next_origin = self.next_origin.wrapping_add(1);
        self.requesters.len() - 1
    }

    /// A refusal STATUSTEXT, at most [`REFUSAL_TEXTS_PER_S`] a second of simulated time; the
    /// rest are counted and said as one line when the second is over.
    fn say_refusal(&mut self, text: String) {
        self.roll_refusal_window();
        if self.refusals_said < REFUSAL_TEXTS_PER_S {
            self.refusals_said += 1;
            self.say(mav::MavSeverity::MAV_SEVERITY_WARNING, text);
        } else {
            self.refusals_held += 1;
            tracing::debug!(target: "sitl", "{text}");
        }
    }

    /// Start a new refusal-text second if one has passed; say what was held back.
    fn roll_refusal_window(&mut self) {
        let now = self.harness.now_ms();
        if now < self.refusal_window_ms + 1000 {
            return;
        }
        self.refusal_window_ms = now;
        self.refusals_said = 0;
        if self.refusals_held > 0 {
            let text = format!("param: +{} more refused", self.refusals_held);
            self.report.status_texts_dropped += self.refusals_held;
            self.refusals_held = 0;
            self.refusals_said = 1;
            self.say(mav::MavSeverity::MAV_SEVERITY_WARNING, text);
        }
    }

    /// Queue a STATUSTEXT (sent with the next state datagrams) and note it in the report; both
    /// are bounded ([`MAX_PENDING_TEXTS`], [`MAX_REPORT_TEXTS`]).
    fn say(&mut self, severity: mav::MavSeverity, text: String) {
        tracing::info!(target: "sitl", "{text}");
        let mut dropped = false;
        if self.report.status_texts.len() < MAX_REPORT_TEXTS {
            self.report.status_texts.push(text.clone());
        } else {
            dropped = true;
        }
        if self.pending_text.len() < MAX_PENDING_TEXTS {
            self.pending_text.push((severity, text));
        } else {
            dropped = true;
        }
        if dropped {
            self.report.status_texts_dropped += 1;
        }
    }

    /// Wait for the setpoint of the current tick. Returns false when told to stop.
    fn wait_lockstep(&mut self, stop: &AtomicBool) -> Result<bool, LinkError> {
        let tick_start = Instant::now();
        let mut last_send = tick_start;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            let now = Instant::now();
            let waited = now.duration_since(tick_start);
            if self.mode == Mode::Lockstep && waited >= self.grace {
                self.mode = Mode::FreeRun;
                self.report.free_runs += 1;
                if self.harness.sim().is_armed() {
                    let text = format!(
                        "lockstep: no setpoint for {:.1} s, free-running",
                        self.grace.as_secs_f64()
                    );
                    self.say(mav::MavSeverity::MAV_SEVERITY_WARNING, text);
                }
                return Ok(true);
            }
            // Lost state datagram, or a peer still busy: say it again (with a heartbeat, once
            // a second of wall time, while frozen).
            let resend = if self.mode == Mode::Frozen {
                Duration::from_secs(1)
            } else {
                RESEND
            };
            if now.duration_since(last_send) >= resend && self.peer.is_some() {
                if self.mode == Mode::Frozen {
                    self.build_tick_datagram_with_heartbeat();
                } else {
                    self.build_tick_datagram();
                }
                self.send_out()?;
                last_send = now;
            }
            let mut timeout = POLL.min(resend);
            if self.mode == Mode::Lockstep {
                timeout = timeout.min(self.grace.saturating_sub(waited));
            }
            if let Some(rx) = self.recv_one(timeout, true)? {
                if rx.release {
                    if self.mode == Mode::Frozen {
                        self.mode = Mode::Lockstep;
                    }
                    return Ok(true);
                }
                if rx.new_peer {
                    self.build_tick_datagram_with_heartbeat();
                    self.send_out()?;
                    last_send = Instant::now();
                }
            }
        }
    }

    /// Free-run / real time: process datagrams until the wall-clock deadline.
    fn wait_until(&mut self, deadline: Instant, stop: &AtomicBool) -> Result<(), LinkError> {
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(());
            }
            if let Some(rx) = self.recv_one((deadline - now).min(POLL), false)? {
                if rx.new_peer {
                    self.build_tick_datagram_with_heartbeat();
                    self.send_out()?;
                }
                if rx.release && self.mode == Mode::FreeRun {
                    self.mode = Mode::Lockstep;
                    self.say(
                        mav::MavSeverity::MAV_SEVERITY_NOTICE,
                        "lockstep: setpoints back, resumed".into(),
                    );
                    return Ok(());
                }
            }
        }
    }

    /// Receive and handle one datagram, waiting `timeout` at most (at least 100 µs); `None` on
    /// timeout. With `spin` (lockstep waits), a fast peer is spin-polled first ([`SpinRecv`]).
    fn recv_one(&mut self, timeout: Duration, spin: bool) -> Result<Option<Rx>, LinkError> {
        let timeout = timeout.max(Duration::from_micros(100));
        let rx = &mut self.rx;
        let got = self
            .rx_wait
            .recv(&self.socket, timeout, spin, |s| s.recv_from(rx));
        let (n, src) = match got {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock
                        | ErrorKind::TimedOut
                        | ErrorKind::Interrupted
                        | ErrorKind::ConnectionRefused
                        | ErrorKind::ConnectionReset
                ) =>
            {
                return Ok(None)
            }
            Err(e) => return Err(e.into()),
        };
        let mut frames = std::mem::take(&mut self.frames);
        frames.clear();
        framing::parse_datagram(&self.rx[..n], &mut self.counters, |h, m| {
            frames.push((h, m))
        });
        let mut rx = Rx::default();
        if !frames.is_empty() && self.peer != Some(src) {
            tracing::info!(target: "sitl", "peer {src}");
            self.peer = Some(src);
            rx.new_peer = true;
        }
        for (header, msg) in frames.drain(..) {
            self.handle(&header, msg, src, &mut rx)?;
        }
        self.frames = frames;
        Ok(Some(rx))
    }

    fn handle(
        &mut self,
        header: &MavHeader,
        msg: MavMessage,
        src: SocketAddr,
        rx: &mut Rx,
    ) -> Result<(), LinkError> {
        match msg {
            MavMessage::SET_ATTITUDE_TARGET(m) => {
                if !codec::addressed_to_sitl(m.target_system, m.target_component) {
                    self.counters.not_for_us += 1;
                    return Ok(());
                }
                let current = m.time_boot_ms as u64 == self.harness.now_ms();
                let lockstep = matches!(self.mode, Mode::Frozen | Mode::Lockstep);
                if lockstep && (!current || self.released) {
                    self.counters.stale += 1;
                    return Ok(());
                }
                match codec::decode_attitude_target(
                    &m,
                    self.last_target.as_ref(),
                    &mut self.counters,
                ) {
                    Setpoint::Target(t) => {
                        self.last_target = Some(t);
                        let stamp = codec::time_from_millis(m.time_boot_ms);
                        self.harness.deliver(t, stamp);
                    }
                    Setpoint::Empty | Setpoint::Rejected => {}
                }
                if current {
                    rx.release = true;
                    self.released = true;
                }
            }
            MavMessage::COMMAND_LONG(m) => {
                let result = match codec::decode_command(&m, &mut self.counters) {
                    Ok(VehicleCommand::Arm) => {
                        // Arming an armed vehicle is a no-op (Sim::arm would zero the thrust).
                        if !self.harness.sim().is_armed() {
                            self.harness.sim_mut().arm();
                            self.say(mav::MavSeverity::MAV_SEVERITY_INFO, "armed".into());
                        }
                        Some(mav::MavResult::MAV_RESULT_ACCEPTED)
                    }
                    Ok(VehicleCommand::Disarm) => {
                        if self.harness.sim().is_armed() {
                            self.harness.sim_mut().disarm();
                            self.say(mav::MavSeverity::MAV_SEVERITY_INFO, "disarmed".into());
                        }
                        Some(mav::MavResult::MAV_RESULT_ACCEPTED)
                    }
                    Err(r) => r,
                };
                if let Some(result) = result {
                    let ack = codec::command_ack(m.command, result, header);
                    let frame = self.enc.frame(&MavMessage::COMMAND_ACK(ack));
                    send_dgram(&self.socket, &frame, src, &mut self.report);
                }
            }
            MavMessage::HEARTBEAT(_) => {}
            m @ (MavMessage::PARAM_REQUEST_LIST(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_SET(_)) => {
                match codec::decode_param_request(&m, &mut self.counters) {
                    ParamDecoded::Request(request) => {
                        let slot = self.requester(src, header);
                        if request == ParamRequest::List {
                            let now = Instant::now();
                            let soon = |t: Option<Instant>, d: Duration| {
                                t.is_some_and(|t| now.duration_since(t) < d)
                            };
                            if soon(self.requesters[slot].last_list, self.list_interval)
                                || soon(self.last_list, self.list_interval / 10)
                            {
                                self.report.param_lists_dropped += 1;
                                return Ok(());
                            }
                            self.requesters[slot].last_list = Some(now);
                            self.last_list = Some(now);
                        }
                        let origin = self.requesters[slot].origin;
                        self.harness.deliver_param_from(request, origin);
                        self.send_param_replies();
                    }
                    ParamDecoded::Unknown(u) => {
                        let e = codec::param_error_unknown(&u, header);
                        let frame = self.enc.frame(&MavMessage::PARAM_ERROR(e));
                        send_dgram(&self.socket, &frame, src, &mut self.report);
                    }
                    ParamDecoded::None => {}
                }
            }
            _ => self.counters.ignored += 1,
        }
        Ok(())
    }

    fn build_tick_datagram_with_heartbeat(&mut self) {
        self.build_tick_datagram();
        let hb = heartbeat(self.harness.sim());
        self.enc.push(&mut self.out, &MavMessage::HEARTBEAT(hb));
    }

    /// The datagram for the current tick: state + what is due + pending STATUSTEXTs.
    fn build_tick_datagram(&mut self) {
        self.out.clear();
        let obs = self.harness.observation();
        let now = self.harness.now_ms();
        let enc = &mut self.enc;
        let out = &mut self.out;
        enc.push(
            out,
            &MavMessage::LOCAL_POSITION_NED(codec::local_position_ned(&obs)),
        );
        enc.push(
            out,
            &MavMessage::ATTITUDE_QUATERNION(codec::attitude_quaternion(&obs)),
        );
        enc.push(
            out,
            &MavMessage::ACTUATOR_OUTPUT_STATUS(codec::actuator_output_status(&obs)),
        );
        let sim = self.harness.sim();
        if self.hb.due(now) {
            enc.push(out, &MavMessage::HEARTBEAT(heartbeat(sim)));
        }
        if self.imu.due(now) {
            let imu = sim.imu();
            let m = codec::highres_imu(obs.time, &imu.accel_body, &imu.gyro_body);
            enc.push(out, &MavMessage::HIGHRES_IMU(m));
        }
        if self.sys.due(now) {
            let healthy = sim.watchdog() == Watchdog::Nominal;
            let m = codec::sys_status(
                sim.battery_voltage(),
                sim.battery_remaining(),
                healthy,
                &self.counters,
            );
            enc.push(out, &MavMessage::SYS_STATUS(m));
        }
        if self.batt.due(now) {
            let m = codec::battery_status(sim.battery_voltage(), sim.battery_remaining());
            enc.push(out, &MavMessage::BATTERY_STATUS(m));
        }
        if self.ext.due(now) {
            let m = codec::extended_sys_state(sim.is_landed(), sim.watchdog() == Watchdog::Landing);
            enc.push(out, &MavMessage::EXTENDED_SYS_STATE(m));
        }
        if self.odom.due(now) {
            enc.push(out, &MavMessage::ODOMETRY(codec::odometry(&obs)));
        }
        if self.peer.is_some() {
            // As many as fit in one datagram; the rest go with the next ones.
            let mut sent = 0;
            let mut frame = Vec::with_capacity(80);
            for (sev, text) in &self.pending_text {
                frame.clear();
                enc.push(
                    &mut frame,
                    &MavMessage::STATUSTEXT(codec::statustext(*sev, text)),
                );
                if out.len() + frame.len() > MAX_DATAGRAM {
                    break;
                }
                out.extend_from_slice(&frame);
                sent += 1;
            }
            self.pending_text.drain(..sent);
        }
    }

    /// Send the state datagram to the peer. Never fails: a failed send is a lost datagram.
    fn send_out(&mut self) -> Result<(), LinkError> {
        if let Some(peer) = self.peer {
            send_dgram(&self.socket, &self.out, peer, &mut self.report);
        }
        Ok(())
    }
}

/// The vehicle's heartbeat: armed flag, and CRITICAL while the watchdog is acting.
fn heartbeat(sim: &crate::sim::Sim) -> mav::HEARTBEAT_DATA {
    let status = match (sim.is_armed(), sim.watchdog()) {
        (_, Watchdog::Levelling | Watchdog::Landing) => mav::MavState::MAV_STATE_CRITICAL,
        (true, _) => mav::MavState::MAV_STATE_ACTIVE,
        (false, _) => mav::MavState::MAV_STATE_STANDBY,
    };
    codec::heartbeat_vehicle(sim.is_armed(), status)
}

/// Send one datagram; a failure is a lost datagram, which is what UDP is, and never ends the
/// SITL. "Nobody listening" (ICMP port unreachable reported on a later call), a full buffer and
/// an interrupted call are silent; anything else (too long, no route, ...) is counted in
/// [`SitlReport::send_errors`] and logged (the first few).
fn send_dgram(socket: &UdpSocket, buf: &[u8], to: SocketAddr, report: &mut SitlReport) {
    match socket.send_to(buf, to) {
        Ok(_) => {}
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::ConnectionRefused
                    | ErrorKind::ConnectionReset
                    | ErrorKind::WouldBlock
                    | ErrorKind::Interrupted
            ) => {}
        Err(e) => {
            report.send_errors += 1;
            if report.send_errors <= 10 {
                tracing::warn!(
                    target: "sitl",
                    "send of {} bytes to {to} failed: {e}; dropped",
                    buf.len()
                );
            }
        }
    }
}
