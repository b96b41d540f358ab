"""A ground station's flight on real ArduCopter SITL, logged as MAVProxy logs it.

pymavlink as the ground station (system 255, component 190, MAVLink 1 unless
MAVLINK20 is set) uploads a mission with MISSION_ITEM, takes off in GUIDED,
flies it in AUTO to its RTL and writes every frame in and out to a tlog:
8-byte big-endian microseconds, then the frame. `mxd report` must map it.

usage: gcs_flight.py CONNECT TLOG [TIMEOUT_S]
"""

import struct
import sys
import time

from pymavlink import mavutil

connect, tlog_path = sys.argv[1], sys.argv[2]
timeout_s = float(sys.argv[3]) if len(sys.argv) > 3 else 240.0
deadline = time.time() + timeout_s
tlog = open(tlog_path, "wb")


def log(buf):
    tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))


m = mavutil.mavlink_connection(connect, source_system=255, source_component=190)
mav = m.mav


def send(msg):
    mav.send(msg)
    log(msg.get_msgbuf())


def recv(types=None, wait=1.0):
    msg = m.recv_match(type=types, blocking=True, timeout=wait)
    if msg is not None and msg.get_type() != "BAD_DATA":
        log(msg.get_msgbuf())
    return msg


def heartbeat():
    send(mav.heartbeat_encode(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def pump(until, what):
    last_hb = 0.0
    while time.time() < deadline:
        if time.time() - last_hb > 1.0:
            heartbeat()
            last_hb = time.time()
        msg = recv()
        if msg is not None and until(msg):
            return msg
    raise SystemExit(f"timed out waiting for {what}")


pump(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1, "the vehicle's heartbeat")
for stream, rate in [(mavutil.mavlink.MAV_DATA_STREAM_ALL, 4), (mavutil.mavlink.MAV_DATA_STREAM_POSITION, 10)]:
    send(mav.request_data_stream_encode(1, 1, stream, rate, 1))

home = (-35.363261, 149.165230)
points = [(home[0] + 0.0006, home[1]), (home[0] + 0.0006, home[1] + 0.0008), (home[0], home[1] + 0.0008)]
G = mavutil.mavlink
items = [(G.MAV_CMD_NAV_WAYPOINT, G.MAV_FRAME_GLOBAL, home[0], home[1], 0)]
items.append((G.MAV_CMD_NAV_TAKEOFF, G.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0.0, 0.0, 20))
items += [(G.MAV_CMD_NAV_WAYPOINT, G.MAV_FRAME_GLOBAL_RELATIVE_ALT, lat, lon, 20) for lat, lon in points]
items.append((G.MAV_CMD_NAV_RETURN_TO_LAUNCH, G.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0.0, 0.0, 0))


def upload():
    send(mav.mission_count_encode(1, 1, len(items)))
    while True:
        msg = pump(lambda x: x.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"), "the upload")
        if msg.get_type() == "MISSION_ACK":
            return msg.type == 0
        cmd, frame, lat, lon, alt = items[msg.seq]
        send(mav.mission_item_encode(1, 1, msg.seq, frame, cmd, 0, 1, 0, 0, 0, 0, lat, lon, alt))


# Right after boot the vehicle may refuse the list; a ground station tries again.
for attempt in range(10):
    if upload():
        break
    until = time.time() + 2.0
    pump(lambda x: time.time() > until, "a pause")
else:
    raise SystemExit("the vehicle refused the mission ten times")


def mode(number):
    send(mav.command_long_encode(1, 1, G.MAV_CMD_DO_SET_MODE, 0, 1, number, 0, 0, 0, 0, 0))


# Armable once the EKF has an origin and the pre-arm checks pass.
armed = False
next_try = 0.0
while not armed:
    if time.time() > next_try:
        mode(4)
        send(mav.command_long_encode(1, 1, G.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        next_try = time.time() + 2.0
    hb = pump(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1, "arming")
    armed = bool(hb.base_mode & G.MAV_MODE_FLAG_SAFETY_ARMED)
send(mav.command_long_encode(1, 1, G.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 20))
pump(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and x.relative_alt > 15000, "the climb")
mode(3)
send(mav.command_long_encode(1, 1, G.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
reached = set()


def landed(x):
    if x.get_type() == "MISSION_ITEM_REACHED":
        reached.add(x.seq)
    return x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1 and not (x.base_mode & G.MAV_MODE_FLAG_SAFETY_ARMED)


pump(landed, "the landing")
tlog.close()
print(f"reached {sorted(reached)}")
