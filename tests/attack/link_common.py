"""Shared by the autopilot-link attacks: MAVLink 2 frames built by hand (no
key, as an attacker without one would), a listening socket, and the daemon's
operator event queue read for the alert the operator is sent."""
import json
import socket
import struct
import time

from mxdattack import daemon_udp_ports

# CRC_EXTRA of the messages the attacks send.
CRC_EXTRA = {0: 50, 76: 152}


def crc_x25(data, crc=0xFFFF):
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def frame(msg_id, payload, sysid=1, compid=1, seq=0):
    """An unsigned MAVLink 2 frame."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid,
                         msg_id & 0xFFFF, msg_id >> 16)
    crc = crc_x25(header[1:] + payload)
    crc = crc_x25(bytes([CRC_EXTRA[msg_id]]), crc)
    return header + payload + struct.pack("<H", crc)


def heartbeat(sysid=1, compid=1, seq=0):
    """An ArduCopter heartbeat: quadrotor, ArduPilot, GUIDED, armed."""
    payload = struct.pack("<IBBBBB", 4, 2, 3, 0x81 | 0x08, 4, 3)
    return frame(0, payload, sysid, compid, seq)


def command_long(command, target=(1, 1), params=(0,) * 7, sysid=255, compid=190, seq=0):
    payload = struct.pack("<7fHBBB", *params, command, target[0], target[1], 0)
    return frame(76, payload, sysid, compid, seq)


def addr(text):
    host, port = text.rsplit(":", 1)
    return host, int(port)


def received_within(sock, seconds):
    """Datagrams that reach `sock` within `seconds`: (from, bytes)."""
    got = []
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return got
        sock.settimeout(left)
        try:
            data, src = sock.recvfrom(65536)
        except socket.timeout:
            return got
        got.append((src, data))


def wait_for_alert(queue, needle, seconds):
    """The first operator alert in the daemon's event queue whose message
    contains `needle`, waiting up to `seconds`."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            lines = open(queue, encoding="utf-8").read().splitlines()
        except FileNotFoundError:
            lines = []
        for line in lines:
            try:
                record = json.loads(line)
            except ValueError:
                continue
            event = record.get("event") or {}
            if event.get("kind") == "alert" and needle in event.get("message", ""):
                return event
        time.sleep(0.2)
    return None



def harness_defaults(args):
    """Under `just attack` (tests/attack/README.md's contract) the addresses
    come from the environment: the vehicle from MXD_ATTACK_SIM, the daemon's
    autopilot-link socket from MXD_ATTACK_DAEMON_PID, the event queue from
    MXD_ATTACK_DATA. Returns the names of what is still missing."""
    import os
    env = os.environ
    if getattr(args, "vehicle", None) is None and env.get("MXD_ATTACK_SIM"):
        args.vehicle = addr(env["MXD_ATTACK_SIM"].replace("0.0.0.0", "127.0.0.1"))
    if args.mxd_udp is None and env.get("MXD_ATTACK_DAEMON_PID"):
        ports = daemon_udp_ports(env["MXD_ATTACK_DAEMON_PID"])
        # The daemon's only UDP socket but the detection feed's; the feed
        # is configured only in a target scenario.
        if ports:
            args.mxd_udp = ("127.0.0.1", ports[0])
    if args.queue is None and env.get("MXD_ATTACK_DATA"):
        args.queue = os.path.join(env["MXD_ATTACK_DATA"], "operator", "queue", "events.jsonl")
    return [k for k in ("vehicle", "mxd_udp", "queue") if getattr(args, k, "") is None]


def signing_configured(data_dir):
    """Whether the run's configuration signs the autopilot link."""
    import os
    try:
        return "signing_key_file" in open(os.path.join(data_dir, "mxd.toml")).read()
    except OSError:
        return False
