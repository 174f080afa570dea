//! The one MAVLink framer of quadpilot: SITL, vehicle link, GCS link, tlog and tests all frame
//! through it.
//!
//! A UDP datagram (or a tlog record) may hold several MAVLink frames, v1 or v2. [`walk_frames`]
//! walks the bytes, validates each candidate with the `mavlink` crate's CRC and message tables,
//! decodes it with the crate's generated parsers, and hands out each valid frame's raw bytes
//! (header to signature: what a MAVLink 2 signature check or a tlog needs) with the parsed
//! message. Every byte is either in a frame handed out or counted as junk in [`Counters`], and
//! every dropped frame is counted by cause (the crate's own readers skip bad frames silently,
//! so we do the walk ourselves to count). It never panics and never allocates, whatever the
//! input. [`parse_datagram`] is the same walk without the bytes.
//!
//! The frame layout lives here too: the markers, header and trailer lengths, where the message
//! id and the signature sit ([`frame_len`], [`is_signed`], [`signature`], [`message_id`]), so
//! nobody else reads a header by hand. [`Encoder`] writes MAVLink 2 frames with a sender's
//! sequence numbers.

use crate::counters::Counters;
use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};
use std::ops::Range;

/// The MAVLink 1 start marker.
pub const STX_V1: u8 = 0xFE;
/// The MAVLink 2 start marker.
pub const STX_V2: u8 = 0xFD;
/// A MAVLink 1 header: stx, len, seq, sys, comp, msgid.
pub const V1_HEADER: usize = 6;
/// A MAVLink 2 header: stx, len, incompat, compat, seq, sys, comp, msgid\[3\].
pub const V2_HEADER: usize = 10;
/// Where a header (v1 or v2) holds the payload length.
pub const PAYLOAD_LEN_AT: usize = 1;
/// Where a MAVLink 2 header holds the message id (24 bits, little-endian).
pub const V2_MSG_ID: Range<usize> = 7..10;
/// Where a MAVLink 2 header holds the incompatibility flags.
pub const V2_INCOMPAT_FLAGS: usize = 2;
/// The checksum after the payload.
pub const CRC_LEN: usize = 2;
/// A MAVLink 2 signature after the checksum: link id, 48-bit timestamp, 48-bit signature.
pub const SIGNATURE_LEN: usize = 13;
/// The MAVLink 2 incompatibility flag of a signed frame.
pub const IFLAG_SIGNED: u8 = 0x01;

/// Length of the whole frame that starts at `head[0]`, from its first bytes (marker, payload
/// length and, for MAVLink 2, the incompatibility flags); `None` if `head` does not start with
/// a marker or is too short to tell (3 bytes always suffice). Says nothing of the frame's
/// validity: that is [`walk_frames`]' business.
pub fn frame_len(head: &[u8]) -> Option<usize> {
    match *head.first()? {
        STX_V2 if head.len() > V2_INCOMPAT_FLAGS => {
            let sig = if head[V2_INCOMPAT_FLAGS] & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            Some(V2_HEADER + head[PAYLOAD_LEN_AT] as usize + CRC_LEN + sig)
        }
        STX_V1 if head.len() > PAYLOAD_LEN_AT => {
            Some(V1_HEADER + head[PAYLOAD_LEN_AT] as usize + CRC_LEN)
        }
        _ => None,
    }
}

/// Whether `frame` (one frame, as [`walk_frames`] hands them out) is a signed MAVLink 2 frame.
pub fn is_signed(frame: &[u8]) -> bool {
    frame.first() == Some(&STX_V2)
        && frame
            .get(V2_INCOMPAT_FLAGS)
            .is_some_and(|f| f & IFLAG_SIGNED != 0)
}

/// The message id in a frame's header (v1 or v2); `None` if `frame` does not start with a
/// whole header.
pub fn message_id(frame: &[u8]) -> Option<u32> {
    match *frame.first()? {
        STX_V2 if frame.len() >= V2_HEADER => {
            let mut id = [0u8; 4];
            id[..3].copy_from_slice(&frame[V2_MSG_ID]);
            Some(u32::from_le_bytes(id))
        }
        STX_V1 if frame.len() >= V1_HEADER => Some(frame[5] as u32),
        _ => None,
    }
}

/// The signature block of a signed MAVLink 2 frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Signature {
    pub link_id: u8,
    /// 48 bits, 10 µs units since 2015-01-01.
    pub timestamp: u64,
    /// The first 48 bits of the SHA-256 (unchecked here).
    pub value: [u8; 6],
}

/// The signature of `frame` (exactly one frame, as [`walk_frames`] hands them out); `None` if
/// it is not a signed MAVLink 2 frame long enough to hold one.
pub fn signature(frame: &[u8]) -> Option<Signature> {
    if !is_signed(frame) || frame.len() < V2_HEADER + CRC_LEN + SIGNATURE_LEN {
        return None;
    }
    let s = &frame[frame.len() - SIGNATURE_LEN..];
    let mut ts = [0u8; 8];
    ts[..6].copy_from_slice(&s[1..7]);
    let mut value = [0u8; 6];
    value.copy_from_slice(&s[7..13]);
    Some(Signature {
        link_id: s[0],
        timestamp: u64::from_le_bytes(ts),
        value,
    })
}

