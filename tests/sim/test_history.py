"""The simulator's state history: growing buffers that keep every step exactly as it was."""

import doctest

import numpy as np
import pytest

import samalm.sim.history
from samalm.config import load_config
from samalm.sim.env import CrowdEnv
from samalm.sim.history import StateHistory
from samalm.sim.policies import OrcaRobotPolicy
from samalm.sim.records import recompute_metrics


def test_rows_survive_every_growth_and_views_are_the_steps():
    h = StateHistory({"p": ((3, 2), "float64"), "s": ((3,), "int8")})
    for k in range(1000):  # 64 -> 128 -> ... -> 1024 rows: four growths
        h.append(p=np.full((3, 2), k + 0.5), s=np.array([k % 100, 1, 2]))
    assert len(h) == 1000
    assert h.array("p").shape == (1000, 3, 2) and h.array("s").dtype == np.int8
    assert h.array("p")[:, 0, 0].tolist() == [k + 0.5 for k in range(1000)]
    assert h.row("s", 999).tolist() == [99, 1, 2]


def test_appended_rows_are_copies():
    h = StateHistory({"p": ((2,), "float64")})
    live = np.array([1.0, 2.0])
    h.append(p=live)
    live[:] = 7.0  # the env updates its arrays in place
    assert h.row("p", 0).tolist() == [1.0, 2.0]


def test_misuse_is_an_error_not_a_silent_row():
    h = StateHistory({"p": ((2,), "float64"), "s": ((2,), "int8")})
    with pytest.raises(ValueError, match="fields"):
        h.append(p=np.zeros(2))
    with pytest.raises(IndexError):
        h.set_last("p", np.zeros(2))
    h.append(p=np.zeros(2), s=np.zeros(2))
    with pytest.raises(IndexError):
        h.row("p", 1)


def test_a_long_episode_records_every_step_as_it_was_observed():
    cfg = load_config("default", None, ["sim.time_limit=100.0", "sim.circle_radius=20.0",
                                         "sim.robots=3", "sim.humans=4"]).sim
    env = CrowdEnv(cfg)
    obs = env.reset(2)
    pol = OrcaRobotPolicy(cfg)
    seen = [env.state()]
    while not env.done:
        obs, _, _ = env.step({r: pol.act(obs[r]) for r in env.agents})
        seen.append(env.state())
    rec = env.record()
    assert len(rec.steps) == len(seen) > 130  # past two growths of the buffers
    assert rec.steps == seen
    assert recompute_metrics(rec) == env.metrics()


def test_docstring_example():
    result = doctest.testmod(samalm.sim.history)
    assert result.attempted > 0 and result.failed == 0
