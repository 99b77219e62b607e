"""Which steps start a team decision: the pure pacer, and the simulator's use of it."""

import doctest

import pytest

import samalm.runtime.pacing
from samalm.config import load_config
from samalm.errors import ConfigError
from samalm.runtime.messages import CmdMsg
from samalm.runtime.pacing import DecisionPacer, decision_budget_s
from samalm.runtime.sim_node import SimNode
from samalm.state import Velocity


def test_docstring_examples():
    result = doctest.testmod(samalm.runtime.pacing)
    assert result.attempted > 0 and result.failed == 0


def test_a_fixed_period_ignores_the_clock_and_the_answers():
    p = DecisionPacer(4, budget_s=1.0, grace_s=0.1)
    got = [s for s in range(10) if p.decides(s, now=100.0, answered=lambda s: False)]
    assert got == [0, 4, 8] and p.window(9) == 4


def test_auto_waits_for_the_team_then_decides_at_the_next_tick():
    p = DecisionPacer("auto", budget_s=5.0, grace_s=0.5)
    answered_up_to = [-1]
    decided = []
    # A decision takes the team 2.6 ticks of 0.25 s: it answers during the third tick.
    for step in range(12):
        now = 0.25 * step
        if decided and now >= 0.25 * decided[-1] + 0.65:
            answered_up_to[0] = decided[-1]
        if p.decides(step, now, lambda s: s <= answered_up_to[0]):
            decided.append(step)
    assert decided == [0, 3, 6, 9]
    # The decision before the one in flight (6) stays inside two windows back from 9.
    assert 9 - 1 - 2 * p.window(9) <= 6


def test_auto_gives_up_on_a_decision_after_its_budget_and_grace():
    p = DecisionPacer("auto", budget_s=1.0, grace_s=0.25)
    never = lambda s: False  # noqa: E731
    got = [s for s in range(12) if p.decides(s, 0.25 * s, never)]
    assert got == [0, 5, 10]  # 1.25 s after each start: the next tick decides again


@pytest.mark.parametrize("period", [0, -1, 2.5, "often"])
def test_a_bad_period_is_refused(period):
    with pytest.raises(ValueError, match="period"):
        DecisionPacer(period, 1.0, 0.1)


def test_auto_is_refused_in_lock_step_in_one_line():
    with pytest.raises(ConfigError) as info:
        load_config("default", None, ["runtime.decision_period=auto"])
    assert "runtime.decision_period" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ConfigError, match=r"runtime\.decision_period"):
        load_config("default", None, ["runtime.mode=realtime", "runtime.decision_period='x'"])


def test_the_budget_of_a_decision():
    rt = ["runtime.mode=realtime", "runtime.step_deadline_s=3"]
    assert decision_budget_s(load_config("default", None, rt)) == 0.25
    assert decision_budget_s(load_config("default", None, [*rt, "runtime.decision_period=20"])) \
        == 3.0
    assert decision_budget_s(load_config("default", None, [*rt, "runtime.decision_period=auto"])) \
        == 3.0
    assert decision_budget_s(load_config("default", None, ["runtime.step_deadline_s=3"])) == 3.0


def _cmd(node: SimNode, step: int, robot: int) -> None:
    msg = CmdMsg(episode=5, step=step, robot=robot, action=Velocity(0.1, 0.0))
    node._on_cmd(node.keys.cmd(robot), node.codec.encode(msg))


def test_the_real_time_simulator_waits_for_every_robot_it_can_still_hear():
    cfg = load_config("fov360_h5_r3", overrides=[
        "method=samalm", "runtime.mode=realtime", "runtime.decision_period=auto"])
    node = SimNode(cfg, "t-pace", transport=None, seed=5)  # type: ignore[arg-type]
    node.begin(5)
    node.alive = {0, 1, 2}
    assert node.pacer.decides(0, 0.0, node._answered)
    node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})
    _cmd(node, 0, 0)
    _cmd(node, 0, 1)
    assert not node.pacer.decides(1, 0.25, node._answered)  # robot 2 still deciding
    node.alive.discard(2)  # its token went: it cannot answer, and is not waited for
    node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})
    assert node.pacer.decides(2, 0.5, node._answered)
    node.alive.add(2)
    node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})
    _cmd(node, 0, 2)  # an answer to an older decision does not answer the one in flight
    for r in (0, 1):
        _cmd(node, 3, r)  # robots 0 and 1 answered step 2's decision at step 3 (a hold)
    assert not node.pacer.decides(3, 0.75, node._answered)
    _cmd(node, 3, 2)
    node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})
    assert node.pacer.decides(4, 1.0, node._answered)
