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

use mavlink::dialects::common::MavMessage;
use mavlink::MAVLinkV2MessageRaw;
use qp_sitl::wire::{CRC_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX_V2, V2_HEADER};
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

/// The shared secret.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(<secret>)")
    }
}

impl SigningKey {
    /// Parse the text of a key file: 64 hex characters.
    pub fn parse(text: &str) -> Result<SigningKey, String> {
        let t = text.trim();
        if t.len() != 64 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!(
                "a signing key is 64 hexadecimal characters (32 bytes); got {} characters",
                t.len()
            ));
        }
        let mut k = [0u8; 32];
        for (i, b) in k.iter_mut().enumerate() {
            *b = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
        }
        Ok(SigningKey(k))
    }

    /// Read a key file.
    pub fn from_file(path: &std::path::Path) -> Result<SigningKey, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("signing key {}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| format!("signing key {}: {e}", path.display()))
    }

    /// The key MAVProxy (`signing setup PASSPHRASE`) and Mission Planner derive from a
    /// passphrase: SHA-256 of its UTF-8 bytes, taken as given (no trimming).
    pub fn from_passphrase(passphrase: &str) -> Result<SigningKey, String> {
        use sha2::Digest;
        if passphrase.is_empty() {
            return Err("the signing passphrase is empty".into());
        }
        let digest = sha2::Sha256::digest(passphrase.as_bytes());
        let mut k = [0u8; 32];
        k.copy_from_slice(&digest);
        Ok(SigningKey(k))
    }

    /// All zero: "no key" (SETUP_SIGNING with it disables signing).
    pub fn is_zero(&self) -> bool {
        self.0.iter().all(|&b| b == 0)
    }
}

/// What the signing state file holds: PX4's `mavlink-signing-key.bin` layout, 40 bytes —
/// the 32-byte key, then the last timestamp as a little-endian u64. An all-zero key means
/// signing off (PX4 would read "zero key, non-zero stamp" as a zero key; we never sign with
/// one). Written atomically (temporary file, fsync, rename), mode 0600 on unix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SigningState {
    pub key: Option<SigningKey>,
    pub timestamp: u64,
}

/// Length of the state file.
pub const STATE_LEN: usize = 40;

impl SigningState {
    pub fn to_bytes(&self) -> [u8; STATE_LEN] {
        let mut b = [0u8; STATE_LEN];
        if let Some(k) = &self.key {
            b[..32].copy_from_slice(&k.0);
        }
        b[32..].copy_from_slice(&self.timestamp.to_le_bytes());
        b
    }

    /// Parse the file's bytes; anything but 40 bytes with a 48-bit stamp is an error.
    pub fn from_bytes(b: &[u8]) -> Result<SigningState, String> {
        if b.len() != STATE_LEN {
            return Err(format!(
                "not a signing state file: {} bytes, expected {STATE_LEN} (32-byte key + \
                 little-endian u64 timestamp, PX4's mavlink-signing-key.bin layout)",
                b.len()
            ));
        }
        let mut k = [0u8; 32];
        k.copy_from_slice(&b[..32]);
        let mut t = [0u8; 8];
        t.copy_from_slice(&b[32..]);
        let timestamp = u64::from_le_bytes(t);
        if timestamp > MAX_TIMESTAMP {
            return Err(format!(
                "not a signing state file: timestamp {timestamp:#x} does not fit 48 bits"
            ));
        }
        let key = SigningKey(k);
        Ok(SigningState {
            key: (!key.is_zero()).then_some(key),
            timestamp,
        })
    }

