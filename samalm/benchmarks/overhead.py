"""``samalm bench overhead``: what the framework costs per step when the LLM costs nothing.

The step benchmark's setup with the fake LLM answering at once (latency 0): every millisecond
of a step is then framework (observation fan-out, world model, prompt building, the HTTP
round trip to the fake server, critics, fusion, chain messages up and down, commands, the
physics step). A :class:`~samalm.benchmarks.counter.MessageCounter` on the run's namespace
counts the Zenoh messages (and bytes) per step by kind, in one more episode (the first seed)
after the timed ones: the counter is one more subscriber on the router and one more process
on the same cores, which no deployment has, so it must not sit inside the timed steps.
"""

from __future__ import annotations

from typing import Any

from samalm.benchmarks.episodes import run_runtime
from samalm.benchmarks.setup import bench_config, describe, pick_seeds
from samalm.benchmarks.stats import machine, median, summary
from samalm.benchmarks.step import startup_overhead
from samalm.errors import ConfigError

__all__ = ["merge_messages", "run_overhead"]

LLM_METHODS = ("samalm", "ablation", "centralized")


def merge_messages(per_run: list[dict[str, Any]], steps: list[int]) -> dict[str, Any]:
    """Per-step message figures over several runs, weighted by their steps (pure)."""
    total = sum(steps)
    if not per_run or total == 0:
        return {"messages": 0.0, "by_kind": {}, "kbytes": 0.0}
    kinds: dict[str, float] = {}
    for m, n in zip(per_run, steps, strict=True):
        for k, v in m["by_kind"].items():
            kinds[k] = kinds.get(k, 0.0) + v * n
    return {"messages": round(sum(m["messages"] * n for m, n in zip(per_run, steps,
                                                                     strict=True)) / total, 2),
            "by_kind": {k: round(v / total, 2) for k, v in kinds.items()},
            "kbytes": round(sum(m["kbytes"] * n for m, n in zip(per_run, steps,
                                                                 strict=True)) / total, 2)}


async def run_overhead(*, robots: int, rounds: int = 1, steps: int = 12, episodes: int = 1,
                       method: str = "samalm", preset: str = "default",
                       extra: list[str] | None = None) -> dict[str, Any]:
    if episodes < 1:
        raise ConfigError(f"--episodes: must be >= 1, got {episodes}")
    cfg = bench_config(robots=robots, rounds=rounds, steps=steps, method=method,
                       preset=preset, extra=extra)
    seeds = pick_seeds(cfg, episodes, steps)
    llm = "fake" if method in LLM_METHODS else "none"
    runs, fake = await run_runtime(cfg, seeds, latency=0.0, llm=llm, count_after=seeds[:1])
    runs, counted = runs[:len(seeds)], runs[len(seeds):]
    walls = [s.wall_s for r in runs for s in r.steps if s.step != 0]
    rounds_seen = sorted({s.rounds for r in runs for s in r.steps if s.step != 0})
    from samalm.benchmarks.cpu import merge_costs

    cpu = merge_costs([r.cpu for r in runs])
    msgs = merge_messages([r.messages for r in counted if r.messages],
                          [len(r.steps) for r in counted if r.messages])
    return {
        "bench": "overhead", "robots": robots, "rounds": rounds, **describe(cfg),
        "ms_per_step": round(1000 * median(walls), 2) if walls else None,
        "step_ms": summary(walls, scale=1000.0, digits=2),
        "ms_per_step_per_round": (round(1000 * median(walls) / max(1, rounds), 2)
                                  if walls else None),
        "messages_per_step": msgs["messages"],
        "messages": msgs,
        "cpu_ms_per_step": (cpu or {}).get("cpu_ms_per_step"),
        "runqueue_wait_ms_per_step": (cpu or {}).get("runqueue_wait_ms_per_step"),
        "rss_mib_max": (cpu or {}).get("rss_mib_max"),
        "episode_overhead_s": startup_overhead(runs),
        "rounds_seen": rounds_seen,
        "steps_measured": len(walls),
        "degraded_steps": sum(s.degraded for r in runs for s in r.steps if s.step != 0),
        "fake_requests": fake.get("chat_requests"),
        "note": ("messages: counted in one more, untimed episode of the first seed (the "
                 "counter is one more subscriber on the router); cpu: /proc schedstat of "
                 "every process, on a CPU and waiting for one"),
        "episodes": [{"seed": r.seed, "status": r.status, "steps": len(r.steps),
                      "wall_s": round(r.wall_s, 2)} for r in runs],
        "machine": machine(),
    }
