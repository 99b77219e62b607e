"""The rule critics: local Q_i (Eq. 5) and global Q̄ (Eq. 6) as exact checklists.

Settled readings (DESIGN.md) and the choices made here where the paper is silent:

* Penalties are magnitudes; a score is ``100 - sum(amounts)``, so it is <= 100 and unbounded
  below. Every clause that holds adds its penalty, so a human inside ``dis_c + 0.1`` costs both
  the social (5) and the collision (10) clause.
* Distances are centre to centre. ``dis_s = rho_pref + rho_r + rho_h`` (the robot type's social
  distance plus both radii); the collision clause fires below ``dis_c + 0.1``,
  ``dis_c = rho_r + rho_h``.
* Humans move at constant velocity; the robot holds the proposed action for the whole horizon.
  An action faster than the robot's ``v_pref`` is judged clamped to it, as the simulator
  executes it (otherwise a suggestion, which never exceeds ``v_pref``, could score worse
  than an over-speed proposal that the robot cannot fly).
* Short-term clauses are evaluated *now* (positions as observed; the same for every action) and
  at *t+1* (after one step of the action). The long-term clause counts the humans inside
  ``dis_s`` at *t+k* and fires when more than ``n_th`` are (penalty ``5 * (n - n_th)``).
* Global: robot pairs closer than ``rho_r + rho_r' + 0.1`` now and at t+1 (optionally up to
  t+``pair_steps``), 10 each; a time
  penalty ``1.25 * max(0, t - t_m)`` once ``t > time_penalty_after``, where ``t`` is the sim
  time and ``t_m`` the mean of the ``t_m`` of the types of the robots still navigating (the
  clamp at 0 keeps a type with ``t_m > t`` from earning a bonus or a penalty); and
  ``15 * #R_hr`` when more than half of the navigating robots would be in a high-risk area
  (more than ``n_th`` humans inside their ``dis_s``) at t+k.
* With ``suggest=True`` a failing result names the nearest velocity (to the proposed one) from
  the robot's velocity set (:mod:`samalm.core.velocity_set`) that passes the clauses the action
  can change (t+1, t+k). Among equally penalised velocities, those that keep every human
  outside ``dis_s`` at every step up to t+k come first, then those that intrude least, then
  the nearest. When none passes, the least penalised one is named, marked "(least bad)".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import msgspec
import numpy as np

from samalm.config import CriticConfig, SimConfig
from samalm.core.checks import COLLISION_MARGIN, LocalCheck, local_check, velocity_set_check
from samalm.core.velocity_set import clamp_speed, velocity_set
from samalm.deadline import Deadline
from samalm.state import Observation, Velocity

__all__ = [
    "CriticParams",
    "CriticResult",
    "GlobalConflicts",
    "GlobalCritic",
    "LocalCritic",
    "Penalty",
    "RuleGlobalCritic",
    "RuleLocalCritic",
    "global_critic",
    "global_verdict",
    "local_critic",
    "suggest_velocity",
    "validate_score",
    "with_global_suggestions",
]


class CriticParams(msgspec.Struct, frozen=True, kw_only=True):
    """Hyper-parameters of both checklists (paper defaults)."""

    k: int = 4
    n_th: int = 3
    t_m: dict[str, float] = msgspec.field(default_factory=dict)
    default_t_m: float = 30.0  # for a robot type missing from ``t_m``
    time_penalty_after: float = 30.0
    time_penalty_rate: float = 1.25
    collision_margin: float = COLLISION_MARGIN
    velocity_samples: int = 48
    # Robot pairs are checked at t+1 (the paper); > 1 also checks t+2 .. t+pair_steps under the
    # constant joint action (an option beyond the paper: two robots closing at 2.5 m/s are
    # 0.6 m nearer each step, so a t+1 check alone fires when it is too late to turn).
    pair_steps: int = 1
    # The robot's field of view (from SimConfig): suggestions prefer velocities inside the
    # cone around its heading, where the humans it has not seen cannot be (360 = no effect).
    fov_deg: float = 360.0

    @classmethod
    def from_config(cls, critic_cfg: CriticConfig, sim_cfg: SimConfig | None = None
                    ) -> CriticParams:
        # Robot and human sizes come from observations; only the FOV is taken from sim_cfg.
        return cls(fov_deg=sim_cfg.fov_deg if sim_cfg is not None else 360.0,
                   k=critic_cfg.k, n_th=critic_cfg.n_th, t_m=dict(critic_cfg.t_m),
                   time_penalty_after=critic_cfg.time_penalty_after,
                   velocity_samples=critic_cfg.velocity_samples,
                   # unset outside a Config (profile not known): the paper's t+1
                   pair_steps=critic_cfg.pair_steps
                   if isinstance(critic_cfg.pair_steps, int) else 1)


class Penalty(msgspec.Struct, frozen=True, kw_only=True):
    """One clause that held. ``amount`` is the magnitude subtracted from 100."""

    clause: str  # social_now collision_now social_next collision_next high_risk |
    #              robot_collision_now robot_collision_next time team_high_risk
    amount: float
    count: int = 0
    robots: list[int] = []
    humans: list[int] = []
    distance: float | None = None  # the smallest distance involved, m
    limit: float | None = None  # the threshold it was compared with


class CriticResult(msgspec.Struct, kw_only=True):
    """A critic's verdict: score in (-inf, 100], the reason the actor sees, the clauses."""

    score: float
    reason: str
    penalties: list[Penalty] = []
    suggested: Velocity | None = None  # local critics: a passing velocity for this robot
    suggestions: dict[int, Velocity] = {}  # global critic: passing velocities per robot


