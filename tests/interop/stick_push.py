#!/usr/bin/env python3
"""A pilot or an intruding ground station flying the vehicle away, unseen by mxd.

The backup-fence tests kill mxd in flight and then need the vehicle pushed
out of its fences by something mxd never sees. Both autopilots refuse a
ground station's reposition beyond their own fence, so either
- `--method sticks`: a person with a joystick selects the position-hold mode
  (PX4 POSCTL; ArduCopter LOITER, where its fence avoidance stops the stick
  at the line) and holds the stick towards a bearing, turning it with the
  vehicle's heading; it lets go the moment the autopilot's own fence switches
  to RTL (ArduPilot: overrides released; PX4: the stick held still where the
  fence found it, since PX4 takes a moving stick in a failsafe for a pilot
  taking over, and kept up so PX4 sees no loss of manual control);
- `--method mission`: a ground station uploads a one-waypoint mission out
  along the bearing and flies it in AUTO (ArduPilot accepts it; PX4's
  feasibility check refuses a waypoint outside its fence);
then it records the return for a while.

Usage: stick_push.py CONNECTION --autopilot ardupilot|px4 --bearing-deg B
       [--method sticks|mission] [--distance-m 800] [--push-s 90] [--after-s 40]
  CONNECTION: tcp:127.0.0.1:PORT (ArduPilot SERIAL2) or udpout:127.0.0.1:PORT
  (PX4's GCS link, which answers whoever talks to it).

Prints one JSON line: {"ok", "error", "rtl_at_s", "samples": [[t_s, lat, lon,
rel_alt_m, ground_speed_m_s, mode_name]], "texts": [...]}, times in wall seconds from the
start of the push. Exit 0 when the autopilot switched to RTL itself, 1 when
it did not within --push-s, 2 on a connection problem, 3 without pymavlink.
"""

import argparse
import json
import math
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

ARDUCOPTER_AUTO = 3
ARDUCOPTER_LOITER = 5
ARDUCOPTER_RTL = 6
PX4_POSCTL = 3 << 16
PX4_RTL = (4 << 16) | (5 << 24)
STICK_HZ = 20.0


