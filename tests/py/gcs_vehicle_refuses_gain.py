"""pymavlink against `quadpilot serve` whose idea of the vehicle is wrong (it believes the
CrazyFlie's 60 ms motor lag; the external `quadpilot sitl` it flies has slower motors): an
onboard attitude gain that the autopilot's own stability check passes, the vehicle's (on its
real motor lag) refuses. The GCS must end up with the vehicle's word: the set answered at once
with the new value (the autopilot's check passed), then a STATUSTEXT "vehicle refused NAME =
VALUE (kept OLD)", a PARAM_VALUE with the old value, and the old value on every read after.
Usage: gcs_vehicle_refuses_gain.py URL NAME VALUE"""
import sys
import time

import gcs_common
from gcs_common import check, connect, done, mavlink, recv


def read(m, name):
    m.mav.param_request_read_send(1, 1, name.encode(), -1)
    return recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == name).param_value


def main(url, name, value):
    fig = {}
    m, _ = connect(url)
    old = read(m, name)
    fig["old"] = old
    check(abs(old - value) > 1e-3 * abs(old), f"{name} is already {old}")
    del gcs_common.TEXTS[:]
    t0 = time.time()
    m.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    first = recv(m, ["PARAM_VALUE"], 3, cond=lambda p: p.param_id == name)
    fig["first_answer"] = first.param_value
    check(abs(first.param_value - value) <= 1e-6 * abs(value),
          f"the autopilot itself answered {first.param_value} to {name} = {value}: its own check "
          f"refused it, so the vehicle was never asked (the test's premise is broken)")
    # Then the vehicle's answer, forwarded: the refusal said, and the old value again.
    said = back = None
    deadline = time.time() + 15
    while not (said and back is not None):
        check(time.time() < deadline, f"within 15 s: refusal text {said!r}, old value {back}; "
                                      f"texts {gcs_common.TEXTS}")
        msg = recv(m, ["PARAM_VALUE", "STATUSTEXT"], max(0.1, deadline - time.time()))
        if msg.get_type() == "STATUSTEXT":
            if f"vehicle refused {name}" in msg.text:
                said = msg.text
        elif msg.param_id == name and abs(msg.param_value - old) <= 1e-6 * abs(old):
            back = msg.param_value
    fig["refusal_s"] = round(time.time() - t0, 2)
    fig["refusal_text"] = said
    check("kept" in said, f"the refusal does not say what was kept: {said!r}")
    got = read(m, name)
    fig["read_back"] = got
    check(abs(got - old) <= 1e-6 * abs(old), f"{name} reads {got} after the vehicle refused "
                                             f"{value}; the vehicle kept {old}")
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]))
