"""MAVSDK-Python offboard against `quadpilot serve missions/maze.json`: arm; action.takeoff
(AUTO.TAKEOFF, then HOLD in the air); offboard.set_position_ned + offboard.start (the MAVSDK
examples' order: a setpoint, then start at once; MAVSDK then streams it at 20 Hz); two
position setpoints tracked to a few cm in LOCAL_POSITION_NED; offboard.stop (HOLD, still
flying); action.land; disarmed on the floor.   Usage: mavsdk_offboard.py URL"""
import asyncio
import math
import sys
import time

from mavsdk_common import (Fail, check, connect, expect, finish, first, log, run, set_params,
                           wait_health, within)

from mavsdk.offboard import OffboardError, PositionNedYaw  # noqa: E402 (after mavsdk_common)
from mavsdk.telemetry import FlightMode  # noqa: E402

TOL = 0.05  # m


async def track(tel, sp, timeout, what):
    """Seconds until LOCAL_POSITION_NED is within TOL of sp (and stays for 0.5 s)."""
    t0 = time.time()
    since = None
    best = [math.inf]

    async def scan():
        nonlocal since
        async for pv in tel.position_velocity_ned():
            p = pv.position
            d = math.dist((p.north_m, p.east_m, p.down_m), (sp.north_m, sp.east_m, sp.down_m))
            best[0] = min(best[0], d)
            if d < TOL:
                since = since or time.time()
                if time.time() - since > 0.5:
                    return d
            else:
                since = None

    try:
        d = await within(scan(), timeout, what)
    except Fail:
        raise Fail(f"{what} not reached: closest {best[0]:.3f} m in {timeout} s") from None
    return round(time.time() - t0, 2), round(d, 4)


async def main(url):
    fig = {}
    drone, fig["connect_s"] = await connect(url)
    tel = drone.telemetry
    await wait_health(tel, fig)
    pv = await first(tel.position_velocity_ned(), lambda p: True, 5, "position_velocity_ned")
    p0 = pv.position
    fig["start_ned"] = [round(p0.north_m, 3), round(p0.east_m, 3), round(p0.down_m, 3)]
    check(abs(p0.down_m) < 0.05, f"not on the floor at start: down {p0.down_m}")

    # Offboard before there is a setpoint: MAVSDK itself refuses (NO_SETPOINT_SET).
    try:
        await within(drone.offboard.start(), 5, "offboard.start without a setpoint")
        check(False, "offboard.start without a setpoint succeeded")
    except OffboardError as e:
        fig["start_without_setpoint"] = str(e._result.result)

    # Not what this tests (tests/serve_flows.rs does): idle disarm between the arm and the
    # takeoff (COM_DISARM_PRFLT, 10 s simulated = 2.5 s of wall time: off), and a setpoint gap
    # of COM_OF_LOSS_T (1 s of wall time) while offboard, which a loaded machine can open in
    # mavsdk_server's 20 Hz stream (10 s).
    await set_params(drone, fig, COM_DISARM_PRFLT=0.0, COM_OF_LOSS_T=10.0)
    await within(drone.action.arm(), 10, "action.arm")
    await within(drone.action.takeoff(), 10, "action.takeoff")
    await first(tel.in_air(), lambda a: a, 15, "in air after takeoff")
    await first(tel.flight_mode(), lambda m: m == FlightMode.HOLD, 30, "HOLD after takeoff")
    pv = await first(tel.position_velocity_ned(), lambda p: True, 5, "position after takeoff")
    p1 = pv.position
    fig["after_takeoff_ned"] = [round(p1.north_m, 3), round(p1.east_m, 3), round(p1.down_m, 3)]
    log("after takeoff", fig["after_takeoff_ned"])

    # Free space around home (ENU x 0.1–2, y 1–6 in the maze): two setpoints 0.5–0.8 m apart.
    sp1 = PositionNedYaw(p0.north_m + 0.5, p0.east_m + 0.5, -1.2, 0.0)
    sp2 = PositionNedYaw(p0.north_m - 0.7, p0.east_m + 0.4, -1.0, 0.0)
    await within(drone.offboard.set_position_ned(sp1), 5, "offboard.set_position_ned")
    t0 = time.time()
    try:
        await within(drone.offboard.start(), 10, "offboard.start (DO_SET_MODE OFFBOARD)")
    except OffboardError as e:
        # PX4 takes OFFBOARD when the last setpoint is younger than COM_OF_LOSS_T
        # (HealthAndArmingChecks/checks/offboardCheck.cpp); MAVSDK sends DO_SET_MODE right
        # after the first setpoint. Note it, then let MAVSDK's 20 Hz stream build up and
        # retry so the rest of offboard is still checked.
        expect(False, f"offboard.start right after the first set_position_ned: {e}")
        await asyncio.sleep(0.5)
        await within(drone.offboard.start(), 10, "offboard.start after 0.5 s of setpoints")
    fig["offboard_start_s"] = round(time.time() - t0, 3)
    await first(tel.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5, "flight mode OFFBOARD")
    check(await within(drone.offboard.is_active(), 5, "offboard.is_active"), "offboard inactive")
    fig["sp1_s"], fig["sp1_err_m"] = await track(tel, sp1, 15, "offboard setpoint 1")
    await within(drone.offboard.set_position_ned(sp2), 5, "offboard.set_position_ned 2")
    fig["sp2_s"], fig["sp2_err_m"] = await track(tel, sp2, 15, "offboard setpoint 2")

    # Stop: PX4 (and MAVSDK's stop) switch to HOLD, the vehicle keeps flying where it is.
    await within(drone.offboard.stop(), 10, "offboard.stop")
    await first(tel.flight_mode(), lambda m: m == FlightMode.HOLD, 5, "HOLD after offboard.stop")
    check(not await within(drone.offboard.is_active(), 5, "is_active"), "offboard still active")
    await first(tel.in_air(), lambda a: a, 3, "still in air after offboard.stop")
    pv = await first(tel.position_velocity_ned(), lambda p: True, 5, "position in HOLD")
    p = pv.position
    held = math.dist((p.north_m, p.east_m, p.down_m), (sp2.north_m, sp2.east_m, sp2.down_m))
    fig["hold_offset_m"] = round(held, 3)
    expect(held < 0.03, f"HOLD after offboard.stop is {held:.3f} m from the last setpoint")

    # Land; PX4 disarms on its own after touchdown.
    await within(drone.action.land(), 10, "action.land")
    await first(tel.flight_mode(), lambda m: m == FlightMode.LAND, 5, "flight mode LAND")
    t0 = time.time()
    await first(tel.armed(), lambda a: not a, 30, "disarmed after landing")
    fig["land_to_disarmed_s"] = round(time.time() - t0, 2)
    pv = await first(tel.position_velocity_ned(), lambda p: True, 5, "position after landing")
    p = pv.position
    fig["landed_ned"] = [round(p.north_m, 3), round(p.east_m, 3), round(p.down_m, 3)]
    check(abs(p.down_m - p0.down_m) < 0.05, f"not back on the floor: down {p.down_m}")
    finish(fig)


if __name__ == "__main__":
    run(lambda: main(sys.argv[1]))
