"""Real time: the simulator's command watchdog (``runtime.command_max_age_s``)."""

import doctest
import time

import pytest

import samalm.runtime.command_age
from samalm.config import load_config
from samalm.errors import ConfigError
from samalm.llm.fallback import fallback_velocity
from samalm.runtime.command_age import CommandAges
from samalm.runtime.messages import CmdMsg
from samalm.runtime.pacing import decision_budget_s
from samalm.runtime.sim_node import SimNode
from samalm.state import Velocity

REALTIME = ["method=samalm", "runtime.mode=realtime"]


def test_docstring_examples():
    result = doctest.testmod(samalm.runtime.command_age)
    assert result.attempted > 0 and result.failed == 0


def cmd(step: int, robot: int = 0, source: str = "decision", vx: float = 0.5) -> CmdMsg:
    return CmdMsg(episode=5, step=step, robot=robot, action=Velocity(vx, 0.0), source=source)


def test_a_hold_is_as_old_as_the_decision_it_holds():
    ages = CommandAges(max_age_s=1.0, period_s=0.25)  # 4 ticks
    assert ages.max_ticks == 4
    ages.accepted(cmd(3))
    for step in (4, 5, 6, 7):
        ages.accepted(cmd(step, source="hold"))
        assert ages.age(cmd(step, source="hold"), step) == step - 3
        assert not ages.expired(cmd(step, source="hold"), step)
    assert ages.expired(cmd(8, source="hold+shield"), 8)  # a shielded hold is a hold too
    ages.accepted(cmd(8, source="no_decision:own_proposal"))  # a fresh command, not a hold
    assert not ages.expired(cmd(8, source="hold"), 12) and ages.expired(cmd(8, source="hold"), 13)


def test_a_fallback_between_decisions_is_fresh_not_a_hold():
    ages = CommandAges(max_age_s=0.25, period_s=0.25)
    fresh = cmd(9, source="hold:fallback:safe_heading")  # a restarted robot, no command yet
    ages.accepted(fresh)
    assert ages.age(fresh, 9) == 0 and not ages.expired(fresh, 10) and ages.expired(fresh, 11)


def test_a_command_that_comes_too_late_is_expired_already():
    ages = CommandAges(max_age_s=0.5, period_s=0.25)
    late = cmd(2)
    ages.accepted(late)
    assert not ages.expired(late, 4) and ages.expired(late, 5)


def test_a_hold_of_a_decision_never_received_counts_as_expired():
    ages = CommandAges(max_age_s=10.0, period_s=0.25)
    assert ages.age(cmd(7, source="hold"), 7) is None and ages.expired(cmd(7, source="hold"), 7)
    assert not CommandAges(0.0, 0.25).expired(cmd(7, source="hold"), 7)  # no limit: executed


def test_ages_are_per_robot():
    ages = CommandAges(max_age_s=0.25, period_s=0.25)
    ages.accepted(cmd(1, robot=0))
    ages.accepted(cmd(3, robot=1))
    assert ages.expired(cmd(3, robot=0, source="hold"), 3)
    assert not ages.expired(cmd(3, robot=1, source="hold"), 3)


@pytest.mark.parametrize(("overrides", "needle"), [
    (["runtime.command_max_age_s=-1"], "runtime.command_max_age_s"),
    (["runtime.command_max_age_s=nan"], "runtime.command_max_age_s"),
    (["runtime.command_max_age_s='soon'"], "runtime.command_max_age_s"),
])
def test_bad_limits_are_one_line(overrides, needle):
    with pytest.raises(ConfigError) as info:
        load_config("default", None, [*REALTIME, *overrides])
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_a_limit_in_lock_step_is_refused_in_one_line():
    with pytest.raises(ConfigError) as info:
        load_config("default", None, ["runtime.command_max_age_s=2"])
    assert "realtime" in str(info.value) and "\n" not in str(info.value)
    assert load_config("default", None, ["runtime.command_max_age_s=0"]).runtime.mode == "lockstep"


def test_no_decision_gets_a_budget_longer_than_its_command_may_live():
    auto = [*REALTIME, "runtime.decision_period=auto", "runtime.step_deadline_s=60"]
    assert decision_budget_s(load_config("default", None, auto)) == 60.0
    assert decision_budget_s(load_config("default", None, [
        *auto, "runtime.command_max_age_s=1.25"])) == 1.25
    # A fixed period's own budget (8 ticks, 2 s) is cut to the limit; a shorter one stays.
    assert decision_budget_s(load_config("default", None, [
        *REALTIME, "runtime.decision_period=8", "runtime.command_max_age_s=1.0"])) == 1.0
    assert decision_budget_s(load_config("default", None, [
        *REALTIME, "runtime.decision_period=2", "runtime.command_max_age_s=3.0"])) == 0.5


