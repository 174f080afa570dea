//! The mavlink.io mission microservice (<https://mavlink.io/en/services/mission.html>) as a pure
//! state machine: messages in, replies out, no sockets and no clock of its own (every call takes
//! `now`). The GCS link feeds it every mission message it receives with [`MissionService::handle`]
//! and sends the replies back to the sender; it calls [`MissionService::poll`] every few tens of
//! milliseconds for retries and timeouts. The mission executor takes new missions with
//! [`MissionService::take_new_mission`] and reports progress with
//! [`MissionService::set_current`].
//!
//! # Invariant
//! The stored mission changes only when an upload is **complete and validated** (or on a clear /
//! an upload of zero items, which the spec treats as a clear). Every other ending — an unsupported
//! frame or command, an invalid item, the validator's rejection, too many items, an impossible
//! sequence number, a cancel from the GCS, a second GCS, a GCS that goes silent — leaves it as it
//! was, and ends with a `MISSION_ACK` carrying the reason.
//!
//! # Spec choices (checked against the mavlink.io mission page and common.xml)
//! * **Timeouts and retries**: the page's recommended values — "Timeout (default): 1500 ms;
//!   Timeout (mission items): 250 ms; Retries (max): 5". During an upload the vehicle re-requests
//!   the expected item after [`ITEM_TIMEOUT`] and gives up after [`MAX_RETRIES`] re-requests
//!   with `MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED)`, dropping the partial upload ("if no
//!   response is received after a number of retries then the client must cancel the operation
//!   and return to an idle state").
//! * **Out of order**: "If an item is received out-of-sequence the expected item should be
//!   re-requested by the vehicle (the out-of-sequence item is dropped)" and "Out-of-sequence
//!   messages ... are recoverable, and are not treated as errors". An item *ahead* of the expected
//!   one is dropped and the expected one re-requested. A *duplicate* of an item already stored is
//!   dropped silently — its request is already in flight and the retry timer covers a loss;
//!   re-requesting on every duplicate would make a GCS that answers every request send every item
//!   twice for the rest of the upload. A sequence number that cannot exist (`seq >= count`) is an
//!   error: `MAV_MISSION_INVALID_SEQUENCE` and the upload ends.
//! * **Errors end the operation**: "Errors are considered unrecoverable. In an error is sent,
//!   both ends of the system should reset themselves to the idle state and the current state of
//!   the mission on the vehicle should be unaltered." A `MISSION_ACK` with any error code from
//!   the uploading GCS (normally `MAV_MISSION_OPERATION_CANCELLED`, the page's "Canceling
//!   Operations") cancels its upload; no reply is sent.
//! * **Legacy messages**: "Protocol implementations must also support MISSION_ITEM and
//!   MISSION_REQUEST in the same way." Uploads are answered in kind: a GCS that sends
//!   `MISSION_ITEM` is asked with `MISSION_REQUEST` for the rest of that upload and the next
//!   ones. For download, common.xml's definition of `MISSION_REQUEST` ("The response of the
//!   system to this message should be a MISSION_ITEM message") is followed, as PX4 does, rather
//!   than the page's newer advice to answer it with `MISSION_ITEM_INT`: legacy scripts wait for
//!   `MISSION_ITEM`. A GCS that ignores `MISSION_REQUEST_INT` would never send the first item, so
//!   while no item has arrived the re-requests alternate between `MISSION_REQUEST_INT` (first
//!   request and odd retries) and `MISSION_REQUEST` (even retries).
//! * **Coordinates** (the page's "Frames & Positional Information"): in `MISSION_ITEM_INT`, global
//!   frames carry degrees × 1e7 and local frames "position in meters x 1E4"; `MAV_FRAME_MISSION`
//!   values are sent as-is; since 2024 common.xml makes `MAV_FRAME_GLOBAL` in `*_INT` messages a
//!   synonym of `MAV_FRAME_GLOBAL_INT`, so every global frame is degE7 there. `MISSION_ITEM`
//!   (float) carries every value as-is. [`MissionItem`]
//!   holds decoded values: degrees, or metres as on the wire (NED for `MAV_FRAME_LOCAL_NED`).
//! * **Mission types**: "The mission types must be stored and handled separately/independently"
//!   with "the same sequence of operations": `MAV_MISSION_TYPE_MISSION` always, and
//!   `MAV_MISSION_TYPE_FENCE` when the owner supplies a fence validator
//!   ([`MissionService::with_fence`]) — one [`Plan`] slot each, served by the same upload,
//!   download, retry and timeout machinery (one upload at a time, whatever its type). Fence
//!   items are checked on arrival by [`check_fence_item`] (`NAV_FENCE_POLYGON_VERTEX_*` with the
//!   vertex count in param 1, `NAV_FENCE_CIRCLE_*` with the radius in param 1; global and local
//!   frames) and as a whole by the validator (polygons ≥ 3 consecutive vertices with one
//!   count, not self-intersecting: [`crate::fence`]); `MAV_MISSION_TYPE_RALLY` likewise when
//!   the owner supplies a rally validator ([`MissionService::with_rally`]): items checked on
//!   arrival by [`check_rally_item`] (`MAV_CMD_NAV_RALLY_POINT`, global and local frames) and
//!   as a whole by the validator (each point inside the bounds, clear of the blocks). They are
//!   stored and served only: RTL still returns home. A plan type not stored behaves as PX4 does
//!   for one: a download is an empty list (`MISSION_COUNT` 0), a clear or
//!   an upload of zero items is accepted, an upload of one or more items is refused with
//!   `MAV_MISSION_UNSUPPORTED`. `MISSION_CLEAR_ALL` with `MAV_MISSION_TYPE_ALL` clears every
//!   stored plan. `MISSION_CURRENT.fence_id` is the stored fence's plan id.
//! * **Plan ids**: `MISSION_ACK.opaque_id`, `MISSION_COUNT.opaque_id` and
//!   `MISSION_CURRENT.mission_id`/`fence_id` carry a 32-bit FNV-1a hash of the stored items (never 0 for a
//!   non-empty mission; 0 when there is none, as common.xml asks).
//! * **One upload at a time**: while one GCS uploads, another GCS's `MISSION_COUNT`, items or
//!   `MISSION_CLEAR_ALL` get `MAV_MISSION_DENIED`. The same GCS sending `MISSION_COUNT` again
//!   restarts its upload. Downloads never block anything: each downloading GCS reads a snapshot
//!   of the mission taken at its `MISSION_REQUEST_LIST`.
//! * **Set current**: `MISSION_SET_CURRENT` is answered with `MISSION_CURRENT` on success and a
//!   `STATUSTEXT` on failure ("On success, the Drone must broadcast a MISSION_CURRENT ... On
//!   failure ... a STATUSTEXT"). The link should broadcast `MISSION_CURRENT` replies.
//! * **Partial lists** (`MISSION_REQUEST_PARTIAL_LIST`, `MISSION_WRITE_PARTIAL_LIST`, "not an
//!   official/standardised part of the mission service"): `MAV_MISSION_UNSUPPORTED`.
//! * **Addressing**: messages whose target system is neither ours nor 0 (broadcast), or whose
//!   target component is neither ours nor 0, are ignored and counted.
//! * A rejection's reason is also returned as a `STATUSTEXT` after the `MISSION_ACK`, so the GCS
//!   operator sees *why* (QGC shows STATUSTEXT).
//!
//! Commands the `mavlink` crate does not know fail to parse before they reach this module, so
//! `MAV_MISSION_UNSUPPORTED` here means a known `MAV_CMD` that quadpilot does not fly
//! ([`SUPPORTED_COMMANDS`]).

