"""Connect, send one COMMAND_LONG (REQUEST_MESSAGE AUTOPILOT_VERSION), get its ACK: traffic
for the GCS tlog test.  Usage: gcs_tlog_client.py URL"""
import sys

from gcs_common import command, connect, done, mavlink


def main(url):
    m, dt = connect(url)
    command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, [148])
    done({"connect_s": dt})


if __name__ == "__main__":
    main(sys.argv[1])
