//! MAVLink 2 message signing on the GCS link (<https://mavlink.io/en/guide/message_signing.html>).
//!
//! Why it exists: with a key configured, nobody without it may command the vehicle. The rules
//! implemented, from the spec's "Message Signing" guide and the C library's
//! `mavlink_signature_check`:
//! - signature = first 48 bits of SHA-256(secret_key ‖ header ‖ payload ‖ CRC ‖ link_id ‖
//!   timestamp); computed by the `mavlink` crate's `MAVLinkV2MessageRaw::calculate_signature`;
//! - timestamp: 48 bits, 10 µs units since 2015-01-01 00:00 GMT (UNIX 1420070400 s); outgoing
//!   stamps are `max(now, last + 1)` and never repeat; the local stamp follows the newest
//!   accepted incoming one;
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
//! Key file (`serve --signing-key FILE`): the 32-byte secret as 64 hexadecimal characters
//! (whitespace around it ignored), the form MAVProxy's `signing key` and pymavlink take as
//! bytes. Passphrases are not accepted (hash one with `sha256sum` to make a key).

use mavlink::dialects::common::MavMessage;
use mavlink::MAVLinkV2MessageRaw;
use std::collections::HashMap;
use std::time::SystemTime;

/// 2015-01-01 00:00:00 GMT in UNIX seconds: the signing epoch.
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// A new stream this far (10 µs units: one minute) behind the local stamp is refused.
pub const NEW_STREAM_WINDOW: u64 = 60 * 100_000;
/// At most this many incoming streams are remembered (only valid signatures create one).
pub const MAX_STREAMS: usize = 1024;

const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;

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

    /// The next outgoing stamp: `max(now, last + 1)`.
    pub fn next_timestamp(&mut self, now: u64) -> u64 {
        self.local = now.max(self.local + 1) & 0xFFFF_FFFF_FFFF;
        self.local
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
            frame.first() == Some(&0xFD) && frame.len() > 2 && frame[2] & IFLAG_SIGNED != 0;
        if !signed {
            return if accept_unsigned(msg) {
                Auth::UnsignedAccepted
            } else {
                Auth::Refused(Refusal::Unsigned)
            };
        }
        let mut raw = MAVLinkV2MessageRaw::new();
        let buf = raw.as_mut_slice();
        if frame.len() > buf.len() || frame.len() < 10 + 2 + SIGNATURE_LEN {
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
        self.local = self.local.max(ts);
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
}
