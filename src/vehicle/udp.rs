//! [`UdpVehicle`]: the vehicle over MAVLink/UDP — the SITL (`qp_sitl::link`) or anything that
//! speaks its link. The autopilot is component 191 (onboard computer) of system 1: it
//! assembles `LOCAL_POSITION_NED` + `ATTITUDE_QUATERNION` (+ `ACTUATOR_OUTPUT_STATUS`) of one
//! tick into a [`VehicleState`], sends setpoints as `SET_ATTITUDE_TARGET` with `time_boot_ms` =
//! the tick they answer (the lockstep echo), and arms/disarms by `COMMAND_LONG` with
//! `COMMAND_ACK` wait and retries. Every wait has a timeout and a clear error; nothing blocks
//! forever. Messages are the shared codec's ([`qp_wire::codec`]), framed by [`qp_wire::framing`].
//!
//! Onboard attitude gains ([`VehicleLink::set_attitude_gains`]): read at connect with one
//! `PARAM_REQUEST_LIST`, sent once and waited for at most
//! [`UdpVehicleConfig::param_connect_timeout`] — a wait that only decides *when* the answers are
//! taken in, never what is sent: gaps are read by index from vehicle time in `next_state`, like
//! every retry, so the radio's seeded generators see the same requests whatever the scheduling
//! (with latency no answer can come while lockstep time is frozen; they arrive with the first
//! ticks). Sets go out as `PARAM_SET`, one at a time in a stability-safe order, each resent every
//! [`UdpVehicleConfig::param_timeout`] of *vehicle* time until its `PARAM_VALUE` echo — never
//! waiting for it: the retries ride on `next_state`, so the control loop is never held up, and
//! in lockstep a run with a set in it (even over a lossy radio) stays a pure function of its
//! inputs. The bookkeeping is the pure [`ParamClient`].
//!
//! The UDP socket is a `std` socket: the lockstep ping-pong is latency-bound and has a single
//! peer, so a plain `recv` beats an async reactor. While waiting for a state, `next_state`
//! spin-polls a fast-answering SITL for up to [`UdpVehicleConfig::lockstep_spin`] before it
//! blocks ([`qp_wire::spin::SpinRecv`], the same as the SITL's side): the blocking hand-over's
//! wake-up, not the work, was most of a lockstep tick. A SITL that paces in real time keeps the
//! link cold, so no spinning; every other wait (connect, ACKs, parameters at connect) blocks.

use super::param_client::{self, ParamClient};
use super::{Battery, GainReport, VehicleLink, VehicleReport};
use crate::tlog::TlogWriter;
use anyhow::{anyhow, bail, Context};
use mavlink::dialects::common as mav;
use qp_wire::codec::{self, MavMessage};
use qp_wire::framing::{self, Encoder};
use qp_wire::gains::AttitudeGains;
use qp_wire::spin::SpinRecv;
use qp_wire::{AttitudeTarget, Counters, SimTime, VehicleState};
use std::fs::File;
use std::io::{BufWriter, ErrorKind};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// Timeouts and retries of the UDP vehicle link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UdpVehicleConfig {
    /// How long [`UdpVehicle::connect`] waits for the SITL's HEARTBEAT.
    pub connect_timeout: Duration,
    /// How long `next_state` waits for a state before giving up.
    pub state_timeout: Duration,
    /// How long to wait for each COMMAND_ACK.
    pub ack_timeout: Duration,
    /// Extra attempts after the first for arm/disarm.
    pub retries: u32,
    /// Wait between tries of a parameter set or read, in *vehicle* time (the SITL's simulated
    /// clock, so lockstep stays deterministic).
    pub param_timeout: Duration,
    /// Extra tries of a parameter set or read after the first.
    pub param_retries: u32,
    /// How long [`UdpVehicle::connect`] waits (wall clock) for the answers to its one
    /// `PARAM_REQUEST_LIST`; nothing is re-sent on this clock, so it never changes what the
    /// vehicle sees. What is still missing is read by index in flight, in vehicle time.
    pub param_connect_timeout: Duration,
    /// The vehicle model the order of gain sets is checked against (the vehicle refuses a set
    /// that leaves its loop unstable; see [`param_client::safe_order`]).
    pub stability: param_client::StabilityModel,
    /// How long `next_state` spin-polls for a state before blocking, while the SITL answers
    /// within that time (lockstep; see [`SpinRecv`]); zero: always block.
    pub lockstep_spin: Duration,
}

