"""The simulator's command bookkeeping, real time and lock step (no transport: its handler
directly)."""

from samalm.config import load_config
from samalm.runtime.messages import CmdMsg
from samalm.runtime.sim_node import SimNode
from samalm.state import Velocity

CFG = load_config("fov360_h5_r3", overrides=["method=samalm", "runtime.mode=realtime"])


def _node() -> SimNode:
    node = SimNode(CFG, "t-rt", transport=None, seed=5)  # type: ignore[arg-type]
    node.begin(5)
    return node


def _cmd(node: SimNode, step: int, vx: float, robot: int = 1) -> None:
    msg = CmdMsg(episode=5, step=step, robot=robot, action=Velocity(vx, 0.0))
    node._on_cmd(node.keys.cmd(robot), node.codec.encode(msg))


def test_a_command_for_a_step_nobody_observed_is_dropped_not_kept_as_the_newest():
    node = _node()
    assert node.env.step_index == 0
    _cmd(node, 0, 0.3)
    _cmd(node, 7, 0.9)  # a step the simulator has not published
    assert node.latest[1].action.vx == 0.3 and node.latest[1].step == 0
    assert node.codec.dropped["future"] == 1


def test_the_newest_command_wins_and_keeps_when_its_step_first_came():
    node = _node()
    node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})
    node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})
    assert node.env.step_index == 2
    _cmd(node, 1, 0.1)
    first = node.latest_at[1]
    _cmd(node, 0, 0.5)  # older: ignored
    assert node.latest[1].action.vx == 0.1
    _cmd(node, 1, 0.2)  # the same step again: taken, its first arrival kept
    assert node.latest[1].action.vx == 0.2 and node.latest_at[1] == first
    _cmd(node, 2, 0.4)
    assert node.latest[1].step == 2 and node.latest_at[1] >= first
    assert not node.codec.dropped


def test_lock_step_drops_another_steps_command_by_its_reason():
    node = SimNode(load_config("fov360_h5_r3", overrides=["method=samalm"]), "t-ls",
                   transport=None, seed=5)  # type: ignore[arg-type]
    node.begin(5)
    node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})
    _cmd(node, 0, 0.1)  # a step done
    _cmd(node, 4, 0.1)  # a step not published yet
    _cmd(node, 1, 0.2)
    assert dict(node.codec.dropped) == {"stale": 1, "future": 1}
    assert node.cmds[1].action.vx == 0.2 and list(node.cmds) == [1]
