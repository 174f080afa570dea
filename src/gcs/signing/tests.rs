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
