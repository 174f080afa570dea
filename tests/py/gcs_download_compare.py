"""pymavlink downloads the mission `quadpilot upload MISSION.json --land` put on a running
`quadpilot serve`, and compares it, point by point, with the file: NAV_TAKEOFF at the start, a
NAV_WAYPOINT per waypoint and the goal, NAV_LAND below the goal on the floor; each position
decoded through PX4's projection about the vehicle's GPS_GLOBAL_ORIGIN within MAVLink's degE7
resolution.   Usage: gcs_download_compare.py URL MISSION_JSON"""
import json
import math
import sys

from gcs_common import (E7_ERROR_M, check, command, connect, done, global_to_enu, gps_origin, mavlink,
                        recv)

MT = mavlink.MAV_MISSION_TYPE_MISSION
NAV = {mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LAND}


def download(m):
    m.mav.mission_request_list_send(1, 1, MT)
    cnt = recv(m, ["MISSION_COUNT"], 5)
    out = []
    for s in range(cnt.count):
        m.mav.mission_request_int_send(1, 1, s, MT)
        out.append(recv(m, ["MISSION_ITEM_INT"], 5, cond=lambda i, s=s: i.seq == s))
    m.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, MT)
    return out


def enu(origin, home_alt, it):
    """ENU of a downloaded navigation item, by its frame."""
    f = it.frame
    if f in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
        up = it.z - origin[2]
    elif f in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        up = home_alt - origin[2] + it.z
    elif f == mavlink.MAV_FRAME_LOCAL_NED:
        return it.y * 1e-4, it.x * 1e-4, -it.z
    else:
        raise AssertionError(f"item {it.seq}: frame {f}")
    e, n = global_to_enu(origin, it.x * 1e-7, it.y * 1e-7)
    return e, n, up


def main(url, path):
    with open(path) as f:
        mission = json.load(f)
    route = [mission["start"], *mission.get("waypoints", []), mission["goal"]]
    floor = mission["bounds"]["extents"][4]
    want = ([(mavlink.MAV_CMD_NAV_TAKEOFF, route[0])]
            + [(mavlink.MAV_CMD_NAV_WAYPOINT, p) for p in route[1:]]
            + [(mavlink.MAV_CMD_NAV_LAND, [route[-1][0], route[-1][1], floor])])
    fig = {}
    m, _ = connect(url)
    origin = gps_origin(m)
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [242])
    home_alt = recv(m, ["HOME_POSITION"], 3).altitude * 1e-3
    items = [it for it in download(m) if it.command in NAV]
    fig["downloaded"] = [(it.command, it.frame) for it in items]
    check(len(items) == len(want), f"{len(items)} navigation items on the vehicle, the file "
                                   f"makes {len(want)}: {fig['downloaded']}")
    worst = 0.0
    for k, (it, (cmd, p)) in enumerate(zip(items, want)):
        check(it.command == cmd, f"item {k}: command {it.command}, expected {cmd}")
        got = enu(origin, home_alt, it)
        d = math.dist(got, p)
        worst = max(worst, d)
        check(d < E7_ERROR_M, f"item {k} ({cmd}) at ENU {[round(v, 4) for v in got]}, the file "
                              f"says {p}: {d:.4f} m apart")
    fig["worst_position_error_m"] = round(worst, 5)
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
