#!/usr/bin/env python3
"""Mission round trip against a vehicle with pymavlink, a MAVLink stack that
shares nothing with ours: upload seq 0 (home) + waypoints with the standard
protocol, download them back, compare every item, and check that seq 0 comes
back as the vehicle's real home (HOME_POSITION), not the placeholder we sent.

Usage: pymavlink_mission.py CONNECTION [--timeout-s 20]
  CONNECTION is a pymavlink address: udpout:127.0.0.1:PORT when the vehicle
  listens (it stays silent until we talk), udpin:0.0.0.0:PORT when it sends.

Prints one JSON line; exit 0 on success, 1 on a mismatch or protocol error,
2 on a timeout, 3 when pymavlink is missing.
"""

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

try:
    from pymavlink import mavutil
except ImportError:
    print(json.dumps({"ok": False, "error": "pymavlink is not installed: run `python3 -m pip install pymavlink`"}))
    sys.exit(3)

# CMAC, metres → degrees at this latitude are close enough for test geometry.
HOME_LAT_DEG = -35.363261
HOME_LON_DEG = 149.165230
PER_MESSAGE_TIMEOUT_S = 1.5
# ArduPilot keeps altitudes in whole centimetres (truncated): 18.125 m comes back as 18.12 m.
ALT_TOLERANCE_M = 0.0101


class Failure(Exception):
    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


class Deadline:
    def __init__(self, total_s):
        self.end = time.monotonic() + total_s

    def left_s(self):
        return self.end - time.monotonic()


def recv(conn, deadline, types, what, timeout_s=PER_MESSAGE_TIMEOUT_S, accept=None):
    """The next message of `types` passing `accept`, or None after timeout_s; Failure when the deadline is gone."""
    stop = time.monotonic() + min(timeout_s, max(deadline.left_s(), 0.0))
    while True:
        if deadline.left_s() <= 0:
            raise Failure(2, f"overall deadline passed waiting for {what}")
        left = stop - time.monotonic()
        if left <= 0:
            return None
        msg = conn.recv_match(type=types, blocking=True, timeout=left)
        if msg is None:
            continue
        if accept is None or accept(msg):
            return msg


def mission_items(target_sys, target_comp):
    mav = mavutil.mavlink
    home = dict(seq=0, frame=mav.MAV_FRAME_GLOBAL, command=mav.MAV_CMD_NAV_WAYPOINT,
                # A deliberately wrong home: the vehicle keeps its own.
                x=int((HOME_LAT_DEG + 0.05) * 1e7), y=int((HOME_LON_DEG + 0.05) * 1e7), z=0.0)
    offsets = [(0.0009, 0.0, 20.0), (0.0009, 0.0011, 25.5), (0.0, 0.0011, 30.25), (-0.0004, 0.0005, 18.125)]
    items = [home]
    for i, (dlat, dlon, alt) in enumerate(offsets, start=1):
        items.append(dict(seq=i, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=mav.MAV_CMD_NAV_WAYPOINT,
                          x=int(round((HOME_LAT_DEG + dlat) * 1e7)), y=int(round((HOME_LON_DEG + dlon) * 1e7)), z=alt))
    for it in items:
        it.update(target_system=target_sys, target_component=target_comp)
    return items


def send_item(conn, it):
    conn.mav.mission_item_int_send(
        it["target_system"], it["target_component"], it["seq"], it["frame"], it["command"],
        0, 1, 0.0, 0.0, 0.0, 0.0, it["x"], it["y"], it["z"],
        mavutil.mavlink.MAV_MISSION_TYPE_MISSION)


def upload(conn, deadline, items, sysid, compid):
    mav = mavutil.mavlink
    conn.mav.mission_count_send(sysid, compid, len(items), mav.MAV_MISSION_TYPE_MISSION)
    requested = set()
    while True:
        msg = recv(conn, deadline, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], "mission upload",
                   timeout_s=3.0)
        if msg is None:
            raise Failure(2, f"upload: no MISSION_REQUEST or MISSION_ACK after items {sorted(requested)}")
        if msg.get_type() == "MISSION_ACK":
            if msg.type != mav.MAV_MISSION_ACCEPTED:
                raise Failure(1, f"upload: MISSION_ACK {msg.type} instead of ACCEPTED")
            missing = set(range(len(items))) - requested
            if missing:
                raise Failure(1, f"upload: accepted without asking for items {sorted(missing)}")
            return msg.get_type()
        if msg.seq >= len(items):
            raise Failure(1, f"upload: vehicle asked for seq {msg.seq} of {len(items)}")
        requested.add(msg.seq)
        send_item(conn, items[msg.seq])


