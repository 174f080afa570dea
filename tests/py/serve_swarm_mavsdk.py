"""MAVSDK against `quadpilot serve SWARM.json` (tests/serve_swarm.rs): two systems through two
mavsdk_servers, one per API link as PX4 multi-instance SITL serves them (vehicle i on API port
14540 + i; here BASE + i). Each server sees one vehicle only, under its own system id
(HEARTBEATs through the MavlinkDirect plugin), with its own home (telemetry.home: the surface
below its own start of the file).

Usage: serve_swarm_mavsdk.py BASE_PORT HOME_E,HOME_N HOME_E,HOME_N ..."""
import math
import sys

from mavsdk_common import (E7_ERROR_M, check, connect, finish, first, global_to_enu, log, run,
                           within)


async def sysids(drone, n=10, timeout=10):
    """The system and component ids of the next `n` HEARTBEATs the server passes on."""
    seen = []

    async def scan():
        async for m in drone.mavlink_direct.message("HEARTBEAT"):
            seen.append((m.system_id, m.component_id))
            if len(seen) >= n:
                return

    await within(scan(), timeout, "HEARTBEATs through mavlink_direct")
    return seen


async def main(base, homes):
    fig = {}
    drones = []
    for i, _ in enumerate(homes):
        url = f"udpin://127.0.0.1:{base + i}"
        d, fig[f"connect_{i + 1}_s"] = await connect(url)
        drones.append(d)
    for i, (d, want) in enumerate(zip(drones, homes)):
        ids = set(await sysids(d))
        fig[f"server_{i + 1}_sysids"] = sorted(ids)
        check(ids == {(i + 1, 1)}, f"server on API port {base + i} saw {sorted(ids)}, "
                                   f"expected only system {i + 1} component 1")
        tel = d.telemetry
        o = await within(tel.get_gps_global_origin(), 10, "telemetry.get_gps_global_origin")
        origin = (o.latitude_deg, o.longitude_deg, o.altitude_m)
        home = await first(tel.home(), lambda p: True, 10, "telemetry.home (HOME_POSITION)")
        e, n = global_to_enu(origin, home.latitude_deg, home.longitude_deg)
        fig[f"home_{i + 1}"] = [round(e, 3), round(n, 3)]
        check(math.dist((e, n), want) < E7_ERROR_M + 0.001,
              f"system {i + 1}: home at ENU {e:.4f}, {n:.4f}, its start is {want}")
        log(f"system {i + 1} on port {base + i}: home {e:.3f}, {n:.3f}")
    finish(fig)


if __name__ == "__main__":
    homes = [tuple(float(x) for x in h.split(",")) for h in sys.argv[2:]]
    run(lambda: main(int(sys.argv[1]), homes))
