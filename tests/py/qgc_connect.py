"""QGroundControl's initial connect, replayed with pymavlink against `quadpilot serve`.

The order, the targets and the timeouts are QGroundControl's own (InitialConnectStateMachine,
Vehicle::requestMessage, StandardModes, RequestMetaDataTypeStateMachine, ParameterManager,
PlanManager):

  HEARTBEAT (a GCS one every second; the vehicle's must be 1/1, PX4, a quadrotor)
  0  REQUEST_MESSAGE AUTOPILOT_VERSION (148)
  1  REQUEST_MESSAGE AVAILABLE_MODES (435), index 1, 2, ... until mode_index >= number_modes
  2  REQUEST_MESSAGE COMPONENT_METADATA (397), then COMPONENT_INFORMATION (395)
  3  PARAM_REQUEST_LIST (component ALL); missing indices re-read in batches of <= 10
  -  SYSTEM_TIME sent by the GCS, four times (twice by each of QGC's two "parameters ready")
  4-6 MISSION_REQUEST_LIST for mission, fence and rally, items, MISSION_ACK after each
  older builds: REQUEST_MESSAGE PROTOCOL_VERSION (300) (2021-05..2025-11) and
  COMMAND_LONG MAV_CMD_REQUEST_PROTOCOL_VERSION (519) to component ALL (2017..2021)

Each step's answer is checked as PX4 SITL gives it (src/gcs/connect.rs says where quadpilot
differs and why): COMMAND_ACK ACCEPTED with the requested message (PX4 sends the message first,
quadpilot the ACK first; QGC takes either, the message within 1 s of the ACK); DENIED at once
for what the vehicle does not have (component metadata: no MAVLink FTP). Every request must be
answered within QGroundControl's first-try timeout (3 s for a command: silence would cost QGC
3 s x 3 tries per request), every wait is bounded and ends on the evidence it waits for, and
every frame from the vehicle must be MAVLink 2 (QGC is MAVLink 2 only; older builds fall back to
MAVLink 1 when PROTOCOL_VERSION is not answered).

Beyond the replay: CURRENT_MODE on request; SYSTEM_TIME requested (host UTC, and time_boot_ms on
the same clock as the other messages' time_boot_ms), not streamed by default (PX4's GCS link
does not either), streamed at 1 Hz on SET_MESSAGE_INTERVAL.

Usage: qgc_connect.py URL
"""
import os
import struct
import sys
import time

# MAVLink 2 from the start, as QGroundControl.
os.environ["MAVLINK20"] = "1"

from gcs_common import TEXTS, Fail, SEND_LOCK, check, done, send_heartbeat
from pymavlink import mavutil
from pymavlink.generator.mavcrc import x25crc

# pymavlink's "common" lacks AVAILABLE_MODES and CURRENT_MODE (its "development" has them, a
# superset of common). None of its dialects has PROTOCOL_VERSION (300), COMPONENT_INFORMATION
# (395) or COMPONENT_METADATA (397): it hands those over as UNKNOWN_<id> with the raw frame,
# decoded here with the CRC_EXTRA of the vehicle's dialect (the `mavlink` crate's common.xml).
DIALECT = "development"
mavutil.set_dialect(DIALECT)
mavlink = mavutil.mavlink
MSG_PROTOCOL_VERSION, CRC_EXTRA_PROTOCOL_VERSION = 300, 217
MSG_COMPONENT_INFORMATION, MSG_COMPONENT_METADATA = 395, 397

# Vehicle::_mavCommandAckTimeoutMSecs: QGC's wait for a COMMAND_ACK, per try.
ACK_S = 3.0
# Vehicle::requestMessage: after ACCEPTED, how long QGC waits for the message itself.
MESSAGE_AFTER_ACK_S = 1.0
# ParameterManager: list re-sent after 5 s without any value (x4); missing indices re-read in
# batches of <= 10, 3 s per batch, <= 5 tries per index.
PARAM_LIST_S, PARAM_LIST_TRIES = 5.0, 4
PARAM_BATCH, PARAM_READ_S, PARAM_READ_TRIES = 10, 3.0, 5
# PlanManager: 1.5 s for MISSION_COUNT, 250 ms per item, <= 5 retries.
PLAN_COUNT_S, PLAN_ITEM_S, PLAN_RETRIES = 1.5, 0.25, 5

