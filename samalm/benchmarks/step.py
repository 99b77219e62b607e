"""``samalm bench step``: is a step as long as its LLM calls, and no longer?

N robots through the real runtime (router, simulator, N robot processes over Zenoh) against the
fake LLM server (TEST DOUBLE) answering every call after exactly ``latency`` seconds, with r
re-query rounds forced per step (:mod:`samalm.benchmarks.setup`). For each step after step 0:

* ``step_s``: simulator time from publishing the observations to holding all N commands,
  plus the physics step (medians over steps of all episodes);
* ``critical_path_s = rounds x calls_per_round x latency``: the LLM calls on the longest
  chain of dependent calls (actor, then an LLM critic when ``--critic llm|hybrid``); the
  robots' calls in a round are independent, so they can overlap;
* ``ratio = step_s / critical_path_s`` (median of the per-step ratios; >= 1 by construction);
* ``sequential_step_s``: the naive design, the same decision code with the robots called one
  after another in one process (:mod:`samalm.benchmarks.sequential`), same server and config;
  ``speedup = sequential_step_s / step_s``.

``latencies`` (``--latencies 0.3,0.1``): robot i's LLM answers after ``latencies[i]``, the last
value repeating (a team of LLMs of different speeds); the critical path then takes the slowest
robot's latency, so ``ratio`` says whether the team is slower than its slowest robot.

``slots`` (``--llm-slots K``): one LLM server that serves K calls at once and queues the rest,
as a GPU server with K sequences in its batch shared by the team; the critical path is then
``rounds x ceil(robots x calls_per_round / K) x latency`` (:func:`~samalm.benchmarks.setup.
calls_on_path`), the waves the server needs, so ``ratio`` says what the framework adds to a
server's queue.

The fake server's ``max_in_flight`` shows it served the robots' calls concurrently.
``anatomy_ms`` is where the time of a step goes (:mod:`samalm.benchmarks.anatomy`, medians
over the same steps): when the last robot began its proposal, when the last proposal, the last
bundle, the decision and the last command were ready.
"""

from __future__ import annotations

from typing import Any

from samalm.benchmarks.episodes import EpisodeRun, run_runtime
from samalm.benchmarks.setup import (
    bench_config,
    calls_on_path,
    calls_per_round,
    describe,
    pick_seeds,
    robot_latencies,
    with_robot_latencies,
)
from samalm.benchmarks.stats import machine, median, summary
from samalm.config import Config
from samalm.errors import ConfigError

__all__ = ["aggregate", "run_step", "startup_overhead"]


def startup_overhead(runs: list[EpisodeRun]) -> float | None:
    """Median seconds of an episode that are not its steps: starting 1 + N processes, their
    Zenoh sessions and liveliness, writing the record, stopping them (pure).

    >>> from samalm.benchmarks.episodes import StepTiming
    >>> startup_overhead([EpisodeRun(seed=0, status="completed", wall_s=3.0,
    ...                              steps=[StepTiming(0, 0.5, 0.5, 1, False)])])
    2.5
    """
    xs = [r.wall_s - sum(s.wall_s for s in r.steps) for r in runs if r.steps]
    return round(median(xs), 2) if xs else None


def aggregate(runs: list[EpisodeRun], latency: float, cpr: int) -> dict[str, Any]:
    """Medians over the steps (step 0 left out) of every run; pure."""
    walls, ratios, rounds, degraded = [], [], [], 0
    for run in runs:
        for s in run.steps:
            if s.step == 0:
                continue  # cold start: first HTTP connections, first imports on the path
            walls.append(s.wall_s)
            rounds.append(s.rounds)
            degraded += s.degraded
            cp = s.rounds * cpr * latency
            if cp > 0:
                ratios.append(s.wall_s / cp)
    med_rounds = median(rounds) if rounds else 0
    return {
        "step_s": round(median(walls), 4) if walls else None,
        "critical_path_s": round(med_rounds * cpr * latency, 4) if rounds else None,
        "ratio": round(median(ratios), 3) if ratios else None,
        "rounds_seen": sorted(set(rounds)),
        "steps_measured": len(walls),
        "degraded_steps": degraded,
        "step_ms": summary(walls, scale=1000.0, digits=2),
    }


