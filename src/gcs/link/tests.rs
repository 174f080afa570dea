use super::signing::{Refusal, SetupRefusal, Signer};
use super::signing_state::setup_refusal_text;
use super::*;
use mavlink::dialects::common as mav;
use mavlink::Message;
use qp_wire::codec;
use qp_wire::framing::{self, Encoder};
use tokio::net::UdpSocket;

fn hb() -> MavMessage {
    MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA::default())
}

#[test]
fn endpoints_parse() {
    assert_eq!(
        Endpoint::parse("udpin:127.0.0.1:14555").unwrap(),
        Endpoint::UdpIn {
            local: "127.0.0.1:14555".parse().unwrap()
        }
    );
    assert_eq!(
        Endpoint::parse("udpout:127.0.0.1:1->127.0.0.1:2").unwrap(),
        Endpoint::UdpOut {
            local: "127.0.0.1:1".parse().unwrap(),
            remote: "127.0.0.1:2".parse().unwrap()
        }
    );
    assert!(Endpoint::parse("udpin:nonsense").is_err());
}

#[tokio::test]
async fn serves_several_peers_and_counts_garbage() {
    let (link, mut rx) = GcsLink::bind(&[Endpoint::UdpIn {
        local: "127.0.0.1:0".parse().unwrap(),
    }])
    .await
    .unwrap();
    let addr = link.local_addr(0).unwrap();
    let a = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut enc = Encoder::new(255, 190);
    a.send_to(&enc.frame(&hb()), addr).await.unwrap();
    b.send_to(b"\xfd\x09garbage\xfe", addr).await.unwrap();
    b.send_to(&enc.frame(&hb()), addr).await.unwrap();
    for _ in 0..2 {
        let m = tokio::time::timeout(Duration::from_secs(2), rx.recv())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(m.header.system_id, 255);
    }
    assert_eq!(link.peers().len(), 2);
    link.broadcast(&hb());
    let mut buf = [0u8; 512];
    for s in [&a, &b] {
        let (n, _) = tokio::time::timeout(Duration::from_secs(2), s.recv_from(&mut buf))
            .await
            .unwrap()
            .unwrap();
        let mut c = Counters::default();
        let mut got = Vec::new();
        framing::parse_datagram(&buf[..n], &mut c, |h, m| got.push((h, m)));
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].0.system_id, SYSTEM_ID as u32);
        assert_eq!(got[0].0.component_id, COMPONENT_ID);
    }
    let c = link.counters();
    assert!(c.rx.junk_bytes > 0 || c.rx.truncated > 0, "{c:?}");
    assert_eq!(c.peers_seen, 2);
}

