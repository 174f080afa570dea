"""pymavlink rally points against `quadpilot serve missions/double_pillar.json` (run by
tests/fences.rs): MAV_MISSION_TYPE_RALLY uploads of MAV_CMD_NAV_RALLY_POINT in global and local
frames are stored and downloaded back as sent; a point inside a pillar, one outside the bounds
and a non-rally command are refused with their MISSION_ACK and a STATUSTEXT, the stored points
kept; a clear empties them and leaves the mission and the fence alone.
Usage: rally_points.py URL"""
import sys

from gcs_common import check, connect, done, enu_to_global, gps_origin, mavlink, recv
from mission_items import download, item, refused, same, upload

RALLY = mavlink.MAV_MISSION_TYPE_RALLY
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
GLOBAL_REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
ENU = mavlink.MAV_FRAME_LOCAL_ENU
NED = mavlink.MAV_FRAME_LOCAL_NED
POINT = mavlink.MAV_CMD_NAV_RALLY_POINT


def main(url):
    fig = {}
    m, _ = connect(url)
    origin = gps_origin(m)
    check(not download(m, RALLY), "rally points before any upload")
    n_mission = len(download(m, MISSION))

    # A fence to leave alone, then three rally points: global (relative altitude), ENU, NED.
    fence = [item(0, ENU, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 3.0, 4.5, p1=0.3)]
    check(upload(m, fence, FENCE).type == mavlink.MAV_MISSION_ACCEPTED, "fence upload")
    lat, lon = enu_to_global(origin, 2.0, -3.0)
    good = [
        item(0, GLOBAL_REL, POINT, lat, lon, z=1.0),
        item(1, ENU, POINT, -2.0, 3.0, z=1.5),
        item(2, NED, POINT, 2.5, -2.0, z=-1.0),  # NED (2.5 N, 2.0 W, 1 m up): ENU (-2, 2.5, 1)
    ]
    ack = upload(m, good, RALLY)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"rally upload: {ack.type}")
    back = download(m, RALLY)
    check(same(good, back), f"rally download differs: {back}")
    fig["stored"] = len(back)

    in_pillar = [item(0, ENU, POINT, -1.1, 0.0, z=1.0)]
    outside = [item(0, ENU, POINT, 10.0, 0.0, z=1.0)]
    not_rally = [item(0, ENU, mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, z=1.0)]
    fig["refusals"] = {
        "in a pillar": refused(m, RALLY, in_pillar, mavlink.MAV_MISSION_DENIED, "too close to a block",
                               good),
        "outside the bounds": refused(m, RALLY, outside, mavlink.MAV_MISSION_INVALID_PARAM5_X,
                                      "outside the map bounds", good),
        "not a rally point": refused(m, RALLY, not_rally, mavlink.MAV_MISSION_UNSUPPORTED,
                                     "not a rally point", good),
    }

    # Clear: no rally points; the mission and the fence untouched.
    m.mav.mission_clear_all_send(1, 1, RALLY)
    ack = recv(m, ["MISSION_ACK"], 3, cond=lambda a: a.mission_type == RALLY)
    check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"rally clear: {ack.type}")
    check(not download(m, RALLY), "rally points not cleared")
    check(len(download(m, MISSION)) == n_mission, "a rally clear touched the mission")
    check(len(download(m, FENCE)) == 1, "a rally clear touched the fence")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
