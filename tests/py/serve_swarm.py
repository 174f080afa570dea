"""pymavlink against `quadpilot serve SWARM.json` (tests/serve_swarm.rs): every vehicle on one
GCS link, each under its own system id, each answering only what is addressed to it, and two
crossing missions flown apart.

1. HEARTBEATs from every system id 1..N (component 1, PX4 quadrotor) on the one link.
2. Per-vehicle requests: MISSION_REQUEST_LIST to system 2 is answered by system 2 only, with
   its own onboard mission (its own goal); PARAM_SET to system 3 changes system 3's parameter
   and not system 1's.
3. Upload to vehicle 2 a mission through the map's centre, which vehicle 1's onboard mission
   crosses; arm both; MISSION_START vehicle 1, then vehicle 2 at once: vehicle 2's plan is
   checked against vehicle 1's committed trajectory and its start delayed (STATUSTEXT from
   system 2). Both reach every item (MISSION_ITEM_REACHED from each system id), land and
   disarm. Separation from the two vehicles' LOCAL_POSITION_NED (quadpilot's local frame is the
   map's, the same for every vehicle of the file: N = map y, E = map x, D = -map z), paired by
   time_boot_ms (one clock for all the vehicles of one serve) within 25 ms, never drops below
   SEPARATION (downwash-aware: vertical difference / 2.5).

Usage: serve_swarm.py URL N SEPARATION"""
import math
import sys
import time

from gcs_common import Fail, check, done, mavlink, mode_of  # noqa: F401

MT = mavlink.MAV_MISSION_TYPE_MISSION
NED = mavlink.MAV_FRAME_LOCAL_NED


