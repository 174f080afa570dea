"""pymavlink against `quadpilot serve` of a mission whose map the autopilot must discover (run by
tests/serve_discover.rs): the vehicle flies the file's own mission (take off, the goal, land)
on what it knows and learns from its range sensor, never on the truth.

  goal:   every MISSION_ITEM_REACHED arrives, the vehicle lands and disarms at the goal, at
          least one STATUSTEXT says it replanned around what the sensor saw; the file's
          waypoints (before the goal) are flown through: when each is reported reached, the
          vehicle is still moving (at least 0.3 m/s);
  sealed: a STATUSTEXT says there is no path to the goal, and the vehicle then holds (it comes
          to rest, still in the air, and stays there).

In both, from LOCAL_POSITION_NED, the vehicle never comes within the robot radius of a block of
the truth (the map's blocks and those it lacks, read from the mission file here).

Usage: serve_discover.py URL MISSION.json goal|sealed"""
import json
import math
import sys
import time

from gcs_common import TEXTS, armed, check, command, connect, done, mavlink, recv, set_param


def truth_blocks(path):
    with open(path) as f:
        m = json.load(f)
    blocks = [b["extents"] for b in m.get("blocks", []) + m.get("unknown_blocks", [])]
    return blocks, m.get("robot_radius", 0.25), m["goal"], len(m.get("waypoints", []))


def box_distance(p, b):
    """Euclidean distance from p (ENU) to the box [x0, x1, y0, y1, z0, z1] (0 inside)."""
    d = [max(b[2 * i] - p[i], 0.0, p[i] - b[2 * i + 1]) for i in range(3)]
    return math.sqrt(sum(c * c for c in d))


def main(url, mission_path, mode):
    fig = {}
    blocks, radius, goal, vias = truth_blocks(mission_path)
    # Take-off, the waypoints, the goal, land.
    items = list(range(vias + 3))
    speed_at = {}
    m, _ = connect(url)
    set_param(m, "COM_DISARM_PRFLT", 0.0)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    n = len(TEXTS)
    command(m, mavlink.MAV_CMD_MISSION_START, [0, 0], timeout=60)
    min_d = math.inf
    reached = []
    last = None
    rest_since = None
    no_path = None
    deadline = time.time() + 300
    while time.time() < deadline:
        msg = recv(m, ["LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "HEARTBEAT"], 60)
        t = msg.get_type()
        if t == "LOCAL_POSITION_NED":
            p = (msg.y, msg.x, -msg.z)
            last = msg
            d = min(box_distance(p, b) for b in blocks)
            if d < min_d:
                min_d = d
                fig["closest_at_enu"] = [round(c, 3) for c in p]
            check(d >= radius, f"the vehicle came within {d:.3f} m of a true block at "
                  f"ENU {p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}")
            if mode == "sealed" and no_path is not None:
                # Holding: at rest (believed speed under 5 cm/s), for 20 reports in a row.
                slow = math.sqrt(msg.vx ** 2 + msg.vy ** 2 + msg.vz ** 2) < 0.05
                rest_since = (rest_since or 0) + 1 if slow else None
                if rest_since and rest_since >= 20:
                    break
        elif t == "MISSION_ITEM_REACHED":
            reached.append(msg.seq)
            if last is not None:
                speed_at[msg.seq] = math.sqrt(last.vx ** 2 + last.vy ** 2 + last.vz ** 2)
        elif t == "HEARTBEAT" and mode == "goal" and items[-1] in reached and not armed(msg):
            break
        if mode == "sealed" and no_path is None:
            no_path = next((x for x in TEXTS[n:] if "no path" in x), None)
            # Another ending of the stage (a failsafe hold) is not the verdict asked for: say
            # so now rather than wait out the deadline.
            other = next((x for x in TEXTS[n:] if "replan failsafe" in x), None)
            check(no_path is not None or other is None,
                  f"the stage ended without the no-path verdict: {other!r} ({' | '.join(TEXTS[n:])})")
    said = TEXTS[n:]
    fig["texts"] = " | ".join(said)
    fig["min_distance_to_truth_m"] = round(min_d, 3)
    fig["reached"] = reached
    if mode == "goal":
        check(reached == items, f"MISSION_ITEM_REACHED: {reached} ({fig['texts']})")
        fig["speed_at_waypoints_mps"] = [round(speed_at.get(s, 0.0), 3) for s in items[1:-2]]
        for s in items[1:-2]:
            check(speed_at.get(s, 0.0) >= 0.3,
                  f"stopped at waypoint {s}: {speed_at.get(s, 0.0):.3f} m/s")
        check(any("replanned" in x for x in said), f"no replan STATUSTEXT: {fig['texts']}")
        check(last is not None and math.hypot(last.y - goal[0], last.x - goal[1]) < 0.2,
              f"landed at {last.y:.2f}, {last.x:.2f}, not at the goal")
        fig["landed_at_enu"] = [round(last.y, 3), round(last.x, 3), round(-last.z, 3)]
    else:
        check(no_path is not None, f"no 'no path' STATUSTEXT: {fig['texts']}")
        check(rest_since is not None and rest_since >= 20,
              f"the vehicle did not come to rest after: {no_path}")
        check(2 not in reached, "a sealed goal was reached")
        hb = recv(m, ["HEARTBEAT"], 5)
        check(armed(hb) and -last.z > 0.3, "the vehicle is not holding in the air")
        fig["holding_at_enu"] = [round(last.y, 3), round(last.x, 3), round(-last.z, 3)]
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3])
