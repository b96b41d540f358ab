#!/usr/bin/env python3
"""Attack: a spoofed unsigned MAVLink frame is ignored once signing is on.

Against `just sitl --signing` (MAVLink 2 signing on both ends; the
vehicle's address is printed as `simulated ArduCopter at ADDR`; with
`--link-udpin` the daemon's as `autopilot link udpin:ADDR`), or under `just
attack` with the addresses in the environment; skipped (77) when the run
does not sign its autopilot link. Without the key, the attacker
sends the vehicle an unsigned COMMAND_LONG NAV_LAND and the daemon the
vehicle's unsigned heartbeat, five each. The vehicle must ignore them (it
answers whoever it takes a frame from: no COMMAND_ACK or anything else may
reach the attacker, and the flight goes on to DONE with its whole sequence,
which the harness checks), the daemon likewise, and the operator's event
queue must hold the daemon's refusal.

usage: attack_unsigned_mavlink.py [--vehicle HOST:PORT] [--mxd-udp HOST:PORT] [--queue PATH]
exit 0 when both ignored it, 1 otherwise, 2 when an address is not known,
77 when signing is off.
"""
import argparse
import socket
import sys
import time

import os

from link_common import (
    addr,
    command_long,
    harness_defaults,
    heartbeat,
    received_within,
    signing_configured,
    wait_for_alert,
)

MAV_CMD_NAV_LAND = 21


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--vehicle", type=addr)
    p.add_argument("--mxd-udp", type=addr)
    p.add_argument("--queue")
    p.add_argument("--listen", type=float, default=5.0)
    a = p.parse_args()
    data = os.environ.get("MXD_ATTACK_DATA")
    if data and not signing_configured(data):
        print("unsigned_mavlink: skipped: the run does not sign its autopilot link "
              "(mxd-sitl daemon --signing)")
        return 77
    missing = harness_defaults(a)
    if missing:
        print(f"unsigned_mavlink: not known: {missing}", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    me = "%s:%d" % sock.getsockname()
    for seq in range(5):
        sock.sendto(command_long(MAV_CMD_NAV_LAND, seq=seq), a.vehicle)
        sock.sendto(heartbeat(seq=seq), a.mxd_udp)
        time.sleep(0.2)
    got = received_within(sock, a.listen)
    alert = wait_for_alert(a.queue, me, 10.0)
    print(f"unsigned_mavlink: 5 unsigned NAV_LAND to the vehicle and 5 unsigned heartbeats to "
          f"the daemon from {me}; {len(got)} datagrams came back; alert: "
          f"{alert and alert['message']!r}")
    if got:
        print(f"FAIL: answered from {sorted({s for s, _ in got})}", file=sys.stderr)
        return 1
    if not alert:
        print("FAIL: no operator alert names the spoofer", file=sys.stderr)
        return 1
    print("PASS: unsigned frames were ignored and the operator was told")
    return 0


if __name__ == "__main__":
    sys.exit(main())