# PROTOCOL_VERSION.library_version_hash: the first 8 bytes of the commit the vehicle's MAVLink
# library (the `mavlink` crate 0.21.0) was published from (src/gcs/connect.rs).
LIBRARY_VERSION_HASH = bytes.fromhex("19795337a9c9634b")

V2_MAGIC = 0xFD
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
MISSION_TYPES = {
    mavlink.MAV_MISSION_TYPE_MISSION: "mission",
    mavlink.MAV_MISSION_TYPE_FENCE: "fence",
    mavlink.MAV_MISSION_TYPE_RALLY: "rally",
}


class RawMessage:
    """A message pymavlink cannot decode, from its raw MAVLink 2 frame."""

    def __init__(self, frame, msg_id, fields):
        self.frame = frame
        self.msg_id = msg_id
        self.__dict__.update(fields)

    def get_type(self):
        return {MSG_PROTOCOL_VERSION: "PROTOCOL_VERSION"}.get(self.msg_id, f"UNKNOWN_{self.msg_id}")

    def get_msgbuf(self):
        return self.frame

    def get_srcSystem(self):
        return self.frame[5]


def raw(msg):
    """UNKNOWN_<id> as a RawMessage: PROTOCOL_VERSION decoded and its CRC checked."""
    frame = bytes(msg.data)
    check(frame[0] == V2_MAGIC, f"{msg.get_type()} not in a MAVLink 2 frame: {frame.hex()}")
    n = frame[1]
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    payload = frame[10:10 + n]
    fields = {}
    if msg_id == MSG_PROTOCOL_VERSION:
        crc = x25crc(frame[1:10 + n])
        crc.accumulate(bytes([CRC_EXTRA_PROTOCOL_VERSION]))
        check(struct.unpack("<H", frame[10 + n:12 + n])[0] == crc.crc,
              f"PROTOCOL_VERSION with a bad CRC: {frame.hex()}")
        # MAVLink 2 trims trailing zero bytes of the payload.
        v, lo, hi, spec, lib = struct.unpack("<HHH8s8s", payload.ljust(22, b"\0"))
        fields = dict(version=v, min_version=lo, max_version=hi, spec_version_hash=spec,
                      library_version_hash=lib)
    return RawMessage(frame, msg_id, fields)


def connect(url, timeout=15):
    """gcs_common.connect, in the development dialect: a GCS HEARTBEAT every second until the
    vehicle's (1/1, PX4, quadrotor: what QGC needs to create a Vehicle)."""
    m = mavutil.mavlink_connection(url, source_system=255, source_component=190,
                                   dialect=DIALECT)
    t0 = time.time()
    hb = None
    while hb is None and time.time() - t0 < timeout:
        send_heartbeat(m)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        if hb is not None and hb.get_srcSystem() != 1:
            hb = None
    check(hb is not None, f"no HEARTBEAT on {url} within {timeout} s")
    check(hb.get_srcComponent() == 1, f"heartbeat from component {hb.get_srcComponent()}")
    check(hb.autopilot == mavlink.MAV_AUTOPILOT_PX4, f"autopilot {hb.autopilot}")
    check(hb.type == mavlink.MAV_TYPE_QUADROTOR, f"type {hb.type}")
    check(hb.get_msgbuf()[0] == V2_MAGIC, "HEARTBEAT not MAVLink 2")
    return m, round(time.time() - t0, 3)


def result_name(r):
    e = mavlink.enums["MAV_RESULT"].get(r)
    return e.name if e else str(r)


