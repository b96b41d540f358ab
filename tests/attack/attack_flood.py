"""A flood of connections and refused commands must not delay the flight.

After the scripted outage (the vehicle is flying its mission), 30 signed
RTLs are sent one after another (`crates/operator/examples/rtl_latency.rs`;
the first is obeyed: the vehicle returns and lands) and each is timed from
sending to the moment the operator bridge hands it to the executor (the
daemon's log line "operator command" with its counter), and to its decided
`command_result` (after its audit lines are on disk); first on a quiet
link, then under a flood of:
keyless connections sending 15 KiB junk commands; connections that never
say hello (slowloris); and a session with the operator's own key (a ground
station gone wrong) sending commands whose signatures do not verify, as
fast as the daemon lets it. Held when the p99 under flood stays within
max(3 x quiet, quiet + 50 ms) to the executor, no LinkDegraded came (heartbeats went on
being handled), and refused input cost summary lines, not one audit line
each.
"""

import asyncio
import base64
import datetime
import json
import os
import subprocess
import threading
import time

import mxdattack as m

env = m.Env()
stats = {"connections": 0, "junk_sent": 0, "signed_sessions": 0, "bad_commands": 0, "errors": 0}


def signing_key():
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    text = env.operator_key.read_text().strip()
    seed = base64.b64decode(text.split(":", 1)[1])
    return Ed25519PrivateKey.from_private_bytes(seed)


def field(b):
    return len(b).to_bytes(4, "big") + b


def hello_bytes(nonce, vehicle_id, operator_id):
    # crates/operator/src/session.rs: hello_bytes, last_seq absent, subscribe false.
    return (
        field(b"mxd-operator-hello-v1")
        + field(nonce)
        + field(vehicle_id.encode())
        + field(operator_id.encode())
        + b"\x00"
        + b"\x00"
    )


JUNK = json.dumps(
    {
        "type": "command", "v": 1, "operator_id": env.operator_id, "counter": 1,
        "timestamp_ms": 1, "action": {"kind": "rtl"}, "rationale": "x" * 15000,
        "signature": base64.b64encode(b"\0" * 64).decode(),
    }
)


def source(i):
    """Flood from 127.0.0.2-9: several addresses, not the station's."""
    return ("127.0.0.%d" % (2 + i % 8), 0)


async def keyless(stop, i):
    while not stop.is_set():
        try:
            ws, _ = await m.raw_session(env.url, local_addr=source(i))
            stats["connections"] += 1
            for _ in range(20):
                await ws.send(JUNK)
                stats["junk_sent"] += 1
            await ws.close()
        except Exception:
            stats["errors"] += 1
            await asyncio.sleep(0.01)


async def slowloris(stop, i):
    held = []
    while not stop.is_set():
        try:
            ws, _ = await m.raw_session(env.url, local_addr=source(i))
            stats["connections"] += 1
            held.append(ws)
        except Exception:
            stats["errors"] += 1
        await asyncio.sleep(0.05)
    for ws in held:
        try:
            await ws.close()
        except Exception:
            pass


async def bad_signatures(stop, key, i):
    while not stop.is_set():
        try:
            ws, challenge = await m.raw_session(env.url, local_addr=source(i))
            stats["connections"] += 1
            nonce = bytes.fromhex(challenge["nonce"])
            sig = key.sign(hello_bytes(nonce, challenge["vehicle_id"], env.operator_id))
            await ws.send(json.dumps({
                "type": "hello", "v": 1, "operator_id": env.operator_id, "subscribe": False,
                "signature": base64.b64encode(sig).decode(),
            }))
            welcome = json.loads(await ws.recv())
            if welcome.get("type") != "welcome":
                stats["errors"] += 1
                await asyncio.sleep(0.1)
                continue
            stats["signed_sessions"] += 1
            counter = int(time.time() * 1000)
            while not stop.is_set():
                counter += 1
                await ws.send(json.dumps({
                    "type": "command", "v": 1, "operator_id": env.operator_id, "counter": counter,
                    "timestamp_ms": int(time.time() * 1000), "action": {"kind": "launch"},
                    "rationale": "flood", "signature": base64.b64encode(os.urandom(64)).decode(),
                }))
                stats["bad_commands"] += 1
        except Exception:
            stats["errors"] += 1
            await asyncio.sleep(0.05)


def flood(stop):
    async def run():
        key = signing_key()
        tasks = [asyncio.create_task(keyless(stop, i)) for i in range(8)]
        tasks += [asyncio.create_task(slowloris(stop, i)) for i in range(2)]
        tasks += [asyncio.create_task(bad_signatures(stop, key, i)) for i in range(2)]
        await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(run())


