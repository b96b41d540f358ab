#!/usr/bin/env python3
"""Mission upload to real ArduCopter SITL, side by side: mxd, pymavlink, MAVSDK.

One ArduCopter SITL (speedup 1) for the whole run. Each round starts every
client once, in turn, on the vehicle's SERIAL0 TCP port; a client connects,
waits for the heartbeat and 2 s more, then uploads each size RUNS times.
Every upload is home (seq 0) plus N NAV_WAYPOINTs, the same items for all
clients, timed inside the client from its first frame to the end:
  mxd           LinkHandle::upload_plan: upload, then download and compare (verification)
  mxd-noverify  LinkHandle::upload_mission: the upload alone
  pymavlink     the textbook loop (COUNT, answer each request, wait for the ACK)
  mavsdk        MAVSDK MissionRaw.upload_mission (native binding, C++ core in process)
  before*       with --before EXE: another build of the mxd client, for before/after
With --wire (root, ../shared/tools/mavlink-wiretap.py) the loopback traffic
is captured and the per-item turnaround printed per client: how long the
vehicle took to ask for the next item, how long the client took to answer.

With --loss P the clients go through `mxd-proxy` dropping each frame with
probability P in each direction (seeded), and the table gives each client's
success rate next to its times.

Usage: ardupilot_upload.py [--rounds R] [--runs K] [--sizes 10,100,500]
                           [--clients mxd,mxd-noverify,pymavlink,mavsdk]
                           [--loss P] [--wire] [--instance N]
"""
import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
SHARED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "shared")
AUTOPILOTS = os.environ.get("MXD_AUTOPILOTS", os.path.join(SHARED, "autopilots"))
WIRETAP = os.environ.get("MXD_WIRETAP", os.path.join(SHARED, "tools", "mavlink-wiretap.py"))
TARGET = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))


def die(msg):
    print("bench-ardupilot: " + msg, file=sys.stderr)
    sys.exit(1)


def wait_port(port, timeout_s=30.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        with socket.socket() as s:
            s.settimeout(0.5)
            try:
                s.connect(("127.0.0.1", port))
                return
            except OSError:
                time.sleep(0.2)
    die("nothing listens on 127.0.0.1:%d after %.0f s" % (port, timeout_s))


BEFORE = {"exe": None}


def client_cmd(client, port, sizes, runs, timeout_s):
    sz = ",".join(str(s) for s in sizes)
    if client in ("mxd", "mxd-noverify", "before", "before-noverify"):
        exe = os.path.join(TARGET, "release", "examples", "upload_client")
        if client.startswith("before"):
            exe = BEFORE["exe"]
        return [exe, "tcpout:127.0.0.1:%d" % port, sz, str(runs),
                "noverify" if client.endswith("noverify") else "verify"]
    if client == "pymavlink":
        return [sys.executable, os.path.join(HERE, "pymavlink_upload.py"),
                "tcp:127.0.0.1:%d" % port, sz, str(runs), str(timeout_s)]
    if client == "mavsdk":
        return [sys.executable, os.path.join(HERE, "mavsdk_upload.py"),
                "tcpout://127.0.0.1:%d" % port, sz, str(runs)]
    die("unknown client %r" % client)


def run_client(client, port, sizes, runs, timeout_s, results):
    env = dict(os.environ, MAVLINK20="1")
    cmd = client_cmd(client, port, sizes, runs, timeout_s)
    budget = 120 + runs * sum(sizes) * (2.0 if timeout_s > 60 else 0.05)
    try:
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=budget)
    except subprocess.TimeoutExpired:
        print("  %s: no result within %.0f s" % (client, budget), file=sys.stderr)
        return
    got = 0
    for line in out.stdout.splitlines():
        if line.startswith("{"):
            r = json.loads(line)
            results.setdefault((client, r["items"]), []).append(r)
            got += 1
    if out.returncode != 0 or got == 0:
        tail = (out.stderr or out.stdout).strip().splitlines()[-3:]
        print("  %s exited %d: %s" % (client, out.returncode, " | ".join(tail)), file=sys.stderr)