impl UdpVehicleConfig {
    /// The defaults, with gain sets ordered against `vehicle`'s own model (motor lag).
    pub fn for_vehicle(vehicle: &qp_sitl::params::VehicleParams) -> Self {
        UdpVehicleConfig {
            stability: param_client::StabilityModel::for_vehicle(vehicle),
            ..Default::default()
        }
    }
}

impl Default for UdpVehicleConfig {
    fn default() -> Self {
        UdpVehicleConfig {
            connect_timeout: Duration::from_secs(5),
            state_timeout: Duration::from_secs(5),
            ack_timeout: Duration::from_millis(300),
            retries: 4,
            param_timeout: Duration::from_millis(200),
            param_retries: 8,
            param_connect_timeout: Duration::from_millis(50),
            stability: param_client::StabilityModel::default(),
            lockstep_spin: qp_wire::spin::DEFAULT_LOCKSTEP_SPIN,
        }
    }
}

/// The SITL over MAVLink/UDP. See the module doc.
pub struct UdpVehicle {
    socket: UdpSocket,
    /// Receive waits: spin-polled in `next_state` while the SITL answers fast.
    rx_wait: SpinRecv,
    sitl: SocketAddr,
    cfg: UdpVehicleConfig,
    enc: Encoder,
    counters: Counters,
    rx: Vec<u8>,
    frames: Vec<MavMessage>,
    tx: Vec<u8>,
    // Partial state of the newest tick seen.
    lpn: Option<mav::LOCAL_POSITION_NED_DATA>,
    aq: Option<mav::ATTITUDE_QUATERNION_DATA>,
    act: Option<mav::ACTUATOR_OUTPUT_STATUS_DATA>,
    /// A complete state newer than the last one returned.
    ready: Option<VehicleState>,
    /// Tick (ms) of the last state returned by `next_state`, and whether it was answered.
    returned: Option<u32>,
    answered: bool,
    /// The last setpoint datagram and when it went out (re-sent when the SITL repeats a tick).
    last_setpoint: Vec<u8>,
    last_setpoint_tick: Option<u32>,
    last_setpoint_sent: Instant,
    acks: Vec<mav::COMMAND_ACK_DATA>,
    armed: bool,
    status_texts: Vec<String>,
    last_heartbeat: Instant,
    /// Every datagram sent and received, as a MAVLink telemetry log (see [`Self::record_tlog`]).
    tlog: Option<TlogWriter<BufWriter<File>>>,
    /// Time stamp for tlog records: the newest state's sim time, µs.
    tlog_us: u64,
    /// The SITL's latest BATTERY_STATUS.
    battery: Option<Battery>,
    /// The parameter client (attitude gains).
    params: ParamClient,
    /// Parameter messages to send once the current datagram is handled.
    param_tx: Vec<MavMessage>,
    /// `PARAM_REQUEST_LIST`s and `PARAM_REQUEST_READ`s sent during connect.
    param_list_requests: u32,
    /// Range readings decoded and not yet taken (bounded: the oldest go first).
    ranges: std::collections::VecDeque<qp_wire::state::RangeReading>,
    /// The latest `HIGHRES_IMU`.
    imu: Option<qp_wire::state::ImuReading>,
}

/// Range readings a [`UdpVehicle`] keeps for a caller that does not take them.
const MAX_PENDING_RANGES: usize = 4096;

/// Minimum wall time between two re-sends of the same setpoint.
const RESEND_MIN: Duration = Duration::from_millis(50);

