"""``samalm bench soak``: does a long run stay the same size and speed?

What an engineer asks before leaving a fleet's processes running for hours: after thousands
of steps, has a robot process (or the simulator, the router, the LLM server) grown, kept
files or threads open, or slowed down? One batch of ``--episodes`` episodes of ``--steps``
steps each goes through ONE set of long-lived simulator and robot processes (the shape of
``samalm up`` running one long episode, and of ``eval --batch``), against one router and the
fake LLM server (TEST DOUBLE) answering after ``--latency`` seconds. The arena grows with
``--steps`` (:func:`soak_radius`) so that no robot can reach its goal before the last step;
humans walk on the same circle and re-target when they arrive, so the crossing in the middle
still happens, once per episode.

A sampler thread (``benchmarks.cpu.CpuSampler`` with ``series``) reads every process's
resident set, open files and threads, and its CPU, every ``--sample-s``. Each sample is
placed at the steps done by then (the leader's decision stamps in the records). Growth is the
least-squares slope of resident set against steps over the samples after the first tenth of
the steps (start-up: imports, the HTTP stack loaded on the first call, allocator arenas), in
KiB per 1 000 steps; speed is the step wall time and the CPU per step in the first and the
last tenth of the steps.

:func:`summarize` is pure (samples and stamps in, figures out), so tests check it on
constructed series:

>>> soak_radius(100, dt=0.25, v_max=1.5)
22.5
"""

from __future__ import annotations

import bisect
import math
import tempfile
import time
from pathlib import Path
from typing import Any

from samalm.benchmarks.cpu import ROLES, window_cost
from samalm.benchmarks.setup import bench_config, describe, pick_seeds
from samalm.benchmarks.stats import machine, median
from samalm.config import ROBOT_TYPES
from samalm.errors import ConfigError

__all__ = ["run_soak", "slope", "soak_radius", "summarize"]

WARMUP_SHARE = 0.1  # the first tenth of the steps is start-up, not growth

Series = list[tuple[float, dict[int, tuple[int, int, int]]]]


def soak_radius(steps: int, *, dt: float, v_max: float) -> float:
    """A circle radius whose crossing takes the fastest robot at least ``1.2 x steps`` steps
    (pure): robots start on the circle with their goal opposite, 2 r away."""
    return round(0.6 * steps * v_max * dt, 2)


def slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of ys against xs; 0 with fewer than two distinct xs (pure).

    >>> slope([0, 1, 2, 3], [10, 12, 14, 16])
    2.0
    """
    n = len(xs)
    if n < 2:
        return 0.0
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0:
        return 0.0
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx


def _tenth(values: list[float], last: bool) -> list[float]:
    k = max(1, len(values) // 10)
    return values[-k:] if last else values[:k]


def summarize(series: Series, roles: dict[int, str], walls: list[float],
              step_walls_s: list[float], cpu_samples: list[Any] | None = None
              ) -> dict[str, Any]:
    """Growth and drift figures of a soak (pure).

    ``series``: the sampler's (wall time, {pid: (rss KiB, fds, threads)}); ``roles``: pid ->
    role; ``walls``: every measured step's decision stamp (time.time()), in order;
    ``step_walls_s``: each measured step's wall time, in the same order; ``cpu_samples``: the
    sampler's schedstat samples, for the CPU per step of the first and last tenth.
    """
    walls = sorted(walls)
    total = len(walls)
    if total == 0:  # no step was decided (nothing to place the samples at)
        return {"steps_measured": 0, "warmup_steps": 0, "step_ms_first_tenth": None,
                "step_ms_last_tenth": None, "processes": {}}
    warm = math.ceil(WARMUP_SHARE * total)
    per_pid: dict[int, list[tuple[int, int, int, int]]] = {}  # (steps done, rss, fds, threads)
    for t, snap in series:
        done = bisect.bisect_right(walls, t)
        if done < warm or t > walls[-1]:
            continue  # start-up, or the processes already leaving after the last step
        for pid, (rss, fds, threads) in snap.items():
            per_pid.setdefault(pid, []).append((done, rss, fds, threads))
    processes: dict[str, dict[str, Any]] = {}
    for pid, pts in sorted(per_pid.items()):
        role = roles.get(pid, "other")
        if role not in ROLES:
            continue  # the sampler's own helpers, if any
        growth = 1000.0 * slope([float(p[0]) for p in pts], [float(p[1]) for p in pts])
        first, last = pts[0], pts[-1]
        one = {"pid": pid, "samples": len(pts), "steps_seen": [first[0], last[0]],
               "rss_mib": [round(first[1] / 1024, 1), round(last[1] / 1024, 1)],
               "growth_kib_per_1k_steps": round(growth, 1),
               "fds": [first[2], last[2]], "threads": [first[3], last[3]]}
        agg = processes.setdefault(role, {"processes": 0, "worst": one, "fds_max": [0, 0],
                                          "threads_max": [0, 0]})
        agg["processes"] += 1
        if growth > agg["worst"]["growth_kib_per_1k_steps"]:
            agg["worst"] = one
        for key, i in (("fds_max", 2), ("threads_max", 3)):
            agg[key] = [max(agg[key][0], first[i]), max(agg[key][1], last[i])]
    early, late = _tenth(step_walls_s, False), _tenth(step_walls_s, True)
    out: dict[str, Any] = {
        "steps_measured": total, "warmup_steps": warm,
        "step_ms_first_tenth": round(1000 * median(early), 2) if early else None,
        "step_ms_last_tenth": round(1000 * median(late), 2) if late else None,
        "processes": processes,
    }
    if early and late and median(early) > 0:
        out["step_drift"] = round(median(late) / median(early), 3)
    if cpu_samples and total >= 20:
        k = max(2, total // 10)
        a = _cpu_window(cpu_samples, roles, walls, 0, k)
        b = _cpu_window(cpu_samples, roles, walls, total - k, total)
        if a and b:
            out["cpu_ms_per_step_first_tenth"] = a["cpu_ms_per_step"]
            out["cpu_ms_per_step_last_tenth"] = b["cpu_ms_per_step"]
    return out


def _ending(m: Any) -> str:
    """How an episode ended: a collision or every robot arriving ends one early."""
    if m.collision_human:
        return "collision (human)"
    if m.collision_robot or m.collision:
        return "collision (robots)"
    return "timeout" if m.timeout else ("success" if m.success else "other")


def _cpu_window(samples: list[Any], roles: dict[int, str], walls: list[float], lo: int,
                hi: int) -> dict[str, Any] | None:
    """CPU per step between the first and the last sample taken during steps lo..hi-1, over
    the steps stamped between those two samples (not over hi - lo: with a sample a second,
    the samples cover only part of a tenth's steps)."""
    inside = [ts for ts, _ in samples if walls[lo] <= ts <= walls[hi - 1]]
    if len(inside) < 2:
        return None
    steps = bisect.bisect_right(walls, inside[-1]) - bisect.bisect_right(walls, inside[0])
    return window_cost(samples, roles, inside[0], inside[-1], steps) if steps > 0 else None


async def run_soak(*, robots: int = 5, steps: int = 300, episodes: int = 10,
                   latency: float = 0.0, rounds: int = 1, method: str = "samalm",
                   preset: str = "default", extra: list[str] | None = None,
                   sample_s: float = 1.0, out_dir: Path | None = None) -> dict[str, Any]:
    """The soak's figures (module docstring); ``out_dir`` keeps the records and logs."""
    import asyncio

    from samalm.benchmarks.cpu import CpuSampler, decision_walls
    from samalm.benchmarks.episodes import step_timings
    from samalm.runtime.agent import LLM_METHODS
    from samalm.runtime.launcher import LocalStack, run_episodes

    if robots < 2:
        raise ConfigError("--robots: a soak needs 2 robots at least (its steps are placed by "
                          "the leader's decision stamps)")
    if not 0.05 <= sample_s <= 60:
        raise ConfigError(f"--sample-s: must be in [0.05, 60], got {sample_s}")
    base = bench_config(robots=robots, rounds=rounds, steps=steps, method=method,
                        preset=preset, extra=extra)
    v_max = max(t.v_pref for t in ROBOT_TYPES.values())
    radius = max(base.sim.circle_radius, soak_radius(steps, dt=base.sim.dt, v_max=v_max))
    # The caller's own --set items come last, so a circle_radius of theirs wins.
    cfg = bench_config(robots=robots, rounds=rounds, steps=steps, method=method, preset=preset,
                       extra=[f"sim.circle_radius={radius}", *(extra or [])])
    # Each try is a whole episode of the goal policy in this process (0.2-0.3 ms a step):
    # few tries for long episodes, and the longest-lasting seeds if none lasts them all.
    seeds = pick_seeds(cfg, episodes, steps, tries=max(episodes + 4, min(200, 20000 // steps)))
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="samalm-soak-")
        out_dir = Path(tmp.name)
    llm = "fake" if method in LLM_METHODS else None
    stack = LocalStack(cfg, llm, log_dir=out_dir / "logs", fake_latency=latency)
    t0 = time.monotonic()
    try:
        await asyncio.to_thread(stack.start)
        try:
            with CpuSampler(period_s=sample_s, refresh_s=sample_s, series=True) as sampler:
                records = await run_episodes(
                    cfg, seeds, run=f"soak-{time.monotonic_ns() % 10**8}",
                    llm_url=stack.llm_url, connect=stack.connect, out_dir=out_dir)
        finally:
            await asyncio.shield(asyncio.to_thread(stack.stop))
    finally:
        if tmp is not None:
            tmp.cleanup()
    wall_s = time.monotonic() - t0
    walls: list[float] = []
    step_walls: list[float] = []
    degraded = 0
    for rec in records:
        # Step 0 is a cold start in every episode. In real time the simulator's steps have
        # no wait of their own (the period sets them): only the stamps place the samples.
        walls += [w for step, w in decision_walls(rec).items() if step != 0]
        for s in step_timings(rec):
            if s.step != 0:
                step_walls.append(s.wall_s)
                degraded += s.degraded
    figures = summarize(sampler.series or [], sampler.roles, walls, step_walls,
                        sampler.samples)
    return {
        "bench": "soak", **describe(cfg), "latency_s": latency, "rounds": rounds,
        "steps_per_episode": steps, "circle_radius": cfg.sim.circle_radius,
        "episodes": [{"seed": r.seed, "status": r.status, "steps": len(r.decisions),
                      "ended": _ending(r.metrics)} for r in records],
        "wall_s": round(wall_s, 1), "sample_s": sample_s, "degraded_steps": degraded,
        **figures, "machine": machine(),
    }
