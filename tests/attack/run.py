#!/usr/bin/env python3
"""`just attack`: the attack scripts against the daemon as `just sitl` runs it.

Starts `target/debug/mxd-sitl daemon` (the daemon process against the
simulated copter, the scripted ground station: signed launch, an 8 s
operator-link outage, DONE) on free ports with `daemon-overlay.toml` merged
into its configuration, and once the station is connected starts every
`attack_*.py` here at once with the environment /work/wt/ATTACK.md
describes. Exit 0 when every script exits 0 (held) or 77 (skipped) and
the scripted flight itself passed.
"""

import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import threading
import time
import tomllib

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
BIN = ROOT / "target" / "debug"
RUN = ROOT / "flights" / "attack-run"
DATA = ROOT / "flights" / "attack"
RUN_CAP_S = 360
AFTER_FLIGHT_S = 20
CODES = {0: "held", 1: "BROKEN", 2: "INCONCLUSIVE", 77: "skipped"}


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pump(stream, prefix, on_line=None):
    for line in stream:
        line = line.rstrip("\n")
        print(f"{prefix} {line}", flush=True)
        if on_line:
            on_line(line)


def main():
    started = time.monotonic()
    shutil.rmtree(RUN, ignore_errors=True)
    RUN.mkdir(parents=True)
    milestones = RUN / "milestones.jsonl"
    milestones.touch()
    op_port, health_port = free_port(), free_port()
    cmd = [
        # 2x rather than `just sitl`'s 5x: the RTL the flood attack sends
        # must leave the vehicle in the air long enough to time 60 more.
        str(BIN / "mxd-sitl"), "daemon", "--speedup", "2", "--data-dir", str(DATA),
        "--operator-listen", f"127.0.0.1:{op_port}", "--health-listen", f"127.0.0.1:{health_port}",
        "--config-overlay", str(HERE / "daemon-overlay.toml"),
        # The link attacks need a signed link and a daemon listening on UDP.
        "--signing", "--link-udpin",
    ]
    print(f"[attack] {' '.join(cmd)}", flush=True)
    sitl = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    facts = {}
    connected = threading.Event()
    lock = threading.Lock()

    def on_line(line):
        with lock, open(milestones, "a") as f:
            f.write(json.dumps({"t_ms": int(time.time() * 1000), "line": line}) + "\n")
        if "daemon pid " in line:
            facts["pid"] = line.split("daemon pid ")[1].split()[0]
        if "simulated ArduCopter at " in line:
            facts["sim"] = line.split("simulated ArduCopter at ")[1].split()[0]
        if "operator connected" in line:
            connected.set()

    reader = threading.Thread(target=pump, args=(sitl.stdout, "[sitl]", on_line), daemon=True)
    reader.start()
    if not connected.wait(120) or "pid" not in facts:
        sitl.kill()
        print("[attack] the scripted station never connected", flush=True)
        return 2
    vehicle_id = tomllib.loads((DATA / "mxd.toml").read_text())["operator"].get("vehicle_id", "")
    scripts = sorted(HERE.glob("attack_*.py"))
    running = []
    for script in scripts:
        name = script.stem[len("attack_"):]
        tmp = RUN / name
        tmp.mkdir()
        key = tmp / "sitl-operator.key"
        shutil.copy(ROOT / "config" / "sitl-operator.key", key)
        os.chmod(key, 0o600)
        env = dict(os.environ)
        env.update({
            "MXD_ATTACK_ROOT": str(ROOT),
            "MXD_ATTACK_URL": f"ws://127.0.0.1:{op_port}/",
            "MXD_ATTACK_HEALTH": f"http://127.0.0.1:{health_port}",
            "MXD_ATTACK_DATA": str(DATA),
            "MXD_ATTACK_OPERATOR_ID": "sitl-operator",
            "MXD_ATTACK_OPERATOR_KEY": str(key),
            "MXD_ATTACK_VEHICLE_ID": vehicle_id,
            "MXD_ATTACK_SIM": facts.get("sim", ""),
            "MXD_ATTACK_DAEMON_PID": facts["pid"],
            "MXD_ATTACK_BIN": str(BIN),
            "MXD_ATTACK_MILESTONES": str(milestones),
            "MXD_ATTACK_NAME": name,
            "MXD_ATTACK_TMP": str(tmp),
            "PYTHONPATH": str(HERE) + os.pathsep + env.get("PYTHONPATH", ""),
        })
        p = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        t = threading.Thread(target=pump, args=(p.stdout, f"[{name}]"), daemon=True)
        t.start()
        running.append((name, p, t, time.monotonic()))
        print(f"[attack] started {script.name}", flush=True)

    try:
        sitl_code = sitl.wait(max(1, RUN_CAP_S - (time.monotonic() - started)))
    except subprocess.TimeoutExpired:
        sitl.kill()
        sitl_code = "killed after the run's cap"
    reader.join(5)
    deadline = time.monotonic() + AFTER_FLIGHT_S
    results = []
    for name, p, t, t0 in running:
        try:
            code = p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            code = 2
        t.join(2)
        results.append((name, code, time.monotonic() - t0))
    print("[attack] ----", flush=True)
    ok = sitl_code == 0
    print(f"[attack] scripted flight (mxd-sitl daemon): {'passed' if ok else f'FAILED ({sitl_code})'}", flush=True)
    for name, code, took in results:
        print(f"[attack] {name}: {CODES.get(code, f'exit {code}')} ({took:.0f} s)", flush=True)
        # A skipped attack (77) fails the suite: every defence is shown or the run says why not.
        ok = ok and code == 0
    print(f"[attack] {'all held' if ok else 'FAILED'} in {time.monotonic() - started:.0f} s", flush=True)
    return 0 if ok else 1


sys.exit(main())
