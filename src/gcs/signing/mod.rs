//! MAVLink 2 message signing on the GCS link (<https://mavlink.io/en/guide/message_signing.html>).
//!
//! Why it exists: with a key configured, nobody without it may command the vehicle. The rules
//! implemented, from the spec's "Message Signing" guide and the C library's
//! `mavlink_signature_check`:
//! - signature = first 48 bits of SHA-256(secret_key ‖ header ‖ payload ‖ CRC ‖ link_id ‖
//!   timestamp); computed by the `mavlink` crate's `MAVLinkV2MessageRaw::calculate_signature`;
//! - timestamp: 48 bits, 10 µs units since 2015-01-01 00:00 GMT (UNIX 1420070400 s); outgoing
//!   stamps are `max(now, last + 1)` and never repeat; the local stamp follows the newest
//!   accepted incoming one, but no further than [`FUTURE_WINDOW`] (one day) ahead of our wall
//!   clock. That bound is ours, not the spec's: an accepted frame proves only that its sender
//!   holds the key, not that its clock is sane, and one key holder with a broken clock (or a
//!   unit mix-up) must not drag the vehicle to the 48-bit ceiling for good. The frame itself is
//!   still accepted and its stream remembers its real stamp (replay protection is unchanged);
//!   only a peer whose clock is more than a day fast may then find our stamps behind its own;
//! - replay: per stream (system id, component id, link id) an incoming stamp must be strictly
//!   newer than the last accepted; a *new* stream more than one minute behind the local stamp is
//!   rejected too;
//! - a signed frame whose signature does not verify is rejected whatever its type; an unsigned
//!   one (or any MAVLink 1 frame) only passes the "accept unsigned" policy
//!   ([`accept_unsigned`]): HEARTBEAT, RADIO_STATUS, SYSTEM_TIME, TIMESYNC and parameter *reads*.
//!   Everything else — commands, mission protocol, PARAM_SET, SET_MODE, setpoints — must be
//!   signed. The list is an allow-list: a message type added later is refused unsigned.
//!
//! The crate's own `SigningData` folds every failure into one `false` and accepts either all or
//! no unsigned frames; this module keeps the causes apart so the link can count them.
//!
//! Where a key comes from (`serve`):
//! - a key file (`--signing-key FILE`): the 32-byte secret as 64 hexadecimal characters
//!   (whitespace around it ignored), the form pymavlink's `setup_signing` takes as bytes;
//! - a passphrase (`--signing-passphrase`, or `QUADPILOT_SIGNING_PASSPHRASE` to keep it off
//!   the command line): key = SHA-256 of its UTF-8 bytes, exactly as MAVProxy's
//!   `signing setup PASSPHRASE` and Mission Planner derive it ([`SigningKey::from_passphrase`]);
//! - SETUP_SIGNING (msg 256) at runtime, [`setup_verdict`];
//! - the persisted state (`--signing-state FILE`, [`SigningState`]): key + last stamp.
//!
//! SETUP_SIGNING rule (PX4's `MavlinkSignControl` and ArduPilot's `handle_setup_signing`,
//! minus their USB exception, which a UDP-only vehicle has no equivalent of):
//! - it must be addressed to us: target system ours (never the broadcast 0), component ours
//!   or 0 (MAVProxy sends 0); otherwise it is ignored;
//! - who may send one is the operator's [`SetupPolicy`] (`serve --setup-signing`): with the
//!   default `open`, while signing is off it is accepted unsigned (whoever can command an
//!   unsigned vehicle can also give it a key); `signed` takes only a frame signed with the
//!   current key, `refuse` none at all. With a key set, it must itself be signed with the current key and
//!   fresh (it is not on the accept-unsigned list) — an unsigned, wrong-key or replayed one is
//!   refused, counted and said in a STATUSTEXT, and the key stays;
//! - an all-zero secret key disables signing (the message definition's "all zero key and
//!   timestamp", PX4 and ArduPilot; we disable on a zero key whatever the stamp: a zero key is
//!   no secret);
//! - an initial timestamp of 2^48 or more is refused (it does not fit the 48-bit field), and so
//!   is one more than [`FUTURE_WINDOW`] (one day) ahead of our wall clock: MAVProxy, pymavlink
//!   and Mission Planner send "now", and one unsigned frame must not push every later stamp to
//!   the 48-bit ceiling (saturated stamps are refused by every peer as replays, every new GCS
//!   stream would be "more than a minute behind", and the stamp would be persisted); otherwise
//!   the local stamp becomes `max(local, initial, now)` — it never goes back, so a peer that saw
//!   our earlier stamps keeps accepting us (PX4 keeps the larger too);
//! - the new key applies from the next frame on; the link persists it at once.
//!
//! Timestamps across restarts (the spec's "Timestamp handling"): the state file is written
//! when a key changes, every [`STATE_WRITE_PERIOD`], at once when the local stamp has risen
//! more than [`EARLY_WRITE_RISE`] (half the margin) above the stored one (an incoming stamp
//! ahead of our clock pulled it: wall-clock progress alone never outruns the periodic write),
//! and at clean shutdown; on start the local stamp is at least the stored one plus
//! [`RESTART_MARGIN`] (which covers what was sent after the last write if the process died),
//! and never behind the wall clock ([`start_stamp`]).
//!
//! A stored stamp more than [`FUTURE_WINDOW`] ahead of the wall clock cannot come from these
//! rules (every jump ahead is bounded by the window, and stamps run ahead of the clock only by
//! one unit a frame); it comes from an older version, a hand-made file or a clock set back.
//! With the key given at start (`--signing-key`, a passphrase) it is ignored and the stamps
//! start from the clock ([`FarAhead::Ignore`]): the operator restating the key is the way out
//! of a poisoned file, short of deleting it. With the key taken from the state file itself it
//! is honoured ([`FarAhead::Keep`]; `serve` warns), since then the file is the only authority.
//!
//! The rooms: [`key`] (where a key comes from, and the state file), [`setup`] (the
//! SETUP_SIGNING rule and its operator policy); this file holds the stamps and the verdict on
//! each frame ([`Signer`]).