// A short-lived return value: boxing the message would cost an allocation per frame.
#[allow(clippy::large_enum_variant)]
enum Candidate {
    /// A valid frame of this many bytes.
    Frame(usize, MavHeader, MavMessage),
    /// Not a frame here: skip the marker byte and look again.
    Reject,
    /// Runs past the end of the buffer.
    Truncated,
}

fn known_id(id: u32) -> bool {
    MavMessage::default_message_from_id(id).is_some()
}

fn candidate(buf: &[u8], c: &mut Counters) -> Candidate {
    let v2 = buf[0] == STX_V2;
    let header_len = if v2 { V2_HEADER } else { V1_HEADER };
    if buf.len() < header_len {
        return Candidate::Truncated;
    }
    if v2 && buf[V2_INCOMPAT_FLAGS] & !IFLAG_SIGNED != 0 {
        c.bad_flags += 1;
        return Candidate::Reject;
    }
    let (Some(id), Some(frame_len)) = (message_id(buf), frame_len(buf)) else {
        return Candidate::Truncated; // not reached: a whole header is there
    };
    let (seq, sys, comp) = if v2 {
        (buf[4], buf[5], buf[6])
    } else {
        (buf[2], buf[3], buf[4])
    };
    let crc_at = header_len + buf[PAYLOAD_LEN_AT] as usize;
    if buf.len() < frame_len {
        return Candidate::Truncated;
    }
    let expected = u16::from_le_bytes([buf[crc_at], buf[crc_at + 1]]);
    let actual = mavlink::calculate_crc(&buf[1..crc_at], MavMessage::extra_crc(id));
    if actual != expected {
        if known_id(id) {
            c.bad_crc += 1;
        } else {
            c.unknown_id += 1;
        }
        return Candidate::Reject;
    }
    let version = if v2 {
        MavlinkVersion::V2
    } else {
        MavlinkVersion::V1
    };
    match MavMessage::parse(version, id, &buf[header_len..crc_at]) {
        Ok(msg) => Candidate::Frame(
            frame_len,
            MavHeader {
                system_id: sys as u32,
                component_id: comp,
                sequence: seq,
            },
            msg,
        ),
        Err(mavlink::error::ParserError::UnknownMessage { .. }) => {
            c.unknown_id += 1;
            Candidate::Reject
        }
        Err(_) => {
            c.bad_payload += 1;
            Candidate::Reject
        }
    }
}

/// Walk one datagram and call `on_frame` for every valid MAVLink frame in it, in order.
/// Everything else is skipped and counted. Never panics.
pub fn parse_datagram(
    buf: &[u8],
    counters: &mut Counters,
    mut on_frame: impl FnMut(MavHeader, MavMessage),
) {
    walk_frames(buf, counters, |_, header, msg| on_frame(header, msg));
}

/// [`parse_datagram`] handing out each frame's bytes too (header to signature, e.g. for a
/// MAVLink 2 signature check): `on_frame(raw, header, msg)` for every valid frame, in order,
/// called before the walk goes on (so what it changes applies to the next frames of the same
/// datagram). Every byte of `buf` is either in a frame handed out or counted in
/// `junk_bytes`. Never panics, never allocates.
pub fn walk_frames(
    buf: &[u8],
    counters: &mut Counters,
    mut on_frame: impl FnMut(&[u8], MavHeader, MavMessage),
) {
    counters.datagrams += 1;
    let mut i = 0;
    while i < buf.len() {
        // Seek a marker; bytes before it are junk.
        let rest = &buf[i..];
        let Some(off) = rest.iter().position(|&b| b == STX_V1 || b == STX_V2) else {
            counters.junk_bytes += rest.len() as u64;
            return;
        };
        counters.junk_bytes += off as u64;
        i += off;
        match candidate(&buf[i..], counters) {
            Candidate::Frame(len, header, msg) => {
                counters.frames += 1;
                on_frame(&buf[i..i + len], header, msg);
                i += len;
            }
            Candidate::Reject => {
                counters.junk_bytes += 1;
                i += 1;
            }
            Candidate::Truncated => {
                counters.truncated += 1;
                counters.junk_bytes += (buf.len() - i) as u64;
                return;
            }
        }
    }
}

/// Serialises MAVLink 2 frames from one sender, keeping its sequence number.
#[derive(Debug, Clone)]
pub struct Encoder {
    system: u8,
    component: u8,
    sequence: u8,
}

impl Encoder {
    pub fn new(system: u8, component: u8) -> Self {
        Encoder {
            system,
            component,
            sequence: 0,
        }
    }

    /// Append one frame to `out`.
    pub fn push(&mut self, out: &mut Vec<u8>, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.system as u32,
            component_id: self.component,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        // Writing into a Vec cannot fail.
        let _ = mavlink::write_v2_msg(out, header, msg);
    }

    /// One frame as a fresh buffer.
    pub fn frame(&mut self, msg: &MavMessage) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        self.push(&mut out, msg);
        out
    }
}

#[cfg(test)]
mod tests;
