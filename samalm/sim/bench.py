"""``samalm sim-bench``: milliseconds per simulator step (pedestrians, robots, events, obs).

The crowd is a square crossing whose width grows with the number of humans so the density
stays at :data:`DENSITY` humans per m² (a Table I circle cannot hold 1000 people), FOV 360°
(every human within range is observed: the worst case for observations). Robots drive
straight to their goals; only :meth:`CrowdEnv.step` is timed, and a finished episode is reset
(untimed) with the next seed until ``--steps`` steps have been measured.

``ms_per_step`` is the median wall time of one step: these shared VMs stall at random for
10–60 ms, which wrecks a mean (given too, with the p90). ``cpu_ms_per_step`` is the process
CPU time per step, which preemption by other processes does not inflate.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import msgspec

from samalm.config import SimConfig
from samalm.errors import ConfigError
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import goal_policy

__all__ = ["DENSITY", "bench_config", "configure_parser", "measure", "run"]

DENSITY = 0.2  # humans per square metre


def bench_config(humans: int, robots: int = 5, base: SimConfig | None = None) -> SimConfig:
    """The benchmark world for ``humans`` humans and ``robots`` robots."""
    base = base or SimConfig()
    width = max(10.0, math.sqrt((humans + robots) / DENSITY))
    return msgspec.structs.replace(
        base, scenario="square_crossing", humans=humans, robots=robots, fov_deg=360.0,
        square_width=width, time_limit=1e6,
    )


def measure(cfg: SimConfig, steps: int, seed: int = 0, warmup: int = 5) -> dict[str, float]:
    """Time ``steps`` calls of ``env.step``: median (``ms_per_step``), mean, p90, CPU ms."""
    env = CrowdEnv(cfg)
    obs = env.reset(seed)
    times: list[float] = []
    cpu = 0.0
    n = 0
    while len(times) < steps:
        actions = {i: goal_policy(obs[i]) for i in env.agents}
        c0 = time.process_time()
        t0 = time.perf_counter()
        obs, _, done = env.step(actions)
        dt = time.perf_counter() - t0
        dc = time.process_time() - c0
        n += 1
        if n > warmup:
            times.append(dt)
            cpu += dc
        if done:
            seed += 1
            obs = env.reset(seed)
    ms = sorted(t * 1e3 for t in times)
    return {
        "ms_per_step": statistics.median(ms),
        "mean_ms": statistics.fmean(ms),
        "p90_ms": ms[int(0.9 * (len(ms) - 1))],
        "cpu_ms_per_step": cpu * 1e3 / len(ms),
    }


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--humans", type=int, required=True, help="number of humans")
    parser.add_argument("--robots", type=int, default=5, help="number of robots (default 5)")
    parser.add_argument("--steps", type=int, default=200, help="timed steps (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    if args.humans < 0:
        raise ConfigError("--humans: must be >= 0")
    if args.robots < 1:
        raise ConfigError("--robots: must be >= 1")
    if args.steps < 1:
        raise ConfigError("--steps: must be >= 1")
    cfg = bench_config(args.humans, args.robots)
    res = measure(cfg, args.steps, seed=args.seed)
    out = {"humans": args.humans, "robots": args.robots, "steps": args.steps,
           **{k: round(v, 4) for k, v in res.items()}}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.humans} humans, {args.robots} robots: {res['ms_per_step']:.3f} ms/step "
              f"median (mean {res['mean_ms']:.3f}, p90 {res['p90_ms']:.3f}, "
              f"CPU {res['cpu_ms_per_step']:.3f})")
    return 0
