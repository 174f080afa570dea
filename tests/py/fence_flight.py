"""pymavlink geofences against `quadpilot serve missions/double_pillar.json` (run by
tests/fences.rs): malformed fence uploads refused with the right MISSION_ACK and a STATUSTEXT,
the old fence kept; a download round trip; clear; then a flight: a mission through the gap
between the pillars, and — once the vehicle is flying — an exclusion polygon (global frame)
uploaded across the gap. From LOCAL_POSITION_NED the vehicle never comes within its radius of
the polygon and still reaches the goal (MISSION_ITEM_REACHED) and lands there. Finally, on the
ground, an inclusion zone that leaves no path: MISSION_START fails with a clear STATUSTEXT and
the vehicle stays where it is.   Usage: fence_flight.py URL"""
import math
import sys
import time

from gcs_common import (TEXTS, armed, check, command, connect, done, enu_to_global, gps_origin,
                        mavlink, recv, set_param)
from mission_items import download, item, refused, same, upload

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
GLOBAL = mavlink.MAV_FRAME_GLOBAL_INT
ENU = mavlink.MAV_FRAME_LOCAL_ENU
NED = mavlink.MAV_FRAME_LOCAL_NED
EXCL = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
INCL = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
CIRCLE_EXCL = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
CIRCLE_INCL = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
ROBOT_RADIUS = 0.25  # the mission file's default

# Across the gap between the pillars (x ∈ [-1, 1], y = 0), ENU: a hexagon, not a box.
HEXAGON = [(-1.1, 0.0), (-0.6, -0.6), (0.6, -0.6), (1.1, 0.0), (0.6, 0.6), (-0.6, 0.6)]


def polygon(origin, cmd, pts, first=0):
    out = []
    for i, (e, n) in enumerate(pts):
        lat, lon = enu_to_global(origin, e, n)
        out.append(item(first + i, GLOBAL, cmd, lat, lon, p1=len(pts)))
    return out


def inside(p, pts):
    x, y = p
    c = False
    j = len(pts) - 1
    for i in range(len(pts)):
        (xi, yi), (xj, yj) = pts[i], pts[j]
        if (yi > y) != (yj > y) and x < xi + (y - yi) / (yj - yi) * (xj - xi):
            c = not c
        j = i
    return c


def distance(p, pts):
    """Distance from p to the polygon (0 inside)."""
    if inside(p, pts):
        return 0.0
    best = math.inf
    for i in range(len(pts)):
        (ax, ay), (bx, by) = pts[i], pts[(i + 1) % len(pts)]
        dx, dy = bx - ax, by - ay
        t = max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy))
    return best