    /// Load `path`: `Ok(None)` if it does not exist, an error naming the file if it cannot be
    /// read or is corrupt.
    pub fn load(path: &std::path::Path) -> Result<Option<SigningState>, String> {
        match std::fs::read(path) {
            Ok(b) => Self::from_bytes(&b)
                .map(Some)
                .map_err(|e| format!("signing state {}: {e}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("signing state {}: {e}", path.display())),
        }
    }

    /// Write `path` atomically: `PATH.tmp` (created 0600 on unix), fsync, rename.
    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        use std::io::Write;
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = std::path::PathBuf::from(tmp);
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create(true).truncate(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let result = (|| {
            let mut f = opts.open(&tmp)?;
            // A pre-existing temporary file keeps its mode through `open`: force it.
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
            }
            f.write_all(&self.to_bytes())?;
            f.sync_all()?;
            drop(f);
            std::fs::rename(&tmp, path)
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result.map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))
    }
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
        let signed =
            frame.first() == Some(&STX_V2) && frame.len() > 2 && frame[2] & IFLAG_SIGNED != 0;
        if !signed {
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

/// What to do with a SETUP_SIGNING (see the module's rule).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Setup {
    /// Not addressed to us: ignored, like any message for another system.
    NotForUs,
    /// Install this key; the local stamp becomes at least `initial`.
    Install { key: SigningKey, initial: u64 },
    /// Turn signing off (all-zero key).
    Disable,
    /// Refused: the key (or its absence) stays.
    Refused(SetupRefusal),
}

/// Why a SETUP_SIGNING was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetupRefusal {
    /// A key is set and the frame did not pass the signature check (unsigned, wrong key,
    /// replayed).
    NotSigned(Refusal),
    /// The initial timestamp does not fit 48 bits.
    BadTimestamp,
    /// The initial timestamp is more than [`FUTURE_WINDOW`] ahead of our clock.
    TooFarAhead,
    /// [`SetupPolicy::Refuse`]: no SETUP_SIGNING is taken at all.
    PolicyRefuse,
    /// [`SetupPolicy::Signed`] and signing is off: nobody holds a key to sign it with.
    PolicyNeedsKey,
}

/// Which SETUP_SIGNING messages a vehicle takes (`serve --setup-signing`).
///
/// PX4 and ArduPilot take SETUP_SIGNING only over USB, where whoever holds the cable owns the
/// vehicle; a UDP link has no such place, so the choice is the operator's:
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SetupPolicy {
    /// While signing is off any GCS may set a key (MAVProxy's `signing setup` works); once a
    /// key is set, only a frame signed with it may change or remove it.
    #[default]
    Open,
    /// Only a frame signed with the current key: a key holder may rotate or remove it, and a
    /// vehicle without a key stays without one (nobody on the network can lock it).
    Signed,
    /// Never: the key comes only from --signing-key, a passphrase or the state file.
    Refuse,
}

impl SetupRefusal {
    pub fn as_str(self) -> &'static str {
        match self {
            SetupRefusal::NotSigned(r) => r.as_str(),
            SetupRefusal::BadTimestamp => "stamp > 48 bits",
            SetupRefusal::TooFarAhead => "stamp ahead",
            SetupRefusal::PolicyRefuse => "policy: refuse",
            SetupRefusal::PolicyNeedsKey => "policy: signed",
        }
    }
}

