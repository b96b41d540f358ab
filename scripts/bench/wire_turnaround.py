#!/usr/bin/env python3
"""Per-item turnaround of mission uploads in a mavlink-wiretap capture.

For every upload (MISSION_COUNT ... MISSION_ACK) on the vehicle's port: the
vehicle's time from receiving item k to asking for item k+1 (vehicle side), and
the client's time from that request to its item (client side). Prints median,
p10/p90 and the share of vehicle turnarounds under 1 ms.
Usage: wire_turnaround.py CAPTURE VEHICLE_PORT [LABEL]
"""
import statistics
import sys


def main():
    path, vport = sys.argv[1], int(sys.argv[2])
    label = sys.argv[3] if len(sys.argv) > 3 else path
    uploads = []
    cur = None
    for line in open(path):
        if line.startswith("#"):
            continue
        parts = line.split()
        t, sport, dport, msgid = float(parts[0]), int(parts[1]), int(parts[2]), int(parts[3])
        info = dict(kv.split("=") for kv in parts[4:] if "=" in kv)
        to_vehicle = dport == vport
        if msgid == 44 and to_vehicle:
            cur = {"t0": t, "req": {}, "item": {}, "count": int(info["count"])}
            uploads.append(cur)
        elif cur is None:
            continue
        elif msgid in (40, 51) and not to_vehicle and info.get("mt") == "0":
            cur["req"].setdefault(int(info["seq"]), t)
        elif msgid in (39, 73) and to_vehicle:
            cur["item"].setdefault(int(info["seq"]), t)
        elif msgid == 47 and not to_vehicle and "t1" not in cur and info.get("mt") == "0":
            cur["t1"] = t
            cur["ack"] = int(info["type"])
    veh, cli, total = [], [], []
    for u in uploads:
        if "t1" not in u or u["ack"] != 0:
            continue
        total.append((u["t1"] - u["t0"]) * 1e3)
        for k, ti in u["item"].items():
            tr = u["req"].get(k)
            if tr is not None and ti >= tr:
                cli.append((ti - tr) * 1e3)
            tn = u["req"].get(k + 1)
            if tn is not None and tn >= ti:
                veh.append((tn - ti) * 1e3)

    def q(xs, p):
        xs = sorted(xs)
        return xs[min(len(xs) - 1, int(p * len(xs)))]

    if not veh:
        print("%s: no complete upload" % label)
        return
    print("%-22s uploads %d, total median %.1f ms | vehicle: median %.2f ms p10 %.2f p90 %.2f, "
          "%.0f%% < 1 ms | client: median %.3f ms p90 %.3f" % (
              label, len(total), statistics.median(total), statistics.median(veh), q(veh, 0.1),
              q(veh, 0.9), 100.0 * sum(v < 1.0 for v in veh) / len(veh), statistics.median(cli),
              q(cli, 0.9)))


if __name__ == "__main__":
    main()
