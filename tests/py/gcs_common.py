"""Shared helpers for the pymavlink interop scripts (run by tests/gcs_pymavlink.rs).

Each script prints one JSON object of measured figures on its last line and exits 0 on
success; on failure it raises, so the test sees a traceback and a non-zero exit code.
"""
import json
import math
import struct
import sys
import threading
import time

from pymavlink import mavutil

from px4_geo import E7_ERROR_M, enu_to_global, global_to_enu  # noqa: F401 (re-exported)

mavlink = mavutil.mavlink


class Fail(Exception):
    pass


# Every STATUSTEXT seen by recv(), in order.
TEXTS = []

# The vehicle's system id: what recv() listens to and the helpers address (a swarm's vehicle
# i + 1 under `serve SWARM.json`; set it before connect()).
SYSID = 1

# Held around every send here, so a script that also sends from a thread (gcs_offboard.py's
# setpoint stream) never interleaves two sends on one connection.
SEND_LOCK = threading.RLock()


def check(cond, what):
    if not cond:
        raise Fail(what)


def seg_dist(p, a, b):
    """Distance from point p to the segment a-b (points of any one dimension)."""
    ab = [bi - ai for ai, bi in zip(a, b)]
    ap = [pi - ai for ai, pi in zip(a, p)]
    L2 = sum(x * x for x in ab)
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, sum(x * y for x, y in zip(ab, ap)) / L2))
    return math.dist(p, [ai + t * x for ai, x in zip(a, ab)])


def track_distance(target, track, k):
    """How close the measured track came to `target` around an event that arrived when `k`
    positions of `track` had (so between track[k - 1] and track[k]): the track is taken straight
    between the samples around it, not as the samples alone — the telemetry runs at a wall-clock
    rate, so at a high --speedup on a loaded machine two samples are far apart in flight, and the
    vehicle can pass an item between them. An item "reached" by a timer is still far from all of
    it."""
    seg = track[max(k - 3, 0):k + 2]
    check(seg, "an event before any position")
    if len(seg) == 1:
        return math.dist(seg[0], target)
    return min(seg_dist(target, a, b) for a, b in zip(seg, seg[1:]))


def connect(url, timeout=15):
    m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common")
    t0 = time.time()
    send_heartbeat(m)  # a udpout client must talk first; harmless for udpin
    hb = None
    while hb is None and time.time() - t0 < timeout:
        hb = m.wait_heartbeat(timeout=1)
        send_heartbeat(m)
        if hb is not None and SYSID != 1 and hb.get_srcSystem() != SYSID:
            hb = None   # a swarm: another vehicle's heartbeat
    check(hb is not None, f"no HEARTBEAT on {url} within {timeout} s")
    check(hb.get_srcSystem() == SYSID and hb.get_srcComponent() == 1,
          f"heartbeat from {hb.get_srcSystem()}/{hb.get_srcComponent()}, expected {SYSID}/1")
    check(hb.autopilot == mavlink.MAV_AUTOPILOT_PX4, f"autopilot {hb.autopilot}")
    check(hb.type == mavlink.MAV_TYPE_QUADROTOR, f"type {hb.type}")
    return m, time.time() - t0


def send_heartbeat(m):
    with SEND_LOCK:
        m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def recv(m, types, timeout=5.0, cond=None):
    """The next message of one of `types` (and satisfying cond), or raise."""
    deadline = time.time() + timeout
    last_hb = 0
    while time.time() < deadline:
        if time.time() - last_hb > 1.0:
            send_heartbeat(m)
            last_hb = time.time()
        msg = m.recv_match(type=list(types) + ["STATUSTEXT"], blocking=True, timeout=0.1)
        if msg is None:
            continue
        if msg.get_srcSystem() != SYSID:
            continue
        if msg.get_type() == "STATUSTEXT":
            TEXTS.append(msg.text)
        if msg.get_type() not in types:
            continue
        if cond is None or cond(msg):
            return msg
    raise Fail(f"no {types} within {timeout} s")


def command(m, cmd, params=(0, 0, 0, 0, 0, 0, 0), timeout=5.0, expect=mavlink.MAV_RESULT_ACCEPTED):
    p = list(params) + [0] * (7 - len(params))
    t0 = time.time()
    with SEND_LOCK:
        m.mav.command_long_send(SYSID, 1, cmd, 0, *p)
    # A command still being carried out (a plan being made) is acknowledged IN_PROGRESS until
    # its final result, as the command protocol has it: wait for the final one.
    ack = recv(m, ["COMMAND_ACK"], timeout,
               cond=lambda a: a.command == cmd and a.result != mavlink.MAV_RESULT_IN_PROGRESS)
    dt = time.time() - t0
    if expect is not None:
        check(ack.result == expect, f"command {cmd}: result {ack.result}, expected {expect}")
    return ack, dt


def drain(m):
    """Drop what is already waiting on the connection (STATUSTEXTs still go to TEXTS)."""
    while True:
        msg = m.recv_match(blocking=False)
        if msg is None:
            return
        if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == SYSID:
            TEXTS.append(msg.text)