impl UdpVehicle {
    /// Open a socket, greet the SITL at `sitl` with a HEARTBEAT and wait for its HEARTBEAT.
    pub fn connect(sitl: SocketAddr, cfg: UdpVehicleConfig) -> anyhow::Result<UdpVehicle> {
        let local: SocketAddr = if sitl.ip().is_loopback() {
            if sitl.is_ipv4() {
                "127.0.0.1:0".parse()?
            } else {
                "[::1]:0".parse()?
            }
        } else if sitl.is_ipv4() {
            "0.0.0.0:0".parse()?
        } else {
            "[::]:0".parse()?
        };
        let socket = UdpSocket::bind(local).context("binding the vehicle-link socket")?;
        // Connected: the kernel drops datagrams from anyone else, and send needs no address.
        socket
            .connect(sitl)
            .with_context(|| format!("connecting the vehicle-link socket to {sitl}"))?;
        let mut v = UdpVehicle {
            socket,
            rx_wait: SpinRecv::new(cfg.lockstep_spin),
            sitl,
            cfg,
            enc: Encoder::autopilot(),
            counters: Counters::default(),
            rx: vec![0u8; 65536],
            frames: Vec::with_capacity(8),
            tx: Vec::with_capacity(128),
            lpn: None,
            aq: None,
            act: None,
            ready: None,
            returned: None,
            answered: true,
            last_setpoint: Vec::new(),
            last_setpoint_tick: None,
            last_setpoint_sent: Instant::now(),
            acks: Vec::new(),
            armed: false,
            status_texts: Vec::new(),
            last_heartbeat: Instant::now(),
            tlog: None,
            tlog_us: 0,
            battery: None,
            params: ParamClient::new(
                cfg.param_timeout.as_millis().min(u64::MAX as u128) as u64,
                cfg.param_retries,
            )
            .with_model(cfg.stability),
            param_list_requests: 0,
            ranges: std::collections::VecDeque::new(),
            imu: None,
            param_tx: Vec::new(),
        };
        let deadline = Instant::now() + cfg.connect_timeout;
        let mut got_heartbeat = false;
        while !got_heartbeat {
            v.send_heartbeat()?;
            let until = (Instant::now() + Duration::from_millis(250)).min(deadline);
            while Instant::now() < until {
                if let Some(n) = v.recv_until(until)? {
                    got_heartbeat |= n.heartbeat;
                    if got_heartbeat {
                        break;
                    }
                }
            }
            if !got_heartbeat && Instant::now() >= deadline {
                bail!(
                    "no HEARTBEAT from the SITL at {sitl} within {:.1} s: is `quadpilot sitl` \
                     running there?",
                    cfg.connect_timeout.as_secs_f64()
                );
            }
        }
        v.read_params_at_connect()?;
        Ok(v)
    }

    /// Ask for the attitude gains once (vehicle time 0) and take in the answers that come within
    /// `param_connect_timeout` (see the module doc: nothing is re-sent on the wall clock).
    fn read_params_at_connect(&mut self) -> anyhow::Result<()> {
        let msgs = self.params.read_all(self.param_now());
        self.param_list_requests += msgs.len() as u32;
        self.send_params(&msgs)?;
        let deadline = Instant::now() + self.cfg.param_connect_timeout;
        while self.params.reads_pending() > 0 && Instant::now() < deadline {
            let _ = self.recv_until(deadline)?;
        }
        if self.params.reads_pending() > 0 {
            tracing::debug!(
                target: "vehicle",
                "{} attitude gain(s) not in yet at connect; they come with the first ticks",
                self.params.reads_pending()
            );
        }
        Ok(())
    }

    /// Parameter requests (list and reads) sent by [`Self::connect`]: one list, whatever the
    /// scheduling.
    pub fn connect_param_requests(&self) -> u32 {
        self.param_list_requests
    }

    /// "Now" for the parameter client, ms: the tick of the last state returned (vehicle time;
    /// 0 before the first).
    fn param_now(&self) -> u64 {
        self.returned.unwrap_or(0) as u64
    }

    fn send_params(&mut self, msgs: &[MavMessage]) -> anyhow::Result<()> {
        if msgs.is_empty() {
            return Ok(());
        }
        self.tx.clear();
        for m in msgs {
            self.enc.push(&mut self.tx, m);
        }
        Self::log(&mut self.tlog, self.tlog_us, &self.tx);
        send(&self.socket, &self.tx)
    }

    fn flush_param_tx(&mut self) -> anyhow::Result<()> {
        let msgs = std::mem::take(&mut self.param_tx);
        self.send_params(&msgs)
    }

