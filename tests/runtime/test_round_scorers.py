"""The leader's global scorers: suggestions only for a round that re-queries, same decisions.

``LeaderPlanner.round_scorers`` hands ``run_rounds`` a global critic without the velocity
suggestions and one with them, which ``run_rounds`` asks only for a round that re-queries.
Against the one-scorer form (suggestions in every round, as before), on real scenes where
robots conflict: the same actions, the same feedback to every re-queried actor, the same
scores; only a committed or last round's recorded R̄ lacks the "try [..]" sentences.
"""

from __future__ import annotations

import math

from samalm.benchmarks.setup import bench_config
from samalm.core.critics import CriticParams, local_critic
from samalm.core.rounds import ScoredProposal, run_rounds
from samalm.deadline import Deadline
from samalm.runtime.agent import LeaderPlanner
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import goal_policy
from samalm.state import Velocity


def _turned(v: Velocity, angle: float) -> Velocity:
    c, s = math.cos(angle), math.sin(angle)
    return Velocity(c * v.vx - s * v.vy, s * v.vx + c * v.vy)


async def _decide(planner, obs, params, *, split: bool):
    feedback: list[tuple[int, int, object]] = []

    async def propose_round(index, requests):
        out = {}
        for rid, fb in sorted(requests.items()):
            feedback.append((index, rid, fb))
            # Each re-query turns the goal velocity a little, so that rounds differ.
            action = _turned(goal_policy(obs[rid]), 0.4 * index)
            local = local_critic(obs[rid], action, params, suggest=True)
            out[rid] = ScoredProposal(action=action, local=local)
        return out

    t = next(iter(obs.values())).time
    if split:
        score, suggest = planner.round_scorers(obs, t)
    else:
        async def score(actions):  # suggest_velocity is on: the suggestions every round
            return planner.score_global(obs, actions, t)
        suggest = None
    d = await run_rounds(sorted(obs), propose_round, score, z_th=100.0, round_limit=2,
                         deadline=Deadline.after(30.0), kappa=1e-9, suggest_global=suggest)
    return d, feedback


async def test_split_scorers_decide_and_feed_back_as_suggesting_every_round():
    # Forced rounds (z_th 100, the time penalty from step 0): every step re-queries twice.
    cfg = bench_config(robots=5, rounds=3, steps=30)
    assert cfg.suggest_velocity  # (the enhanced profile) so that there is something to defer
    params = CriticParams.from_config(cfg.critic, cfg.sim)
    planner = LeaderPlanner(cfg, None)
    env = CrowdEnv(cfg.sim)
    obs = env.reset(3)
    suggested_steps = 0
    for _ in range(24):
        if env.done or not obs:
            break
        old, old_fb = await _decide(planner, obs, params, split=False)
        new, new_fb = await _decide(planner, obs, params, split=True)
        assert new.actions == old.actions and new_fb == old_fb
        assert [r.z for r in new.trace.rounds] == [r.z for r in old.trace.rounds]
        assert [r.global_score for r in new.trace.rounds] == \
            [r.global_score for r in old.trace.rounds]
        for i, (a, b) in enumerate(zip(old.trace.rounds, new.trace.rounds, strict=True)):
            if i < len(old.trace.rounds) - 1:  # re-queried: the full R̄
                assert b.global_reason == a.global_reason
            else:  # the last round: R̄ without the suggestions
                assert a.global_reason.startswith(b.global_reason)
        suggested_steps += any("try [" in fb.global_reason
                               for _, _, fb in new_fb if fb is not None)
        # Straight to the goals: the robots meet mid-arena from step 5 on (seed 3).
        obs, _, _ = env.step({r: goal_policy(o) for r, o in obs.items()})
    assert suggested_steps > 0  # the scenes had conflicts, so suggestions were compared
