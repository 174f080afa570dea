"""pymavlink mission round trip against `quadpilot serve missions/maze.json`:
download the onboard mission; upload a new one (global and local frames, with a dropped and a
reordered reply); download and compare item by item, positions included; a rejected upload
(waypoint in a wall, outside the bounds) leaves it intact, position for position; clear; legacy
MISSION_ITEM upload; re-upload; arm; MISSION_START; MISSION_ITEM_REACHED for every item up to
the last; land at the LAND item; disarm; GLOBAL_POSITION_INT agrees with LOCAL_POSITION_NED
through PX4's projection.   Usage: gcs_mission.py URL"""
import math
import sys
import time

from gcs_common import (E7_ERROR_M, armed, check, command, connect, done, enu_to_global,
                        global_to_enu, gps_origin, mavlink, mode_of, recv, set_param)

MT = mavlink.MAV_MISSION_TYPE_MISSION
GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_INT,
                 mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)


def item_int(seq, frame, cmd, x, y, z, p=(0, 0, 0, 0)):
    return dict(seq=seq, frame=frame, cmd=cmd, x=x, y=y, z=z, p=p)


def send_item(m, it, legacy=False):
    if legacy:
        m.mav.mission_item_send(1, 1, it["seq"], it["frame"], it["cmd"], int(it["seq"] == 0), 1,
                                *it["p"], it["x"], it["y"], it["z"], MT)
        return
    x, y = wire_xy(it)
    m.mav.mission_item_int_send(1, 1, it["seq"], it["frame"], it["cmd"], int(it["seq"] == 0), 1,
                                *it["p"], x, y, it["z"], MT)


def wire_xy(it):
    """MISSION_ITEM_INT's x, y integers for an item: degE7 in global frames, 1e-4 m in local."""
    g = it["frame"] in GLOBAL_FRAMES
    scale = 1e7 if g else (1e4 if it["frame"] == mavlink.MAV_FRAME_LOCAL_NED else 1)
    return int(round(it["x"] * scale)), int(round(it["y"] * scale))


def differences(items, back):
    """Where the downloaded MISSION_ITEM_INTs `back` are not the uploaded `items`: command,
    frame, position (x/y to the integer, z to float32) and params; [] when they are the same."""
    out = []
    if len(back) != len(items):
        out.append(f"{len(back)} items, uploaded {len(items)}")
    for a, b in zip(items, back):
        x, y = wire_xy(a)
        same = (a["cmd"] == b.command and a["frame"] == b.frame and abs(b.x - x) <= 1
                and abs(b.y - y) <= 1 and abs(b.z - a["z"]) < 1e-4
                and all(abs(u - v) < 1e-4 for u, v in zip(a["p"], (b.param1, b.param2,
                                                                 b.param3, b.param4))))
        if not same:
            out.append(f"item {a['seq']}: uploaded cmd {a['cmd']} frame {a['frame']} x {x} y {y} "
                       f"z {a['z']} p {a['p']}, downloaded {b}")
    return out


def upload(m, items, drop=(), reorder=(), legacy=False, timeout=10):
    """Answer MISSION_REQUEST(_INT)s; skip the first request of each seq in `drop`; answer a
    request for seq s in `reorder` with s+1 first. Returns (MISSION_ACK, seconds, requests)."""
    t0 = time.time()
    m.mav.mission_count_send(1, 1, len(items), MT)
    dropped = set()
    reordered = set()
    requests = 0
    while True:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout)
        if msg.get_type() == "MISSION_ACK":
            return msg, time.time() - t0, requests
        requests += 1
        s = msg.seq
        if s in drop and s not in dropped:
            dropped.add(s)
            continue
        if s in reorder and s not in reordered and s + 1 < len(items):
            reordered.add(s)
            send_item(m, items[s + 1], legacy)
        send_item(m, items[s], legacy)


def download(m, legacy=False):
    m.mav.mission_request_list_send(1, 1, MT)
    cnt = recv(m, ["MISSION_COUNT"], 5)
    out = []
    for s in range(cnt.count):
        if legacy:
            m.mav.mission_request_send(1, 1, s, MT)
            it = recv(m, ["MISSION_ITEM"], 5, cond=lambda i: i.seq == s)
        else:
            m.mav.mission_request_int_send(1, 1, s, MT)
            it = recv(m, ["MISSION_ITEM_INT"], 5, cond=lambda i: i.seq == s)
        out.append(it)
    m.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, MT)
    return out