def download(conn, deadline, sysid, compid):
    mav = mavutil.mavlink
    count_msg = None
    for _ in range(3):
        conn.mav.mission_request_list_send(sysid, compid, mav.MAV_MISSION_TYPE_MISSION)
        count_msg = recv(conn, deadline, ["MISSION_COUNT"], "MISSION_COUNT")
        if count_msg is not None:
            break
    if count_msg is None:
        raise Failure(2, "download: no MISSION_COUNT after 3 MISSION_REQUEST_LIST")
    got = []
    for seq in range(count_msg.count):
        item = None
        for _ in range(3):
            conn.mav.mission_request_int_send(sysid, compid, seq, mav.MAV_MISSION_TYPE_MISSION)
            item = recv(conn, deadline, ["MISSION_ITEM_INT"], f"MISSION_ITEM_INT {seq}",
                        accept=lambda m, s=seq: m.seq == s)
            if item is not None:
                break
        if item is None:
            raise Failure(2, f"download: no MISSION_ITEM_INT for seq {seq} after 3 requests")
        got.append(item)
    conn.mav.mission_ack_send(sysid, compid, mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_TYPE_MISSION)
    return got


def vehicle_home(conn, deadline, sysid, compid):
    mav = mavutil.mavlink
    for _ in range(3):
        conn.mav.command_long_send(sysid, compid, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                   mav.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
        home = recv(conn, deadline, ["HOME_POSITION"], "HOME_POSITION")
        if home is not None:
            return home
    raise Failure(2, "no HOME_POSITION after 3 MAV_CMD_REQUEST_MESSAGE")


# MAV_FRAME_GLOBAL_INT → GLOBAL, GLOBAL_RELATIVE_ALT_INT → GLOBAL_RELATIVE_ALT, TERRAIN_ALT_INT → TERRAIN_ALT.
NON_INT = {5: 0, 6: 3, 11: 10}


def compare(sent, got, home):
    problems = []
    if len(got) != len(sent):
        problems.append(f"downloaded {len(got)} items, uploaded {len(sent)}")
    for want, have in zip(sent[1:], got[1:]):
        seq = want["seq"]
        for field in ("x", "y", "command"):
            if getattr(have, field) != want[field]:
                problems.append(f"seq {seq} {field}: sent {want[field]}, got {getattr(have, field)}")
        # ArduPilot gives frames back without _INT (GLOBAL_RELATIVE_ALT_INT 6 comes back as 3).
        if NON_INT.get(have.frame, have.frame) != NON_INT.get(want["frame"], want["frame"]):
            problems.append(f"seq {seq} frame: sent {want['frame']}, got {have.frame}")
        if abs(have.z - want["z"]) > ALT_TOLERANCE_M:
            problems.append(f"seq {seq} alt: sent {want['z']}, got {have.z}")
    if got:
        h = got[0]
        if (h.x, h.y) != (home.latitude, home.longitude):
            problems.append(f"seq 0 is ({h.x}, {h.y}), vehicle home is ({home.latitude}, {home.longitude})")
        if abs(h.z - home.altitude / 1000.0) > 0.01:
            problems.append(f"seq 0 alt {h.z} m, vehicle home alt {home.altitude / 1000.0} m")
    return problems


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("connection")
    ap.add_argument("--timeout-s", type=float, default=20.0)
    args = ap.parse_args()
    started = time.monotonic()
    deadline = Deadline(args.timeout_s)
    result = {"ok": False, "connection": args.connection}
    conn = None
    try:
        conn = mavutil.mavlink_connection(args.connection, source_system=255, source_component=190,
                                          dialect="ardupilotmega")
        hb = None
        while hb is None:
            # A UDP-listening vehicle is silent until it hears from us.
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = recv(conn, deadline, ["HEARTBEAT"], "HEARTBEAT", timeout_s=1.0,
                      accept=lambda m: m.get_srcComponent() == 1 and m.type != mavutil.mavlink.MAV_TYPE_GCS)
        sysid, compid = hb.get_srcSystem(), hb.get_srcComponent()
        result["vehicle"] = {"sysid": sysid, "compid": compid, "autopilot": hb.autopilot, "type": hb.type}
        items = mission_items(sysid, compid)
        upload(conn, deadline, items, sysid, compid)
        result["uploaded"] = len(items)
        home = vehicle_home(conn, deadline, sysid, compid)
        got = download(conn, deadline, sysid, compid)
        result["downloaded"] = len(got)
        result["home"] = {"lat_e7": home.latitude, "lon_e7": home.longitude, "alt_m": home.altitude / 1000.0}
        result["items"] = [{"seq": m.seq, "command": m.command, "frame": m.frame, "x": m.x, "y": m.y, "z": m.z}
                           for m in got]
        problems = compare(items, got, home)
        if problems:
            raise Failure(1, "; ".join(problems))
        result["ok"] = True
        code = 0
    except Failure as f:
        result["error"] = str(f)
        code = f.code
    except Exception as e:  # a pymavlink or socket error is a failure to report, not a traceback
        result["error"] = f"{type(e).__name__}: {e}"
        code = 1
    finally:
        if conn is not None:
            conn.close()
    result["elapsed_s"] = round(time.monotonic() - started, 3)
    print(json.dumps(result))
    if code != 0:
        print(f"pymavlink_mission: FAILED: {result['error']}", file=sys.stderr)
    sys.exit(code)


if __name__ == "__main__":
    main()
