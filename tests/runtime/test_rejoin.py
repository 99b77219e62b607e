"""The simulator's side of ``runtime.rejoin``: a failed robot whose token comes back
navigates again from the next step, and only with the setting on (real processes:
tests/faults/test_robot_rejoin.py)."""

import pytest

from samalm.config import load_config
from samalm.runtime.messages import CmdMsg
from samalm.runtime.sim_node import SimNode
from samalm.state import Velocity


def _failed_node(*overrides: str) -> SimNode:
    cfg = load_config("fov360_h5_r3", overrides=["method=samalm", *overrides])
    node = SimNode(cfg, "t-rejoin", transport=None, seed=5)  # type: ignore[arg-type]
    node.begin(5)
    node.alive = {0, 1}
    assert node.env.mark_failed(2, "gone")
    node.failed.add(2)
    return node


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_token_that_comes_back_rejoins_at_the_next_step(mode):
    node = _failed_node("runtime.rejoin=true", f"runtime.mode={mode}")
    if mode == "realtime":  # its last command before it failed must not run again
        node.latest[2] = CmdMsg(episode=5, step=0, robot=2, action=Velocity(0.3, 0.0))
    node._on_alive(node.keys.alive("robot", 2), True)
    assert node.env.agents == [0, 1]  # not within the step in flight: it had no observation
    node._apply_rejoins()
    assert node.env.agents == [0, 1, 2] and node.failed == set() and 2 not in node.latest
    assert node.env.events[-1].kind == "robot_rejoined"
    node._apply_rejoins()  # once
    assert [e.kind for e in node.env.events].count("robot_rejoined") == 1


def test_without_the_setting_a_failed_robot_stays_failed():
    node = _failed_node()
    assert node.cfg.runtime.rejoin is False
    node._on_alive(node.keys.alive("robot", 2), True)
    node._apply_rejoins()
    assert node.env.agents == [0, 1] and node.failed == {2}


def test_a_token_that_went_again_before_the_step_does_not_rejoin():
    node = _failed_node("runtime.rejoin=true")
    node.rejoining.add(2)  # came and went again: not alive at the step
    node._apply_rejoins()
    assert node.env.agents == [0, 1] and node.rejoining == set()
