"""A Foxglove WebSocket client (subprotocol foxglove.sdk.v1) against `quadpilot serve --view`,
beside a pymavlink GCS on the same vehicle (run by tests/view.rs).

It checks: serverInfo and every advertised topic with its schema; the latched map arrives on
subscribe with BLOCKS cubes; while the vehicle takes off (armed and commanded over MAVLink),
vehicle poses come at >= 30 Hz (wall clock) with non-decreasing log times, and every
LOCAL_POSITION_NED the GCS receives lies within 1 cm of the pose track (the poses are ENU, as
wire/src/frames.rs defines the conversion: east = NED y, north = NED x, up = -NED z).
A fence uploaded over MAVLink shows on /fence; the telemetry carries the commanded thrust
(within the vehicle's limit), rotor speeds and the mode; and once MISSION_START has the
navigator fly, /vehicle/plan carries the stage's A* path, its pruned waypoints and reference.

Usage: foxglove_live.py WS_URL GCS_URL BLOCKS"""
import base64
import json
import struct
import sys
import threading
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect as ws_connect

from gcs_common import armed, check, command, connect, done, mavlink, recv, set_param
from mission_items import item, upload

# The SDK (0.30) speaks foxglove.sdk.v1 (inline schemas, the wire format of the older
# foxglove.websocket.v1) and foxglove.sdk.v1.1; it refuses foxglove.websocket.v1 with HTTP 400.
SUBPROTOCOL = "foxglove.sdk.v1"
TOPICS = {
    "/map": "foxglove.SceneUpdate",
    "/vehicle/plan": "foxglove.SceneUpdate",
    "/vehicle/pose": "foxglove.FrameTransform",
    "/vehicle/model": "foxglove.SceneUpdate",
    "/vehicle/track": "foxglove.SceneUpdate",
    "/vehicle/setpoint": "foxglove.SceneUpdate",
    "/vehicle/state": "quadpilot.VehicleTelemetry",
    "/fence": "foxglove.SceneUpdate",
}


