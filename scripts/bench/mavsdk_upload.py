#!/usr/bin/env python3
"""Upload N waypoints (plus ArduPilot's home at seq 0) with MAVSDK's MissionRaw, one JSON line per run.

MAVSDK (the native `mavsdk` Python package, >= 4) runs its C++ core in process. Timed around
the blocking `upload_mission` call. Usage: mavsdk_upload.py CONNECT SIZES RUNS
CONNECT is a MAVSDK URL, e.g. tcpout://127.0.0.1:5760; SIZES e.g. 10,100,500.
"""
import json
import sys
import time

import mavsdk
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw


def items(n, home):
    lat0, lon0 = home
    out = [MissionItem(seq=0, frame=0, command=16, current=1, autocontinue=1,
                       x=int(round(lat0 * 1e7)), y=int(round(lon0 * 1e7)), z=584.0)]
    for i in range(n):
        row, col = divmod(i, 25)
        out.append(MissionItem(seq=i + 1, frame=6, command=16, autocontinue=1,
                               x=int(round((lat0 + row * 4e-5) * 1e7)),
                               y=int(round((lon0 + col * 4e-5) * 1e7)), z=30.0))
    return out


def main():
    url, sizes, runs = sys.argv[1], [int(x) for x in sys.argv[2].split(",")], int(sys.argv[3])
    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    sdk = mavsdk.Mavsdk(cfg)
    result = sdk.add_any_connection(url)
    if result != mavsdk.ConnectionResult.SUCCESS:
        sys.exit("mavsdk: connecting to %s: %s" % (url, result))
    system = sdk.first_autopilot(30.0)
    if system is None:
        sys.exit("mavsdk: no autopilot on %s" % url)
    mission = MissionRaw(system)
    time.sleep(2.0)
    for n in sizes:
        wire = items(n, (-35.363261, 149.165230))
        for _ in range(runs):
            t0 = time.monotonic()
            out = {"client": "mavsdk", "items": n}
            try:
                mission.upload_mission(wire)
            except mavsdk.MavsdkError as e:
                out["error"] = str(e).split(";")[0]
            out["ms"] = round((time.monotonic() - t0) * 1e3, 2)
            print(json.dumps(out), flush=True)
            time.sleep(0.3)
    sdk.destroy()


if __name__ == "__main__":
    main()
