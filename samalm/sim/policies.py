"""Non-LLM reference policies: the floor (straight to goal) and ORCA-driven robots.

Both act on an :class:`~samalm.state.Observation` only, i.e. on what the robot perceives;
neither ever sees pedestrian goals.
"""

from __future__ import annotations

import math

import pyrvo

from samalm.config import SimConfig
from samalm.state import Observation, Velocity

__all__ = ["OrcaRobotPolicy", "goal_policy"]


def goal_policy(obs: Observation) -> Velocity:
    """Straight to the goal at ``v_pref``, slowing down to stop on it; zero once arrived."""
    me = obs.me
    if me.arrived:
        return Velocity(0.0, 0.0)
    dx, dy = me.gx - me.px, me.gy - me.py
    dist = math.hypot(dx, dy)
    if dist < 1e-9:
        return Velocity(0.0, 0.0)
    speed = min(me.v_pref, dist / obs.dt)
    return Velocity(dx / dist * speed, dy / dist * speed)


class OrcaRobotPolicy:
    """ORCA on what the robot observes, with its type's radius and speed.

    Each call builds a small pyrvo simulator (agent 0 the robot, then the observed humans and
    teammates moving at their observed velocities) and returns the robot's ORCA velocity
    towards :func:`goal_policy`'s preferred velocity. Parameters follow CrowdNav's ORCA policy
    (neighbour distance 10 m, 10 neighbours, time horizon 5 s); ``safety_space`` pads the
    robot's radius because humans only approximately reciprocate.
    """

    def __init__(
        self,
        sim_cfg: SimConfig,
        *,
        safety_space: float = 0.05,
        time_horizon: float | None = None,
    ) -> None:
        self.cfg = sim_cfg
        self.safety_space = safety_space
        self.time_horizon = time_horizon if time_horizon is not None else sim_cfg.orca_time_horizon

    def act(self, obs: Observation) -> Velocity:
        me = obs.me
        if me.arrived:
            return Velocity(0.0, 0.0)
        cfg, th = self.cfg, self.time_horizon
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(obs.dt)
        nd, mn = cfg.orca_neighbor_dist, max(cfg.orca_max_neighbors, 1)
        pref = goal_policy(obs)
        sim.add_agent((me.px, me.py), nd, mn, th, th, me.radius + 0.01 + self.safety_space,
                      me.v_pref, (me.vx, me.vy))
        sim.set_agent_pref_velocity(0, (pref.vx, pref.vy))
        others = [(h.px, h.py, h.vx, h.vy, h.radius) for h in obs.humans]
        others += [(r.px, r.py, r.vx, r.vy, r.radius) for r in obs.robots]
        for k, (px, py, vx, vy, rad) in enumerate(others, start=1):
            speed = math.hypot(vx, vy)
            sim.add_agent((px, py), nd, mn, th, th, rad + 0.01, max(speed, 1e-3), (vx, vy))
            sim.set_agent_pref_velocity(k, (vx, vy))
        sim.do_step()
        v = sim.get_agent_velocity(0)
        vx, vy = float(v.x), float(v.y)
        speed = math.hypot(vx, vy)
        if not math.isfinite(speed):
            return Velocity(0.0, 0.0)
        if speed > me.v_pref:  # float32 rounding can exceed the limit by an ulp
            vx, vy = vx * me.v_pref / speed, vy * me.v_pref / speed
        return Velocity(vx, vy)
