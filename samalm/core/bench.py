"""Micro-benchmark of the decision core; prints one JSON object.

``python -m samalm.core.bench [--humans 10] [--robots 5] [--repeat 2000]``

Times, per call in microseconds (median of batches): the local critic with and without the
suggestion search, the global critic on the joint action, the world model plus its text
(with and without hints), the fusion, and the ORCA shield; plus the text length in characters.
Observations come from a seeded random scene, so figures are comparable between runs.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import time
from collections.abc import Callable

from samalm.config import ROBOT_TYPES
from samalm.core.critics import CriticParams, global_critic, local_critic
from samalm.core.fusion import fuse
from samalm.core.shield import orca_shield
from samalm.core.world_model import build_world_model, render_text
from samalm.state import HumanObs, Observation, RobotObs, SelfState, Velocity


def scene(humans: int, robots: int, seed: int = 0) -> list[Observation]:
    rng = random.Random(seed)
    types = list(ROBOT_TYPES)
    states = [(rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-1, 1), rng.uniform(-1, 1),
               types[i % len(types)]) for i in range(robots)]
    hs = tuple(HumanObs(i, rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-1, 1),
                        rng.uniform(-1, 1), 0.3) for i in range(humans))
    out = []
    for i, (px, py, vx, vy, t) in enumerate(states):
        rt = ROBOT_TYPES[t]
        me = SelfState(i, t, px, py, vx, vy, -px, -py, 0.3, rt.v_pref, rt.rho_pref, 0.0)
        mates = tuple(RobotObs(j, s[4], s[0], s[1], s[2], s[3], 0.3)
                      for j, s in enumerate(states) if j != i)
        out.append(Observation(step=40, time=10.0, dt=0.25, me=me, humans=hs, robots=mates))
    return out


def _time(fn: Callable[[], object], repeat: int) -> float:
    batches = []
    per = max(1, repeat // 10)
    for _ in range(10):
        t0 = time.perf_counter()
        for _ in range(per):
            fn()
        batches.append((time.perf_counter() - t0) / per)
    return round(statistics.median(batches) * 1e6, 1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m samalm.core.bench")
    ap.add_argument("--humans", type=int, default=10)
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=2000)
    args = ap.parse_args(argv)
    obs = scene(args.humans, args.robots)
    o = obs[0]
    p = CriticParams()
    a = Velocity(o.me.gx - o.me.px, o.me.gy - o.me.py)
    entries = [(x, Velocity(0.5, 0.0)) for x in obs]
    out = {
        "humans": args.humans, "robots": args.robots,
        "local_us": _time(lambda: local_critic(o, a, p, suggest=False), args.repeat),
        "local_suggest_us": _time(lambda: local_critic(o, a, p, suggest=True), args.repeat),
        "global_us": _time(lambda: global_critic(entries, 10.0, p, suggest=True), args.repeat),
        "world_text_us": _time(lambda: render_text(build_world_model(o, o, hints=False)),
                               args.repeat),
        "world_text_hints_us": _time(lambda: render_text(build_world_model(o, o, hints=True)),
                                     args.repeat),
        "fuse_us": _time(lambda: fuse([100.0, 95.0, 80.0, 70.0, 100.0], 90.0), args.repeat),
        "shield_us": _time(lambda: orca_shield(o, a), args.repeat),
        "text_chars": len(render_text(build_world_model(o, o, hints=False))),
        "text_hints_chars": len(render_text(build_world_model(o, o, hints=True))),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