// The legacy MISSION_ITEM / MISSION_REQUEST (deprecated in common.xml since 2020) and the `_INT`
// frame names (superseded in 2024) are part of what this service must speak.
#![allow(deprecated)]

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MavSeverity, MissionState,
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA, MISSION_REQUEST_DATA,
    MISSION_REQUEST_INT_DATA, MISSION_REQUEST_PARTIAL_LIST_DATA, MISSION_WRITE_PARTIAL_LIST_DATA,
    STATUSTEXT_DATA,
};
use mavlink::MavHeader;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The spec's default timeout (operations other than item transfer).
pub const DEFAULT_TIMEOUT: Duration = Duration::from_millis(1500);
/// The spec's timeout for mission items: how long the vehicle waits for a requested item.
pub const ITEM_TIMEOUT: Duration = Duration::from_millis(250);
/// The spec's maximum number of retries.
pub const MAX_RETRIES: u32 = 5;
/// Default mission capacity; a larger `MISSION_COUNT` gets `MAV_MISSION_NO_SPACE`.
pub const DEFAULT_MAX_ITEMS: u16 = 512;

/// The mission items quadpilot flies.
pub const SUPPORTED_COMMANDS: &[MavCmd] = &[
    MavCmd::MAV_CMD_NAV_WAYPOINT,
    MavCmd::MAV_CMD_NAV_TAKEOFF,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MavCmd::MAV_CMD_NAV_LOITER_TIME,
    MavCmd::MAV_CMD_NAV_LOITER_UNLIM,
    MavCmd::MAV_CMD_NAV_DELAY,
    MavCmd::MAV_CMD_DO_CHANGE_SPEED,
    MavCmd::MAV_CMD_DO_JUMP,
    MavCmd::MAV_CMD_DO_SET_ROI_LOCATION,
    MavCmd::MAV_CMD_DO_SET_ROI_NONE,
    MavCmd::MAV_CMD_DO_SET_ROI,
    MavCmd::MAV_CMD_CONDITION_YAW,
];

/// The frames a mission item may use. Global frames are mapped through the mission's geodetic
/// origin; `MAV_FRAME_MISSION` is for items without a position (speed changes, RTL).
pub const SUPPORTED_FRAMES: &[MavFrame] = &[
    MavFrame::MAV_FRAME_MISSION,
    MavFrame::MAV_FRAME_GLOBAL,
    MavFrame::MAV_FRAME_GLOBAL_INT,
    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    MavFrame::MAV_FRAME_LOCAL_NED,
    MavFrame::MAV_FRAME_LOCAL_ENU,
];

/// Our identity on the GCS link (DESIGN §3: system 1, component 1).
pub const VEHICLE_SYSTEM: u8 = 1;
pub const VEHICLE_COMPONENT: u8 = 1;

/// The one mission-item type and its wire codec live with the item checks ([`super::mission_items`]).
pub use super::mission_items::{is_global, is_local, MissionItem};

/// Why a mission (or one item) is refused: the `MISSION_ACK` result and a human reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason} ({result:?})")]
pub struct MissionRejection {
    pub result: MavMissionResult,
    pub reason: String,
}

impl MissionRejection {
    pub fn new(result: MavMissionResult, reason: impl Into<String>) -> Self {
        MissionRejection {
            result,
            reason: reason.into(),
        }
    }
}

/// The validator the owner supplies: checks a complete mission (e.g. waypoints inside the
/// bounds and outside every block) before it replaces the stored one.
pub type Validator = Box<dyn Fn(&[MissionItem]) -> Result<(), MissionRejection> + Send>;

/// What happened, by cause (for STATUS reports and tests).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MissionCounters {
    /// `MISSION_COUNT` (mission type, count ≥ 1) that started an upload.
    pub uploads_started: u64,
    /// Uploads that completed, validated and replaced the mission.
    pub uploads_accepted: u64,
    /// Uploads we ended with an error ACK: unsupported frame/command, invalid item, validator
    /// rejection, no space, impossible sequence number, unsupported mission type.
    pub rejected: u64,
    /// Of `rejected`: the validator's rejections.
    pub validator_rejections: u64,
    /// Of `rejected`: `MAV_MISSION_NO_SPACE`.
    pub no_space: u64,
    /// Uploads the GCS cancelled (error `MISSION_ACK` mid-upload, or a clear).
    pub cancelled: u64,
    /// Uploads given up after the retries (the GCS went silent).
    pub timeouts: u64,
    /// Item re-requests sent by the retry timer.
    pub retries: u64,
    /// Uploads restarted by a second `MISSION_COUNT` from the same GCS.
    pub restarts: u64,
    /// `MAV_MISSION_DENIED` answers to a second GCS.
    pub denied: u64,
    /// Items ahead of the expected one (dropped, expected one re-requested).
    pub out_of_sequence: u64,
    /// Items already stored (dropped silently).
    pub duplicates: u64,
    /// Items with no upload in progress (answered `MAV_MISSION_ERROR`, or the final ACK again
    /// for a repeat of the last item).
    pub unexpected_items: u64,
    /// `MISSION_REQUEST_LIST` answered.
    pub downloads_started: u64,
    /// Downloads the GCS finished with `MISSION_ACK(ACCEPTED)`.
    pub downloads_completed: u64,
    /// Download sessions dropped for inactivity.
    pub download_timeouts: u64,
    /// Mission clears (`MISSION_CLEAR_ALL` or an upload of zero items).
    pub clears: u64,
    /// `MISSION_SET_CURRENT` accepted.
    pub set_current: u64,
    /// Messages addressed to another system or component.
    pub wrong_target: u64,
    /// Well-addressed mission messages that fit no operation (ignored or answered with an error).
    pub ignored: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct Peer {
    system: u32,
    component: u8,
}

