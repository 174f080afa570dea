"""MAVProxy against `quadpilot serve`: the real `mavproxy.py` (from the venv), driven
non-interactively through its command line on stdin, as a user would type:
`wp load FILE` (a QGC WPL 110 file written by quadpilot's exporter), `wp list`,
`arm throttle`, `mode MISSION` (PX4 has no "AUTO": MAVProxy's PX4 mode names are pymavlink's
px4_map), then watch it fly: MISSION_CURRENT advancing, MISSION_ITEM_REACHED up to the last
item, LOCAL_POSITION_NED moving, landed at the goal and disarmed. A pymavlink watcher listens
on MAVProxy's `--out` port, so everything checked is what MAVProxy forwarded.
Usage: mavproxy_fly.py MASTER_PORT WPL_FILE GOAL_NORTH GOAL_EAST"""
import json
import math
import os
import queue
import subprocess
import sys
import threading
import time

from pymavlink import mavutil

mavlink = mavutil.mavlink


class Fail(Exception):
    pass


def check(cond, what):
    if not cond:
        raise Fail(what)


PROBLEMS = []


def expect(cond, what):
    """A check reported at the end instead of stopping the run."""
    if not cond:
        PROBLEMS.append(what)
        print(f"EXPECTATION FAILED: {what}", file=sys.stderr, flush=True)
    return cond


def without_home_line(path):
    """The same WPL with line 0 (home) dropped and the rest renumbered from 0."""
    with open(path) as f:
        head, *lines = [ln for ln in f.read().splitlines() if ln.strip()]
    out = [head]
    for i, ln in enumerate(lines[1:]):
        c = ln.split("\t")
        c[0], c[1] = str(i), "1" if i == 0 else "0"
        out.append("\t".join(c))
    new = path + ".nohome"
    with open(new, "w") as f:
        f.write("\n".join(out) + "\n")
    return new


