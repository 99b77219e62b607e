"""Episode and per-robot metrics, computed from the trajectory (pure functions).

Conventions (``t`` indexes the recorded states 0..T; transition ``t`` goes from state ``t`` to
``t + 1``; a robot is *navigating* in transition ``t`` when its status at state ``t`` is
"navigating", so the transition in which it arrives still counts):

* ``path_length``: summed displacement over navigating transitions.
* ``min_human_distance``: smallest surface distance (centre distance − r_robot − r_human) to
  any human, swept over each navigating transition; ``None`` without humans. Negative means a
  collision.
* ``discomfort_steps``: navigating transitions that end with some human closer (centre to
  centre) than the robot's social distance ``dis_s = ρ_pref + r_robot + r_human`` (DESIGN.md's
  dis_s); ``discomfort_frequency = discomfort_steps / steps``.
* ``discomfort_incidents``: how often a human *entered* ``dis_s`` (inside at ``t + 1``, not at
  ``t``) during navigating transitions; one human lingering inside is one incident.
* ``nav_time``: arrival time for an arrived robot, else its navigating steps × dt; for the
  episode, the episode's duration (the last arrival for a success).

The Social Score is :func:`social_score`; see its docstring for the formula.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import numpy as np

from samalm.config import ROBOT_TYPES
from samalm.sim.events import Event
from samalm.sim.geometry import swept_min_distance

__all__ = [
    "ARRIVED",
    "FAILED",
    "NAVIGATING",
    "EpisodeMetrics",
    "RobotMetrics",
    "compute_metrics",
    "social_score",
]

# Robot status codes stored per step in the episode record.
NAVIGATING, ARRIVED, FAILED = 0, 1, 2


class RobotMetrics(msgspec.Struct, frozen=True, kw_only=True):
    id: int
    type: str
    arrived: bool
    arrival_time: float | None
    failed: bool
    collision: str | None  # "human" | "robot" | None
    nav_time: float
    steps: int
    path_length: float
    straight_distance: float
    path_quality: float
    min_human_distance: float | None
    discomfort_steps: int
    discomfort_frequency: float
    adherence: float
    discomfort_incidents: int
    social_score: float


class EpisodeMetrics(msgspec.Struct, frozen=True, kw_only=True):
    success: bool
    collision: bool
    collision_human: bool
    collision_robot: bool
    timeout: bool
    failed_robots: int
    nav_time: float
    steps: int
    path_length: float  # mean over robots
    min_human_distance: float | None  # min over robots
    discomfort_frequency: float  # all robots' discomfort steps / all navigating steps
    social_score: float
    human_overlaps: int
    missing_commands: int
    robots: list[RobotMetrics]


def social_score(
    *,
    success: bool,
    path_quality: Sequence[float],
    adherence: Sequence[float],
    incidents: Sequence[int],
) -> float:
    """The Social Score SS ∈ [0, 100] of an episode (or of one robot, with one-element lists).

    The paper (after Wang et al. 2023) names three factors and prints no formula; this one is
    fixed for every table. Per robot i:

    * path quality ``P_i = min(1, L*_i / L_i)``, straight-line start–goal distance over the
      path length travelled (1 for a straight path, lower for detours; 0 if it never moved);
    * adherence to its personalised safe distance ``A_i`` = share of its navigating steps that
      end with no human inside ``ρ_pref + r_robot + r_human`` (= 1 − discomfort frequency);
    * discomfort incidents ``I_i = 1 / (1 + n_i)``, with ``n_i`` the number of times a human
      entered that zone (0 incidents → 1, one → 1/2, three → 1/4).

    ``SS = 100 · mean_i (P_i + A_i + I_i) / 3`` for a successful episode, and ``SS = 0`` when it
    failed (any collision, timeout, failed robot, or a robot that did not arrive).

    >>> social_score(success=True, path_quality=[1.0], adherence=[1.0], incidents=[0])
    100.0
    >>> round(social_score(success=True, path_quality=[0.8, 1.0], adherence=[0.5, 1.0],
    ...                    incidents=[1, 0]), 4)
    80.0
    >>> social_score(success=False, path_quality=[1.0], adherence=[1.0], incidents=[0])
    0.0
    """
    n = len(path_quality)
    if not success or n == 0:
        return 0.0
    if len(adherence) != n or len(incidents) != n:
        raise ValueError("social_score: factor lists differ in length")
    total = 0.0
    for p, a, k in zip(path_quality, adherence, incidents, strict=True):
        p = min(max(float(p), 0.0), 1.0)
        a = min(max(float(a), 0.0), 1.0)
        total += (p + a + 1.0 / (1.0 + max(int(k), 0))) / 3.0
    return 100.0 * total / n


def compute_metrics(
    *,
    robot_pos: np.ndarray,
    human_pos: np.ndarray,
    robot_status: np.ndarray,
    robot_goals: np.ndarray,
    robot_types: Sequence[str],
    events: Sequence[Event],
    robot_radius: float,
    human_radius: float,
    dt: float,
) -> EpisodeMetrics:
    """Metrics of an episode from its states.

    ``robot_pos`` ``(T+1, R, 2)``, ``human_pos`` ``(T+1, H, 2)``, ``robot_status`` ``(T+1, R)``
    (NAVIGATING/ARRIVED/FAILED after each state), ``robot_goals`` ``(R, 2)``; ``events`` give
    collisions, timeouts and failures.
    """
    robot_pos = np.asarray(robot_pos, dtype=np.float64)
    human_pos = np.asarray(human_pos, dtype=np.float64)
    status = np.asarray(robot_status)
    goals = np.asarray(robot_goals, dtype=np.float64)
    T = robot_pos.shape[0] - 1
    R = robot_pos.shape[1]
    H = human_pos.shape[1] if human_pos.ndim == 3 else 0
    nav = status[:-1] == NAVIGATING  # (T, R)

    collided: dict[int, str] = {}
    arrival_time: dict[int, float] = {}
    timeout = False
    overlaps = missing = 0
    for ev in events:
        if ev.kind == "collision_human":
            collided.setdefault(ev.robot, "human")
        elif ev.kind == "collision_robot":
            collided.setdefault(ev.robot, "robot")
            if ev.other is not None:
                collided.setdefault(ev.other, "robot")
        elif ev.kind == "arrival":
            arrival_time.setdefault(ev.robot, ev.time)
        elif ev.kind == "timeout":
            timeout = True
        elif ev.kind == "human_overlap":
            overlaps += 1
        elif ev.kind == "missing_command":
            missing += 1

    step_len = np.linalg.norm(np.diff(robot_pos, axis=0), axis=2) if T > 0 else np.zeros((0, R))
    path_len = (step_len * nav).sum(axis=0)
    straight = np.linalg.norm(goals - robot_pos[0], axis=1)

    rho = np.array([ROBOT_TYPES[t].rho_pref for t in robot_types], dtype=np.float64)
    if H > 0 and T > 0:
        rel = robot_pos[:, :, None, :] - human_pos[:, None, :, :]  # (T+1, R, H, 2)
        dist = np.sqrt(np.einsum("trhi,trhi->trh", rel, rel))
        inside = dist < (rho + robot_radius + human_radius)[None, :, None]
        disc = inside[1:].any(axis=2) & nav  # (T, R)
        onset = (inside[1:] & ~inside[:-1]) & nav[:, :, None]
        incidents = onset.sum(axis=(0, 2))
        swept = swept_min_distance(
            robot_pos[:-1, :, None, :], robot_pos[1:, :, None, :],
            human_pos[:-1, None, :, :], human_pos[1:, None, :, :],
        )  # (T, R, H)
        swept_min = np.where(nav, swept.min(axis=2), np.inf).min(axis=0)
    else:
        disc = np.zeros((T, R), dtype=bool)
        incidents = np.zeros(R, dtype=np.int64)
        swept_min = np.full(R, np.inf)
    steps = nav.sum(axis=0)
    disc_steps = disc.sum(axis=0)

    final = status[-1]
    failed = final == FAILED
    robots: list[RobotMetrics] = []
    for i in range(R):
        n_steps = int(steps[i])
        freq = float(disc_steps[i]) / n_steps if n_steps else 0.0
        L, Ls = float(path_len[i]), float(straight[i])
        quality = min(1.0, Ls / L) if L > 0 else (1.0 if Ls == 0 else 0.0)
        arrived = bool(final[i] == ARRIVED)
        ok = arrived and i not in collided
        mind = float(swept_min[i]) - robot_radius - human_radius
        robots.append(
            RobotMetrics(
                id=i,
                type=str(robot_types[i]),
                arrived=arrived,
                arrival_time=arrival_time.get(i) if arrived else None,
                failed=bool(failed[i]),
                collision=collided.get(i),
                nav_time=arrival_time[i] if arrived and i in arrival_time else n_steps * dt,
                steps=n_steps,
                path_length=L,
                straight_distance=Ls,
                path_quality=quality,
                min_human_distance=mind if np.isfinite(swept_min[i]) else None,
                discomfort_steps=int(disc_steps[i]),
                discomfort_frequency=freq,
                adherence=1.0 - freq,
                discomfort_incidents=int(incidents[i]),
                social_score=social_score(
                    success=ok, path_quality=[quality], adherence=[1.0 - freq],
                    incidents=[int(incidents[i])],
                ),
            )
        )
    success = bool(np.all(final == ARRIVED)) and not collided and not timeout
    total_steps = int(steps.sum())
    finite = [r.min_human_distance for r in robots if r.min_human_distance is not None]
    return EpisodeMetrics(
        success=success,
        collision=bool(collided),
        collision_human="human" in collided.values(),
        collision_robot="robot" in collided.values(),
        timeout=timeout,
        failed_robots=int(failed.sum()),
        nav_time=T * dt,
        steps=T,
        path_length=float(path_len.mean()) if R else 0.0,
        min_human_distance=min(finite) if finite else None,
        discomfort_frequency=float(disc_steps.sum()) / total_steps if total_steps else 0.0,
        social_score=social_score(
            success=success,
            path_quality=[r.path_quality for r in robots],
            adherence=[r.adherence for r in robots],
            incidents=[r.discomfort_incidents for r in robots],
        ),
        human_overlaps=overlaps,
        missing_commands=missing,
        robots=robots,
    )
