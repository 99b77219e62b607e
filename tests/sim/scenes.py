"""Builders for constructed simulator scenes, shared by the sim tests."""

from __future__ import annotations

import msgspec

from samalm.config import SimConfig
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import OrcaRobotPolicy
from samalm.sim.scenario import Scenario


def scene(
    robots: list[tuple[tuple[float, float], tuple[float, float], str]],
    humans: list[tuple[tuple[float, float], tuple[float, float], float]] = (),
    **cfg_fields,
) -> CrowdEnv:
    """An env from explicit (start, goal, type) robots and (start, goal, speed) humans.

    Defaults suit constructed tests: robots invisible to humans (humans ignore them) and
    humans that stop at their goals (no random goal changes).
    """
    fields = {"robots_visible": False, "goal_change_prob": 0.0, **cfg_fields}
    cfg = msgspec.structs.replace(SimConfig(), **fields)
    sc = Scenario(
        robot_starts=[r[0] for r in robots],
        robot_goals=[r[1] for r in robots],
        robot_types=[r[2] for r in robots],
        human_starts=[h[0] for h in humans],
        human_goals=[h[1] for h in humans],
        human_speeds=[h[2] for h in humans],
        resample_goals=False,
    )
    return CrowdEnv.from_scenario(cfg, sc)


def run_orca(env: CrowdEnv, seed: int, max_steps: int = 1000) -> None:
    """Play one episode with ORCA-driven robots."""
    obs = env.reset(seed)
    pol = OrcaRobotPolicy(env.cfg)
    done = False
    for _ in range(max_steps):
        obs, _, done = env.step({i: pol.act(obs[i]) for i in env.agents})
        if done:
            return
    raise AssertionError("episode did not end")
