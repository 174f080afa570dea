//! The SITL's UDP server: one thread, one `std` socket, the tick loop of both pacings (see the
//! [module doc](super)), the tick datagram and what each received message does. The parameter
//! service's routing and rate limits are in [`params`].

mod params;

use super::{
    LinkError, Pacing, SitlConfig, SitlReport, MAX_DATAGRAM, MAX_PENDING_TEXTS, MAX_REPORT_TEXTS,
};
use crate::harness::{describe_event, Harness, HarnessEvent};
use crate::sim::Watchdog;
use mavlink::dialects::common as mav;
use mavlink::MavHeader;
use params::{Requester, MAX_REQUESTERS};
use qp_wire::codec::{self, MavMessage, Setpoint, VehicleCommand};
use qp_wire::framing::{self, Encoder};
use qp_wire::spin::SpinRecv;
use qp_wire::state::AttitudeTarget;
use qp_wire::Counters;
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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

pub(super) struct Server {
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
    /// Range readings waiting for room in a datagram.
    ranges: std::collections::VecDeque<crate::sensor::RangeReading>,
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
    pub(super) fn new(socket: UdpSocket, harness: Harness, cfg: &SitlConfig) -> Self {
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
            ranges: std::collections::VecDeque::new(),
        }
    }

    pub(super) fn run(mut self, stop: &AtomicBool) -> Result<SitlReport, LinkError> {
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
                HarnessEvent::MotorCut => mav::MavSeverity::MAV_SEVERITY_EMERGENCY,
            };
            let text = describe_event(&e, self.harness.sim().params());
            self.say(sev, text);
        }
        Ok(())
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
            | MavMessage::PARAM_SET(_)) => self.handle_param(header, &m, src),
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
        // Range readings: as many as fit, oldest first; the rest go with the next datagrams
        // (a bounded backlog: the harness drops the oldest beyond it).
        self.ranges.extend(self.harness.take_ranges());
        let mut frame = Vec::with_capacity(64);
        while let Some(r) = self.ranges.front() {
            frame.clear();
            self.enc.push(
                &mut frame,
                &MavMessage::DISTANCE_SENSOR(codec::distance_sensor(r)),
            );
            if self.out.len() + frame.len() > MAX_DATAGRAM - 200 {
                break;
            }
            self.out.extend_from_slice(&frame);
            self.ranges.pop_front();
        }
        while self.ranges.len() > crate::harness::MAX_PENDING_RANGES {
            self.ranges.pop_front();
        }
        let enc = &mut self.enc;
        let out = &mut self.out;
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
pub(super) fn send_dgram(socket: &UdpSocket, buf: &[u8], to: SocketAddr, report: &mut SitlReport) {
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
