//! The GCS link: quadpilot as the vehicle a ground control station sees (DESIGN §3).
//!
//! Map of the module (each file one microservice, each a small state machine or a pure
//! translation, tested by feeding it messages):
//! - [`link`]: UDP transport with a peer table per socket (udpout like PX4 SITL, udpin),
//!   signing verdicts and counters, the GCS tlog.
//! - [`signing`]: MAVLink 2 message signing (keys, stamps, replay, accept-unsigned policy).
//! - [`heartbeat`]: HEARTBEAT and PX4 custom modes.
//! - [`streams`]: telemetry schedule (SET_MESSAGE_INTERVAL) and message builders.
//! - [`commands`]: COMMAND_LONG / COMMAND_INT → commander requests, COMMAND_ACK.
//! - [`connect`]: what a GCS asks on connect (PROTOCOL_VERSION, AVAILABLE_MODES, component
//!   metadata, SYSTEM_TIME), answered as PX4 SITL answers it.
//! - [`params`]: the parameter protocol over the commander's tuning.
//! - [`offboard`]: SET_POSITION_TARGET_LOCAL_NED → offboard setpoints.
//! - [`mission_service`]: the mission protocol state machine; [`mission_items`] holds the one
//!   mission-item type ([`mission_items::MissionItem`]), validates items against the map and
//!   turns them into navigator steps (lat/lon through [`crate::geo`]).
//!
//! [`Gcs`] is the one async task that routes messages between the link, the services and the
//! commander; it holds no flight state of its own. tokio lives here and in `link` only.

pub mod commands;
pub mod connect;
pub mod heartbeat;
pub mod link;
pub mod mission_client;
pub mod mission_items;
pub mod mission_service;
pub mod offboard;
pub mod params;
pub mod signing;
pub mod streams;

use crate::commander::{CommanderHandle, Event, Request, Severity, Snapshot};
use link::{Endpoint, GcsLink, Inbound, LinkOptions, PeerId, COMPONENT_ID};
use mavlink::dialects::common as mav;
use mavlink::{MavHeader, Message as _};
use mission_items::ItemContext;
use mission_service::{MissionItem, MissionRejection, MissionService};
use qp_wire::codec::{self as wire, MavMessage};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// How often the GCS task looks at its schedules.
const TICK: Duration = Duration::from_millis(10);

/// The GCS side of `serve`.
pub struct Gcs {
    link: GcsLink,
    handle: CommanderHandle,
    /// Telemetry schedules, one per link (socket), as PX4 keeps one per MAVLink instance:
    /// SET_MESSAGE_INTERVAL changes the rates of the link it came in on only, so a GCS on
    /// 14550 turning a stream up does not flood the API client on 14540.
    streams: HashMap<usize, streams::Streams>,
    /// The peer each (system, component) last talked from, for replies by header.
    peers_by_header: HashMap<(u32, u8), PeerId>,
    last_expire: Instant,
    last_mission_current: Option<(u16, u16)>,
    mission: MissionService,
    items: ItemContext,
    /// When the last "refused" STATUSTEXT went out (they are rate-limited).
    last_refusal_text: Option<Instant>,
    /// A tuning sent to the commander whose effect the snapshot may not show yet (it lags a
    /// tick). PARAM_SETs in quick succession must build on it, and a refused set must answer
    /// the value just set, not the one before. Cleared when the commander refuses it.
    tuning_in_flight: std::sync::Arc<std::sync::Mutex<Option<crate::commander::Tuning>>>,
    /// The clocks GCSs tell us with SYSTEM_TIME.
    clocks: connect::GcsClocks,
}

/// At most one STATUSTEXT about refused (unsigned, wrong-key, replayed) traffic per this.
const REFUSAL_TEXT_INTERVAL: Duration = Duration::from_secs(1);

/// The mission validator: every item flyable on the map (see [`mission_items`]).
fn validator(ctx: ItemContext) -> mission_service::Validator {
    Box::new(move |items: &[MissionItem]| {
        mission_items::to_steps(items, &ctx)
            .map(|_| ())
            .map_err(|e| MissionRejection::new(e.result(), e.to_string()))
    })
}

