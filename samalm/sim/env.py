"""The ground-truth crowd world, shaped like a PettingZoo ParallelEnv.

>>> from samalm.config import load_config
>>> env = CrowdEnv(load_config("fov90_h5_r3").sim)
>>> obs = env.reset(seed=0)
>>> obs, events, done = env.step({i: (0.0, 0.0) for i in env.agents})
>>> sorted(obs), env.step_index, done
([0, 1, 2], 1, False)

One step, top to bottom (:meth:`CrowdEnv.step`):

1. read each navigating robot's command (absent/invalid: stand still, event
   ``missing_command``), clip it to the type's ``v_pref``, turn the heading towards it;
2. humans: new goals on arrival or at random, preferred velocities, one ORCA step of the shared
   pyrvo simulator (robots inside it when visible);
3. robots move holonomically; a robot whose swept path comes within its radius of its goal
   stops at the closest point and parks there (``arrival``);
4. swept collision checks robot–human and robot–robot, onset of human–human overlaps;
5. timeout; done on a collision, a timeout, or when no robot is still navigating;
6. observations: own state, humans inside the FOV cone and sensor range, all teammates.

Randomness comes from the seed only: the scenario from ``PCG64(seed)``, the dynamics (goal
changes) from ``PCG64([seed, 1])``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import msgspec
import numpy as np

from samalm.config import ROBOT_TYPES, SimConfig
from samalm.sim.events import Event
from samalm.sim.geometry import close_pairs, fov_mask, segment_point_min, swept_min_distance
from samalm.sim.history import StateHistory
from samalm.sim.metrics import ARRIVED, FAILED, NAVIGATING, EpisodeMetrics, compute_metrics
from samalm.sim.pedestrians import Crowd
from samalm.sim.records import EpisodeRecord, StepState
from samalm.sim.scenario import Scenario, generate_scenario, make_rng, sample_human_goal
from samalm.state import HumanObs, Observation, RobotObs, SelfState, Velocity

__all__ = ["Action", "CrowdEnv"]

Action = tuple[float, float] | Velocity
_EPS_SPEED = 1e-9


class CrowdEnv:
    """Seeded crowd world with ``cfg.robots`` robots (ids ``0..N-1``) and ``cfg.humans`` humans.

    Give ``scenario`` (or use :meth:`from_scenario`) to replay a constructed situation; the
    seed of :meth:`reset` then only drives the humans' random goal changes.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "samalm_crowd_v1"}

    def __init__(self, cfg: SimConfig, *, scenario: Scenario | None = None) -> None:
        if scenario is not None:  # the scenario decides how many agents there are
            cfg = msgspec.structs.replace(
                cfg, robots=len(scenario.robot_starts), humans=len(scenario.human_starts)
            )
        self.cfg = cfg
        self._fixed = scenario
        self.possible_agents: list[int] = list(range(cfg.robots))
        self.seed: int | None = None
        self._done = True
        self._events: list[Event] = []
        self._metrics: EpisodeMetrics | None = None
        self.robot_types: dict[int, str] = {}

    @classmethod
    def from_scenario(cls, cfg: SimConfig, scenario: Scenario) -> CrowdEnv:
        """An env whose every reset starts from ``scenario`` (robot/human counts taken from it)."""
        return cls(cfg, scenario=scenario)

    # -----------------------------------------------------------------------------------------
    # PettingZoo-like API

    def reset(self, seed: int) -> dict[int, Observation]:
        """Start test case ``seed``; returns every robot's observation."""
        cfg = self.cfg
        sc = self._fixed if self._fixed is not None else generate_scenario(cfg, seed)
        self.seed = int(seed)
        self._scenario = sc
        self._rng = make_rng(self.seed, 1)
        self._types = list(sc.robot_types)
        R, H = len(sc.robot_starts), len(sc.human_starts)
        self.possible_agents = list(range(R))
        self.robot_types = dict(enumerate(self._types))
        self._vpref = np.array([ROBOT_TYPES[t].v_pref for t in self._types], dtype=np.float64)
        self._rpos = np.array(sc.robot_starts, dtype=np.float64).reshape(R, 2)
        self._rvel = np.zeros((R, 2))
        self._goals = np.array(sc.robot_goals, dtype=np.float64).reshape(R, 2)
        to_goal = self._goals - self._rpos
        self._heading = np.arctan2(to_goal[:, 1], to_goal[:, 0])
        self._status = np.full(R, NAVIGATING, dtype=np.int8)
        # pyrvo keeps float32 state: start from the same rounded positions it holds.
        self._hpos = np.array(sc.human_starts, dtype=np.float32).astype(np.float64).reshape(H, 2)
        self._hvel = np.zeros((H, 2))
        self._hgoal = np.array(sc.human_goals, dtype=np.float64).reshape(H, 2)
        self._hspeed = np.array(sc.human_speeds, dtype=np.float64).reshape(H)
        self._crowd = Crowd(cfg, self._hpos, self._hspeed, self._rpos, self._vpref)
        self._overlaps = np.empty(0, dtype=np.int64)  # keys i*H + j of overlapping pairs
        self._step = 0
        self._done = False
        self._events = []
        self._metrics = None
        self.dropped_actions = 0  # actions for unknown or non-navigating robots
        self._hist = StateHistory({
            "rpos": ((R, 2), "float64"), "rvel": ((R, 2), "float64"), "heading": ((R,), "float64"),
            "status": ((R,), "int8"), "hpos": ((H, 2), "float64"), "hvel": ((H, 2), "float64"),
        })
        self._push_history()
        return self.observe()

    def step(
        self, actions: Mapping[int, Action | Any]
    ) -> tuple[dict[int, Observation], list[Event], bool]:
        """Apply one velocity command per navigating robot and advance ``dt`` seconds."""
        if self._done:
            raise RuntimeError("episode is done (or not started): call reset(seed) first")
        cfg = self.cfg
        step = self._step + 1
        now = step * cfg.dt
        events: list[Event] = []
        nav = self._status == NAVIGATING
        R = len(nav)

        # 1. commands
        cmd = np.zeros((R, 2))
        for rid in np.flatnonzero(nav).tolist():
            raw = actions.get(rid)
            v = None if raw is None else _parse_action(raw)
            if v is None:
                events.append(Event(step, now, "missing_command", rid,
                                    detail="absent" if raw is None else "invalid"))
                continue
            cmd[rid] = v
        self.dropped_actions += sum(
            1 for k in actions
            if not (isinstance(k, int | np.integer) and k in self.robot_types and nav[int(k)])
        )
        speed = np.hypot(cmd[:, 0], cmd[:, 1])
        over = speed > self._vpref
        if over.any():
            cmd[over] *= (self._vpref[over] / speed[over])[:, None]
        moving = speed > _EPS_SPEED
        if moving.any():
            self._heading[moving] = np.arctan2(cmd[moving, 1], cmd[moving, 0])

        # 2. humans
        h0 = self._hpos
        pref = self._human_pref()
        h1, hv1 = self._crowd.step(pref, self._rpos, self._rvel, cmd)

        # 3. robots
        p0 = self._rpos
        p1 = p0 + cmd * cfg.dt
        dgoal, tgoal = segment_point_min(p0, p1, self._goals)
        arrive = nav & (dgoal < cfg.robot_radius)
        if arrive.any():
            p1[arrive] = p0[arrive] + tgoal[arrive, None] * (p1[arrive] - p0[arrive])
            for rid in np.flatnonzero(arrive).tolist():
                events.append(Event(step, now, "arrival", rid, distance=float(dgoal[rid])))

        # 4. collisions, swept over the step
        collided = False
        hh = cfg.robot_radius + cfg.human_radius
        if len(h0):
            d_rh = swept_min_distance(p0[:, None, :], p1[:, None, :], h0[None], h1[None])
            for r, h in np.argwhere((d_rh < hh) & nav[:, None]).tolist():
                events.append(Event(step, now, "collision_human", r, other=h,
                                    distance=float(d_rh[r, h])))
                collided = True
        if R > 1:
            d_rr = swept_min_distance(p0[:, None, :], p1[:, None, :], p0[None], p1[None])
            hit = np.triu(d_rr < 2.0 * cfg.robot_radius, 1) & (nav[:, None] | nav[None, :])
            for a, b in np.argwhere(hit).tolist():
                events.append(Event(step, now, "collision_robot", a, other=b,
                                    distance=float(d_rr[a, b])))
                collided = True
        events.extend(self._overlap_onsets(h1, step, now))

        # commit the new state
        vel = cmd.copy()
        vel[arrive] = 0.0
        self._rpos, self._rvel = p1, vel
        self._status[arrive] = ARRIVED
        self._hpos, self._hvel = h1, hv1
        self._step = step

        # 5. outcome
        still = self._status == NAVIGATING
        if collided or not still.any():
            self._done = True
        elif now >= cfg.time_limit - 1e-9:
            for rid in np.flatnonzero(still).tolist():
                events.append(Event(step, now, "timeout", rid))
            self._done = True
        self._events.extend(events)
        self._push_history()
        return self.observe(), events, self._done

    @property
    def agents(self) -> list[int]:
        """Robots still navigating (empty once the episode is done)."""
        if self._done:
            return []
        return np.flatnonzero(self._status == NAVIGATING).tolist()

    @property
    def done(self) -> bool:
        return self._done

    @property
    def time(self) -> float:
        return self._step * self.cfg.dt

    @property
    def step_index(self) -> int:
        return self._step

    @property
    def events(self) -> list[Event]:
        """Every event of the episode so far."""
        return list(self._events)

    def mark_failed(self, robot_id: int, reason: str) -> bool:
        """A robot's process died: it stops where it is and counts as failed.

        Returns False (and changes nothing) when the robot is not navigating any more.
        """
        if robot_id not in self.robot_types:
            raise ValueError(f"mark_failed: no robot {robot_id!r}")
        if self._done or self._status[robot_id] != NAVIGATING:
            return False
        self._status[robot_id] = FAILED
        self._rvel[robot_id] = 0.0
        # The current state already shows it failed, so it does not navigate from here on.
        self._hist.set_last("status", self._status)
        self._hist.set_last("rvel", self._rvel)
        self._events.append(Event(self._step, self.time, "robot_failed", robot_id,
                                  detail=" ".join(str(reason).split())[:200]))
        if not (self._status == NAVIGATING).any():
            self._done = True
        self._metrics = None
        return True

    def mark_rejoined(self, robot_id: int) -> bool:
        """A failed robot's process is back (a new one with the same id, or a link that healed
        after the lease): it navigates again from where it stopped.

        Returns False (and changes nothing) when the robot is not failed or the episode is done.
        """
        if robot_id not in self.robot_types:
            raise ValueError(f"mark_rejoined: no robot {robot_id!r}")
        if self._done or self._status[robot_id] != FAILED:
            return False
        self._status[robot_id] = NAVIGATING
        self._hist.set_last("status", self._status)
        self._events.append(Event(self._step, self.time, "robot_rejoined", robot_id))
        self._metrics = None
        return True

    # -----------------------------------------------------------------------------------------
    # observations, state, metrics, record

    def observe(self) -> dict[int, Observation]:
        """Every robot's current observation (arrived and failed robots included)."""
        cfg = self.cfg
        R = len(self._rpos)
        now = self.time
        vis = fov_mask(self._rpos, self._heading, self._hpos, cfg.fov_deg, cfg.sensor_range)
        seen = np.flatnonzero(vis.any(axis=0)).tolist()
        hp, hv = self._hpos.tolist(), self._hvel.tolist()
        hr = cfg.human_radius
        humans = {j: HumanObs(j, hp[j][0], hp[j][1], hv[j][0], hv[j][1], hr) for j in seen}
        rp, rv, g = self._rpos.tolist(), self._rvel.tolist(), self._goals.tolist()
        status = self._status.tolist()
        heading = self._heading.tolist()
        rr = cfg.robot_radius
        team = [
            RobotObs(i, self._types[i], rp[i][0], rp[i][1], rv[i][0], rv[i][1], rr,
                     status[i] == ARRIVED, status[i] == FAILED)
            for i in range(R)
        ]
        out: dict[int, Observation] = {}
        for i in range(R):
            t = ROBOT_TYPES[self._types[i]]
            me = SelfState(
                i, t.name, rp[i][0], rp[i][1], rv[i][0], rv[i][1], g[i][0], g[i][1],
                rr, t.v_pref, t.rho_pref, heading[i], status[i] == ARRIVED,
            )
            out[i] = Observation(
                self._step, now, cfg.dt, me,
                tuple(humans[j] for j in np.flatnonzero(vis[i]).tolist()),
                tuple(team[k] for k in range(R) if k != i),
            )
        return out

    def state(self) -> StepState:
        """The full ground truth now (for viewers and recorders)."""
        return self._state_at(len(self._hist) - 1)

    def metrics(self) -> EpisodeMetrics:
        """Metrics of the episode so far (final once ``done``)."""
        if self._metrics is not None:
            return self._metrics
        h = self._hist
        m = compute_metrics(
            robot_pos=h.array("rpos"),
            human_pos=h.array("hpos"),
            robot_status=h.array("status"),
            robot_goals=self._goals,
            robot_types=self._types,
            events=self._events,
            robot_radius=self.cfg.robot_radius,
            human_radius=self.cfg.human_radius,
            dt=self.cfg.dt,
        )
        if self._done:
            self._metrics = m
        return m

    def record(
        self,
        decisions: list[Any] | None = None,
        status: str = "completed",
        *,
        name: str = "",
        config: dict[str, Any] | None = None,
        error: str = "",
    ) -> EpisodeRecord:
        """The episode as an :class:`EpisodeRecord` (write it with ``write_record``).

        ``decisions``: one mapping per step, or its bytes from ``records.encode_part`` (the
        simulator's finished steps), which the record's encoder writes as they are.
        """
        if self.seed is None:
            raise RuntimeError("record(): call reset(seed) first")
        return EpisodeRecord(
            name=name,
            seed=self.seed,
            sim=self.cfg,
            config=dict(config or {}),
            robot_types=list(self._types),
            steps=[self._state_at(k) for k in range(len(self._hist))],
            events=list(self._events),
            metrics=self.metrics(),
            decisions=list(decisions or []),
            status=status,
            error=error,
        )

    # -----------------------------------------------------------------------------------------
    # private helpers

    def _push_history(self) -> None:
        self._hist.append(rpos=self._rpos, rvel=self._rvel, heading=self._heading,
                          status=self._status, hpos=self._hpos, hvel=self._hvel)

    def _state_at(self, k: int) -> StepState:
        h = self._hist
        return StepState(
            step=k,
            time=k * self.cfg.dt,
            robot_pos=h.row("rpos", k).tolist(),
            robot_vel=h.row("rvel", k).tolist(),
            robot_heading=h.row("heading", k).tolist(),
            robot_goal=self._goals.tolist(),
            robot_status=h.row("status", k).astype(int).tolist(),
            human_pos=h.row("hpos", k).tolist(),
            human_vel=h.row("hvel", k).tolist(),
        )

    def _human_pref(self) -> np.ndarray:
        """Preferred velocities; draws new goals first (on arrival, or with goal_change_prob)."""
        cfg = self.cfg
        pos, goal, vmax = self._hpos, self._hgoal, self._hspeed
        H = len(pos)
        if H == 0:
            return np.zeros((0, 2))
        d = goal - pos
        dist = np.hypot(d[:, 0], d[:, 1])
        if self._scenario.resample_goals:
            # Always H draws per step, so the stream does not depend on who arrived.
            change = (self._rng.random(H) < cfg.goal_change_prob) | (dist < cfg.human_radius)
            if change.any():
                for j in np.flatnonzero(change).tolist():
                    goal[j] = sample_human_goal(cfg, self._rng, pos[j], float(vmax[j]))
                d = goal - pos
                dist = np.hypot(d[:, 0], d[:, 1])
        # Full speed towards the goal, slowing down to land on it exactly.
        speed = np.minimum(vmax, dist / cfg.dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(dist > 1e-9, speed / np.where(dist > 1e-9, dist, 1.0), 0.0)
        return d * scale[:, None]

    def _overlap_onsets(self, hpos: np.ndarray, step: int, now: float) -> list[Event]:
        H = len(hpos)
        if H < 2:
            return []
        i, j = close_pairs(hpos, 2.0 * self.cfg.human_radius)
        keys = i * H + j
        new = ~np.isin(keys, self._overlaps, assume_unique=True) if len(self._overlaps) else \
            np.ones(len(keys), dtype=bool)
        self._overlaps = keys
        out = []
        for a, b in zip(i[new].tolist(), j[new].tolist(), strict=True):
            dist = math.hypot(hpos[a, 0] - hpos[b, 0], hpos[a, 1] - hpos[b, 1])
            out.append(Event(step, now, "human_overlap", -1, other=b, distance=dist, human=a))
        return out


def _parse_action(raw: Any) -> tuple[float, float] | None:
    """A finite (vx, vy) from a Velocity, tuple, list or array; None when unusable."""
    try:
        if isinstance(raw, Velocity):
            vx, vy = float(raw.vx), float(raw.vy)
        else:
            if len(raw) != 2:
                return None
            vx, vy = float(raw[0]), float(raw[1])
    except (TypeError, ValueError, IndexError):
        return None
    if not (math.isfinite(vx) and math.isfinite(vy)):
        return None
    return vx, vy
