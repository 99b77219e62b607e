"""Round trip of one message between two processes over samalm's Zenoh transport.

    python bench/zenoh_rtt.py [--count 1000] [--gap-ms 5] [--mode client|peer] [--bytes 2000]

Starts a router (``samalm router``) on a free loopback port and an echo process, then sends
``--count`` messages from this process and times each until its echo comes back, one at a
time, ``--gap-ms`` apart (so that both sides go idle in between, as a robot does while its LLM
works). Both ends use :class:`samalm.runtime.transport.Transport`, so each message crosses the
same path as a bundle on the chain: zenoh's threads, the callback thread, the asyncio loop.
``--echo thread`` answers on the echo side's zenoh callback thread instead of its event loop,
which leaves out one of the two asyncio hand-overs. Prints one JSON line: p50/p90/p99 in ms.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from samalm.config import ZenohConfig
from samalm.runtime.transport import Transport


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _echo(endpoint: str, mode: str, on_thread: bool, run: str) -> None:
    t = await Transport.open(ZenohConfig(mode=mode, connect=[endpoint], listen=[]))
    try:
        if on_thread:
            import zenoh

            pub = t._session.declare_publisher(f"{run}/pong")
            t._declared.append(t._session.declare_subscriber(
                f"{run}/ping", zenoh.handlers.Callback(lambda s: pub.put(s.payload.to_bytes()))))
        else:
            t.subscribe(f"{run}/ping", lambda k, p: t.publish(f"{run}/pong", p))
        t.declare_token(f"{run}/echo-ready")
        await asyncio.sleep(3600)
    finally:
        await t.close()


async def _ping(endpoint: str, mode: str, count: int, gap_s: float, size: int, run: str
                ) -> list[float]:
    t = await Transport.open(ZenohConfig(mode=mode, connect=[endpoint], listen=[]))
    loop = asyncio.get_running_loop()
    ready, done = asyncio.Event(), asyncio.Event()
    rtts: list[float] = []
    sent = [0.0]

    def send() -> None:
        sent[0] = time.perf_counter()
        t.publish(f"{run}/ping", b"x" * size)

    def on_pong(_key: str, _payload: bytes) -> None:
        rtts.append(time.perf_counter() - sent[0])
        if len(rtts) >= count:
            done.set()
        else:
            loop.call_later(gap_s, send)

    try:
        t.watch_liveliness(f"{run}/echo-ready", lambda k, alive: alive and ready.set())
        t.subscribe(f"{run}/pong", on_pong)
        await asyncio.wait_for(ready.wait(), 30)
        await asyncio.sleep(0.5)  # the echo's subscriber reaches the router
        send()
        await asyncio.wait_for(done.wait(), 30 + count * (gap_s + 0.05))
    finally:
        await t.close()
    return rtts


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return round(s[min(len(s) - 1, int(q * len(s)))] * 1000.0, 3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--gap-ms", type=float, default=5.0)
    ap.add_argument("--bytes", type=int, default=2000)
    ap.add_argument("--mode", choices=("client", "peer"), default="client")
    ap.add_argument("--echo", choices=("loop", "thread"), default="loop")
    ap.add_argument("--role", choices=("ping", "echo"), default="ping", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default="", help=argparse.SUPPRESS)
    ap.add_argument("--run", default="", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.count < 20:
        print("zenoh_rtt: --count must be >= 20", file=sys.stderr)
        return 2
    if a.role == "echo":
        asyncio.run(_echo(a.endpoint, a.mode, a.echo == "thread", a.run))
        return 0
    run = f"rtt{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    me = [sys.executable, str(Path(__file__).resolve())]
    router = subprocess.Popen([sys.executable, "-m", "samalm.cli", "router", "--listen",
                               endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    echo = subprocess.Popen([*me, "--role", "echo", "--endpoint", endpoint, "--mode", a.mode,
                             "--echo", a.echo, "--run", run],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rtts = asyncio.run(_ping(endpoint, a.mode, a.count, a.gap_ms / 1000.0, a.bytes, run))
    finally:
        for p in (echo, router):
            p.terminate()
        for p in (echo, router):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    warm = rtts[10:]  # the first round trips open the routes
    print(json.dumps({"bench": "zenoh_rtt", "mode": a.mode, "echo": a.echo, "bytes": a.bytes,
                      "gap_ms": a.gap_ms, "n": len(warm),
                      "p50_ms": round(statistics.median(warm) * 1000.0, 3),
                      "p90_ms": _pct(warm, 0.9), "p99_ms": _pct(warm, 0.99)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
