"""The mission protocol's item plumbing shared by the fence and rally scripts (tests/fences.rs):
MISSION_ITEM_INT fields, an upload answered request by request, a download, a comparison of
what came back, and an upload that must be refused with the stored items kept."""
import time

import gcs_common
from gcs_common import TEXTS, check, mavlink, recv

GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


def item(seq, frame, cmd, x, y, z=0.0, p1=0.0):
    """A MISSION_ITEM_INT's fields: x, y as on the wire (degE7 global, 1e-4 m local)."""
    scale = 1e7 if frame in GLOBAL_FRAMES else 1e4
    return dict(seq=seq, frame=frame, cmd=cmd, x=int(round(x * scale)), y=int(round(y * scale)),
                z=z, p1=p1)


def upload(m, items, mission_type, timeout=10):
    """Answer the vehicle's requests until its MISSION_ACK; the requests must be of this type."""
    m.mav.mission_count_send(gcs_common.SYSID, 1, len(items), mission_type)
    while True:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout)
        if msg.get_type() == "MISSION_ACK":
            check(msg.mission_type == mission_type, f"ACK for type {msg.mission_type}")
            return msg
        check(msg.mission_type == mission_type, f"request for type {msg.mission_type}")
        it = items[msg.seq]
        m.mav.mission_item_int_send(gcs_common.SYSID, 1, it["seq"], it["frame"], it["cmd"], 0, 0, it["p1"], 0, 0,
                                    0, it["x"], it["y"], it["z"], mission_type)


def download(m, mission_type):
    m.mav.mission_request_list_send(gcs_common.SYSID, 1, mission_type)
    cnt = recv(m, ["MISSION_COUNT"], 5, cond=lambda c: c.mission_type == mission_type)
    out = []
    for s in range(cnt.count):
        m.mav.mission_request_int_send(gcs_common.SYSID, 1, s, mission_type)
        out.append(recv(m, ["MISSION_ITEM_INT"], 5,
                        cond=lambda i: i.seq == s and i.mission_type == mission_type))
    m.mav.mission_ack_send(gcs_common.SYSID, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type)
    return out


def same(items, back):
    """The downloaded items are the uploaded ones: command, frame, x, y, z and param1."""
    return len(items) == len(back) and all(
        a["cmd"] == b.command and a["frame"] == b.frame and a["x"] == b.x and a["y"] == b.y
        and abs(a["z"] - b.z) < 1e-4 and abs(a["p1"] - b.param1) < 1e-6
        for a, b in zip(items, back))


def refused(m, mission_type, items, result, why, good):
    """Upload `items`: refused with `result` and a STATUSTEXT saying `why`; the items downloaded
    afterwards are still `good`."""
    n = len(TEXTS)
    ack = upload(m, items, mission_type)
    check(ack.type == result, f"{why}: MISSION_ACK {ack.type}, expected {result}")
    deadline = time.time() + 3
    # A long text comes in chunks: wait for the one that says it.
    while time.time() < deadline and why not in "".join(TEXTS[n:]):
        recv(m, ["STATUSTEXT"], 3)
    said = "".join(TEXTS[n:])
    check(why in said, f"STATUSTEXT {said!r} does not say {why!r}")
    check(same(good, download(m, mission_type)), f"{why}: the stored items were not kept")
    return ack.type