impl Peer {
    fn of(h: &MavHeader) -> Self {
        Peer {
            system: h.system_id,
            component: h.component_id,
        }
    }
    fn header(&self) -> MavHeader {
        MavHeader {
            system_id: self.system,
            component_id: self.component,
            sequence: 0,
        }
    }
    fn sys(&self) -> u8 {
        self.system as u8
    }
}

#[derive(Debug)]
struct Upload {
    peer: Peer,
    /// Which plan is uploaded (mission, fence).
    kind: Kind,
    count: u16,
    items: Vec<MissionItem>,
    /// Ask with `MISSION_REQUEST` instead of `MISSION_REQUEST_INT`.
    legacy: bool,
    got_item: bool,
    last_request: Instant,
    retries: u32,
}

impl Upload {
    fn expected(&self) -> u16 {
        self.items.len() as u16
    }
}

#[derive(Debug)]
struct Download {
    kind: Kind,
    snapshot: Arc<[MissionItem]>,
    last_activity: Instant,
}

/// How the last upload ended, to answer a GCS that repeats its last item because our final
/// ACK was lost.
#[derive(Debug, Clone, Copy)]
struct Finished {
    peer: Peer,
    /// The plan type it uploaded (a repeated item of another type is no repeat).
    kind: Kind,
    last_seq: u16,
    result: MavMissionResult,
    opaque_id: u32,
}

/// The plan types the service can store, as indices of [`MissionService::plans`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Mission = 0,
    Fence = 1,
    Rally = 2,
}

impl Kind {
    fn of(t: MavMissionType) -> Option<Kind> {
        match t {
            MavMissionType::MAV_MISSION_TYPE_MISSION => Some(Kind::Mission),
            MavMissionType::MAV_MISSION_TYPE_FENCE => Some(Kind::Fence),
            MavMissionType::MAV_MISSION_TYPE_RALLY => Some(Kind::Rally),
            _ => None,
        }
    }

    fn wire(self) -> MavMissionType {
        match self {
            Kind::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
            Kind::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
            Kind::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Kind::Mission => "mission",
            Kind::Fence => "fence",
            Kind::Rally => "rally points",
        }
    }
}

/// One stored plan (the mission, the fence): the same transaction machinery serves them all.
struct Plan {
    /// `None`: this plan type is not stored (PX4's behaviour for it, module doc).
    validate: Option<Validator>,
    /// The per-item check on arrival.
    check: fn(&MissionItem) -> Result<(), MissionRejection>,
    items: Arc<[MissionItem]>,
    opaque_id: u32,
    /// Stored since the executor last took it.
    new: Option<Vec<MissionItem>>,
}

impl Plan {
    fn new(
        validate: Option<Validator>,
        check: fn(&MissionItem) -> Result<(), MissionRejection>,
    ) -> Plan {
        Plan {
            validate,
            check,
            items: Arc::from(Vec::new()),
            opaque_id: 0,
            new: None,
        }
    }
}

/// At most this many peers are remembered (download sessions, legacy peers).
const MAX_PEERS: usize = 32;

/// The mission microservice. See the module documentation.
pub struct MissionService {
    /// The mission, the fence and the rally points, by [`Kind`].
    plans: [Plan; 3],
    system: u8,
    component: u8,
    max_items: u16,
    item_timeout: Duration,
    max_retries: u32,
    download_timeout: Duration,
    current: u16,
    state: Option<(MissionState, u8)>,
    upload: Option<Upload>,
    downloads: HashMap<Peer, Download>,
    legacy_peers: HashSet<Peer>,
    finished: Option<Finished>,
    last_rejection: Option<MissionRejection>,
    text_id: u16,
    counters: MissionCounters,
}

