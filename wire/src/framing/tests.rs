use super::*;
use crate::codec::heartbeat_vehicle;
use mavlink::dialects::common as mav;

#[test]
fn bad_crc_truncated_junk_unknown() {
    let mut enc = Encoder::sitl();
    let good = enc.frame(&MavMessage::HEARTBEAT(heartbeat_vehicle(
        true,
        mav::MavState::MAV_STATE_ACTIVE,
    )));
    let mut c = Counters::default();
    let mut n = 0;
    // junk + good + truncated
    let mut d = vec![1u8, 2, 3];
    d.extend_from_slice(&good);
    d.extend_from_slice(&good[..good.len() - 3]);
    parse_datagram(&d, &mut c, |_, _| n += 1);
    assert_eq!((n, c.truncated, c.junk_bytes >= 3), (1, 1, true));
    // bad crc
    let mut bad = good.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x55;
    parse_datagram(&bad, &mut c, |_, _| n += 1);
    assert_eq!((n, c.bad_crc), (1, 1));
    // unknown id: a frame for msg id 0xABCDEF with a self-consistent CRC (extra 0)
    let mut u = good.clone();
    u[V2_MSG_ID].copy_from_slice(&[0xEF, 0xCD, 0xAB]);
    let crc_at = u.len() - 2;
    let crc = mavlink::calculate_crc(&u[1..crc_at], 0);
    u[crc_at..].copy_from_slice(&crc.to_le_bytes());
    parse_datagram(&u, &mut c, |_, _| n += 1);
    assert_eq!((n, c.unknown_id), (1, 1));
}

#[test]
fn walk_frames_hands_out_each_frames_bytes_and_accounts_for_every_byte() {
    // A deterministic xorshift: valid v1/v2 frames, random bytes, flipped and cut ones.
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let hb = MavMessage::HEARTBEAT(heartbeat_vehicle(true, mav::MavState::MAV_STATE_ACTIVE));
    let mut enc = Encoder::new(255, 190);
    let v1 = {
        let mut out = Vec::new();
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        mavlink::write_versioned_msg(&mut out, MavlinkVersion::V1, h, &hb).unwrap();
        out
    };
    let mut c = Counters::default();
    let mut by_parse = Counters::default();
    let mut framed = 0;
    for _ in 0..20_000 {
        let mut d = Vec::new();
        let mut clean = Vec::new();
        for _ in 0..(next() % 3) {
            let f = if next() % 3 == 0 {
                v1.clone()
            } else {
                enc.frame(&hb)
            };
            clean.push(f.clone());
            d.extend(f);
        }
        let untouched = d.clone();
        for _ in 0..(next() % 16) {
            d.push(next() as u8);
        }
        if !d.is_empty() && next() % 2 == 0 {
            let i = (next() as usize) % d.len();
            d[i] ^= 1 << (next() % 8);
        }
        if !d.is_empty() && next() % 4 == 0 {
            d.truncate((next() as usize) % d.len());
        }
        let junk_before = c.junk_bytes;
        let (mut raws, mut msgs) = (Vec::new(), Vec::new());
        walk_frames(&d, &mut c, |raw, h, m| {
            raws.push(raw.to_vec());
            msgs.push((h, m));
        });
        let total: usize = raws.iter().map(Vec::len).sum();
        assert_eq!(total as u64 + c.junk_bytes - junk_before, d.len() as u64);
        for (raw, (_, m)) in raws.iter().zip(&msgs) {
            // Each frame's bytes are that frame alone.
            let mut one = Vec::new();
            parse_datagram(raw, &mut Counters::default(), |_, m| one.push(m));
            assert_eq!(one, vec![m.clone()]);
        }
        if d.starts_with(&untouched) {
            assert_eq!(&raws[..clean.len()], &clean[..]);
        }
        let mut parsed = Vec::new();
        parse_datagram(&d, &mut by_parse, |h, m| parsed.push((h, m)));
        assert_eq!(parsed, msgs);
        framed += msgs.len();
    }
    assert_eq!(c, by_parse);
    assert!(framed > 10_000 && c.bad_crc > 0 && c.truncated > 0 && c.junk_bytes > 0);
}

#[test]
fn layout_helpers_read_what_the_encoder_wrote() {
    let hb = MavMessage::HEARTBEAT(heartbeat_vehicle(true, mav::MavState::MAV_STATE_ACTIVE));
    let f = Encoder::new(255, 190).frame(&hb);
    assert_eq!(frame_len(&f[..3]), Some(f.len()));
    assert_eq!(message_id(&f), Some(0));
    assert!(!is_signed(&f) && signature(&f).is_none());
    let mut v1 = Vec::new();
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    mavlink::write_versioned_msg(&mut v1, MavlinkVersion::V1, h, &hb).unwrap();
    assert_eq!(frame_len(&v1[..2]), Some(v1.len()));
    assert_eq!(message_id(&v1), Some(0));
    assert_eq!(
        (frame_len(&[0x42, 1, 2]), frame_len(&[STX_V2, 9])),
        (None, None)
    );
    // A signed frame: flag, length and the block at its end.
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(h, &hb);
    *raw.signature_link_id_mut() = 7;
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&0x0123_4567_89ABu64.to_le_bytes()[..6]);
    let s = raw.raw_bytes();
    assert!(is_signed(s));
    assert_eq!(frame_len(&s[..3]), Some(s.len()));
    let sig = signature(s).unwrap();
    assert_eq!((sig.link_id, sig.timestamp), (7, 0x0123_4567_89AB));
}
