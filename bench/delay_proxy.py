"""A TCP proxy that holds every byte for a fixed time each way: a slow link, in user space.

    python bench/delay_proxy.py --listen 127.0.0.1:PORT --to 127.0.0.1:ROUTER --delay-ms 5

These VMs' kernels have no ``netem`` qdisc (``tc qdisc add ... netem`` answers "Specified
qdisc kind is unknown"), so a link between hosts is emulated here: every accepted connection
gets its own connection to ``--to``, and each chunk read on one side is written to the other
``--delay-ms`` after it was read, in the order read (one queue and one writer per direction;
timers alone could reorder chunks that fall due in the same millisecond). Bandwidth is not
limited. asyncio's timers wake at millisecond granularity, so a chunk is held between the delay
and about one millisecond more; on SIGTERM or SIGINT the proxy prints one JSON line with the
chunks, bytes and the hold times it really gave (p50, p90, max), and each connection's bytes
in and out (``links``, in the order accepted), and exits 0.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
from collections import deque

__all__ = ["DelayLink", "main", "parse_hostport"]


def parse_hostport(text: str) -> tuple[str, int]:
    """``"127.0.0.1:7447"`` -> ``("127.0.0.1", 7447)`` (pure; ValueError if not HOST:PORT).

    >>> parse_hostport("127.0.0.1:7447")
    ('127.0.0.1', 7447)
    >>> parse_hostport("7447")
    Traceback (most recent call last):
    ...
    ValueError: expected HOST:PORT, got '7447'
    """
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


class DelayLink:
    """Accepts connections and pipes each to ``target`` with ``delay_s`` added each way."""

    def __init__(self, target: tuple[str, int], delay_s: float) -> None:
        self.target = target
        self.delay_s = delay_s
        self.chunks = 0
        self.bytes = 0
        self.holds: deque[float] = deque(maxlen=100_000)  # seconds each chunk really waited
        self.links: list[list[int]] = []  # per accepted connection: [bytes in, bytes out]
        self._tasks: set[asyncio.Task[None]] = set()

    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_r, up_w = await asyncio.open_connection(*self.target)
        except OSError:
            writer.close()
            return
        counts = [0, 0]
        self.links.append(counts)
        pipes = [asyncio.create_task(self._pipe(reader, up_w, counts, 0)),
                 asyncio.create_task(self._pipe(up_r, writer, counts, 1))]
        self._tasks.update(pipes)
        try:
            # Either side closing ends the connection, as a cut cable would.
            await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in pipes:
                t.cancel()
            for w in (writer, up_w):
                w.close()
            self._tasks.difference_update(pipes)

    async def _pipe(self, src: asyncio.StreamReader, dst: asyncio.StreamWriter,
                    counts: list[int], side: int) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, float, bytes]] = asyncio.Queue()

        async def writer() -> None:
            while True:
                read_at, due, data = await queue.get()
                wait = due - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                if not data:
                    return  # the source closed: pass it on after the delay
                self.holds.append(loop.time() - read_at)
                dst.write(data)
                await dst.drain()

        out = asyncio.create_task(writer())
        try:
            while True:
                data = await src.read(65536)
                now = loop.time()
                queue.put_nowait((now, now + self.delay_s, data))
                if not data:
                    break
                self.chunks += 1
                self.bytes += len(data)
                counts[side] += len(data)
            await out
        except (ConnectionError, OSError):
            pass
        finally:
            out.cancel()

    def stats(self) -> dict[str, float | int]:
        holds = sorted(self.holds)

        def pct(q: float) -> float:
            return round(holds[min(len(holds) - 1, int(q * len(holds)))] * 1e3, 3) if holds \
                else 0.0

        return {"delay_ms": round(self.delay_s * 1e3, 3), "chunks": self.chunks,
                "bytes": self.bytes, "hold_p50_ms": pct(0.5), "hold_p90_ms": pct(0.9),
                "hold_max_ms": round(holds[-1] * 1e3, 3) if holds else 0.0,
                "links": [list(c) for c in self.links]}


async def _serve(listen: tuple[str, int], link: DelayLink) -> None:
    server = await asyncio.start_server(link.handle, *listen)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    print(f"delay_proxy listening on {listen[0]}:{listen[1]}", file=sys.stderr, flush=True)
    async with server:
        await stop.wait()
        server.close()
        for t in list(link._tasks):
            t.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.gather(*link._tasks, return_exceptions=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, help="HOST:PORT to accept connections on")
    ap.add_argument("--to", required=True, help="HOST:PORT to forward them to")
    ap.add_argument("--delay-ms", type=float, required=True, help="one-way delay per direction")
    a = ap.parse_args(argv)
    try:
        listen, target = parse_hostport(a.listen), parse_hostport(a.to)
    except ValueError as exc:
        print(f"delay_proxy: {exc}", file=sys.stderr)
        return 2
    if not 0 <= a.delay_ms <= 10_000:
        print(f"delay_proxy: --delay-ms must be in [0, 10000], got {a.delay_ms}",
              file=sys.stderr)
        return 2
    link = DelayLink(target, a.delay_ms / 1e3)
    try:
        asyncio.run(_serve(listen, link))
    except OSError as exc:
        print(f"delay_proxy: cannot listen on {a.listen}: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"bench": "delay_proxy", **link.stats()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
