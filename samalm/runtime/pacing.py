"""Which simulator steps start a team decision (pure: the clock and the commands are passed in).

The simulator stamps each observation with ``decide`` (``ObsMsg.decide``), so that every robot
of a team takes the same steps for its decisions and holds its committed command in between,
whatever its own configuration says: one rule, at the clock.

* ``runtime.decision_period = K`` (an int): every K-th step, as the paper's fixed rate.
* ``runtime.decision_period = "auto"`` (real time only): the next decision starts at the first
  tick after every robot has answered the one in flight, or once its budget and grace are
  spent. The team then decides as often as its LLMs allow, each decision with the whole
  ``runtime.step_deadline_s`` (or ``runtime.command_max_age_s`` where that is shorter);
  with a fixed period a decision slower than its K ticks is cut at its budget and made of
  fallbacks.

>>> p = DecisionPacer("auto", budget_s=2.0, grace_s=0.1)
>>> p.decides(0, now=0.0, answered=lambda s: False)     # the first step always decides
True
>>> p.decides(1, now=0.25, answered=lambda s: False)    # step 0's decision still in flight
False
>>> p.decides(2, now=0.5, answered=lambda s: s <= 0)    # every robot answered step 0
True
>>> p.decides(3, now=2.75, answered=lambda s: False)    # step 2's budget and grace spent
True
>>> p.window(3)
1
>>> [s for s in range(7) if DecisionPacer(3, 1.0, 0.1).decides(s, 0.0, lambda s: True)]
[0, 3, 6]
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from samalm.config import Config

__all__ = ["DecisionPacer", "cut_call_advice", "decision_budget_s"]


class DecisionPacer:
    """``decides(step, now, answered)`` once per published step, in step order."""

    def __init__(self, period: int | Literal["auto"], budget_s: float, grace_s: float) -> None:
        if period != "auto" and (not isinstance(period, int) or period < 1):
            raise ValueError(f"DecisionPacer: period must be 'auto' or an int >= 1, got {period!r}")
        self.period = period
        self.budget_s = budget_s
        self.grace_s = grace_s
        self.current: int | None = None  # auto: the step of the decision in flight
        self.previous: int | None = None  # auto: the one before it (its trace may still come)
        self.started = 0.0

    def decides(self, step: int, now: float, answered: Callable[[int], bool]) -> bool:
        """Does ``step`` start a decision? ``answered(s)``: has every robot that can still
        answer commanded step ``s`` or later? ``now``: monotonic seconds."""
        if self.period != "auto":
            return step % self.period == 0
        if (self.current is not None and not answered(self.current)
                and now - self.started < self.budget_s + self.grace_s):
            return False
        self.previous, self.current, self.started = self.current, step, now
        return True

    def window(self, step: int) -> int:
        """The period, in steps, that the simulator's windows (two periods back for traces and
        details, 64 for tick times) are sized by: K, or (auto) half the steps since the
        decision before the one in flight, whose trace may still be on its way."""
        if self.period != "auto":
            return self.period
        since = self.previous if self.previous is not None else 0
        return max(1, (step - since + 1) // 2)


def decision_budget_s(cfg: Config) -> float:
    """The wall seconds one decision may take (``ObsMsg.step_deadline_s``): in lock step and
    with ``"auto"`` the whole ``runtime.step_deadline_s``; in real time with a fixed period at
    most its ``decision_period`` ticks, so that a decision does not outlive the wall-clock
    window it was made for; and never longer than ``runtime.command_max_age_s`` where that
    is set, since the command of a longer one would be too old to execute when it came (a
    stalled LLM is then tried again that often).

    >>> from samalm.config import load_config
    >>> decision_budget_s(load_config("default", None, ["runtime.mode=realtime",
    ...                                                 "runtime.decision_period=4"]))
    1.0
    >>> decision_budget_s(load_config("default", None, ["runtime.mode=realtime",
    ...     "runtime.decision_period=auto", "runtime.command_max_age_s=1.5"]))
    1.5
    """
    rt = cfg.runtime
    budget = float(rt.step_deadline_s)
    if rt.mode == "realtime" and rt.decision_period != "auto":
        budget = min(budget, rt.decision_period * cfg.sim.dt * rt.realtime_rate)
    if rt.mode == "realtime" and rt.command_max_age_s > 0:
        budget = min(budget, rt.command_max_age_s)
    return budget


def cut_call_advice(cfg: Config) -> str:
    """What gives a decision more time, in this configuration's terms (pure).

    >>> from samalm.config import load_config
    >>> cut_call_advice(load_config("default", None, ["runtime.mode=realtime"]))[:55]
    'every decision has 1 tick of 0.25 s: raise runtime.deci'
    >>> cut_call_advice(load_config("default", None, ["runtime.mode=realtime",
    ...                                               "runtime.decision_period=auto"]))[:59]
    'every decision has runtime.step_deadline_s = 60 s: raise it'
    >>> cut_call_advice(load_config("default", None, ["runtime.step_deadline_s=2"]))[:51]
    'every step has 2 s: raise runtime.step_deadline_s, '
    >>> cut_call_advice(load_config("default", None, ["runtime.mode=realtime",
    ...     "runtime.decision_period=auto", "runtime.command_max_age_s=0.5"]))[:64]
    'every decision has runtime.command_max_age_s = 0.5 s (the oldest'
    """
    rt = cfg.runtime
    if rt.mode == "realtime" and 0 < rt.command_max_age_s <= decision_budget_s(cfg):
        return (f"every decision has runtime.command_max_age_s = {rt.command_max_age_s:g} s (the "
                "oldest command the simulator executes): raise it, or use a faster LLM")
    if rt.mode == "realtime" and rt.decision_period == "auto":
        return (f"every decision has runtime.step_deadline_s = {rt.step_deadline_s:g} s: raise "
                "it, or use a faster LLM")
    if rt.mode == "realtime":
        period = cfg.sim.dt * rt.realtime_rate
        ticks = "tick" if rt.decision_period == 1 else "ticks"
        return (f"every decision has {rt.decision_period} {ticks} of {period:g} s: raise "
                "runtime.decision_period or runtime.realtime_rate, or use a faster LLM")
    return (f"every step has {rt.step_deadline_s:g} s: raise runtime.step_deadline_s, or use "
            "a faster LLM")
