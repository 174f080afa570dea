//! The SITL as a MAVLink vehicle on UDP (system 1, component 1; default `127.0.0.1:14560`).
//!
//! Up, per control tick, one datagram: `LOCAL_POSITION_NED` + `ATTITUDE_QUATERNION` +
//! `ACTUATOR_OUTPUT_STATUS` (rotor speeds, rad/s) of the same tick (the 100 Hz mocap stream,
//! `time_boot_ms` = the tick), plus whatever is due on the simulated-time schedule: `HEARTBEAT`
//! 1 Hz, `HIGHRES_IMU` 100 Hz (every tick at the default rate: the autopilot's INDI controller
//! flies on it), `SYS_STATUS` 2 Hz, `BATTERY_STATUS` and `EXTENDED_SYS_STATE` 1 Hz, and
//! `STATUSTEXT` for watchdog and lockstep events. Down: `SET_ATTITUDE_TARGET` and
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
//! The SITL has no tokio at all.
//!
//! A blocking `recv` still costs a sleep and a wake-up per datagram, and that wake-up is slow
//! when the CPU is idle (on a VM the idle vCPU halts and the host must schedule it again): tens
//! of µs, up to several times the tick's work, which is why a first run after the machine sat
//! idle was several times slower than a warm one. So lockstep waits go through
//! [`qp_wire::spin::SpinRecv`], as the autopilot's do: while the peer has lately answered within
//! [`SitlConfig::lockstep_spin`], the socket is polled
//! non-blocking for that long before the blocking `recv` with the usual timeout. Real-time
//! pacing and the free run never spin, and neither does lockstep behind a slow peer (e.g. the
//! commander of `serve`, paced by the wall clock): only a peer that answers fast gets a spin.
//! Measured (`benches/vehicle_link.rs`, 2-vCPU KVM guest otherwise idle): 9.2 µs per lockstep
//! tick spinning, 80 µs with both ends blocking; the maze's first `fly` after 10 s idle went
//! from ~110× to 270–1150× real time (the rest: both threads sharing one CPU, which CPU
//! affinity settles: [`SitlConfig::pin_cpu`]).
//!
//! The rooms: this file holds the configuration, the report and the handle; `server` the
//! server's tick loop, datagrams and message handling; its `params` the parameter service.

mod server;

use crate::faults::FaultStats;
use crate::harness::{Harness, HarnessConfig, HarnessError, ParamStats};
use crate::params::VehicleParams;
use qp_wire::spin::DEFAULT_LOCKSTEP_SPIN;
use qp_wire::state::VehicleState;
use qp_wire::units::SimTime;
use qp_wire::{affinity, Counters};
use server::Server;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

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
            highres_imu: 100.0,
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
    /// The true world the range sensor sees (the map's blocks, blocks the autopilot's map
    /// lacks, blocks that come and go); empty: the sensor sees nothing.
    pub obstacles: Vec<crate::sensor::TrueObstacle>,
    pub harness: HarnessConfig,
    pub pacing: Pacing,
    pub rates: StreamRates,
    /// Keep the ground-truth state of every tick in [`SitlReport::truth_log`] (tests).
    pub record_truth: bool,
    /// In lockstep, how long to spin-poll for the setpoint before blocking (see [`qp_wire::spin::SpinRecv`]);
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
            obstacles: Vec::new(),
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
        h.set_obstacles(self.obstacles.clone());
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