impl std::fmt::Debug for MissionService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MissionService")
            .field("items", &self.plans[0].items.len())
            .field("fence", &self.plans[1].items.len())
            .field("current", &self.current)
            .field("upload", &self.upload)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl MissionService {
    /// A service for system 1 component 1 with the spec's timeouts, an empty mission and
    /// `validate` as the last check before a complete upload replaces the mission.
    pub fn new(validate: Validator) -> Self {
        MissionService {
            plans: [
                Plan::new(Some(validate), check_item),
                Plan::new(None, check_fence_item),
                Plan::new(None, check_rally_item),
            ],
            system: VEHICLE_SYSTEM,
            component: VEHICLE_COMPONENT,
            max_items: DEFAULT_MAX_ITEMS,
            item_timeout: ITEM_TIMEOUT,
            max_retries: MAX_RETRIES,
            download_timeout: DEFAULT_TIMEOUT * (MAX_RETRIES + 1),
            current: 0,
            state: None,
            upload: None,
            downloads: HashMap::new(),
            legacy_peers: HashSet::new(),
            finished: None,
            last_rejection: None,
            text_id: 0,
            counters: MissionCounters::default(),
        }
    }

    /// Answer as another system/component.
    pub fn with_ids(mut self, system: u8, component: u8) -> Self {
        self.system = system;
        self.component = component;
        self
    }

    /// Mission capacity (a larger `MISSION_COUNT` gets `MAV_MISSION_NO_SPACE`).
    pub fn with_max_items(mut self, max_items: u16) -> Self {
        self.max_items = max_items;
        self
    }

    /// Item timeout and retry count for uploads (defaults: the spec's 250 ms and 5).
    pub fn with_timeouts(mut self, item_timeout: Duration, max_retries: u32) -> Self {
        self.item_timeout = item_timeout;
        self.max_retries = max_retries;
        self
    }

    /// Start with this mission (e.g. from the mission file), without validation.
    pub fn with_mission(mut self, items: Vec<MissionItem>) -> Self {
        self.install(Kind::Mission, items);
        self.plans[0].new = None;
        self
    }

    /// Store geofences (`MAV_MISSION_TYPE_FENCE`) too, each complete upload checked by
    /// `validate` (after [`check_fence_item`] on every item) before it replaces the fence.
    pub fn with_fence(mut self, validate: Validator) -> Self {
        self.plans[Kind::Fence as usize].validate = Some(validate);
        self
    }

    /// Store rally points (`MAV_MISSION_TYPE_RALLY`) too, each complete upload checked by
    /// `validate` (after [`check_rally_item`] on every item) before it replaces them.
    pub fn with_rally(mut self, validate: Validator) -> Self {
        self.plans[Kind::Rally as usize].validate = Some(validate);
        self
    }

    /// The stored rally points (empty when there are none or they are not stored).
    pub fn rally(&self) -> &[MissionItem] {
        &self.plans[Kind::Rally as usize].items
    }

    /// The stored mission.
    pub fn mission(&self) -> &[MissionItem] {
        &self.plans[0].items
    }

    /// The stored fence (empty when there is none or fences are not stored).
    pub fn fence(&self) -> &[MissionItem] {
        &self.plans[Kind::Fence as usize].items
    }

    /// The mission stored since the last call, once: after a validated upload, or an empty
    /// list after a clear.
    pub fn take_new_mission(&mut self) -> Option<Vec<MissionItem>> {
        self.plans[0].new.take()
    }

    /// The fence stored since the last call, once (as [`Self::take_new_mission`]).
    pub fn take_new_fence(&mut self) -> Option<Vec<MissionItem>> {
        self.plans[Kind::Fence as usize].new.take()
    }

    /// The rally points stored since the last call, once (as [`Self::take_new_mission`]).
    pub fn take_new_rally(&mut self) -> Option<Vec<MissionItem>> {
        self.plans[Kind::Rally as usize].new.take()
    }

    /// The plan id of the stored fence (0: none).
    pub fn fence_id(&self) -> u32 {
        self.plans[Kind::Fence as usize].opaque_id
    }

    /// The executor reports the item it is on (`seq == len` marks the end of the mission).
    /// Larger values are ignored.
    pub fn set_current(&mut self, seq: u16) {
        if (seq as usize) <= self.mission().len() {
            self.current = seq;
        }
    }

    pub fn current(&self) -> u16 {
        self.current
    }

    pub fn counters(&self) -> &MissionCounters {
        &self.counters
    }

    /// The plan id of the stored mission (0: none).
    pub fn opaque_id(&self) -> u32 {
        self.plans[0].opaque_id
    }

    /// The last rejection of an upload (for STATUSTEXT and logs).
    pub fn last_rejection(&self) -> Option<&MissionRejection> {
        self.last_rejection.as_ref()
    }

    /// Whether an upload is in progress.
    pub fn upload_in_progress(&self) -> bool {
        self.upload.is_some()
    }

    /// The executor's state for `MISSION_CURRENT` (`mission_state`, `mission_mode`: 1 in
    /// mission mode, 2 suspended). Reset to "not started" when a new mission is stored.
    pub fn set_mission_state(&mut self, state: MissionState, mission_mode: u8) {
        self.state = Some((state, mission_mode));
    }

    /// `MISSION_CURRENT` for the telemetry stream (and the answer to `MISSION_SET_CURRENT`).
    pub fn mission_current(&self) -> MISSION_CURRENT_DATA {
        let mission = self.mission();
        let (state, mode) = match (self.state, mission.is_empty()) {
            (_, true) => (MissionState::MISSION_STATE_NO_MISSION, 0),
            (Some(s), false) => s,
            (None, false) => (MissionState::MISSION_STATE_NOT_STARTED, 0),
        };
        MISSION_CURRENT_DATA {
            seq: self.current,
            total: if mission.is_empty() {
                u16::MAX
            } else {
                mission.len() as u16
            },
            mission_state: state,
            mission_mode: mode,
            mission_id: self.plans[0].opaque_id,
            fence_id: self.fence_id(),
            rally_points_id: 0,
        }
    }

    /// Handle one message from `from`; returns the replies to send back to `from`.
    pub fn handle(&mut self, now: Instant, from: MavHeader, msg: &MavMessage) -> Vec<MavMessage> {
        let peer = Peer::of(&from);
        let Some((ts, tc)) = mission_target(msg) else {
            return Vec::new();
        };
        if !((ts == self.system || ts == 0) && (tc == self.component || tc == 0)) {
            self.counters.wrong_target += 1;
            return Vec::new();
        }
        match msg {
            MavMessage::MISSION_COUNT(d) => self.on_count(now, peer, d.count, d.mission_type),
            MavMessage::MISSION_ITEM_INT(d) => {
                let item = MissionItem::from_item_int(d);
                self.on_item(now, peer, item, d.mission_type, false)
            }
            MavMessage::MISSION_ITEM(d) => {
                let item = MissionItem::from_item(d);
                self.on_item(now, peer, item, d.mission_type, true)
            }
            MavMessage::MISSION_REQUEST_LIST(d) => self.on_request_list(now, peer, d.mission_type),
            MavMessage::MISSION_REQUEST_INT(d) => {
                self.on_request(now, peer, d.seq, d.mission_type, false)
            }
            MavMessage::MISSION_REQUEST(d) => {
                self.on_request(now, peer, d.seq, d.mission_type, true)
            }
            MavMessage::MISSION_ACK(d) => self.on_ack(peer, d.mavtype, d.mission_type),
            MavMessage::MISSION_CLEAR_ALL(d) => self.on_clear(peer, d.mission_type),
            MavMessage::MISSION_SET_CURRENT(d) => self.on_set_current(d.seq),
            MavMessage::MISSION_REQUEST_PARTIAL_LIST(MISSION_REQUEST_PARTIAL_LIST_DATA {
                mission_type,
                ..
            })
            | MavMessage::MISSION_WRITE_PARTIAL_LIST(MISSION_WRITE_PARTIAL_LIST_DATA {
                mission_type,
                ..
            }) => {
                self.counters.ignored += 1;
                let unsupported = MavMissionResult::MAV_MISSION_UNSUPPORTED;
                vec![self.ack(peer, unsupported, *mission_type, 0)]
            }
            _ => Vec::new(),
        }
    }

    /// Retries and timeouts due at `now`, each with the peer to send it to.
    pub fn poll(&mut self, now: Instant) -> Vec<(MavHeader, MavMessage)> {
        let mut out = Vec::new();
        let give_up = match &mut self.upload {
            Some(up) if now.saturating_duration_since(up.last_request) >= self.item_timeout => {
                if up.retries >= self.max_retries {
                    true
                } else {
                    up.retries += 1;
                    if !up.got_item {
                        // A GCS that ignores MISSION_REQUEST_INT never sends the first item:
                        // alternate the request kind until one arrives (module docs).
                        up.legacy = up.retries % 2 == 0;
                    }
                    up.last_request = now;
                    self.counters.retries += 1;
                    let (peer, seq, legacy, kind) = (up.peer, up.expected(), up.legacy, up.kind);
                    out.push((peer.header(), self.request(peer, seq, legacy, kind)));
                    false
                }
            }
            _ => false,
        };
        if give_up {
            if let Some(up) = self.upload.take() {
                self.counters.timeouts += 1;
                let reason = format!(
                    "{} upload timed out waiting for item {} of {}; old {} kept",
                    up.kind.name(),
                    up.expected(),
                    up.count,
                    up.kind.name()
                );
                tracing::warn!("{reason}");
                let ack = self.ack(
                    up.peer,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                    up.kind.wire(),
                    0,
                );
                out.push((up.peer.header(), ack));
                out.push((
                    up.peer.header(),
                    statustext(MavSeverity::MAV_SEVERITY_WARNING, &reason),
                ));
            }
        }
        let timeout = self.download_timeout;
        let before = self.downloads.len();
        self.downloads
            .retain(|_, d| now.saturating_duration_since(d.last_activity) < timeout);
        self.counters.download_timeouts += (before - self.downloads.len()) as u64;
        out
    }

    // ------------------------------------------------------------------------------------------
    // Upload
    // ------------------------------------------------------------------------------------------

    fn on_count(
        &mut self,
        now: Instant,
        peer: Peer,
        count: u16,
        mission_type: MavMissionType,
    ) -> Vec<MavMessage> {
        use MavMissionResult::*;
        let kind = match Kind::of(mission_type) {
            Some(k) if self.plans[k as usize].validate.is_some() => k,
            _ => {
                if count == 0 {
                    return vec![self.ack(peer, MAV_MISSION_ACCEPTED, mission_type, 0)];
                }
                self.counters.rejected += 1;
                return self.reject(
                    peer,
                    mission_type,
                    MissionRejection::new(
                        MAV_MISSION_UNSUPPORTED,
                        format!("{mission_type:?} is not supported"),
                    ),
                );
            }
        };
        if let Some(up) = &self.upload {
            if up.peer != peer {
                self.counters.denied += 1;
                return vec![self.ack(peer, MAV_MISSION_DENIED, mission_type, 0)];
            }
            // The same GCS starts over: drop its partial upload.
            self.counters.restarts += 1;
            self.upload = None;
        }
        if count > self.max_items {
            self.counters.rejected += 1;
            self.counters.no_space += 1;
            let max = self.max_items;
            return self.reject(
                peer,
                mission_type,
                MissionRejection::new(
                    MAV_MISSION_NO_SPACE,
                    format!(
                        "{} of {count} items exceeds the capacity of {max}",
                        kind.name()
                    ),
                ),
            );
        }
        if count == 0 {
            // "Uploading an empty mission ... has the same effect as clearing the mission."
            self.clear(kind);
            self.finished = None;
            return vec![self.ack(peer, MAV_MISSION_ACCEPTED, mission_type, 0)];
        }
        self.counters.uploads_started += 1;
        let legacy = self.legacy_peers.contains(&peer);
        self.upload = Some(Upload {
            peer,
            kind,
            count,
            items: Vec::with_capacity(count as usize),
            legacy,
            got_item: false,
            last_request: now,
            retries: 0,
        });
        vec![self.request(peer, 0, legacy, kind)]
    }

    fn on_item(
        &mut self,
        now: Instant,
        peer: Peer,
        item: MissionItem,
        mission_type: MavMissionType,
        legacy: bool,
    ) -> Vec<MavMessage> {
        use MavMissionResult::*;
        let Some(up) = self.upload.as_mut() else {
            return self.item_without_upload(peer, item, mission_type);
        };
        if up.peer != peer {
            self.counters.denied += 1;
            return vec![self.ack(peer, MAV_MISSION_DENIED, mission_type, 0)];
        }
        if Kind::of(mission_type) != Some(up.kind) {
            // Not part of the transfer in progress (another plan type).
            self.counters.ignored += 1;
            return Vec::new();
        }
        let kind = up.kind;
        up.legacy = legacy;
        up.got_item = true;
        if legacy {
            self.legacy_peers.insert(peer);
            trim(&mut self.legacy_peers);
        } else {
            self.legacy_peers.remove(&peer);
        }
        let expected = up.expected();
        if item.seq >= up.count {
            let count = up.count;
            self.upload = None;
            self.counters.rejected += 1;
            return self.reject(
                peer,
                mission_type,
                MissionRejection::new(
                    MAV_MISSION_INVALID_SEQUENCE,
                    format!(
                        "{} item {} does not exist in a {} of {count}",
                        kind.name(),
                        item.seq,
                        kind.name()
                    ),
                ),
            );
        }
        if item.seq < expected {
            self.counters.duplicates += 1;
            return Vec::new();
        }
        if item.seq > expected {
            self.counters.out_of_sequence += 1;
            up.last_request = now;
            return vec![self.request(peer, expected, legacy, kind)];
        }
        if let Err(rej) = (self.plans[kind as usize].check)(&item) {
            self.upload = None;
            self.counters.rejected += 1;
            return self.finish_rejected(peer, item.seq, kind, rej);
        }
        up.items.push(item);
        up.retries = 0;
        up.last_request = now;
        if up.items.len() < up.count as usize {
            return vec![self.request(peer, expected + 1, legacy, kind)];
        }
        // Complete: validate, then replace the mission.
        let Some(up) = self.upload.take() else {
            return Vec::new();
        };
        let last_seq = item.seq;
        let verdict = match &self.plans[kind as usize].validate {
            Some(validate) => validate(&up.items),
            None => Ok(()),
        };
        if let Err(rej) = verdict {
            self.counters.rejected += 1;
            self.counters.validator_rejections += 1;
            return self.finish_rejected(peer, last_seq, kind, rej);
        }
        self.install(kind, up.items);
        self.counters.uploads_accepted += 1;
        let id = self.plans[kind as usize].opaque_id;
        self.finished = Some(Finished {
            peer,
            kind,
            last_seq,
            result: MAV_MISSION_ACCEPTED,
            opaque_id: id,
        });
        vec![self.ack(peer, MAV_MISSION_ACCEPTED, mission_type, id)]
    }

    fn item_without_upload(
        &mut self,
        peer: Peer,
        item: MissionItem,
        mission_type: MavMissionType,
    ) -> Vec<MavMessage> {
        self.counters.unexpected_items += 1;
        if let Some(f) = self.finished {
            if f.peer == peer && f.last_seq == item.seq && f.kind.wire() == mission_type {
                // Our final ACK was lost and the GCS repeats its last item: ACK again.
                return vec![self.ack(peer, f.result, mission_type, f.opaque_id)];
            }
        }
        vec![self.ack(peer, MavMissionResult::MAV_MISSION_ERROR, mission_type, 0)]
    }

    fn finish_rejected(
        &mut self,
        peer: Peer,
        last_seq: u16,
        kind: Kind,
        rej: MissionRejection,
    ) -> Vec<MavMessage> {
        self.finished = Some(Finished {
            peer,
            kind,
            last_seq,
            result: rej.result,
            opaque_id: 0,
        });
        self.reject(peer, kind.wire(), rej)
    }

    fn reject(
        &mut self,
        peer: Peer,
        mission_type: MavMissionType,
        rej: MissionRejection,
    ) -> Vec<MavMessage> {
        let what = match Kind::of(mission_type) {
            Some(Kind::Fence) => "Fence",
            Some(Kind::Rally) => "Rally points",
            _ => "Mission",
        };
        tracing::warn!("{what} upload rejected: {rej}");
        self.text_id = self.text_id.wrapping_add(1).max(1);
        let mut out = vec![self.ack(peer, rej.result, mission_type, 0)];
        out.extend(statustext_chunks(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("{what} rejected: {}", rej.reason),
            self.text_id,
        ));
        self.last_rejection = Some(rej);
        out
    }

    fn install(&mut self, kind: Kind, mut items: Vec<MissionItem>) {
        for it in &mut items {
            it.current = false;
        }
        let plan = &mut self.plans[kind as usize];
        plan.opaque_id = plan_id(&items);
        plan.items = Arc::from(items.clone());
        plan.new = Some(items);
        if kind == Kind::Mission {
            self.current = 0;
            self.state = None;
        }
    }

    fn clear(&mut self, kind: Kind) {
        self.counters.clears += 1;
        self.install(kind, Vec::new());
    }

    // ------------------------------------------------------------------------------------------
    // Download
    // ------------------------------------------------------------------------------------------

    fn on_request_list(
        &mut self,
        now: Instant,
        peer: Peer,
        mission_type: MavMissionType,
    ) -> Vec<MavMessage> {
        let (count, opaque_id) = match Kind::of(mission_type) {
            Some(kind) if self.plans[kind as usize].validate.is_some() => {
                let plan = &self.plans[kind as usize];
                let (snapshot, id) = (plan.items.clone(), plan.opaque_id);
                self.counters.downloads_started += 1;
                if !self.downloads.contains_key(&peer) && self.downloads.len() >= MAX_PEERS {
                    // Forget the least recently active session.
                    if let Some(oldest) = self
                        .downloads
                        .iter()
                        .min_by_key(|(_, d)| d.last_activity)
                        .map(|(p, _)| *p)
                    {
                        self.downloads.remove(&oldest);
                    }
                }
                let count = snapshot.len() as u16;
                self.downloads.insert(
                    peer,
                    Download {
                        kind,
                        snapshot,
                        last_activity: now,
                    },
                );
                (count, id)
            }
            // A plan type not stored: an empty list.
            Some(_) => (0, 0),
            None => {
                self.counters.ignored += 1;
                return vec![self.ack(peer, MavMissionResult::MAV_MISSION_ERROR, mission_type, 0)];
            }
        };
        vec![MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count,
            target_system: peer.sys(),
            target_component: peer.component,
            mission_type,
            opaque_id,
        })]
    }

    fn on_request(
        &mut self,
        now: Instant,
        peer: Peer,
        seq: u16,
        mission_type: MavMissionType,
        legacy: bool,
    ) -> Vec<MavMessage> {
        // Plan types not stored have empty lists. A GCS that asks without
        // MISSION_REQUEST_LIST reads the stored plan.
        let kind = Kind::of(mission_type).filter(|k| self.plans[*k as usize].validate.is_some());
        let items = kind.map(|kind| match self.downloads.get_mut(&peer) {
            Some(d) if d.kind == kind => {
                d.last_activity = now;
                d.snapshot.clone()
            }
            _ => self.plans[kind as usize].items.clone(),
        });
        let Some(mut item) = items.and_then(|items| items.get(seq as usize).copied()) else {
            self.counters.ignored += 1;
            return vec![self.ack(
                peer,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                mission_type,
                0,
            )];
        };
        item.seq = seq;
        item.current = kind == Some(Kind::Mission) && seq == self.current;
        if legacy {
            self.legacy_peers.insert(peer);
            trim(&mut self.legacy_peers);
            let mut d = item.to_item(peer.sys(), peer.component);
            d.mission_type = mission_type;
            vec![MavMessage::MISSION_ITEM(d)]
        } else {
            let mut d = item.to_item_int(peer.sys(), peer.component);
            d.mission_type = mission_type;
            vec![MavMessage::MISSION_ITEM_INT(d)]
        }
    }

    fn on_ack(
        &mut self,
        peer: Peer,
        result: MavMissionResult,
        mission_type: MavMissionType,
    ) -> Vec<MavMessage> {
        let Some(kind) = Kind::of(mission_type) else {
            return Vec::new();
        };
        if let Some(up) = &self.upload {
            if up.peer == peer
                && up.kind == kind
                && result != MavMissionResult::MAV_MISSION_ACCEPTED
            {
                tracing::info!(
                    "{} upload cancelled by the GCS ({result:?}); old one kept",
                    kind.name()
                );
                self.upload = None;
                self.counters.cancelled += 1;
                return Vec::new();
            }
        }
        if !self.downloads.get(&peer).is_some_and(|d| d.kind == kind) {
            return Vec::new();
        }
        match self.downloads.remove(&peer) {
            Some(_) if result == MavMissionResult::MAV_MISSION_ACCEPTED => {
                self.counters.downloads_completed += 1;
            }
            Some(_) => {}
            None => self.counters.ignored += 1,
        }
        Vec::new()
    }

    // ------------------------------------------------------------------------------------------
    // Clear, set current
    // ------------------------------------------------------------------------------------------

    fn on_clear(&mut self, peer: Peer, mission_type: MavMissionType) -> Vec<MavMessage> {
        use MavMissionResult::*;
        // The stored plans this clears (a type not stored is cleared already).
        let kinds: Vec<Kind> = match mission_type {
            MavMissionType::MAV_MISSION_TYPE_ALL => vec![Kind::Mission, Kind::Fence, Kind::Rally],
            t => Kind::of(t).into_iter().collect(),
        };
        let kinds: Vec<Kind> = kinds
            .into_iter()
            .filter(|k| self.plans[*k as usize].validate.is_some())
            .collect();
        if kinds.is_empty() {
            return vec![self.ack(peer, MAV_MISSION_ACCEPTED, mission_type, 0)];
        }
        if let Some(up) = &self.upload {
            if up.peer != peer {
                self.counters.denied += 1;
                return vec![self.ack(peer, MAV_MISSION_DENIED, mission_type, 0)];
            }
            if kinds.contains(&up.kind) {
                self.upload = None;
                self.counters.cancelled += 1;
            }
        }
        for k in kinds {
            self.clear(k);
        }
        self.finished = None;
        vec![self.ack(peer, MAV_MISSION_ACCEPTED, mission_type, 0)]
    }

    fn on_set_current(&mut self, seq: u16) -> Vec<MavMessage> {
        let n = self.mission().len();
        if (seq as usize) < n {
            self.current = seq;
            self.counters.set_current += 1;
            vec![MavMessage::MISSION_CURRENT(self.mission_current())]
        } else {
            self.counters.ignored += 1;
            let text = if n == 0 {
                format!("Cannot set current item {seq}: no mission")
            } else {
                format!("Cannot set current item {seq}: mission has {n} items")
            };
            vec![statustext(MavSeverity::MAV_SEVERITY_WARNING, &text)]
        }
    }

    // ------------------------------------------------------------------------------------------
    // Messages
    // ------------------------------------------------------------------------------------------

    fn ack(
        &self,
        peer: Peer,
        result: MavMissionResult,
        mission_type: MavMissionType,
        opaque_id: u32,
    ) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: peer.sys(),
            target_component: peer.component,
            mavtype: result,
            mission_type,
            opaque_id,
        })
    }

    fn request(&self, peer: Peer, seq: u16, legacy: bool, kind: Kind) -> MavMessage {
        let mission_type = kind.wire();
        if legacy {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: peer.sys(),
                target_component: peer.component,
                mission_type,
            })
        } else {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: peer.sys(),
                target_component: peer.component,
                mission_type,
            })
        }
    }
}

