#!/usr/bin/env python3
"""A command signed for another vehicle is refused (issue 17, bound signatures).

The operator's own key signs `release` for a vehicle id that is not the
daemon's, as a capture off another drone's link would be: the bridge must
refuse it as `wrong_vehicle` before the executor sees it. `release` is
harmless if it did get through (the executor would say "not following any
target"), so the flight is untouched either way.

Run by `just attack` (environment of /work/wt/ATTACK.md), or by hand:
    attack_foreign_vehicle.py URL OPERATOR_KEY [OPERATOR_ID] [BIN_DIR]
Exit 0: refused (the defence held); 1: it got through; 2: inconclusive.
"""

import os
import subprocess
import sys
import time

from mxdattack import private_copy, reached



def main():
    env = os.environ
    args = sys.argv[1:]
    url = env.get("MXD_ATTACK_URL") or (args[0] if args else None)
    key = env.get("MXD_ATTACK_OPERATOR_KEY") or (args[1] if len(args) > 1 else None)
    operator = env.get("MXD_ATTACK_OPERATOR_ID") or (args[2] if len(args) > 2 else "sitl-operator")
    bin_dir = env.get("MXD_ATTACK_BIN") or (args[3] if len(args) > 3 else "target/debug")
    vehicle = env.get("MXD_ATTACK_VEHICLE_ID", "sitl-copter")
    if not url or not key:
        print("usage: attack_foreign_vehicle.py URL OPERATOR_KEY [OPERATOR_ID] [BIN_DIR]")
        return 2
    if not reached("mxd sitl: operator connected", 60):
        print("the daemon never came up")
        return 2
    tmp = env.get("MXD_ATTACK_TMP") or "/tmp"
    own_key = private_copy(key, tmp, "foreign-vehicle.key")
    other = vehicle + "-twin"
    cli = os.path.join(bin_dir, "mxd-operator")
    started = time.time()
    out = subprocess.run(
        [cli, "release", url, "--key", own_key, "--operator", operator,
         "--vehicle", other, "--rationale", "captured off another drone's link"],
        capture_output=True, text=True, timeout=30)
    took_ms = (time.time() - started) * 1000
    text = (out.stdout + out.stderr).strip().replace("\n", " | ")
    if out.returncode == 1 and "[wrong_vehicle]" in out.stdout:
        print(f"release signed for {other!r} with {operator}'s key, sent to {vehicle!r}: "
              f"refused by the bridge as wrong_vehicle in {took_ms:.0f} ms ({text})")
        return 0
    if "rejected by the executor" in out.stdout or out.returncode == 0:
        print(f"GOT THROUGH: a command signed for {other!r} reached {vehicle!r}'s executor: {text}")
        return 1
    print(f"inconclusive: exit {out.returncode}: {text}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