class Link:
    """One pymavlink connection and everything heard on it, per system id."""

    def __init__(self, url):
        from pymavlink import mavutil
        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190,
                                            dialect="common")
        self.heartbeats = {}
        self.texts = {}
        self.reached = {}
        self.pos = {}  # sysid -> (time_boot_ms, (e, n, u))
        self.min_sep = math.inf
        self.pairs = 0
        self.last_hb = 0

    def heartbeat(self):
        self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self.last_hb = time.time()

    def note(self, msg):
        s = msg.get_srcSystem()
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.heartbeats[s] = msg
        elif t == "STATUSTEXT":
            self.texts.setdefault(s, []).append(msg.text)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.setdefault(s, []).append(msg.seq)
        elif t == "LOCAL_POSITION_NED":
            p = (msg.y, msg.x, -msg.z)
            self.pos[s] = (msg.time_boot_ms, p)
            for o, (to, q) in self.pos.items():
                if o != s and o in (1, 2) and s in (1, 2) and abs(to - msg.time_boot_ms) <= 25:
                    d = math.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2
                                  + ((p[2] - q[2]) / 2.5) ** 2)
                    self.min_sep = min(self.min_sep, d)
                    self.pairs += 1

    def recv(self, types, timeout, cond=None):
        """The next message of `types` satisfying cond (everything else is noted meanwhile)."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            if time.time() - self.last_hb > 1.0:
                self.heartbeat()
            msg = self.m.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self.note(msg)
            if msg.get_type() in types and (cond is None or cond(msg)):
                return msg
        raise Fail(f"no {types} within {timeout} s")

    def pump(self, until, timeout, what):
        deadline = time.time() + timeout
        while not until():
            check(time.time() < deadline, f"{what} not within {timeout} s")
            self._one()

    def _one(self):
        if time.time() - self.last_hb > 1.0:
            self.heartbeat()
        msg = self.m.recv_match(blocking=True, timeout=0.1)
        if msg is not None and msg.get_type() != "BAD_DATA":
            self.note(msg)

    def command(self, sysid, cmd, params=(), timeout=30.0):
        p = list(params) + [0] * (7 - len(params))
        self.m.mav.command_long_send(sysid, 1, cmd, 0, *p)
        ack = self.recv(["COMMAND_ACK"], timeout,
                        cond=lambda a: a.get_srcSystem() == sysid and a.command == cmd
                        and a.result != mavlink.MAV_RESULT_IN_PROGRESS)
        check(ack.result == mavlink.MAV_RESULT_ACCEPTED,
              f"system {sysid}: command {cmd} result {ack.result}; texts {self.texts.get(sysid)}")
        return ack


def armed(hb):
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def main(url, n, separation):
    fig = {}
    L = Link(url)
    t0 = time.time()
    L.heartbeat()
    L.pump(lambda: all(s in L.heartbeats for s in range(1, n + 1)), 30,
           f"HEARTBEATs from system ids 1..{n}")
    fig["all_heartbeats_s"] = round(time.time() - t0, 2)
    for s in range(1, n + 1):
        hb = L.heartbeats[s]
        check(hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR,
              f"system {s}: heartbeat {hb}")
    fig["systems"] = sorted(L.heartbeats)

    # A request to system 2 is answered by system 2 only: its own onboard mission.
    L.m.mav.mission_request_list_send(2, 1, MT)
    cnt = L.recv(["MISSION_COUNT"], 5)
    check(cnt.get_srcSystem() == 2, f"MISSION_COUNT from system {cnt.get_srcSystem()}")
    items = []
    for seq in range(cnt.count):
        L.m.mav.mission_request_int_send(2, 1, seq, MT)
        it = L.recv(["MISSION_ITEM_INT"], 5, cond=lambda i, q=seq: i.seq == q)
        check(it.get_srcSystem() == 2, f"item {seq} from system {it.get_srcSystem()}")
        items.append(it)
    L.m.mav.mission_ack_send(2, 1, mavlink.MAV_MISSION_ACCEPTED, MT)
    wps = [i for i in items if i.command == mavlink.MAV_CMD_NAV_WAYPOINT]
    check(len(wps) == 1 and wps[0].frame == NED, f"vehicle 2's onboard waypoints: {wps}")
    goal_e, goal_n = wps[0].y * 1e-4, wps[0].x * 1e-4
    check(abs(goal_e - 5.0) < 1e-3 and abs(goal_n - 1.0) < 1e-3,
          f"vehicle 2's onboard goal is its own (5, 1): got ({goal_e}, {goal_n})")
    # Nobody else answered (a MISSION_COUNT from 1 or 3 would be noted as it passed).
    t_end = time.time() + 0.5
    others = []
    while time.time() < t_end:
        msg = L.m.recv_match(type=["MISSION_COUNT", "MISSION_ITEM_INT"], blocking=True,
                             timeout=0.1)
        if msg is not None:
            others.append(msg.get_srcSystem())
    check(not others, f"systems {others} answered a request to system 2")

    # Each vehicle its own parameters.
    L.m.mav.param_set_send(3, 1, b"MIS_TAKEOFF_ALT", 1.7, mavlink.MAV_PARAM_TYPE_REAL32)
    v3 = L.recv(["PARAM_VALUE"], 5, cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    check(v3.get_srcSystem() == 3 and abs(v3.param_value - 1.7) < 1e-5, f"set on 3: {v3}")
    L.m.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    # System 3 may still be echoing its change (the answer, then the broadcast of a changed
    # parameter): the answer wanted is system 1's.
    v1 = L.recv(["PARAM_VALUE"], 5,
                cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT" and p.get_srcSystem() == 1)
    check(v1.get_srcSystem() == 1 and abs(v1.param_value - 1.7) > 1e-3,
          f"system 1's MIS_TAKEOFF_ALT changed with system 3's: {v1}")

    # Position at 50 Hz from the two that fly.
    for s in (1, 2):
        L.command(s, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (32, 20000))

    # Vehicle 2: through the centre (map (3, 3, 1)), where vehicle 1's diagonal passes.
    mission = [
        (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, -1.0),
        (mavlink.MAV_CMD_NAV_WAYPOINT, 3.0, 3.0, -1.0),
        (mavlink.MAV_CMD_NAV_WAYPOINT, 1.0, 5.0, -1.0),
        (mavlink.MAV_CMD_NAV_LAND, 1.0, 5.0, 0.0),
    ]
    L.m.mav.mission_count_send(2, 1, len(mission), MT)
    while True:
        msg = L.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 10,
                     cond=lambda x: x.get_srcSystem() == 2)
        if msg.get_type() == "MISSION_ACK":
            check(msg.type == mavlink.MAV_MISSION_ACCEPTED, f"upload to 2: {msg}")
            break
        cmd, north, east, down = mission[msg.seq]
        L.m.mav.mission_item_int_send(2, 1, msg.seq, NED, cmd, int(msg.seq == 0), 1, 0, 0, 0,
                                      math.nan, int(round(north * 1e4)), int(round(east * 1e4)),
                                      down, MT)

    for s in (1, 2):
        L.command(s, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
    t_fly = time.time()
    L.command(1, mavlink.MAV_CMD_MISSION_START)
    L.command(2, mavlink.MAV_CMD_MISSION_START)
    # The plan's STATUSTEXTs come on the events path, the ACK on its own: wait for the texts.
    L.pump(lambda: any(t.startswith("mission planned") for t in L.texts.get(2, [])), 10,
           "vehicle 2's 'mission planned' STATUSTEXT")
    delayed = [t for t in L.texts.get(2, []) if t.startswith("start delayed")]
    check(delayed, f"vehicle 2 crosses vehicle 1's committed trajectory: its start must be "
                   f"delayed; texts {L.texts.get(2)}")
    fig["delay_text"] = delayed[0]

    onboard_last = len(items) - 1
    last = {1: onboard_last, 2: len(mission) - 1}
    L.pump(lambda: all(last[s] in L.reached.get(s, []) for s in (1, 2))
           and all(not armed(L.heartbeats[s]) for s in (1, 2)),
           180, "both vehicles reaching their last item, landed and disarmed")
    fig["flight_wall_s"] = round(time.time() - t_fly, 2)
    drift = [(s, t) for s, ts in L.texts.items() for t in ts if "lockstep" in t]
    check(not drift, f"vehicles left lockstep: {drift}")
    for s in (1, 2):
        check(L.reached[s] == list(range(last[s] + 1)),
              f"system {s} reached {L.reached[s]}, expected 0..{last[s]}")
    fig["reached"] = {str(s): L.reached[s] for s in (1, 2)}
    fig["position_pairs"] = L.pairs
    fig["min_separation_m"] = round(L.min_sep, 3)
    check(L.pairs >= 100, f"only {L.pairs} paired positions")
    check(L.min_sep >= separation,
          f"measured separation {L.min_sep:.3f} m < required {separation} m")
    for s in (1, 2):
        p = L.pos[s][1]
        fig[f"landed_{s}"] = [round(x, 2) for x in p]
    check(math.dist(L.pos[1][1][:2], (5.0, 5.0)) < 0.3, f"vehicle 1 landed at {L.pos[1][1]}")
    check(math.dist(L.pos[2][1][:2], (5.0, 1.0)) < 0.3, f"vehicle 2 landed at {L.pos[2][1]}")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]))
