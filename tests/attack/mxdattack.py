"""Helpers for `just attack`'s scripts (the contract is /work/wt/ATTACK.md).

Every attack script reads its environment through `Env`, waits for the
scripted flight's milestones with `wait_milestone`, and ends with one of
`held`, `broken`, `inconclusive` or `skipped`.
"""

import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

HELD, BROKEN, INCONCLUSIVE, SKIPPED = 0, 1, 2, 77


class Env:
    def __init__(self):
        e = os.environ
        self.root = pathlib.Path(e["MXD_ATTACK_ROOT"])
        self.url = e["MXD_ATTACK_URL"]
        self.health = e["MXD_ATTACK_HEALTH"]
        self.data = pathlib.Path(e["MXD_ATTACK_DATA"])
        self.operator_id = e["MXD_ATTACK_OPERATOR_ID"]
        self.operator_key = pathlib.Path(e["MXD_ATTACK_OPERATOR_KEY"])
        self.vehicle_id = e["MXD_ATTACK_VEHICLE_ID"]
        self.sim = e["MXD_ATTACK_SIM"]
        self.daemon_pid = int(e["MXD_ATTACK_DAEMON_PID"])
        self.bin = pathlib.Path(e["MXD_ATTACK_BIN"])
        self.milestones = pathlib.Path(e["MXD_ATTACK_MILESTONES"])
        self.name = e["MXD_ATTACK_NAME"]
        self.tmp = pathlib.Path(e["MXD_ATTACK_TMP"])


def private_copy(src, tmp, name):
    """A copy of key file `src` in `tmp`, mode 0600 as the operator CLI wants."""
    dst = os.path.join(tmp, name)
    shutil.copyfile(src, dst)
    os.chmod(dst, 0o600)
    return dst


def say(text):
    print(text, flush=True)


def held(text):
    say(f"HELD: {text}")
    sys.exit(HELD)


def broken(text):
    say(f"BROKEN: {text}")
    sys.exit(BROKEN)


def inconclusive(text):
    say(f"INCONCLUSIVE: {text}")
    sys.exit(INCONCLUSIVE)


def skipped(text):
    say(f"SKIPPED: {text}")
    sys.exit(SKIPPED)


def milestones(env):
    """Every milestone so far: a list of (t_ms, line)."""
    out = []
    try:
        with open(env.milestones) as f:
            for line in f:
                if line.strip():
                    m = json.loads(line)
                    out.append((m["t_ms"], m["line"]))
    except FileNotFoundError:
        pass
    return out


def find_milestone(env, needle):
    for t, line in milestones(env):
        if needle in line:
            return t, line
    return None


def wait_milestone(env, needle, timeout_s):
    """(t_ms, line) of the first milestone containing `needle`, or None."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = find_milestone(env, needle)
        if found:
            return found
        time.sleep(0.05)
    return None


def reached(needle, timeout_s):
    """Whether the scripted flight printed `needle` within `timeout_s`; True
    at once for a script run by hand (no milestones file to wait on)."""
    path = os.environ.get("MXD_ATTACK_MILESTONES")
    if not path:
        return True
    env = Env.__new__(Env)
    env.milestones = pathlib.Path(path)
    return wait_milestone(env, needle, timeout_s) is not None


def now_ms():
    return int(time.time() * 1000)


def daemon_udp_ports(pid):
    """Local UDP ports the process has open (its MAVLink socket among them)."""
    inodes = set()
    fd_dir = pathlib.Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = []
    for table in ("udp", "udp6"):
        try:
            lines = pathlib.Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for row in lines:
            cols = row.split()
            if len(cols) > 9 and cols[9] in inodes:
                ports.append(int(cols[1].split(":")[1], 16))
    return sorted(set(ports))


def cli(env, *args, timeout=20):
    """Runs `mxd-operator` with the given arguments; returns CompletedProcess."""
    return subprocess.run(
        [str(env.bin / "mxd-operator"), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


async def raw_session(url, **connect_args):
    """A bare WebSocket and the daemon's challenge (a dict): what a peer
    without a key has. `local_addr=("127.0.0.2", 0)` floods from another
    address."""
    import websockets

    ws = await websockets.connect(url, open_timeout=5, max_size=None, **connect_args)
    challenge = json.loads(await ws.recv())
    return ws, challenge
