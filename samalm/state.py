"""Typed states shared by the simulator, the decision core and the runtime.

These Structs are the boundary between the ground truth (``samalm.sim``) and everything that a
robot may know. An :class:`Observation` holds only what one robot perceives: its own state,
the humans inside its FOV cone and sensor range (position and velocity only, never goals or
policies), and its teammates' states.
"""

from __future__ import annotations

import msgspec

__all__ = ["HumanObs", "Observation", "RobotObs", "SelfState", "Velocity"]


class Velocity(msgspec.Struct, frozen=True, array_like=True):
    """A holonomic velocity command [vx, vy] in m/s."""

    vx: float
    vy: float


class SelfState(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The observing robot itself: Eq. 1's self node [p, v, g] plus its personality E_i."""

    id: int
    type: str  # "mobile" | "dog" | "drone"
    px: float
    py: float
    vx: float
    vy: float
    gx: float
    gy: float
    radius: float
    v_pref: float  # preferred (and maximum) speed, m/s
    rho_pref: float  # personal social distance of the robot type, m
    heading: float  # radians; the FOV cone is centred on it
    arrived: bool = False


class HumanObs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A human seen by the robot: node [p, v] of Eq. 1."""

    id: int
    px: float
    py: float
    vx: float
    vy: float
    radius: float


class RobotObs(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A teammate's state (node [p, v] of Eq. 1, plus what the critics need).

    ``arrived`` and ``failed`` teammates navigate no more and stand where they are; the sim
    counts a robot driving into either as a collision, so the critics keep both as obstacles.
    ``failed``: its process is gone (the simulator's ``robot_failed``). The defaults stay off
    the wire: N - 1 teammates in each of N observations a step.
    """

    id: int
    type: str
    px: float
    py: float
    vx: float
    vy: float
    radius: float
    arrived: bool = False
    failed: bool = False


class Observation(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What robot ``me.id`` perceives at ``step`` (sim time ``time`` seconds)."""

    step: int
    time: float
    dt: float
    me: SelfState
    humans: tuple[HumanObs, ...] = ()
    robots: tuple[RobotObs, ...] = ()
