//! The GCS side of the mavlink.io mission protocol (upload) as a pure state machine, the
//! counterpart of the vehicle's [`MissionService`](super::mission_service): messages and a
//! clock value in, what to send and when it is over out; no socket and no clock of its own.
//! `quadpilot upload` (`app/upload.rs`) drives it over UDP; nothing here knows the command line.
//!
//! One client uploads one plan type (`MAV_MISSION_TYPE_MISSION`, `_FENCE` or `_RALLY`: the
//! spec's "same sequence of operations" for each): its `MISSION_COUNT` and items carry that
//! type, and only requests and ACKs of that type are its own. A `.plan`'s three parts are three
//! uploads in turn, each with its own ACK.
//!
//! [`MissionClient::start`] gives the `MISSION_COUNT` to send; then every message the vehicle
//! sends goes to [`MissionClient::handle`], and [`MissionClient::poll`] is called every few tens
//! of milliseconds for the retry timer. Each returns a [`Next`]: send a message, wait, done, or
//! failed.
//!
//! Protocol choices: each item the vehicle requests is sent as `MISSION_ITEM_INT`, also when it
//! asks with a legacy `MISSION_REQUEST`, as the spec now advises ("If MISSION_REQUEST is
//! received the system should instead respond with MISSION_ITEM_INT": MISSION_ITEM's float
//! latitude would cost ~0.5 m). We speak as system 255, component 190
//! (MAV_COMP_ID_MISSIONPLANNER, as QGC does). Whatever was sent last is resent after the spec's
//! default timeout (1500 ms) of silence, at most 5 times; then the upload fails with what it was
//! waiting for. An error `MISSION_ACK` fails it with the result and the vehicle's `STATUSTEXT`
//! reason, waiting [`REASON_WAIT`] for a text that follows the ACK. An accepted `MISSION_ACK`
//! before the last item was sent is someone else's (a previous upload) and is ignored.

// The legacy MISSION_REQUEST is understood.
#![allow(deprecated)]

use super::mission_service::{MissionItem, DEFAULT_TIMEOUT, MAX_RETRIES};
use mavlink::dialects::common::{MavMessage, MavMissionResult, MavMissionType, MISSION_COUNT_DATA};
use mavlink::MavHeader;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Our identity as a GCS.
pub const GCS_SYSTEM: u8 = 255;
pub const GCS_COMPONENT: u8 = 190;
/// How long after an error `MISSION_ACK` we wait for the `STATUSTEXT` that says why.
pub const REASON_WAIT: Duration = Duration::from_millis(200);

/// How an upload is done.
#[derive(Debug, Clone, Copy)]
pub struct UploadConfig {
    pub timeout: Duration,
    pub retries: u32,
    pub target_system: u8,
    pub target_component: u8,
}

impl Default for UploadConfig {
    fn default() -> Self {
        UploadConfig {
            timeout: DEFAULT_TIMEOUT,
            retries: MAX_RETRIES,
            target_system: 1,
            target_component: 1,
        }
    }
}

/// A completed upload.
#[derive(Debug, Clone, PartialEq)]
pub struct UploadOutcome {
    /// The plan type uploaded.
    pub mission_type: MavMissionType,
    pub items: usize,
    /// The vehicle's plan id (`MISSION_ACK.opaque_id`; 0 if it has none).
    pub opaque_id: u32,
    /// Messages we resent after a timeout.
    pub resends: u32,
    pub elapsed: Duration,
}

/// Why an upload failed, as the protocol sees it.
#[derive(Debug, Clone, PartialEq)]
pub enum Failure {
    /// An error `MISSION_ACK`, with the vehicle's `STATUSTEXT` if one came.
    Rejected {
        result: MavMissionResult,
        reason: Option<String>,
    },
    /// Silence after every retry.
    Timeout {
        waiting_for: String,
        tries: u32,
        timeout: Duration,
    },
    /// The vehicle asked for an item the mission does not have.
    BadRequest { seq: u16, count: usize },
}

