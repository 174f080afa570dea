"""pymavlink offboard against `quadpilot serve`, over a udpin listener, with a second GCS:
both get telemetry; OFFBOARD is refused without a setpoint stream; position setpoints at
20 Hz are tracked; a velocity setpoint moves the vehicle; when the stream stops the vehicle
holds (AUTO.LOITER) and then lands and disarms.   Usage: gcs_offboard.py URL1 URL2"""
import math
import threading

import gcs_common
import sys
import time

from gcs_common import (SEND_LOCK, armed, check, command, connect, done, drain, mavlink, mode_of,
                        recv, send_heartbeat, set_param, stream_period_ms)

# While offboard is flown, setpoints lost for COM_OF_LOSS_T (wall time) are a failsafe; a
# loaded machine can starve this script's streaming thread for a second, so the timeout is
# long until the loss itself is what is tested, then PX4's default again.
PATIENT_LOSS_S = 10.0
LOSS_S = 1.0

POS = 0x0DF8   # MAVSDK's position-only type_mask (velocity, acceleration, yaw rate ignored)
VEL = 0x0DC7   # velocity only


class Streamer(threading.Thread):
    """The setpoint stream at `rate` Hz on `m`, and the other GCSs' 1 Hz HEARTBEATs (as real
    ones keep saying it), from a thread: the vehicle leaves OFFBOARD when no setpoint came for
    COM_OF_LOSS_T (wall time), and the main thread's waits for a mode, an ACK or the other
    GCS's 1 Hz HEARTBEAT must not open such a gap."""

    def __init__(self, m, others, rate=20.0):
        super().__init__(daemon=True)
        self.m, self.others, self.period = m, others, 1.0 / rate
        self.lock = threading.Lock()
        self.setpoint = None
        self.halt = threading.Event()

    def set(self, x, y, z, mask=POS, vx=0.0, vy=0.0, vz=0.0):
        """Stream this setpoint from now on (sent once at once)."""
        with self.lock:
            self.setpoint = (mask, x, y, z, vx, vy, vz)
        self.send_now()

    def pause(self):
        """Stop the setpoints (the HEARTBEATs go on)."""
        with self.lock:
            self.setpoint = None

    def send_now(self):
        with self.lock:
            sp = self.setpoint
        if sp is not None:
            mask, x, y, z, vx, vy, vz = sp
            with SEND_LOCK:
                self.m.mav.set_position_target_local_ned_send(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz,
                    0, 0, 0, 0, 0)

    def run(self):
        last_hb = 0
        while not self.halt.is_set():
            if time.time() - last_hb > 1.0:
                for o in self.others:
                    send_heartbeat(o)
                last_hb = time.time()
            self.send_now()
            self.halt.wait(self.period)

    def stop(self):
        self.halt.set()
        self.join()


def position_after(m, seconds):
    """The last LOCAL_POSITION_NED within `seconds` (reading all of them meanwhile)."""
    t_end = time.time() + seconds
    last = None
    while time.time() < t_end:
        msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=True,
                           timeout=max(0.01, t_end - time.time()))
        if msg is not None and msg.get_srcSystem() == 1:
            last = msg
    check(last is not None, f"no LOCAL_POSITION_NED within {seconds} s")
    return last


