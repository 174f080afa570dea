"""pymavlink against `quadpilot serve --signing-key`: an unsigned client and a wrong-key client
cannot set a parameter or arm; a client signing with the key can. A key holder whose clock is at
the 48-bit ceiling is heard, but does not drag the vehicle's stamps there: a client joining
afterwards with a correct clock is still heard and obeyed.

Usage: gcs_signing.py URL KEY   (URL e.g. udpout:127.0.0.1:14555; each client gets its own
local port, so the server sees three peers). KEY is 64 hex characters, or `passphrase:TEXT`
for the key MAVProxy's `signing setup TEXT` uses, SHA-256(TEXT), derived here with hashlib.
"""
import hashlib
import os
import sys
import time

# MAVLink 2 from the start: otherwise mavutil swaps its parser on the first v2 frame and the
# signing set up on the old one is lost.
os.environ["MAVLINK20"] = "1"

from gcs_common import TEXTS, armed, check, command, done, mavlink, recv, send_heartbeat
from pymavlink import mavutil


def client(url, key=None, sysid=255):
    m = mavutil.mavlink_connection(url, source_system=sysid, source_component=190,
                                   dialect="common")
    if key is not None:
        m.mav.signing.link_id = 1
        m.setup_signing(key, sign_outgoing=True)
    return m


def wait_hb(m, timeout=15):
    t0 = time.time()
    while time.time() - t0 < timeout:
        send_heartbeat(m)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None and hb.get_srcSystem() == 1:
            return hb
    raise Exception(f"no HEARTBEAT within {timeout} s")


def read_kp(m):
    m.mav.param_request_read_send(1, 1, b"QP_KP_X", -1)
    return recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "QP_KP_X").param_value


def no_ack(m, cmd, p1, wait=2.0):
    m.mav.command_long_send(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0)
    t0 = time.time()
    while time.time() - t0 < wait:
        a = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if a is not None and a.command == cmd:
            check(a.result != mavlink.MAV_RESULT_ACCEPTED, f"command {cmd} accepted unsigned")
            return
    # No answer at all: refused frames are not acted on.


def saw_text(m, needle, timeout=5):
    """A STATUSTEXT containing `needle`: already seen by any recv(), or the next ones."""
    if any(needle in t for t in TEXTS):
        return
    recv(m, ["STATUSTEXT"], timeout, cond=lambda t: needle in t.text)


EPOCH_OFFSET = 1420070400
DAY = 86400 * 100_000  # 10 us units


def now_ts():
    return int((time.time() - EPOCH_OFFSET) * 100_000)


def key_of(arg):
    if arg.startswith("passphrase:"):
        return hashlib.sha256(arg[len("passphrase:"):].encode("utf-8")).digest()
    return bytes.fromhex(arg)


def main(url, keyarg):
    key = key_of(keyarg)
    fig = {}
    signed = client(url, key, sysid=250)
    hb = wait_hb(signed)
    check(getattr(hb, "_signed", False), "the vehicle's HEARTBEAT is not signed")
    kp0 = read_kp(signed)

    # 1. Unsigned client: hears the (signed) vehicle, may read, may not write or arm.
    un = client(url, None, sysid=251)
    wait_hb(un)
    check(abs(read_kp(un) - kp0) < 1e-6, "unsigned read differs")
    un.mav.param_set_send(1, 1, b"QP_KP_X", kp0 + 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    no_ack(un, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    time.sleep(0.5)
    check(abs(read_kp(signed) - kp0) < 1e-6, "unsigned PARAM_SET took effect")
    check(not armed(wait_hb(signed)), "unsigned arm took effect")
    # The refusal is said in a STATUSTEXT (to every GCS).
    saw_text(signed, "refused unsigned")
    fig["unsigned_refused"] = True

    # 2. Wrong key: cannot even read our heartbeats (pymavlink drops them), and its writes
    # and commands are refused.
    wrong = client(url, bytes(32), sysid=252)
    for _ in range(3):
        send_heartbeat(wrong)
        wrong.mav.param_set_send(1, 1, b"QP_KP_X", kp0 + 4.0, mavlink.MAV_PARAM_TYPE_REAL32)
        wrong.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                    1, 0, 0, 0, 0, 0, 0)
        time.sleep(0.3)
    check(abs(read_kp(signed) - kp0) < 1e-6, "wrong-key PARAM_SET took effect")
    check(not armed(wait_hb(signed)), "wrong-key arm took effect")
    time.sleep(1.1)  # the refusal texts are rate-limited to one a second
    wrong.mav.param_set_send(1, 1, b"QP_KP_X", kp0 + 4.0, mavlink.MAV_PARAM_TYPE_REAL32)
    saw_text(signed, "refused bad signature")
    fig["wrong_key_refused"] = True

    # 3. The signed client sets a parameter and arms.
    t0 = time.time()
    signed.mav.param_set_send(1, 1, b"QP_KP_X", kp0 + 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    v = recv(signed, ["PARAM_VALUE"], 3,
             cond=lambda p: p.param_id == "QP_KP_X" and abs(p.param_value - (kp0 + 1.0)) < 1e-4)
    fig["signed_param_set_s"] = time.time() - t0
    _, fig["signed_arm_ack_s"] = command(signed, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    recv(signed, ["HEARTBEAT"], 3, cond=armed)
    command(signed, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    recv(signed, ["HEARTBEAT"], 3, cond=lambda h: not armed(h))
    fig["texts"] = [t for t in TEXTS if "refused" in t][:3]

    # 4. A key holder with a broken clock (stamps at the 48-bit ceiling): authentic, so heard,
    # but the vehicle's stamp follows it at most a day ahead of the vehicle's clock. Were it
    # at the ceiling, a client joining now would follow it there and its own stamps would
    # wrap to zero (refused as replays), and the vehicle would stamp every frame alike.
    skew = client(url, key, sysid=253)
    skew.mav.signing.timestamp = 2**48 - 1000
    for _ in range(3):
        send_heartbeat(skew)
        time.sleep(0.1)
    late = client(url, key, sysid=254)
    wait_hb(late)
    ahead = late.mav.signing.timestamp - now_ts()
    check(ahead < DAY + 60 * 100_000,
          f"the vehicle's stamps followed a broken clock: {ahead / 1e5:.0f} s ahead")
    fig["vehicle_ahead_after_skewed_peer_s"] = ahead / 1e5
    late.mav.param_set_send(1, 1, b"QP_KP_X", kp0 + 2.0, mavlink.MAV_PARAM_TYPE_REAL32)
    recv(late, ["PARAM_VALUE"], 3,
         cond=lambda p: p.param_id == "QP_KP_X" and abs(p.param_value - (kp0 + 2.0)) < 1e-4)
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