    /// The SITL's address.
    pub fn peer(&self) -> SocketAddr {
        self.sitl
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Parsing counters of the upward link.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Armed flag from the SITL's last HEARTBEAT.
    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// STATUSTEXTs received since the last call (watchdog, lockstep events).
    pub fn take_status_texts(&mut self) -> Vec<String> {
        std::mem::take(&mut self.status_texts)
    }

    /// Record every datagram of this link from now on into `w` (stamped with simulated time),
    /// so `fly --out` can keep the real bytes of the vehicle link.
    pub fn record_tlog(&mut self, w: TlogWriter<BufWriter<File>>) {
        self.tlog = Some(w);
    }

    /// Flush and close the tlog, if any.
    pub fn finish_tlog(&mut self) -> std::io::Result<()> {
        match self.tlog.take() {
            Some(w) => w.finish().map(|_| ()),
            None => Ok(()),
        }
    }

    fn log(tlog: &mut Option<TlogWriter<BufWriter<File>>>, t_us: u64, bytes: &[u8]) {
        if let Some(w) = tlog {
            if let Err(e) = w.record_datagram(t_us, bytes) {
                tracing::warn!("vehicle tlog: {e}; recording stopped");
                *tlog = None;
            }
        }
    }

    fn send_heartbeat(&mut self) -> anyhow::Result<()> {
        let msg = MavMessage::HEARTBEAT(codec::heartbeat_companion());
        self.tx.clear();
        self.enc.push(&mut self.tx, &msg);
        self.last_heartbeat = Instant::now();
        Self::log(&mut self.tlog, self.tlog_us, &self.tx);
        send(&self.socket, &self.tx)
    }

    /// Receive one datagram, waiting until `deadline` at most. `None` on timeout.
    fn recv_until(&mut self, deadline: Instant) -> anyhow::Result<Option<Arrived>> {
        self.recv_until_spin(deadline, false)
    }

    /// [`Self::recv_until`]; with `spin` (the lockstep state wait), a fast SITL is spin-polled
    /// before blocking.
    fn recv_until_spin(
        &mut self,
        deadline: Instant,
        spin: bool,
    ) -> anyhow::Result<Option<Arrived>> {
        let now = Instant::now();
        if now >= deadline {
            return Ok(None);
        }
        let wait = (deadline - now).max(Duration::from_micros(100));
        let rx = &mut self.rx;
        let got = self.rx_wait.recv(&self.socket, wait, spin, |s| s.recv(rx));
        let n = match got {
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                return Ok(None)
            }
            // ICMP port unreachable from an earlier send: nobody there (yet).
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::ConnectionRefused | ErrorKind::ConnectionReset
                ) =>
            {
                std::thread::sleep(Duration::from_millis(5).min(wait));
                return Ok(None);
            }
            Err(e) => return Err(e).context("receiving from the SITL"),
        };
        Self::log(&mut self.tlog, self.tlog_us, &self.rx[..n]);
        let arrived = self.handle_datagram(n);
        self.flush_param_tx()?;
        Ok(Some(arrived))
    }

    fn handle_datagram(&mut self, n: usize) -> Arrived {
        let mut frames = std::mem::take(&mut self.frames);
        frames.clear();
        framing::parse_datagram(&self.rx[..n], &mut self.counters, |h, m| {
            if h.system_id == codec::SITL_SYSTEM as u32 && h.component_id == codec::SITL_COMPONENT {
                frames.push(m)
            }
        });
        let mut arrived = Arrived::default();
        for m in frames.drain(..) {
            match m {
                MavMessage::LOCAL_POSITION_NED(m) => self.lpn = Some(m),
                MavMessage::ATTITUDE_QUATERNION(m) => self.aq = Some(m),
                MavMessage::ACTUATOR_OUTPUT_STATUS(m) => self.act = Some(m),
                MavMessage::HEARTBEAT(h) => {
                    self.armed = codec::heartbeat_armed(&h);
                    arrived.heartbeat = true;
                }
                MavMessage::COMMAND_ACK(a) => self.acks.push(a),
                MavMessage::BATTERY_STATUS(b) => {
                    let cells: f64 = b
                        .voltages
                        .iter()
                        .filter(|&&mv| mv != u16::MAX)
                        .map(|&mv| mv as f64 / 1000.0)
                        .sum();
                    if cells > 0.0 && b.battery_remaining >= 0 {
                        self.battery = Some(Battery {
                            voltage: cells,
                            remaining: b.battery_remaining as f64 / 100.0,
                        });
                    }
                }
                MavMessage::PARAM_VALUE(p) => {
                    if let Some((i, v)) = codec::decode_param_value(&p, &mut self.counters) {
                        let now = self.param_now();
                        let resend = self.params.on_value(i, v, now);
                        self.param_tx.extend(resend);
                    }
                }
                MavMessage::PARAM_ERROR(e) => {
                    if let Some((i, _)) = codec::decode_param_error(&e) {
                        self.params.on_error(i);
                    }
                    continue;
                }
                MavMessage::HIGHRES_IMU(m) => {
                    if let Some(r) = codec::imu_from_wire(&m, &mut self.counters) {
                        self.imu = Some(r);
                    }
                }
                MavMessage::DISTANCE_SENSOR(d) => {
                    if let Some(r) = codec::range_from_wire(&d, &mut self.counters) {
                        if self.ranges.len() == MAX_PENDING_RANGES {
                            self.ranges.pop_front();
                        }
                        self.ranges.push_back(r);
                    }
                }
                MavMessage::STATUSTEXT(s) => {
                    let text = codec::statustext_str(&s);
                    tracing::warn!(target: "vehicle", "SITL: {text}");
                    self.status_texts.push(text);
                }
                _ => {}
            }
            // A PARAM_ERROR pairs only with the PARAM_VALUE right after it.
            self.params.end_datagram();
        }
        self.params.end_datagram();
        self.frames = frames;
        self.assemble();
        arrived
    }

    /// If position and attitude of the same tick are in, make a state of them.
    fn assemble(&mut self) {
        let (Some(lpn), Some(aq)) = (&self.lpn, &self.aq) else {
            return;
        };
        if lpn.time_boot_ms != aq.time_boot_ms {
            return;
        }
        let t = lpn.time_boot_ms;
        let act = self.act.as_ref().filter(|a| a.time_usec == t as u64 * 1000);
        let state = codec::state_from_wire(lpn, aq, act, &mut self.counters);
        self.lpn = None;
        self.aq = None;
        self.act = None;
        let Some(state) = state else { return };
        match self.returned {
            Some(r) if t == r => {
                // The SITL repeats a tick we answered: our setpoint was lost. Say it again.
                if self.last_setpoint_tick == Some(r)
                    && self.last_setpoint_sent.elapsed() >= RESEND_MIN
                {
                    Self::log(&mut self.tlog, self.tlog_us, &self.last_setpoint);
                    let _ = send(&self.socket, &self.last_setpoint);
                    self.last_setpoint_sent = Instant::now();
                }
            }
            Some(r) if t < r => {}
            _ => {
                if self.ready.is_none_or(|s| s.time.millis() <= t) {
                    self.ready = Some(state);
                }
            }
        }
    }

    fn send_setpoint(&mut self, msg: mav::SET_ATTITUDE_TARGET_DATA) -> anyhow::Result<()> {
        let tick = msg.time_boot_ms;
        self.last_setpoint.clear();
        self.enc.push(
            &mut self.last_setpoint,
            &MavMessage::SET_ATTITUDE_TARGET(msg),
        );
        self.last_setpoint_tick = Some(tick);
        self.last_setpoint_sent = Instant::now();
        if self.returned == Some(tick) {
            self.answered = true;
        }
        Self::log(&mut self.tlog, self.tlog_us, &self.last_setpoint);
        send(&self.socket, &self.last_setpoint)
    }

    fn command(&mut self, arm: bool) -> anyhow::Result<()> {
        let what = if arm { "arm" } else { "disarm" };
        let attempts = self.cfg.retries + 1;
        for attempt in 0..attempts {
            let cmd = codec::arm_disarm_command(arm, attempt.min(255) as u8);
            self.tx.clear();
            self.enc.push(&mut self.tx, &MavMessage::COMMAND_LONG(cmd));
            Self::log(&mut self.tlog, self.tlog_us, &self.tx);
            send(&self.socket, &self.tx)?;
            let deadline = Instant::now() + self.cfg.ack_timeout;
            loop {
                if let Some(i) = self.acks.iter().position(|a| {
                    a.command == mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                        && (a.target_component == 0
                            || a.target_component == codec::AUTOPILOT_COMPONENT)
                }) {
                    let ack = self.acks.remove(i);
                    match ack.result {
                        mav::MavResult::MAV_RESULT_ACCEPTED => {
                            // The ACK is the vehicle's word until its next HEARTBEAT.
                            self.armed = arm;
                            return Ok(());
                        }
                        mav::MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        | mav::MavResult::MAV_RESULT_IN_PROGRESS => break,
                        r => bail!("the SITL at {} refused to {what}: {r:?}", self.sitl),
                    }
                }
                if self.recv_until(deadline)?.is_none() && Instant::now() >= deadline {
                    break;
                }
            }
        }
        Err(anyhow!(
            "no COMMAND_ACK to {what} from the SITL at {} after {attempts} tries ({:.1} s each)",
            self.sitl,
            self.cfg.ack_timeout.as_secs_f64()
        ))
    }
}

