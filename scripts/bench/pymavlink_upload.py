#!/usr/bin/env python3
"""Upload N waypoints (plus ArduPilot's home at seq 0) with pymavlink, print one JSON line per run.

The textbook client loop: MISSION_COUNT, answer each MISSION_REQUEST(_INT) with
MISSION_ITEM_INT, stop at MISSION_ACK. Timed from COUNT sent to ACK received.
Usage: pymavlink_upload.py CONNECT SIZES RUNS [TIMEOUT_S]   (SIZES: e.g. 10,100,500)
"""
import json
import sys
import time

from pymavlink import mavutil


def items(n, home):
    lat0, lon0 = home
    out = [(lat0, lon0, 584.0, mavutil.mavlink.MAV_FRAME_GLOBAL_INT)]
    for i in range(n):
        row, col = divmod(i, 25)
        out.append((lat0 + row * 4e-5, lon0 + col * 4e-5, 30.0,
                    mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
    return out


def upload(m, wire, timeout_s=60.0):
    ts, tc = m.target_system, m.target_component
    t0 = time.monotonic()
    m.mav.mission_count_send(ts, tc, len(wire), 0)
    while True:
        left = timeout_s - (time.monotonic() - t0)
        if left <= 0:
            raise RuntimeError("upload timed out")
        msg = m.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                           blocking=True, timeout=left)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            if msg.mission_type != 0:
                continue
            if msg.type != 0:
                raise RuntimeError("MISSION_ACK %d" % msg.type)
            return (time.monotonic() - t0) * 1e3
        seq = msg.seq
        lat, lon, alt, frame = wire[seq]
        m.mav.mission_item_int_send(ts, tc, seq, frame, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT,
                                    0, 1, 0, 0.0, 0, 0, int(round(lat * 1e7)),
                                    int(round(lon * 1e7)), alt, 0)


def main():
    conn, sizes, runs = sys.argv[1], [int(x) for x in sys.argv[2].split(",")], int(sys.argv[3])
    timeout_s = float(sys.argv[4]) if len(sys.argv) > 4 else 60.0
    m = mavutil.mavlink_connection(conn, source_system=245, source_component=190)
    if m.wait_heartbeat(timeout=30) is None:
        sys.exit("pymavlink: no heartbeat on %s in 30 s" % conn)
    time.sleep(2.0)
    for n in sizes:
        wire = items(n, (-35.363261, 149.165230))
        for _ in range(runs):
            t0 = time.monotonic()
            out = {"client": "pymavlink", "items": n}
            try:
                out["ms"] = round(upload(m, wire, timeout_s), 2)
            except RuntimeError as e:
                out["ms"] = round((time.monotonic() - t0) * 1e3, 2)
                out["error"] = str(e)
            print(json.dumps(out), flush=True)
            time.sleep(0.3)


if __name__ == "__main__":
    main()
