"""pymavlink gives an unsigned `quadpilot serve` a key with SETUP_SIGNING, the way MAVProxy's
`signing setup` does (send SETUP_SIGNING, then sign with the key locally):
- before: an unsigned client sets a parameter; a SETUP_SIGNING whose initial timestamp is the
  48-bit ceiling (more than a day ahead of the vehicle's clock) is refused and said, and signing
  stays off;
- after: unsigned commands are refused, the key holder's are accepted, and the vehicle's stamps
  follow the SETUP_SIGNING initial timestamp (one hour ahead of the clock here);
- SETUP_SIGNING unsigned, or signed with another key, while a key is set: refused, said in a
  STATUSTEXT, and the key stays;
- the key holder turns signing off with an all-zero key (signed), then on again.

Usage: gcs_setup_signing.py URL KEYHEX OTHERKEYHEX   (URL e.g. udpout:127.0.0.1:14555)."""
import os
import sys
import time

os.environ["MAVLINK20"] = "1"

from gcs_common import TEXTS, armed, check, command, done, mavlink, recv
from gcs_signing import client, no_ack, read_kp, wait_hb

EPOCH_OFFSET = 1420070400
AHEAD = 3600 * 100_000  # one hour, in 10 us units


def now_ts():
    return int((time.time() - EPOCH_OFFSET) * 100_000)


def set_kp(m, value):
    """PARAM_SET, answered with the new value."""
    m.mav.param_set_send(1, 1, b"QP_KP_X", value, mavlink.MAV_PARAM_TYPE_REAL32)
    recv(m, ["PARAM_VALUE"], 3,
         cond=lambda p: p.param_id == "QP_KP_X" and abs(p.param_value - value) < 1e-4)


def kp_unchanged(m, un, value, what):
    un.mav.param_set_send(1, 1, b"QP_KP_X", value + 7.0, mavlink.MAV_PARAM_TYPE_REAL32)
    time.sleep(0.5)
    check(abs(read_kp(m) - value) < 1e-4, what)


def expect_text(m, needle, timeout=5):
    """A STATUSTEXT containing `needle` from now on (TEXTS was cleared before the trigger)."""
    if not any(needle in t for t in TEXTS):
        recv(m, ["STATUSTEXT"], timeout, cond=lambda t: needle in t.text)
    SEEN.extend(TEXTS)
    del TEXTS[:]


SEEN = []


def main(url, keyhex, otherhex):
    key = bytes.fromhex(keyhex)
    other = bytes.fromhex(otherhex)
    fig = {}

    # 0. Signing off: everyone may write.
    admin = client(url, None, sysid=250)
    hb = wait_hb(admin)
    check(not hb.get_signed(), "the vehicle signs before it has a key")
    kp0 = read_kp(admin)
    set_kp(admin, kp0 + 1.0)

    # 0b. One unsigned packet at the 48-bit ceiling would otherwise saturate every later stamp,
    # for good (persisted): refused, said, and signing stays off.
    del TEXTS[:]
    admin.mav.setup_signing_send(1, 0, list(key), 2**48 - 1)
    expect_text(admin, "SETUP_SIGNING refused (stamp ahead) 250/190 #1")
    check(not wait_hb(admin).get_signed(), "a far-ahead SETUP_SIGNING set the key")
    set_kp(admin, kp0 + 1.5)

    # 1. SETUP_SIGNING (unsigned: signing is off), then sign with the key, as MAVProxy does.
    t0 = time.time()
    initial = now_ts() + AHEAD
    del TEXTS[:]
    admin.mav.setup_signing_send(1, 0, list(key), initial)
    admin.mav.signing.link_id = 1
    admin.setup_signing(key, sign_outgoing=True)
    expect_text(admin, "signing key set by 250/190")
    hb = wait_hb(admin)
    check(hb.get_signed(), "the vehicle's HEARTBEAT is not signed after SETUP_SIGNING")
    fig["setup_to_signed_heartbeat_s"] = time.time() - t0
    # pymavlink's local stamp follows the newest accepted one: the vehicle's, an hour ahead.
    check(admin.mav.signing.timestamp >= initial,
          f"vehicle stamps {admin.mav.signing.timestamp} behind the initial {initial}")
    fig["vehicle_stamp_ahead_s"] = (admin.mav.signing.timestamp - now_ts()) / 1e5
    set_kp(admin, kp0 + 2.0)
    _, fig["signed_arm_ack_s"] = command(admin, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    recv(admin, ["HEARTBEAT"], 3, cond=armed)
    command(admin, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    recv(admin, ["HEARTBEAT"], 3, cond=lambda h: not armed(h))

    # 2. An unsigned client: may read, may not write or arm.
    un = client(url, None, sysid=251)
    wait_hb(un)
    kp_unchanged(admin, un, kp0 + 2.0, "unsigned PARAM_SET took effect after SETUP_SIGNING")
    no_ack(un, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    check(not armed(wait_hb(admin)), "unsigned arm took effect after SETUP_SIGNING")
    expect_text(admin, "refused unsigned")

    # 3. SETUP_SIGNING unsigned while a key is set: refused, said, key kept.
    time.sleep(1.1)  # the refusal texts are rate-limited to one a second
    del TEXTS[:]
    un.mav.setup_signing_send(1, 0, list(other), now_ts())
    expect_text(admin, "SETUP_SIGNING refused (unsigned) 251/190 #2")
    set_kp(admin, kp0 + 3.0)  # the old key still works
    kp_unchanged(admin, un, kp0 + 3.0, "unsigned PARAM_SET took effect after a refused SETUP")

    # 4. SETUP_SIGNING signed with another key (trying to turn signing off): refused too.
    time.sleep(1.1)
    wrong = client(url, other, sysid=252)
    del TEXTS[:]
    wrong.mav.setup_signing_send(1, 0, [0] * 32, 0)
    expect_text(admin, "SETUP_SIGNING refused (bad signature) 252/190 #3")
    set_kp(admin, kp0 + 4.0)
    kp_unchanged(admin, un, kp0 + 4.0, "signing went off on a wrong-key SETUP_SIGNING")

    # 5. The key holder turns signing off (all-zero key, signed with the key), then stops
    # signing itself, as MAVProxy's `signing disable` does (pymavlink with a key drops the
    # now unsigned frames) ...
    del TEXTS[:]
    admin.mav.setup_signing_send(1, 0, [0] * 32, 0)
    admin.disable_signing()
    expect_text(admin, "signing off, by 250/190")
    check(not wait_hb(admin).get_signed(), "HEARTBEAT still signed after signing off")
    set_kp(un, kp0 + 5.0)
    # ... and on again (unsigned SETUP_SIGNING: signing is off).
    del TEXTS[:]
    admin.mav.setup_signing_send(1, 0, list(key), now_ts())
    admin.setup_signing(key, sign_outgoing=True)
    expect_text(admin, "signing key set by 250/190")
    kp_unchanged(admin, un, kp0 + 5.0, "unsigned PARAM_SET took effect after re-enabling")
    set_kp(admin, kp0 + 6.0)
    fig["texts"] = [t for t in SEEN if "signing" in t.lower()][:6]
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3])
