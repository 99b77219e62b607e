"""CPU of the fake LLM server (TEST DOUBLE) per chat request, as the benchmarks load it.

    python bench/fake_server_cpu.py [--robots 10] [--rounds 100] [--latency 0 0.02]

The fake sits in every benchmark figure (`bench step`'s "llm" CPU, its share of the 2 cores),
so its own cost is worth knowing apart from the framework's. For each ``--latency``, starts
``samalm llm fake`` as its own process, has ``--robots`` real LLM actors (the benchmark's
observations and world texts) call it together, ``--rounds`` times after 5 warm-up rounds,
and reads the server's CPU from ``/proc/<pid>/task/*/schedstat`` around them. Prints one JSON
line: microseconds of server CPU per request, and the wall time of a round, per latency.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cpu_ns(pid: int) -> int:
    total = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                total += int(f.read().split()[0])
        except (OSError, ValueError, IndexError):
            pass  # a thread that ended between the listing and the read
    return total


async def _measure(robots: int, rounds: int, latency: float) -> dict[str, float]:
    from samalm.benchmarks.setup import bench_config
    from samalm.deadline import Deadline
    from samalm.llm.client import LLMClient
    from samalm.runtime.agent import RobotAgent
    from samalm.sim.env import CrowdEnv
    from samalm.sim.policies import goal_policy

    cfg = bench_config(robots=robots)
    env = CrowdEnv(cfg.sim)
    prev = env.reset(0)
    obs, _, _ = env.step({r: goal_policy(o) for r, o in prev.items()})
    proc = subprocess.Popen([sys.executable, "-m", "samalm.cli", "llm", "fake", "--port", "0",
                             "--latency", str(latency)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        found = re.search(r"http://127\.0\.0\.1:\d+", proc.stdout.readline())
        if found is None:
            raise SystemExit("fake_server_cpu: the fake server did not print its URL")
        clients = [LLMClient(cfg.llm, name=f"r{r}", base_url=found.group(0)) for r in obs]
        agents = [RobotAgent(cfg, r, c) for r, c in zip(obs, clients, strict=True)]
        texts = [a.world_text(obs[a.id], prev[a.id]) for a in agents]

        async def one_round() -> None:
            await asyncio.gather(*(a.actor.propose(obs[a.id], t, None, Deadline.after(30))
                                   for a, t in zip(agents, texts, strict=True)))

        for _ in range(5):
            await one_round()
        c0, t0 = _cpu_ns(proc.pid), time.perf_counter()
        for _ in range(rounds):
            await one_round()
        c1, t1 = _cpu_ns(proc.pid), time.perf_counter()
        for c in clients:
            await c.aclose()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    return {"server_cpu_us_per_request": round((c1 - c0) / 1e3 / (robots * rounds), 1),
            "round_wall_ms": round((t1 - t0) * 1e3 / rounds, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=10, help="concurrent callers (default 10)")
    ap.add_argument("--rounds", type=int, default=100, help="measured rounds (default 100)")
    ap.add_argument("--latency", type=float, nargs="+", default=[0.0, 0.02],
                    help="fake answer latencies in seconds (default 0 0.02)")
    a = ap.parse_args(argv)
    if a.robots < 1 or a.rounds < 1 or any(x < 0 for x in a.latency):
        ap.error("--robots and --rounds must be >= 1, --latency >= 0")
    out: dict[str, Any] = {"bench": "fake_server_cpu", "robots": a.robots, "rounds": a.rounds}
    for lat in a.latency:
        out[f"latency_{lat:g}"] = asyncio.run(_measure(a.robots, a.rounds, lat))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
