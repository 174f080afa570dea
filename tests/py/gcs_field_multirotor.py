"""Issue 16 item 7: QGroundControl's PX4 multicopter test plan (PX4SITL-PX4-MultiRotor.plan:
takeoff, waypoints 2-3 km out in relative, AMSL and terrain-mode altitudes, DO_CHANGE_SPEED,
DO_SET_ROI_LOCATION, a 30 s NAV_LOITER_TIME, land) over a 6.2 km field with buildings
(field_6km.json), already uploaded to `quadpilot serve FIELD` by `quadpilot upload
--terrain-amsl`. pymavlink arms and sends MISSION_START and watches the whole flight.

What must hold (each a check below):
- MISSION_START is ACCEPTED; the mission ends in "landed" with the vehicle disarmed, and the
  vehicle's watchdog never acts;
- MISSION_ITEM_REACHED comes for every item in order, each only when the vehicle is there
  (nav items: the position samples around the event are within the acceptance radius of it);
- the loiter holds: its reached event comes after the vehicle arrived there (PX4 reports a
  timed loiter when its time is over), and it stays within the radius in between (the 30 s
  are checked in simulated time by the commander's lockstep test: time_boot_ms is serve's wall
  clock);
- from the ROI item on, the heading (ATTITUDE.yaw) points at the region of interest within 5
  degrees on at least 95 % of the samples more than 20 m from it horizontally (the rest: turns
  at the vehicle's yaw-rate limit, where the bearing jumps as it passes the ROI);
- the buildings are avoided (never within the robot radius).
Usage: gcs_field_multirotor.py URL PLAN FIELD_JSON"""
import bisect
import json
import math
import sys
import time

import gcs_common
from gcs_common import (check, command, connect, done, global_to_enu, mavlink, recv,
                        send_heartbeat, set_param, track_distance)

ROBOT_RADIUS = 0.25
SLACK = 0.1
ROI_TOL_DEG = 5.0
ROI_MIN_M = 20.0


def box_distance(p, ext):
    d = [max(ext[2 * i] - p[i], 0.0, p[i] - ext[2 * i + 1]) for i in range(3)]
    return math.sqrt(sum(x * x for x in d))


