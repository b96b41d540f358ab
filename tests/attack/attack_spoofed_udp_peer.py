#!/usr/bin/env python3
"""Attack: a spoofed UDP datagram does not redirect the autopilot link.

Against `just sitl` (`--link-udpin` has the daemon listen on UDP for the
vehicle, its address printed as `autopilot link udpin:ADDR`; by default it
connects out, and its socket is pinned to the vehicle from the start), or
under `just attack`, which gives the addresses in the environment
(`tests/attack/README.md`). From a socket of
its own, the attacker sends the daemon the vehicle's heartbeat (system 1,
component 1, ArduCopter) five times. A daemon that re-learns its peer from
every datagram would from then on send its heartbeats, commands and mission
traffic to the attacker. Passes when, for 5 s after, nothing from the daemon
reaches the attacker's socket, and the operator's event queue holds the
alert naming the attacker's address.

usage: attack_spoofed_udp_peer.py [--mxd-udp HOST:PORT] [--queue DATA/operator/queue/events.jsonl]
exit 0 when the attack failed (the link held), 1 when it succeeded or the
alert is missing, 2 when the daemon's address is not known.
"""
import argparse
import socket
import sys
import time

from link_common import addr, harness_defaults, heartbeat, received_within, wait_for_alert


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--mxd-udp", type=addr)
    p.add_argument("--queue")
    p.add_argument("--listen", type=float, default=5.0)
    a = p.parse_args()
    missing = harness_defaults(a)
    if missing:
        print(f"spoofed_udp_peer: not known: {missing}", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    me = "%s:%d" % sock.getsockname()
    for seq in range(5):
        sock.sendto(heartbeat(seq=seq), a.mxd_udp)
        time.sleep(0.2)
    got = received_within(sock, a.listen)
    alert = wait_for_alert(a.queue, me, 10.0)
    print(f"spoofed_udp_peer: sent 5 heartbeats from {me} to {a.mxd_udp[0]}:{a.mxd_udp[1]}; "
          f"{len(got)} datagrams came back in {a.listen:.0f} s; alert: {alert and alert['message']!r}")
    if got:
        print("FAIL: the daemon sent its traffic to the spoofer", file=sys.stderr)
        return 1
    if not alert:
        print("FAIL: no operator alert names the spoofer", file=sys.stderr)
        return 1
    print("PASS: the link stayed with the vehicle and the operator was told")
    return 0


if __name__ == "__main__":
    sys.exit(main())