def message_class(channel):
    """The protobuf class of an advertised channel, from its FileDescriptorSet schema."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def wait_until(cond, timeout, what):
    deadline = time.time() + timeout
    while not cond():
        check(time.time() < deadline, f"no {what} within {timeout} s")
        time.sleep(0.01)


def seg_dist(p, a, b):
    ab = [b[i] - a[i] for i in range(3)]
    ap = [p[i] - a[i] for i in range(3)]
    L = sum(x * x for x in ab)
    t = 0.0 if L == 0 else max(0.0, min(1.0, sum(ab[i] * ap[i] for i in range(3)) / L))
    return sum((ap[i] - t * ab[i]) ** 2 for i in range(3)) ** 0.5


def main(ws_url, gcs_url, blocks):
    with ws_connect(ws_url, subprotocols=[SUBPROTOCOL], open_timeout=10, max_size=None) as ws:
        watch(ws, gcs_url, blocks)


def watch(ws, gcs_url, blocks):
    fig = {}
    check(ws.subprotocol == SUBPROTOCOL, f"subprotocol {ws.subprotocol}")
    info, channels = None, {}
    deadline = time.time() + 10
    while info is None or not set(TOPICS) <= set(channels):
        left = deadline - time.time()
        check(left > 0, f"serverInfo {info is not None}, advertised {sorted(channels)}")
        raw = ws.recv(timeout=left)
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg["op"] == "serverInfo":
                info = msg
            elif msg["op"] == "advertise":
                for c in msg["channels"]:
                    channels[c["topic"]] = c
    fig["server"] = info["name"]
    for topic, schema in TOPICS.items():
        c = channels[topic]
        check(c["schemaName"] == schema, f"{topic}: schema {c['schemaName']}, expected {schema}")
        enc = "json" if schema.startswith("quadpilot.") else "protobuf"
        check(c["encoding"] == enc, f"{topic}: encoding {c['encoding']}")
    FrameTransform = message_class(channels["/vehicle/pose"])
    SceneUpdate = message_class(channels["/map"])

    subs = {1: "/vehicle/pose", 2: "/map", 3: "/vehicle/state", 4: "/vehicle/plan", 5: "/fence"}
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}))
    poses, maps, states, plans, fences = [], [], [], [], []
    stop = threading.Event()

    def reader():
        while not stop.is_set():
            try:
                raw = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            now = time.time()
            if not isinstance(raw, bytes) or raw[0] != 1:
                continue
            sub, ns = struct.unpack_from("<IQ", raw, 1)
            payload = raw[13:]
            if subs.get(sub) == "/vehicle/pose":
                tf = FrameTransform.FromString(payload)
                t = tf.translation
                poses.append((now, ns, (t.x, t.y, t.z), tf.parent_frame_id, tf.child_frame_id))
            elif subs.get(sub) == "/map":
                maps.append(SceneUpdate.FromString(payload))
            elif subs.get(sub) == "/vehicle/state":
                states.append(json.loads(payload))
            elif subs.get(sub) == "/vehicle/plan":
                plans.append(SceneUpdate.FromString(payload))
            elif subs.get(sub) == "/fence":
                fences.append(SceneUpdate.FromString(payload))

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    wait_until(lambda: maps, 10, "map on subscribe")
    cubes = sum(len(e.cubes) for e in maps[0].entities)
    check(cubes == blocks, f"map has {cubes} cubes, the mission {blocks} blocks")
    fig["map_cubes"] = cubes
    wait_until(lambda: poses and states, 10, "pose and telemetry")
    check(poses[0][3] == "world" and poses[0][4] == "vehicle", f"frames {poses[0][3:]}")

    m, _ = connect(gcs_url)
    # A fence: an exclusion circle in a corner of the map, out of the way; it shows on /fence.
    wait_until(lambda: fences, 10, "fence on subscribe")
    fenced = item(0, mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                  9.5, 0.5, p1=0.3)
    ack = upload(m, [fenced], mavlink.MAV_MISSION_TYPE_FENCE)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"fence upload: {ack.type}")

    def circles():
        return [c for e in fences[-1].entities for c in e.cylinders]
    wait_until(lambda: len(circles()) == 1, 10, "the uploaded fence on /fence")
    c = circles()[0]
    check(abs(c.size.x - 0.6) < 1e-6, f"fence circle {c.size.x} m across, uploaded 0.6")
    fig["fence_updates"] = len(fences)

    set_param(m, "COM_DISARM_PRFLT", 0.0)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    recv(m, ["HEARTBEAT"], 5, cond=armed)
    lp0 = recv(m, ["LOCAL_POSITION_NED"], 3)
    nan = float("nan")
    command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, nan, nan, nan, nan])
    lps = []
    deadline = time.time() + 40
    while not lps or lps[-1][1][2] > lp0.z - 1.0:
        check(time.time() < deadline, "did not climb 1 m within 40 s")
        p = recv(m, ["LOCAL_POSITION_NED"], 5)
        lps.append((time.time(), (p.x, p.y, p.z)))
    time.sleep(0.3)  # the poses that bracket the last LOCAL_POSITION_NED are on their way
    climbing = [s for s in states if s["armed"] and s["thrust_n"] is not None]
    check(climbing, "no telemetry with a commanded thrust")
    check(all(0 < s["thrust_n"] <= s["thrust_limit_n"] * (1 + 1e-9) for s in climbing),
          "a thrust outside (0, limit]")
    check(all(r > 0 for r in climbing[-1]["rotor_speeds"]),
          f"rotor speeds {climbing[-1]['rotor_speeds']} while flying")
    fig["thrust_n"] = round(climbing[-1]["thrust_n"], 4)
    fig["thrust_limit_n"] = climbing[-1]["thrust_limit_n"]
    fig["rotor_speeds"] = [round(r, 1) for r in climbing[-1]["rotor_speeds"]]
    # The climb's plan: a reference (no A* for a vertical climb).
    check(any(len(e.lines) >= 1 for p in plans for e in p.entities), "no climb reference")

    after_climb = states[-1]
    # The onboard mission: its fly stage's A* path, pruned waypoints and reference on the plan.
    command(m, mavlink.MAV_CMD_MISSION_START, [0, 0], timeout=30)

    def planned():
        for p in plans:
            for e in p.entities:
                dense = [ln for ln in e.lines if ln.thickness == 2.0 and len(ln.points) >= 2]
                ref = [ln for ln in e.lines if ln.thickness == 3.0 and len(ln.points) >= 2]
                wps = [s for s in e.spheres if abs(s.size.x - 0.06) < 1e-9]
                if dense and ref and len(wps) >= 2:
                    return len(dense[0].points), len(wps), len(ref[0].points)
        return None
    wait_until(lambda: planned() is not None, 30, "an A* path on /vehicle/plan after MISSION_START")
    fig["mission_plan"] = dict(zip(["astar_points", "waypoints", "reference_points"], planned()))
    wait_until(lambda: states[-1]["mode"] == "mission", 10, "mode mission in the telemetry")
    stop.set()
    th.join()

    t0, t1 = lps[0][0], lps[-1][0]
    during = [p for p in poses if t0 <= p[0] <= t1]
    rate = len(during) / max(t1 - t0, 1e-9)
    fig["pose_hz"] = round(rate, 1)
    fig["lpn"] = len(lps)
    check(rate >= 30, f"poses at {rate:.1f} Hz over {t1 - t0:.1f} s")
    ns = [p[1] for p in poses]
    check(all(b >= a for a, b in zip(ns, ns[1:])), "pose log times go back")
    worst = 0.0
    for when, (n, e, d) in lps:
        enu = (e, n, -d)
        near = [p[2] for p in poses if abs(p[0] - when) <= 1.0]
        check(len(near) >= 2, f"no poses around a LOCAL_POSITION_NED at {when - t0:.2f} s")
        dist = min(seg_dist(enu, a, b) for a, b in zip(near, near[1:]))
        worst = max(worst, dist)
    fig["worst_lpn_to_pose_m"] = worst
    check(worst <= 0.01, f"a LOCAL_POSITION_NED is {worst * 100:.2f} cm off the pose track")
    climbed = poses[-1][2][2] - poses[0][2][2]
    check(climbed >= 0.9, f"the poses climbed {climbed:.2f} m")
    check(after_climb["armed"] and after_climb["mode"] in ("takeoff", "loiter"),
          f"telemetry says {after_climb['mode']}, armed {after_climb['armed']}")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
