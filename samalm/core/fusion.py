"""Entropy fusion of the local scores and the global score (Eq. 7-10), as settled.

``C_i = clamp(Q_i, eps, 100) / sum_j clamp(Q_j, eps, 100)`` (C_i needs positive mass, so a zero
or negative score becomes ``eps``); ``H = -kappa * sum_i C_i ln C_i``; ``omega = H / ln N``
(the paper's ``log(1/N)`` has the wrong sign), ``omega = 1`` when ``N = 1``;
``Z = omega * mean(Q_i) + (1 - omega) * Q̄`` with the *unclamped* scores in the mean.

With ``kappa > 1`` the ratio ``H / ln N`` can exceed 1; omega is clamped to ``[0, 1]`` so
``Z`` stays a convex combination of the local mean and the global score.

>>> f = fuse([100.0, 100.0, 100.0], 40.0)
>>> round(f.omega, 6), round(f.z, 6)  # full agreement: the locals decide
(1.0, 100.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec

__all__ = ["EPS", "Fusion", "fuse"]

EPS = 1e-6


class Fusion(msgspec.Struct, frozen=True):
    """The fused score ``z``, the weight ``omega`` of the local mean and the entropy ``H``."""

    z: float
    omega: float
    entropy: float


def fuse(local_scores: Sequence[float], global_score: float, kappa: float = 1.0,
         eps: float = EPS) -> Fusion:
    """Fuse ``N >= 1`` local scores with the global score; raises ValueError on bad input."""
    q = [float(x) for x in local_scores]
    g = float(global_score)
    if not q:
        raise ValueError("fuse: needs at least one local score")
    if not all(math.isfinite(x) for x in (*q, g)):
        raise ValueError("fuse: scores must be finite")
    if not (math.isfinite(kappa) and kappa > 0):
        raise ValueError("fuse: kappa must be > 0")
    mean = math.fsum(q) / len(q)
    clamped = [min(100.0, max(eps, x)) for x in q]
    total = math.fsum(clamped)
    entropy = -kappa * math.fsum(c / total * math.log(c / total) for c in clamped) + 0.0
    omega = 1.0 if len(q) == 1 else min(1.0, max(0.0, entropy / math.log(len(q))))
    z = omega * mean + (1.0 - omega) * g
    # Guard the convex combination against rounding just outside [min, max].
    z = min(max(z, min(mean, g)), max(mean, g))
    return Fusion(z=z, omega=omega, entropy=entropy)