class MavProxy:
    """mavproxy.py as a child process: commands on stdin, its console on stdout."""

    def __init__(self, master, out):
        exe = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
        check(os.path.exists(exe), f"{exe} missing: MAVProxy is not installed in this venv")
        self.lines = []
        self.q = queue.Queue()
        self.p = subprocess.Popen(
            [sys.executable, exe, f"--master={master}", f"--out={out}", "--no-state",
             "--nowait", "--source-system=255"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1, cwd=os.environ.get("TMPDIR", "/tmp"))
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            self.q.put(line)

    def cmd(self, c):
        print(f"> {c}", file=sys.stderr, flush=True)
        self.p.stdin.write(c + "\n")
        self.p.stdin.flush()

    def wait_line(self, needle, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                line = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            if needle in line:
                return line
        raise Fail(f"MAVProxy never printed {needle!r} within {timeout} s")

    def stop(self):
        if self.p.poll() is None:
            self.p.kill()
        self.p.wait()
        print("--- MAVProxy console\n" + "\n".join(self.lines), file=sys.stderr, flush=True)


def mode_of(hb):
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def armed(hb):
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


class Watcher:
    """What MAVProxy forwards to its --out port."""

    def __init__(self):
        # Bound to a port of the kernel's choosing, then MAVProxy is told it: no window in
        # which a parallel test's socket could take a port picked beforehand.
        self.m = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
        self.port = self.m.port.getsockname()[1]
        self.texts = []
        self.last = {}

    def recv(self, types, timeout, cond=None):
        deadline = time.time() + timeout
        while time.time() < deadline:
            msg = self.m.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            t = msg.get_type()
            self.last[t] = msg
            if t == "STATUSTEXT":
                if getattr(msg, "id", 0) and getattr(msg, "chunk_seq", 0) and self.texts:
                    self.texts[-1] += msg.text   # a continuation chunk of a long text
                else:
                    self.texts.append(msg.text)
                print(f"STATUSTEXT {msg.text}", file=sys.stderr, flush=True)
            if t in types and (cond is None or cond(msg)):
                return msg
        raise Fail(f"no {types} forwarded by MAVProxy within {timeout} s")


def set_param(mp, w, name, value, timeout=30):
    """`param fetch NAME`, `param set NAME VALUE` until the vehicle's PARAM_VALUE with that
    value is forwarded; seconds. MAVProxy refuses to set a parameter it has not seen ("Unable
    to find parameter"), and its own list fetch waits for an FTP attempt to time out first
    (~10 s), so fetch the one."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        mp.cmd(f"param fetch {name}")
        try:
            w.recv(["PARAM_VALUE"], 3, cond=lambda p: p.param_id == name)
        except Fail:
            continue
        mp.cmd(f"param set {name} {value}")
        try:
            w.recv(["PARAM_VALUE"], 3,
                   cond=lambda p: p.param_id == name and abs(p.param_value - value) < 1e-6)
            return round(time.time() - t0, 2)
        except Fail:
            pass
    raise Fail(f"`param set {name} {value}`: no PARAM_VALUE {name} = {value} forwarded "
               f"within {timeout} s")


def wpl_items(path):
    with open(path) as f:
        lines = [ln.split("\t") for ln in f.read().splitlines()[1:] if ln.strip()]
    return [(int(c[0]), int(c[3])) for c in lines]   # (seq, command)


def main(master_port, wpl, goal_n, goal_e):
    fig = {}
    items = wpl_items(wpl)
    fig["wpl_items"] = items
    w = Watcher()
    out_port = w.port
    mp = MavProxy(f"udpin:127.0.0.1:{master_port}", f"udp:127.0.0.1:{out_port}")
    try:
        t0 = time.time()
        hb = w.recv(["HEARTBEAT"], 20)
        check(hb.autopilot == mavlink.MAV_AUTOPILOT_PX4, f"autopilot {hb.autopilot}")
        mp.wait_line("Detected vehicle", 10)
        fig["connect_s"] = round(time.time() - t0, 2)
        lp0 = w.recv(["LOCAL_POSITION_NED"], 5)
        fig["start_ned"] = [round(lp0.x, 3), round(lp0.y, 3), round(lp0.z, 3)]

        # Upload the file. MAVProxy sends every line, line 0 (the WPL home line) as seq 0,
        # as it does for ArduPilot, and PX4 takes it as an ordinary item.
        t0 = time.time()
        mp.cmd(f"wp load {wpl}")
        ack = w.recv(["MISSION_ACK"], 15)
        fig["upload_s"] = round(time.time() - t0, 2)
        fig["upload_ack"] = ack.type
        mp.wait_line("Sent all", 5)
        if ack.type != mavlink.MAV_MISSION_ACCEPTED:
            try:
                why = mp.wait_line("AP: ", 2)   # MAVProxy's console joins STATUSTEXT chunks
            except Fail:
                why = "no STATUSTEXT"
            expect(False, f"wp load {os.path.basename(wpl)} (home line uploaded as seq 0 "
                          f"by MAVProxy): MISSION_ACK {ack.type}, {why}")
            # Go on without the home line so the rest is still checked (the run fails).
            wpl = without_home_line(wpl)
            items = wpl_items(wpl)
            mp.cmd(f"wp load {wpl}")
            ack = w.recv(["MISSION_ACK"], 15)
            check(ack.type == mavlink.MAV_MISSION_ACCEPTED,
                  f"wp load without the home line: MISSION_ACK {ack.type}; {w.texts}")
            mp.wait_line("Sent all", 5)
        mp.cmd("wp list")
        cnt = w.recv(["MISSION_COUNT"], 10)
        fig["onboard_count"] = cnt.count
        check(cnt.count == len(items), f"vehicle has {cnt.count} items, file {len(items)}")
        mp.wait_line(f"Requesting {len(items)} waypoints", 10)

        # PX4: arm (in HOLD), then switch to MISSION, which takes off and flies the mission.
        # Armed idle on the ground the vehicle disarms itself after COM_DISARM_PRFLT (10 s
        # simulated, 5 s of wall time at --speedup 2), and between the arm and the mode MAVProxy
        # may need a second command (below) on a loaded machine: not what this tests, so turn
        # it off first (0: never), as a user would with `param set`. Still answer on the
        # COMMAND_ACKs (forwarded at once), not 1 Hz heartbeats.
        fig["disarm_prflt_set_s"] = set_param(mp, w, "COM_DISARM_PRFLT", 0.0)
        mp.cmd("arm throttle")
        ack = w.recv(["COMMAND_ACK"], 5, cond=lambda a: a.command == 400)
        check(ack.result == mavlink.MAV_RESULT_ACCEPTED, f"arm throttle: result {ack.result}")
        t0 = time.time()
        n = len(mp.lines)
        mp.cmd("mode MISSION")
        ack = None
        deadline = time.time() + 2
        while ack is None and time.time() < deadline:
            if any("ERROR in command" in ln for ln in mp.lines[n:]):
                break
            try:
                ack = w.recv(["COMMAND_ACK"], 0.2, cond=lambda a: a.command == 176)
            except Fail:
                pass
        if ack is None:
            bad = [ln for ln in mp.lines[n:] if "ERROR in command" in ln]
            check(bad, "`mode MISSION` sent no DO_SET_MODE and printed no error")
            # A MAVProxy/pymavlink bug, not the vehicle's (MAVProxy 1.8.75, pymavlink 2.4.50):
            # for a PX4 vehicle mode_mapping() is pymavlink's px4_map, whose values are
            # (base_mode, main_mode, sub_mode) tuples, and mavproxy_mode's cmd_mode passes the
            # tuple to set_mode() → set_mode_px4(mode, 0, 0), which unpacks only a mode *name*
            # (a str); the tuple goes out as COMMAND_LONG's param1, packing fails ("required
            # argument is not a float") and nothing is sent. The same DO_SET_MODE by hand
            # (base 29 = custom | auto | guided | stabilize, PX4 AUTO = 4, MISSION = 4):
            fig["mavproxy_mode_bug"] = bad[-1]
            fig["mode_command"] = "long DO_SET_MODE 29 4 4"
            print(f"FALLBACK: MAVProxy's `mode MISSION` sent no DO_SET_MODE ({bad[-1].strip()}); "
                  f"sending `long DO_SET_MODE 29 4 4` instead", file=sys.stderr, flush=True)
            mp.cmd("long DO_SET_MODE 29 4 4")
            ack = w.recv(["COMMAND_ACK"], 5, cond=lambda a: a.command == 176)
        else:
            fig["mode_command"] = "mode MISSION"
        check(ack.result == mavlink.MAV_RESULT_ACCEPTED, f"DO_SET_MODE MISSION: {ack.result}")
        hb = w.recv(["HEARTBEAT"], 3, cond=lambda h: mode_of(h) == (4, 4))
        check(armed(hb), "in AUTO.MISSION but disarmed: the mission did not start")
        reached, currents, path = [], [], 0.0
        prev = lp0
        last_seq = items[-1][0]
        deadline = time.time() + 60
        hb = None
        while time.time() < deadline:
            msg = w.recv(["MISSION_ITEM_REACHED", "MISSION_CURRENT", "LOCAL_POSITION_NED",
                          "HEARTBEAT"], 60)
            t = msg.get_type()
            if t == "MISSION_ITEM_REACHED" and msg.seq not in reached:
                reached.append(msg.seq)
                print(f"reached {msg.seq}", file=sys.stderr, flush=True)
            elif t == "MISSION_CURRENT" and (not currents or currents[-1] != msg.seq):
                currents.append(msg.seq)
            elif t == "LOCAL_POSITION_NED":
                path += math.dist((msg.x, msg.y, msg.z), (prev.x, prev.y, prev.z))
                prev = msg
            elif t == "HEARTBEAT":
                hb = msg
                if last_seq in reached and not armed(msg):
                    break
        fig["mission_to_disarmed_s"] = round(time.time() - t0, 2)
        fig["reached"] = reached
        fig["mission_current"] = currents
        fig["path_m"] = round(path, 2)
        fig["statustext"] = w.texts
        check(last_seq in reached, f"MISSION_ITEM_REACHED {reached}, last item {last_seq}")
        check(len(currents) >= 2, f"MISSION_CURRENT went through {currents}")
        check(hb is not None and not armed(hb), "not disarmed 60 s after the mission start")
        lp = w.recv(["LOCAL_POSITION_NED"], 3)
        fig["landed_ned"] = [round(lp.x, 3), round(lp.y, 3), round(lp.z, 3)]
        d = math.hypot(lp.x - goal_n, lp.y - goal_e)
        check(d < 0.05, f"landed {d:.3f} m from the goal")
        check(abs(lp.z - lp0.z) < 0.05, f"not on the floor: z {lp.z}")
        check(path > 8.0, f"flew only {path:.2f} m")
    finally:
        mp.stop()
    fig["problems"] = PROBLEMS
    print(json.dumps(fig))
    sys.stdout.flush()
    check(not PROBLEMS, f"{len(PROBLEMS)} interop expectation(s) failed: {PROBLEMS}")


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4]))