def _node(*overrides: str) -> SimNode:
    cfg = load_config("fov360_h5_r3", overrides=[*REALTIME, "runtime.decision_period=auto",
                                                  *overrides])
    node = SimNode(cfg, "t-age", transport=None, seed=5)  # type: ignore[arg-type]
    node.begin(5)
    node.alive = {0, 1, 2}
    return node


def _send(node: SimNode, msg: CmdMsg) -> None:
    node._on_cmd(node.keys.cmd(msg.robot), node.codec.encode(msg))


def _advance(node: SimNode, ticks: int) -> None:
    for _ in range(ticks):
        node.env.step({r: Velocity(0.0, 0.0) for r in node.env.agents})


def test_the_simulator_replaces_an_expired_command_by_the_fallback_on_this_tick():
    node = _node("runtime.command_max_age_s=0.5", "runtime.fallback=safe_heading")
    for r in (0, 1, 2):
        _send(node, cmd(0, robot=r, vx=-0.1))  # a velocity no fallback would choose
    _advance(node, 2)
    actions, info = node._actions(dict(node.latest))
    assert "sim_expired" not in info and actions[0] == Velocity(-0.1, 0.0)  # 2 ticks: allowed
    _advance(node, 1)
    _send(node, cmd(3, robot=1, vx=-0.1))  # robot 1 decided again
    actions, info = node._actions(dict(node.latest))
    assert sorted(info["sim_expired"]) == ["0", "2"]
    assert info["sim_expired"]["0"] == {"step": 0, "source": "decision", "age": 3}
    assert actions[0] == fallback_velocity("safe_heading", node.obs[0])
    assert actions[1] == Velocity(-0.1, 0.0) and "1" in info["commands"]
    assert "0" not in info["commands"]  # the record says what was executed
    assert node.expired_ticks == 2 and node.expired_streak == {0, 2}
    _actions, info = node._actions(dict(node.latest))
    assert node.expired_ticks == 4  # the same streak: counted per robot-tick


def test_an_expired_hold_fallback_stops_rather_than_keeping_the_velocity():
    node = _node("runtime.command_max_age_s=0.25", "runtime.fallback=hold")
    _send(node, cmd(0, robot=0, vx=0.4))
    _advance(node, 2)
    _send(node, cmd(2, robot=0, source="hold", vx=0.4))
    actions, info = node._actions(dict(node.latest))
    assert actions[0] == Velocity(0.0, 0.0) and "0" in info["sim_expired"]


def test_without_a_limit_the_newest_command_is_executed_however_old():
    node = _node()
    _send(node, cmd(0, robot=0, vx=-0.1))
    _advance(node, 40)
    actions, info = node._actions(dict(node.latest))
    assert actions[0] == Velocity(-0.1, 0.0) and "sim_expired" not in info


def test_a_new_episode_forgets_the_ages():
    node = _node("runtime.command_max_age_s=0.5")
    _send(node, cmd(0, robot=0))
    node.begin(6)
    assert node.ages.answered == {} and node.expired_ticks == 0


def test_the_simulator_waits_a_tick_at_most_past_a_real_time_budget():
    # Lock step: the commands robots send at their own deadline (0.5 s + 5 % of it).
    lock = SimNode(load_config("fov360_h5_r3", overrides=["runtime.step_deadline_s=10"]),
                   "t-grace", transport=None, seed=5)  # type: ignore[arg-type]
    assert lock._grace_s() == pytest.approx(1.0)
    # Real time: one tick (0.25 s) + 5 % of the decision's budget, here the 1 s limit.
    node = _node("runtime.command_max_age_s=1.0")
    assert node._grace_s() == pytest.approx(0.3) and node.pacer.budget_s == 1.0


def test_a_robot_unheard_for_longer_than_a_decision_leaves_the_roster():
    node = _node("runtime.command_max_age_s=1.0")  # budget 1 s + grace 0.3 s + a tick
    assert node._silent_after_s() == pytest.approx(1.55)
    t0 = time.monotonic()  # (commands are stamped with the real clock)
    node._note_silent(t0)  # the first tick: everyone counts as heard now
    assert node.silent == set()
    node.heard_at[0] = node.heard_at[1] = t0 + 1.5
    node._note_silent(t0 + 1.6)
    assert node.silent == {2}
    assert node._answered(0) is False  # nobody has commanded step 0 yet
    for r in (0, 1):
        _send(node, cmd(0, robot=r))
    assert node._answered(0)  # robot 2 is not waited for
    _send(node, cmd(0, robot=2))  # heard again
    node._note_silent(time.monotonic())
    assert node.silent == set()
    node.alive.discard(1)  # a robot whose token went is failed, not silent
    node._note_silent(time.monotonic() + 10.0)
    assert node.silent == {0, 2}


def test_lock_step_never_leaves_a_robot_out():
    node = SimNode(load_config("fov360_h5_r3"), "t-lock", transport=None,  # type: ignore[arg-type]
                   seed=5)
    node.begin(5)
    node.alive = {0, 1, 2}
    node._note_silent(0.0)
    node._note_silent(1e6)
    assert node.silent == set()