def main(url1, url2):
    fig = {}
    m, _ = connect(url1)
    g2, _ = connect(url2)   # a second GCS on the same vehicle
    recv(g2, ["ATTITUDE"], 3)
    # Message rates are per link (PX4: per MAVLink instance): ATTITUDE at 50 Hz on this link
    # leaves the second GCS's link at the default 20 Hz. Periods on the vehicle's time_boot_ms.
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 20000])
    drain(m)
    drain(g2)
    per = stream_period_ms({"m": m, "g2": g2})
    fig["attitude_period_ms_per_link"] = per
    check(15 <= per["m"][0] <= 23, f"ATTITUDE every 20 ms on the link that asked: {per}")
    check(40 <= per["g2"][0] <= 55, f"ATTITUDE stays every 50 ms on the other link: {per}")
    command(g2, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, [30])
    iv = recv(g2, ["MESSAGE_INTERVAL"], 3, cond=lambda v: v.message_id == 30)
    check(iv.interval_us == 50000, f"the other link's ATTITUDE interval: {iv.interval_us} us")
    command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 0])   # back to the default
    # Neither idle disarm (COM_DISARM_PRFLT, 10 s simulated = 2.5 s of wall time between the
    # arm and the takeoff) nor setpoint loss is what the flight below tests (tests/serve_flows.rs
    # does both): off, and patient, until the loss at the end.
    set_param(m, "COM_DISARM_PRFLT", 0.0)
    set_param(m, "COM_OF_LOSS_T", PATIENT_LOSS_S)
    streamer = Streamer(m, [g2])
    streamer.start()
    try:
        lp0 = recv(m, ["LOCAL_POSITION_NED"], 3)
        command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
        nan = float("nan")
        command(m, mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, nan, nan, nan, nan])
        recv(m, ["HEARTBEAT"], 30, cond=lambda h: mode_of(h) == (4, 3))
        # No stream yet: refused.
        command(m, mavlink.MAV_CMD_DO_SET_MODE, [1, 6, 0], expect=mavlink.MAV_RESULT_DENIED)
        # Stream first (> 2 Hz), then switch (one more setpoint right before: entry needs one
        # younger than 0.5 s).
        x, y, z = lp0.x + 0.5, lp0.y + 0.5, -1.2
        streamer.set(x, y, z)
        position_after(m, 0.6)
        streamer.send_now()
        command(m, mavlink.MAV_CMD_DO_SET_MODE, [1, 6, 0])
        recv(g2, ["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == (6, 0))   # the 2nd GCS sees it
        last = position_after(m, 4.0)
        err = math.dist((last.x, last.y, last.z), (x, y, z))
        fig["offboard_pos_error_m"] = round(err, 4)
        check(err < 0.05, f"position setpoint not reached: error {err:.3f} m")
        # Velocity setpoint: 0.3 m/s north for 1.5 s.
        streamer.set(0, 0, 0, mask=VEL, vx=0.3)
        last = position_after(m, 1.5)
        fig["offboard_vel_moved_m"] = round(last.x - x, 3)
        check(last.x - x > 0.1, f"velocity setpoint did not move the vehicle ({last.x - x:.3f} m)")
        # Stop streaming: hold, then land and disarm. Now the loss is the test: PX4's 1 s.
        set_param(m, "COM_OF_LOSS_T", LOSS_S)
        streamer.pause()
        t0 = time.time()
        recv(m, ["HEARTBEAT"], 5, cond=lambda h: mode_of(h) == (4, 3))
        fig["loss_to_hold_s"] = round(time.time() - t0, 2)
        # Not before COM_OF_LOSS_T (less the last setpoint's age at the pause, ≤ one period).
        check(fig["loss_to_hold_s"] >= LOSS_S - 0.06, f"held {fig['loss_to_hold_s']} s after "
              f"the last setpoint, before COM_OF_LOSS_T = {LOSS_S} s")
        recv(m, ["HEARTBEAT"], 20, cond=lambda h: mode_of(h) == (4, 6))
        recv(m, ["HEARTBEAT"], 40, cond=lambda h: not armed(h))
        fig["loss_to_disarmed_s"] = round(time.time() - t0, 2)
        texts = [t for t in gcs_common.TEXTS if "failsafe" in t.lower()]
        check(texts, f"no failsafe STATUSTEXT among {gcs_common.TEXTS}")
        fig["failsafe_texts"] = texts
        # The second GCS is still served.
        recv(g2, ["HEARTBEAT"], 5, cond=lambda h: not armed(h))
    finally:
        streamer.stop()
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