#[tokio::test]
async fn udpout_sends_before_anyone_talks() {
    let gcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let (link, _rx) = GcsLink::bind(&[Endpoint::UdpOut {
        local: "127.0.0.1:0".parse().unwrap(),
        remote: gcs.local_addr().unwrap(),
    }])
    .await
    .unwrap();
    link.broadcast(&hb());
    let mut buf = [0u8; 512];
    let (n, from) = tokio::time::timeout(Duration::from_secs(2), gcs.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(n > 0);
    assert_eq!(from, link.local_addr(0).unwrap());
}

fn signed_frame(key: [u8; 32], link: u8, ts: u64, msg: &MavMessage) -> Vec<u8> {
    let s = Signer::new(SigningKey(key));
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    signing::serialise(h, msg, Some((&s, link, ts)))
        .raw_bytes()
        .to_vec()
}

#[test]
fn receive_path_counts_signed_unsigned_wrong_key_and_replayed() {
    let key = [3u8; 32];
    let mut rx = RxPath::new(Some(SigningKey(key)));
    let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
    let now = signing::now_timestamp();
    let good = signed_frame(key, 0, now, &cmd);
    let wrong = signed_frame([4u8; 32], 0, now + 1, &cmd);
    let unsigned = Encoder::new(255, 190).frame(&cmd);
    let unsigned_hb = Encoder::new(255, 190).frame(&hb());
    let mut verdicts = Vec::new();
    for d in [&good, &wrong, &unsigned, &good, &unsigned_hb] {
        rx.receive(d, now, |_, _, a| verdicts.push(a));
    }
    // Two frames in one datagram, the second a fresh signed one.
    let mut two = signed_frame(key, 0, now + 2, &cmd);
    two.extend(signed_frame(key, 0, now + 3, &hb()));
    rx.receive(&two, now, |_, _, a| verdicts.push(a));
    use signing::Refusal as R;
    assert_eq!(
        verdicts,
        vec![
            Auth::Signed,
            Auth::Refused(R::BadSignature),
            Auth::Refused(R::Unsigned),
            Auth::Refused(R::Replayed),
            Auth::UnsignedAccepted,
            Auth::Signed,
            Auth::Signed,
        ]
    );
    let c = rx.counters;
    assert_eq!(c.rx.frames, 7);
    assert_eq!(c.auth.total(), 7);
    assert_eq!(
        (
            c.auth.signed,
            c.auth.bad_signature,
            c.auth.unsigned_refused,
            c.auth.replayed
        ),
        (3, 1, 1, 1)
    );
    assert_eq!(c.auth.unsigned_accepted, 1);
}

fn setup(key: [u8; 32], ts: u64, target: u8) -> MavMessage {
    MavMessage::SETUP_SIGNING(mav::SETUP_SIGNING_DATA {
        initial_timestamp: ts,
        target_system: target,
        target_component: 0,
        secret_key: key,
    })
}

fn verdicts(rx: &mut RxPath, d: &[u8], now: u64) -> Vec<Auth> {
    let mut v = Vec::new();
    rx.receive(d, now, |_, _, a| v.push(a));
    v
}

#[test]
fn setup_signing_on_an_unsigned_link_installs_the_key_for_the_next_frames() {
    let key = [0x42u8; 32];
    let now = signing::now_timestamp();
    let mut rx = RxPath::new(None);
    let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
    let mut enc = Encoder::new(255, 190);
    // Not for us: nothing happens.
    assert_eq!(
        verdicts(&mut rx, &enc.frame(&setup(key, now, 2)), now),
        vec![Auth::Unchecked]
    );
    assert!(rx.key().is_none());
    assert_eq!(rx.counters.setup_signing, SetupCounters::default());
    // SETUP_SIGNING then an unsigned command in the same datagram: the key applies to
    // the command already.
    let mut d = enc.frame(&setup(key, now + 1_000_000, 1));
    d.extend(enc.frame(&cmd));
    assert_eq!(
        verdicts(&mut rx, &d, now),
        vec![Auth::Unchecked, Auth::Refused(Refusal::Unsigned)]
    );
    assert_eq!(rx.key(), Some(&SigningKey(key)));
    assert_eq!(rx.counters.setup_signing.installed, 1);
    assert_eq!(rx.take_events(), vec![KeyEvent::Installed(255, 190)]);
    // The initial timestamp (ahead of the clock) raised the local stamp.
    assert!(rx.timestamp() >= now + 1_000_000);
    let good = signed_frame(key, 0, now + 2_000_000, &cmd);
    assert_eq!(verdicts(&mut rx, &good, now), vec![Auth::Signed]);
}

#[test]
fn setup_signing_with_a_key_set_must_be_signed_with_it() {
    let (k1, k2, k3) = ([1u8; 32], [2u8; 32], [3u8; 32]);
    let now = signing::now_timestamp();
    let mut rx = RxPath::new(Some(SigningKey(k1)));
    let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
    // Unsigned, and signed with a wrong key: refused, counted, key kept.
    let unsigned = Encoder::new(255, 190).frame(&setup(k2, now, 1));
    assert_eq!(
        verdicts(&mut rx, &unsigned, now),
        vec![Auth::Refused(Refusal::Unsigned)]
    );
    let wrong = signed_frame(k3, 0, now + 1, &setup(k2, now, 1));
    assert_eq!(
        verdicts(&mut rx, &wrong, now),
        vec![Auth::Refused(Refusal::BadSignature)]
    );
    assert_eq!(rx.counters.setup_signing.refused, 2);
    assert_eq!(
        rx.take_events(),
        vec![
            KeyEvent::Refused(SetupRefusal::NotSigned(Refusal::Unsigned), 255, 190),
            KeyEvent::Refused(SetupRefusal::NotSigned(Refusal::BadSignature), 255, 190),
        ]
    );
    assert_eq!(rx.key(), Some(&SigningKey(k1)));
    let old_cmd = signed_frame(k1, 0, now + 2, &cmd);
    assert_eq!(verdicts(&mut rx, &old_cmd, now), vec![Auth::Signed]);
    // Signed with the current key: k2 from the next frame on.
    let ok = signed_frame(k1, 0, now + 3, &setup(k2, 0, 1));
    assert_eq!(verdicts(&mut rx, &ok, now), vec![Auth::Signed]);
    assert_eq!(rx.key(), Some(&SigningKey(k2)));
    assert_eq!(
        verdicts(&mut rx, &signed_frame(k1, 0, now + 4, &cmd), now),
        vec![Auth::Refused(Refusal::BadSignature)]
    );
    assert_eq!(
        verdicts(&mut rx, &signed_frame(k2, 0, now + 5, &cmd), now),
        vec![Auth::Signed]
    );
    // A replay of the accepted SETUP_SIGNING (old key, old stamp) changes nothing.
    assert_eq!(
        verdicts(&mut rx, &ok, now),
        vec![Auth::Refused(Refusal::BadSignature)]
    );
    // All-zero key, signed with k2: signing off.
    let off = signed_frame(k2, 0, now + 6, &setup([0; 32], 0, 1));
    assert_eq!(verdicts(&mut rx, &off, now), vec![Auth::Signed]);
    assert!(rx.key().is_none());
    assert_eq!(rx.counters.setup_signing.disabled, 1);
    let unsigned_cmd = Encoder::new(255, 190).frame(&cmd);
    assert_eq!(verdicts(&mut rx, &unsigned_cmd, now), vec![Auth::Unchecked]);
    // Back on with k2 (unsigned: signing is off): the replay table survived, so the old
    // k2 command is still a replay.
    let on = Encoder::new(255, 190).frame(&setup(k2, 0, 1));
    verdicts(&mut rx, &on, now);
    assert_eq!(rx.key(), Some(&SigningKey(k2)));
    assert_eq!(
        verdicts(&mut rx, &signed_frame(k2, 0, now + 5, &cmd), now),
        vec![Auth::Refused(Refusal::Replayed)]
    );
    assert_eq!(rx.counters.setup_signing.installed, 2);
}

#[tokio::test]
async fn setup_signing_is_persisted_and_a_restart_never_stamps_behind() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("signing.bin");
    let key = [9u8; 32];
    let link = GcsLink::detached(LinkOptions::default()).unwrap();
    link.persist_signing(path.clone(), None, signing::FarAhead::Keep)
        .unwrap();
    assert_eq!(
        SigningState::load(&path).unwrap().unwrap().key,
        None,
        "written at once, signing off"
    );
    let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
    // A key 100 s ahead of the clock, set over the link.
    let ahead = signing::now_timestamp() + 10_000_000;
    let msgs = link.ingest(
        0,
        peer,
        &Encoder::new(255, 190).frame(&setup(key, ahead, 1)),
    );
    assert_eq!(msgs.len(), 1);
    assert!(link.signing());
    let st = SigningState::load(&path).unwrap().unwrap();
    assert_eq!(st.key, Some(SigningKey(key)));
    assert!(st.timestamp >= ahead);
    // Sends are signed with it, stamped ahead, and announced.
    link.send_to(
        PeerId {
            socket: 0,
            addr: peer,
        },
        &hb(),
    );
    let sent = link.take_outbox();
    assert_eq!(sent.len(), 2, "the announcement and the heartbeat");
    let mut check = RxPath::new(Some(SigningKey(key)));
    let mut last = 0;
    for (_, bytes) in &sent {
        assert_eq!(verdicts(&mut check, bytes, 0), vec![Auth::Signed]);
        last = framing::signature(bytes).unwrap().timestamp;
        assert!(last >= ahead);
    }
    link.save_signing_state().unwrap();
    let stored = SigningState::load(&path).unwrap().unwrap();
    assert!(stored.timestamp >= last);
    // "Restart": a new link with the stored key and stamp.
    let again = GcsLink::detached(LinkOptions {
        signing_key: stored.key.clone(),
        tlog: None,
        ..LinkOptions::default()
    })
    .unwrap();
    again
        .persist_signing(path.clone(), Some(&stored), signing::FarAhead::Keep)
        .unwrap();
    assert!(again.signing_state().timestamp >= stored.timestamp + signing::RESTART_MARGIN);
    let c = again.counters();
    assert_eq!((c.state_writes, c.state_write_errors), (1, 0));
    // A refused SETUP_SIGNING is counted and said, and the key stays.
    let msgs = again.ingest(
        0,
        peer,
        &Encoder::new(255, 190).frame(&setup([7; 32], 0, 1)),
    );
    assert_eq!(msgs[0].auth, Auth::Refused(Refusal::Unsigned));
    assert_eq!(again.counters().setup_signing.refused, 1);
    assert_eq!(again.signing_state().key, Some(SigningKey(key)));
    let texts: Vec<String> = again
        .take_outbox()
        .iter()
        .filter_map(|(_, b)| {
            let mut c = Counters::default();
            let mut t = None;
            framing::parse_datagram(b, &mut c, |_, m| {
                if let MavMessage::STATUSTEXT(s) = m {
                    t = Some(String::from_utf8_lossy(&s.text.to_vec()).to_string());
                }
            });
            t
        })
        .collect();
    assert!(
        texts
            .iter()
            .any(|t| t.contains("SETUP_SIGNING refused (unsigned)")),
        "{texts:?}"
    );
}

