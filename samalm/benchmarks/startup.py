"""``samalm bench startup``: how long from launch until the team moves?

What an engineer asks before restarting a fleet, or before ``eval --batch 1`` pays it once
per episode. Each repeat does what ``samalm up`` does, from nothing: start the router and
the LLM server (the fake, TEST DOUBLE, answering at once), then the simulator and the robot
processes; the simulator publishes step 0 once every robot has joined (its liveliness
token), and step 0 is done when every command is in. A two-step episode, then everything
exits. Figures per repeat (``time.time()`` stamps; the record's ``published_wall``):

* ``stack_s``: the router and the LLM server listening (``--llm embedded``: llama.cpp with
  SmolLM2 loaded, on ``samalm up``'s CPU-sized budgets; ``--llm URL``: a server that is
  already running, so the router alone);
* ``join_s``: the simulator and robots launched -> step 0 published (every process has
  imported, opened its Zenoh session and declared itself);
* ``first_step_s``: step 0 (the first world model, LLM call and chain, with the code each
  robot imports on first use), and ``second_step_s`` for a warm one;
* ``moving_s``: launch -> step 0 done, the first moment the team moves;
* ``exit_s``: the last step done -> the record written and every process gone;
* ``cpu_ms``: each role's CPU (mean per process, and the sum over its processes) from its
  start to step 0's publish: what the processes' start-up costs the cores they share.

:func:`cpu_at` is pure:

>>> s = [(1.0, {7: (40_000_000, 0)}), (2.0, {7: (90_000_000, 0), 8: (30_000_000, 0)})]
>>> cpu_at(s, {7: "robot", 8: "robot"}, 2.5)
{'robot': {'processes': 2, 'mean': 60.0, 'sum': 120.0}}
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from samalm.benchmarks.cpu import CpuSampler, snapshot_at
from samalm.benchmarks.setup import bench_config, check_llm_url, describe
from samalm.benchmarks.stats import machine, median
from samalm.errors import ConfigError

__all__ = ["cpu_at", "run_startup"]

Samples = list[tuple[float, dict[int, tuple[int, int]]]]


def cpu_at(samples: Samples, roles: dict[int, str], t: float) -> dict[str, dict[str, Any]]:
    """Per role: processes, mean and summed CPU ms since each started, at the last sample at
    or before ``t`` (pure; a process started before the sampler counts its CPU since exec)."""
    per: dict[str, list[float]] = {}
    for pid, (cpu_ns, _wait) in (snapshot_at(samples, t) or {}).items():
        per.setdefault(roles.get(pid, "other"), []).append(cpu_ns / 1e6)
    return {role: {"processes": len(v), "mean": round(sum(v) / len(v), 1),
                   "sum": round(sum(v), 1)}
            for role, v in sorted(per.items())}


async def _one(cfg: Any, llm: str, out_dir: Path, period_s: float) -> dict[str, Any]:
    import asyncio

    from samalm.runtime.launcher import LocalStack, run_episode

    with CpuSampler(period_s=period_s, refresh_s=period_s) as sampler:
        t0 = time.time()
        stack = LocalStack(cfg, llm, log_dir=out_dir / "logs", fake_latency=0.0)
        try:
            await asyncio.to_thread(stack.start)
            t1 = time.time()
            rec = await run_episode(cfg, 0, run=f"startup-{time.monotonic_ns() % 10**8}",
                                    llm_url=stack.llm_url, connect=stack.connect,
                                    out_dir=out_dir)
            t_end = time.time()
        finally:
            await asyncio.shield(asyncio.to_thread(stack.stop))
    sims = [d.get("sim") or {} for d in rec.decisions]
    if rec.status != "completed" or len(sims) < 2 or "published_wall" not in sims[0]:
        raise ConfigError(f"bench startup: the episode did not run two steps "
                          f"(status {rec.status}, {len(sims)} steps) {rec.error}".rstrip())
    published = float(sims[0]["published_wall"])
    step0_done = published + float(sims[0]["wait_s"])
    last_done = float(sims[-1]["published_wall"]) + float(sims[-1]["wait_s"])
    return {"stack_s": round(t1 - t0, 3), "join_s": round(published - t1, 3),
            "first_step_s": round(float(sims[0]["wait_s"]), 3),
            "second_step_s": round(float(sims[1]["wait_s"]), 3),
            "moving_s": round(step0_done - t0, 3), "exit_s": round(t_end - last_done, 3),
            "cpu_ms": cpu_at(sampler.samples, sampler.roles, published)}


async def run_startup(*, robots: int = 5, repeat: int = 3, method: str = "samalm",
                      llm: str = "fake", preset: str = "default", extra: list[str] | None = None,
                      out_dir: Path | None = None) -> dict[str, Any]:
    """The start-up figures (module docstring), each repeat from nothing; medians."""
    if method not in ("samalm", "ablation", "centralized"):
        raise ConfigError(f"--method: an LLM method (samalm, ablation, centralized), got "
                          f"{method!r}")
    if llm not in ("fake", "embedded") and not llm.startswith(("http://", "https://")):
        raise ConfigError(f"--llm: 'fake', 'embedded' or a base URL, got {llm!r}")
    extra = list(extra or [])
    if llm == "embedded":
        from samalm.llm.embedded import embedded_budgets

        extra = [*embedded_budgets(preset, None, [f"method={method}", *extra]), *extra]
    cfg = bench_config(robots=robots, steps=2, method=method, preset=preset, extra=extra)
    await check_llm_url(cfg, llm)
    # The sampler reads every process's threads each period: coarse enough not to be
    # the start-up's own load, fine enough for a figure to the tens of milliseconds.
    period_s = 0.05
    runs = []
    for i in range(repeat):
        tmp = None
        where = out_dir / f"repeat_{i}" if out_dir is not None else None
        if where is None:
            tmp = tempfile.TemporaryDirectory(prefix="samalm-startup-")
            where = Path(tmp.name)
        try:
            runs.append(await _one(cfg, llm, where, period_s))
        finally:
            if tmp is not None:
                tmp.cleanup()
    keys = ("stack_s", "join_s", "first_step_s", "second_step_s", "moving_s", "exit_s")
    roles = sorted({r for run in runs for r in run["cpu_ms"]})
    cpu = {r: {k: median([run["cpu_ms"][r][k] for run in runs if r in run["cpu_ms"]])
               for k in ("mean", "sum")} for r in roles}
    return {"bench": "startup", **describe(cfg), "llm": llm, "repeat": repeat,
            **{k: round(median([run[k] for run in runs]), 3) for k in keys},
            "cpu_ms_at_join": cpu,
            "cpu_ms_at_join_total": round(sum(c["sum"] for c in cpu.values()), 1),
            "runs": runs, "machine": machine()}
