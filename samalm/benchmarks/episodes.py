"""Run benchmark episodes through the real runtime and read per-step timings from the records.

:func:`run_runtime` starts a router and the fake LLM server (TEST DOUBLE, fixed latency) with
``samalm.runtime.launcher.LocalStack``, then runs each seed with ``run_episode``: one simulator
and one process per robot, talking over Zenoh exactly as in an evaluation. Timings come from
the simulator's own per-step trace in the record (``decisions[i]["sim"]``): ``wait_s`` is from
publishing the observations to holding every command, ``env_step_s`` the physics step.

:func:`step_timings` is pure (record in, rows out), so tests can check it on any record.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

from samalm.config import Config

__all__ = ["EpisodeRun", "StepTiming", "fake_server_stats", "run_one", "run_runtime",
           "step_timings"]


class StepTiming(msgspec.Struct, frozen=True):
    step: int
    wall_s: float  # observations published -> every command in -> env stepped
    wait_s: float
    rounds: int  # rounds the leader ran (0: no trace, e.g. a non-deciding step)
    degraded: bool  # some command was a fallback/own proposal/late, not the decision


class EpisodeRun(msgspec.Struct):
    seed: int
    status: str
    steps: list[StepTiming]
    wall_s: float  # whole episode incl. process start-up and shutdown
    messages: dict[str, Any] | None = None
    cpu: dict[str, Any] | None = None  # CPU / run-queue ms per step by role (benchmarks.cpu)
    error: str = ""
    anatomy: list[Any] = []  # benchmarks.anatomy.StepAnatomy, one per step
    ticks: list[Any] = []  # real time: benchmarks.realtime.TickRow, one per tick


def step_timings(record: Any) -> list[StepTiming]:
    """One row per simulator step that has the simulator's timing."""
    out: list[StepTiming] = []
    for d in record.decisions:
        sim = d.get("sim") or {}
        if "wait_s" not in sim:
            continue
        cmds = d.get("commands") or {}
        degraded = bool(d.get("sim_fallback") or d.get("missing")) or any(
            str(c.get("source", "")).split("+")[0] != "decision" for c in cmds.values())
        rounds = len(d.get("rounds") or [])
        out.append(StepTiming(step=int(d.get("step", -1)),
                              wall_s=float(sim["wait_s"]) + float(sim.get("env_step_s", 0.0)),
                              wait_s=float(sim["wait_s"]), rounds=rounds, degraded=degraded))
    return out


def fake_server_stats(url: str) -> dict[str, Any]:
    """The fake server's counters (``GET /fake/stats``), or {} if unreachable."""
    import httpx

    try:
        return dict(httpx.get(url.rstrip("/") + "/fake/stats", timeout=5.0,
                              trust_env=False).json())  # a fake the benchmark started here
    except (httpx.HTTPError, ValueError):
        return {}


async def run_runtime(cfg: Config, seeds: list[int], *, latency: float,
                      count_messages: bool = False, out_dir: Path | None = None,
                      llm: str = "fake", cpu: bool = True, count_after: list[int] | None = None,
                      latencies: list[float] | None = None,
                      before_episode: Callable[[str], None] | None = None,
                      slots: int = 0) -> tuple[list[EpisodeRun], dict[str, Any]]:
    """Run ``seeds`` one after another through the runtime; returns the runs and fake stats.

    ``llm``: "fake" (the TEST DOUBLE with ``latency`` seconds per answer), "none" (for the
    non-LLM methods), or what ``LocalStack`` takes besides ("embedded", a base URL).
    ``latencies``: robot i's LLM answers after ``latencies[i]`` instead (the last value
    repeats; ``benchmarks.setup.with_robot_latencies``). ``count_after``: seeds run once more
    on the same stack afterwards, with the message counter and without CPU sampling; their
    runs follow those of ``seeds``. ``before_episode(llm_url)``: called (in a thread) before
    each of ``seeds`` starts, to script the fake server's faults for it. ``slots``: the fake
    serves that many calls at once and queues the rest (0: any number).
    """
    from samalm.runtime.launcher import LocalStack

    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="samalm-bench-")
        out_dir = Path(tmp.name)
    stack = LocalStack(cfg, None if llm == "none" else llm, log_dir=out_dir / "logs",
                       fake_latency=latency, fake_slots=slots)
    runs: list[EpisodeRun] = []
    stats: dict[str, Any] = {}
    try:
        await asyncio.to_thread(stack.start)
        try:
            if latencies and stack.llm_url:
                from samalm.benchmarks.setup import with_robot_latencies

                cfg = with_robot_latencies(cfg, stack.llm_url, latencies)
            for seed in seeds:
                if before_episode is not None and stack.llm_url:
                    await asyncio.to_thread(before_episode, stack.llm_url)
                runs.append(await run_one(cfg, seed, stack, out_dir, count_messages, cpu))
            if stack.llm_url and llm == "fake":  # before count_after: the timed runs' counts
                stats = await asyncio.to_thread(fake_server_stats, stack.llm_url)
            for seed in count_after or []:
                runs.append(await run_one(cfg, seed, stack, out_dir, True, False))
        finally:
            await asyncio.shield(asyncio.to_thread(stack.stop))
    finally:
        if tmp is not None:
            tmp.cleanup()
    return runs, stats


async def run_one(cfg: Config, seed: int, stack: Any, out_dir: Path, count: bool,
                  cpu: bool) -> EpisodeRun:
    """Episode ``seed`` through the processes' ``stack.connect`` endpoints and its
    ``stack.llm_url`` (a started ``LocalStack``, or anything with the two attributes, such as
    the same stack reached through a delay proxy); ``count``: count its Zenoh messages;
    ``cpu``: sample every process's CPU."""
    from samalm.benchmarks.counter import MessageCounter
    from samalm.benchmarks.cpu import CpuSampler, decision_walls
    from samalm.runtime.launcher import run_episode

    run = f"bench-{os.getpid()}-{seed}-{time.monotonic_ns() % 100000}"
    t0 = time.monotonic()
    # Sampling /proc costs CPU too: fewer samples for big teams.
    sampler = CpuSampler(period_s=max(0.05, 0.003 * cfg.sim.robots)) if cpu else None
    async with contextlib.AsyncExitStack() as stack_ctx:
        counter = await stack_ctx.enter_async_context(
            MessageCounter(stack.connect, run)) if count else None
        if sampler is not None:
            stack_ctx.enter_context(sampler)
        rec = await run_episode(cfg, seed, run=run, llm_url=stack.llm_url,
                                connect=stack.connect, out_dir=out_dir)
        if counter is not None:
            await asyncio.sleep(0.2)  # the last state/trace messages may still be on their way
    steps = step_timings(rec)
    cost = None
    if sampler is not None:
        walls = decision_walls(rec)
        marks = sorted(s for s in walls if s >= 1)
        if len(marks) >= 2:
            cost = sampler.cost(walls[marks[0]], walls[marks[-1]], marks[-1] - marks[0])
    from samalm.benchmarks.anatomy import step_anatomy
    from samalm.benchmarks.realtime import tick_rows

    ticks = tick_rows(rec) if cfg.runtime.mode == "realtime" \
        else []
    return EpisodeRun(seed=seed, status=rec.status, steps=steps, wall_s=time.monotonic() - t0,
                      messages=counter.per_step(len(steps)) if counter is not None else None,
                      cpu=cost, error=rec.error, anatomy=step_anatomy(rec), ticks=ticks)
