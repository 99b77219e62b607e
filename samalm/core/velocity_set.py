"""A robot's sampled velocity set: speeds x headings, plus standing still.

The critics search this set for "the nearest velocity that passes the checklist", and the
world model for its "safer velocity" hint. Headings start at the goal direction, so the
straight-to-goal velocity at full speed is always a member.

>>> vs = velocity_set(1.0, 48, heading0=0.0)
>>> vs.shape
(49, 2)
>>> vs[0].tolist(), vs[1].tolist()
([0.0, 0.0], [1.0, 0.0])
"""

from __future__ import annotations

import math

import numpy as np

from samalm.state import Velocity

__all__ = ["SPEED_FRACTIONS", "clamp_speed", "goal_velocity", "velocity_set"]

# Three speed rings: a careful creep, a walk, and the preferred speed (the type's maximum).
SPEED_FRACTIONS = (1.0, 2.0 / 3.0, 1.0 / 3.0)


def velocity_set(v_pref: float, samples: int, *, heading0: float = 0.0) -> np.ndarray:
    """``(1 + rings * headings, 2)`` float64 array; row 0 is the zero velocity.

    ``samples`` is split evenly over the speed rings (at least 4 headings per ring); rows are
    ordered ring by ring from the fastest, each ring starting at ``heading0``.
    """
    if not (math.isfinite(v_pref) and v_pref >= 0.0):
        raise ValueError(f"velocity_set: v_pref must be finite and >= 0, got {v_pref!r}")
    rings = len(SPEED_FRACTIONS)
    headings = max(4, samples // rings)
    angles = heading0 + np.arange(headings) * (2.0 * math.pi / headings)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    speeds = v_pref * np.asarray(SPEED_FRACTIONS)
    ringed = (speeds[:, None, None] * unit[None, :, :]).reshape(-1, 2)
    return np.vstack([np.zeros((1, 2)), ringed])


def goal_velocity(px: float, py: float, gx: float, gy: float, v_pref: float, dt: float
                  ) -> tuple[float, float]:
    """Velocity straight to the goal at ``v_pref``, slowed so one step does not overshoot."""
    dx, dy = gx - px, gy - py
    dist = math.hypot(dx, dy)
    if dist < 1e-9:
        return 0.0, 0.0
    speed = min(v_pref, dist / dt) if dt > 0 else v_pref
    return dx / dist * speed, dy / dist * speed


def clamp_speed(vx: float, vy: float, v_max: float) -> tuple[Velocity, bool]:
    """Scale (vx, vy) down to speed ``v_max`` keeping its direction; True when it was clamped.

    The simulator clips every command this way, so the critics judge a proposal clamped.

    Non-finite input gives the zero velocity (and counts as clamped).

    >>> clamp_speed(3.0, 4.0, 2.5)
    (Velocity(vx=1.5, vy=2.0), True)
    """
    if not (math.isfinite(vx) and math.isfinite(vy)):
        return Velocity(0.0, 0.0), True
    speed = math.hypot(vx, vy)
    if speed <= v_max or speed == 0.0:
        return Velocity(float(vx), float(vy)), False
    s = v_max / speed
    return Velocity(vx * s, vy * s), True
