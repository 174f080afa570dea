"""pymavlink against `quadpilot serve`: connect, version, params, intervals, arm, takeoff,
land, disarm.  Usage: gcs_basic.py URL"""
import sys
import time

from gcs_common import (check, command, connect, done, drain, int_as_float, mavlink, mode_of,
                        armed, param_value_float, recv, stream_period_ms)


def main(url):
    fig = {}
    m, fig["connect_s"] = connect(url)

    # AUTOPILOT_VERSION on request, with the capability bits.
    _, fig["request_message_ack_s"] = command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [148])
    av = recv(m, ["AUTOPILOT_VERSION"], 3)
    for bit in ["MISSION_INT", "COMMAND_INT", "SET_ATTITUDE_TARGET",
                "SET_POSITION_TARGET_LOCAL_NED", "MAVLINK2", "PARAM_ENCODE_BYTEWISE"]:
        v = getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + bit)
        check(av.capabilities & v, f"capability {bit} missing ({av.capabilities:#x})")
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [242])
    home = recv(m, ["HOME_POSITION"], 3)
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [49])
    origin = recv(m, ["GPS_GLOBAL_ORIGIN"], 3)
    check(abs(home.latitude - origin.latitude) < 2000, "home far from the origin")
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [9999], expect=mavlink.MAV_RESULT_UNSUPPORTED)
    command(m, 31000, expect=mavlink.MAV_RESULT_UNSUPPORTED)

    # Telemetry present; SYS_STATUS prearm bit healthy.
    for t in ["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
              "EXTENDED_SYS_STATE", "BATTERY_STATUS", "MISSION_CURRENT"]:
        recv(m, [t], 5)
    ss = recv(m, ["SYS_STATUS"], 5)
    check(ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK,
          "prearm check not healthy")

    # SET_MESSAGE_INTERVAL: ATTITUDE at 50 Hz, measured on the vehicle's time_boot_ms (the
    # default 20 Hz would be 50 ms).
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 20000])
    drain(m)
    period, n = stream_period_ms({"m": m})["m"]
    fig["attitude_period_ms_at_50_hz"] = [period, n]
    check(15 <= period <= 23, f"ATTITUDE every {period} ms ({n} messages) after asking 50 Hz")
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 0])

    # Parameters: list, set (live), refuse with the old value, INT32 bytewise.
    m.mav.param_request_list_send(1, 1)
    params = {}
    count = None
    deadline = time.time() + 5
    while time.time() < deadline and (count is None or len(params) < count):
        p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p:
            count = p.param_count
            params[p.param_id] = param_value_float(p)
    check(count and len(params) == count, f"got {len(params)} of {count} params")
    fig["params"] = count
    for name in ["QP_KP_X", "QP_KD_Z", "QP_KI_Y", "MPC_XY_VEL_MAX", "MPC_ACC_HOR_MAX",
                 "QP_PLAN_RES", "QP_PLAN_MARGIN", "COM_OF_LOSS_T"]:
        check(name in params, f"param {name} missing")
    t0 = time.time()
    m.mav.param_set_send(1, 1, b"QP_KP_X", 20.0, mavlink.MAV_PARAM_TYPE_REAL32)
    v = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "QP_KP_X")
    fig["param_set_s"] = time.time() - t0
    check(abs(v.param_value - 20.0) < 1e-6, f"QP_KP_X = {v.param_value} after set")
    m.mav.param_set_send(1, 1, b"QP_KP_X", -5.0, mavlink.MAV_PARAM_TYPE_REAL32)
    v = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "QP_KP_X")
    check(abs(v.param_value - 20.0) < 1e-6, "refused set must answer the old value")
    m.mav.param_set_send(1, 1, b"COM_OBL_ACT", int_as_float(0), mavlink.MAV_PARAM_TYPE_INT32)
    v = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "COM_OBL_ACT")
    check(v.param_type == mavlink.MAV_PARAM_TYPE_INT32 and param_value_float(v) == 0,
          f"COM_OBL_ACT bytewise: {v}")
    m.mav.param_set_send(1, 1, b"QP_KP_X", params["QP_KP_X"], mavlink.MAV_PARAM_TYPE_REAL32)
    recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "QP_KP_X")

    # Onboard attitude gains (PX4 names) travel on to the vehicle's parameter service: the set
    # answers at once and, once the vehicle confirmed it, still reads back the new value (an
    # unconfirmed one would fall back to the vehicle's, with a new PARAM_VALUE).
    for name in ["MC_ROLL_P", "MC_PITCHRATE_P", "MC_YAWRATE_D", "MC_ROLLRATE_MAX"]:
        check(name in params, f"param {name} missing")
    old = params["MC_ROLLRATE_P"]
    new = round(old * 0.6, 3)
    m.mav.param_set_send(1, 1, b"MC_ROLLRATE_P", new, mavlink.MAV_PARAM_TYPE_REAL32)
    v = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "MC_ROLLRATE_P")
    check(abs(v.param_value - new) < 1e-3, f"MC_ROLLRATE_P = {v.param_value} after set {new}")
    time.sleep(2.5)
    m.mav.param_request_read_send(1, 1, b"MC_ROLLRATE_P", -1)
    v = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "MC_ROLLRATE_P")
    check(abs(v.param_value - new) < 1e-3, f"the vehicle kept MC_ROLLRATE_P = {v.param_value}")
    fig["attitude_gain_set"] = [old, new]
    # A rate gain the loop cannot stand (no damping, huge P): refused, old value answered.
    m.mav.param_set_send(1, 1, b"MC_ROLLRATE_D", 0.0, mavlink.MAV_PARAM_TYPE_REAL32)
    recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "MC_ROLLRATE_D")
    m.mav.param_set_send(1, 1, b"MC_ROLLRATE_P", 2000.0, mavlink.MAV_PARAM_TYPE_REAL32)
    v = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "MC_ROLLRATE_P")
    check(abs(v.param_value - new) < 1e-3, f"unstable MC_ROLLRATE_P answered {v.param_value}")
    for name in ["MC_ROLLRATE_D", "MC_ROLLRATE_P"]:
        m.mav.param_set_send(1, 1, name.encode(), params[name], mavlink.MAV_PARAM_TYPE_REAL32)
        recv(m, ["PARAM_VALUE"], 3, cond=lambda p, n=name: p.param_id == n)

    # Armed idle on the ground the vehicle disarms itself after COM_DISARM_PRFLT s of wall time
    # (10 s), which a loaded machine can spend between the arm and the takeoff below; that is not
    # what this tests, so turn it off (0: never).
    m.mav.param_set_send(1, 1, b"COM_DISARM_PRFLT", 0.0, mavlink.MAV_PARAM_TYPE_REAL32)
    v = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == "COM_DISARM_PRFLT")
    check(v.param_value == 0.0, f"COM_DISARM_PRFLT = {v.param_value} after set 0")

    # Takeoff before arming is refused; disarm on the ground; arm.
    command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, float("nan"), float("nan"), float("nan"),
                                             float("nan")],
            expect=mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    _, fig["arm_ack_s"] = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    recv(m, ["HEARTBEAT"], 3, cond=armed)

    # Take off (NaN altitude = default), reach it, hold in AUTO.LOITER.
    lp0 = recv(m, ["LOCAL_POSITION_NED"], 3)
    nan = float("nan")
    t0 = time.time()
    command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, nan, nan, nan, nan])
    recv(m, ["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == (4, 2))
    recv(m, ["LOCAL_POSITION_NED"], 30, cond=lambda p: p.z < lp0.z - 1.0)
    recv(m, ["HEARTBEAT"], 30, cond=lambda h: mode_of(h) == (4, 3) and armed(h))
    fig["takeoff_wall_s"] = time.time() - t0
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    fig["hover_height_m"] = lp0.z - lp.z
    es = recv(m, ["EXTENDED_SYS_STATE"], 3)
    check(es.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, f"landed_state {es.landed_state}")
    # Disarm in the air is refused.
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0], expect=mavlink.MAV_RESULT_DENIED)

    # DO_SET_MODE with PX4 custom modes: LOITER is accepted, ACRO is not.
    command(m, mavlink.MAV_CMD_DO_SET_MODE, [1, 4, 3])
    command(m, mavlink.MAV_CMD_DO_SET_MODE, [1, 5, 0], expect=mavlink.MAV_RESULT_DENIED)

    # Land: AUTO.LAND, touchdown, disarm.
    t0 = time.time()
    command(m, mavlink.MAV_CMD_NAV_LAND)
    recv(m, ["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == (4, 6))
    recv(m, ["HEARTBEAT"], 40, cond=lambda h: not armed(h))
    fig["land_wall_s"] = time.time() - t0
    lp = recv(m, ["LOCAL_POSITION_NED"], 3)
    check(abs(lp.z - lp0.z) < 0.05, f"landed at z {lp.z}, started at {lp0.z}")
    es = recv(m, ["EXTENDED_SYS_STATE"], 3)
    check(es.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, "not on ground after landing")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
