"""Read a flight.mcap with the Python `mcap` reader (run by tests/view.rs): print one JSON object
with, per topic, the schema name, message encoding, message count, first and last log time and
whether the log times never go back, plus the file's metadata and the last telemetry message.

Usage: mcap_read.py FILE"""
import json
import sys

from mcap.reader import make_reader


def main(path):
    topics, last_state = {}, None
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        f.seek(0)
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            t = topics.setdefault(channel.topic, {
                "schema": schema.name if schema else None,
                "encoding": channel.message_encoding,
                "count": 0, "first_ns": message.log_time, "last_ns": message.log_time,
                "monotonic": True})
            t["count"] += 1
            if message.log_time < t["last_ns"]:
                t["monotonic"] = False
            t["last_ns"] = message.log_time
            if channel.topic.endswith("/state"):
                last_state = json.loads(message.data)
    print(json.dumps({"topics": topics, "metadata": meta, "last_state": last_state}))


if __name__ == "__main__":
    main(sys.argv[1])
