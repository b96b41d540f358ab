#!/usr/bin/env python3
"""Read a flight's .tlog with pymavlink, a MAVLink stack that shares nothing
with ours, and summarise what it decoded, so a test can check that the
daemon's log is a standard tlog that other tools (MAVExplorer, QGC replay,
pymavlink scripts) can read.

Usage: read_tlog.py PATH

Prints one JSON line: message count, BAD_DATA frames and CRC/parse errors,
HEARTBEAT senders (system, component, MAV_TYPE, autopilot), MISSION_ITEM_INT
uploads by sender, MISSION_ITEM_REACHED sequence numbers, first/last
timestamps (Unix seconds) and how many timestamps went backwards.
Exit 0 when the file was read to the end, 1 when it could not be opened,
3 when pymavlink is missing.
"""

import json
import os
import sys

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

try:
    from pymavlink import mavutil
except ImportError:
    print(json.dumps({"ok": False, "error": "pymavlink is not installed: run `python3 -m pip install pymavlink`"}))
    sys.exit(3)


def main():
    if len(sys.argv) != 2:
        print(json.dumps({"ok": False, "error": "usage: read_tlog.py PATH"}))
        return 1
    path = sys.argv[1]
    try:
        conn = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    except Exception as e:  # pymavlink raises plain exceptions for unreadable files
        print(json.dumps({"ok": False, "error": f"cannot open {path}: {e}"}))
        return 1

    messages = 0
    bad_data = 0
    by_type = {}
    heartbeats = {}
    mission_items = {}
    reached = []
    first_ts = None
    last_ts = None
    backwards = 0
    while True:
        msg = conn.recv_msg()
        if msg is None:
            break
        kind = msg.get_type()
        if kind == "BAD_DATA":
            bad_data += 1
            continue
        messages += 1
        by_type[kind] = by_type.get(kind, 0) + 1
        ts = getattr(msg, "_timestamp", None)
        if ts is not None:
            if last_ts is not None and ts < last_ts:
                backwards += 1
            first_ts = ts if first_ts is None else first_ts
            last_ts = ts
        sender = f"{msg.get_srcSystem()}:{msg.get_srcComponent()}"
        if kind == "HEARTBEAT":
            key = f"{sender}:{msg.type}:{msg.autopilot}"
            heartbeats[key] = heartbeats.get(key, 0) + 1
        elif kind == "MISSION_ITEM_INT":
            mission_items[sender] = mission_items.get(sender, 0) + 1
        elif kind == "MISSION_ITEM_REACHED":
            reached.append(msg.seq)

    errors = getattr(conn.mav, "total_receive_errors", 0)
    print(json.dumps({
        "ok": True,
        "messages": messages,
        "bad_data": bad_data,
        "receive_errors": errors,
        "by_type": by_type,
        "heartbeats": [
            {"system": int(k.split(":")[0]), "component": int(k.split(":")[1]),
             "mav_type": int(k.split(":")[2]), "autopilot": int(k.split(":")[3]), "count": n}
            for k, n in sorted(heartbeats.items())
        ],
        "mission_item_int": mission_items,
        "mission_item_reached": reached,
        "first_ts": first_ts,
        "last_ts": last_ts,
        "timestamps_backwards": backwards,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