def main(url):
    fig = {}
    m, _ = connect(url)
    origin = gps_origin(m)
    check(not download(m, FENCE), "a fence before any upload")

    # A valid fence first (a circle in a corner, out of the way), then malformed ones.
    good = [item(0, ENU, CIRCLE_EXCL, 3.0, 4.5, p1=0.3)]
    ack = upload(m, good, FENCE)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"fence upload: {ack.type}")
    # (pymavlink 2.4.50's common.xml predates MISSION_ACK.opaque_id: not checked here; the
    # Rust tests check the plan ids.)
    square = [(2.0, -4.0), (3.0, -4.0), (3.0, -3.0), (2.0, -3.0)]
    two = polygon(origin, EXCL, square[:2])
    bow_tie = polygon(origin, EXCL, [square[0], square[2], square[1], square[3]])
    short = polygon(origin, EXCL, square)[:3] + [item(3, ENU, CIRCLE_EXCL, 0.0, 0.0, p1=1.0)]
    counts = polygon(origin, INCL, square)
    counts[2]["p1"] = 5
    body = polygon(origin, EXCL, square)
    body[1]["frame"] = mavlink.MAV_FRAME_BODY_FRD
    radius = [item(0, ENU, CIRCLE_EXCL, 1.0, 1.0, p1=0.0)]
    fig["refusals"] = {
        "2 vertices": refused(m, FENCE, two, mavlink.MAV_MISSION_INVALID_PARAM1, "vertex count >= 3",
                              good),
        "vertices out of order": refused(m, FENCE, bow_tie, mavlink.MAV_MISSION_INVALID,
                                         "intersects itself", good),
        "polygon cut short": refused(m, FENCE, short, mavlink.MAV_MISSION_INVALID_PARAM1, "consecutive",
                                     good),
        "counts differ": refused(m, FENCE, counts, mavlink.MAV_MISSION_INVALID_PARAM1, "one count",
                                 good),
        "unsupported frame": refused(m, FENCE, body, mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                                     "not supported", good),
        "zero radius": refused(m, FENCE, radius, mavlink.MAV_MISSION_INVALID_PARAM1, "radius", good),
    }

    # Clear: the fence is empty, the mission untouched.
    n_mission = len(download(m, MISSION))
    m.mav.mission_clear_all_send(1, 1, FENCE)
    ack = recv(m, ["MISSION_ACK"], 3, cond=lambda a: a.mission_type == FENCE)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"fence clear: {ack.type}")
    check(not download(m, FENCE), "fence not cleared")
    check(len(download(m, MISSION)) == n_mission, "a fence clear touched the mission")

    # The mission: take off at home (0, -3), fly through the gap to (0, 3), land there.
    mission = [item(0, NED, mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, -1.0),
               item(1, NED, mavlink.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, -1.0),
               item(2, NED, mavlink.MAV_CMD_NAV_LAND, 3.0, 0.0, 0.0)]
    ack = upload(m, mission, MISSION)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"mission upload: {ack.type}")
    ground_z = recv(m, ["LOCAL_POSITION_NED"], 3).z
    set_param(m, "COM_DISARM_PRFLT", 0.0)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    command(m, mavlink.MAV_CMD_MISSION_START, [0, 0], timeout=30)

    # Flying: once the takeoff is reached, the exclusion hexagon across the gap.
    recv(m, ["MISSION_ITEM_REACHED"], 60, cond=lambda r: r.seq == 0)
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    fig["fence_uploaded_at_enu"] = [round(lp.y, 2), round(lp.x, 2), round(-lp.z, 2)]
    check(lp.x < -2.0, f"the vehicle is already at north {lp.x:.2f} (the gap is at 0)")
    hexagon = polygon(origin, EXCL, HEXAGON)
    n = len(TEXTS)
    t_up = time.time()
    ack = upload(m, hexagon, FENCE)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"in-flight fence upload: {ack.type}")
    fig["fence_upload_s"] = round(time.time() - t_up, 3)
    t_ack = time.time()
    min_d = math.inf
    reached = []
    replanned_s = None
    deadline = time.time() + 120
    while time.time() < deadline and 2 not in reached:
        msg = recv(m, ["LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "STATUSTEXT"], 60)
        t = msg.get_type()
        if t == "LOCAL_POSITION_NED":
            d = distance((msg.y, msg.x), HEXAGON)
            check(not inside((msg.y, msg.x), HEXAGON),
                  f"the vehicle entered the zone at ENU {msg.y:.2f}, {msg.x:.2f}")
            min_d = min(min_d, d)
        elif t == "MISSION_ITEM_REACHED":
            reached.append(msg.seq)
        elif "mission planned" in msg.text and replanned_s is None:
            replanned_s = time.time() - t_ack
        else:
            check("fail" not in msg.text.lower() and "no path" not in msg.text,
                  f"STATUSTEXT {msg.text}")
    said = " | ".join(TEXTS[n:])
    fig["texts_after_fence"] = said
    check("replanning" in said, f"no replan announced: {said}")
    check(replanned_s is not None, f"no new plan after the fence: {said}")
    fig["replan_wall_s"] = round(replanned_s, 3)
    fig["min_distance_to_zone_m"] = round(min_d, 3)
    check(min_d >= ROBOT_RADIUS, f"the body came within {min_d:.3f} m of the zone's edge")
    check(reached == [1, 2], f"MISSION_ITEM_REACHED after the fence: {reached}")
    recv(m, ["HEARTBEAT"], 20, cond=lambda h: not armed(h))
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    fig["landed_at_enu"] = [round(lp.y, 3), round(lp.x, 3)]
    check(math.hypot(lp.y - 0.0, lp.x - 3.0) < 0.1, f"landed at {lp.y:.2f}, {lp.x:.2f}")

    # The fence downloads back as uploaded.
    check(same(hexagon, download(m, FENCE)), "the hexagon did not download back")

    # On the ground at (0, 3): an inclusion circle around here only, and a mission back to
    # (0, -3): no path. MISSION_START fails, a STATUSTEXT says why, the vehicle stays put.
    ack = upload(m, [item(0, ENU, CIRCLE_INCL, 0.0, 3.0, p1=1.2)], FENCE)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"inclusion upload: {ack.type}")
    back = [item(0, NED, mavlink.MAV_CMD_NAV_TAKEOFF, 3.0, 0.0, -1.0),
            item(1, NED, mavlink.MAV_CMD_NAV_WAYPOINT, -3.0, 0.0, -1.0),
            item(2, NED, mavlink.MAV_CMD_NAV_LAND, -3.0, 0.0, 0.0)]
    ack = upload(m, back, MISSION)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"mission upload: {ack.type}")
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    n = len(TEXTS)
    ack, _ = command(m, mavlink.MAV_CMD_MISSION_START, [0, 0], timeout=30, expect=None)
    check(ack.result != mavlink.MAV_RESULT_ACCEPTED, "a mission out of the fence was started")
    deadline = time.time() + 5
    while time.time() < deadline and not any("no path with the fence" in t for t in TEXTS[n:]):
        recv(m, ["STATUSTEXT"], 5)
    fig["no_path_text"] = " | ".join(TEXTS[n:])
    check(any("no path with the fence" in t for t in TEXTS[n:]),
          f"no STATUSTEXT says the fence leaves no path: {fig['no_path_text']!r}")
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    check(math.hypot(lp.y, lp.x - 3.0) < 0.1 and abs(lp.z - ground_z) < 0.05,
          f"the vehicle moved: {lp.y:.2f}, {lp.x:.2f}, {lp.z:.2f}")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
