"""``samalm bench latency``: observation-to-command round trip over Zenoh, zero-latency actor.

Through the real runtime with a non-LLM method (``goal``: straight to the goal, microseconds
of compute), the simulator's ``wait_s`` of each step is the round trip it waits for: publish
the observations -> router -> robot processes (decode, world step state, the leader's round
collection and decision, the decision down the chain) -> every command back -> router ->
simulator. With one robot that is one observation out and one command back.

Humans default to 0 and the arena to a 25 m circle, so that episodes run long (robots do not
arrive or collide early) and every step measures the same path; ``--set sim.humans=5`` adds
humans to the observations. Quote p50 and p90: these VMs stall 10-60 ms at random.
"""

from __future__ import annotations

from typing import Any

from samalm.benchmarks.episodes import run_runtime
from samalm.benchmarks.setup import bench_config, describe
from samalm.benchmarks.stats import machine, summary
from samalm.errors import ConfigError

__all__ = ["run_latency"]


async def run_latency(*, robots: int = 1, steps: int = 200, episodes: int = 1,
                      method: str = "goal", preset: str = "default",
                      extra: list[str] | None = None) -> dict[str, Any]:
    if method not in ("goal", "orca"):
        raise ConfigError(f"--method: {method!r} is not a zero-latency actor (goal, orca)")
    over = ["sim.humans=0", "sim.circle_radius=25.0", *(extra or [])]
    cfg = bench_config(robots=robots, steps=steps, method=method, preset=preset, extra=over)
    runs, _ = await run_runtime(cfg, list(range(episodes)), latency=0.0, llm="none")
    rtt = [s.wait_s for r in runs for s in r.steps if s.step != 0]
    stats = summary(rtt, scale=1000.0, digits=3)
    return {
        "bench": "latency", "robots": robots, **describe(cfg),
        "p50_ms": stats.get("p50"), "p90_ms": stats.get("p90"), "p99_ms": stats.get("p99"),
        "rtt_ms": stats,
        "degraded_steps": sum(s.degraded for r in runs for s in r.steps if s.step != 0),
        "episodes": [{"seed": r.seed, "status": r.status, "steps": len(r.steps),
                      "wall_s": round(r.wall_s, 2)} for r in runs],
        "machine": machine(),
    }