def main(url):
    fig = {}
    m, _ = connect(url)
    origin = gps_origin(m)

    onboard = download(m)
    fig["onboard_items"] = len(onboard)
    check(len(onboard) >= 3, f"onboard mission has {len(onboard)} items")
    check(onboard[0].command == mavlink.MAV_CMD_NAV_TAKEOFF, "first item is not TAKEOFF")
    check(onboard[-1].command == mavlink.MAV_CMD_NAV_LAND, "last item is not LAND")

    ned = mavlink.MAV_FRAME_LOCAL_NED
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat2, lon2 = enu_to_global(origin, 7.35, 4.65)
    items = [
        item_int(0, rel, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 1.5),
        item_int(1, ned, mavlink.MAV_CMD_NAV_WAYPOINT, 2.75, 1.65, -1.5),
        item_int(2, rel, mavlink.MAV_CMD_NAV_WAYPOINT, lat2, lon2, 1.5),
        item_int(3, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 0,
                 (1, 0.8, -1, 0)),
        item_int(4, ned, mavlink.MAV_CMD_NAV_WAYPOINT, 7.0, 9.0, -1.5),
        item_int(5, ned, mavlink.MAV_CMD_NAV_LAND, 7.0, 9.0, 0.0),
    ]
    ack, fig["upload_s"], fig["upload_requests"] = upload(m, items, drop={1}, reorder={2})
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"upload: MISSION_ACK {ack.type}")
    check(fig["upload_requests"] >= len(items) + 2, "the dropped/reordered items were re-requested")

    back = download(m)
    diff = differences(items, back)
    check(not diff, f"the downloaded mission is not the uploaded one: {diff}")

    # A waypoint inside a wall: rejected, mission intact.
    bad = list(items)
    bad[4] = item_int(4, ned, mavlink.MAV_CMD_NAV_WAYPOINT, 0.05, 5.0, -1.5)
    ack, _, _ = upload(m, bad)
    check(ack.type != mavlink.MAV_MISSION_ACCEPTED, "a waypoint in a wall was accepted")
    fig["in_wall_result"] = ack.type
    diff = differences(items, download(m))
    check(not diff, f"the old mission was not kept after the in-wall upload: {diff}")
    # Outside the bounds.
    bad[4] = item_int(4, ned, mavlink.MAV_CMD_NAV_WAYPOINT, 5.0, 50.0, -1.5)
    ack, _, _ = upload(m, bad)
    check(ack.type != mavlink.MAV_MISSION_ACCEPTED, "a waypoint outside the bounds was accepted")
    # The same six items, one of them elsewhere: only positions tell the two missions apart.
    diff = differences(items, download(m))
    check(not diff, f"the old mission was not kept after the out-of-bounds upload: {diff}")

    # Clear, then a legacy MISSION_ITEM upload, then the real one again.
    m.mav.mission_clear_all_send(1, 1, MT)
    ack = recv(m, ["MISSION_ACK"], 3)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"clear: {ack.type}")
    check(len(download(m)) == 0, "mission not cleared")
    legacy = [item_int(0, ned, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, -1.5),
              item_int(1, ned, mavlink.MAV_CMD_NAV_WAYPOINT, 2.75, 1.65, -1.5)]
    ack, _, _ = upload(m, legacy, legacy=True)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"legacy upload: {ack.type}")
    back = download(m, legacy=True)
    check(len(back) == 2 and abs(back[1].x - 2.75) < 1e-4, f"legacy download {back}")
    ack, _, _ = upload(m, items)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"re-upload: {ack.type}")

    # Fly it. Armed idle on the ground the vehicle disarms itself after COM_DISARM_PRFLT (10 s
    # simulated: 2.5 s of wall time at --speedup 4), which a loaded machine can spend between
    # the arm and MISSION_START; idle disarm is not what this tests (tests/serve_flows.rs does),
    # so turn it off (0: never).
    set_param(m, "COM_DISARM_PRFLT", 0.0)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    t0 = time.time()
    command(m, mavlink.MAV_CMD_MISSION_START, [0, 0])
    recv(m, ["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == (4, 4))
    reached = []
    last = len(items) - 1
    currents = set()
    deadline = time.time() + 120
    while time.time() < deadline and last not in reached:
        msg = recv(m, ["MISSION_ITEM_REACHED", "MISSION_CURRENT", "STATUSTEXT"], 120)
        if msg.get_type() == "MISSION_ITEM_REACHED":
            reached.append(msg.seq)
        elif msg.get_type() == "MISSION_CURRENT":
            currents.add(msg.seq)
        else:
            check("fail" not in msg.text.lower(), f"STATUSTEXT {msg.text}")
    fig["reached"] = reached
    fig["mission_wall_s"] = time.time() - t0
    check(reached == list(range(len(items))), f"MISSION_ITEM_REACHED {reached}")
    check(len(currents) >= 3, f"MISSION_CURRENT went through {sorted(currents)}")
    recv(m, ["HEARTBEAT"], 20, cond=lambda h: not armed(h))
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    fig["landed_at_ned"] = [round(lp.x, 3), round(lp.y, 3), round(lp.z, 3)]
    check(math.hypot(lp.x - 7.0, lp.y - 9.0) < 0.05, f"landed at {lp.x:.3f}, {lp.y:.3f}")
    check(abs(lp.z) < 0.02, f"not on the floor: z {lp.z}")
    # Standing still on the floor, GLOBAL_POSITION_INT is the same point as LOCAL_POSITION_NED
    # through PX4's projection, 11 m from the origin (the WGS84 tangent plane this script used
    # to convert with puts that point 2.5 cm elsewhere).
    gp = recv(m, ["GLOBAL_POSITION_INT"], 3)
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    e, n = global_to_enu(origin, gp.lat * 1e-7, gp.lon * 1e-7)
    off = math.dist((e, n), (lp.y, lp.x))
    fig["global_vs_local_m"] = round(off, 4)
    check(off < E7_ERROR_M + 0.001,
          f"GLOBAL_POSITION_INT at ENU {e:.4f}, {n:.4f}; LOCAL_POSITION_NED {lp.y:.4f}, {lp.x:.4f}")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
