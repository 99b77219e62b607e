"""What happened during a step, as plain records.

Kinds:

* ``arrival``: a robot came closer to its goal than its radius (swept over the step);
  the robot parks there with zero velocity.
* ``collision_human``: centre distance robot–human fell below ``r_robot + r_human`` at some
  instant of the step; ``other`` is the human id. Ends the episode.
* ``collision_robot``: the same between two robots; ``robot < other``. Ends the episode.

  Collisions are checked for robots navigating at the start of the step; a human brushing a
  robot already parked at its goal (or a failed one) is not a robot collision, but a
  navigating robot driving into a parked teammate is.
* ``timeout``: sim time reached ``time_limit``; one event per robot still navigating.
* ``human_overlap``: two humans started to overlap (ORCA is not collision-free). Counted,
  never ends the episode; ``robot`` is -1, ``human`` and ``other`` are the two humans.
* ``missing_command``: a navigating robot had no (valid) command; it stood still. ``detail``
  says why ("absent" or "invalid").
* ``robot_failed``: :meth:`CrowdEnv.mark_failed` was called; ``detail`` is the reason.
* ``robot_rejoined``: :meth:`CrowdEnv.mark_rejoined` was called: a failed robot's process is
  back (``runtime.rejoin``) and the robot navigates again from where it stopped.

``step`` and ``time`` are those reached by the step in which the event happened (the
``env.step_index`` after it); ``distance`` is the closest centre distance where it matters.
"""

from __future__ import annotations

from typing import Literal

import msgspec

__all__ = ["EVENT_KINDS", "Event", "EventKind"]

EventKind = Literal[
    "arrival",
    "collision_human",
    "collision_robot",
    "timeout",
    "human_overlap",
    "missing_command",
    "robot_failed",
    "robot_rejoined",
]
EVENT_KINDS: tuple[str, ...] = EventKind.__args__  # type: ignore[attr-defined]


class Event(msgspec.Struct, frozen=True, omit_defaults=True):
    """One event; see the module docstring for the meaning of each field per kind."""

    step: int
    time: float
    kind: EventKind
    robot: int
    other: int | None = None
    distance: float | None = None
    human: int | None = None
    detail: str | None = None
