#!/usr/bin/env python3
"""The docs/sitl.md table from the output of `just test-ardupilot` and
`just test-px4` (their "flight ... took N s of wall time: OUTCOME" lines):
scenario x {simulated vehicle, ArduCopter, ArduPlane, PX4}.

Usage: flight-table.py LOG [LOG ...]
"""
import re
import sys

LINE = re.compile(r"flight \S*/mxd-tests/(?P<scenario>[a-z0-9]+)-(?P<vehicle>copter|plane|px4)-"
                  r"(?P<peer>sim|arducopter|arduplane|px4)-\d+ took (?P<secs>[0-9.]+) s of wall time: "
                  r"(?P<outcome>\w+)")
NAMES = {
    "full": "full mission (take-off, waypoints, both fence kinds, rally, landing)",
    "loss20": "20 % frame loss each way, whole flight",
    "outage": "mid-flight MAVLink outage (4 s wall)",
    "breach": "pushed out of the inclusion fence -> RTL",
    "battery": "battery drained: RTL at 25 %, land at 15 %",
    "hint": "middle-waypoint patch in flight",
    "rejected": "fence the autopilot cannot store: rejected beyond the budget",
}
COLUMNS = ["sim", "arducopter", "arduplane", "px4"]

cells = {}
for path in sys.argv[1:]:
    for line in open(path, encoding="utf-8", errors="replace"):
        m = LINE.search(line)
        if m:
            key = (m["scenario"], m["vehicle"])
            cells.setdefault(key, {})[m["peer"]] = "%s, %.0f s" % (m["outcome"], float(m["secs"]))

print("| scenario | vehicle | simulated vehicle | ArduCopter | ArduPlane | PX4 |")
print("|---|---|---|---|---|---|")
for (scenario, vehicle), peers in sorted(cells.items(), key=lambda kv: (list(NAMES).index(kv[0][0]) if kv[0][0] in NAMES else 99, kv[0][1])):
    row = [NAMES.get(scenario, scenario), vehicle] + [peers.get(c, "–") for c in COLUMNS]
    print("| " + " | ".join(row) + " |")
