"""How often a team drives into a robot that failed mid-crossing, with the critic seeing the
failed robot (``RobotObs.failed``) and without (the observations stripped of the mark, which
is what the global critic saw before it existed); each with every ``critic.bound_commit``
rule (what runs when no round committed).

    python bench/failed_teammate.py [--seeds 50] [--fail-step 8|none] [--victim 1]

In-process, no LLM: the simulator (circle crossing, fov360_h5_r3) and the decision core with a
scripted actor that heads to its goal (as tests/core/test_episode_with_sim.py does), with the
enhanced profile's global floor and pair horizon; re-queried, it takes the feedback's
suggested velocity, as the fake LLM does. The victim fails at ``--fail-step`` and stands
there (``none``: nobody fails). Prints one line per condition, then one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import sys
from collections import Counter

import msgspec

from samalm.config import load_config
from samalm.core.critics import CriticParams, RuleLocalCritic, global_critic
from samalm.core.rounds import rounds_from_callables, run_rounds
from samalm.deadline import Deadline
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import goal_policy
from samalm.state import Observation, Velocity

TRY = re.compile(r"try \[(-?\d+(?:\.\d+)?), (-?\d+(?:\.\d+)?)\]")


def unmarked(o: Observation) -> Observation:
    return msgspec.structs.replace(o, robots=tuple(
        msgspec.structs.replace(r, failed=False) for r in o.robots))


async def decide(obs: dict[int, Observation], time: float, params: CriticParams,
                 bound_commit: str) -> dict[int, Velocity]:
    critic = RuleLocalCritic(params, suggest=True)

    async def propose(rid, fb, dl):
        if fb is not None and fb.suggestion is not None:
            return fb.suggestion  # the feedback's own line (the enhanced profile's)
        if fb is not None:
            m = TRY.search(fb.local_reason) or re.search(rf"robot-{rid} {TRY.pattern}",
                                                         fb.global_reason)
            if m:
                return Velocity(float(m[1]), float(m[2]))
        return goal_policy(obs[rid])

    async def score_local(rid, action, dl):
        return await critic.score(obs[rid], action, dl)

    async def score_global(actions):
        return global_critic([(obs[r], a) for r, a in actions.items()], time, params,
                             suggest=True)

    dl = Deadline.after(10.0)
    d = await run_rounds(sorted(obs), rounds_from_callables(propose, score_local, deadline=dl),
                         score_global, z_th=99.0, round_limit=3, deadline=dl,
                         global_floor=95.0, bound_commit=bound_commit)
    return d.actions


async def episode(seed: int, fail_step: int | None, victim: int, marked: bool,
                  bound_commit: str = "best_local") -> str:
    cfg = load_config("fov360_h5_r3")
    params = msgspec.structs.replace(CriticParams.from_config(cfg.critic, cfg.sim),
                                     pair_steps=4)
    env = CrowdEnv(cfg.sim)
    obs = env.reset(seed)
    while not env.done:
        if env.step_index == fail_step:
            env.mark_failed(victim, "bench: stopped")
            obs = env.observe()
        seen = {i: obs[i] if marked else unmarked(obs[i]) for i in env.agents}
        obs, _, _ = env.step(await decide(seen, env.time, params, bound_commit))
    for e in env.events:
        if e.kind == "collision_robot":
            hit = fail_step is not None and victim in (e.robot, e.other)
            return "into the failed robot" if hit else "robot-robot"
        if e.kind == "collision_human":
            return "human"
    if fail_step is None:
        return "success" if env.metrics().success else "timeout"
    others = [r for r in env.metrics().robots if r.id != victim]
    return "the others arrived" if all(r.arrived for r in others) else "timeout"


async def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--fail-step", type=lambda s: None if s == "none" else int(s), default=8)
    ap.add_argument("--victim", type=int, default=1)
    a = ap.parse_args()
    out = {}
    for bound in ("best_local", "best_joint", "checked_local"):
        for marked in (False, True) if a.fail_step is not None else (True,):
            ends = Counter([await episode(s, a.fail_step, a.victim, marked, bound)
                            for s in range(a.seeds)])
            name = (f"{bound}, " + ("critic sees it failed" if marked else "critic blind to it")
                    if a.fail_step is not None else bound)
            out[name] = dict(ends)
            print(f"{name}: {dict(sorted(ends.items()))} of {a.seeds} seeds")
    print(json.dumps({"seeds": a.seeds, "fail_step": a.fail_step, "victim": a.victim,
                      "ends": out}))
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
