"""Vectorised geometry behind the checklists: distances now, at t+1 and at t+k.

One call evaluates ``M`` candidate actions of one robot against the ``H`` humans it observes,
with constant-velocity prediction for the humans and the candidate action held for the robot.
The critics (Eq. 5, 6) and the world model's hints both read these arrays, so a velocity the
world model calls "safer" is judged by the same numbers the critic uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from samalm.state import Observation

__all__ = ["COLLISION_MARGIN", "LocalCheck", "human_arrays", "local_check"]

COLLISION_MARGIN = 0.1  # the "+ 0.1" of Eq. 5 and Eq. 6


def human_arrays(obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observed humans as arrays: ids ``(H,)``, positions ``(H, 2)``, velocities, radii."""
    hs = obs.humans
    ids = np.fromiter((h.id for h in hs), dtype=np.int64, count=len(hs))
    pos = np.array([(h.px, h.py) for h in hs], dtype=np.float64).reshape(-1, 2)
    vel = np.array([(h.vx, h.vy) for h in hs], dtype=np.float64).reshape(-1, 2)
    rad = np.fromiter((h.radius for h in hs), dtype=np.float64, count=len(hs))
    return ids, pos, vel, rad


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
    me = obs.me
    actions = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    ids, hp, hv, hr = human_arrays(obs)
    p = np.array([me.px, me.py])
    dis_s = me.rho_pref + me.radius + hr
    dis_c = me.radius + hr + margin
    d_now = np.hypot(*(hp - p).T) if len(ids) else np.zeros(0)
    # steps 1..k: robot p + a*s*dt, humans hp + hv*s*dt  ->  (k, M, H)
    steps = np.arange(1, k + 1, dtype=np.float64)[:, None, None] * obs.dt
    rel0 = hp[None, :, :] - p[None, None, :]  # (1, H, 2)
    relv = hv[None, :, :] - actions[:, None, :]  # (M, H, 2)
    rel = rel0[None] + steps[..., None] * relv[None]  # (k, M, H, 2)
    dist = np.sqrt((rel * rel).sum(axis=-1))  # (k, M, H)
    human_clearance = (dist - dis_s[None, None, :]).min(axis=0)  # (M, H)
    clearance = human_clearance.min(axis=1) if len(ids) else np.full(len(actions), np.inf)
    return LocalCheck(ids=ids, dis_s=dis_s, dis_c=dis_c, d_now=d_now, d_next=dist[0],
                      d_k=dist[k - 1], human_clearance=human_clearance, clearance=clearance)