#[tokio::test]
async fn the_tlog_never_holds_a_setup_signing_key() {
    let dir = tempfile::tempdir().unwrap();
    let tlog = dir.path().join("gcs.tlog");
    let link = GcsLink::detached(LinkOptions {
        signing_key: None,
        tlog: Some(tlog.clone()),
        ..LinkOptions::default()
    })
    .unwrap();
    let secret = [0xC3u8; 32];
    let mut enc = Encoder::new(255, 190);
    let mut d = enc.frame(&hb());
    d.extend(enc.frame(&setup(secret, 0, 1)));
    d.extend(enc.frame(&hb()));
    // Also one for another system: a key is a key.
    let other = enc.frame(&setup(secret, 0, 7));
    let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
    assert_eq!(link.ingest(0, peer, &d).len(), 3);
    assert_eq!(link.ingest(0, peer, &other).len(), 1);
    assert!(link.signing());
    drop(link);
    let bytes = std::fs::read(&tlog).unwrap();
    assert!(
        !bytes.windows(32).any(|w| w == secret),
        "the secret key is in the tlog"
    );
    // The heartbeats around it are kept, and the file is a well-formed tlog record by
    // record (read as one datagram instead, a timestamp byte that looks like a frame
    // marker can swallow the rest: the test then failed on some wall-clock times).
    let records = crate::tlog::TlogReader::new(&bytes[..]).read_all().unwrap();
    let n = records
        .iter()
        .filter(|r| matches!(r.message, MavMessage::HEARTBEAT(_)))
        .count();
    assert_eq!(n, 2, "heartbeats in the tlog: {records:?}");
    assert!(records
        .iter()
        .all(|r| !matches!(r.message, MavMessage::SETUP_SIGNING(_))));
    // `other` is a SETUP_SIGNING frame indeed (a key the tlog had to leave out).
    let setup_signing_id = mav::MavMessage::SETUP_SIGNING(Default::default()).message_id();
    assert_eq!(framing::message_id(&other), Some(setup_signing_id));
    assert_ne!(
        framing::message_id(&enc.frame(&hb())),
        Some(setup_signing_id)
    );
}