async def run_step(*, robots: int, latency: float, rounds: int, steps: int = 12,
                   episodes: int = 1, seq_steps: int = 3, critic: str = "rule",
                   method: str = "samalm", preset: str = "default", inprocess: bool = True,
                   extra: list[str] | None = None, latencies: list[float] | None = None,
                   slots: int = 0) -> dict[str, Any]:
    if latency < 0:
        raise ConfigError(f"--latency: must be >= 0, got {latency}")
    if slots < 0:
        raise ConfigError(f"--llm-slots: must be >= 0 (0: no limit), got {slots}")
    if slots and latencies:
        raise ConfigError("--llm-slots and --latencies: one or the other (a shared server's "
                          "queue of mixed latencies has no simple critical path)")
    per = None
    if latencies:
        if method not in ("samalm", "ablation"):
            raise ConfigError(f"--latencies: for the methods whose robots call their own LLM "
                              f"(samalm, ablation), not {method!r}")
        per = robot_latencies(latencies, robots)
        latency = max(per)  # the critical path is the slowest robot's
    if episodes < 1:
        raise ConfigError(f"--episodes: must be >= 1, got {episodes}")
    cfg = bench_config(robots=robots, rounds=rounds, steps=steps, method=method, critic=critic,
                       preset=preset, extra=extra)
    cpr = calls_per_round(cfg)
    path = calls_on_path(cfg, slots)
    seeds = pick_seeds(cfg, episodes, steps)  # episodes that are not cut short by a collision
    runs, fake = await run_runtime(cfg, seeds, latency=latency, latencies=per, slots=slots)
    out: dict[str, Any] = {"bench": "step", "robots": robots, "latency_s": latency,
                           "rounds": rounds, "calls_per_round": cpr, **describe(cfg)}
    if per is not None:
        out["latencies_s"] = per
    if slots:
        out["llm_slots"] = slots
        out["calls_on_path"] = path
    out.update(aggregate(runs, latency, path))
    from samalm.benchmarks.anatomy import anatomy_medians
    from samalm.benchmarks.cpu import merge_costs

    out["anatomy_ms"] = anatomy_medians([a for r in runs for a in r.anatomy if a.step != 0])
    out["cpu"] = merge_costs([r.cpu for r in runs])
    out["episode_overhead_s"] = startup_overhead(runs)
    out["fake_max_in_flight"] = fake.get("max_in_flight")
    if slots:
        out["fake_max_waiting"] = fake.get("max_waiting")
    out["fake_requests"] = fake.get("chat_requests")
    out["episodes"] = [{"seed": r.seed, "status": r.status, "steps": len(r.steps),
                        "wall_s": round(r.wall_s, 2), **({"error": r.error} if r.error else {})}
                       for r in runs]
    if seq_steps > 0 and out["step_s"]:
        seq, conc = await _inprocess(cfg, seeds[0], latency, seq_steps + 1, inprocess, per,
                                     slots)
        out["sequential_step_s"] = seq
        out["speedup"] = round(seq / out["step_s"], 2) if seq else None
        out["inprocess_concurrent_step_s"] = conc
    else:
        out["sequential_step_s"] = None
        out["speedup"] = None
    out["machine"] = machine()
    return out


async def _inprocess(cfg: Config, seed: int, latency: float, steps: int, concurrent_too: bool,
                     latencies: list[float] | None = None, slots: int = 0
                     ) -> tuple[float | None, float | None]:
    """Median step wall time of the sequential (and concurrent) in-process loops, on a
    server of ``slots`` like the runtime's (the sequential loop uses one at a time)."""
    import asyncio

    from samalm.benchmarks.sequential import run_inprocess
    from samalm.llm.fake import FakeLLMServer

    server = FakeLLMServer(latency=latency, slots=slots)
    await server.start()
    try:
        url = f"http://127.0.0.1:{server.port}"
        if latencies:
            cfg = with_robot_latencies(cfg, url, latencies)
        seq = await run_inprocess(cfg, seed, url, steps=steps)
        conc = await run_inprocess(cfg, seed, url, steps=steps, concurrent=True) \
            if concurrent_too else []
    finally:
        await server.close()
        await asyncio.sleep(0)

    def med(rows: list[tuple[float, int]]) -> float | None:
        xs = [w for w, _ in rows[1:]]
        return round(median(xs), 4) if xs else None

    return med(seq), med(conc)