/// The fence validator: every zone well formed (see [`mission_items::fence_from_items`]).
fn fence_validator(ctx: ItemContext) -> mission_service::Validator {
    Box::new(move |items: &[MissionItem]| {
        mission_items::fence_from_items(items, &ctx)
            .map(|_| ())
            .map_err(|e| MissionRejection::new(e.result(), e.to_string()))
    })
}

/// Rally points are stored when each is a point the vehicle could fly to: inside the bounds,
/// clear of the known blocks ([`mission_items::rally_from_items`]).
fn rally_validator(ctx: ItemContext) -> mission_service::Validator {
    Box::new(move |items: &[MissionItem]| {
        mission_items::rally_from_items(items, &ctx)
            .map(|_| ())
            .map_err(|e| MissionRejection::new(e.result(), e.to_string()))
    })
}

fn severity(s: Severity) -> mav::MavSeverity {
    match s {
        Severity::Info => mav::MavSeverity::MAV_SEVERITY_INFO,
        Severity::Notice => mav::MavSeverity::MAV_SEVERITY_NOTICE,
        Severity::Warning => mav::MavSeverity::MAV_SEVERITY_WARNING,
        Severity::Critical => mav::MavSeverity::MAV_SEVERITY_CRITICAL,
    }
}

impl Gcs {
    /// Bind the link's endpoints. `items` is the map context missions are checked against;
    /// `land_xy` where the file mission's LAND lands (for its download as items).
    pub async fn bind(
        endpoints: &[Endpoint],
        handle: CommanderHandle,
        items: ItemContext,
        land_xy: [f64; 2],
    ) -> std::io::Result<(Gcs, mpsc::Receiver<Inbound>)> {
        Self::bind_with(endpoints, LinkOptions::default(), handle, items, land_xy).await
    }

    /// [`Gcs::bind`] with link options (signing key, tlog).
    pub async fn bind_with(
        endpoints: &[Endpoint],
        opts: LinkOptions,
        handle: CommanderHandle,
        items: ItemContext,
        land_xy: [f64; 2],
    ) -> std::io::Result<(Gcs, mpsc::Receiver<Inbound>)> {
        let (link, rx) = GcsLink::bind_with(endpoints, opts).await?;
        Ok((Self::with_link(link, handle, items, land_xy), rx))
    }

    /// A GCS task on a socketless link ([`GcsLink::detached`]), fed by [`Gcs::feed`]: the
    /// whole receive and dispatch path without UDP, for fuzzing. Needs a tokio runtime
    /// context (answers are awaited on spawned tasks).
    pub fn detached(
        opts: LinkOptions,
        handle: CommanderHandle,
        items: ItemContext,
        land_xy: [f64; 2],
    ) -> std::io::Result<Gcs> {
        Ok(Self::with_link(
            GcsLink::detached(opts)?,
            handle,
            items,
            land_xy,
        ))
    }

    /// A GCS task for one vehicle on a shared link: `link` speaks as that vehicle
    /// ([`GcsLink::for_system`]); messages reach it through [`Gcs::run`]'s channel, which a
    /// router ([`route`]) fills.
    pub fn with_link(
        link: GcsLink,
        handle: CommanderHandle,
        items: ItemContext,
        land_xy: [f64; 2],
    ) -> Gcs {
        let onboard = mission_items::steps_to_items(&handle.snapshot().mission, land_xy);
        let mission = MissionService::new(validator(items.clone()))
            .with_ids(link.system_id(), COMPONENT_ID)
            .with_mission(onboard)
            .with_fence(fence_validator(items.clone()))
            .with_rally(rally_validator(items.clone()));
        Gcs {
            link,
            handle,
            streams: HashMap::new(),
            peers_by_header: HashMap::new(),
            last_expire: Instant::now(),
            last_mission_current: None,
            mission,
            items,
            last_refusal_text: None,
            tuning_in_flight: Default::default(),
            clocks: Default::default(),
        }
    }

    /// One datagram as if received on socket `from.socket` from `from.addr`: framing,
    /// signing, dispatch. Returns how many messages it carried.
    pub fn feed(&mut self, from: PeerId, bytes: &[u8]) -> usize {
        let msgs = self.link.ingest(from.socket, from.addr, bytes);
        let n = msgs.len();
        for m in msgs {
            self.on_message(m);
        }
        n
    }

