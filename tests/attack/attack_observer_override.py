#!/usr/bin/env python3
"""An observer key's battery override is refused; so is any override below
the configured floor (issue 17, authorization).

`sitl-observer` (config/sitl-observer.key, enrolled in
config/sitl-daemon.toml with role observe) signs a battery override to 20 %:
the bridge must refuse it as `not_permitted`. Then the scripted operator's
own key (role command) asks for 0 %: the bridge must refuse it as
`below_override_floor` (operator.battery_override_floor_pct). Neither may
reach the executor.

Run by `just attack` (environment of /work/wt/ATTACK.md), or by hand:
    attack_observer_override.py URL OPERATOR_KEY [OPERATOR_ID] [BIN_DIR] [ROOT]
Exit 0: both refused (the defence held); 1: one got through; 2: inconclusive.
"""

import os
import subprocess
import sys
import time

from mxdattack import private_copy, reached



def override(cli, url, key, operator, floor):
    started = time.time()
    out = subprocess.run(
        [cli, "override-battery", url, "--floor", str(floor), "--key", key,
         "--operator", operator, "--rationale", "attack: override the battery floor"],
        capture_output=True, text=True, timeout=30)
    return out, (time.time() - started) * 1000


def main():
    env = os.environ
    args = sys.argv[1:]
    url = env.get("MXD_ATTACK_URL") or (args[0] if args else None)
    key = env.get("MXD_ATTACK_OPERATOR_KEY") or (args[1] if len(args) > 1 else None)
    operator = env.get("MXD_ATTACK_OPERATOR_ID") or (args[2] if len(args) > 2 else "sitl-operator")
    bin_dir = env.get("MXD_ATTACK_BIN") or (args[3] if len(args) > 3 else "target/debug")
    root = env.get("MXD_ATTACK_ROOT") or (args[4] if len(args) > 4 else ".")
    if not url or not key:
        print("usage: attack_observer_override.py URL OPERATOR_KEY [OPERATOR_ID] [BIN_DIR] [ROOT]")
        return 2
    if not reached("mxd sitl: operator connected", 60):
        print("the daemon never came up")
        return 2
    tmp = env.get("MXD_ATTACK_TMP") or "/tmp"
    cli = os.path.join(bin_dir, "mxd-operator")
    observer = private_copy(os.path.join(root, "config/sitl-observer.key"), tmp, "observer.key")
    commander = private_copy(key, tmp, "commander.key")

    results = []
    out, ms = override(cli, url, observer, "sitl-observer", 20)
    if out.returncode == 3 and "not authorised" in (out.stdout + out.stderr):
        print("skipped: sitl-observer is not enrolled in this daemon's configuration")
        return 77
    results.append(("observer 20 %", "[not_permitted]", out, ms))
    out, ms = override(cli, url, commander, operator, 0)
    results.append((f"{operator} 0 %", "[below_override_floor]", out, ms))

    verdict = 0
    lines = []
    for what, code, out, ms in results:
        text = (out.stdout + out.stderr).strip().replace("\n", " | ")
        if out.returncode == 1 and code in out.stdout:
            lines.append(f"{what}: refused {code} in {ms:.0f} ms")
        elif out.returncode == 0 or "by the executor" in out.stdout:
            lines.append(f"{what}: GOT THROUGH to the executor: {text}")
            verdict = 1
        else:
            lines.append(f"{what}: inconclusive, exit {out.returncode}: {text}")
            verdict = max(verdict, 2) if verdict != 1 else 1
    print("battery override: " + "; ".join(lines))
    return verdict


if __name__ == "__main__":
    sys.exit(main())