#[tokio::test]
async fn signed_link_sends_signed_frames_with_socket_link_id() {
    let gcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let key = [5u8; 32];
    let (link, _rx) = GcsLink::bind_with(
        &[Endpoint::UdpOut {
            local: "127.0.0.1:0".parse().unwrap(),
            remote: gcs.local_addr().unwrap(),
        }],
        LinkOptions {
            signing_key: Some(SigningKey(key)),
            tlog: None,
            ..LinkOptions::default()
        },
    )
    .await
    .unwrap();
    link.broadcast(&hb());
    link.broadcast(&hb());
    let mut check = RxPath::new(Some(SigningKey(key)));
    let mut buf = [0u8; 512];
    for _ in 0..2 {
        let (n, _) = tokio::time::timeout(Duration::from_secs(2), gcs.recv_from(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(framing::is_signed(&buf[..n]), "signed flag");
        let mut v = Vec::new();
        check.receive(&buf[..n], signing::now_timestamp(), |_, _, a| v.push(a));
        assert_eq!(v, vec![Auth::Signed]);
    }
}

/// The STATUSTEXTs among `sent`.
fn texts_of(sent: &[(PeerId, Vec<u8>)]) -> Vec<String> {
    let mut out = Vec::new();
    for (_, b) in sent {
        framing::parse_datagram(b, &mut Counters::default(), |_, m| {
            if let MavMessage::STATUSTEXT(s) = m {
                out.push(codec::statustext_str(&s));
            }
        });
    }
    out
}

#[test]
fn setup_refusal_texts_fit_a_statustext_with_reason_and_count_whole() {
    use signing::{Refusal, SetupRefusal as R};
    let all = [
        R::NotSigned(Refusal::Unsigned),
        R::NotSigned(Refusal::BadSignature),
        R::NotSigned(Refusal::Replayed),
        R::BadTimestamp,
        R::TooFarAhead,
        R::PolicyRefuse,
        R::PolicyNeedsKey,
    ];
    for why in all {
        // Whole for every count below 10^8 (a refusal a microsecond for 100 s).
        for n in [1, 99, 100, 123_456, 99_999_999] {
            let t = setup_refusal_text(why, 255, 255, n);
            assert!(t.len() <= codec::STATUSTEXT_LEN, "{t:?}");
            assert!(
                t.contains(why.as_str()) && t.ends_with(&format!(" #{n}")),
                "{t:?}"
            );
        }
    }
    assert_eq!(
        setup_refusal_text(R::NotSigned(Refusal::Unsigned), 255, 190, 3),
        "SETUP_SIGNING refused (unsigned) 255/190 #3"
    );
}

#[test]
fn setup_signing_policies_decide_who_may_set_the_key() {
    use signing::SetupPolicy;
    let (k1, k2) = ([0x11u8; 32], [0x22u8; 32]);
    let now = signing::now_timestamp();
    let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
    let mut enc = Encoder::new(255, 190);
    let link = |key: Option<[u8; 32]>, p| {
        GcsLink::detached(LinkOptions {
            signing_key: key.map(SigningKey),
            setup_signing: p,
            ..LinkOptions::default()
        })
        .unwrap()
    };
    // Signed, no key: an unsigned SETUP_SIGNING (anyone on the network) is refused and
    // said; the vehicle stays unsigned and keeps taking unsigned commands.
    let l = link(None, SetupPolicy::Signed);
    l.ingest(0, peer, &enc.frame(&setup(k1, now, 1)));
    assert!(!l.signing());
    assert_eq!(l.counters().setup_signing.refused, 1);
    let texts = texts_of(&l.take_outbox());
    assert!(
        texts
            .iter()
            .any(|t| t == "SETUP_SIGNING refused (policy: signed) 255/190 #1"),
        "{texts:?}"
    );
    let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA::default());
    assert_eq!(l.ingest(0, peer, &enc.frame(&cmd))[0].auth, Auth::Unchecked);
    // Signed, a key set: the key holder rotates it; the new key is in force.
    let l = link(Some(k1), SetupPolicy::Signed);
    l.ingest(0, peer, &signed_frame(k1, 0, now + 1, &setup(k2, now, 1)));
    assert_eq!(l.signing_state().key, Some(SigningKey(k2)));
    assert_eq!(l.counters().setup_signing.installed, 1);
    // Refuse: not from anyone, not even the key holder, not even "off".
    let l = link(Some(k1), SetupPolicy::Refuse);
    l.ingest(0, peer, &signed_frame(k1, 0, now + 1, &setup(k2, now, 1)));
    l.ingest(
        0,
        peer,
        &signed_frame(k1, 0, now + 2, &setup([0; 32], 0, 1)),
    );
    assert_eq!(l.signing_state().key, Some(SigningKey(k1)));
    assert_eq!(l.counters().setup_signing.refused, 2);
    let l = link(None, SetupPolicy::Refuse);
    l.ingest(0, peer, &enc.frame(&setup(k1, now, 1)));
    assert!(!l.signing());
    // Open (the default): as before, an unsigned vehicle takes a key.
    let l = link(None, SetupPolicy::default());
    l.ingest(0, peer, &enc.frame(&setup(k1, now, 1)));
    assert_eq!(l.signing_state().key, Some(SigningKey(k1)));
}

#[test]
fn setup_signing_far_ahead_of_the_clock_is_refused_even_unsigned_with_signing_off() {
    let key = [0x5Au8; 32];
    let now = signing::now_timestamp();
    let link = GcsLink::detached(LinkOptions::default()).unwrap();
    let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
    let mut enc = Encoder::new(255, 190);
    // The 48-bit ceiling, and just over a day ahead: refused, counted, said; signing stays
    // off and the local stamp is not raised.
    for ts in [
        signing::MAX_TIMESTAMP,
        now + signing::FUTURE_WINDOW + 100_000,
    ] {
        let msgs = link.ingest(0, peer, &enc.frame(&setup(key, ts, 1)));
        assert_eq!(msgs[0].auth, Auth::Unchecked);
        assert!(!link.signing());
        assert!(link.signing_state().timestamp < now + signing::FUTURE_WINDOW);
    }
    let c = link.counters().setup_signing;
    assert_eq!((c.installed, c.refused), (0, 2));
    let texts = texts_of(&link.take_outbox());
    assert!(
        texts
            .iter()
            .any(|t| t == "SETUP_SIGNING refused (stamp ahead) 255/190 #1"),
        "{texts:?}"
    );
    // A GCS sending "now" (MAVProxy, Mission Planner) still sets the key; an hour ahead too.
    link.ingest(0, peer, &enc.frame(&setup(key, now + 360_000_000, 1)));
    assert!(link.signing());
    assert!(link.signing_state().timestamp >= now + 360_000_000);
    // Signed with the key now, a far-ahead SETUP_SIGNING is refused all the same.
    let far = signed_frame(key, 0, now + 1, &setup([6; 32], signing::MAX_TIMESTAMP, 1));
    link.ingest(0, peer, &far);
    assert_eq!(link.counters().setup_signing.refused, 3);
    assert_eq!(link.signing_state().key, Some(SigningKey(key)));
    // Outgoing stamps are not at the ceiling.
    let hb_peer = PeerId {
        socket: 0,
        addr: peer,
    };
    link.take_outbox();
    link.send_to(hb_peer, &hb());
    let (_, bytes) = link.take_outbox().pop().unwrap();
    assert!(framing::signature(&bytes).unwrap().timestamp < now + signing::FUTURE_WINDOW);
}

#[test]
fn a_poisoned_stored_stamp_is_ignored_when_the_key_is_given_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("signing.bin");
    let key = SigningKey([0x21; 32]);
    let poisoned = SigningState {
        key: Some(key.clone()),
        timestamp: signing::MAX_TIMESTAMP,
    };
    let now = signing::now_timestamp();
    let opts = || LinkOptions {
        signing_key: Some(key.clone()),
        ..LinkOptions::default()
    };
    // Key given at start: the stamps start from the clock, and the file is repaired.
    let link = GcsLink::detached(opts()).unwrap();
    link.persist_signing(path.clone(), Some(&poisoned), signing::FarAhead::Ignore)
        .unwrap();
    let ts = link.signing_state().timestamp;
    assert!(ts < now + signing::FUTURE_WINDOW, "{ts}");
    assert!(SigningState::load(&path).unwrap().unwrap().timestamp < signing::MAX_TIMESTAMP);
    // A new GCS stream at the clock is accepted (it was "over a minute behind" before).
    let fresh = signed_frame(key.0, 0, signing::now_timestamp(), &hb());
    let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
    assert_eq!(link.ingest(0, peer, &fresh)[0].auth, Auth::Signed);
    // Key from the file: the file is the only authority, kept.
    let kept = GcsLink::detached(opts()).unwrap();
    kept.persist_signing(path, Some(&poisoned), signing::FarAhead::Keep)
        .unwrap();
    assert_eq!(kept.signing_state().timestamp, signing::MAX_TIMESTAMP);
}

