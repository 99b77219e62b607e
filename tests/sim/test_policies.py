import math

import pytest

from samalm.config import SimConfig
from samalm.sim.policies import OrcaRobotPolicy, goal_policy

from .scenes import scene


def test_goal_policy_full_speed_then_lands_on_the_goal():
    env = scene([((0.0, 0.0), (3.0, 4.0), "dog"), ((0.0, 2.0), (0.1, 2.0), "drone")])
    obs = env.reset(0)
    v = goal_policy(obs[0])
    assert (v.vx, v.vy) == pytest.approx((0.6, 0.8))
    v = goal_policy(obs[1])  # 0.1 m away: 0.1 / dt = 0.4 m/s
    assert (v.vx, v.vy) == pytest.approx((0.4, 0.0))


def test_orca_policy_free_space_equals_goal_policy():
    env = scene([((0.0, 0.0), (3.0, 4.0), "dog")])
    obs = env.reset(0)
    v = OrcaRobotPolicy(SimConfig()).act(obs[0])
    assert (v.vx, v.vy) == pytest.approx((0.6, 0.8), abs=1e-5)


def test_orca_policy_avoids_a_human_in_the_way():
    # Slightly off the line: a perfectly symmetric head-on case is ORCA's known deadlock.
    env = scene([((0.0, 0.0), (6.0, 0.0), "mobile")], [((1.5, 0.1), (1.5, 0.1), 1.0)])
    obs = env.reset(0)
    pol = OrcaRobotPolicy(env.cfg)
    v = pol.act(obs[0])
    assert math.hypot(v.vx, v.vy) <= 1.25 + 1e-9
    assert abs(v.vy) > 0.05 or v.vx < 1.0  # swerves or slows down
    done = False
    while not done:
        obs, _, done = env.step({0: pol.act(obs[0])})
    m = env.metrics()
    assert m.success and m.robots[0].min_human_distance > 0
