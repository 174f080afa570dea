"""pymavlink against `quadpilot serve missions/maze.json` (run on an external `quadpilot sitl`):
DO_REPOSITION and RTL flown, not only decoded. Take off from home in the maze's start room;
DO_REPOSITION (COMMAND_INT, lat/lon through PX4's projection, altitude above home) to a point
outside the room: the vehicle flies there around the wall between (planned through the map, so
no LOCAL_POSITION_NED sample inside that wall) and holds within a few cm of it; then
NAV_RETURN_TO_LAUNCH: AUTO.RTL flies back and lands at home, EXTENDED_SYS_STATE says on the
ground, and it disarms.   Usage: gcs_reposition_rtl.py URL"""
import math
import sys
import time

import gcs_common
from gcs_common import (armed, check, command, connect, done, fly_until, gps_origin, mavlink,
                        mode_of, recv, reposition, rtl_until_disarmed, set_param)

LOITER, RTL = (4, 3), (4, 5)
TARGET_ENU = (3.5, 1.5, 1.0)   # below the start room's opening, 1 m above the floor
# The wall between home (1, 5) and the target: x 2.0–2.1, y 3.0–8.0 (maze block 3), grown by
# the vehicle's arm so that its centre inside means a rotor through the wall.
WALL = (2.0 - 0.05, 2.1 + 0.05, 3.0 - 0.05, 8.0 + 0.05)
HOLD_TOL = 0.03   # m: the position loop holds a point to a few mm; 3 cm is a broken one


def in_wall(p):
    e, n = p.y, p.x
    return WALL[0] <= e <= WALL[1] and WALL[2] <= n <= WALL[3]


def main(url):
    fig = {}
    m, _ = connect(url)
    origin = gps_origin(m)
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [242])
    hp = recv(m, ["HOME_POSITION"], 3)
    home = (hp.y, hp.x, -hp.z)   # ENU of HOME_POSITION's local NED x, y, z
    lp0 = recv(m, ["LOCAL_POSITION_NED"], 3)
    check(math.hypot(lp0.y - home[0], lp0.x - home[1]) < 0.01, f"not at home: {lp0}, {hp}")
    fig["home_enu"] = [round(v, 3) for v in home]

    set_param(m, "COM_DISARM_PRFLT", 0.0)   # idle disarm is gcs_failsafes.py's
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    nan = float("nan")
    command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, nan, nan, nan, nan])
    recv(m, ["HEARTBEAT"], 30, cond=lambda h: mode_of(h) == LOITER and armed(h))

    # DO_REPOSITION: lat/lon of the target, altitude relative to home.
    del gcs_common.TEXTS[:]
    t0 = time.time()
    target_ned = reposition(m, origin, home, TARGET_ENU)

    def at_target(p):
        return (math.dist((p.x, p.y, p.z), target_ned) < HOLD_TOL
                and math.dist((p.vx, p.vy, p.vz), (0, 0, 0)) < 0.05)

    p, path = fly_until(m, at_target, 60, f"at the reposition target {target_ned} (NED)")
    fig["reposition_wall_s"] = round(time.time() - t0, 2)
    fig["reposition_error_m"] = round(math.dist((p.x, p.y, p.z), target_ned), 4)
    inside = [(round(q.x, 2), round(q.y, 2)) for q in path if in_wall(q)]
    check(not inside, f"flew through the wall on the way: {inside[:5]}")
    texts = [t for t in gcs_common.TEXTS if t.startswith("reposition")]
    check(texts, f"no 'reposition' STATUSTEXT among {gcs_common.TEXTS}")
    fig["reposition_text"] = texts[0]
    hb = recv(m, ["HEARTBEAT"], 3)
    check(mode_of(hb) == LOITER and armed(hb), f"after the reposition: mode {mode_of(hb)}")
    # Held there.
    p, _ = fly_until(m, lambda q: True, 3, "a position while holding")
    check(math.dist((p.x, p.y, p.z), target_ned) < HOLD_TOL, f"drifted off the target: {p}")

    # RTL: back around the wall, down at home, disarmed.
    t0 = time.time()
    samples = rtl_until_disarmed(m)
    fig["rtl_wall_s"] = round(time.time() - t0, 2)
    inside = [(round(q.x, 2), round(q.y, 2)) for q in samples if in_wall(q)]
    check(not inside, f"RTL flew through the wall: {inside[:5]}")
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    fig["landed_ned"] = [round(lp.x, 3), round(lp.y, 3), round(lp.z, 3)]
    d = math.hypot(lp.y - home[0], lp.x - home[1])
    fig["landed_from_home_m"] = round(d, 4)
    check(d < 0.05, f"RTL landed {d:.3f} m from home")
    check(abs(lp.z - lp0.z) < 0.02, f"not on the floor: z {lp.z:.3f}, home {lp0.z:.3f}")
    es = recv(m, ["EXTENDED_SYS_STATE"], 3)
    check(es.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
          f"landed_state {es.landed_state} after RTL")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
