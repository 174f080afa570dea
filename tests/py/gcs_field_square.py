"""Issue 16's scenario, flown to the end: QGroundControl's own test plan simple_square.plan (a
150 m x 220 m square at 20 m) over an outdoor field (300 m x 300 m x 40 m, one block across the
square's north leg), already uploaded to `quadpilot serve FIELD --speedup 50` by `quadpilot
upload`. pymavlink arms and sends MISSION_START, as a GCS user would, and watches.

What must hold (each a check below):
- the idle auto-disarm (COM_DISARM_PRFLT, left at its default) does not fire between the arm and
  the MISSION_START (it waits for a person: wall time);
- MISSION_START is answered ACCEPTED (IN_PROGRESS meanwhile, if planning takes a while), and the
  vehicle's watchdog never acts (no "vehicle: watchdog" text): planning never starved it;
- the vehicle takes off to the plan's 20 m and passes every corner within the acceptance radius;
- MISSION_ITEM_REACHED comes for items 0..4 in order, each only when the vehicle is there (the
  position samples around the event are within the radius of the item), then "mission finished";
- the block is avoided (never within the robot radius of it), and so is every exclusion circle
  of the plan's geoFence (uploaded with the plan by `quadpilot upload`).
Positions come from LOCAL_POSITION_NED, asked for at 500 Hz of wall time (0.1 s of simulated
time at 50x) so the samples around an event are close to where the vehicle was.
Usage: gcs_field_square.py URL PLAN FIELD_JSON"""
import json
import math
import sys
import time

import gcs_common
from gcs_common import (check, command, connect, done, global_to_enu, mavlink, recv,
                        send_heartbeat, track_distance)

ROBOT_RADIUS = 0.25
ALT_RAD = 0.3              # vertical acceptance of the takeoff (PX4 NAV_MC_ALT_RAD is 0.8 m)
# Telemetry: the vehicle decides on every 100 Hz state, this script sees samples up to one
# sample apart (0.1 s of simulated time at 50x, ~7 cm at cruise), so the nearest sample to an
# item may be up to half that farther than the vehicle was.
SLACK = 0.1


def box_distance(p, ext):
    """Distance from p (ENU) to the axis-aligned box ext = [x0, x1, y0, y1, z0, z1]."""
    d = [max(ext[2 * i] - p[i], 0.0, p[i] - ext[2 * i + 1]) for i in range(3)]
    return math.sqrt(sum(x * x for x in d))


def main(url, plan_path, field_path):
    doc = json.load(open(plan_path))
    plan = doc["mission"]
    field = json.load(open(field_path))
    o = field["origin"]
    origin = (o["lat"], o["lon"], o["alt"])
    floor = field["bounds"]["extents"][4]
    items = []
    for it in plan["items"]:
        p = it["params"]
        e, n = global_to_enu(origin, p[4], p[5])
        items.append((it["command"], (e, n, floor + p[6])))
    block = field["blocks"][0]["extents"]
    fig = {}

    m, _ = connect(url)
    # Every sample in simulated-time terms is the vehicle's own; 500 Hz of wall time.
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                      2000])
    with gcs_common.SEND_LOCK:
        m.mav.param_request_read_send(1, 1, b"NAV_ACC_RAD", -1)
    acc = recv(m, ["PARAM_VALUE"], 5, cond=lambda v: v.param_id == "NAV_ACC_RAD").param_value
    fig["acceptance_radius_m"] = round(acc, 3)

    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    t0 = time.time()
    with gcs_common.SEND_LOCK:
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    in_progress = 0
    while True:
        a = recv(m, ["COMMAND_ACK"], 60, cond=lambda a: a.command == mavlink.MAV_CMD_MISSION_START)
        if a.result != mavlink.MAV_RESULT_IN_PROGRESS:
            break
        in_progress += 1
    fig["mission_start_ack_s"] = round(time.time() - t0, 2)
    fig["in_progress_acks"] = in_progress
    check(a.result == mavlink.MAV_RESULT_ACCEPTED, f"MISSION_START: result {a.result}")

    samples = []         # (x, y, z) ENU of every LOCAL_POSITION_NED
    events = []          # (seq, index into samples when it arrived)
    texts = []
    deadline = time.time() + 240
    finished = False
    beat = 0.0
    while time.time() < deadline and not finished:
        if time.time() - beat >= 1.0:   # a GCS says it is there once a second
            send_heartbeat(m)
            beat = time.time()
        msg = m.recv_match(type=["LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "STATUSTEXT"],
                           blocking=True, timeout=1)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "LOCAL_POSITION_NED":
            samples.append((msg.y, msg.x, -msg.z))
        elif t == "MISSION_ITEM_REACHED":
            events.append((msg.seq, len(samples)))
        elif t == "STATUSTEXT":
            texts.append(msg.text)
            finished = "mission finished" in msg.text
    fig["texts"] = texts
    check(finished, f"no 'mission finished' within 240 s; texts {texts}")
    check(not any(s.startswith("vehicle: watchdog") for s in texts),
          f"the vehicle's watchdog acted: {texts}")
    check(not any("idle" in s for s in texts), f"disarmed idle before the mission: {texts}")
    fig["max_altitude_m"] = round(max(p[2] for p in samples), 2)
    check(fig["max_altitude_m"] > items[0][1][2] - ALT_RAD, f"never took off: {fig}")

    seqs = [s for s, _ in events]
    check(seqs == list(range(len(items))), f"reached {seqs}, expected 0..{len(items) - 1}")
    fig["reached_at_m"] = []
    for (seq, k), (cmd, target) in zip(events, items):
        near = samples[max(k - 3, 0):k + 1]
        check(near, f"item {seq} reached before any position")
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            d = min(abs(p[2] - target[2]) for p in near)
            check(d <= ALT_RAD + SLACK, f"takeoff reached {d:.2f} m from its altitude")
        else:
            d = track_distance(target, samples, k)
            check(d <= acc + SLACK, f"item {seq} reached {d:.2f} m from it (radius {acc})")
        fig["reached_at_m"].append(round(d, 3))
    # Every corner passed within the radius (not only at the event).
    fig["corner_closest_m"] = []
    for seq, (cmd, target) in enumerate(items[1:], start=1):
        d = min(math.dist(p, target) for p in samples)
        fig["corner_closest_m"].append(round(d, 3))
        check(d <= acc + SLACK, f"corner {seq} passed no closer than {d:.2f} m")
    gaps = [math.dist(a, b) for a, b in zip(samples, samples[1:])]
    fig["sample_gap_max_m"] = round(max(gaps), 3)
    clear = min(box_distance(p, block) for p in samples)
    fig["block_clearance_m"] = round(clear, 3)
    check(clear >= ROBOT_RADIUS - 0.02, f"flew within {clear:.2f} m of the block")
    for c in (doc.get("geoFence") or {}).get("circles", []):
        if c["inclusion"]:
            continue
        ce, cn = global_to_enu(origin, *c["circle"]["center"])
        d = min(math.hypot(p[0] - ce, p[1] - cn) for p in samples) - c["circle"]["radius"]
        fig.setdefault("exclusion_circle_clearance_m", []).append(round(d, 3))
        check(d >= ROBOT_RADIUS - 0.02, f"flew within {d:.2f} m of an exclusion circle")
    done(fig)


if __name__ == "__main__":
    main(*sys.argv[1:4])
