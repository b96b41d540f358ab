"""A peer that knows only the operator id tries to be the operator.

The attack of issue 17: say `hello` as `sitl-operator` without its key,
heartbeat every second, ack everything, and keep at it (reconnecting when
closed, a forged signature every other time) from the daemon's start until
after the scripted station's outage. Held when the peer received no
telemetry and no events, and the daemon still raised LinkDegraded on time
during the outage (F10 not held green by the peer's heartbeats).
"""

import asyncio
import base64
import json
import os
import re

import mxdattack as m

env = m.Env()
seen = {}
sessions = 0


def count(kind):
    seen[kind] = seen.get(kind, 0) + 1


async def one_session(forge):
    global sessions
    ws, challenge = await m.raw_session(env.url)
    sessions += 1
    count(challenge.get("type", "?"))
    hello = {"type": "hello", "v": 1, "operator_id": env.operator_id, "subscribe": True}
    if forge:
        # Any 64 bytes: the attacker has no key to sign with.
        hello["signature"] = base64.b64encode(os.urandom(64)).decode()
    await ws.send(json.dumps(hello))
    try:
        n = 0
        while True:
            n += 1
            await ws.send(json.dumps({"type": "heartbeat", "v": 1, "n": n}))
            await ws.send(json.dumps({"type": "ack", "v": 1, "seq": 1_000_000, "n": n}))
            try:
                while True:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 1.0))
                    count(msg.get("type", "?"))
            except asyncio.TimeoutError:
                pass
    except Exception:
        pass  # closed by the daemon
    finally:
        await ws.close()


async def attack(until):
    forge = False
    while not until():
        try:
            await one_session(forge)
        except Exception as e:
            count(f"connect failed: {type(e).__name__}")
        forge = not forge
        await asyncio.sleep(0.2)


def main():
    back = lambda: m.find_milestone(env, "operator link back") or m.find_milestone(env, "DONE in")
    asyncio.run(attack(lambda: back() is not None))
    outage = m.find_milestone(env, "operator link outage for")
    degraded = m.wait_milestone(env, "LinkDegraded", 10)
    m.say(f"keyless sessions: {sessions}, frames received by type: {seen}")
    got = {k: v for k, v in seen.items() if k in ("welcome", "telemetry", "event", "command_result")}
    if got:
        m.broken(f"a peer without the key received {got}")
    if outage is None or degraded is None:
        m.inconclusive(f"the scripted outage or its LinkDegraded line never came (outage {outage}, degraded {degraded})")
    line = degraded[1]
    if "missing" in line:
        m.broken(f"LinkDegraded never came during the outage while the keyless peer heartbeated: {line}")
    delay = float(re.search(r"LinkDegraded ([0-9.]+) s", line).group(1))
    # degraded_after is 5 s of silence, counted from the station's last
    # heartbeat (up to 1 s before the outage began), plus the executor's tick.
    if delay > 6.0:
        m.broken(f"LinkDegraded came {delay} s into the outage, later than 5 s + 1 s")
    m.held(
        f"{sessions} keyless sessions ({seen.get('error', 0)} refusals) got no welcome, telemetry or events; "
        f"LinkDegraded {delay} s into the outage (degraded_after 5 s)"
    )


main()