def mode_name(autopilot, custom_mode):
    if autopilot == "ardupilot":
        return {0: "STABILIZE", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 17: "BRAKE"}.get(
            custom_mode, f"MODE{custom_mode}"
        )
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == 4:
        return {2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RTL", 6: "LAND"}.get(sub, f"AUTO{sub}")
    return {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL"}.get(main, f"MAIN{main}")


class Pilot:
    def __init__(self, conn, autopilot):
        self.conn = conn
        self.autopilot = autopilot
        self.t0 = time.monotonic()
        self.heading_deg = None
        self.mode = None
        self.samples = []
        self.texts = []
        self.last_heartbeat = 0.0

    def now(self):
        return time.monotonic() - self.t0

    def heartbeat(self):
        if time.monotonic() - self.last_heartbeat >= 1.0:
            self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.last_heartbeat = time.monotonic()

    def pump(self, for_s):
        """Reads what arrives for `for_s` seconds, keeping the latest state."""
        stop = time.monotonic() + for_s
        while True:
            left = stop - time.monotonic()
            if left <= 0:
                return
            msg = self.conn.recv_match(blocking=True, timeout=left)
            if msg is None:
                continue
            if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.type != mavutil.mavlink.MAV_TYPE_GCS:
                self.mode = mode_name(self.autopilot, msg.custom_mode)
            elif kind == "GLOBAL_POSITION_INT":
                if msg.hdg != 65535:
                    self.heading_deg = msg.hdg / 100.0
                if msg.lat != 0 or msg.lon != 0:
                    speed = math.hypot(msg.vx, msg.vy) / 100.0
                    self.samples.append(
                        [round(self.now(), 3), msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0, speed, self.mode]
                    )
            elif kind == "ATTITUDE":
                self.heading_deg = math.degrees(msg.yaw) % 360.0
            elif kind == "STATUSTEXT":
                self.texts.append([round(self.now(), 3), msg.text])

    def sticks(self, forward, right):
        """Stick deflections in -1..1 (forward, right), throttle centred."""
        if self.autopilot == "ardupilot":
            pitch = int(1500 - 400 * forward)
            roll = int(1500 + 400 * right)
            self.conn.mav.rc_channels_override_send(1, 1, roll, pitch, 1500, 1500, 0, 0, 0, 0)
        else:
            self.conn.mav.manual_control_send(1, int(1000 * forward), int(1000 * right), 500, 0, 0)

    def release(self):
        if self.autopilot == "ardupilot":
            self.conn.mav.rc_channels_override_send(1, 1, 0, 0, 0, 0, 0, 0, 0, 0)

    def set_mode(self, custom_mode):
        if self.autopilot == "ardupilot":
            base, main, sub = custom_mode, 0, 0
        else:
            base, main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        flag = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.autopilot == "ardupilot":
            self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, flag, base, 0, 0, 0, 0, 0)
        else:
            self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, flag, main, sub, 0, 0, 0, 0)

    def retask(self, bearing_deg, distance_m, alt_m):
        """Uploads a one-waypoint mission `distance_m` out along `bearing_deg`
        and flies it in AUTO, as an intruding ground station would."""
        here = self.samples[-1]
        lat, lon = here[1], here[2]
        north = distance_m * math.cos(math.radians(bearing_deg))
        east = distance_m * math.sin(math.radians(bearing_deg))
        to_lat = lat + north / 111_320.0
        to_lon = lon + east / (111_320.0 * math.cos(math.radians(lat)))
        items = [
            (mavutil.mavlink.MAV_FRAME_GLOBAL, lat, lon, 0.0),
            (mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, to_lat, to_lon, alt_m),
        ]
        deadline = time.monotonic() + 20
        self.conn.mav.mission_count_send(1, 1, len(items), mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
        while time.monotonic() < deadline:
            self.heartbeat()
            msg = self.conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mavutil.mavlink.MAV_MISSION_ACCEPTED:
                    return f"mission upload refused: {msg.type}"
                break
            if getattr(msg, "mission_type", 0) != mavutil.mavlink.MAV_MISSION_TYPE_MISSION:
                continue
            frame, ilat, ilon, alt = items[msg.seq]
            self.conn.mav.mission_item_int_send(
                1, 1, msg.seq, frame, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                int(ilat * 1e7), int(ilon * 1e7), alt, mavutil.mavlink.MAV_MISSION_TYPE_MISSION,
            )
        else:
            return "mission upload timed out"
        self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 1, 0, 0, 0, 0, 0, 0)
        self.set_mode(ARDUCOPTER_AUTO)
        return None

    def ask_streams(self):
        for msg_id, hz in ((33, 10.0), (30, 10.0)):
            self.conn.mav.command_long_send(
                1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
            )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("connection")
    ap.add_argument("--autopilot", choices=["ardupilot", "px4"], required=True)
    ap.add_argument("--bearing-deg", type=float, required=True)
    ap.add_argument("--push-s", type=float, default=90.0)
    ap.add_argument("--after-s", type=float, default=40.0)
    ap.add_argument(
        "--method",
        choices=["sticks", "mission"],
        default="sticks",
        help="sticks in the position-hold mode, or a one-waypoint mission out along the bearing in AUTO",
    )
    ap.add_argument("--distance-m", type=float, default=800.0, help="how far out the mission's waypoint is")
    args = ap.parse_args()

    out = {"ok": False, "error": None, "rtl_at_s": None, "samples": [], "texts": []}
    conn = mavutil.mavlink_connection(args.connection, source_system=255, source_component=190)
    pilot = Pilot(conn, args.autopilot)
    hold, rtl = (ARDUCOPTER_LOITER, ARDUCOPTER_RTL) if args.autopilot == "ardupilot" else (PX4_POSCTL, PX4_RTL)
    hold_name, rtl_name = mode_name(args.autopilot, hold), mode_name(args.autopilot, rtl)
    deadline = time.monotonic() + 30
    while pilot.mode is None or pilot.heading_deg is None or not pilot.samples:
        if time.monotonic() > deadline:
            out["error"] = "no heartbeat and position from the vehicle in 30 s"
            print(json.dumps(out))
            return 2
        pilot.heartbeat()
        pilot.ask_streams()
        pilot.pump(0.5)

    if args.method == "mission":
        error = pilot.retask(args.bearing_deg, args.distance_m, 30.0)
        if error:
            out["error"] = error
            print(json.dumps(out))
            return 2
    # Centred sticks first: PX4 refuses POSCTL without manual control.
    deadline = time.monotonic() + 20
    while args.method == "sticks" and pilot.mode != hold_name:
        if time.monotonic() > deadline:
            out["error"] = f"the vehicle did not take {hold_name} (it shows {pilot.mode})"
            out["samples"], out["texts"] = pilot.samples, pilot.texts
            print(json.dumps(out))
            return 2
        pilot.heartbeat()
        pilot.sticks(0.0, 0.0)
        pilot.set_mode(hold)
        pilot.pump(1.0 / STICK_HZ * 5)

    end = time.monotonic() + args.push_s
    held = (0.0, 0.0)
    while time.monotonic() < end:
        pilot.heartbeat()
        if args.method == "sticks":
            # Once the autopilot's fence takes the vehicle out of the hold
            # mode the stick stays where it is: PX4 reads a moving stick in
            # its failsafe as the pilot taking over, a still one as nothing.
            if pilot.mode == hold_name:
                off = math.radians(args.bearing_deg - (pilot.heading_deg or 0.0))
                held = (math.cos(off), math.sin(off))
            pilot.sticks(*held)
        pilot.pump(1.0 / STICK_HZ)
        if pilot.mode == rtl_name:
            out["rtl_at_s"] = round(pilot.now(), 3)
            break
    if out["rtl_at_s"] is None:
        out["error"] = f"the autopilot never switched to {rtl_name} in {args.push_s} s of pushing (mode {pilot.mode})"
    if args.method == "sticks":
        pilot.release()
    end = time.monotonic() + args.after_s
    while out["rtl_at_s"] is not None and time.monotonic() < end:
        pilot.heartbeat()
        if args.method == "sticks" and args.autopilot == "px4":
            pilot.sticks(*held)
        pilot.pump(1.0 / STICK_HZ)
    out["ok"] = out["rtl_at_s"] is not None
    out["samples"], out["texts"] = pilot.samples, pilot.texts
    print(json.dumps(out))
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