/// Target (system, component) of a mission-protocol message; `None` for other messages.
fn mission_target(msg: &MavMessage) -> Option<(u8, u8)> {
    use MavMessage::*;
    Some(match msg {
        MISSION_COUNT(d) => (d.target_system, d.target_component),
        MISSION_ITEM_INT(d) => (d.target_system, d.target_component),
        MISSION_ITEM(d) => (d.target_system, d.target_component),
        MISSION_REQUEST_LIST(d) => (d.target_system, d.target_component),
        MISSION_REQUEST_INT(d) => (d.target_system, d.target_component),
        MISSION_REQUEST(d) => (d.target_system, d.target_component),
        MISSION_ACK(d) => (d.target_system, d.target_component),
        MISSION_CLEAR_ALL(d) => (d.target_system, d.target_component),
        MISSION_SET_CURRENT(d) => (d.target_system, d.target_component),
        MISSION_REQUEST_PARTIAL_LIST(d) => (d.target_system, d.target_component),
        MISSION_WRITE_PARTIAL_LIST(d) => (d.target_system, d.target_component),
        _ => return None,
    })
}

/// The checks every item passes on arrival, before the owner's validator sees the mission.
pub fn check_item(item: &MissionItem) -> Result<(), MissionRejection> {
    use MavMissionResult::*;
    let seq = item.seq;
    if !SUPPORTED_FRAMES.contains(&item.frame) {
        return Err(MissionRejection::new(
            MAV_MISSION_UNSUPPORTED_FRAME,
            format!("item {seq}: frame {:?} is not supported", item.frame),
        ));
    }
    if !SUPPORTED_COMMANDS.contains(&item.command) {
        return Err(MissionRejection::new(
            MAV_MISSION_UNSUPPORTED,
            format!("item {seq}: command {:?} is not supported", item.command),
        ));
    }
    let positional = matches!(
        item.command,
        MavCmd::MAV_CMD_NAV_WAYPOINT
            | MavCmd::MAV_CMD_NAV_TAKEOFF
            | MavCmd::MAV_CMD_NAV_LAND
            | MavCmd::MAV_CMD_NAV_LOITER_TIME
            | MavCmd::MAV_CMD_NAV_LOITER_UNLIM
            | MavCmd::MAV_CMD_DO_SET_ROI_LOCATION
    );
    if !positional {
        return Ok(());
    }
    if item.command == MavCmd::MAV_CMD_NAV_WAYPOINT && item.frame == MavFrame::MAV_FRAME_MISSION {
        return Err(MissionRejection::new(
            MAV_MISSION_UNSUPPORTED_FRAME,
            format!("item {seq}: a waypoint needs a position frame, not MAV_FRAME_MISSION"),
        ));
    }
    // Takeoff and land may leave x/y unset (NaN in MISSION_ITEM, 0 in MISSION_ITEM_INT):
    // "here". A waypoint must be a place.
    let need_xy = matches!(
        item.command,
        MavCmd::MAV_CMD_NAV_WAYPOINT | MavCmd::MAV_CMD_DO_SET_ROI_LOCATION
    );
    let out_of_range = |v: f64, limit: f64| {
        if v.is_nan() {
            need_xy
        } else {
            v.abs() > limit
        }
    };
    if is_global(item.frame) {
        if out_of_range(item.x, 90.0) {
            return Err(MissionRejection::new(
                MAV_MISSION_INVALID_PARAM5_X,
                format!("item {seq}: latitude {} is not within ±90°", item.x),
            ));
        }
        if out_of_range(item.y, 180.0) {
            return Err(MissionRejection::new(
                MAV_MISSION_INVALID_PARAM6_Y,
                format!("item {seq}: longitude {} is not within ±180°", item.y),
            ));
        }
    } else if need_xy {
        if !item.x.is_finite() {
            return Err(MissionRejection::new(
                MAV_MISSION_INVALID_PARAM5_X,
                format!("item {seq}: x is not finite"),
            ));
        }
        if !item.y.is_finite() {
            return Err(MissionRejection::new(
                MAV_MISSION_INVALID_PARAM6_Y,
                format!("item {seq}: y is not finite"),
            ));
        }
    }
    if item.command != MavCmd::MAV_CMD_NAV_LAND && !item.z.is_finite() {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM7,
            format!(
                "item {seq}: no altitude (QGroundControl leaves terrain-following items without \
                 one when it has no terrain data: give it an altitude above home or AMSL, or \
                 `quadpilot upload --terrain-amsl`)"
            ),
        ));
    }
    Ok(())
}