    /// Run the periodic work once (telemetry due, mission retries), as the loop does.
    pub fn tick(&mut self) {
        self.on_tick();
    }

    pub fn link(&self) -> &GcsLink {
        &self.link
    }

    /// Route messages until `stop` is set.
    pub async fn run(
        mut self,
        mut rx: mpsc::Receiver<Inbound>,
        mut events: mpsc::UnboundedReceiver<Event>,
        stop: Arc<AtomicBool>,
    ) {
        let mut tick = tokio::time::interval(TICK);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            tokio::select! {
                m = rx.recv() => match m {
                    Some(m) => self.on_message(m),
                    None => break,
                },
                e = events.recv() => {
                    if let Some(e) = e {
                        self.on_event(e);
                    }
                }
                _ = tick.tick() => self.on_tick(),
            }
        }
    }

    fn context(&self) -> streams::Context {
        let c = self.link.counters();
        let dropped = c.rx.frames_dropped();
        let total = c.rx.frames + dropped;
        streams::Context {
            uptime: self.handle.uptime(),
            drop_rate_comm: (dropped * 10_000)
                .checked_div(total)
                .map_or(0, |r| r.min(10_000) as u16),
            errors_comm: (dropped + c.rx.not_for_us).min(u16::MAX as u64) as u16,
        }
    }

    fn on_tick(&mut self) {
        let now = Instant::now();
        let snap = self.handle.snapshot();
        let ctx = self.context();
        // The executor's progress, for MISSION_CURRENT.
        let mc = streams::mission_current(&snap);
        self.mission.set_current(snap.mission_current);
        self.mission
            .set_mission_state(mc.mission_state, mc.mission_mode);
        // Each message is built once per tick, whichever links want it.
        let mut built: HashMap<u32, Option<MavMessage>> = HashMap::new();
        for socket in self.link.active_sockets() {
            let schedule = self
                .streams
                .entry(socket)
                .or_insert_with(|| streams::Streams::new(now));
            for id in schedule.due(now) {
                let m = built.entry(id).or_insert_with(|| {
                    if id == streams::ID_MISSION_CURRENT {
                        Some(MavMessage::MISSION_CURRENT(self.mission.mission_current()))
                    } else {
                        streams::build(id, &snap, &ctx)
                    }
                });
                if let Some(m) = m {
                    self.link.broadcast_on(socket, m);
                }
            }
        }
        // MISSION_CURRENT also goes out as soon as it changes.
        let key = (snap.mission_current, snap.mission_total);
        if self.last_mission_current != Some(key) {
            self.last_mission_current = Some(key);
            self.link
                .broadcast(&MavMessage::MISSION_CURRENT(self.mission.mission_current()));
        }
        // Mission protocol retries and timeouts.
        for (header, msg) in self.mission.poll(now) {
            match self
                .peers_by_header
                .get(&(header.system_id, header.component_id))
            {
                Some(p) => self.link.send_to(*p, &msg),
                None => self.link.broadcast(&msg),
            }
        }
        self.take_new_mission();
        if now.duration_since(self.last_expire) > Duration::from_secs(1) {
            self.link.expire_peers(now);
            self.last_expire = now;
        }
    }

    /// A complete, validated upload (or a clear) goes to the navigator, queued before any
    /// command that arrives after it.
    fn take_new_mission(&mut self) {
        if let Some(items) = self.mission.take_new_fence() {
            match mission_items::fence_from_items(&items, &self.items) {
                Ok(fence) => {
                    let answer = self.handle.send(Request::SetFence(fence));
                    let link = self.link.clone();
                    tokio::spawn(async move {
                        if let Err(e) = answer.await {
                            link.broadcast(&MavMessage::STATUSTEXT(wire::statustext(
                                mav::MavSeverity::MAV_SEVERITY_WARNING,
                                &format!("fence not taken: {e}"),
                            )));
                        }
                    });
                }
                Err(e) => self.say(Severity::Warning, &format!("fence: {e}")),
            }
        }
        if let Some(items) = self.mission.take_new_rally() {
            match mission_items::rally_from_items(&items, &self.items) {
                // Validated on upload (the same check): taken at once.
                Ok(points) => drop(self.handle.send(Request::SetRally(points))),
                Err(e) => self.say(Severity::Warning, &format!("rally points: {e}")),
            }
        }
        if let Some(items) = self.mission.take_new_mission() {
            match mission_items::to_steps(&items, &self.items) {
                Ok(steps) => {
                    let answer = self.handle.send(Request::SetMission(steps));
                    let link = self.link.clone();
                    tokio::spawn(async move {
                        if let Err(e) = answer.await {
                            link.broadcast(&MavMessage::STATUSTEXT(wire::statustext(
                                mav::MavSeverity::MAV_SEVERITY_WARNING,
                                &format!("mission not taken: {e}"),
                            )));
                        }
                    });
                }
                Err(e) => self.say(Severity::Warning, &format!("mission: {e}")),
            }
        }
    }

    fn on_event(&mut self, e: Event) {
        match e {
            Event::Text(sev, text) => self.say(sev, &text),
            Event::ItemReached(seq) => {
                self.link.broadcast(&MavMessage::MISSION_ITEM_REACHED(
                    mav::MISSION_ITEM_REACHED_DATA { seq },
                ));
            }
            Event::AttitudeGains(g) => {
                // The vehicle's gains, now the tuning's: tell every GCS what they are.
                let mut t = self.handle.snapshot().tuning;
                t.attitude = g;
                for i in params::attitude_indices() {
                    self.link.broadcast(&params::value(&t, i));
                }
            }
        }
    }

    fn say(&self, sev: Severity, text: &str) {
        self.link
            .broadcast(&MavMessage::STATUSTEXT(wire::statustext(
                severity(sev),
                text,
            )));
    }

    fn ack(&self, to: PeerId, header: &MavHeader, cmd: mav::MavCmd, r: mav::MavResult) {
        self.link
            .send_to(to, &MavMessage::COMMAND_ACK(commands::ack(cmd, r, header)));
    }

    #[allow(deprecated)] // legacy MISSION_ITEM / MISSION_REQUEST are still spoken
    fn on_message(&mut self, m: Inbound) {
        let Inbound {
            from,
            header,
            msg,
            auth,
        } = m;
        if let signing::Auth::Refused(why) = auth {
            // The link refused it (and counted it): say so, now and then; never act on it.
            let now = Instant::now();
            let due = self
                .last_refusal_text
                .is_none_or(|t| now.duration_since(t) >= REFUSAL_TEXT_INTERVAL);
            if due {
                self.last_refusal_text = Some(now);
                let c = self.link.counters().auth;
                self.say(
                    Severity::Warning,
                    &format!(
                        "refused {} {} {}/{} #{}",
                        why.as_str(),
                        msg.message_name(),
                        header.system_id,
                        header.component_id,
                        c.refused()
                    ),
                );
            }
            return;
        }
        self.peers_by_header
            .insert((header.system_id, header.component_id), from);
        match msg {
            MavMessage::COMMAND_LONG(c) => {
                self.on_command(from, header, commands::CommandIn::from_long(&c))
            }
            MavMessage::COMMAND_INT(c) => {
                self.on_command(from, header, commands::CommandIn::from_int(&c))
            }
            MavMessage::PARAM_REQUEST_LIST(p)
                if self.for_us(p.target_system, p.target_component) =>
            {
                let t = self.handle.snapshot().tuning;
                for v in params::list(&t) {
                    self.link.send_to(from, &v);
                }
            }
            MavMessage::PARAM_REQUEST_READ(p)
                if self.for_us(p.target_system, p.target_component) =>
            {
                let t = self.handle.snapshot().tuning;
                if let Some(v) = params::read(&t, &p) {
                    self.link.send_to(from, &v);
                }
            }
            MavMessage::PARAM_SET(p) if self.for_us(p.target_system, p.target_component) => {
                self.on_param_set(&p);
            }
            MavMessage::SYSTEM_TIME(t) => {
                let from = (header.system_id, header.component_id);
                if let Some(line) = self.clocks.take(from, &t, link::unix_us()) {
                    tracing::info!(target: "gcs", "{line}");
                }
            }
            MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_ACK(_)
            | MavMessage::MISSION_CLEAR_ALL(_)
            | MavMessage::MISSION_SET_CURRENT(_)
            | MavMessage::MISSION_REQUEST_PARTIAL_LIST(_)
            | MavMessage::MISSION_WRITE_PARTIAL_LIST(_) => {
                let set_current = match &msg {
                    MavMessage::MISSION_SET_CURRENT(d) => Some(d.seq),
                    _ => None,
                };
                for reply in self.mission.handle(Instant::now(), header, &msg) {
                    match reply {
                        // MISSION_CURRENT is news for every GCS.
                        MavMessage::MISSION_CURRENT(_) => {
                            self.link.broadcast(&reply);
                            if let Some(seq) = set_current {
                                self.handle.tell(Request::SetCurrent(seq));
                            }
                        }
                        _ => self.link.send_to(from, &reply),
                    }
                }
                self.take_new_mission();
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                match offboard::decode(&sp, self.link.system_id(), COMPONENT_ID) {
                    Ok(sp) => self.handle.tell(Request::Offboard(sp)),
                    Err(offboard::Refused::NotForUs) => {}
                    Err(e) => tracing::debug!(target: "gcs", "offboard setpoint refused: {e:?}"),
                }
            }
            #[allow(deprecated)]
            MavMessage::SET_MODE(m)
                if m.target_system == self.link.system_id() || m.target_system == 0 =>
            {
                if let Some(mode) = heartbeat::mode_from_custom(m.custom_mode) {
                    let answer = self.handle.send(Request::SetMode(mode));
                    tokio::spawn(async move {
                        let _ = answer.await;
                    });
                }
            }
            _ => {}
        }
    }

    /// The tuning PARAM_SET decisions build on: the commander's, or one sent but not yet seen.
    fn current_tuning(&self) -> crate::commander::Tuning {
        let snap = self.handle.snapshot().tuning;
        let mut pending = self
            .tuning_in_flight
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        match *pending {
            Some(t) if t != snap => t,
            _ => {
                *pending = None;
                snap
            }
        }
    }

    fn on_param_set(&mut self, p: &mav::PARAM_SET_DATA) {
        let t = self.current_tuning();
        match params::prepare_set(&t, p) {
            params::SetOutcome::Unknown(name) => {
                tracing::info!(target: "gcs", "PARAM_SET of unknown parameter {name:?}");
            }
            params::SetOutcome::Rejected { reply, reason } => {
                self.say(Severity::Warning, &format!("param rejected: {reason}"));
                self.link.broadcast(&reply);
            }
            params::SetOutcome::Apply { tuning, index } => {
                *self
                    .tuning_in_flight
                    .lock()
                    .unwrap_or_else(|e| e.into_inner()) = Some(tuning);
                let in_flight = self.tuning_in_flight.clone();
                let answer = self.handle.send(Request::Tune(tuning));
                let link = self.link.clone();
                tokio::spawn(async move {
                    let r = answer.await;
                    if r.is_err() {
                        *in_flight.lock().unwrap_or_else(|e| e.into_inner()) = None;
                    }
                    // The snapshot lags a tick behind the answer: report what was decided.
                    let now = if r.is_ok() { tuning } else { t };
                    if let Err(e) = &r {
                        link.broadcast(&MavMessage::STATUSTEXT(wire::statustext(
                            mav::MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("param rejected: {e}"),
                        )));
                    }
                    link.broadcast(&params::value(&now, index));
                });
            }
        }
    }

    fn on_command(&mut self, from: PeerId, header: MavHeader, c: commands::CommandIn) {
        if !c.for_us(self.link.system_id(), COMPONENT_ID) {
            return;
        }
        let snap = self.handle.snapshot();
        let reference = commands::Reference {
            origin: snap.origin,
            home: snap.home,
        };
        use mav::MavResult as R;
        let decoded = match connect::answer(&c) {
            None => commands::decode(&c, &reference),
            Some(connect::Answer::Stream(id)) => commands::Decoded::RequestMessage(id),
            Some(connect::Answer::Refuse(r)) => commands::Decoded::Ack(r),
            Some(connect::Answer::Send(msgs)) => {
                self.ack(from, &header, c.command, R::MAV_RESULT_ACCEPTED);
                for m in &msgs {
                    self.link.send_to(from, m);
                }
                return;
            }
        };
        match decoded {
            commands::Decoded::Commander(req) => {
                let answer = self.handle.send(req);
                let link = self.link.clone();
                let cmd = c.command;
                tokio::spawn(async move {
                    let mut answer = std::pin::pin!(answer);
                    let mut wait = commands::IN_PROGRESS_FIRST;
                    let r = loop {
                        match tokio::time::timeout(wait, &mut answer).await {
                            Ok(r) => break r,
                            Err(_) => {
                                let a = commands::in_progress(cmd, &header);
                                link.send_to(from, &MavMessage::COMMAND_ACK(a));
                                wait = commands::IN_PROGRESS_EVERY;
                            }
                        }
                    };
                    let result = commands::result_of(&r);
                    link.send_to(
                        from,
                        &MavMessage::COMMAND_ACK(commands::ack(cmd, result, &header)),
                    );
                    if let Err(e) = r {
                        link.broadcast(&MavMessage::STATUSTEXT(wire::statustext(
                            mav::MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("{cmd:?}: {e}").replace("MAV_CMD_", ""),
                        )));
                    }
                });
            }
            commands::Decoded::RequestMessage(id) => {
                match streams::build(id, &snap, &self.context()) {
                    Some(m) => {
                        self.ack(from, &header, c.command, R::MAV_RESULT_ACCEPTED);
                        self.link.send_to(from, &m);
                    }
                    None if streams::BUILDABLE.contains(&id) => {
                        self.ack(from, &header, c.command, R::MAV_RESULT_TEMPORARILY_REJECTED)
                    }
                    None => self.ack(from, &header, c.command, R::MAV_RESULT_UNSUPPORTED),
                }
            }
            commands::Decoded::SetInterval { id, interval_us } => {
                let now = Instant::now();
                let schedule = self
                    .streams
                    .entry(from.socket)
                    .or_insert_with(|| streams::Streams::new(now));
                let r = match schedule.set_interval(id, interval_us, now) {
                    Ok(()) => R::MAV_RESULT_ACCEPTED,
                    Err(streams::IntervalError::Unknown) => R::MAV_RESULT_UNSUPPORTED,
                    Err(streams::IntervalError::Invalid) => R::MAV_RESULT_DENIED,
                };
                self.ack(from, &header, c.command, r);
            }
            commands::Decoded::GetInterval(id) => {
                self.ack(from, &header, c.command, R::MAV_RESULT_ACCEPTED);
                self.link.send_to(
                    from,
                    &MavMessage::MESSAGE_INTERVAL(mav::MESSAGE_INTERVAL_DATA {
                        interval_us: self
                            .streams
                            .entry(from.socket)
                            .or_insert_with(|| streams::Streams::new(Instant::now()))
                            .interval_us(id),
                        message_id: id.min(u16::MAX as u32) as u16,
                    }),
                );
            }
            commands::Decoded::Ack(r) => self.ack(from, &header, c.command, r),
        }
    }

    /// The latest snapshot (for tests).
    pub fn snapshot(&self) -> Snapshot {
        self.handle.snapshot()
    }
}

impl Gcs {
    fn for_us(&self, system: u8, component: u8) -> bool {
        (system == self.link.system_id() || system == 0)
            && (component == COMPONENT_ID || component == 0)
    }
}

/// Which of `systems` (in order, their indices) a message addressed to `target_system` is
/// for, as a MAVLink router in front of several vehicles forwards it: 0, or no target at all
/// (a GCS HEARTBEAT, SYSTEM_TIME), is every vehicle; another id is that vehicle, or none.
pub fn route(msg: &MavMessage, systems: &[u8]) -> Vec<usize> {
    match msg.target_system_id() {
        None | Some(0) => (0..systems.len()).collect(),
        Some(t) => systems.iter().position(|&s| s == t).into_iter().collect(),
    }
}
