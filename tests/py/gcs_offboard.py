"""pymavlink offboard against `quadpilot serve`, over a udpin listener, with a second GCS:
both get telemetry; OFFBOARD is refused without a setpoint stream; position setpoints at
20 Hz are tracked; a velocity setpoint moves the vehicle; when the stream stops the vehicle
holds (AUTO.LOITER) and then lands and disarms.   Usage: gcs_offboard.py URL1 URL2"""
import math

import gcs_common
import sys
import time

from gcs_common import armed, check, command, connect, done, mavlink, mode_of, recv, send_heartbeat

OTHERS = []  # other GCSs keep saying HEARTBEAT at 1 Hz, as real ones do

POS = 0x0DF8   # MAVSDK's position-only type_mask (velocity, acceleration, yaw rate ignored)
VEL = 0x0DC7   # velocity only


def stream(m, seconds, x, y, z, mask=POS, vx=0.0, vy=0.0, vz=0.0, rate=20.0):
    t_end = time.time() + seconds
    last = None
    last_hb = 0
    while time.time() < t_end:
        if time.time() - last_hb > 1.0:
            for o in OTHERS:
                send_heartbeat(o)
            last_hb = time.time()
        m.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                 x, y, z, vx, vy, vz, 0, 0, 0, 0, 0)
        msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0 / rate)
        if msg:
            last = msg
        time.sleep(max(0.0, 1.0 / rate - 0.002))
    return last


def main(url1, url2):
    fig = {}
    m, _ = connect(url1)
    g2, _ = connect(url2)   # a second GCS on the same vehicle
    OTHERS.append(g2)
    recv(g2, ["ATTITUDE"], 3)
    # Message rates are per link (PX4: per MAVLink instance): ATTITUDE at 50 Hz on this link
    # leaves the second GCS's link at the default 20 Hz.
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 20000])
    counts = {"m": 0, "g2": 0}
    t0 = time.time()
    while time.time() - t0 < 2.0:
        got = False
        while m.recv_match(type="ATTITUDE", blocking=False):
            counts["m"] += 1
            got = True
        while g2.recv_match(type="ATTITUDE", blocking=False):
            counts["g2"] += 1
            got = True
        if not got:
            time.sleep(0.002)
    hz = {k: v / 2.0 for k, v in counts.items()}
    fig["attitude_hz_per_link"] = hz
    check(40 <= hz["m"] <= 60, f"ATTITUDE at 50 Hz on the link that asked: {hz}")
    check(14 <= hz["g2"] <= 26, f"ATTITUDE stays at 20 Hz on the other link: {hz}")
    command(g2, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, [30])
    iv = recv(g2, ["MESSAGE_INTERVAL"], 3, cond=lambda v: v.message_id == 30)
    check(iv.interval_us == 50000, f"the other link's ATTITUDE interval: {iv.interval_us} us")
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 0])   # back to the default
    lp0 = recv(m, ["LOCAL_POSITION_NED"], 3)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    nan = float("nan")
    command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, nan, nan, nan, nan])
    recv(m, ["HEARTBEAT"], 30, cond=lambda h: mode_of(h) == (4, 3))
    # No stream yet: refused.
    command(m, mavlink.MAV_CMD_DO_SET_MODE, [1, 6, 0], expect=mavlink.MAV_RESULT_DENIED)
    # Stream first (> 2 Hz), then switch.
    x, y, z = lp0.x + 0.5, lp0.y + 0.5, -1.2
    stream(m, 0.6, x, y, z)
    command(m, mavlink.MAV_CMD_DO_SET_MODE, [1, 6, 0])
    recv(g2, ["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == (6, 0))   # the 2nd GCS sees it
    last = stream(m, 4.0, x, y, z)
    err = math.dist((last.x, last.y, last.z), (x, y, z))
    fig["offboard_pos_error_m"] = round(err, 4)
    check(err < 0.05, f"position setpoint not reached: error {err:.3f} m")
    # Velocity setpoint: 0.3 m/s north for 1 s.
    last = stream(m, 1.5, 0, 0, 0, mask=VEL, vx=0.3)
    fig["offboard_vel_moved_m"] = round(last.x - x, 3)
    check(last.x - x > 0.1, f"velocity setpoint did not move the vehicle ({last.x - x:.3f} m)")
    # Stop streaming: hold, then land and disarm.
    t0 = time.time()
    send_heartbeat(g2)
    recv(m, ["HEARTBEAT"], 5, cond=lambda h: mode_of(h) == (4, 3))
    send_heartbeat(g2)
    fig["loss_to_hold_s"] = round(time.time() - t0, 2)
    recv(m, ["HEARTBEAT"], 20, cond=lambda h: mode_of(h) == (4, 6))
    send_heartbeat(g2)
    recv(m, ["HEARTBEAT"], 40, cond=lambda h: not armed(h))
    fig["loss_to_disarmed_s"] = round(time.time() - t0, 2)
    texts = [t for t in gcs_common.TEXTS if "failsafe" in t.lower()]
    check(texts, f"no failsafe STATUSTEXT among {gcs_common.TEXTS}")
    fig["failsafe_texts"] = texts
    # The second GCS is still served.
    recv(g2, ["HEARTBEAT"], 5, cond=lambda h: not armed(h))
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