def stream_period_ms(conns, msg_type="ATTITUDE", span_ms=2000, timeout=30.0, k=10):
    """The period of `msg_type` on each connection of `conns` (a dict), in ms of the vehicle's
    own clock: `time_boot_ms` (serve's wall time since start, whatever --speedup) over at least
    `span_ms` of consecutive messages, as the 10th percentile over i of (t[i+k] - t[i]) / k:
    the rate the stream is scheduled at, seen in its unhurried stretches.

    Not arrivals counted against our clock: a stalled server skips the ticks it missed (it
    never catches up a backlog), a stalled client reads late; either only lengthens windows.
    On a loaded CI machine (three servers and their clients on two CPUs) the server can be
    starved for most of the span — the median of the windows then read 27 ms for a 20 ms
    stream — but not for all of it; the low percentile still sees the schedule. A window can be
    shorter than the schedule only by its first message's lateness (under two periods: the
    stream sends at most one late message per tick, never a burst), so callers allow ~25 %
    below and a little above. Averaging over k messages absorbs the stream's
    10 ms tick jitter (a message due just at a tick goes out on that tick or the next).
    Returns {name: (period_ms, n_messages)}."""
    stamps = {name: [] for name in conns}
    deadline = time.time() + timeout
    last_hb = 0
    while any(len(s) <= k or s[-1] - s[0] < span_ms for s in stamps.values()):
        check(time.time() < deadline,
              f"{msg_type} over {span_ms} ms not received within {timeout} s: "
              f"{ {n: len(s) for n, s in stamps.items()} } messages")
        if time.time() - last_hb > 1.0:
            for m in conns.values():
                send_heartbeat(m)
            last_hb = time.time()
        got = False
        for name, m in conns.items():
            while True:
                msg = m.recv_match(type=msg_type, blocking=False)
                if msg is None:
                    break
                if msg.get_srcSystem() == SYSID:
                    stamps[name].append(msg.time_boot_ms)
                    got = True
        if not got:
            time.sleep(0.002)
    out = {}
    for name, s in stamps.items():
        w = sorted((s[i + k] - s[i]) / k for i in range(len(s) - k))
        out[name] = (w[len(w) // 10], len(s))
    return out


def mode_of(hb):
    main = (hb.custom_mode >> 16) & 0xFF
    sub = (hb.custom_mode >> 24) & 0xFF
    return main, sub


def armed(hb):
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def wait_heartbeat_where(m, cond, timeout, what):
    return recv(m, ["HEARTBEAT"], timeout, cond=cond)


def done(figures):
    print(json.dumps(figures))
    sys.stdout.flush()


def set_param(m, name, value, kind=mavlink.MAV_PARAM_TYPE_REAL32, timeout=5.0):
    """PARAM_SET `name` (REAL32, or INT32 sent bytewise as PX4 expects) and wait for the
    vehicle's PARAM_VALUE with that value; raise if it answers another (a refusal) or none."""
    raw = int_as_float(value) if kind == mavlink.MAV_PARAM_TYPE_INT32 else float(value)
    with SEND_LOCK:
        m.mav.param_set_send(SYSID, 1, name.encode(), raw, kind)
    v = recv(m, ["PARAM_VALUE"], timeout, cond=lambda p: p.param_id == name)
    got = param_value_float(v)
    check(abs(got - value) <= 1e-6 * max(1.0, abs(value)),
          f"{name} = {got} after PARAM_SET {value}")
    return v


def gps_origin(m):
    """The vehicle's GPS_GLOBAL_ORIGIN as (lat, lon, alt) in degrees, degrees, metres AMSL."""
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [49])
    o = recv(m, ["GPS_GLOBAL_ORIGIN"], 3)
    return o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3


def param_value_float(msg):
    if msg.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
    return msg.param_value


def int_as_float(v):
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def fly_until(m, cond, timeout, what):
    """LOCAL_POSITION_NED samples until cond(sample); returns (sample, all samples)."""
    samples = []
    deadline = time.time() + timeout
    while time.time() < deadline:
        p = recv(m, ["LOCAL_POSITION_NED"], timeout)
        samples.append(p)
        if cond(p):
            return p, samples
    last = [(round(q.x, 3), round(q.y, 3), round(q.z, 3)) for q in samples[-1:]]
    raise Fail(f"{what}: not within {timeout} s; last NED position {last}")


def reposition(m, origin, home, target_enu, timeout=5.0):
    """DO_REPOSITION (COMMAND_INT, lat/lon through PX4's projection of the GPS origin, altitude
    above home) to the local ENU target, its final ACK checked accepted; the target in NED."""
    lat, lon = enu_to_global(origin, target_enu[0], target_enu[1])
    m.mav.command_int_send(SYSID, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                           mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, float("nan"),
                           int(round(lat * 1e7)), int(round(lon * 1e7)),
                           target_enu[2] - home[2])
    ack = recv(m, ["COMMAND_ACK"], timeout,
               cond=lambda a: a.command == mavlink.MAV_CMD_DO_REPOSITION
               and a.result != mavlink.MAV_RESULT_IN_PROGRESS)
    check(ack.result == mavlink.MAV_RESULT_ACCEPTED, f"DO_REPOSITION: result {ack.result}")
    return (target_enu[1], target_enu[0], -target_enu[2])


def rtl_until_disarmed(m, timeout=90):
    """NAV_RETURN_TO_LAUNCH, AUTO.RTL seen, then LOCAL_POSITION_NED samples until a HEARTBEAT
    says disarmed (within `timeout` s); the samples."""
    command(m, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    recv(m, ["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == (4, 5))
    samples = []
    deadline = time.time() + timeout
    while True:
        check(time.time() < deadline, f"not disarmed {timeout} s after RTL")
        msg = recv(m, ["LOCAL_POSITION_NED", "HEARTBEAT"], 10)
        if msg.get_type() == "LOCAL_POSITION_NED":
            samples.append(msg)
        elif not armed(msg):
            return samples