/// The geofence items quadpilot stores (`MAV_MISSION_TYPE_FENCE`).
pub const FENCE_COMMANDS: &[MavCmd] = &[
    MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    // ArduPilot's breach return point (MAVProxy's `fence load` of a plain lat/lon list sends
    // one first): stored and given back, not used (a breach never happens: the planner keeps
    // the vehicle out).
    MavCmd::MAV_CMD_NAV_FENCE_RETURN_POINT,
];

/// The frames a fence item may use: global (lat/lon through the mission's origin; the
/// altitude is not used, zones are floor to ceiling) and the local frames missions use.
pub const FENCE_FRAMES: &[MavFrame] = &[
    MavFrame::MAV_FRAME_GLOBAL,
    MavFrame::MAV_FRAME_GLOBAL_INT,
    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MavFrame::MAV_FRAME_LOCAL_NED,
    MavFrame::MAV_FRAME_LOCAL_ENU,
];

/// The checks every fence item passes on arrival (the polygons as a whole are checked by the
/// fence validator once the upload is complete): a fence command in a fence frame, a finite
/// position (latitude/longitude in range), a polygon vertex's count (param 1) a whole number
/// ≥ 3, a circle's radius (param 1) positive.
pub fn check_fence_item(item: &MissionItem) -> Result<(), MissionRejection> {
    use MavMissionResult::*;
    let seq = item.seq;
    if !FENCE_COMMANDS.contains(&item.command) {
        return Err(MissionRejection::new(
            MAV_MISSION_UNSUPPORTED,
            format!("fence item {seq}: {:?} is not a fence item", item.command),
        ));
    }
    if !FENCE_FRAMES.contains(&item.frame) {
        return Err(MissionRejection::new(
            MAV_MISSION_UNSUPPORTED_FRAME,
            format!("fence item {seq}: frame {:?} is not supported", item.frame),
        ));
    }
    let global = is_global(item.frame);
    if !item.x.is_finite() || (global && item.x.abs() > 90.0) {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM5_X,
            format!("fence item {seq}: x/latitude {} is not valid", item.x),
        ));
    }
    if !item.y.is_finite() || (global && item.y.abs() > 180.0) {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM6_Y,
            format!("fence item {seq}: y/longitude {} is not valid", item.y),
        ));
    }
    if item.command == MavCmd::MAV_CMD_NAV_FENCE_RETURN_POINT {
        return Ok(());
    }
    let p1 = item.params[0];
    let polygon = matches!(
        item.command,
        MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    );
    if polygon && !(p1.is_finite() && p1 >= 3.0 && p1.fract() == 0.0) {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM1,
            format!("fence item {seq}: a polygon needs a vertex count >= 3, not {p1}"),
        ));
    }
    let radius_ok = p1.is_finite() && p1 > 0.0;
    if !polygon && !radius_ok {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM1,
            format!("fence item {seq}: circle radius {p1} m must be positive"),
        ));
    }
    Ok(())
}

