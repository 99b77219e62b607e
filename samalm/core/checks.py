"""Vectorised geometry behind the checklists: distances now, at t+1 and at t+k.

One call evaluates ``M`` candidate actions of one robot against the ``H`` humans it observes,
with constant-velocity prediction for the humans and the candidate action held for the robot.
The critics (Eq. 5, 6) and the world model's hints both read these arrays, so a velocity the
world model calls "safer" is judged by the same numbers the critic uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from samalm.core.velocity_set import velocity_set
from samalm.state import Observation

__all__ = ["COLLISION_MARGIN", "LocalCheck", "local_check", "velocity_set_check"]

COLLISION_MARGIN = 0.1  # the "+ 0.1" of Eq. 5 and Eq. 6


@dataclass(frozen=True, slots=True)
class _Geometry:
    """What every check of one observation shares: the action-independent arrays."""

    ids: np.ndarray
    rx: np.ndarray  # (H,) human position relative to the robot
    ry: np.ndarray
    hvx: np.ndarray  # (H,) human velocity
    hvy: np.ndarray
    dis_s: np.ndarray
    dis_c: np.ndarray
    d_now: np.ndarray


# One observation is checked 2-4 times per decision (the world model's goal velocity and
# velocity set, the critic's action and its suggestion search), and each check rebuilt these
# arrays: a third of its time. Keyed by the observation object (frozen, and held here, so its
# id is not reused while cached); one entry, since a robot works on one observation at a time.
_GEOMETRY: list[tuple[Observation, float, _Geometry]] = []


def _geometry(obs: Observation, margin: float) -> _Geometry:
    cached = _GEOMETRY[0] if _GEOMETRY else None
    if cached is not None and cached[0] is obs and cached[1] == margin:
        return cached[2]
    me = obs.me
    # One array for all columns (ids stay exact below 2**53).
    m = np.array([(h.id, h.px, h.py, h.vx, h.vy, h.radius) for h in obs.humans],
                 dtype=np.float64).reshape(-1, 6).T
    rx, ry, hr = m[1] - me.px, m[2] - me.py, m[5]
    geom = _Geometry(ids=m[0].astype(np.int64), rx=rx, ry=ry, hvx=m[3], hvy=m[4],
                     dis_s=me.rho_pref + me.radius + hr, dis_c=me.radius + hr + margin,
                     d_now=np.hypot(rx, ry))
    for a in (geom.ids, geom.rx, geom.ry, geom.hvx, geom.hvy, geom.dis_s, geom.dis_c,
              geom.d_now):
        a.flags.writeable = False  # every LocalCheck of this observation shares them
    _GEOMETRY[:] = [(obs, margin, geom)]
    return geom


@dataclass(frozen=True)
class LocalCheck:
    """Distances (centre to centre, metres) of one robot to its observed humans.

    Shapes: ``H`` humans, ``M`` candidate actions.
    """

    ids: np.ndarray  # (H,) human ids
    dis_s: np.ndarray  # (H,) social distance rho_pref + rho_r + rho_h
    dis_c: np.ndarray  # (H,) collision threshold rho_r + rho_h + 0.1
    d_now: np.ndarray  # (H,) now (independent of the action)
    d_next: np.ndarray  # (M, H) at t+1
    d_k: np.ndarray  # (M, H) at t+k
    human_clearance: np.ndarray  # (M, H) min over steps 1..k of (d - dis_s)
    clearance: np.ndarray  # (M,) min of human_clearance over humans; +inf if H = 0

    @property
    def social_now(self) -> np.ndarray:
        return self.d_now < self.dis_s

    @property
    def collision_now(self) -> np.ndarray:
        return self.d_now < self.dis_c

    @property
    def social_next(self) -> np.ndarray:
        return self.d_next < self.dis_s

    @property
    def collision_next(self) -> np.ndarray:
        return self.d_next < self.dis_c

    @property
    def social_k(self) -> np.ndarray:
        return self.d_k < self.dis_s

    def action_penalty(self, n_th: int) -> np.ndarray:
        """(M,) the part of Eq. 5 that the action can change: t+1 and t+k clauses."""
        n_s1 = self.social_next.sum(axis=1)
        n_c1 = self.collision_next.sum(axis=1)
        n_sk = self.social_k.sum(axis=1)
        return 5.0 * n_s1 + 10.0 * n_c1 + 5.0 * np.maximum(0, n_sk - n_th)

    def fixed_penalty(self) -> float:
        """The "now" clauses of Eq. 5, equal for every action."""
        return float(5.0 * self.social_now.sum() + 10.0 * self.collision_now.sum())


def local_check(obs: Observation, actions: np.ndarray, *, k: int,
                margin: float = COLLISION_MARGIN) -> LocalCheck:
    """Evaluate ``actions`` (``(M, 2)``) of robot ``obs.me`` against its observed humans."""
    g = _geometry(obs, margin)
    actions = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    # steps 1..k: robot p + a*s*dt, humans hp + hv*s*dt  ->  (k, M, H); x and y apart, which
    # is the arithmetic of the global critic's t+k count (_humans_inside_at_k), term by term.
    steps = np.arange(1, k + 1, dtype=np.float64)[:, None, None] * obs.dt
    relx = g.rx + steps * (g.hvx[None, :] - actions[:, :1])
    rely = g.ry + steps * (g.hvy[None, :] - actions[:, 1:])
    dist = np.sqrt(relx * relx + rely * rely)  # (k, M, H)
    # min over steps of (d - dis_s) = (min over steps of d) - dis_s exactly: subtracting one
    # number is monotonic in floating point too.
    human_clearance = dist.min(axis=0) - g.dis_s  # (M, H)
    clearance = (human_clearance.min(axis=1) if len(g.ids)
                 else np.full(len(actions), np.inf))
    return LocalCheck(ids=g.ids, dis_s=g.dis_s, dis_c=g.dis_c, d_now=g.d_now, d_next=dist[0],
                      d_k=dist[k - 1], human_clearance=human_clearance, clearance=clearance)


# The robot's velocity set and its check, for the same memo reason as _GEOMETRY: the world
# model's safer-velocity hint and the local critic's suggestion search the same set.
_CANDIDATES: list[tuple[Observation, tuple[int, int, float], np.ndarray, LocalCheck]] = []


def velocity_set_check(obs: Observation, samples: int, *, k: int,
                       margin: float = COLLISION_MARGIN) -> tuple[np.ndarray, LocalCheck]:
    """Robot ``obs.me``'s velocity set (headings from its goal direction) and its check."""
    key = (samples, k, margin)
    cached = _CANDIDATES[0] if _CANDIDATES else None
    if cached is not None and cached[0] is obs and cached[1] == key:
        return cached[2], cached[3]
    me = obs.me
    cand = velocity_set(me.v_pref, samples, heading0=math.atan2(me.gy - me.py, me.gx - me.px))
    cand.flags.writeable = False  # shared by every caller of this observation
    chk = local_check(obs, cand, k=k, margin=margin)
    _CANDIDATES[:] = [(obs, key, cand, chk)]
    return cand, chk
