"""MAVSDK-Python against `quadpilot serve missions/maze.json`: connect; telemetry (position,
home, health, flight mode, GPS global origin); upload a MissionPlan through the maze's free
space (lat/lon from the mission's origin), download it back; arm; start; mission progress to
the end and `is_mission_finished`; the final LAND item lands at the goal and disarms.
Usage: mavsdk_mission.py URL   (e.g. udpin://127.0.0.1:14540)"""
import math
import sys
import time

from mavsdk_common import (E7_ERROR_M, check, connect, enu_to_global, expect, finish, first,
                           global_to_enu, log, run, set_params, wait_health, within)

from mavsdk.mission import MissionItem, MissionPlan  # noqa: E402 (after mavsdk_common)
from mavsdk.telemetry import FlightMode  # noqa: E402

HOME_ENU = (1.0, 5.0)   # below missions/maze.json's start [1, 5, 1.5]
GOAL_ENU = (9.0, 7.0)
# Through the maze's free space (the same corridor points as tests/py/gcs_mission.py).
ROUTE_ENU = [(1.65, 2.75), (7.35, 4.65), GOAL_ENU]
ALT = 1.5


def item(origin, e, n, action, speed=float("nan")):
    lat, lon = enu_to_global(origin, e, n)
    nan = float("nan")
    return MissionItem(lat, lon, ALT, speed, True, nan, nan, MissionItem.CameraAction.NONE,
                       nan, nan, nan, nan, nan, action)


