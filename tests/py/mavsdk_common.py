"""Shared helpers for the MAVSDK-Python interop scripts (run by tests/gcs_mavsdk.rs).

MAVSDK-Python starts its own `mavsdk_server` (shipped in the wheel) on a gRPC port chosen
here, so several scripts run in parallel. Every wait is bounded: a missing message or a
refused command raises, and the test sees a traceback and a non-zero exit code. Checks that
do not stop the flight (`expect`) are collected and reported together at the end, so one
run shows every interop gap at once.
"""
import asyncio
import json
import logging
import socket
import sys
import time
import warnings

# mavsdk 3.17 warns at import that the name moves to `mavsdk-grpc` in 4.x; the API is the same.
warnings.filterwarnings("ignore", category=FutureWarning)

from mavsdk import System  # noqa: E402

# The vehicle's projection (PX4's, src/geo.rs) through PROJ, and MAVLink's degE7 resolution.
from px4_geo import E7_ERROR_M, enu_to_global, global_to_enu  # noqa: E402,F401 (re-exported)

PROBLEMS = []
DRONES = []  # every System started, so run() can stop its mavsdk_server


class Fail(Exception):
    pass


def check(cond, what):
    if not cond:
        raise Fail(what)


def expect(cond, what):
    """A check that is reported at the end instead of stopping the run."""
    if not cond:
        PROBLEMS.append(what)
        print(f"EXPECTATION FAILED: {what}", file=sys.stderr, flush=True)
    return cond


def log(*a):
    print(f"[{time.strftime('%H:%M:%S')}]", *a, file=sys.stderr, flush=True)


def free_tcp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


async def within(aw, timeout, what):
    try:
        return await asyncio.wait_for(aw, timeout)
    except asyncio.TimeoutError:
        raise Fail(f"timed out after {timeout} s: {what}") from None


async def first(stream, cond, timeout, what):
    """The first value of a MAVSDK telemetry stream satisfying cond, within timeout."""

    async def scan():
        async for v in stream:
            if cond(v):
                return v

    return await within(scan(), timeout, what)


async def connect(url, timeout=20):
    """A System connected through a private mavsdk_server; waits for the vehicle."""
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    drone = System(port=free_tcp_port())
    DRONES.append(drone)
    t0 = time.time()
    await within(drone.connect(system_address=url), timeout, f"connect {url}")
    await first(drone.core.connection_state(), lambda s: s.is_connected, timeout,
                "MAVSDK never saw the vehicle's HEARTBEAT")
    log(f"connected in {time.time() - t0:.2f} s")
    return drone, time.time() - t0


async def wait_health(tel, fig, timeout=5):
    """What the MAVSDK examples wait for before arming. MAVSDK derives global position health
    from SYS_STATUS's MAV_SYS_STATUS_SENSOR_GPS bit (present and healthy; without any
    GPS/flow/vision bit it falls back to GPS_RAW_INT fix ≥ 3D and ≥ 8 satellites), home from
    HOME_POSITION, armable from MAV_SYS_STATUS_PREARM_CHECK."""
    try:
        h = await first(tel.health(),
                        lambda h: h.is_global_position_ok and h.is_home_position_ok
                        and h.is_local_position_ok and h.is_armable, timeout,
                        "telemetry.health: global/local/home position ok and armable")
    except Fail as err:
        h = await first(tel.health(), lambda h: True, 3, "telemetry.health")
        expect(False, f"{err}; last {h}")
    fig["health"] = str(h)
    fig["health_all_ok"] = await first(tel.health_all_ok(), lambda h: True, 3, "health_all_ok")


async def set_params(drone, fig, **values):
    """Set float parameters through MAVSDK's param plugin (PARAM_SET, answered by PARAM_VALUE)
    and read each back; seconds into fig["param_set_s"]."""
    t0 = time.time()
    for name, v in values.items():
        await within(drone.param.set_param_float(name, v), 10, f"param.set_param_float {name}")
        got = await within(drone.param.get_param_float(name), 10, f"param.get_param_float {name}")
        check(abs(got - v) < 1e-6 * max(1.0, abs(v)), f"{name} = {got} after set {v}")
    fig["param_set_s"] = round(time.time() - t0, 3)


def finish(figures):
    figures["problems"] = PROBLEMS
    print(json.dumps(figures))
    sys.stdout.flush()
    if PROBLEMS:
        raise Fail(f"{len(PROBLEMS)} interop expectation(s) failed: {PROBLEMS}")


def run(main):
    """Run `main()` and exit hard: mavsdk_server and gRPC threads must not keep us alive."""
    import os
    code = 0
    try:
        asyncio.run(main())
    except BaseException:
        import traceback
        traceback.print_exc()
        code = 1
    for d in DRONES:
        p = getattr(d, "_server_process", None)
        if p is not None:
            p.kill()
            p.wait()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
