"""Real time: how old is the command a robot would execute, and may it still (pure).

In real time the simulator executes each robot's newest command at every tick, however old.
With a stalled LLM under ``runtime.decision_period = "auto"`` that is the team's last decision
until the hung call is cut (``llm.timeout_s``, 20 s by default): a velocity chosen for a crowd
that has moved on. ``runtime.command_max_age_s`` bounds it, as a robot base's command timeout
does: a command answering an observation more than that many seconds (whole ticks) before the
executing tick is replaced by the configured fallback, computed on the tick's own observation.

A command's age counts from the observation it answers: its own step, or for a ``hold`` (the
robot keeping its committed command between decisions) the step of the robot's last command
that was not a hold, as ``samalm bench realtime`` counts it. A hold of a decision the
simulator never received is of unknown age and counts as expired.

>>> from samalm.runtime.messages import CmdMsg
>>> from samalm.state import Velocity
>>> ages = CommandAges(max_age_s=0.5, period_s=0.25)    # at most 2 ticks old
>>> go = CmdMsg(episode=0, step=4, robot=1, action=Velocity(1.0, 0.0))
>>> ages.accepted(go)
>>> hold = CmdMsg(episode=0, step=6, robot=1, action=Velocity(1.0, 0.0), source="hold")
>>> ages.accepted(hold)
>>> ages.age(hold, 6), ages.expired(hold, 6), ages.expired(hold, 7)
(2, False, True)
>>> CommandAges(0.0, 0.25).expired(hold, 99)             # 0: no limit
False
>>> watchdog_fallback("hold"), watchdog_fallback("safe_heading")
('stop', 'safe_heading')
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from samalm.runtime.messages import CmdMsg

__all__ = ["CommandAges", "is_hold", "is_hold_source", "watchdog_fallback"]


def is_hold_source(source: str) -> bool:
    """A command's ``source`` naming a robot keeping its committed command between decisions
    (``hold``, ``hold+shield``); not ``hold:fallback:<kind>``, the fallback on this step's
    observation of a robot with no command to hold (a process restarted within the episode)."""
    return source.split("+")[0] == "hold"


def is_hold(cmd: CmdMsg) -> bool:
    """:func:`is_hold_source` of ``cmd``."""
    return is_hold_source(cmd.source)


def watchdog_fallback(kind: str) -> str:
    """What replaces an expired command: the configured fallback, but ``stop`` for ``hold``,
    which would keep the very velocity that expired."""
    return "stop" if kind == "hold" else kind


class CommandAges:
    """Per robot, the step its newest non-hold command answered (one episode)."""

    def __init__(self, max_age_s: float, period_s: float) -> None:
        # In whole ticks, as the ages are counted: a command of age k answered the observation
        # published k ticks before the executing one.
        self.max_ticks: int | None = (
            math.floor(max_age_s / period_s + 1e-9) if max_age_s > 0 and period_s > 0 else None)
        self.answered: dict[int, int] = {}

    def accepted(self, cmd: CmdMsg) -> None:
        """``cmd`` became the robot's newest command."""
        if not is_hold(cmd):
            self.answered[cmd.robot] = cmd.step

    def age(self, cmd: CmdMsg, step: int) -> int | None:
        """Ticks from the observation ``cmd`` answers to ``step`` (None: a hold of a decision
        never received)."""
        answered = self.answered.get(cmd.robot) if is_hold(cmd) else cmd.step
        return None if answered is None else step - answered

    def expired(self, cmd: CmdMsg, step: int) -> bool:
        """Is ``cmd`` too old to execute at ``step``?"""
        if self.max_ticks is None:
            return False
        age = self.age(cmd, step)
        return age is None or age > self.max_ticks