/// The checks every rally item passes on arrival (where each point is, in the map, is checked
/// by the rally validator once the upload is complete): `MAV_CMD_NAV_RALLY_POINT` in a fence
/// frame (global or local), a finite position (latitude/longitude in range) and altitude.
pub fn check_rally_item(item: &MissionItem) -> Result<(), MissionRejection> {
    use MavMissionResult::*;
    let seq = item.seq;
    if item.command != MavCmd::MAV_CMD_NAV_RALLY_POINT {
        return Err(MissionRejection::new(
            MAV_MISSION_UNSUPPORTED,
            format!("rally item {seq}: {:?} is not a rally point", item.command),
        ));
    }
    if !FENCE_FRAMES.contains(&item.frame) {
        return Err(MissionRejection::new(
            MAV_MISSION_UNSUPPORTED_FRAME,
            format!("rally item {seq}: frame {:?} is not supported", item.frame),
        ));
    }
    let global = is_global(item.frame);
    if !item.x.is_finite() || (global && item.x.abs() > 90.0) {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM5_X,
            format!("rally item {seq}: x/latitude {} is not valid", item.x),
        ));
    }
    if !item.y.is_finite() || (global && item.y.abs() > 180.0) {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM6_Y,
            format!("rally item {seq}: y/longitude {} is not valid", item.y),
        ));
    }
    if !item.z.is_finite() {
        return Err(MissionRejection::new(
            MAV_MISSION_INVALID_PARAM7,
            format!("rally item {seq}: altitude {} is not valid", item.z),
        ));
    }
    Ok(())
}

