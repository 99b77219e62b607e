"""What a robot perceives: FOV cone and range filtering, teammates, no pedestrian goals."""

import math

import msgspec
import pytest

from samalm.state import HumanObs, Observation

from .scenes import scene

# Humans standing still (goal = start) around robot 0 at the origin, whose goal is along +x.
HUMANS = [
    ((2.0, 0.0), (2.0, 0.0), 1.0),   # 0: ahead                      -> seen
    ((2.0, 1.9), (2.0, 1.9), 1.0),   # 1: 43.5° off the heading      -> seen with 90°
    ((2.0, 2.1), (2.0, 2.1), 1.0),   # 2: 46.4° off the heading      -> not with 90°
    ((-2.0, 0.0), (-2.0, 0.0), 1.0),  # 3: behind                     -> only with 360°
    ((2.9, -0.4), (2.9, -0.4), 1.0),  # 4: 2.93 m, inside a 3 m range -> seen
    ((3.1, 0.0), (3.1, 0.0), 1.0),   # 5: 3.1 m, beyond the range    -> never
    ((0.0, -2.5), (0.0, -2.5), 1.0),  # 6: at -90°                    -> only with 360°
]
ROBOTS = [((0.0, 0.0), (5.0, 0.0), "dog"), ((0.0, 6.0), (0.0, 9.0), "drone")]


def seen(obs: Observation) -> list[int]:
    return [h.id for h in obs.humans]


def test_fov_cone_and_sensor_range_filter_humans():
    env = scene(ROBOTS, HUMANS, fov_deg=90.0, sensor_range=3.0)
    obs = env.reset(0)
    assert obs[0].me.heading == 0.0  # initial heading points at the goal
    assert seen(obs[0]) == [0, 1, 4]
    assert seen(obs[1]) == []  # robot 1 at (0, 6) looks up (+y), nothing there
    env360 = scene(ROBOTS, HUMANS, fov_deg=360.0, sensor_range=3.0)
    assert seen(env360.reset(0)[0]) == [0, 1, 2, 3, 4, 6]


def test_cone_follows_the_last_nonzero_velocity():
    env = scene(ROBOTS, HUMANS, fov_deg=90.0, sensor_range=3.0)
    env.reset(0)
    obs, _, _ = env.step({0: (0.0, -0.1), 1: (0.0, 0.0)})  # turn to face -y
    assert obs[0].me.heading == pytest.approx(-math.pi / 2)
    assert obs[1].me.heading == pytest.approx(math.pi / 2)  # standing still keeps heading
    assert seen(obs[0]) == [6]
    obs, _, _ = env.step({0: (0.0, 0.0), 1: (0.0, 0.0)})  # stopping keeps the heading
    assert seen(obs[0]) == [6]


def test_observation_contents():
    env = scene(ROBOTS, HUMANS, fov_deg=360.0, sensor_range=3.0)
    obs = env.reset(0)
    o = obs[0]
    assert o.step == 0 and o.time == 0.0 and o.dt == 0.25
    me = o.me
    assert (me.id, me.type, me.v_pref, me.rho_pref, me.radius) == (0, "dog", 1.0, 0.3, 0.3)
    assert (me.gx, me.gy) == (5.0, 0.0)
    # every teammate, whatever the FOV
    assert [(r.id, r.type, r.px, r.py) for r in o.robots] == [(1, "drone", 0.0, 6.0)]
    h = o.humans[0]
    assert (h.px, h.py, h.vx, h.vy, h.radius) == (2.0, 0.0, 0.0, 0.0, 0.3)
    # A human is position and velocity only: no goal, no speed, no policy.
    assert set(HumanObs.__struct_fields__) == {"id", "px", "py", "vx", "vy", "radius"}
    raw = msgspec.json.encode(obs[0])
    assert b"goal" not in raw.replace(b'"gx"', b"").replace(b'"gy"', b"")


def test_robots_visible_to_humans_or_not():
    # A human standing on its goal right in front of a robot driving at it.
    humans = [((1.0, 0.0), (1.0, 0.0), 1.0)]
    robots = [((0.0, 0.0), (5.0, 0.0), "dog")]
    for visible, moves in ((True, True), (False, False)):
        env = scene(robots, humans, robots_visible=visible)
        env.reset(0)
        obs, _, _ = env.step({0: (1.0, 0.0)})
        obs, _, _ = env.step({0: (1.0, 0.0)})
        h = obs[0].humans[0]
        assert (math.hypot(h.px - 1.0, h.py) > 1e-3) is moves


def test_humans_walk_at_their_own_speed_and_change_goals():
    env = scene([((0.0, -3.0), (0.0, -9.0), "dog")],
                [((-3.0, 3.0), (3.0, 3.0), 0.5), ((-3.0, 0.0), (3.0, 0.0), 1.2)])
    env.reset(0)
    obs, _, _ = env.step({0: (0.0, 0.0)})
    speeds = [math.hypot(h.vx, h.vy) for h in obs[0].humans]
    assert speeds == pytest.approx([0.5, 1.2], abs=1e-5)
    # With goal_change_prob 1 every human draws a new goal every step.
    from samalm.config import load_config
    from samalm.sim.env import CrowdEnv

    cfg = msgspec.structs.replace(load_config("fov360_h5_r3").sim, goal_change_prob=1.0)
    env = CrowdEnv(cfg)
    env.reset(0)
    before = env._hgoal.copy()
    env.step({i: (0.0, 0.0) for i in env.agents})
    assert (env._hgoal != before).all()