async def main(url):
    fig = {}
    drone, fig["connect_s"] = await connect(url)
    tel = drone.telemetry

    # Origin and home: the map's origin and the surface below the start.
    o = await within(tel.get_gps_global_origin(), 10, "telemetry.get_gps_global_origin")
    origin = (o.latitude_deg, o.longitude_deg, o.altitude_m)
    fig["origin"] = origin
    pos = await first(tel.position(), lambda p: True, 10, "telemetry.position")
    e, n = global_to_enu(origin, pos.latitude_deg, pos.longitude_deg)
    fig["start_enu"] = [round(e, 3), round(n, 3), round(pos.relative_altitude_m, 3)]
    # At rest at home, exactly: only degE7 (and float32) lie between the two (the WGS84 tangent
    # plane this used to convert with put home 7.7 mm off, 2.5 cm at the goal).
    check(math.dist((e, n), HOME_ENU) < E7_ERROR_M + 0.001,
          f"telemetry position at ENU {e:.4f}, {n:.4f}, home is {HOME_ENU}")
    expect(abs(pos.relative_altitude_m) < 0.1, f"relative altitude {pos.relative_altitude_m}")
    expect(abs(pos.absolute_altitude_m - origin[2]) < 0.1,
           f"AMSL {pos.absolute_altitude_m}, origin alt {origin[2]}")
    home = await first(tel.home(), lambda p: True, 10, "telemetry.home (HOME_POSITION)")
    he, hn = global_to_enu(origin, home.latitude_deg, home.longitude_deg)
    check(math.dist((he, hn), HOME_ENU) < E7_ERROR_M + 0.001, f"home at ENU {he:.4f}, {hn:.4f}")
    mode = await first(tel.flight_mode(), lambda m: True, 5, "telemetry.flight_mode")
    fig["landed_mode"] = str(mode)
    expect(mode not in (FlightMode.UNKNOWN,), f"flight mode {mode} on the ground")
    armed = await first(tel.armed(), lambda a: True, 5, "telemetry.armed")
    check(not armed, "armed before we armed it")
    await wait_health(tel, fig)

    # Mission: take off at home, fly the corridor (a speed change on the first leg), land at
    # the goal. MAVSDK maps this onto NAV_TAKEOFF / DO_CHANGE_SPEED / NAV_WAYPOINT / NAV_LAND.
    A = MissionItem.VehicleAction
    items = [item(origin, *HOME_ENU, A.TAKEOFF)]
    items.append(item(origin, *ROUTE_ENU[0], A.NONE, speed=1.0))
    items += [item(origin, e, n, A.NONE) for e, n in ROUTE_ENU[1:-1]]
    items.append(item(origin, *ROUTE_ENU[-1], A.LAND))
    plan = MissionPlan(items)
    await within(drone.mission.set_return_to_launch_after_mission(False), 5, "set RTL after")
    t0 = time.time()
    await within(drone.mission.upload_mission(plan), 20, "mission.upload_mission")
    fig["upload_s"] = round(time.time() - t0, 3)
    raw = await within(drone.mission_raw.download_mission(), 20, "mission_raw.download_mission")
    fig["onboard_items"] = [(it.seq, it.command, it.frame) for it in raw]
    log("onboard after upload:", fig["onboard_items"])
    check(raw[0].command == 22, f"first onboard item is not NAV_TAKEOFF: {raw[0]}")
    check(raw[-1].command == 21, f"last onboard item is not NAV_LAND: {raw[-1]}")
    back = await within(drone.mission.download_mission(), 20, "mission.download_mission")
    check(len(back.mission_items) == len(items), f"downloaded {len(back.mission_items)} items")
    for a, b in zip(items, back.mission_items):
        d = math.dist(global_to_enu(origin, a.latitude_deg, a.longitude_deg),
                      global_to_enu(origin, b.latitude_deg, b.longitude_deg))
        check(d < E7_ERROR_M, f"item moved {d:.4f} m in the round trip: {b}")

    # Fly it. Armed idle on the ground the vehicle disarms itself after COM_DISARM_PRFLT (10 s
    # simulated: 2.5 s of wall time at --speedup 4), which a loaded machine can spend between
    # the arm and start_mission; not what this tests (tests/serve_flows.rs does): off (0).
    await set_params(drone, fig, COM_DISARM_PRFLT=0.0)
    await within(drone.action.arm(), 10, "action.arm")
    await first(tel.armed(), lambda a: a, 5, "telemetry.armed after arm")
    t0 = time.time()
    await within(drone.mission.start_mission(), 10, "mission.start_mission")
    await first(tel.flight_mode(), lambda m: m == FlightMode.MISSION, 5, "flight mode MISSION")
    await first(tel.in_air(), lambda a: a, 15, "in air after mission start")
    currents = []

    async def progress_to_end():
        async for p in drone.mission.mission_progress():
            if not currents or currents[-1] != p.current:
                currents.append(p.current)
                log(f"mission progress {p.current}/{p.total}")
            if p.current == p.total:
                return p

    p = await within(progress_to_end(), 60, f"mission progress to the end (seen {currents})")
    fig["mission_s"] = round(time.time() - t0, 2)
    fig["progress"] = currents
    check(p.total == len(items), f"progress total {p.total}, uploaded {len(items)}")
    expect(len(set(currents)) >= len(items) - 1, f"progress went through {currents}")
    finished = await within(drone.mission.is_mission_finished(), 5, "is_mission_finished")
    check(finished, "mission.is_mission_finished() is False after progress reached the total")

    # The LAND item lands at the goal; PX4 then disarms on its own.
    await first(tel.armed(), lambda a: not a, 30, "disarmed after the mission's LAND")
    fig["mission_to_disarmed_s"] = round(time.time() - t0, 2)
    pos = await first(tel.position(), lambda p: True, 5, "telemetry.position after landing")
    e, n = global_to_enu(origin, pos.latitude_deg, pos.longitude_deg)
    fig["landed_enu"] = [round(e, 3), round(n, 3), round(pos.relative_altitude_m, 3)]
    check(math.dist((e, n), GOAL_ENU) < 0.05, f"landed at ENU {e:.3f}, {n:.3f}, not the goal")
    check(abs(pos.relative_altitude_m) < 0.1, f"not on the floor: {pos.relative_altitude_m}")
    ls = await first(tel.landed_state(), lambda s: True, 5, "telemetry.landed_state")
    expect(str(ls) == "ON_GROUND", f"landed state {ls} after landing (EXTENDED_SYS_STATE)")
    finish(fig)


if __name__ == "__main__":
    run(lambda: main(sys.argv[1]))
