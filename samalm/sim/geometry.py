"""Vectorised geometry of the simulator: swept distances, FOV cones, close pairs.

Every function is pure numpy on ``(..., 2)`` float arrays, so the per-step work of the
environment is a handful of array operations whatever the number of agents.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["close_pairs", "fov_mask", "segment_point_min", "swept_min_distance"]


def swept_min_distance(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray
) -> np.ndarray:
    """Minimum centre distance between two points moving linearly over one step.

    ``a`` goes from ``a0`` to ``a1`` and ``b`` from ``b0`` to ``b1`` during the same interval
    (both move at constant velocity, which is exactly how ORCA and the holonomic robots move
    within a step). Shapes broadcast, e.g. ``(R, 1, 2)`` against ``(1, H, 2)`` gives ``(R, H)``.
    Checking this instead of the end-of-step distance means a fast robot cannot tunnel
    through a human between two samples.

    >>> swept_min_distance(np.array([-1.0, 0.0]), np.array([1.0, 0.0]),
    ...                    np.array([0.0, 0.5]), np.array([0.0, 0.5])).item()
    0.5
    """
    # Component-wise: much faster than einsum on broadcast views.
    d0x = a0[..., 0] - b0[..., 0]
    d0y = a0[..., 1] - b0[..., 1]
    dvx = (a1[..., 0] - a0[..., 0]) - (b1[..., 0] - b0[..., 0])
    dvy = (a1[..., 1] - a0[..., 1]) - (b1[..., 1] - b0[..., 1])
    vv = dvx * dvx + dvy * dvy
    moving = vv > 0.0
    t = -(d0x * dvx + d0y * dvy) / np.where(moving, vv, 1.0)
    t = np.clip(np.where(moving, t, 0.0), 0.0, 1.0)
    return np.hypot(d0x + t * dvx, d0y + t * dvy)


def segment_point_min(
    p0: np.ndarray, p1: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach of the segment ``p0 -> p1`` to the fixed point ``q``.

    Returns ``(distance, t)`` with ``t`` in [0, 1] the fraction of the segment travelled at the
    closest point (used to stop an arriving robot where it entered its goal).
    """
    dv = p1 - p0
    vv = np.einsum("...i,...i->...", dv, dv)
    dd = np.einsum("...i,...i->...", q - p0, dv)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(vv > 0.0, dd / np.where(vv > 0.0, vv, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = p0 + t[..., None] * dv - q
    return np.sqrt(np.einsum("...i,...i->...", closest, closest)), t


def fov_mask(
    pos: np.ndarray,
    heading: np.ndarray,
    targets: np.ndarray,
    fov_deg: float,
    sensor_range: float,
) -> np.ndarray:
    """``(R, H)`` mask: target j lies inside observer i's FOV cone and sensor range.

    The range is measured between centres (``<= sensor_range``). The cone is centred on the
    observer's heading with half-angle ``fov_deg / 2``; its boundary counts as inside, and a
    target at the observer's exact position is inside. ``fov_deg >= 360`` keeps range only.
    """
    rel = targets[None, :, :] - pos[:, None, :]
    dist = np.sqrt(np.einsum("rhi,rhi->rh", rel, rel))
    mask = dist <= sensor_range
    if fov_deg < 360.0:
        hx = np.cos(heading)[:, None]
        hy = np.sin(heading)[:, None]
        dot = rel[..., 0] * hx + rel[..., 1] * hy
        # cos(angle) >= cos(half) <=> dot >= d*cos(half); a small slack keeps the boundary in.
        half = math.radians(fov_deg) / 2.0
        mask &= (dot >= dist * math.cos(half) - 1e-9) | (dist == 0.0)
    return mask


def close_pairs(pos: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """All index pairs ``i < j`` whose centres are closer than ``threshold``.

    Sort-and-sweep on x: only points within ``threshold`` in x are compared, which keeps the work
    near-linear for crowds (an all-pairs matrix costs 40k entries at 200 humans, 1M at 1000).
    Pairs come back sorted by ``(i, j)``.
    """
    n = len(pos)
    if n < 2:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty
    order = np.argsort(pos[:, 0], kind="stable")
    xs = pos[order, 0]
    hi = np.searchsorted(xs, xs + threshold, side="left")
    counts = hi - np.arange(n) - 1
    counts = np.maximum(counts, 0)
    total = int(counts.sum())
    if total == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty
    a = np.repeat(np.arange(n), counts)
    starts = np.cumsum(counts) - counts
    b = np.arange(total) - np.repeat(starts, counts) + a + 1
    ia, ib = order[a], order[b]
    d = pos[ia] - pos[ib]
    keep = np.einsum("ki,ki->k", d, d) < threshold * threshold
    i = np.minimum(ia[keep], ib[keep])
    j = np.maximum(ia[keep], ib[keep])
    key = np.lexsort((j, i))
    return i[key].astype(np.int64), j[key].astype(np.int64)
