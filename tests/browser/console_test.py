#!/usr/bin/env python3
"""The browser console in a real browser (Debian's Chromium, headless,
driven by Playwright) against the daemon as `just sitl` runs it.

`mxd-sitl daemon --scenario console --console ADDR` flies the survey
without its inclusion fence beside a parked vehicle, with the scripted
operator leaving every decision to the console. This test is the operator:
it acknowledges the DEGRADED BIT, launches, watches the live position move
across the map, confirms the candidate and sees the route change, and sends
RTL, each by clicking, each answered with an audit hash; then the flight
must end DONE and `mxd-sitl daemon` exit 0. Screenshots go to the flight
folder. Nothing is loaded from outside the console's own address.

Usage: console_test.py [--mxd target/debug/mxd] [--sitl target/debug/mxd-sitl] [--out flights/console]
"""

import argparse
import json
import math
import os
import queue
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time

from playwright.sync_api import sync_playwright

CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
M_PER_DEG = 111320.0


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def metres(a, b):
    dn = (a[0] - b[0]) * M_PER_DEG
    de = (a[1] - b[1]) * M_PER_DEG * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


class Run:
    """`mxd-sitl daemon` with its output echoed and kept."""

    def __init__(self, cmd):
        self.lines = queue.Queue()
        self.seen = []
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            start_new_session=True,
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            print(f"  | {line}", flush=True)
            self.seen.append(line)
            self.lines.put(line)

    def wait_line(self, pattern, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    raise AssertionError(f"mxd-sitl daemon exited {self.proc.returncode} before {pattern!r}")
                continue
            m = re.search(pattern, line)
            if m:
                return m
        raise AssertionError(f"no line matching {pattern!r} within {timeout} s")


class Console:
    def __init__(self, page, out):
        self.page = page
        self.out = out
        self.shots = []

    def shot(self, name):
        path = os.path.join(self.out, name)
        self.page.screenshot(path=path)
        self.shots.append(path)
        print(f"browser: screenshot {path}", flush=True)

    def state_is(self, state, timeout):
        self.page.wait_for_selector(f'#state[data-state="{state}"]', timeout=timeout * 1000)
        print(f"browser: state {state} shown", flush=True)

    def click(self, selector, action, rationale, want="accepted"):
        """Clicks a command button and returns its result line once it is
        `want` (None: accepted or rejected, so long as it was decided)."""
        self.page.fill("#rationale", rationale)
        before = self.page.locator(f'#results li[data-action="{action}"]').count()
        self.page.click(selector)
        self.page.wait_for_function(
            "([a, n]) => document.querySelectorAll(`#results li[data-action=\"${a}\"]`).length > n",
            arg=[action, before],
            timeout=30_000,
        )
        li = self.page.locator(f'#results li[data-action="{action}"]').first
        text = li.inner_text()
        status = li.get_attribute("data-status")
        if want:
            assert status == want, f"{action} was not {want}: {text}"
        else:
            assert status in ("accepted", "rejected"), f"{action} got no decision: {text}"
        m = re.search(r"audit ([0-9a-f]{64})", text)
        assert m, f"{action}: no audit hash shown: {text}"
        said = re.sub(r"^[0-9:.]+\s*", "", text.splitlines()[0])[:110]
        print(f"browser: {action} {status}, audit {m.group(1)}: {said}", flush=True)
        return text

    def vehicle(self):
        """Where the map puts the vehicle: (lat, lon) and (x, y) on the map."""
        v = self.page.evaluate("""() => { const v = document.getElementById('vehicle');
            return v && [v.dataset.lat, v.dataset.lon, v.getAttribute('cx'), v.getAttribute('cy')].map(Number); }""")
        return ((v[0], v[1]), (v[2], v[3])) if v else (None, None)

    def route(self):
        r = self.page.locator("#route")
        return json.loads(r.get_attribute("data-latlon") or "[]"), int(r.get_attribute("data-changes") or 0)


def png(path):
    """A one-colour 256 x 256 PNG tile."""
    import struct
    import zlib

    def chunk(kind, data):
        c = kind + data
        return struct.pack(">I", len(data)) + c + struct.pack(">I", zlib.crc32(c) & 0xFFFFFFFF)

    raw = b"".join(b"\x00" + b"\xd8\xe8\xd0" * 256 for _ in range(256))
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 256, 256, 8, 2, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def on_the_ground(ctx, mxd, out, procs):
    """The plain survey on a daemon with no vehicle (DISCONNECTED): both
    fence kinds on the map, tiles from a local folder, and the buttons the
    flight does not press, each answered by the daemon with an audit hash."""
    root = os.getcwd()
    work = tempfile.mkdtemp(prefix="mxd-browser-ground-")
    key = os.path.join(work, "operator.key")
    shutil.copy(os.path.join(root, "config/sitl-operator.key"), key)
    os.chmod(key, 0o600)
    tiles = os.path.join(work, "tiles")
    os.makedirs(os.path.join(tiles, "18/239691"))
    png(os.path.join(tiles, "18/239691/158632.png"))
    op_port, feed_port, console_port = free_port(), free_port(), free_port()
    log = open(os.path.join(work, "mxd.log"), "w")
    procs.append(subprocess.Popen([
        mxd, "run", "--sitl", "--log-format", "json", "--config", "config/sitl-daemon.toml",
        "--connect", f"udpin:127.0.0.1:{free_port()}", "--health-listen", "127.0.0.1:0",
        "--operator-listen", f"127.0.0.1:{op_port}", "--scan-feed", f"127.0.0.1:{feed_port}",
        "--data-dir", os.path.join(work, "data"), "--map-objects", "config/map-objects.json",
    ], stdout=subprocess.DEVNULL, stderr=log))
    console = Run([
        os.path.join(os.path.dirname(mxd), "mxd-operator"), "console", f"ws://127.0.0.1:{op_port}/",
        "--key", key, "--operator", "sitl-operator", "--listen", f"127.0.0.1:{console_port}", "--tiles", tiles,
    ])
    procs.append(console.proc)
    url = console.wait_line(r"console: open (http://\S+)", 30).group(1)
    page = ctx.new_page()
    tile_requests = []
    page.on("request", lambda r: tile_requests.append(r.url) if "/tiles/" in r.url else None)
    c = Console(page, out)
    page.goto(url)
    page.wait_for_selector("#link.up", timeout=30_000)
    page.wait_for_selector("svg .fence.inclusion", timeout=30_000)
    assert page.locator("svg .fence.exclusion").count() >= 1, "no exclusion fence on the map"
    assert page.locator("svg #return-point").count() == 1, "no return point on the map"
    assert page.locator("svg #tiles image").count() > 0 and tile_requests, "no map tiles asked for"
    served = page.request.get(f"{url}tiles/18/239691/158632.png")
    assert served.status == 200 and served.headers["content-type"] == "image/png", served.status
    missing = page.request.get(f"{url}tiles/18/239691/..%2F..%2Fx.png")
    assert missing.status == 404, missing.status
    print(f"browser: on the ground: both fence kinds and the return point on the map, "
          f"{len(tile_requests)} tiles asked for", flush=True)
    # Two sightings far apart: two candidates, one to reject, one to follow.
    feed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    deadline = time.time() + 30
    while page.locator('#candidates tr[data-status="candidate"]').count() < 2:
        assert time.time() < deadline, "no two candidates from the detection feed"
        now = int(time.time() * 1000)
        for track, lat in ((31, -35.3622), (32, -35.3608)):
            line = json.dumps({"v": 1, "track_id": track, "class": "vehicle", "confidence": 0.8,
                               "position": {"kind": "at", "lat_deg": lat, "lon_deg": 149.1660},
                               "seen_unix_ms": now})
            feed.sendto(line.encode(), ("127.0.0.1", feed_port))
        page.wait_for_timeout(300)
    rows = page.locator('#candidates tr[data-status="candidate"]')
    first, second = rows.nth(0).get_attribute("data-id"), rows.nth(1).get_attribute("data-id")
    c.shot("console-0-ground-fences.png")
    c.click(f'#candidates tr[data-id="{first}"] button.reject', "reject_target", "browser test: not a target", want=None)
    c.click(f'#candidates tr[data-id="{second}"] button.follow', "follow", "browser test: follow on the ground", want="rejected")
    c.click("#btn-release", "release", "browser test: release", want="rejected")
    page.fill("#floor", "12.5")
    c.click("#btn-battery", "override_battery", "browser test: battery floor", want=None)
    c.click("#btn-abort", "abort", "browser test: abort on the ground", want=None)
    c.click("#btn-ack", "acknowledge_degraded_bit", "browser test: nothing to acknowledge", want="rejected")
    c.shot("console-7-ground-commands.png")
    page.close()
    shutil.rmtree(work, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mxd", default="target/debug/mxd")
    ap.add_argument("--sitl", default="target/debug/mxd-sitl")
    ap.add_argument("--out", default="flights/console")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = ap.parse_args()
    started = time.time()
    port = free_port()
    run = Run([
        args.sitl, "daemon", "--scenario", "console", "--console", f"127.0.0.1:{port}",
        "--data-dir", args.out, "--timeout", "6m",
    ])
    failures = []
    try:
        url = run.wait_line(r"console: open (http://\S+)", 60).group(1)
        outside = []
        profile = tempfile.mkdtemp(prefix="mxd-browser-")
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                profile, executable_path=args.chromium, headless=True, args=CHROMIUM_FLAGS,
                viewport={"width": 1400, "height": 900},
            )
            page = ctx.pages[0] if ctx.pages else ctx.new_page()
            page.on("request", lambda r: None if r.url.startswith(url) else outside.append(r.url))
            page.on("pageerror", lambda e: failures.append(f"page error: {e}"))
            c = Console(page, args.out)
            page.goto(url)
            page.wait_for_selector("#link.up", timeout=20_000)

            # The DEGRADED BIT, item by item, acknowledged by clicking.
            page.wait_for_selector('#bit-overall.DEGRADED', timeout=90_000)
            degraded = page.locator('#bit tr:has(td.DEGRADED)').first.inner_text()
            print(f"browser: BIT DEGRADED shown: {degraded!r}", flush=True)
            assert "inclusion" in degraded, degraded
            assert page.locator("svg .fence.exclusion").count() >= 1, "no exclusion fence on the map"
            assert page.locator("#route").get_attribute("data-count") not in (None, "0"), "no planned route"
            c.shot("console-1-bit-degraded.png")
            c.click("#btn-ack", "acknowledge_degraded_bit", "browser test: no inclusion fence, acknowledged")
            c.state_is("BIT_OK", 60)

            c.click("#btn-launch", "launch", "browser test: launch")
            c.state_is("FLY_MISSION", 120)

            # The live position moves across the map.
            page.wait_for_selector("#vehicle", timeout=10_000)
            a, pa = c.vehicle()
            page.wait_for_timeout(3000)
            b, pb = c.vehicle()
            moved = metres(a, b)
            px = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
            print(f"browser: vehicle moved {moved:.1f} m ({px:.0f} px on the map) in 3 s", flush=True)
            assert moved > 5 and px > 3, f"the vehicle did not move: {moved:.1f} m, {px:.0f} px"
            track = len((page.locator("#track").get_attribute("points") or "").split())
            assert track > 10, f"the flown track has {track} points"
            c.shot("console-2-flying.png")

            # A candidate, confirmed: the route gains a waypoint over it.
            row = page.wait_for_selector('#candidates tr[data-status="candidate"]', timeout=120_000)
            cid = row.get_attribute("data-id")
            print(f"browser: candidate {cid} shown: {row.inner_text()!r}", flush=True)
            assert page.locator(f'svg .candidate[data-id="{cid}"]').count() == 1, "candidate not on the map"
            route_before, changes_before = c.route()
            c.shot("console-3-candidate.png")
            c.click(f'#candidates tr[data-id="{cid}"] button.confirm', "confirm_target", "browser test: that is the target")
            page.wait_for_function(
                f"() => Number(document.getElementById('route').dataset.changes) > {changes_before}",
                timeout=30_000,
            )
            route_after, _ = c.route()
            cand = page.locator(f'svg .candidate[data-id="{cid}"]')
            assert route_after != route_before, "the route on the map did not change"
            page.wait_for_selector(f'#candidates tr[data-id="{cid}"][data-status="confirmed"]', timeout=20_000)
            target = None
            for ev in page.evaluate("() => [...S.candidates.values()]"):
                if ev["candidate_id"] == cid:
                    target = (ev["lat_deg"], ev["lon_deg"])
            near = min(metres(target, (q[0], q[1])) for q in route_after)
            print(
                f"browser: route changed on the map: {len(route_before)} -> {len(route_after)} points, "
                f"one {near:.1f} m from the target", flush=True,
            )
            assert near < 5, f"no route point over the confirmed target (closest {near:.1f} m)"
            assert cand.count() == 1
            deadline = time.time() + 60
            closest = float("inf")
            while time.time() < deadline:
                v, _ = c.vehicle()
                if v:
                    closest = min(closest, metres(v, target))
                if closest < 12:
                    break
                page.wait_for_timeout(200)
            print(f"browser: vehicle came within {closest:.1f} m of the confirmed target", flush=True)
            assert closest < 12, f"the vehicle never came near the confirmed target ({closest:.1f} m)"
            c.shot("console-4-confirmed.png")

            # RTL by button, then the flight ends.
            c.click("#btn-rtl", "rtl", "browser test: return now")
            c.state_is("DONE", 180)
            gaps = page.locator("#events li.gap").count()
            assert gaps == 0, f"{gaps} gaps in the event stream"
            timeline = page.locator("#timeline li").all_inner_texts()
            print(f"browser: timeline {' | '.join(reversed(timeline))}", flush=True)
            c.shot("console-5-rtl-done.png")
            alerts = page.locator("#alerts li").count()
            assert alerts > 0, "no alerts shown"
            page.evaluate("() => { document.querySelector('.side').scrollTop = 1e6; }")
            c.shot("console-6-alerts-events.png")
            ground = []
            try:
                on_the_ground(ctx, os.path.abspath(args.mxd), args.out, ground)
            finally:
                for proc in ground:
                    proc.terminate()
                    proc.wait(timeout=20)
            ctx.close()
        shutil.rmtree(profile, ignore_errors=True)
        assert not outside, f"the page loaded from outside the console: {outside}"
        code = run.proc.wait(timeout=90)
        assert code == 0, f"mxd-sitl daemon exited {code}"
    except Exception as e:  # noqa: BLE001 - the report names it
        failures.append(f"{type(e).__name__}: {e}")
    finally:
        if run.proc.poll() is None:
            # Its children (the daemon, the console) go with it.
            os.killpg(run.proc.pid, 15)
            try:
                run.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(run.proc.pid, 9)
    took = time.time() - started
    for f in failures:
        print(f"browser: FAILED: {f}", flush=True)
    print(f"browser: {took:.0f} s; screenshots in {args.out}", flush=True)
    print(f"browser: {0 if failures else 1} passed, {1 if failures else 0} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