/// What one received datagram brought that a waiting caller cares about.
#[derive(Default)]
struct Arrived {
    /// A HEARTBEAT from the SITL (what [`UdpVehicle::connect`] waits for).
    heartbeat: bool,
}

fn send(socket: &UdpSocket, buf: &[u8]) -> anyhow::Result<()> {
    match socket.send(buf) {
        Ok(_) => Ok(()),
        // Refused: an ICMP error from an earlier datagram; this one may still get through.
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::ConnectionRefused | ErrorKind::WouldBlock | ErrorKind::Interrupted
            ) =>
        {
            Ok(())
        }
        Err(e) => Err(e).context("sending to the SITL"),
    }
}

impl VehicleLink for UdpVehicle {
    fn battery(&self) -> Option<Battery> {
        self.battery
    }

    fn take_report(&mut self) -> VehicleReport {
        VehicleReport {
            armed: Some(self.armed),
            texts: self.take_status_texts(),
        }
    }

    fn imu(&self) -> Option<qp_wire::state::ImuReading> {
        self.imu
    }

    fn take_ranges(&mut self) -> Vec<qp_wire::state::RangeReading> {
        self.ranges.drain(..).collect()
    }

    fn arm(&mut self) -> anyhow::Result<()> {
        self.command(true)
    }

