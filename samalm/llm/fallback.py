"""What a robot does when its LLM gives no usable answer in time.

``hold``
    keep the last command (``last``, else the robot's current velocity), within v_pref;
``stop``
    stand still;
``safe_heading``
    straight toward the goal at v_pref (slowed so one step does not overshoot), at the first of
    full, half and quarter speed for which a constant-velocity prediction keeps every observed
    human outside the social distance ``dis_s = rho_pref + radius + human radius`` over the
    next :data:`HORIZON_S` seconds; stop when none does, or when the robot has arrived.

>>> from samalm.state import Observation, SelfState
>>> me = SelfState(0, "mobile", 0, 0, 0, 0, 3, 4, 0.3, 1.25, 0.45, 0.0)
>>> fallback_velocity("safe_heading", Observation(0, 0.0, 0.25, me))
Velocity(vx=0.75, vy=1.0)
"""

from __future__ import annotations

import math

from samalm.core.velocity_set import clamp_speed
from samalm.state import Observation, Velocity

__all__ = ["FALLBACKS", "HORIZON_S", "clamp_speed", "fallback_velocity"]

FALLBACKS = ("hold", "stop", "safe_heading")
HORIZON_S = 1.0
_FRACTIONS = (1.0, 0.5, 0.25)


def fallback_velocity(kind: str, obs: Observation, last: Velocity | None = None) -> Velocity:
    """The fallback command of ``kind`` (one of :data:`FALLBACKS`) for robot ``obs.me``."""
    me = obs.me
    if kind == "stop" or me.arrived:
        return Velocity(0.0, 0.0)
    if kind == "hold":
        v = last if last is not None else Velocity(me.vx, me.vy)
        return clamp_speed(v.vx, v.vy, me.v_pref)[0]
    if kind != "safe_heading":
        raise ValueError(f"unknown fallback {kind!r}; expected one of {', '.join(FALLBACKS)}")
    dx, dy = me.gx - me.px, me.gy - me.py
    dist = math.hypot(dx, dy)
    if dist < 1e-9:
        return Velocity(0.0, 0.0)
    speed = min(me.v_pref, dist / obs.dt) if obs.dt > 0 else me.v_pref
    ux, uy = dx / dist, dy / dist
    for f in _FRACTIONS:
        vx, vy = ux * speed * f, uy * speed * f
        if _keeps_distance(obs, vx, vy):
            return Velocity(vx, vy)
    return Velocity(0.0, 0.0)


def _keeps_distance(obs: Observation, vx: float, vy: float) -> bool:
    me = obs.me
    steps = max(1, round(HORIZON_S / obs.dt)) if obs.dt > 0 else 4
    for h in obs.humans:
        dis_s = me.rho_pref + me.radius + h.radius
        for s in range(1, steps + 1):
            t = s * obs.dt
            d = math.hypot(h.px + h.vx * t - (me.px + vx * t), h.py + h.vy * t - (me.py + vy * t))
            if d < dis_s:
                return False
    return True
