"""MAVProxy's `fence` module against `quadpilot serve` (run by tests/fences.rs): the real
`mavproxy.py` driven on stdin as a user types — `fence load FILE` (a QGC WPL 110 file of fence
items: an exclusion polygon and an exclusion circle in lat/lon), `fence save FILE` (MAVProxy
downloads the vehicle's fence and writes it: the same items come back), a malformed file
(a two-vertex polygon: refused, MISSION_ACK and STATUSTEXT forwarded, `fence save` gives the
same fence), and `fence clear` (`fence list`: the vehicle counts 0 fence items); MAVProxy's fence module sees the fence
present in SYS_STATUS after the load, removed after the clear, and never a breach. A pymavlink watcher on MAVProxy's `--out`
port checks what the vehicle answered.   Usage: fence_mavproxy.py MASTER_PORT DIR"""
import json
import os
import sys
import time

from mavproxy_fly import Fail, MavProxy, Watcher, check, mavlink
from px4_geo import enu_to_global

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
EXCL = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_EXCL = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION


def write_wpl(path, rows):
    """rows: (command, param1, lat, lon). Frame 0 (MAV_FRAME_GLOBAL)."""
    with open(path, "w") as f:
        f.write("QGC WPL 110\n")
        for i, (cmd, p1, lat, lon) in enumerate(rows):
            f.write(f"{i}\t0\t0\t{cmd}\t{p1:.6f}\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t0\t1\n")


def read_wpl(path):
    with open(path) as f:
        lines = [ln.split() for ln in f.read().splitlines()[1:] if ln.strip()]
    return [(int(c[3]), float(c[4]), float(c[8]), float(c[9])) for c in lines]


def fence_ack(w, timeout=15):
    return w.recv(["MISSION_ACK"], timeout, cond=lambda a: a.mission_type == FENCE)


def seen(mp, needle, timeout):
    """Wait until MAVProxy's console has printed `needle`, whenever it did (its queue may have
    been read past it by an earlier wait)."""
    deadline = time.time() + timeout
    while not any(needle in ln for ln in list(mp.lines)):
        check(time.time() < deadline, f"MAVProxy never printed {needle!r} within {timeout} s")
        time.sleep(0.05)


def main(master_port, d):
    fig = {}
    w = Watcher()
    mp = MavProxy(f"udpin:127.0.0.1:{master_port}", f"udp:127.0.0.1:{w.port}")
    try:
        w.recv(["HEARTBEAT"], 20)
        mp.wait_line("Detected vehicle", 10)
        mp.cmd("long REQUEST_MESSAGE 49")
        o = w.recv(["GPS_GLOBAL_ORIGIN"], 10)
        origin = (o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3)

        def ll(e, n):
            return enu_to_global(origin, e, n)

        square = [(2.0, -4.0), (3.0, -4.0), (3.0, -3.0), (2.0, -3.0)]
        rows = [(EXCL, 4.0, *ll(e, n)) for e, n in square]
        rows.append((CIRCLE_EXCL, 0.5, *ll(-2.5, 3.5)))
        good = os.path.join(d, "fence.txt")
        write_wpl(good, rows)

        t0 = time.time()
        mp.cmd(f"fence load {good}")
        ack = fence_ack(w)
        check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"fence load: MISSION_ACK {ack.type}")
        mp.wait_line("Sent all 5 fence", 10)
        fig["load_s"] = round(time.time() - t0, 2)
        # SYS_STATUS now carries the geofence bit (present, enabled, healthy: ArduPilot's
        # convention), which MAVProxy's fence module announces.
        seen(mp, "fence present", 10)

        saved = os.path.join(d, "saved.txt")
        mp.cmd(f"fence save {saved}")
        mp.wait_line("Saved 5 fence", 15)
        back = read_wpl(saved)
        fig["saved"] = back
        check(len(back) == len(rows), f"saved {len(back)} items, loaded {len(rows)}")
        # MAVProxy writes 6 decimals (0.1 m): the same points to that.
        for a, b in zip(rows, back):
            check(a[0] == b[0] and abs(a[1] - b[1]) < 1e-4 and abs(a[2] - b[2]) < 1e-6
                  and abs(a[3] - b[3]) < 1e-6, f"saved {b}, loaded {a}")

        bad = os.path.join(d, "two.txt")
        write_wpl(bad, [(EXCL, 2.0, *ll(*square[0])), (EXCL, 2.0, *ll(*square[1]))])
        n = len(w.texts)
        mp.cmd(f"fence load {bad}")
        ack = fence_ack(w)
        check(ack.type == mavlink.MAV_MISSION_INVALID_PARAM1,
              f"two-vertex polygon: MISSION_ACK {ack.type}")
        deadline = time.time() + 5
        while time.time() < deadline and not any("Fence rejected" in t for t in w.texts[n:]):
            try:
                w.recv(["STATUSTEXT"], 1)
            except Fail:
                pass
        fig["refusal_text"] = " ".join(w.texts[n:])
        check("Fence rejected" in fig["refusal_text"], f"no STATUSTEXT: {w.texts[n:]}")
        again = os.path.join(d, "again.txt")
        mp.cmd(f"fence save {again}")
        mp.wait_line("Saved 5 fence", 15)
        check(read_wpl(again) == back, "the refused upload changed the fence")

        mp.cmd("fence clear")
        ack = fence_ack(w)
        check(ack.type == mavlink.MAV_MISSION_ACCEPTED, f"fence clear: MISSION_ACK {ack.type}")
        mp.cmd("fence list")
        cnt = w.recv(["MISSION_COUNT"], 10, cond=lambda c: c.mission_type == FENCE)
        check(cnt.count == 0, f"{cnt.count} fence items after `fence clear`")
        seen(mp, "fence removed", 10)
        # The vehicle stood clear of every zone, so the module never saw an unhealthy fence
        # (it starts healthy and says "fence breach" on any SYS_STATUS without the bit).
        breach = [ln for ln in mp.lines if "fence breach" in ln]
        check(not breach, f"MAVProxy reported a breach that never happened: {breach}")
    finally:
        mp.stop()
    print(json.dumps(fig))
    sys.stdout.flush()


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2])