    fn disarm(&mut self) -> anyhow::Result<()> {
        self.command(false)
    }

    fn next_state(&mut self) -> anyhow::Result<VehicleState> {
        if let (Some(t), false) = (self.returned, self.answered) {
            // Let the unanswered tick pass without a new setpoint.
            self.send_setpoint(codec::empty_attitude_target(codec::time_from_millis(t)))?;
        }
        if self.last_heartbeat.elapsed() >= Duration::from_secs(1) {
            self.send_heartbeat()?;
        }
        let deadline = Instant::now() + self.cfg.state_timeout;
        loop {
            if let Some(s) = self.ready.take() {
                self.tlog_us = s.time.micros();
                self.returned = Some(s.time.millis());
                self.answered = false;
                // Parameter retries ride on the tick: vehicle time, never a wait.
                let msgs = self.params.poll(self.param_now());
                self.send_params(&msgs)?;
                return Ok(s);
            }
            if self.recv_until_spin(deadline, true)?.is_none() && Instant::now() >= deadline {
                bail!(
                    "no state from the SITL at {} for {:.1} s (last tick {}): the link is down \
                     or the SITL stopped",
                    self.sitl,
                    self.cfg.state_timeout.as_secs_f64(),
                    match self.returned {
                        Some(t) => format!("{:.3} s", t as f64 / 1e3),
                        None => "none".into(),
                    }
                );
            }
        }
    }

    fn send_target(&mut self, target: &AttitudeTarget, for_tick: SimTime) -> anyhow::Result<()> {
        self.send_setpoint(codec::encode_attitude_target(target, for_tick))
    }

    fn set_attitude_gains(&mut self, gains: AttitudeGains) -> anyhow::Result<()> {
        let msgs = self.params.set(&gains, self.param_now());
        self.send_params(&msgs)
    }

    fn attitude_gains(&self) -> Option<AttitudeGains> {
        self.params.gains()
    }

    fn gains_pending(&self) -> usize {
        self.params.pending()
    }

    fn take_gain_reports(&mut self) -> Vec<GainReport> {
        self.params.take_reports()
    }
}