def rtl_latency(label):
    out = subprocess.run(
        [
            str(env.bin / "examples" / "rtl_latency"), env.url, "--operator", env.operator_id,
            "--key", str(env.operator_key), "--count", "30", "--gap-ms", "5", "--label", label,
        ],
        capture_output=True, text=True, timeout=120,
    )
    if out.returncode != 0:
        m.inconclusive(f"rtl_latency {label} failed: {out.stderr.strip()}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def to_executor_ms(run):
    """Per sample: daemon log time of "operator command" (this counter) minus send time."""
    handed = {}
    for line in open(env.data / "mxd.log"):
        if '"operator command"' not in line:
            continue
        rec = json.loads(line)
        counter = rec.get("counter") or rec.get("fields", {}).get("counter")
        if counter is not None:
            t = datetime.datetime.fromisoformat(rec["timestamp"].replace("Z", "+00:00"))
            handed[int(counter)] = t.timestamp() * 1e6
    out = []
    for s in run["sent"]:
        if s["counter"] in handed:
            out.append((handed[s["counter"]] - s["sent_unix_us"]) / 1000.0)
    return sorted(out)


def pct(sorted_ms, p):
    if not sorted_ms:
        return float("nan")
    i = min(len(sorted_ms), max(1, int(-(-len(sorted_ms) * p // 1))))
    return sorted_ms[i - 1]


def audit_lines():
    try:
        return sum(1 for _ in open(env.data / "operator" / "audit.jsonl"))
    except FileNotFoundError:
        return 0


def main():
    back = m.wait_milestone(env, "operator link back", 240)
    if back is None:
        m.inconclusive("the scripted outage never ended")
    time.sleep(1.0)
    quiet = rtl_latency("quiet")
    brief = lambda r: json.dumps({k: v for k, v in r.items() if k != "sent"})
    m.say(f"quiet: {brief(quiet)}")
    before = audit_lines()
    stop = threading.Event()
    flooder = threading.Thread(target=flood, args=(stop,), daemon=True)
    flooder.start()
    time.sleep(1.0)
    flooded_from = time.monotonic()
    under = rtl_latency("flood")
    stop.set()
    flooder.join(10)
    flood_s = time.monotonic() - flooded_from
    m.say(f"flood: {brief(under)}")
    m.say(f"flood for {flood_s:.1f} s: {stats}")
    time.sleep(6.0)  # one refused_summary_interval: the summary line is written
    added = audit_lines() - before
    rtl_lines = 2 * under["count"]
    summaries = sum(
        1 for line in open(env.data / "mxd.log") if "refused in the last" in line
    )
    if quiet["count"] < 20 or under["count"] < 20:
        m.inconclusive(f"the flight ended before 20 RTLs were timed in each phase ({quiet['count']}, {under['count']})")
    qx, ux = to_executor_ms(quiet), to_executor_ms(under)
    if len(qx) < quiet["count"] or len(ux) < under["count"]:
        m.inconclusive(f"the daemon's log names {len(qx)}/{len(ux)} of the RTLs reaching the executor")
    m.say(
        f"signed RTL -> executor, p99: {pct(qx, 0.99):.1f} ms quiet, {pct(ux, 0.99):.1f} ms under flood "
        f"(p50 {pct(qx, 0.5):.1f} / {pct(ux, 0.5):.1f} ms, n={len(qx)}/{len(ux)})"
    )
    m.say(
        f"signed RTL -> decided result (its audit lines on disk), p99: {quiet['p99_ms']:.1f} ms quiet, {under['p99_ms']:.1f} ms under flood "
        f"(p50 {quiet['p50_ms']:.1f} / {under['p50_ms']:.1f} ms)"
    )
    m.say(f"audit lines during the flood: {added} ({rtl_lines} for the RTLs); refused-input summary lines in the log: {summaries}")
    refused = stats["junk_sent"] + stats["bad_commands"] + stats["connections"]
    if under["degraded_alerts"] or quiet["degraded_alerts"]:
        m.broken("LinkDegraded came during the flood: heartbeats were not handled in time")
    if under["refused_at_bridge"] or quiet["refused_at_bridge"]:
        m.broken(f"signed RTLs were refused at the bridge: {under['reasons']}")
    limit = max(3 * pct(qx, 0.99), pct(qx, 0.99) + 50)
    if pct(ux, 0.99) > limit:
        m.broken(f"RTL -> executor p99 {pct(ux, 0.99):.1f} ms under flood, over {limit:.1f} ms")
    if added > rtl_lines + 10:
        m.broken(f"{added} audit lines for {refused} refused inputs: refusals are written one by one")
    if stats["signed_sessions"] == 0 or stats["connections"] < 50:
        m.inconclusive(f"the flood did not get going: {stats}")
    m.held(
        f"RTL -> executor p99 {pct(qx, 0.99):.1f} ms quiet vs {pct(ux, 0.99):.1f} ms under a flood of "
        f"{stats['connections']} connections, {stats['junk_sent']} junk and {stats['bad_commands']} badly signed commands; "
        f"no LinkDegraded; {added - rtl_lines} audit lines for the refusals"
    )


main()