#[tokio::test]
async fn a_jump_ahead_is_written_at_once_not_at_the_next_period() {
    // The writer's period starts at its first poll, after this; a machine that stalled this
    // thread for a whole period may see a periodic write (or the wall clock alone rise by the
    // early-write margin), which proves nothing either way.
    let started = std::time::Instant::now();
    let within_period = || started.elapsed() < signing::STATE_WRITE_PERIOD;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("signing.bin");
    let key = [0x77u8; 32];
    let link = GcsLink::detached(LinkOptions {
        signing_key: Some(SigningKey(key)),
        ..LinkOptions::default()
    })
    .unwrap();
    link.persist_signing(path.clone(), None, signing::FarAhead::Keep)
        .unwrap();
    let stored = || SigningState::load(&path).unwrap().unwrap().timestamp;
    let peer: SocketAddr = "127.0.0.1:9".parse().unwrap();
    // A small step (half the early-write rise above what was stored, however long the set-up
    // took) is left to the periodic writer.
    let now = signing::now_timestamp();
    let stored0 = stored();
    let small = stored0 + signing::EARLY_WRITE_RISE / 2;
    link.ingest(0, peer, &signed_frame(key, 0, small, &hb()));
    for _ in 0..50 {
        tokio::task::yield_now().await;
    }
    // Quiet: neither the period nor the wall clock alone (the local stamp follows it) can have
    // written; a thread stalled that long by a loaded machine proves nothing either way.
    let quiet = within_period() && signing::now_timestamp() < stored0 + signing::EARLY_WRITE_RISE;
    assert!(stored() < small || !quiet);
    if quiet {
        assert_eq!(link.counters().state_writes_early, 0);
    }
    // A GCS an hour ahead pulls the local stamp up: the writer (woken, not the receive
    // path) stores it before the period is out. This test runs on one thread and the
    // period's first tick is 10 s away, so only the wake-up can have written it.
    let ahead = now + 3600 * 100_000;
    link.ingest(0, peer, &signed_frame(key, 0, ahead, &hb()));
    let mut yields = 0;
    while stored() < ahead {
        yields += 1;
        assert!(yields < 10_000, "the jump was never written");
        tokio::task::yield_now().await;
    }
    let c = link.counters();
    if within_period() {
        // The jump was written by the wake-up, not by the period. Until the wall clock alone
        // has risen by the early-write margin, nothing else can have written early; after
        // that (a thread stalled by a loaded machine), the small step may have been too.
        let clock_risen = signing::now_timestamp() >= stored0 + signing::EARLY_WRITE_RISE;
        let allowed = if clock_risen { 1..=2 } else { 1..=1 };
        assert!(allowed.contains(&c.state_writes_early), "{c:?}");
    }
    assert_eq!(c.state_write_errors, 0);
    // A restart after a SIGKILL now never stamps behind what was sent after the jump.
    assert!(signing::start_stamp(stored(), now, signing::FarAhead::Ignore) > ahead + 1000);
}