pub mod key;
pub mod setup;

pub use key::{SigningKey, SigningState, STATE_LEN};
pub use setup::{setup_verdict, Setup, SetupPolicy, SetupRefusal};

use mavlink::dialects::common::MavMessage;
use mavlink::MAVLinkV2MessageRaw;
use qp_wire::framing::{self, CRC_LEN, SIGNATURE_LEN, V2_HEADER};
use std::collections::HashMap;
use std::time::SystemTime;

/// 2015-01-01 00:00:00 GMT in UNIX seconds: the signing epoch.
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// A new stream this far (10 µs units: one minute) behind the local stamp is refused.
pub const NEW_STREAM_WINDOW: u64 = 60 * 100_000;
/// At most this many incoming streams are remembered (only valid signatures create one).
pub const MAX_STREAMS: usize = 1024;

/// The largest 48-bit timestamp.
pub const MAX_TIMESTAMP: u64 = 0xFFFF_FFFF_FFFF;
/// How often the link writes the signing state file (the spec asks for at least once a
/// minute).
pub const STATE_WRITE_PERIOD: std::time::Duration = std::time::Duration::from_secs(10);
/// Added to the stored stamp on start (10 µs units: twice the write period). Between writes
/// stamps advance at most as fast as the wall clock, or one per frame sent when ahead of it —
/// both far below 100 000 units a second — and a jump (an incoming stamp ahead of our clock)
/// of more than [`EARLY_WRITE_RISE`] is written at once, so whatever went out after the last
/// write is behind this.
pub const RESTART_MARGIN: u64 = 2 * STATE_WRITE_PERIOD.as_secs() * 100_000;
/// The state file is written at once (by the periodic writer, woken) when the local stamp is
/// this much (half the margin) above the stored one: a jump the margin alone might not cover.
pub const EARLY_WRITE_RISE: u64 = RESTART_MARGIN / 2;
/// How far ahead of the wall clock a stamp may take us (10 µs units: one day): the bound on a
/// SETUP_SIGNING initial timestamp and on how far an accepted incoming stamp pulls the local
/// one. GCSs send "now"; a day is far beyond any real clock error.
pub const FUTURE_WINDOW: u64 = 24 * 3600 * 100_000;