/// What the driver does next. (A message is moved once per call; boxing it would buy nothing.)
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum Next {
    /// Send this message to the vehicle, then go on.
    Send(MavMessage),
    /// Nothing to send: go on receiving.
    Wait,
    /// The vehicle accepted the mission.
    Done(UploadOutcome),
    /// The upload is over without success.
    Failed(Failure),
}

/// What the uploader waits for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Waiting {
    FirstRequest,
    Next { last_sent: u16 },
}

/// The uploader's protocol state.
#[derive(Debug)]
pub struct MissionClient {
    mission_type: MavMissionType,
    items: Vec<MissionItem>,
    cfg: UploadConfig,
    started: Instant,
    waiting: Waiting,
    last_msg: MavMessage,
    deadline: Instant,
    /// Times the last message went out (1 = sent once).
    tries: u32,
    resends: u32,
    texts: Texts,
    /// After an error ACK without a reason yet: its result, and until when to wait for one.
    rejected: Option<(MavMissionResult, Instant)>,
}

impl MissionClient {
    /// Begin uploading `items` (seq 0..) as plan type `mission_type`; returns the client and
    /// the `MISSION_COUNT` to send. Zero items is a clear of that type on the vehicle.
    pub fn start(
        mission_type: MavMissionType,
        items: &[MissionItem],
        cfg: UploadConfig,
        now: Instant,
    ) -> (Self, MavMessage) {
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: cfg.target_system,
            target_component: cfg.target_component,
            mission_type,
            opaque_id: 0,
        });
        let client = MissionClient {
            mission_type,
            items: items.to_vec(),
            cfg,
            started: now,
            waiting: Waiting::FirstRequest,
            last_msg: count.clone(),
            deadline: now + cfg.timeout,
            tries: 1,
            resends: 0,
            texts: Texts::default(),
            rejected: None,
        };
        (client, count)
    }

    /// How many times the message last sent has gone out.
    pub fn tries(&self) -> u32 {
        self.tries
    }

    /// A message from the vehicle (the driver keeps only those from the vehicle's address).
    pub fn handle(&mut self, now: Instant, h: &MavHeader, msg: &MavMessage) -> Next {
        if self.rejected.is_some() {
            // Waiting for the reason of a rejection: only a STATUSTEXT matters now.
            if let MavMessage::STATUSTEXT(s) = msg {
                self.texts
                    .push(s.id, s.chunk_seq, s.text.to_str().unwrap_or(""));
                if let Some(reason) = self.texts.complete() {
                    return self.rejection(Some(reason));
                }
            }
            return Next::Wait;
        }
        if h.system_id != self.cfg.target_system as u32 {
            return Next::Wait;
        }
        let for_us =
            |ts: u8, tc: u8| (ts == GCS_SYSTEM || ts == 0) && (tc == GCS_COMPONENT || tc == 0);
        let mission = self.mission_type;
        let (seq, legacy) = match msg {
            MavMessage::STATUSTEXT(s) => {
                self.texts
                    .push(s.id, s.chunk_seq, s.text.to_str().unwrap_or(""));
                return Next::Wait;
            }
            MavMessage::MISSION_REQUEST_INT(r)
                if for_us(r.target_system, r.target_component) && r.mission_type == mission =>
            {
                (r.seq, false)
            }
            MavMessage::MISSION_REQUEST(r)
                if for_us(r.target_system, r.target_component) && r.mission_type == mission =>
            {
                (r.seq, true)
            }
            MavMessage::MISSION_ACK(a)
                if for_us(a.target_system, a.target_component) && a.mission_type == mission =>
            {
                return self.ack(now, a.mavtype, a.opaque_id);
            }
            _ => return Next::Wait,
        };
        self.answer(now, seq, legacy)
    }

    /// The retry timer: resend after a timeout of silence, give up after the retries.
    pub fn poll(&mut self, now: Instant) -> Next {
        if let Some((_, until)) = self.rejected {
            return if now >= until {
                let reason = self.texts.take();
                self.rejection(reason)
            } else {
                Next::Wait
            };
        }
        if now < self.deadline {
            return Next::Wait;
        }
        if self.tries > self.cfg.retries {
            return Next::Failed(Failure::Timeout {
                waiting_for: self.waiting_for(),
                tries: self.tries,
                timeout: self.cfg.timeout,
            });
        }
        self.tries += 1;
        self.resends += 1;
        self.deadline = now + self.cfg.timeout;
        Next::Send(self.last_msg.clone())
    }

    /// Send the requested item.
    fn answer(&mut self, now: Instant, seq: u16, legacy: bool) -> Next {
        let Some(item) = self.items.get(seq as usize) else {
            return Next::Failed(Failure::BadRequest {
                seq,
                count: self.items.len(),
            });
        };
        let mut item = *item;
        item.seq = seq;
        if legacy {
            tracing::debug!("answering MISSION_REQUEST {seq} with MISSION_ITEM_INT");
        }
        let mut wire = item.to_item_int(self.cfg.target_system, self.cfg.target_component);
        wire.mission_type = self.mission_type;
        let reply = MavMessage::MISSION_ITEM_INT(wire);
        self.last_msg = reply.clone();
        self.waiting = Waiting::Next { last_sent: seq };
        self.deadline = now + self.cfg.timeout;
        self.tries = 1;
        Next::Send(reply)
    }

    /// A `MISSION_ACK` for our upload.
    fn ack(&mut self, now: Instant, result: MavMissionResult, opaque_id: u32) -> Next {
        if result == MavMissionResult::MAV_MISSION_ACCEPTED {
            if !self.all_sent() {
                // An ACK for something else (e.g. a previous upload): not ours.
                return Next::Wait;
            }
            return Next::Done(UploadOutcome {
                mission_type: self.mission_type,
                items: self.items.len(),
                opaque_id,
                resends: self.resends,
                elapsed: now.saturating_duration_since(self.started),
            });
        }
        self.rejected = Some((result, now + REASON_WAIT));
        match self.texts.take() {
            Some(reason) => self.rejection(Some(reason)),
            // Let a STATUSTEXT sent right after the ACK arrive.
            None => Next::Wait,
        }
    }

    fn rejection(&mut self, reason: Option<String>) -> Next {
        let (result, _) = self.rejected.expect("rejected");
        Next::Failed(Failure::Rejected { result, reason })
    }

    /// Whether the last item has been sent (an empty mission: at once).
    fn all_sent(&self) -> bool {
        match self.waiting {
            Waiting::Next { last_sent } => last_sent as usize + 1 >= self.items.len(),
            Waiting::FirstRequest => self.items.is_empty(),
        }
    }

    fn waiting_for(&self) -> String {
        match self.waiting {
            Waiting::FirstRequest => "the first item request".to_string(),
            Waiting::Next { .. } if self.all_sent() => "the MISSION_ACK".to_string(),
            Waiting::Next { last_sent } => format!("the request for item {}", last_sent + 1),
        }
    }
}

/// STATUSTEXT reassembly (MAVLink 2 chunks share an id; id 0 is a whole text).
#[derive(Debug, Default)]
struct Texts {
    chunks: BTreeMap<(u16, u8), String>,
    last: Option<u16>,
    done: Option<String>,
}

impl Texts {
    fn push(&mut self, id: u16, chunk: u8, text: &str) {
        let text = text.trim_end_matches('\0');
        if id == 0 {
            self.done = Some(text.to_string());
            return;
        }
        self.chunks.insert((id, chunk), text.to_string());
        self.last = Some(id);
        if text.len() < 50 {
            self.done = Some(self.joined(id));
        }
    }

    fn joined(&self, id: u16) -> String {
        self.chunks
            .range((id, 0)..=(id, u8::MAX))
            .map(|(_, t)| t.as_str())
            .collect()
    }

    /// A whole text, once one has arrived.
    fn complete(&mut self) -> Option<String> {
        self.done.take()
    }

    /// A whole text, else what has arrived of the last one.
    fn take(&mut self) -> Option<String> {
        self.done
            .take()
            .or_else(|| self.last.map(|id| self.joined(id)))
    }
}

#[cfg(test)]
mod tests;
