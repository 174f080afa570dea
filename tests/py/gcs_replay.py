"""pymavlink against `quadpilot serve --signing-key`: a signed ARM is obeyed; the very same
bytes sent again later (a replay: an attacker who recorded the link) are refused — no arm, a
STATUSTEXT "refused replayed COMMAND_LONG …" — while the key holder's fresh commands still
work. The serve's own count of replayed frames is checked by the caller (tests/serve_flows.rs)
in what it prints when it stops.   Usage: gcs_replay.py URL KEYHEX"""
import os
import sys

os.environ["MAVLINK20"] = "1"   # before pymavlink picks its parser: signing needs MAVLink 2

import gcs_common  # noqa: E402
from gcs_common import armed, check, command, done, mavlink, recv  # noqa: E402
from gcs_signing import client, wait_hb  # noqa: E402


def main(url, keyhex):
    fig = {}
    m = client(url, bytes.fromhex(keyhex), sysid=250)
    wait_hb(m)
    # A signed ARM, its bytes kept: what a recorder of the link would have.
    arm = m.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                    1, 0, 0, 0, 0, 0, 0)
    recorded = arm.pack(m.mav)
    check(len(recorded) > 13 and recorded[2] & 0x01, "the ARM frame is not signed")
    m.write(recorded)
    m.mav.seq = (m.mav.seq + 1) % 256
    ack = recv(m, ["COMMAND_ACK"], 5, cond=lambda a: a.command == 400)
    check(ack.result == mavlink.MAV_RESULT_ACCEPTED, f"the signed ARM: result {ack.result}")
    recv(m, ["HEARTBEAT"], 3, cond=armed)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    recv(m, ["HEARTBEAT"], 3, cond=lambda h: not armed(h))

    # The replay: same bytes, same (now old) signing timestamp.
    del gcs_common.TEXTS[:]
    m.write(recorded)
    said = recv(m, ["STATUSTEXT"], 5, cond=lambda t: "refused replayed COMMAND_LONG" in t.text)
    fig["refusal_text"] = said.text
    hb = recv(m, ["HEARTBEAT"], 3)
    check(not armed(hb), "the replayed ARM armed the vehicle")
    # The key holder is still obeyed (the replay did not lock anyone out).
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    recv(m, ["HEARTBEAT"], 3, cond=armed)
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    recv(m, ["HEARTBEAT"], 3, cond=lambda h: not armed(h))
    done(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