/// What to do on start with a stored stamp more than [`FUTURE_WINDOW`] ahead of the clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FarAhead {
    /// Resume after it anyway (the key came from the state file).
    Keep,
    /// Do not believe it: start from the clock (the key was given at start).
    Ignore,
}

/// The stored stamp is more than [`FUTURE_WINDOW`] ahead of `now`.
pub fn far_ahead(stored: u64, now: u64) -> bool {
    stored > now.saturating_add(FUTURE_WINDOW)
}

/// The lowest local stamp on start, from the stored one (see the module's rule): the stored
/// stamp plus [`RESTART_MARGIN`], at least the clock; a far-ahead stored stamp is ignored under
/// [`FarAhead::Ignore`].
pub fn start_stamp(stored: u64, now: u64, policy: FarAhead) -> u64 {
    if policy == FarAhead::Ignore && far_ahead(stored, now) {
        return now.min(MAX_TIMESTAMP);
    }
    stored
        .saturating_add(RESTART_MARGIN)
        .max(now)
        .min(MAX_TIMESTAMP)
}

/// Now as a signing timestamp (10 µs since 2015-01-01).
pub fn now_timestamp() -> u64 {
    let us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    us.saturating_sub(SIGNING_EPOCH_UNIX_S * 1_000_000) / 10
}

/// Unsigned frames of these types pass when signing is on (the spec's "accept unsigned"
/// callback; PX4 and ArduPilot accept RADIO_STATUS unsigned, PX4 keeps telemetry open).
pub fn accept_unsigned(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::HEARTBEAT(_)
            | MavMessage::RADIO_STATUS(_)
            | MavMessage::SYSTEM_TIME(_)
            | MavMessage::TIMESYNC(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_REQUEST_LIST(_)
    )
}

/// Why a frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Unsigned (or MAVLink 1) and not of an accept-unsigned type.
    Unsigned,
    /// Signed, but not with our key (or altered).
    BadSignature,
    /// Signed with our key, but its timestamp is not newer than the stream's last, or it
    /// opens a new stream more than a minute in the past.
    Replayed,
}

impl Refusal {
    pub fn as_str(self) -> &'static str {
        match self {
            Refusal::Unsigned => "unsigned",
            Refusal::BadSignature => "bad signature",
            Refusal::Replayed => "replayed",
        }
    }
}

/// How a frame stands with respect to signing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Auth {
    /// Signing is off on this link: not checked.
    Unchecked,
    /// Signed with our key and fresh.
    Signed,
    /// Unsigned, of an accept-unsigned type.
    UnsignedAccepted,
    /// Refused (the frame is counted and not acted on).
    Refused(Refusal),
}

impl Auth {
    pub fn accepted(self) -> bool {
        !matches!(self, Auth::Refused(_))
    }
}

/// Signing state of one link: the key, the outgoing stamp, the incoming streams.
#[derive(Debug, Clone)]
pub struct Signer {
    key: SigningKey,
    /// Last stamp sent or accepted (10 µs units).
    local: u64,
    /// Last accepted stamp per (system, component, link id).
    streams: HashMap<(u8, u8, u8), u64>,
}

impl Signer {
    pub fn new(key: SigningKey) -> Signer {
        Signer {
            key,
            local: 0,
            streams: HashMap::new(),
        }
    }