def main(url, plan_path, field_path):
    plan = json.load(open(plan_path))["mission"]["items"]
    field = json.load(open(field_path))
    o = field["origin"]
    origin = (o["lat"], o["lon"], o["alt"])
    # Item positions in ENU (x east, y north) where they have one.
    pos = {}
    for seq, it in enumerate(plan):
        p = it["params"]
        if it["command"] in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME,
                             mavlink.MAV_CMD_DO_SET_ROI_LOCATION, mavlink.MAV_CMD_NAV_LAND,
                             mavlink.MAV_CMD_NAV_TAKEOFF):
            e, n = global_to_enu(origin, p[4], p[5])
            pos[seq] = (e, n)
    roi_seq = next(s for s, it in enumerate(plan)
                   if it["command"] == mavlink.MAV_CMD_DO_SET_ROI_LOCATION)
    loiter_seq = next(s for s, it in enumerate(plan)
                      if it["command"] == mavlink.MAV_CMD_NAV_LOITER_TIME)
    loiter_s = plan[loiter_seq]["params"][0]
    roi = pos[roi_seq]
    fig = {"items": len(plan)}

    m, _ = connect(url)
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                      2000])
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [mavlink.MAVLINK_MSG_ID_ATTITUDE, 2000])
    with gcs_common.SEND_LOCK:
        m.mav.param_request_read_send(1, 1, b"NAV_ACC_RAD", -1)
    acc = recv(m, ["PARAM_VALUE"], 5, cond=lambda v: v.param_id == "NAV_ACC_RAD").param_value

    # Outdoors: the GCS raises the speed limit to its maximum (the plan's 10 m/s change is
    # capped there, as PX4 caps it at MPC_XY_VEL_MAX).
    set_param(m, "MPC_XY_VEL_MAX", 5.0)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    with gcs_common.SEND_LOCK:
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    while True:
        a = recv(m, ["COMMAND_ACK"], 60, cond=lambda a: a.command == mavlink.MAV_CMD_MISSION_START)
        if a.result != mavlink.MAV_RESULT_IN_PROGRESS:
            break
    check(a.result == mavlink.MAV_RESULT_ACCEPTED, f"MISSION_START: result {a.result}")

    samples = []     # (t_s, x, y, z) ENU from LOCAL_POSITION_NED
    yaws = []        # (t_s, yaw ENU rad) from ATTITUDE
    events = []      # (seq, index into samples when it arrived)
    texts = []
    deadline = time.time() + 400
    landed = False
    beat = 0.0
    while time.time() < deadline and not landed:
        if time.time() - beat >= 1.0:
            send_heartbeat(m)
            beat = time.time()
        msg = m.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE", "MISSION_ITEM_REACHED",
                                 "STATUSTEXT"], blocking=True, timeout=1)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "LOCAL_POSITION_NED":
            samples.append((msg.time_boot_ms / 1000.0, msg.y, msg.x, -msg.z))
        elif t == "ATTITUDE":
            # NED yaw (from north, clockwise) -> ENU (from east, counter-clockwise).
            yaws.append((msg.time_boot_ms / 1000.0, math.pi / 2 - msg.yaw))
        elif t == "MISSION_ITEM_REACHED":
            events.append((msg.seq, len(samples)))
        elif t == "STATUSTEXT":
            texts.append(msg.text)
            landed = msg.text == "landed"
    fig["texts"] = texts
    fig["flight_s"] = round(samples[-1][0] - samples[0][0], 1) if samples else 0
    check(landed, f"not landed within 400 s; {fig}")
    check(not any(s.startswith("vehicle: watchdog") for s in texts), f"watchdog: {texts}")
    fig["flight_s"] = round(samples[-1][0] - samples[0][0], 1)

    seqs = [s for s, _ in events]
    check(seqs == list(range(len(plan))), f"reached {seqs}, expected 0..{len(plan) - 1}")
    fig["reached_at_m"] = {}
    for seq, k in events:
        if seq not in pos or plan[seq]["command"] in (mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
                                                      mavlink.MAV_CMD_NAV_TAKEOFF,
                                                      mavlink.MAV_CMD_NAV_LAND):
            continue
        d = track_distance(pos[seq], [p[1:3] for p in samples], k)
        fig["reached_at_m"][seq] = round(d, 3)
        check(d <= acc + SLACK, f"item {seq} reached {d:.2f} m (horizontally) from it")

    # The loiter: arrived, stayed, then reached.
    k = dict(events)[loiter_seq]
    inside = [math.dist(p[1:3], pos[loiter_seq]) <= acc + SLACK for p in samples[:k]]
    check(any(inside), "never at the loiter before it was reached")
    arrive = inside.index(True)
    held = samples[arrive:k]
    check(len(held) >= 5 and all(inside[arrive:k]),
          f"left the loiter before it was reached ({len(held)} samples)")
    fig["loiter_samples"] = len(held)

    # Heading on the ROI from its event on, away from it.
    k_roi = dict(events)[roi_seq]
    yaw_t = [tt for tt, _ in yaws]
    on = off = 0
    for tt, x, y, z in samples[k_roi:]:
        # The ATTITUDE sent with this position (same wall millisecond, or the next).
        i = bisect.bisect_left(yaw_t, tt)
        yaw = yaws[i][1] if i < len(yaws) and yaw_t[i] - tt <= 0.002 else None
        dx, dy = roi[0] - x, roi[1] - y
        if yaw is None or z < 1.0 or math.hypot(dx, dy) < ROI_MIN_M:
            continue
        err = abs((math.degrees(yaw - math.atan2(dy, dx)) + 180.0) % 360.0 - 180.0)
        if err <= ROI_TOL_DEG:
            on += 1
        else:
            off += 1
    fig["roi_on_off"] = [on, off]
    check(on > 100, f"only {on} heading samples on the ROI")
    check(on >= 0.95 * (on + off), f"heading on the ROI on {on} of {on + off} samples")

    blocks = [b["extents"] for b in field["blocks"]]
    clear = min(box_distance(p[1:], b) for p in samples for b in blocks)
    fig["block_clearance_m"] = round(clear, 2)
    check(clear >= ROBOT_RADIUS - 0.02, f"flew within {clear:.2f} m of a building")
    done(fig)


if __name__ == "__main__":
    main(*sys.argv[1:4])