def validate_score(x: object) -> float:
    """A critic score as float; raise ValueError unless it is a real number in (-inf, 100]."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ValueError(f"score must be a number, got {type(x).__name__}")
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"score must be finite, got {v!r}")
    if v > 100.0:
        raise ValueError(f"score must be <= 100, got {v:g}")
    return v


# ---------------------------------------------------------------------------------------------
# local critic (Eq. 5)


def local_critic(obs: Observation, action: Velocity, params: CriticParams, *,
                 suggest: bool) -> CriticResult:
    """Eq. 5 for robot ``obs.me`` taking ``action`` (clamped to v_pref, as executed)."""
    if not (math.isfinite(action.vx) and math.isfinite(action.vy)):
        raise ValueError("local_critic: action must be finite")
    action = clamp_speed(action.vx, action.vy, obs.me.v_pref)[0]
    a = np.array([[action.vx, action.vy]], dtype=np.float64)
    chk = local_check(obs, a, k=params.k, margin=params.collision_margin)
    penalties = _local_penalties(chk, params.n_th)
    total = sum(p.amount for p in penalties)
    sentences = _local_sentences(obs.me.id, penalties, chk, params)
    suggested: Velocity | None = None
    action_part = sum(p.amount for p in penalties if not p.clause.endswith("_now"))
    if suggest and action_part > 0:
        suggested, least_bad = suggest_velocity(obs, action, params, own_check=chk)
        sentences.append(f"try [{suggested.vx:.2f}, {suggested.vy:.2f}]"
                         + (" (least bad)" if least_bad else ""))
    if not penalties:
        reason = _local_ok(obs, chk, params)
    elif action_part == 0:
        reason = "; ".join([*sentences, f"the action keeps t+1 and t+{params.k} clear"])
    else:
        reason = "; ".join(sentences)
    return CriticResult(score=100.0 - total, reason=reason, penalties=penalties,
                        suggested=suggested)


def suggest_velocity(obs: Observation, action: Velocity, params: CriticParams,
                     extra_penalty: np.ndarray | None = None,
                     candidates: np.ndarray | None = None, *,
                     own_check: LocalCheck | None = None) -> tuple[Velocity, bool]:
    """Nearest passing velocity from the robot's velocity set; ``(velocity, least_bad)``.

    ``extra_penalty`` (one value per candidate) lets the global critic add its own clauses.
    ``own_check``: the check of ``action``, when the caller has it (used when clamping
    ``action`` to v_pref leaves it as it is).
    """
    if candidates is None:
        # The velocity set's check is shared with the world model's hint (velocity_set_check);
        # only the proposal's own row is new. Rows are independent, so this is the check of
        # _candidates() row for row.
        vs, chk_vs = velocity_set_check(obs, params.velocity_samples, k=params.k,
                                        margin=params.collision_margin)
        own, own_row = _own_row(obs, action)
        chk_own = own_check if own_check is not None and own == action else local_check(
            obs, own_row, k=params.k, margin=params.collision_margin)
        candidates = np.vstack([vs, own_row])
        pen = np.concatenate([chk_vs.action_penalty(params.n_th),
                              chk_own.action_penalty(params.n_th)])
        clearance = np.concatenate([chk_vs.clearance, chk_own.clearance])
    else:
        chk = local_check(obs, candidates, k=params.k, margin=params.collision_margin)
        pen, clearance = chk.action_penalty(params.n_th), chk.clearance
    if extra_penalty is not None:
        pen = pen + extra_penalty
    # How far inside some human's dis_s the velocity gets within k steps (0: never).
    intrusion = np.maximum(0.0, -clearance)
    blind = _outside_fov(candidates, obs.me.heading, params.fov_deg)
    dist = np.hypot(candidates[:, 0] - action.vx, candidates[:, 1] - action.vy)
    best = int(np.lexsort((dist, blind, intrusion, pen))[0])
    vx, vy = candidates[best]
    return Velocity(_cm(vx), _cm(vy)), bool(pen[best] > 0)


def _outside_fov(v: np.ndarray, heading: float, fov_deg: float) -> np.ndarray:
    """(M,) True where a (non-zero) velocity points outside the FOV cone around ``heading``."""
    if fov_deg >= 360.0:
        return np.zeros(len(v), dtype=bool)
    ang = np.arctan2(v[:, 1], v[:, 0]) - heading
    off = np.abs((ang + np.pi) % (2.0 * np.pi) - np.pi)
    moving = np.hypot(v[:, 0], v[:, 1]) > 1e-9
    return moving & (off > math.radians(fov_deg) / 2.0 + 1e-9)


def _candidates(obs: Observation, params: CriticParams, action: Velocity) -> np.ndarray:
    """The robot's velocity set plus the proposal itself (clipped to v_pref), so that a
    suggestion is never worse than the proposal."""
    me = obs.me
    heading0 = math.atan2(me.gy - me.py, me.gx - me.px)
    vs = velocity_set(me.v_pref, params.velocity_samples, heading0=heading0)
    return np.vstack([vs, _own_row(obs, action)[1]])


def _own_row(obs: Observation, action: Velocity) -> tuple[Velocity, np.ndarray]:
    """The proposal as the simulator executes it (clipped to v_pref), and as a ``(1, 2)`` row."""
    own = clamp_speed(action.vx, action.vy, obs.me.v_pref)[0]
    return own, np.array([[own.vx, own.vy]])


def _local_penalties(chk: LocalCheck, n_th: int) -> list[Penalty]:
    out: list[Penalty] = []
    for clause, mask, d, limit, per in (
        ("social_now", chk.social_now, chk.d_now, chk.dis_s, 5.0),
        ("collision_now", chk.collision_now, chk.d_now, chk.dis_c, 10.0),
        ("social_next", chk.social_next[0], chk.d_next[0], chk.dis_s, 5.0),
        ("collision_next", chk.collision_next[0], chk.d_next[0], chk.dis_c, 10.0),
    ):
        n = int(mask.sum())
        if n:
            idx = np.flatnonzero(mask)
            order = idx[np.argsort(d[idx], kind="stable")]
            out.append(Penalty(clause=clause, amount=per * n, count=n,
                               humans=[int(chk.ids[i]) for i in order],
                               distance=float(d[order[0]]), limit=float(limit[order[0]])))
    n_k = int(chk.social_k[0].sum())
    if n_k > n_th:
        idx = np.flatnonzero(chk.social_k[0])
        out.append(Penalty(clause="high_risk", amount=5.0 * (n_k - n_th), count=n_k,
                           humans=[int(chk.ids[i]) for i in idx],
                           distance=float(chk.d_k[0][idx].min()), limit=float(n_th)))
    return out


def _names(humans: list[int], chk: LocalCheck, d: np.ndarray, most: int = 3) -> str:
    where = {int(h): i for i, h in enumerate(chk.ids)}
    parts = [f"{d[where[h]]:.2f} m of human-{h}" for h in humans[:most]]
    more = f" (+{len(humans) - most} more)" if len(humans) > most else ""
    return " and ".join(parts) + more


def _local_sentences(rid: int, penalties: list[Penalty], chk: LocalCheck,
                     params: CriticParams) -> list[str]:
    by = {p.clause: p for p in penalties}
    out: list[str] = []
    for when, social, collision, d in (("now", "social_now", "collision_now", chk.d_now),
                                       ("at t+1", "social_next", "collision_next",
                                        chk.d_next[0])):
        s, c = by.get(social), by.get(collision)
        if s is None and c is None:
            continue
        main = s or c
        assert main is not None
        amount = (s.amount if s else 0.0) + (c.amount if c else 0.0)
        limit = (f"collision limit is {c.limit:.2f} m" if c else
                 f"social distance is {main.limit:.2f} m")
        lead = (f"robot-{rid} is within" if when == "now"
                else f"action brings robot-{rid} within")
        out.append(f"{lead} {_names(main.humans, chk, d)} {when}; {limit} (-{_amt(amount)})")
    hr = by.get("high_risk")
    if hr is not None:
        out.append(f"at t+{params.k} robot-{rid} would have {hr.count} humans inside social "
                   f"distance, more than {params.n_th} (-{_amt(hr.amount)})")
    return out


def _local_ok(obs: Observation, chk: LocalCheck, params: CriticParams) -> str:
    if not len(chk.ids):
        return f"ok: robot-{obs.me.id} sees no humans"
    return (f"ok: robot-{obs.me.id} keeps every human outside social distance "
            f"{float(chk.dis_s.min()):.2f} m now and at t+1, at most {params.n_th} inside "
            f"at t+{params.k}")


# ---------------------------------------------------------------------------------------------
# global critic (Eq. 6)


class GlobalConflicts(msgspec.Struct, frozen=True):
    """What the global critic's velocity suggestions need of a verdict (:func:`global_verdict`):
    the navigating robots, their predicted trajectories, and the ones in a pair conflict."""

    nav: list[tuple[Observation, Velocity]]
    traj: np.ndarray
    rad: np.ndarray
    dt: float
    conflicted: tuple[int, ...]  # indices into nav, ascending
    sentences: tuple[str, ...]  # the verdict's reason, sentence by sentence


def global_critic(entries: Sequence[tuple[Observation, Velocity]], time: float,
                  params: CriticParams, *, suggest: bool) -> CriticResult:
    """Eq. 6 on the joint action; ``entries`` holds each robot's observation and action.

    Robots whose observation says ``arrived`` no longer navigate: they count in no clause
    of their own, but a parked robot (an arrived entry, or an arrived or failed teammate in
    any entry's observation) is still an obstacle for the pair clauses, standing still.
    ``suggest`` adds a passing velocity for each robot in a conflict
    (:func:`with_global_suggestions`).
    """
    verdict, conflicts = global_verdict(entries, time, params)
    if suggest and conflicts is not None:
        return with_global_suggestions(verdict, conflicts, params)
    return verdict


def global_verdict(entries: Sequence[tuple[Observation, Velocity]], time: float,
                   params: CriticParams) -> tuple[CriticResult, GlobalConflicts | None]:
    """:func:`global_critic` without the suggestions, and what they would need (None when no
    robot is in a conflict): the suggestions are a velocity-set search per conflicted robot,
    most of the critic's time, and only a re-query hands them to anyone."""
    # Actions as the simulator executes them: clamped to each robot's v_pref.
    nav = [(o, clamp_speed(a.vx, a.vy, o.me.v_pref)[0] if math.isfinite(a.vx + a.vy) else a)
           for o, a in entries if not o.me.arrived]
    if not nav:
        return CriticResult(score=100.0, reason="ok: no robot is navigating"), None
    ids = [o.me.id for o, _ in nav]
    parked = _parked(entries, set(ids))
    pos = np.array([(o.me.px, o.me.py) for o, _ in nav] + [(p[1], p[2]) for p in parked],
                   dtype=np.float64)
    act = np.array([(a.vx, a.vy) for _, a in nav] + [(0.0, 0.0)] * len(parked),
                   dtype=np.float64)
    if not np.isfinite(act).all():
        raise ValueError("global_critic: actions must be finite")
    rad = np.array([o.me.radius for o, _ in nav] + [p[3] for p in parked], dtype=np.float64)
    names = ids + [p[0] for p in parked]
    n_nav = len(nav)
    dt = nav[0][0].dt
    limit = rad[:, None] + rad[None, :] + params.collision_margin
    traj = _trajectory(pos, act, dt, params.pair_steps)  # (S, B, 2), S = pair_steps

    penalties: list[Penalty] = []
    sentences: list[str] = []
    conflicted: set[int] = set()
    d_now = _pairwise(pos)
    d_fut = np.stack([_pairwise(p) for p in traj])  # (S, B, B)
    first = np.argmax(d_fut < limit[None], axis=0)  # first step inside the limit (or 0)
    # Every pair at once; the Python loop below visits only the pairs that break a clause,
    # in the same (row-major) order as before (1 225 pairs at 50 robots).
    iu, ju = np.triu_indices(len(pos), 1)
    lim_p = limit[iu, ju]
    now_p = d_now[iu, ju]
    st_p = first[iu, ju]
    fut_p = d_fut[st_p, iu, ju]
    hit = (iu < n_nav) & ((now_p < lim_p) | (fut_p < lim_p))  # two parked robots: nobody's
    for q in np.flatnonzero(hit):
        i, j = int(iu[q]), int(ju[q])
        a, b = names[i], names[j]
        if now_p[q] < lim_p[q]:
            penalties.append(Penalty(clause="robot_collision_now", amount=10.0, count=1,
                                     robots=[a, b], distance=float(now_p[q]),
                                     limit=float(lim_p[q])))
            sentences.append(f"robot-{a} and robot-{b} are {now_p[q]:.2f} m apart now; "
                             f"collision limit is {lim_p[q]:.2f} m (-10)")
        if fut_p[q] < lim_p[q]:
            penalties.append(Penalty(clause="robot_collision_next", amount=10.0, count=1,
                                     robots=[a, b], distance=float(fut_p[q]),
                                     limit=float(lim_p[q])))
            sentences.append(f"joint action brings robot-{a} and robot-{b} within "
                             f"{fut_p[q]:.2f} m at t+{int(st_p[q]) + 1}; collision limit is "
                             f"{lim_p[q]:.2f} m (-10)")
            conflicted.update(k for k in (i, j) if k < n_nav)

    if time > params.time_penalty_after:
        t_m = float(np.mean([params.t_m.get(o.me.type, params.default_t_m) for o, _ in nav]))
        amount = params.time_penalty_rate * max(0.0, time - t_m)
        if amount > 0:
            penalties.append(Penalty(clause="time", amount=amount, count=len(nav),
                                     robots=ids, limit=t_m))
            sentences.append(f"time {time:.2f} s is past {params.time_penalty_after:g} s and "
                             f"the robots' mean navigation time {t_m:.2f} s "
                             f"(-{_amt(amount)})")

    inside_k = _humans_inside_at_k(nav, params.k)
    risky = [o.me.id for (o, _), n in zip(nav, inside_k, strict=True) if n > params.n_th]
    if len(risky) > len(nav) / 2:
        amount = 15.0 * len(risky)
        penalties.append(Penalty(clause="team_high_risk", amount=amount, count=len(risky),
                                 robots=risky, limit=len(nav) / 2))
        who = ", ".join(f"robot-{r}" for r in risky)
        sentences.append(f"at t+{params.k} {len(risky)} of {len(nav)} robots ({who}) have "
                         f"more than {params.n_th} humans inside social distance "
                         f"(-{_amt(amount)})")

    total = sum(p.amount for p in penalties)
    reason = "; ".join(sentences) if sentences else (
        f"ok: {len(nav)} robots keep apart and fewer than half are in high-risk areas")
    verdict = CriticResult(score=100.0 - total, reason=reason, penalties=penalties)
    if not conflicted:
        return verdict, None
    return verdict, GlobalConflicts(nav=nav, traj=traj, rad=rad, dt=dt,
                                    conflicted=tuple(sorted(conflicted)),
                                    sentences=tuple(sentences))


def with_global_suggestions(verdict: CriticResult, conflicts: GlobalConflicts,
                            params: CriticParams) -> CriticResult:
    """``verdict`` with a passing velocity for each conflicted robot, and its sentence."""
    suggestions: dict[int, Velocity] = {}
    sentences = list(conflicts.sentences)
    for i in conflicts.conflicted:
        v = _pair_suggestion(i, conflicts.nav, conflicts.traj, conflicts.rad, conflicts.dt,
                             params)
        if v is not None:
            rid = conflicts.nav[i][0].me.id
            suggestions[rid] = v
            sentences.append(f"robot-{rid} try [{v.vx:.2f}, {v.vy:.2f}]")
    if not suggestions:
        return verdict
    return msgspec.structs.replace(verdict, reason="; ".join(sentences),
                                   suggestions=suggestions)


def _humans_inside_at_k(nav: Sequence[tuple[Observation, Velocity]], k: int) -> np.ndarray:
    """(R,) for each robot, the humans it sees inside its social distance at t+k under its
    action: ``local_check(o, [a], k=k).social_k[0].sum()`` for all robots in one pass (the
    same arithmetic in the same order, so a borderline distance counts the same). One
    ``local_check`` per robot was most of the global critic's time: ~40 us each."""
    rows = [(i, h.px - o.me.px, h.py - o.me.py, h.vx - a.vx, h.vy - a.vy,
             o.me.rho_pref + o.me.radius, h.radius, o.dt)
            for i, (o, a) in enumerate(nav) for h in o.humans]
    if not rows:
        return np.zeros(len(nav), dtype=np.int64)
    m = np.array(rows, dtype=np.float64)
    t = np.float64(k) * m[:, 7]
    rx = m[:, 1] + t * m[:, 3]
    ry = m[:, 2] + t * m[:, 4]
    inside = np.sqrt(rx * rx + ry * ry) < m[:, 5] + m[:, 6]
    return np.bincount(m[:, 0].astype(np.int64), weights=inside,
                       minlength=len(nav)).astype(np.int64)


def _parked(entries: Sequence[tuple[Observation, Velocity]], navigating: set[int]
            ) -> list[tuple[int, float, float, float]]:
    """Robots standing still, as ``(id, x, y, radius)``: arrived entries, and the arrived and
    failed teammates in the entries' observations. A failed robot has no entry (its process
    is gone) and stopped wherever it was, often mid-crossing: only the observations show it."""
    out: dict[int, tuple[int, float, float, float]] = {}
    for o, _ in entries:
        if o.me.arrived:
            out[o.me.id] = (o.me.id, o.me.px, o.me.py, o.me.radius)
    for o, _ in entries:
        for r in o.robots:
            if (r.arrived or r.failed) and r.id not in navigating and r.id not in out:
                out[r.id] = (r.id, r.px, r.py, r.radius)
    return [out[k] for k in sorted(out)]


def _trajectory(pos: np.ndarray, act: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """Positions at t+1 .. t+steps under constant velocities: ``(steps, R, 2)``."""
    s = np.arange(1, max(1, steps) + 1, dtype=np.float64)[:, None, None] * dt
    return pos[None] + s * act[None]


def _pairwise(p: np.ndarray) -> np.ndarray:
    diff = p[:, None, :] - p[None, :, :]
    return np.sqrt((diff * diff).sum(axis=-1))


def _pair_suggestion(i: int, nav: list[tuple[Observation, Velocity]], traj: np.ndarray,
                     rad: np.ndarray, dt: float, params: CriticParams) -> Velocity | None:
    """Robot i's nearest velocity that clears the others' predicted positions (and Eq. 5)."""
    obs, action = nav[i]
    cand = _candidates(obs, params, action)
    here = np.array([[obs.me.px, obs.me.py]])
    mine = _trajectory(here.repeat(len(cand), 0), cand, dt, len(traj))  # (S, M, 2)
    others = np.delete(np.arange(traj.shape[1]), i)  # every other body, parked ones included
    diff = mine[:, :, None, :] - traj[:, others][:, None, :, :]  # (S, M, B-1, 2)
    d = np.sqrt((diff * diff).sum(axis=-1)).min(axis=0)  # (M, B-1)
    lim = rad[i] + rad[others] + params.collision_margin
    extra = 10.0 * (d < lim[None, :]).sum(axis=1)
    v, _ = suggest_velocity(obs, action, params, extra_penalty=extra, candidates=cand)
    return v


def _amt(x: float) -> str:
    return f"{x:g}" if float(x).is_integer() else f"{x:.2f}"


def _cm(x: float) -> float:
    return round(float(x), 2) + 0.0  # centimetres; "+ 0.0" turns -0.0 into 0.0


# ---------------------------------------------------------------------------------------------
# the interfaces shared with the LLM critics


@runtime_checkable
class LocalCritic(Protocol):
    """Scores one robot's proposed action (rule, LLM or hybrid)."""

    async def score(self, obs: Observation, action: Velocity, deadline: Deadline
                    ) -> CriticResult: ...


@runtime_checkable
class GlobalCritic(Protocol):
    """Scores the joint action of the robots (leader only)."""

    async def score(self, entries: Sequence[tuple[Observation, Velocity]], time: float,
                    deadline: Deadline) -> CriticResult: ...


class RuleLocalCritic:
    """Eq. 5 computed exactly in code; never slow, so the deadline is not consulted."""

    def __init__(self, params: CriticParams, suggest: bool) -> None:
        self.params = params
        self.suggest = suggest

    async def score(self, obs: Observation, action: Velocity, deadline: Deadline
                    ) -> CriticResult:
        del deadline
        return local_critic(obs, action, self.params, suggest=self.suggest)


class RuleGlobalCritic:
    """Eq. 6 computed exactly in code."""

    def __init__(self, params: CriticParams, suggest: bool) -> None:
        self.params = params
        self.suggest = suggest

    async def score(self, entries: Sequence[tuple[Observation, Velocity]], time: float,
                    deadline: Deadline) -> CriticResult:
        del deadline
        return global_critic(entries, time, self.params, suggest=self.suggest)
