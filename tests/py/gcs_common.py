"""Shared helpers for the pymavlink interop scripts (run by tests/gcs_pymavlink.rs).

Each script prints one JSON object of measured figures on its last line and exits 0 on
success; on failure it raises, so the test sees a traceback and a non-zero exit code.
"""
import json
import math
import struct
import sys
import time

from pymavlink import mavutil

mavlink = mavutil.mavlink


class Fail(Exception):
    pass


# Every STATUSTEXT seen by recv(), in order.
TEXTS = []


def check(cond, what):
    if not cond:
        raise Fail(what)


def connect(url, timeout=15):
    m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common")
    t0 = time.time()
    send_heartbeat(m)  # a udpout client must talk first; harmless for udpin
    hb = None
    while hb is None and time.time() - t0 < timeout:
        hb = m.wait_heartbeat(timeout=1)
        send_heartbeat(m)
    check(hb is not None, f"no HEARTBEAT on {url} within {timeout} s")
    check(hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1,
          f"heartbeat from {hb.get_srcSystem()}/{hb.get_srcComponent()}, expected 1/1")
    check(hb.autopilot == mavlink.MAV_AUTOPILOT_PX4, f"autopilot {hb.autopilot}")
    check(hb.type == mavlink.MAV_TYPE_QUADROTOR, f"type {hb.type}")
    return m, time.time() - t0


def send_heartbeat(m):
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
        if msg.get_srcSystem() != 1:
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
    m.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = recv(m, ["COMMAND_ACK"], timeout, cond=lambda a: a.command == cmd)
    dt = time.time() - t0
    if expect is not None:
        check(ack.result == expect, f"command {cmd}: result {ack.result}, expected {expect}")
    return ack, dt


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


def param_value_float(msg):
    if msg.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
    return msg.param_value


def int_as_float(v):
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]