    /// The next outgoing stamp: `max(now, last + 1)`, saturating at 2^48 − 1 (never wraps
    /// back to small stamps).
    pub fn next_timestamp(&mut self, now: u64) -> u64 {
        self.local = now.max(self.local + 1).min(MAX_TIMESTAMP);
        self.local
    }

    /// The last stamp sent or accepted.
    pub fn timestamp(&self) -> u64 {
        self.local
    }

    /// Never stamp below `ts` from now on.
    pub fn advance_to(&mut self, ts: u64) {
        self.local = self.local.max(ts.min(MAX_TIMESTAMP));
    }

    pub fn key(&self) -> &SigningKey {
        &self.key
    }

    /// Sign and verify with `key` from now on, keeping the local stamp and the replay table
    /// (streams' stamps only ever rise, whatever the key).
    pub fn rekey(&mut self, key: SigningKey) {
        self.key = key;
    }

    /// Sign `raw` (serialised with the signed flag) for link `link_id` at stamp `ts`.
    pub fn sign(&self, raw: &mut MAVLinkV2MessageRaw, link_id: u8, ts: u64) {
        *raw.signature_link_id_mut() = link_id;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&ts.to_le_bytes()[..6]);
        let mut sig = [0u8; 6];
        raw.calculate_signature(&self.key.0, &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
    }

    /// Check one complete frame (`frame` exactly its bytes, CRC already checked) carrying
    /// `msg`. `now`: the local clock as a signing stamp.
    pub fn check(&mut self, frame: &[u8], msg: &MavMessage, now: u64) -> Auth {
        if !framing::is_signed(frame) {
            return if accept_unsigned(msg) {
                Auth::UnsignedAccepted
            } else {
                Auth::Refused(Refusal::Unsigned)
            };
        }
        let mut raw = MAVLinkV2MessageRaw::new();
        let buf = raw.as_mut_slice();
        if frame.len() > buf.len() || frame.len() < V2_HEADER + CRC_LEN + SIGNATURE_LEN {
            return Auth::Refused(Refusal::BadSignature);
        }
        buf[..frame.len()].copy_from_slice(frame);
        let mut expected = [0u8; 6];
        raw.calculate_signature(&self.key.0, &mut expected);
        if expected != raw.signature_value() {
            return Auth::Refused(Refusal::BadSignature);
        }
        let ts = raw.signature_timestamp();
        let key = (
            raw.system_id() as u8,
            raw.component_id(),
            raw.signature_link_id(),
        );
        self.local = self.local.max(now);
        match self.streams.get(&key) {
            Some(&last) if ts <= last => return Auth::Refused(Refusal::Replayed),
            None if ts + NEW_STREAM_WINDOW < self.local => return Auth::Refused(Refusal::Replayed),
            None if self.streams.len() >= MAX_STREAMS => {
                // Authentic, but the table is full: forget the stalest stream.
                if let Some(k) = self
                    .streams
                    .iter()
                    .min_by_key(|(_, t)| **t)
                    .map(|(k, _)| *k)
                {
                    self.streams.remove(&k);
                }
            }
            _ => {}
        }
        self.streams.insert(key, ts);
        // Follow the newest accepted stamp, at most a day ahead of the clock (module docs).
        self.local = self.local.max(ts.min(now.saturating_add(FUTURE_WINDOW)));
        Auth::Signed
    }
}

/// Serialise `msg` as one MAVLink 2 frame; signed (link `link_id`, stamp `ts`) when `signer`
/// is given. Returns the raw buffer (its `raw_bytes()` are the frame).
pub fn serialise(
    header: mavlink::MavHeader,
    msg: &MavMessage,
    signer: Option<(&Signer, u8, u64)>,
) -> MAVLinkV2MessageRaw {
    let mut raw = MAVLinkV2MessageRaw::new();
    match signer {
        Some((s, link, ts)) => {
            raw.serialize_message_for_signing(header, msg);
            s.sign(&mut raw, link, ts);
        }
        None => raw.serialize_message(header, msg),
    }
    raw
}

#[cfg(test)]
mod tests;
