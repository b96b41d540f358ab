#!/usr/bin/env python3
"""Cuts the fuzz targets' seed corpora (tests/fuzz/seeds/TARGET/) from real
autopilot tlogs and the repository's own files.

usage: make_seeds.py --copter TLOG --plane TLOG --px4 TLOG --signed TLOG
                     [--queue events.jsonl] [--audit audit.jsonl]

The tlogs are the ones the real-autopilot tests write (`just test-ardupilot`,
`just test-px4`: /tmp/mxd-tests/*-copter-arducopter-*/flight.tlog and
alike). Each seed is small: a few kilobytes of frames around the start of
the link, a mission upload and a download, so the committed corpora stay
well under a megabyte.
"""
import argparse
import os
import shutil
import struct

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OUT = os.path.join(ROOT, "tests", "fuzz", "seeds")
MISSION_IDS = {39, 40, 41, 44, 45, 47, 51, 73}


def records(path):
    data = open(path, "rb").read()
    at = 0
    while at + 10 <= len(data):
        ts = data[at:at + 8]
        rest = data[at + 8:]
        n = rest[1]
        if rest[0] == 0xFD:
            size = 10 + n + 2 + (13 if rest[2] & 1 else 0)
            msg_id = rest[7] | rest[8] << 8 | rest[9] << 16
            sysid, compid = rest[5], rest[6]
        elif rest[0] == 0xFE:
            size = 6 + n + 2
            msg_id, sysid, compid = rest[5], rest[3], rest[4]
        else:
            return
        yield ts, rest[:size], msg_id, sysid, compid
        at += 8 + size


def write(target, name, data):
    d = os.path.join(OUT, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def tlog_slice(recs, start, count):
    return b"".join(ts + frame for ts, frame, *_ in recs[start:start + count])


def mission_seeds(name, recs):
    """The vehicle's side of the first upload and the first download, as
    bare frames (no timestamps: between frames they would fire timeouts)."""
    mission = [(f, i, s, c) for _, f, i, s, c in recs if i in MISSION_IDS]
    vehicle = [f for f, i, s, c in mission if c == 1][:120]
    ours = [f for f, i, s, c in mission if c == 191]
    items = sum(1 for f in ours if (f[7] | f[8] << 8) == 73)
    size = min(63, max(1, items // 2))
    # Upload (machine 0, mission list, window 0); download (1) with a
    # window of 8; clear (2).
    write("mission_protocol", f"{name}-upload", bytes([0, size]) + b"".join(vehicle))
    write("mission_protocol", f"{name}-download", bytes([1 | 8 << 4, 0]) + b"".join(vehicle))
    write("mission_protocol", f"{name}-clear", bytes([2, 0]) + b"".join(vehicle[:8]))


def main():
    p = argparse.ArgumentParser()
    for k in ("copter", "plane", "px4", "signed"):
        p.add_argument("--" + k, required=True)
    p.add_argument("--queue")
    p.add_argument("--audit")
    a = p.parse_args()
    shutil.rmtree(OUT, ignore_errors=True)
    for name in ("copter", "plane", "px4", "signed"):
        recs = list(records(getattr(a, name)))
        write("frame_ingest", f"{name}-start", tlog_slice(recs, 0, 40))
        write("frame_ingest", f"{name}-flight", tlog_slice(recs, len(recs) // 2, 40))
        # The same frames as a datagram stream, timestamps dropped.
        write("frame_ingest", f"{name}-stream",
              b"".join(f for _, f, *_ in recs[len(recs) // 3:len(recs) // 3 + 40]))
        if name != "signed":
            mission_seeds(name, recs)
    for d, target, exts in (
        ("config/missions", "mission_import", (".json", ".plan", ".waypoints")),
        ("tests/fixtures/missions", "mission_import", (".json", ".plan", ".waypoints")),
        ("crates/core/tests/fixtures", "mission_import", (".json", ".plan", ".waypoints")),
        ("config", "config_loader", (".toml",)),
        ("tests/fixtures", "config_loader", (".toml",)),
    ):
        full = os.path.join(ROOT, d)
        for f in sorted(os.listdir(full)) if os.path.isdir(full) else []:
            path = os.path.join(full, f)
            if f.endswith(exts) and os.path.getsize(path) <= 24_000:
                write(target, f, open(path, "rb").read())
    for path, target in ((a.queue, "queue_reader"), (a.audit, "audit_reader")):
        if path:
            lines = open(path, "rb").read().splitlines(keepends=True)
            write(target, "real-head", b"".join(lines[:12]))
            write(target, "real-torn", b"".join(lines[:6]) + lines[6][: len(lines[6]) // 2] if len(lines) > 6 else b"")
    feed = [
        b'{"v":1,"track_id":7,"class":"vehicle","confidence":0.82,'
        b'"position":{"kind":"at","lat_deg":-35.3621,"lon_deg":149.1651},'
        b'"seen_unix_ms":1798156800000}\n',
        b'{"v":1,"track_id":8,"class":"person","confidence":1.0,'
        b'"position":{"kind":"bearing_range","bearing_deg":270.5,"range_m":120},'
        b'"seen_unix_ms":1798156799000}\n\n{"v":2}\n',
    ]
    for i, line in enumerate(feed):
        write("detection_feed", f"line-{i}", line)


if __name__ == "__main__":
    main()
