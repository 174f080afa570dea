"""pymavlink against `quadpilot serve missions/double_pillar.json --sitl` (run by tests/fences.rs):
RTL returns to the nearest safe destination, home or a rally point (PX4's multicopter default,
RTL_TYPE 0). Two rally points are uploaded (MAV_MISSION_TYPE_RALLY, local ENU): one 1 m from
where the vehicle will be, one across the map. Take off at home, DO_REPOSITION past the pillars
(to the far side of the gap), then NAV_RETURN_TO_LAUNCH: the vehicle flies to the near rally
point, not home, never through a pillar (LOCAL_POSITION_NED), lands there (EXTENDED_SYS_STATE on
the ground, disarmed), and a STATUSTEXT names the rally point.   Usage: rally_rtl.py URL"""
import math
import sys
import time

import gcs_common
from gcs_common import (armed, check, command, connect, done, fly_until, gps_origin, mavlink,
                        mode_of, recv, reposition, rtl_until_disarmed, set_param)
from mission_items import item, upload

LOITER, RTL = (4, 3), (4, 5)
TARGET_ENU = (2.4, 2.5, 1.0)
NEAR_RALLY = (2.4, 3.5, 1.0)     # 1 m from the target; home is 5.9 m away
FAR_RALLY = (-3.0, -4.5, 1.0)
# The pillars (ENU x, y), grown by the vehicle's arm.
PILLARS = [(-1.25 - 0.05, -1.0 + 0.05, -0.125 - 0.05, 0.125 + 0.05),
           (1.0 - 0.05, 1.25 + 0.05, -0.125 - 0.05, 0.125 + 0.05)]


def in_pillar(p):
    e, n = p.y, p.x
    return any(x0 <= e <= x1 and y0 <= n <= y1 for x0, x1, y0, y1 in PILLARS)


def main(url):
    fig = {}
    m, _ = connect(url)
    origin = gps_origin(m)
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [242])
    hp = recv(m, ["HOME_POSITION"], 3)
    home = (hp.y, hp.x, -hp.z)
    lp0 = recv(m, ["LOCAL_POSITION_NED"], 3)

    ENU = mavlink.MAV_FRAME_LOCAL_ENU
    POINT = mavlink.MAV_CMD_NAV_RALLY_POINT
    del gcs_common.TEXTS[:]
    rally = [item(0, ENU, POINT, *NEAR_RALLY[:2], z=NEAR_RALLY[2]),
             item(1, ENU, POINT, *FAR_RALLY[:2], z=FAR_RALLY[2])]
    ack = upload(m, rally, mavlink.MAV_MISSION_TYPE_RALLY)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"rally upload: {ack.type}")

    set_param(m, "COM_DISARM_PRFLT", 0.0)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    nan = float("nan")
    command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, nan, nan, nan, nan])
    recv(m, ["HEARTBEAT"], 30, cond=lambda h: mode_of(h) == LOITER and armed(h))

    target_ned = reposition(m, origin, home, TARGET_ENU, timeout=10)
    _, samples = fly_until(
        m, lambda p: (math.dist((p.x, p.y, p.z), target_ned) < 0.03
                      and math.dist((p.vx, p.vy, p.vz), (0, 0, 0)) < 0.05),
        60, "at the reposition target")

    del gcs_common.TEXTS[:]
    t0 = time.time()
    samples += rtl_until_disarmed(m)
    fig["rtl_wall_s"] = round(time.time() - t0, 2)
    inside = [(round(q.x, 2), round(q.y, 2)) for q in samples if in_pillar(q)]
    check(not inside, f"flew through a pillar: {inside[:5]}")
    texts = [t for t in gcs_common.TEXTS if t.startswith("return to")]
    check(texts and texts[0].startswith("return to rally point 0 planned"),
          f"no RTL-to-rally STATUSTEXT among {gcs_common.TEXTS}")
    fig["rtl_text"] = texts[0]
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    fig["landed_enu"] = [round(lp.y, 3), round(lp.x, 3), round(-lp.z, 3)]
    d = math.hypot(lp.y - NEAR_RALLY[0], lp.x - NEAR_RALLY[1])
    fig["landed_from_rally_m"] = round(d, 4)
    check(d < 0.05, f"RTL landed {d:.3f} m from the near rally point")
    fig["landed_from_home_m"] = round(math.hypot(lp.y - home[0], lp.x - home[1]), 3)
    check(abs(lp.z - lp0.z) < 0.02, f"not on the floor: z {lp.z:.3f}, home {lp0.z:.3f}")
    es = recv(m, ["EXTENDED_SYS_STATE"], 3)
    check(es.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
          f"landed_state {es.landed_state} after RTL")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
