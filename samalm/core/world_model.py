"""The per-robot spatio-temporal world model G_i (Eq. 1) and its text T_i.

Built from one robot's observation ``o_i`` (plus its previous observation, for trends and speed
changes), never from ground truth:

* nodes: the self node ``[p, v, g]``; one ``[p, v]`` node per observed human and teammate;
* spatial edges (HRI, RRI): the distance now and its trend (shrinking / stable / growing, with
  the rate in m/s); the rate is the change since the previous observation when the entity was
  seen then, otherwise the instantaneous rate from the relative velocity;
* temporal edges: the self node's distance to its goal; for every human and robot the change
  of speed since the previous observation and the constant-velocity position at t+1.

``render_text`` writes the graph compactly (sorted by id, centimetres) for a small LLM; the
static task description ``TASK_DESCRIPTION`` (T̄) goes first in a prompt so that the server's
prefix cache can reuse it. With ``hints=True`` (enhanced profile) the model also holds
quantities small models cannot compute: the velocity straight to the goal at the preferred
speed, per human the closest distance and the time to it if the robot took that velocity,
and, when that velocity would bring a human inside the social distance within k steps, a
"safer velocity" judged by the local critic's own geometry. ``hints=False`` is paper-faithful.
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec
import numpy as np

from samalm.core.checks import COLLISION_MARGIN, local_check, velocity_set_check
from samalm.core.velocity_set import goal_velocity
from samalm.state import Observation

__all__ = [
    "TASK_DESCRIPTION",
    "TASK_DESCRIPTION_HINTS",
    "AgentNode",
    "Hints",
    "HumanHint",
    "SelfNode",
    "SpatialEdge",
    "TemporalEdge",
    "WorldModel",
    "build_world_model",
    "render_text",
    "task_description",
]

TREND_EPS = 0.05  # m/s; slower changes of distance read as "stable"

Vec = tuple[float, float]
Kind = Literal["human", "robot"]
Trend = Literal["shrinking", "stable", "growing"]


class SelfNode(msgspec.Struct, frozen=True):
    """V_r = [p, v, g] plus the robot's personality (type, radius, speed, social distance)."""

    id: int
    type: str
    p: Vec
    v: Vec
    g: Vec
    radius: float
    v_pref: float
    rho_pref: float


class AgentNode(msgspec.Struct, frozen=True):
    """V_H / V_R = [p, v] of an observed human or teammate."""

    kind: Kind
    id: int
    p: Vec
    v: Vec
    radius: float
    type: str = ""  # robot type; "" for humans
    arrived: bool = False  # a teammate parked at its goal
    failed: bool = False  # a teammate whose process is gone, standing where it stopped


class SpatialEdge(msgspec.Struct, frozen=True):
    """HRI/RRI edge: distance now (centre to centre) and its trend; rate < 0 is shrinking."""

    kind: Kind
    id: int
    distance: float
    trend: Trend
    rate: float
    source: Literal["history", "velocity"]


class TemporalEdge(msgspec.Struct, frozen=True):
    """Change of speed since the previous observation (None: not seen then) and p at t+1."""

    kind: Kind
    id: int
    speed_change: float | None
    next_p: Vec


class HumanHint(msgspec.Struct, frozen=True):
    """If the robot took the goal velocity: closest distance to this human and when (s)."""

    id: int
    closest: float
    time: float


class Hints(msgspec.Struct, frozen=True):
    goal_velocity: Vec
    humans: list[HumanHint]
    safer_velocity: Vec | None = None
    safer_from: list[int] = []  # the humans the goal velocity would bring too close


class WorldModel(msgspec.Struct, frozen=True):
    step: int
    time: float
    dt: float
    me: SelfNode
    goal_distance: float
    humans: list[AgentNode]
    robots: list[AgentNode]
    spatial: list[SpatialEdge]
    temporal: list[TemporalEdge]
    hints: Hints | None = None


TASK_DESCRIPTION = (
    "You drive one robot of a team that crosses a crowd of walking humans. Every step "
    "choose the robot's velocity [vx, vy] in m/s, x to the right, y up. Reach the "
    "goal quickly; never collide with a human or robot; keep humans outside your social "
    "distance; never exceed your preferred speed.\n"
    "Observation lines: t = time in s. 'me': your position p, velocity v, goal g and distance "
    "to it. One line per human (human-N) and teammate (robot-N) you see: p, v, d = distance "
    "to you and its trend (shrinking/stable/growing) with the rate in m/s, dv = change of "
    "speed since the last step, next = its position next step; 'arrived' = a teammate parked "
    "at its goal. Metres, m/s."
)

