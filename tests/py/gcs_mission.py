"""pymavlink mission round trip against `quadpilot serve missions/maze.json`:
download the onboard mission; upload a new one (global and local frames, with a dropped and a
reordered reply); download and compare; a rejected upload (waypoint in a wall) leaves it intact;
clear; legacy MISSION_ITEM upload; re-upload; arm; MISSION_START; MISSION_ITEM_REACHED for
every item up to the last; land; disarm.   Usage: gcs_mission.py URL"""
import math
import sys
import time

from gcs_common import Fail, armed, check, command, connect, done, mavlink, mode_of, recv

MT = mavlink.MAV_MISSION_TYPE_MISSION

# WGS84 flat-earth tangent plane at the origin (as src/gcs/geo.rs).
A = 6378137.0
E2 = 6.69437999014e-3


def enu_to_global(origin, e, n):
    lat0, lon0 = origin
    phi = math.radians(lat0)
    w = math.sqrt(1 - E2 * math.sin(phi) ** 2)
    m = A * (1 - E2) / w ** 3
    nc = A / w * math.cos(phi)
    return lat0 + math.degrees(n / m), lon0 + math.degrees(e / nc)


def item_int(seq, frame, cmd, x, y, z, p=(0, 0, 0, 0)):
    return dict(seq=seq, frame=frame, cmd=cmd, x=x, y=y, z=z, p=p)


def send_item(m, it, legacy=False):
    if legacy:
        m.mav.mission_item_send(1, 1, it["seq"], it["frame"], it["cmd"], int(it["seq"] == 0), 1,
                                *it["p"], it["x"], it["y"], it["z"], MT)
        return
    g = it["frame"] in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_INT,
                        mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    scale = 1e7 if g else (1e4 if it["frame"] == mavlink.MAV_FRAME_LOCAL_NED else 1)
    m.mav.mission_item_int_send(1, 1, it["seq"], it["frame"], it["cmd"], int(it["seq"] == 0), 1,
                                *it["p"], int(round(it["x"] * scale)), int(round(it["y"] * scale)),
                                it["z"], MT)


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
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [49])
    o = recv(m, ["GPS_GLOBAL_ORIGIN"], 3)
    origin = (o.latitude * 1e-7, o.longitude * 1e-7)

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
    check(len(back) == len(items), f"downloaded {len(back)} items")
    for a, b in zip(items, back):
        check(a["cmd"] == b.command and a["frame"] == b.frame, f"item {a['seq']} differs: {b}")
    check(abs(back[2].x - round(lat2 * 1e7)) <= 1, "global item lat changed")

    # A waypoint inside a wall: rejected, mission intact.
    bad = list(items)
    bad[4] = item_int(4, ned, mavlink.MAV_CMD_NAV_WAYPOINT, 0.05, 5.0, -1.5)
    ack, _, _ = upload(m, bad)
    check(ack.type != mavlink.MAV_MISSION_ACCEPTED, "a waypoint in a wall was accepted")
    fig["in_wall_result"] = ack.type
    # Outside the bounds.
    bad[4] = item_int(4, ned, mavlink.MAV_CMD_NAV_WAYPOINT, 5.0, 50.0, -1.5)
    ack, _, _ = upload(m, bad)
    check(ack.type != mavlink.MAV_MISSION_ACCEPTED, "a waypoint outside the bounds was accepted")
    check(len(download(m)) == len(items), "the old mission was not kept")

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

    # Fly it.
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
    check(math.hypot(lp.x - 7.0, lp.y - 9.0) < 0.15, f"landed at {lp.x:.2f}, {lp.y:.2f}")
    check(abs(lp.z) < 0.05, f"not on the floor: z {lp.z}")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