/// The SETUP_SIGNING rule: `auth` is the frame's verdict on this link (Unchecked with signing
/// off), `system`/`component` our ids, `now` the wall clock as a signing stamp, `policy` the
/// operator's [`SetupPolicy`]. Pure.
pub fn setup_verdict(
    d: &mavlink::dialects::common::SETUP_SIGNING_DATA,
    auth: Auth,
    system: u8,
    component: u8,
    now: u64,
    policy: SetupPolicy,
) -> Setup {
    if d.target_system != system || (d.target_component != component && d.target_component != 0) {
        return Setup::NotForUs;
    }
    match (policy, auth) {
        (SetupPolicy::Refuse, _) => return Setup::Refused(SetupRefusal::PolicyRefuse),
        (SetupPolicy::Signed, Auth::Unchecked) => {
            return Setup::Refused(SetupRefusal::PolicyNeedsKey)
        }
        _ => {}
    }
    match auth {
        Auth::Refused(r) => return Setup::Refused(SetupRefusal::NotSigned(r)),
        // Unsigned but on the accept-unsigned list: SETUP_SIGNING never is; stay strict.
        Auth::UnsignedAccepted => {
            return Setup::Refused(SetupRefusal::NotSigned(Refusal::Unsigned))
        }
        Auth::Unchecked | Auth::Signed => {}
    }
    let key = SigningKey(d.secret_key);
    if key.is_zero() {
        return Setup::Disable;
    }
    if d.initial_timestamp > MAX_TIMESTAMP {
        return Setup::Refused(SetupRefusal::BadTimestamp);
    }
    if far_ahead(d.initial_timestamp, now) {
        return Setup::Refused(SetupRefusal::TooFarAhead);
    }
    Setup::Install {
        key,
        initial: d.initial_timestamp,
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
mod tests {
    use super::*;
    use mavlink::dialects::common as mav;
    use mavlink::MavHeader;

    const KEY: [u8; 32] = [7u8; 32];

    fn header(sys: u8) -> MavHeader {
        MavHeader {
            system_id: sys as u32,
            component_id: 190,
            sequence: 3,
        }
    }

    fn cmd() -> MavMessage {
        MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default())
    }

    fn signed(key: [u8; 32], link: u8, ts: u64, msg: &MavMessage) -> Vec<u8> {
        let s = Signer::new(SigningKey(key));
        serialise(header(255), msg, Some((&s, link, ts)))
            .raw_bytes()
            .to_vec()
    }

    #[test]
    fn key_file_is_64_hex() {
        let k = SigningKey::parse(&format!("  {}\n", "0a".repeat(32))).unwrap();
        assert_eq!(k.0, [10u8; 32]);
        assert!(SigningKey::parse("secret passphrase").is_err());
        assert!(SigningKey::parse(&"zz".repeat(32)).is_err());
        assert!(format!("{k:?}").contains("secret"));
    }

    #[test]
    fn passphrase_key_is_sha256_of_its_bytes() {
        // FIPS 180-2's "abc" vector.
        let k = SigningKey::from_passphrase("abc").unwrap();
        assert_eq!(
            k,
            SigningKey::parse("ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
                .unwrap()
        );
        // Taken as given: no trimming.
        assert_ne!(SigningKey::from_passphrase("abc ").unwrap(), k);
        assert!(SigningKey::from_passphrase("").is_err());
        assert!(SigningKey([0; 32]).is_zero() && !k.is_zero());
    }

    #[test]
    fn state_file_is_px4_layout_atomic_0600_and_corruption_is_an_error() {
        let st = SigningState {
            key: Some(SigningKey(KEY)),
            timestamp: 0x0102_0304_0506,
        };
        let b = st.to_bytes();
        assert_eq!(&b[..32], &KEY);
        assert_eq!(&b[32..], &[6, 5, 4, 3, 2, 1, 0, 0]);
        assert_eq!(SigningState::from_bytes(&b).unwrap(), st);
        let off = SigningState {
            key: None,
            timestamp: 9,
        };
        assert_eq!(SigningState::from_bytes(&off.to_bytes()).unwrap(), off);
        for bad in [&b[..39], &[b.as_slice(), &[0]].concat()[..], &[][..]] {
            let e = SigningState::from_bytes(bad).unwrap_err();
            assert!(e.contains("40"), "{e}");
        }
        let mut huge = b;
        huge[38] = 1;
        assert!(SigningState::from_bytes(&huge)
            .unwrap_err()
            .contains("48 bits"));

        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("signing.bin");
        assert_eq!(SigningState::load(&p).unwrap(), None);
        st.save(&p).unwrap();
        assert_eq!(SigningState::load(&p).unwrap(), Some(st.clone()));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&p).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600, "{mode:o}");
        }
        off.save(&p).unwrap();
        assert_eq!(SigningState::load(&p).unwrap(), Some(off));
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file left behind");
        std::fs::write(&p, b"not a key").unwrap();
        let e = SigningState::load(&p).unwrap_err();
        assert!(e.contains("signing.bin") && e.contains("9 bytes"), "{e}");
    }

    #[test]
    fn setup_signing_rule() {
        let d = |sys, comp, key: [u8; 32], ts| mav::SETUP_SIGNING_DATA {
            initial_timestamp: ts,
            target_system: sys,
            target_component: comp,
            secret_key: key,
        };
        let n = now_timestamp();
        let install = Setup::Install {
            key: SigningKey(KEY),
            initial: 5,
        };
        // Signing off: accepted unsigned; component 0 (MAVProxy) or ours.
        assert_eq!(
            setup_verdict(
                &d(1, 1, KEY, 5),
                Auth::Unchecked,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            install
        );
        assert_eq!(
            setup_verdict(
                &d(1, 0, KEY, 5),
                Auth::Unchecked,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            install
        );
        // Not ours (another system, the broadcast system 0, another component).
        for (s, c) in [(2, 1), (0, 1), (0, 0), (1, 2)] {
            assert_eq!(
                setup_verdict(&d(s, c, KEY, 5), Auth::Signed, 1, 1, n, SetupPolicy::Open),
                Setup::NotForUs
            );
        }
        // A key set: only a frame signed with it.
        assert_eq!(
            setup_verdict(&d(1, 1, KEY, 5), Auth::Signed, 1, 1, n, SetupPolicy::Open),
            install
        );
        for r in [Refusal::Unsigned, Refusal::BadSignature, Refusal::Replayed] {
            assert_eq!(
                setup_verdict(
                    &d(1, 1, KEY, 5),
                    Auth::Refused(r),
                    1,
                    1,
                    n,
                    SetupPolicy::Open
                ),
                Setup::Refused(SetupRefusal::NotSigned(r))
            );
        }
        assert_eq!(
            setup_verdict(
                &d(1, 1, KEY, 5),
                Auth::UnsignedAccepted,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            Setup::Refused(SetupRefusal::NotSigned(Refusal::Unsigned))
        );
        // All-zero key: off, whatever the stamp; a stamp beyond 48 bits: refused.
        assert_eq!(
            setup_verdict(
                &d(1, 1, [0; 32], 0),
                Auth::Signed,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            Setup::Disable
        );
        assert_eq!(
            setup_verdict(
                &d(1, 1, [0; 32], 77),
                Auth::Unchecked,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            Setup::Disable
        );
        assert_eq!(
            setup_verdict(
                &d(1, 1, KEY, 1 << 48),
                Auth::Signed,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            Setup::Refused(SetupRefusal::BadTimestamp)
        );
        // More than a day ahead of our clock: refused, signed or not (the 48-bit ceiling would
        // otherwise be one unsigned packet away). Up to a day ahead: installed.
        for ts in [n + FUTURE_WINDOW + 1, MAX_TIMESTAMP] {
            for a in [Auth::Unchecked, Auth::Signed] {
                assert_eq!(
                    setup_verdict(&d(1, 1, KEY, ts), a, 1, 1, n, SetupPolicy::Open),
                    Setup::Refused(SetupRefusal::TooFarAhead)
                );
            }
        }
        assert_eq!(
            setup_verdict(
                &d(1, 1, KEY, n + FUTURE_WINDOW),
                Auth::Unchecked,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            Setup::Install {
                key: SigningKey(KEY),
                initial: n + FUTURE_WINDOW
            }
        );
        // A zero key still turns signing off, whatever the stamp.
        assert_eq!(
            setup_verdict(
                &d(1, 1, [0; 32], MAX_TIMESTAMP),
                Auth::Signed,
                1,
                1,
                n,
                SetupPolicy::Open
            ),
            Setup::Disable
        );
    }

    #[test]
    fn setup_signing_policies() {
        let d = |key: [u8; 32]| mav::SETUP_SIGNING_DATA {
            initial_timestamp: 5,
            target_system: 1,
            target_component: 1,
            secret_key: key,
        };
        let n = now_timestamp();
        let v = |key, auth, p| setup_verdict(&d(key), auth, 1, 1, n, p);
        let install = Setup::Install {
            key: SigningKey(KEY),
            initial: 5,
        };
        use SetupPolicy::{Open, Refuse, Signed};
        // Signed: a key holder may rotate or remove the key; nobody may bootstrap one.
        assert_eq!(v(KEY, Auth::Signed, Signed), install);
        assert_eq!(v([0; 32], Auth::Signed, Signed), Setup::Disable);
        for key in [KEY, [0; 32]] {
            assert_eq!(
                v(key, Auth::Unchecked, Signed),
                Setup::Refused(SetupRefusal::PolicyNeedsKey)
            );
        }
        assert_eq!(
            v(KEY, Auth::Refused(Refusal::Unsigned), Signed),
            Setup::Refused(SetupRefusal::NotSigned(Refusal::Unsigned))
        );
        // Refuse: nothing, not even from the key holder, not even "off".
        for auth in [Auth::Unchecked, Auth::Signed, Auth::UnsignedAccepted] {
            for key in [KEY, [0; 32]] {
                assert_eq!(
                    v(key, auth, Refuse),
                    Setup::Refused(SetupRefusal::PolicyRefuse)
                );
            }
        }
        // Never about other vehicles, whatever the policy.
        for p in [Open, Signed, Refuse] {
            let other = mav::SETUP_SIGNING_DATA {
                target_system: 2,
                ..d(KEY)
            };
            assert_eq!(
                setup_verdict(&other, Auth::Unchecked, 1, 1, n, p),
                Setup::NotForUs
            );
        }
    }

    #[test]
    fn outgoing_stamps_saturate_instead_of_wrapping() {
        let mut s = Signer::new(SigningKey(KEY));
        s.advance_to(MAX_TIMESTAMP - 1);
        assert_eq!(s.next_timestamp(0), MAX_TIMESTAMP);
        assert_eq!(s.next_timestamp(0), MAX_TIMESTAMP);
        s.advance_to(u64::MAX);
        assert_eq!(s.timestamp(), MAX_TIMESTAMP);
    }

    #[test]
    fn timestamp_is_10us_since_2015() {
        let ts = now_timestamp();
        // 2025-01-01 is ten years (≈ 3.156e13 units) after the epoch.
        assert!(ts > 31_500_000_000_000, "{ts}");
        let mut s = Signer::new(SigningKey(KEY));
        let a = s.next_timestamp(100);
        let b = s.next_timestamp(100);
        assert_eq!((a, b), (100, 101));
    }

    #[test]
    fn accepts_good_refuses_wrong_key_unsigned_and_replay() {
        let now = now_timestamp();
        let mut v = Signer::new(SigningKey(KEY));
        let f = signed(KEY, 0, now, &cmd());
        assert_eq!(v.check(&f, &cmd(), now), Auth::Signed);
        // Replay of the very same frame.
        assert_eq!(v.check(&f, &cmd(), now), Auth::Refused(Refusal::Replayed));
        // Older stamp on the same stream.
        let old = signed(KEY, 0, now - 1, &cmd());
        assert_eq!(v.check(&old, &cmd(), now), Auth::Refused(Refusal::Replayed));
        // Same stamp on another link id is another stream.
        let other = signed(KEY, 1, now, &cmd());
        assert_eq!(v.check(&other, &cmd(), now), Auth::Signed);
        // Wrong key.
        let bad = signed([8u8; 32], 2, now + 5, &cmd());
        assert_eq!(
            v.check(&bad, &cmd(), now),
            Auth::Refused(Refusal::BadSignature)
        );
        // A flipped signature bit.
        let mut flipped = signed(KEY, 0, now + 10, &cmd());
        let n = flipped.len();
        flipped[n - 1] ^= 1;
        assert_eq!(
            v.check(&flipped, &cmd(), now),
            Auth::Refused(Refusal::BadSignature)
        );
        // New stream far in the past.
        let stale = signed(KEY, 9, now - 2 * NEW_STREAM_WINDOW, &cmd());
        assert_eq!(
            v.check(&stale, &cmd(), now),
            Auth::Refused(Refusal::Replayed)
        );
        // Unsigned command refused, unsigned heartbeat accepted.
        let un = serialise(header(255), &cmd(), None).raw_bytes().to_vec();
        assert_eq!(v.check(&un, &cmd(), now), Auth::Refused(Refusal::Unsigned));
        let hb = MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA::default());
        let unh = serialise(header(255), &hb, None).raw_bytes().to_vec();
        assert_eq!(v.check(&unh, &hb, now), Auth::UnsignedAccepted);
        // A wrong-key heartbeat is refused: signed frames must verify.
        let bh = signed([9u8; 32], 0, now + 20, &hb);
        assert_eq!(v.check(&bh, &hb, now), Auth::Refused(Refusal::BadSignature));
    }

    #[test]
    fn an_accepted_stamp_pulls_the_local_one_at_most_a_day_ahead() {
        let now = now_timestamp();
        let mut v = Signer::new(SigningKey(KEY));
        // Within the window: the spec's rule, the local stamp follows the incoming one.
        let hour = now + 3600 * 100_000;
        assert_eq!(
            v.check(&signed(KEY, 0, hour, &cmd()), &cmd(), now),
            Auth::Signed
        );
        assert_eq!(v.timestamp(), hour);
        // A key holder with a broken clock: the frame is accepted (it is authentic and fresh),
        // but the local stamp stops a day ahead of our clock instead of at the 48-bit ceiling.
        let crazy = MAX_TIMESTAMP - 10;
        assert_eq!(
            v.check(&signed(KEY, 1, crazy, &cmd()), &cmd(), now),
            Auth::Signed
        );
        assert_eq!(v.timestamp(), now + FUTURE_WINDOW);
        // Its stream keeps its real stamp: a replay is still one.
        assert_eq!(
            v.check(&signed(KEY, 1, crazy - 1, &cmd()), &cmd(), now),
            Auth::Refused(Refusal::Replayed)
        );
        // Outgoing stamps are not saturated, and repeated far-ahead frames do not ratchet.
        assert!(v.next_timestamp(now) < MAX_TIMESTAMP - FUTURE_WINDOW);
        assert_eq!(
            v.check(&signed(KEY, 1, crazy + 5, &cmd()), &cmd(), now),
            Auth::Signed
        );
        assert_eq!(v.timestamp(), now + FUTURE_WINDOW + 1);
    }

    #[test]
    fn restart_stamp_resumes_after_the_stored_one_unless_absurdly_ahead_and_keyed() {
        let now = now_timestamp();
        let ignore = FarAhead::Ignore;
        let keep = FarAhead::Keep;
        for p in [keep, ignore] {
            // Stored + margin, at least the clock (also ahead of it, up to a day).
            assert_eq!(start_stamp(now - 5, now, p), now - 5 + RESTART_MARGIN);
            assert_eq!(start_stamp(now - 3 * RESTART_MARGIN, now, p), now);
            assert_eq!(start_stamp(0, now, p), now);
            let hour = now + 3600 * 100_000;
            assert_eq!(start_stamp(hour, now, p), hour + RESTART_MARGIN);
            let day = now + FUTURE_WINDOW;
            assert_eq!(start_stamp(day, now, p), day + RESTART_MARGIN);
        }
        // More than a day ahead (a poisoned file): ignored with the key given at start, kept
        // (saturating, never wrapping) with the key from the file.
        for stored in [now + FUTURE_WINDOW + 1, MAX_TIMESTAMP] {
            assert!(far_ahead(stored, now));
            assert_eq!(start_stamp(stored, now, ignore), now);
        }
        assert_eq!(start_stamp(MAX_TIMESTAMP, now, keep), MAX_TIMESTAMP);
        assert_eq!(
            start_stamp(now + FUTURE_WINDOW + 1, now, keep),
            now + FUTURE_WINDOW + 1 + RESTART_MARGIN
        );
        assert!(!far_ahead(now + FUTURE_WINDOW, now));
    }
}