_HINTS_LEGEND = (
    "\nHints: 'cpa X@Ys' on a human line = if you take the goal velocity, the closest "
    "distance to that human is X m, Y s from now. 'goal velocity' = straight to the goal at "
    "your preferred speed. 'safer velocity', when present, keeps every human outside your "
    "social distance: prefer it."
)

TASK_DESCRIPTION_HINTS = TASK_DESCRIPTION + _HINTS_LEGEND


def task_description(hints: bool) -> str:
    """T̄ for a profile: the faithful text, plus the hint legend when hints are on."""
    return TASK_DESCRIPTION_HINTS if hints else TASK_DESCRIPTION


def build_world_model(obs: Observation, prev: Observation | None, *, hints: bool,
                      k: int = 4, n_th: int = 3, velocity_samples: int = 48,
                      margin: float = COLLISION_MARGIN) -> WorldModel:
    """G_i from ``obs`` (and ``prev``, the same robot's previous observation, if any).

    ``k``, ``n_th``, ``velocity_samples`` and ``margin`` only shape the hints: pass the local
    critic's (``CriticParams``), so that the "safer velocity" is one the critic passes.
    """
    me = obs.me
    here = (me.px, me.py)
    elapsed = obs.time - prev.time if prev is not None else 0.0
    # (kind, id) -> (distance, vx, vy) in the previous observation
    before: dict[tuple[Kind, int], tuple[float, float, float]] = {}
    if prev is not None and elapsed > 0:
        pp = (prev.me.px, prev.me.py)
        for h in prev.humans:
            before["human", h.id] = (math.hypot(h.px - pp[0], h.py - pp[1]), h.vx, h.vy)
        for r in prev.robots:
            before["robot", r.id] = (math.hypot(r.px - pp[0], r.py - pp[1]), r.vx, r.vy)

    humans = sorted((AgentNode("human", h.id, (h.px, h.py), (h.vx, h.vy), h.radius)
                     for h in obs.humans), key=lambda n: n.id)
    robots = sorted((AgentNode("robot", r.id, (r.px, r.py), (r.vx, r.vy), r.radius, r.type,
                               r.arrived, r.failed) for r in obs.robots), key=lambda n: n.id)
    spatial: list[SpatialEdge] = []
    temporal: list[TemporalEdge] = []
    for n in (*humans, *robots):
        dx, dy = n.p[0] - here[0], n.p[1] - here[1]
        dist = math.hypot(dx, dy)
        old = before.get((n.kind, n.id))
        if old is not None:
            rate, source = (dist - old[0]) / elapsed, "history"
            dv: float | None = math.hypot(*n.v) - math.hypot(old[1], old[2])
        else:
            rvx, rvy = n.v[0] - me.vx, n.v[1] - me.vy
            rate = (dx * rvx + dy * rvy) / dist if dist > 1e-9 else 0.0
            source, dv = "velocity", None
        trend: Trend = ("shrinking" if rate < -TREND_EPS else
                        "growing" if rate > TREND_EPS else "stable")
        spatial.append(SpatialEdge(n.kind, n.id, dist, trend, rate, source))
        temporal.append(TemporalEdge(n.kind, n.id, dv,
                                     (n.p[0] + n.v[0] * obs.dt, n.p[1] + n.v[1] * obs.dt)))
    return WorldModel(
        step=obs.step, time=obs.time, dt=obs.dt,
        me=SelfNode(me.id, me.type, here, (me.vx, me.vy), (me.gx, me.gy), me.radius,
                    me.v_pref, me.rho_pref),
        goal_distance=math.hypot(me.gx - me.px, me.gy - me.py),
        humans=humans, robots=robots, spatial=spatial, temporal=temporal,
        hints=_hints(obs, k, n_th, velocity_samples, margin) if hints else None,
    )