class Vehicle:
    """The vehicle's side of the link as QGC's Vehicle sees it: every message from system 1,
    with a GCS HEARTBEAT every second and the checks that hold for all traffic."""

    def __init__(self, m):
        self.m = m
        self.last_hb = 0.0
        self.frames = 0
        self.v1_frames = []
        self.stray_acks = []
        self.mission_errors = []
        self.system_times = []  # (arrival, msg), every SYSTEM_TIME seen
        self.boot_ms = []  # (arrival, time_boot_ms) of ATTITUDE, in order
        self.answers = {}  # step -> seconds to its answer
        self.types = {}  # message type -> how many came
        self.order = {}  # step -> "message first" / "ack first"

    def next(self, deadline, what):
        """The next message from the vehicle, or Fail once `deadline` passes."""
        while True:
            now = time.time()
            if now >= deadline:
                raise Fail(f"no answer to {what} within {deadline - self.started:.2f} s")
            if now - self.last_hb >= 1.0:
                send_heartbeat(self.m)
                self.last_hb = now
            msg = self.m.recv_match(blocking=True, timeout=min(0.1, deadline - now))
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_type().startswith("UNKNOWN_"):
                msg = raw(msg)
            if msg.get_srcSystem() != 1:
                continue
            self.frames += 1
            self.types[msg.get_type()] = self.types.get(msg.get_type(), 0) + 1
            buf = msg.get_msgbuf()
            if buf and buf[0] != V2_MAGIC:
                self.v1_frames.append(msg.get_type())
            t = msg.get_type()
            if t == "STATUSTEXT":
                TEXTS.append(msg.text)
            elif t == "SYSTEM_TIME":
                self.system_times.append((time.time(), msg))
            elif t == "ATTITUDE":
                self.boot_ms.append((time.time(), msg.time_boot_ms))
            elif t == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
                self.mission_errors.append((msg.mission_type, msg.type))
            return msg

    def wait(self, what, cond, timeout):
        """The first message satisfying `cond` within `timeout` s."""
        self.started = time.time()
        deadline = self.started + timeout
        while True:
            msg = self.next(deadline, what)
            if cond(msg):
                return msg

    def command(self, what, cmd, params=(), want=None, match=None, result=ACCEPTED, comp=1):
        """COMMAND_LONG `cmd` as Vehicle::requestMessage sends it; its COMMAND_ACK within
        ACK_S, checked against `result`. With `want` (a message type) and ACCEPTED, that
        message must come before the ACK (PX4's order) or within MESSAGE_AFTER_ACK_S after it
        (QGC's tolerance). Returns (message, ack)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.started = t0 = time.time()
        with SEND_LOCK:
            self.m.mav.command_long_send(1, comp, cmd, 0, *p)
        got, ack, after_ack = None, None, False
        deadline = t0 + ACK_S
        while True:
            msg = self.next(deadline, what)
            t = msg.get_type()
            if want and t == want and got is None and (match is None or match(msg)):
                got = msg
                after_ack = ack is not None
            elif t == "COMMAND_ACK" and msg.target_system == 255 and msg.target_component == 190:
                if msg.command == cmd and ack is None:
                    ack = msg
                    if msg.result != ACCEPTED or not want or got is not None:
                        break
                    deadline = time.time() + MESSAGE_AFTER_ACK_S
                else:
                    self.stray_acks.append((what, msg.command, msg.result))
            if ack is not None and got is not None:
                break
        self.answers[what] = round(time.time() - t0, 4)
        check(ack.result == result,
              f"{what}: {result_name(ack.result)}, expected {result_name(result)}")
        if want and result == ACCEPTED:
            self.order[what] = "ack first" if after_ack else "message first"
        if want and result != ACCEPTED:
            check(got is None, f"{what}: {want} sent although {result_name(ack.result)}")
        return got, ack


def autopilot_version(v, fig):
    av, _ = v.command("AUTOPILOT_VERSION", mavlink.MAV_CMD_REQUEST_MESSAGE,
                      [mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION], want="AUTOPILOT_VERSION")
    caps = av.capabilities
    # MAVLINK2: QGC keeps MAVLink 2; MISSION_INT: it plans in MISSION_ITEM_INT.
    # MISSION_FENCE: the vehicle stores geofences (QGC shows its fence editor and uploads them).
    # MISSION_RALLY: it stores rally points (QGC shows its rally editor).
    for bit in ["MAVLINK2", "MISSION_INT", "MISSION_FLOAT", "COMMAND_INT", "MISSION_FENCE",
                "MISSION_RALLY", "PARAM_ENCODE_BYTEWISE", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"]:
        check(caps & getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + bit),
              f"capability {bit} missing ({caps:#x})")
    # No MAVLink FTP (QGC would fetch component metadata over it).
    for bit in ["FTP", "FLIGHT_TERMINATION"]:
        check(not caps & getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + bit),
              f"capability {bit} advertised ({caps:#x})")
    # QGC reads the version as major.minor.patch.type, one byte each.
    v = av.flight_sw_version
    check(v != 0 and v & 0xFF == 255, f"flight_sw_version {v:#x} (type byte not 255 = release)")
    fig["capabilities"] = hex(caps)
    fig["flight_sw_version"] = f"{v >> 24}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"


def standard_modes(v, fig):
    """StandardModes::request: index 1, then mode_index + 1 until mode_index >= number_modes."""
    modes, index = [], 1
    while True:
        check(index <= 32, "AVAILABLE_MODES never ends")
        m, _ = v.command(f"AVAILABLE_MODES {index}", mavlink.MAV_CMD_REQUEST_MESSAGE,
                         [mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, index], want="AVAILABLE_MODES",
                         match=lambda msg, i=index: msg.mode_index == i)
        check(m.number_modes >= 1, f"number_modes {m.number_modes}")
        modes.append(m)
        if m.mode_index >= m.number_modes:
            break
        index += 1
    # As PX4 lists them: its nav_state order, a name only for non-standard modes (QGC names
    # standard ones itself), ADVANCED set (mode_util::isAdvanced), all user-selectable.
    want = [
        ("", (4, 4), mavlink.MAV_STANDARD_MODE_MISSION),
        ("Hold", (4, 3), mavlink.MAV_STANDARD_MODE_NON_STANDARD),
        ("", (4, 5), mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY),
        ("Offboard", (6, 0), mavlink.MAV_STANDARD_MODE_NON_STANDARD),
        ("", (4, 2), mavlink.MAV_STANDARD_MODE_TAKEOFF),
        ("", (4, 6), mavlink.MAV_STANDARD_MODE_LAND),
    ]
    got = [(m.mode_name, ((m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF),
            m.standard_mode) for m in modes]
    check(got == want, f"modes {got}, expected {want}")
    for m in modes:
        check(m.number_modes == len(want), f"number_modes {m.number_modes}")
        check(m.properties == mavlink.MAV_MODE_PROPERTY_ADVANCED,
              f"{m.mode_name or m.standard_mode}: properties {m.properties}")
    # Past the last index: refused at once (PX4: DENIED), no message.
    v.command("AVAILABLE_MODES past the end", mavlink.MAV_CMD_REQUEST_MESSAGE,
              [mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, len(modes) + 1], want="AVAILABLE_MODES",
              result=DENIED)
    fig["modes"] = [m.mode_name or f"standard {m.standard_mode}" for m in modes]
    return modes


def component_metadata(v):
    """RequestMetaDataTypeStateMachine: COMPONENT_METADATA, then the deprecated
    COMPONENT_INFORMATION. No MAVLink FTP here: DENIED at once, and QGC uses its bundled PX4
    metadata."""
    v.command("COMPONENT_METADATA", mavlink.MAV_CMD_REQUEST_MESSAGE,
              [MSG_COMPONENT_METADATA], want=f"UNKNOWN_{MSG_COMPONENT_METADATA}", result=DENIED)
    v.command("COMPONENT_INFORMATION", mavlink.MAV_CMD_REQUEST_MESSAGE,
              [MSG_COMPONENT_INFORMATION], want=f"UNKNOWN_{MSG_COMPONENT_INFORMATION}",
              result=DENIED)


def parameters(v, fig):
    """ParameterManager::refreshAllParameters and its missing-index re-reads."""
    values, count, first = {}, None, None
    t0 = time.time()

    def take(msg):
        nonlocal count
        if msg.get_type() != "PARAM_VALUE":
            return False
        check(count is None or msg.param_count == count,
              f"param_count {msg.param_count} after {count}")
        count = msg.param_count
        check(0 <= msg.param_index < count, f"param_index {msg.param_index} of {count}")
        values[msg.param_index] = msg.param_id
        return True

    for tries in range(1, PARAM_LIST_TRIES + 1):
        with SEND_LOCK:
            v.m.mav.param_request_list_send(1, mavlink.MAV_COMP_ID_ALL)
        try:
            first = v.wait("PARAM_REQUEST_LIST", take, PARAM_LIST_S)
            break
        except Fail:
            continue
    check(first is not None, f"no PARAM_VALUE after {PARAM_LIST_TRIES} PARAM_REQUEST_LISTs")
    fig["param_list_tries"] = tries
    v.answers["PARAM_REQUEST_LIST"] = round(time.time() - t0, 4)
    # The rest of the list, then what is missing, by index.
    rereads = 0
    tries_left = {}
    while len(values) < count:
        try:
            v.wait("the rest of the parameters", take, PARAM_READ_S)
            continue
        except Fail:
            pass
        missing = [i for i in range(count) if i not in values][:PARAM_BATCH]
        for i in missing:
            tries_left[i] = tries_left.get(i, PARAM_READ_TRIES) - 1
            check(tries_left[i] >= 0, f"parameter {i} never answered")
            with SEND_LOCK:
                v.m.mav.param_request_read_send(1, 1, b"", i)
            rereads += 1
    check(len(set(values.values())) == count, "duplicate parameter names")
    fig["params"] = count
    fig["param_rereads"] = rereads
    fig["params_s"] = round(time.time() - t0, 3)


def send_system_time(v, n=4):
    """Vehicle::_sendQGCTimeToVehicle: host UTC, time_boot_ms 0."""
    for _ in range(n):
        with SEND_LOCK:
            v.m.mav.system_time_send(int(time.time() * 1e6), 0)


def download_plan(v, mission_type, fig):
    """PlanManager::loadFromVehicle for one plan type."""
    name = MISSION_TYPES[mission_type]
    t0 = time.time()
    count = None
    for _ in range(PLAN_RETRIES + 1):
        with SEND_LOCK:
            v.m.mav.mission_request_list_send(1, 1, mission_type)
        try:
            count = v.wait(f"{name} MISSION_REQUEST_LIST",
                           lambda msg: (msg.get_type() == "MISSION_COUNT"
                                        and msg.mission_type == mission_type)
                           or (msg.get_type() == "MISSION_ACK"
                               and msg.mission_type == mission_type),
                           PLAN_COUNT_S)
            break
        except Fail:
            continue
    check(count is not None, f"{name}: no MISSION_COUNT after {PLAN_RETRIES + 1} requests")
    if count.get_type() != "MISSION_COUNT":
        raise Fail(f"{name}: MISSION_ACK {count.type} for the list")
    check(count.target_system == 255 and count.target_component == 190,
          f"{name}: MISSION_COUNT to {count.target_system}/{count.target_component}")
    retries = 0
    for seq in range(count.count):
        item = None
        for _ in range(PLAN_RETRIES + 1):
            with SEND_LOCK:
                v.m.mav.mission_request_int_send(1, 1, seq, mission_type)
            try:
                item = v.wait(f"{name} item {seq}",
                              lambda msg: msg.get_type() == "MISSION_ITEM_INT"
                              and msg.seq == seq and msg.mission_type == mission_type,
                              PLAN_ITEM_S)
                break
            except Fail:
                retries += 1
        check(item is not None, f"{name}: item {seq} never came")
    with SEND_LOCK:
        v.m.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type)
    fig[f"{name}_items"] = count.count
    fig[f"{name}_retries"] = retries
    v.answers[f"{name} download"] = round(time.time() - t0, 4)


def system_time(v, fig):
    """Requested: host UTC within the request's round trip, time_boot_ms on the clock of
    ATTITUDE's. Not streamed by default (PX4's normal GCS link); 1 Hz on request, on the
    wall clock (serve runs --speedup 4: Δtime_boot_ms must follow Δtime_unix_usec)."""
    before = v.boot_ms[-1][1] if v.boot_ms else 0
    t0 = time.time()
    st, _ = v.command("SYSTEM_TIME", mavlink.MAV_CMD_REQUEST_MESSAGE,
                      [mavlink.MAVLINK_MSG_ID_SYSTEM_TIME], want="SYSTEM_TIME")
    t1 = time.time()
    check(t0 - 0.01 <= st.time_unix_usec * 1e-6 <= t1 + 0.01,
          f"SYSTEM_TIME {st.time_unix_usec} outside the request's [{t0}, {t1}]")
    check(st.time_boot_ms >= before,
          f"SYSTEM_TIME time_boot_ms {st.time_boot_ms} before ATTITUDE's {before}")
    after = v.wait("an ATTITUDE after SYSTEM_TIME", lambda m: m.get_type() == "ATTITUDE", 3.0)
    check(after.time_boot_ms >= st.time_boot_ms,
          f"ATTITUDE time_boot_ms {after.time_boot_ms} before SYSTEM_TIME's {st.time_boot_ms}")
    fig["system_time_boot_ms"] = [before, st.time_boot_ms, after.time_boot_ms]
    unsolicited = [m for _, m in v.system_times if m is not st]
    check(not unsolicited, f"{len(unsolicited)} SYSTEM_TIME streamed without being asked for")
    # Its interval reads "off"; 1 Hz on request.
    mi, _ = v.command("GET_MESSAGE_INTERVAL SYSTEM_TIME", mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                      [mavlink.MAVLINK_MSG_ID_SYSTEM_TIME], want="MESSAGE_INTERVAL")
    check(mi.interval_us == -1, f"SYSTEM_TIME interval {mi.interval_us} by default, expected -1")
    n0 = len(v.system_times)
    v.command("SET_MESSAGE_INTERVAL SYSTEM_TIME 1 Hz", mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
              [mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6])
    while len(v.system_times) < n0 + 4:
        v.wait("SYSTEM_TIME at 1 Hz", lambda m: m.get_type() == "SYSTEM_TIME", 3.0)
    stream = [m for _, m in v.system_times[n0:]]
    d_boot = [b.time_boot_ms - a.time_boot_ms for a, b in zip(stream, stream[1:])]
    d_unix = [(b.time_unix_usec - a.time_unix_usec) / 1000 for a, b in zip(stream, stream[1:])]
    # The schedule never sends early (a loaded machine only sends late): the shortest period
    # is the scheduled one, give or take the 10 ms tick.
    check(980 <= min(d_boot) <= 1300, f"SYSTEM_TIME every {d_boot} ms of time_boot_ms")
    # One clock: boot time and UTC advance together (simulated time would run 4x).
    for db, du in zip(d_boot, d_unix):
        check(abs(db - du) <= 20, f"time_boot_ms advanced {db} ms while UTC advanced {du} ms")
    fig["system_time_period_ms"] = d_boot
    v.command("SET_MESSAGE_INTERVAL SYSTEM_TIME default", mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
              [mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 0])
    mi, _ = v.command("GET_MESSAGE_INTERVAL SYSTEM_TIME again",
                      mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                      [mavlink.MAVLINK_MSG_ID_SYSTEM_TIME], want="MESSAGE_INTERVAL")
    check(mi.interval_us == -1, f"SYSTEM_TIME default interval {mi.interval_us}, expected off")


def protocol_version(v, fig):
    """Older QGroundControl: REQUEST_MESSAGE(PROTOCOL_VERSION) (2021-05..2025-11), and
    MAV_CMD_REQUEST_PROTOCOL_VERSION to component ALL with REQUEST_AUTOPILOT_CAPABILITIES
    (2017..2021). A non-ACCEPTED or missing answer made them send MAVLink 1."""
    answers = []
    pv, _ = v.command("PROTOCOL_VERSION (REQUEST_MESSAGE 300)", mavlink.MAV_CMD_REQUEST_MESSAGE,
                      [MSG_PROTOCOL_VERSION], want="PROTOCOL_VERSION")
    answers.append(pv)
    pv, _ = v.command("PROTOCOL_VERSION (MAV_CMD 519)", mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION,
                      [1], want="PROTOCOL_VERSION", comp=mavlink.MAV_COMP_ID_ALL)
    answers.append(pv)
    v.command("AUTOPILOT_VERSION (MAV_CMD 520)", mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
              [1], want="AUTOPILOT_VERSION", comp=mavlink.MAV_COMP_ID_ALL)
    for pv in answers:
        # PX4's Mavlink::send_protocol_version: speaking 2.0, 1.0 to 2.0, no spec hash.
        check((pv.version, pv.min_version, pv.max_version) == (200, 100, 200),
              f"PROTOCOL_VERSION {pv.version} {pv.min_version}..{pv.max_version}")
        check(pv.spec_version_hash == bytes(8), f"spec hash {pv.spec_version_hash.hex()}")
        check(pv.library_version_hash == LIBRARY_VERSION_HASH,
              f"library hash {pv.library_version_hash.hex()}")
        check(pv.get_msgbuf()[0] == V2_MAGIC, "PROTOCOL_VERSION not in a MAVLink 2 frame")
    # QGC-old keeps MAVLink 2 when max_version >= 200; the vehicle keeps talking it.
    hb = v.wait("a HEARTBEAT after PROTOCOL_VERSION", lambda m: m.get_type() == "HEARTBEAT", 3.0)
    check(hb.get_msgbuf()[0] == V2_MAGIC, "HEARTBEAT after PROTOCOL_VERSION not MAVLink 2")
    fig["protocol_version"] = [answers[0].version, answers[0].min_version,
                               answers[0].max_version]
    fig["library_version_hash"] = answers[0].library_version_hash.hex()


def current_mode(v, modes, fig):
    """CURRENT_MODE on request: the HEARTBEAT's mode, with its standard mode."""
    hb = v.wait("a HEARTBEAT", lambda m: m.get_type() == "HEARTBEAT", 3.0)
    cm, _ = v.command("CURRENT_MODE", mavlink.MAV_CMD_REQUEST_MESSAGE,
                      [mavlink.MAVLINK_MSG_ID_CURRENT_MODE], want="CURRENT_MODE")
    check(cm.custom_mode == hb.custom_mode == cm.intended_custom_mode,
          f"CURRENT_MODE {cm.custom_mode:#x} / {cm.intended_custom_mode:#x}, "
          f"HEARTBEAT {hb.custom_mode:#x}")
    listed = [m for m in modes if m.custom_mode == cm.custom_mode]
    check(len(listed) == 1 and listed[0].standard_mode == cm.standard_mode,
          f"CURRENT_MODE {cm.custom_mode:#x} standard {cm.standard_mode}: not as listed")
    fig["current_mode"] = hex(cm.custom_mode)


