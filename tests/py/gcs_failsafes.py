"""pymavlink against `quadpilot serve missions/maze.json`: the two failsafes the other scripts
turn off, each seen happen.
1. Idle auto-disarm: with COM_DISARM_PRFLT = 3 s, arm and do nothing; the vehicle disarms by
   itself ("disarming: idle on the ground"), not before those 3 s of wall time (a timer that
   waits for a person runs on the wall clock whatever --speedup is).
2. Land at once on offboard loss: with COM_OBL_ACT = 0, fly offboard to a point, stop the
   setpoints; after COM_OF_LOSS_T the vehicle goes straight from OFFBOARD to AUTO.LAND (no
   AUTO.LOITER between, as COM_OBL_ACT = 1 does, gcs_offboard.py), lands below the point on the
   floor and disarms.
Usage: gcs_failsafes.py URL SPEEDUP"""
import math
import sys
import time

import gcs_common
from gcs_common import (armed, check, command, connect, done, mavlink, mode_of, recv,
                        set_param)
from gcs_offboard import Streamer, position_after

IDLE_DISARM_S = 3.0        # wall
PATIENT_LOSS_S = 10.0      # wall: while the offboard flight itself is flown
LOSS_S = 1.0               # wall: PX4's default, once the loss is the test
LOITER, LAND, OFFBOARD = (4, 3), (4, 6), (6, 0)


def idle_disarm(m, fig, speedup):
    set_param(m, "COM_DISARM_PRFLT", IDLE_DISARM_S)
    recv(m, ["HEARTBEAT"], 3, cond=lambda h: not armed(h))
    _, dt = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    t_armed = time.time() - dt   # the ACK answers the arm: it was armed no later than sent
    # Nothing else is sent; bounded waits for the vehicle to say it disarms, and to be disarmed
    # (HEARTBEAT is 1 Hz of simulated time: the text is the first evidence).
    said = recv(m, ["STATUSTEXT"], 30, cond=lambda t: "idle" in t.text)
    waited = time.time() - t_armed
    fig["idle_disarm_wall_s"] = round(waited, 2)
    fig["idle_disarm_text"] = said.text
    recv(m, ["HEARTBEAT"], 5, cond=lambda h: not armed(h))
    # COM_DISARM_PRFLT waits for a person: wall-clock seconds, at any SPEEDUP.
    check(waited >= IDLE_DISARM_S - 0.05,
          f"disarmed {waited:.2f} s after the arm, before COM_DISARM_PRFLT = {IDLE_DISARM_S} s "
          f"of wall time (at speedup {speedup})")
    es = recv(m, ["EXTENDED_SYS_STATE"], 3)
    check(es.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, f"landed_state {es.landed_state}")


def land_at_once_on_offboard_loss(m, fig):
    set_param(m, "COM_DISARM_PRFLT", 0.0)
    set_param(m, "COM_OBL_ACT", 0, kind=mavlink.MAV_PARAM_TYPE_INT32)
    set_param(m, "COM_OF_LOSS_T", PATIENT_LOSS_S)
    lp0 = recv(m, ["LOCAL_POSITION_NED"], 3)
    streamer = Streamer(m, [])
    streamer.start()
    try:
        command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
        nan = float("nan")
        command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, nan, nan, nan, nan])
        recv(m, ["HEARTBEAT"], 30, cond=lambda h: mode_of(h) == LOITER and armed(h))
        # In the start room of the maze, clear of its walls.
        x, y, z = lp0.x - 0.6, lp0.y + 0.4, -1.2
        streamer.set(x, y, z)
        position_after(m, 0.3)
        streamer.send_now()
        command(m, mavlink.MAV_CMD_DO_SET_MODE, [1, 6, 0])
        recv(m, ["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == OFFBOARD)
        recv(m, ["LOCAL_POSITION_NED"], 30,
             cond=lambda p: math.dist((p.x, p.y, p.z), (x, y, z)) < 0.03)
        set_param(m, "COM_OF_LOSS_T", LOSS_S)
        del gcs_common.TEXTS[:]
        streamer.pause()
        t0 = time.time()
        # The first mode after OFFBOARD must be LAND.
        hb = recv(m, ["HEARTBEAT"], 10, cond=lambda h: mode_of(h) != OFFBOARD)
        fig["loss_to_next_mode_s"] = round(time.time() - t0, 2)
        fig["mode_after_loss"] = mode_of(hb)
        check(mode_of(hb) == LAND, f"after the setpoint loss: mode {mode_of(hb)}, not AUTO.LAND "
                                   f"{LAND} (COM_OBL_ACT = 0 lands at once)")
        check(fig["loss_to_next_mode_s"] >= LOSS_S - 0.06,
              f"left OFFBOARD {fig['loss_to_next_mode_s']} s after the last setpoint, before "
              f"COM_OF_LOSS_T = {LOSS_S} s")
        seen = []
        deadline = time.time() + 40
        while armed(hb):
            check(time.time() < deadline, f"still armed 40 s after the loss: modes {seen}")
            hb = recv(m, ["HEARTBEAT"], 5)
            seen.append(mode_of(hb))
        check(LOITER not in seen, f"held (AUTO.LOITER) on the way down: modes {seen}")
        fig["loss_to_disarmed_s"] = round(time.time() - t0, 2)
        texts = [t for t in gcs_common.TEXTS if "failsafe" in t.lower()]
        check(texts, f"no failsafe STATUSTEXT among {gcs_common.TEXTS}")
        fig["failsafe_texts"] = texts
        lp = recv(m, ["LOCAL_POSITION_NED"], 3)
        fig["landed_ned"] = [round(lp.x, 3), round(lp.y, 3), round(lp.z, 3)]
        check(math.hypot(lp.x - x, lp.y - y) < 0.05,
              f"landed at {lp.x:.3f}, {lp.y:.3f}, not below the last setpoint {x:.3f}, {y:.3f}")
        check(abs(lp.z - lp0.z) < 0.02, f"not on the floor: z {lp.z:.3f}, started at {lp0.z:.3f}")
        es = recv(m, ["EXTENDED_SYS_STATE"], 3)
        check(es.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
              f"landed_state {es.landed_state}")
    finally:
        streamer.stop()


def main(url, speedup):
    fig = {}
    m, _ = connect(url)
    idle_disarm(m, fig, speedup)
    land_at_once_on_offboard_loss(m, fig)
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
