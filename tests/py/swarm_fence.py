"""pymavlink against `quadpilot serve SWARM.json` (run by tests/view.rs): upload a fence to ONE
vehicle of the swarm, by its system id, over the GCS link all vehicles share — an exclusion
circle of radius R at local ENU (X, Y), out of every vehicle's way — and check the vehicle
accepts it. Prints {"sysid": N, "ack": type}.   Usage: swarm_fence.py GCS_URL SYSID X Y R"""
import sys

import gcs_common
from gcs_common import check, connect, done, mavlink
from mission_items import item, upload


def main(url, sysid, x, y, r):
    gcs_common.SYSID = sysid
    m, _ = connect(url)
    zone = item(0, mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                x, y, p1=r)
    ack = upload(m, [zone], mavlink.MAV_MISSION_TYPE_FENCE)
    check(ack.get_srcSystem() == sysid, f"ACK from system {ack.get_srcSystem()}")
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"fence upload to {sysid}: {ack.type}")
    done({"sysid": sysid, "ack": ack.type})


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), *map(float, sys.argv[3:6]))
