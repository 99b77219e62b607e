"""PettingZoo-style API compliance, run on every preset (after pettingzoo/test/parallel_test)."""

import math

import msgspec
import numpy as np
import pytest

from samalm.config import PRESETS, ROBOT_TYPES, load_config
from samalm.sim.env import CrowdEnv
from samalm.sim.events import EVENT_KINDS, Event
from samalm.sim.metrics import EpisodeMetrics
from samalm.sim.records import decode_record, encode_record
from samalm.state import Observation

_obs_dec = msgspec.msgpack.Decoder(Observation)


def _check_obs(env: CrowdEnv, obs: dict[int, Observation]) -> None:
    cfg = env.cfg
    assert sorted(obs) == env.possible_agents == list(range(cfg.robots))
    for rid, o in obs.items():
        assert isinstance(o, Observation) and o.me.id == rid
        assert o.step == env.step_index and math.isclose(o.time, env.step_index * cfg.dt)
        assert o.me.type == env.robot_types[rid]
        t = ROBOT_TYPES[o.me.type]
        assert (o.me.v_pref, o.me.rho_pref) == (t.v_pref, t.rho_pref)
        assert math.hypot(o.me.vx, o.me.vy) <= t.v_pref + 1e-9
        assert [r.id for r in o.robots] == [k for k in range(cfg.robots) if k != rid]
        ids = [h.id for h in o.humans]
        assert ids == sorted(set(ids)) and all(0 <= i < cfg.humans for i in ids)
        for h in o.humans:
            d = math.hypot(h.px - o.me.px, h.py - o.me.py)
            assert d <= cfg.sensor_range
            if cfg.fov_deg < 360 and d > 0:
                ang = math.atan2(h.py - o.me.py, h.px - o.me.px) - o.me.heading
                ang = (ang + math.pi) % (2 * math.pi) - math.pi
                assert abs(math.degrees(ang)) <= cfg.fov_deg / 2 + 1e-6
        assert _obs_dec.decode(msgspec.msgpack.encode(o)) == o  # a clean wire boundary


VARIANTS = [(p, []) for p in PRESETS] + [
    ("fov90_h5_r3", ["sim.scenario=square_crossing", "sim.robots_visible=false"]),
    ("fov360_h10_r5", ["sim.robot_types=['dog']", "sim.goal_change_prob=0.5"]),
]


@pytest.mark.parametrize(("preset", "overrides"), VARIANTS)
def test_parallel_api(preset, overrides):
    cfg = load_config(preset, overrides=overrides).sim
    env = CrowdEnv(cfg)
    rng = np.random.Generator(np.random.PCG64(0))
    for seed in (0, 1):
        obs = env.reset(seed)
        assert env.step_index == 0 and env.time == 0.0 and not env.done
        assert set(env.robot_types) == set(env.possible_agents)
        assert set(env.robot_types.values()) <= set(cfg.robot_types)
        assert env.agents == env.possible_agents
        _check_obs(env, obs)
        first = obs
        prev_agents = env.agents
        done = False
        while not done:
            # random commands, up to twice the fastest speed (they must be clipped)
            actions = {i: tuple(rng.uniform(-3, 3, 2)) for i in env.agents}
            obs, events, done = env.step(actions)
            _check_obs(env, obs)
            assert all(isinstance(e, Event) and e.kind in EVENT_KINDS for e in events)
            assert all(e.step == env.step_index for e in events)
            assert set(env.agents) <= set(prev_agents)
            prev_agents = env.agents
            assert done == env.done
            assert env.step_index * cfg.dt <= cfg.time_limit + 1e-9
        assert env.agents == []
        with pytest.raises(RuntimeError):
            env.step({})
        m = env.metrics()
        assert isinstance(m, EpisodeMetrics) and len(m.robots) == cfg.robots
        assert 0.0 <= m.social_score <= 100.0
        assert m.success == (not m.collision and not m.timeout and m.failed_robots == 0
                             and all(r.arrived for r in m.robots))
        rec = env.record()
        assert len(rec.steps) == env.step_index + 1
        assert decode_record(encode_record(rec)) == rec
        # reset with the same seed gives the same first observations
        assert env.reset(seed) == first
