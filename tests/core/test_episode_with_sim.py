"""A whole episode of the in-process simulator driven by the core and a scripted proposer.

The proposer heads straight to the goal, and on feedback takes the velocity the critic's
reason suggests ("try [vx, vy]"), reading it from the text as an LLM would. Without critics
the same proposer walks into a human; with the rule critics, fusion and re-query it does not.
"""

from __future__ import annotations

import re

import msgspec
import pytest

from samalm.config import SimConfig, load_config
from samalm.core.critics import CriticParams, RuleLocalCritic, global_critic
from samalm.core.memory import HumanMemory
from samalm.core.rounds import rounds_from_callables, run_rounds
from samalm.deadline import Deadline
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import goal_policy
from samalm.sim.scenario import Scenario
from samalm.state import Observation, Velocity

TRY = re.compile(r"try \[(-?\d+(?:\.\d+)?), (-?\d+(?:\.\d+)?)\]")


def head_on_env() -> CrowdEnv:
    # One mobile robot from (0, -4) to (0, 4); a human walks the same line the other way at
    # 1 m/s. Pedestrians do not see the robot (robots_visible = False), so avoiding is the
    # robot's job alone.
    cfg = SimConfig(robots=1, humans=1, robots_visible=False, time_limit=30.0)
    sc = Scenario(robot_starts=[(0.0, -4.0)], robot_goals=[(0.0, 4.0)], robot_types=["mobile"],
                  human_starts=[(0.0, 4.0)], human_goals=[(0.0, -4.0)], human_speeds=[1.0],
                  resample_goals=False)
    return CrowdEnv.from_scenario(cfg, sc)


async def decide(observations: dict[int, Observation], time: float, params: CriticParams,
                 *, z_th: float, round_limit: int, global_floor: float | None = None
                 ) -> tuple[dict[int, Velocity], dict]:
    critic = RuleLocalCritic(params, suggest=True)

    async def propose(rid, fb, dl):
        if fb is not None:
            m = TRY.search(fb.local_reason) or re.search(
                rf"robot-{rid} {TRY.pattern}", fb.global_reason)
            if m:
                return Velocity(float(m[1]), float(m[2]))
        return goal_policy(observations[rid])

    async def score_local(rid, action, dl):
        return await critic.score(observations[rid], action, dl)

    async def score_global(actions):
        return global_critic([(observations[r], a) for r, a in actions.items()], time, params,
                             suggest=True)

    dl = Deadline.after(10.0)
    d = await run_rounds(sorted(observations), rounds_from_callables(propose, score_local,
                                                                     deadline=dl),
                         score_global, z_th=z_th, round_limit=round_limit, deadline=dl,
                         global_floor=global_floor)
    return d.actions, {"stop": d.trace.stop_reason, "rounds": len(d.trace.rounds)}


def run_goal_policy(env: CrowdEnv, seed: int = 0):
    obs = env.reset(seed)
    while not env.done:
        obs, _, _ = env.step({i: goal_policy(obs[i]) for i in env.agents})
    return env.events


async def run_with_critics(env: CrowdEnv, params: CriticParams, *, z_th: float,
                           round_limit: int, global_floor: float | None = None, seed: int = 0,
                           memory_s: float | None = None):
    obs = env.reset(seed)
    memory = {i: HumanMemory(memory_s) for i in obs} if memory_s is not None else None
    traces = []
    while not env.done:
        nav = {i: obs[i] if memory is None else memory[i].update(obs[i]) for i in env.agents}
        actions, tr = await decide(nav, env.time, params, z_th=z_th, round_limit=round_limit,
                                   global_floor=global_floor)
        traces.append(tr)
        obs, _, _ = env.step(actions)
    return env.events, traces


def kinds(events):
    return [e.kind for e in events]


def test_straight_to_goal_hits_the_human():
    assert "collision_human" in kinds(run_goal_policy(head_on_env()))


async def test_critics_prevent_the_collision():
    cfg = load_config("default")
    params = CriticParams.from_config(cfg.critic, cfg.sim)
    events, traces = await run_with_critics(head_on_env(), params, z_th=cfg.critic.z_th,
                                            round_limit=cfg.critic.round_limit)
    assert "collision_human" not in kinds(events)
    assert "arrival" in kinds(events)  # and it still gets there
    assert any(t["rounds"] > 1 for t in traces)  # the re-query did the work


@pytest.mark.parametrize("seed", [0, 1])
async def test_team_with_the_options_beyond_the_paper(seed):
    # Circle crossing, 3 robots, 5 humans: straight to goal, the robots meet in the middle.
    # With the paper's fusion alone a robot-robot conflict never lowers Z (equal local scores
    # give omega = 1), so here the options beyond the paper are on: a global floor for the
    # commit, robot pairs checked up to t+4, and a strict z_th.
    cfg = load_config("fov360_h5_r3")
    params = msgspec.structs.replace(CriticParams.from_config(cfg.critic, cfg.sim),
                                     pair_steps=4)
    env = CrowdEnv(cfg.sim)
    assert any(k.startswith("collision") for k in kinds(run_goal_policy(env, seed)))
    events, _ = await run_with_critics(env, params, z_th=99.0, round_limit=3,
                                       global_floor=95.0, seed=seed)
    assert not any(k.startswith("collision") for k in kinds(events))
    assert env.metrics().success


async def test_a_failed_teammate_in_the_way_is_driven_around():
    # Robot 1's process is gone at the start, standing at the origin on robot 0's line from
    # (0, -4) to (0, 4). Straight to the goal, robot 0 drives into it (a robot collision in
    # the sim); with the critics it goes around, though robot 1 has no entry in any round:
    # only robot 0's observation shows it, failed.
    def env_with_a_failed_robot() -> CrowdEnv:
        cfg = SimConfig(robots=2, humans=0, time_limit=30.0)
        sc = Scenario(robot_starts=[(0.0, -4.0), (0.0, 0.0)],
                      robot_goals=[(0.0, 4.0), (4.0, 0.0)], robot_types=["mobile", "mobile"],
                      human_starts=[], human_goals=[], human_speeds=[], resample_goals=False)
        return CrowdEnv.from_scenario(cfg, sc)

    straight = env_with_a_failed_robot()
    obs = straight.reset(0)
    straight.mark_failed(1, "gone")
    while not straight.done:
        obs, _, _ = straight.step({0: goal_policy(obs[0])})
    assert "collision_robot" in kinds(straight.events)

    cfg = load_config("fov360_h5_r3")
    params = msgspec.structs.replace(CriticParams.from_config(cfg.critic, cfg.sim),
                                     pair_steps=4)
    env = env_with_a_failed_robot()
    obs = env.reset(0)
    env.mark_failed(1, "gone")
    obs = env.observe()
    assert obs[0].robots[0].failed
    penalised = 0
    while not env.done:
        actions, tr = await decide({0: obs[0]}, env.time, params, z_th=99.0, round_limit=3,
                                   global_floor=95.0)
        penalised += tr["rounds"] > 1
        obs, _, _ = env.step(actions)
    assert "collision_robot" not in kinds(env.events) and penalised > 0
    assert env.metrics().robots[0].arrived