def render_text(wm: WorldModel) -> str:
    """T_i: one line for the robot, one per human, one per teammate, then the hints.

    Numbers are centimetres (``.2f``) with the sign of a negative zero dropped ("-0.00" is
    "0.00"). ~100 numbers per text, rendered by every robot before its LLM call: they are
    formatted in place and the negative zeros fixed once over the whole text, which is what
    a per-number helper did (``_f``), at half the cost.
    """
    me = wm.me
    lines = [f"t={wm.time:.2f}s me robot-{me.id} {me.type} p({me.p[0]:.2f},{me.p[1]:.2f}) "
             f"v({me.v[0]:.2f},{me.v[1]:.2f}) g({me.g[0]:.2f},{me.g[1]:.2f}) "
             f"{wm.goal_distance:.2f}m to goal"]
    edges = {(e.kind, e.id): e for e in wm.spatial}
    temps = {(e.kind, e.id): e for e in wm.temporal}
    cpa = {h.id: h for h in wm.hints.humans} if wm.hints else {}
    for n in (*wm.humans, *wm.robots):
        e, t = edges[n.kind, n.id], temps[n.kind, n.id]
        name = (f"human-{n.id}" if n.kind == "human" else
                f"robot-{n.id} {n.type}{_standing(n)}")
        trend = e.trend if e.trend == "stable" else f"{e.trend} {abs(e.rate):.2f}"
        dv = "" if t.speed_change is None else f" dv{_s(t.speed_change)}"
        line = (f"{name} p({n.p[0]:.2f},{n.p[1]:.2f}) v({n.v[0]:.2f},{n.v[1]:.2f}) "
                f"d{e.distance:.2f} {trend}{dv} next({t.next_p[0]:.2f},{t.next_p[1]:.2f})")
        if n.kind == "human" and n.id in cpa:
            line += f" cpa {cpa[n.id].closest:.2f}@{cpa[n.id].time:.1f}s"
        lines.append(line)
    if wm.hints is not None:
        lines.append(f"goal velocity {_a(wm.hints.goal_velocity)}")
        if wm.hints.safer_velocity is not None:
            who = ", ".join(f"human-{h}" for h in wm.hints.safer_from)
            lines.append(f"safer velocity {_a(wm.hints.safer_velocity)} (avoids {who})")
    # "-0.00" can only be a whole number here: .2f numbers end two digits after the point,
    # names and words hold no "-0.", and times (.1f) are never negative.
    return "\n".join(lines).replace("-0.00", "0.00")


# ---------------------------------------------------------------------------------------------
# private helpers


def _hints(obs: Observation, k: int, n_th: int, samples: int, margin: float) -> Hints:
    me = obs.me
    gv = goal_velocity(me.px, me.py, me.gx, me.gy, me.v_pref, obs.dt)
    humans: list[HumanHint] = []
    for h in sorted(obs.humans, key=lambda h: h.id):
        rx, ry = h.px - me.px, h.py - me.py
        wx, wy = h.vx - gv[0], h.vy - gv[1]
        w2 = wx * wx + wy * wy
        tca = max(0.0, -(rx * wx + ry * wy) / w2) if w2 > 1e-12 else 0.0
        humans.append(HumanHint(h.id, math.hypot(rx + wx * tca, ry + wy * tca), tca))
    chk = local_check(obs, np.array([gv]), k=k, margin=margin)
    safer: Vec | None = None
    safer_from: list[int] = []
    if len(chk.ids) and (chk.clearance[0] < 0.0 or chk.action_penalty(n_th)[0] > 0):
        cand, cc = velocity_set_check(obs, samples, k=k, margin=margin)
        pen = cc.action_penalty(n_th)
        dist = np.hypot(cand[:, 0] - gv[0], cand[:, 1] - gv[1])
        # Least intrusion into any dis_s up to t+k first (0 = safe), then unpenalised, then
        # closest to the goal velocity.
        best = int(np.lexsort((dist, pen, np.maximum(0.0, -cc.clearance)))[0])
        safer = (float(cand[best, 0]), float(cand[best, 1]))
        safer_from = sorted(int(h) for h in chk.ids[chk.human_clearance[0] < 0.0])
    return Hints(goal_velocity=gv, humans=humans, safer_velocity=safer, safer_from=safer_from)


def _f(x: float) -> str:
    # Dropping the sign of a negative zero ("-0.00"), as render_text does for a whole text.
    s = f"{x:.2f}"
    return s[1:] if s[0] == "-" and not s.strip("-0.") else s


def _s(x: float) -> str:
    r = round(x, 2) + 0.0
    return f"+{r:.2f}" if r > 0 else f"{r:.2f}"


def _a(p: Vec) -> str:
    return f"[{_f(p[0])}, {_f(p[1])}]"


def _standing(n: AgentNode) -> str:
    # Only a team with a failed robot shows "stopped (failed)", so the legend (the static
    # prompt, prefix-cached, the same in every run of Table I) does not spell it out.
    return " arrived" if n.arrived else " stopped (failed)" if n.failed else ""
