"""ORCA pedestrians through ONE shared pyrvo simulator.

Agents ``0..H-1`` are humans. When robots are visible to humans, agents ``H..H+R-1`` are the
robots: ORCA agents with ``max_neighbors = 0`` (they avoid nobody), whose position and velocity
are overwritten from the ground truth before every step and whose preferred velocity is the
robot's command, so the humans see them move as commanded. When robots are invisible they are
not added at all. pyrvo has no remove-agent call and an out-of-range index segfaults, so every
index is checked here in Python; a new episode builds a new simulator. Its state is float32.
"""

from __future__ import annotations

import numpy as np
import pyrvo

from samalm.config import SimConfig

__all__ = ["Crowd"]

# CrowdNav's ORCA adds 0.01 m to the radius so that touching agents count as colliding.
_RADIUS_PAD = 0.01


class Crowd:
    """The humans (and the robots as seen by them) of one episode."""

    def __init__(
        self,
        cfg: SimConfig,
        human_pos: np.ndarray,
        human_speeds: np.ndarray,
        robot_pos: np.ndarray,
        robot_vmax: np.ndarray,
    ) -> None:
        self.n_humans = len(human_pos)
        self.n_robots = len(robot_pos) if cfg.robots_visible else 0
        self._sim = sim = pyrvo.RVOSimulator()
        sim.set_time_step(cfg.dt)
        th = cfg.orca_time_horizon
        for i in range(self.n_humans):
            sim.add_agent(
                (float(human_pos[i, 0]), float(human_pos[i, 1])),
                cfg.orca_neighbor_dist, cfg.orca_max_neighbors, th, th,
                cfg.human_radius + _RADIUS_PAD, float(human_speeds[i]), (0.0, 0.0),
            )
        for k in range(self.n_robots):
            sim.add_agent(
                (float(robot_pos[k, 0]), float(robot_pos[k, 1])),
                0.0, 0, th, th, cfg.robot_radius + _RADIUS_PAD, float(robot_vmax[k]), (0.0, 0.0),
            )
        n = sim.get_num_agents()
        if n != self.n_humans + self.n_robots:  # pragma: no cover - a pyrvo bug, not ours
            raise RuntimeError(f"pyrvo holds {n} agents, expected {self.n_humans + self.n_robots}")
        self._get_pos = sim.get_agent_position
        self._get_vel = sim.get_agent_velocity
        self._set_pref = sim.set_agent_pref_velocity

    def _check(self, i: int) -> None:
        if not 0 <= i < self.n_humans + self.n_robots:
            raise IndexError(f"pyrvo agent index {i} out of range")

    def human_position(self, i: int) -> tuple[float, float]:
        self._check(i)
        return self._get_pos(i).to_tuple()

    def step(
        self,
        pref_vel: np.ndarray,
        robot_pos: np.ndarray,
        robot_vel: np.ndarray,
        robot_cmd: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance one step; returns the humans' new ``(positions, velocities)``, ``(H, 2)``.

        ``pref_vel`` is ``(H, 2)``. Robots (if visible) are placed at ``robot_pos`` with their
        current velocity ``robot_vel`` (what a human perceives) and move by ``robot_cmd``.
        """
        if len(pref_vel) != self.n_humans:
            raise IndexError(f"{len(pref_vel)} preferred velocities for {self.n_humans} humans")
        sim, set_pref = self._sim, self._set_pref
        for i, v in enumerate(pref_vel.tolist()):
            set_pref(i, v)
        if self.n_robots:
            if len(robot_pos) != self.n_robots:
                raise IndexError(f"{len(robot_pos)} robot states for {self.n_robots} robots")
            base = self.n_humans
            for k, (p, v, c) in enumerate(
                zip(robot_pos.tolist(), robot_vel.tolist(), robot_cmd.tolist(), strict=True)
            ):
                sim.set_agent_position(base + k, p)
                sim.set_agent_velocity(base + k, v)
                set_pref(base + k, c)
        sim.do_step()
        get_pos, get_vel = self._get_pos, self._get_vel
        n = self.n_humans
        pos = np.array([get_pos(i).to_tuple() for i in range(n)], dtype=np.float64).reshape(n, 2)
        vel = np.array([get_vel(i).to_tuple() for i in range(n)], dtype=np.float64).reshape(n, 2)
        return pos, vel