/// A plan id: FNV-1a over the items' content; 0 only for an empty mission.
pub fn plan_id(items: &[MissionItem]) -> u32 {
    if items.is_empty() {
        return 0;
    }
    let mut h: u32 = 0x811c_9dc5;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= *b as u32;
            h = h.wrapping_mul(0x0100_0193);
        }
    };
    for it in items {
        eat(&it.seq.to_le_bytes());
        eat(&(it.frame as u8).to_le_bytes());
        eat(&(it.command as u16).to_le_bytes());
        eat(&[it.autocontinue as u8]);
        for p in it.params {
            eat(&p.to_bits().to_le_bytes());
        }
        eat(&it.x.to_bits().to_le_bytes());
        eat(&it.y.to_bits().to_le_bytes());
        eat(&it.z.to_bits().to_le_bytes());
    }
    h.max(1)
}

/// A `STATUSTEXT`, cut to the 50 bytes the message holds (on a character boundary).
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    let end = char_floor(text, 50);
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text[..end].into(),
        id: 0,
        chunk_seq: 0,
    })
}

/// A text longer than one `STATUSTEXT` as MAVLink 2 chunks (same nonzero `id`, `chunk_seq`
/// 0, 1, ...; the last chunk is shorter than 50 bytes, an empty one if need be), at most
/// four chunks. Text that fits is one message with `id` 0.
pub fn statustext_chunks(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    if text.len() <= 50 {
        return vec![statustext(severity, text)];
    }
    let mut out = Vec::new();
    let mut rest = text;
    let id = id.max(1);
    while out.len() < 4 {
        let end = char_floor(rest, 50);
        out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: rest[..end].into(),
            id,
            chunk_seq: out.len() as u8,
        }));
        if end < 50 {
            break;
        }
        rest = &rest[end..];
    }
    out
}

fn char_floor(text: &str, max: usize) -> usize {
    let mut end = text.len().min(max);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    end
}

fn trim(set: &mut HashSet<Peer>) {
    if set.len() > MAX_PEERS {
        if let Some(p) = set.iter().next().copied() {
            set.remove(&p);
        }
    }
}

#[cfg(test)]
mod tests;