def main(url):
    fig = {}
    t0 = time.time()
    m, fig["heartbeat_s"] = connect(url)
    v = Vehicle(m)
    autopilot_version(v, fig)
    modes = standard_modes(v, fig)
    component_metadata(v)
    parameters(v, fig)
    send_system_time(v)
    for mission_type in MISSION_TYPES:
        download_plan(v, mission_type, fig)
    fig["connect_s"] = round(time.time() - t0, 3)
    protocol_version(v, fig)
    current_mode(v, modes, fig)
    system_time(v, fig)

    check(not v.v1_frames, f"MAVLink 1 frames from the vehicle: {v.v1_frames[:10]}")
    check(not v.stray_acks, f"COMMAND_ACKs nobody waited for: {v.stray_acks}")
    check(not v.mission_errors, f"error MISSION_ACKs: {v.mission_errors}")
    # Nothing was sent for a refused request.
    for t in [f"UNKNOWN_{MSG_COMPONENT_METADATA}", f"UNKNOWN_{MSG_COMPONENT_INFORMATION}"]:
        check(t not in v.types, f"{v.types.get(t)} {t} although refused")
    check(v.types.get("AVAILABLE_MODES") == len(modes),
          f"{v.types.get('AVAILABLE_MODES')} AVAILABLE_MODES for {len(modes)} requests")
    fig["order"] = sorted(set(v.order.values()))
    slowest = max(v.answers.items(), key=lambda kv: kv[1])
    fig["slowest_answer"] = list(slowest)
    fig["answers"] = len(v.answers)
    fig["frames"] = v.frames
    fig["texts"] = TEXTS[-5:]
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1])