def spread(xs):
    xs = sorted(xs)
    return "%8.1f [%.1f–%.1f]" % (statistics.median(xs), xs[0], xs[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--sizes", default="10,100,500")
    ap.add_argument("--clients", default="mxd,mxd-noverify,pymavlink,mavsdk")
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--wire", action="store_true")
    ap.add_argument("--before", metavar="EXE",
                    help="an older build of the mxd client, run as clients before / before-noverify")
    ap.add_argument("--instance", type=int,
                    default=int(os.environ.get("BENCH_ARDUPILOT_INSTANCE", "20")))
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    clients = args.clients.split(",")
    if args.before:
        BEFORE["exe"] = os.path.abspath(args.before)
        clients += ["before", "before-noverify"]

    start = os.path.join(AUTOPILOTS, "ardupilot", "start.sh")
    if not os.path.exists(start):
        die("%s is missing: this benchmark needs real ArduPilot SITL "
            "(set MXD_AUTOPILOTS to the folder holding ardupilot/start.sh)" % start)
    if "mxd" in ",".join(clients) and not os.path.exists(client_cmd("mxd", 0, [1], 1, 0)[0]):
        die("build the mxd client first: cargo build --release -p mxd-link --example upload_client")
    if args.wire and (os.geteuid() != 0 or not os.path.exists(WIRETAP)):
        die("--wire needs root and %s" % WIRETAP)

    port = 5760 + 10 * args.instance
    tmp = tempfile.mkdtemp(prefix="bench-ardupilot-")
    procs = []
    sitl = subprocess.Popen([start, "copter", str(args.instance), "1"],
                            stdout=open(os.path.join(tmp, "sitl.log"), "w"),
                            stderr=subprocess.STDOUT, env=dict(os.environ, ARDUPILOT_RUN_DIR=tmp))
    procs.append(sitl)
    try:
        wait_port(port)
        client_port = port
        proxy_log = None
        if args.loss > 0:
            proxy_port = port + 7
            proxy_exe = os.path.join(TARGET, "release", "mxd-proxy")
            if not os.path.exists(proxy_exe):
                die("build the proxy first: cargo build --release -p mxd-sitl --bin mxd-proxy")
            proxy_log = os.path.join(tmp, "proxy.log")
            proxy = subprocess.Popen(
                [proxy_exe, "--listen", "tcp:127.0.0.1:%d" % proxy_port,
                 "--upstream", "tcp:127.0.0.1:%d" % port, "--loss", str(args.loss),
                 "--seed", str(args.seed), "--report", "0s"],
                stdin=subprocess.PIPE, stdout=open(proxy_log, "w"), stderr=subprocess.STDOUT)
            procs.append(proxy)
            wait_port(proxy_port)
            client_port = proxy_port
        # The first client boots the vehicle; give its mission storage a moment.
        boot = subprocess.run([sys.executable, os.path.join(HERE, "pymavlink_upload.py"),
                               "tcp:127.0.0.1:%d" % port, "1", "1"],
                              env=dict(os.environ, MAVLINK20="1"), capture_output=True, timeout=120)
        del boot
        time.sleep(5)
        results = {}
        captures = []
        for r in range(args.rounds):
            for c in clients:
                wt = None
                if args.wire:
                    cap = os.path.join(tmp, "wire-%s-%d.txt" % (c, r))
                    wt = subprocess.Popen([sys.executable, WIRETAP, cap, str(port)])
                    captures.append((c, cap))
                    time.sleep(0.5)
                print("round %d/%d: %s" % (r + 1, args.rounds, c), file=sys.stderr, flush=True)
                run_client(c, client_port, sizes, args.runs, 30.0 if args.loss else 60.0, results)
                if wt:
                    wt.send_signal(signal.SIGTERM)
                    wt.wait(timeout=10)
                # A client that gave up mid-transfer leaves ArduPilot receiving
                # from it, and ArduPilot answers anyone else's MISSION_COUNT
                # with DENIED until its 8 s timeout: let that pass.
                time.sleep(9.0 if args.loss else 1.0)
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()

    loss_txt = ("through mxd-proxy dropping %.0f %% of frames each way (seed %d)"
                % (args.loss * 100, args.seed)) if args.loss else "no loss"
    print()
    print("Mission upload to ArduCopter SITL (4.7-dev, speedup 1, TCP SERIAL0), %s." % loss_txt)
    print("home + N waypoints; %d rounds x %d uploads per size per client, clients interleaved;"
          % (args.rounds, args.runs))
    print("ms from the client's first frame to its end of the upload (mxd: + verification download).")
    print()
    print("%-16s %5s  %-26s %s" % ("client", "items", "median [min–max] ms", "ok/runs"))
    for n in sizes:
        for c in clients:
            rs = results.get((c, n), [])
            ok = [r["ms"] for r in rs if "error" not in r]
            cell = spread(ok) if ok else "%8s" % "-"
            errors = sorted({r["error"][:60] for r in rs if "error" in r})
            print("%-16s %5d  %-26s %d/%d %s" % (c, n, cell, len(ok), len(rs),
                                              ("(" + "; ".join(errors) + ")") if errors else ""))
    if proxy_log:
        print()
        print("proxy: " + open(proxy_log).read().strip().splitlines()[-1])
    if captures:
        print()
        print("Per item on the wire (kernel timestamps, loopback):")
        for c in clients:
            caps = [cap for cc, cap in captures if cc == c]
            merged = os.path.join(tmp, "wire-%s.txt" % c)
            with open(merged, "w") as out:
                for cap in caps:
                    out.write(open(cap).read())
            subprocess.run([sys.executable, os.path.join(HERE, "wire_turnaround.py"), merged,
                            str(port), c])
    print()
    print("logs and captures: %s" % tmp)


if __name__ == "__main__":
    main()
