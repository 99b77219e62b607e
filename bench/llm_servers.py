"""Benchmark: decisions per second of the embedded model, one server or one per worker.

A 135M model's matrices are too small to keep two threads busy, so on a 2-core machine two
llama.cpp servers at one thread each may serve more decisions per second than one server at
two threads, when two workers (two eval episodes, two sweeps) keep them both busy. This
measures it on this machine: each layout "SxT" starts S embedded servers at T threads, and W
workers (default 2) make decisions at once, worker i on server i mod S. The layouts run
alternately (a b b a ...), each run on fresh servers with one warm-up decision per worker.

Prints readable lines, then one JSON line: per layout and run, the wall time, decisions per
second, and each decision's answer; and whether every layout gave the same answers (the
thread count splits a matrix product's rows between threads, not a dot product, so greedy
answers should not depend on it).

Usage: ``python bench/llm_servers.py [--layouts 1x2,2x1] [--workers 2] [--decisions 4]
[--repeat 2]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import statistics
import sys
import time
from contextlib import ExitStack
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from llm_decision import _obs  # bench/ is not a package: its own folder is on the path

from samalm.config import LLMConfig
from samalm.core.world_model import build_world_model, render_text
from samalm.deadline import Deadline
from samalm.llm.actor import LLMActor
from samalm.llm.client import LLMClient
from samalm.llm.embedded import EmbeddedServer
from samalm.logs import configure_logging


def parse_layout(text: str) -> tuple[int, int]:
    """ "2x1" -> (2 servers, 1 thread each).

    >>> parse_layout("2x1")
    (2, 1)
    >>> parse_layout("0x2")
    Traceback (most recent call last):
    ...
    ValueError: layout '0x2': expected SxT with S, T >= 1
    """
    try:
        s, t = (int(x) for x in text.lower().split("x"))
    except ValueError:
        s = t = 0
    if s < 1 or t < 1:
        raise ValueError(f"layout {text!r}: expected SxT with S, T >= 1")
    return s, t


async def _decide(actor: LLMActor, texts: list) -> tuple[list[float], list]:
    lat, answers = [], []
    for obs, text in texts:
        t0 = time.monotonic()
        r = await actor.propose(obs, text, None, Deadline.after(300))
        lat.append(time.monotonic() - t0)
        a = r.raw_action or r.action
        answers.append([round(a.vx, 4), round(a.vy, 4)] if r.ok else None)
    return lat, answers


async def _all(urls: list[str], per_worker: list[list], warm: tuple) -> tuple[float, list]:
    """Every worker's warm-up first (each server's first call is cold), then the timed part."""
    clients = [LLMClient(LLMConfig(base_url=urls[i % len(urls)], dialect="auto",
                                   timeout_s=300.0, retries=0), name=f"bench{i}")
               for i in range(len(per_worker))]
    async with contextlib.AsyncExitStack() as stack:
        for c in clients:
            await stack.enter_async_context(c)
        actors = [LLMActor(c, few_shot=True, fallback="stop") for c in clients]
        await asyncio.gather(*(a.propose(warm[0], warm[1], None, Deadline.after(300))
                               for a in actors))
        t0 = time.monotonic()
        pairs = zip(actors, per_worker, strict=True)
        out = await asyncio.gather(*(_decide(a, texts) for a, texts in pairs))
        return time.monotonic() - t0, out


def run_layout(servers: int, threads: int, per_worker: list[list], warm: tuple) -> dict:
    with ExitStack() as stack:
        urls = [stack.enter_context(EmbeddedServer(n_threads=threads)).url
                for _ in range(servers)]
        wall, out = asyncio.run(_all(urls, per_worker, warm))
    lat = [x for w in out for x in w[0]]
    return {"layout": f"{servers}x{threads}", "wall_s": round(wall, 2), "decisions": len(lat),
            "decisions_per_s": round(len(lat) / wall, 4),
            "decision_s_p50": round(statistics.median(lat), 3),
            "answers": [w[1] for w in out]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layouts", default="1x2,2x1")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--decisions", type=int, default=4, help="per worker, after its warm-up")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    try:
        layouts = [parse_layout(x) for x in args.layouts.split(",")]
    except ValueError as exc:
        print(f"llm_servers: {exc}", file=sys.stderr)
        return 2
    if args.workers < 1 or args.decisions < 1 or args.repeat < 1:
        print("llm_servers: --workers, --decisions and --repeat must be >= 1", file=sys.stderr)
        return 2
    configure_logging("warning", json=True)
    obs = [_obs(i) for i in range(1 + args.workers * args.decisions)]
    texts = [(o, render_text(build_world_model(o, None, hints=True))) for o in obs]
    warm, rest = texts[0], texts[1:]
    per_worker = [rest[i::args.workers] for i in range(args.workers)]
    runs = []
    for r in range(args.repeat):
        order = layouts if r % 2 == 0 else layouts[::-1]
        for s, t in order:
            row = run_layout(s, t, per_worker, warm)
            row["run"] = r
            runs.append(row)
            print(f"run {r} layout {row['layout']}: {row['decisions']} decisions in "
                  f"{row['wall_s']} s, {row['decisions_per_s']} per s, "
                  f"p50 {row['decision_s_p50']} s", flush=True)
    by = {}
    for row in runs:
        by.setdefault(row["layout"], []).append(row["decisions_per_s"])
    same = len({json.dumps(row["answers"]) for row in runs}) == 1
    summary = {"bench": "llm_servers", "workers": args.workers,
               "decisions_per_worker": args.decisions,
               "decisions_per_s_median": {k: round(statistics.median(v), 4)
                                          for k, v in by.items()},
               "answers_identical": same, "runs": runs,
               "loadavg_1m": round(os.getloadavg()[0], 2), "cpus": os.cpu_count()}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
