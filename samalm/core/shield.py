"""Optional safety shield (beyond the paper): the nearest ORCA-feasible velocity.

After the decision, a robot's committed velocity can be replaced by the velocity ORCA (RVO2,
through ``pyrvo``) picks as closest to it, given only what this robot observes: the humans
and teammates in its observation with their observed velocities. The caller records how far
the command moved, so the shield's work is never mistaken for the LLM's.

pyrvo facts (DESIGN.md): state is float32; an out-of-range agent index segfaults, so only the
indices returned by ``add_agent`` are used; a fresh simulator per call is cheap (microseconds
for a dozen agents).
"""

from __future__ import annotations

import math

import pyrvo

from samalm.state import Observation, Velocity

__all__ = ["orca_shield"]

_FLOAT32_SLACK = 1e-5  # below this, ORCA returned the command unchanged (float32 round trip)


def orca_shield(obs: Observation, action: Velocity, *, time_horizon: float = 2.0,
                neighbor_dist: float = 5.0, max_neighbors: int = 10, margin: float = 0.05
                ) -> tuple[Velocity, float]:
    """Return ``(velocity, how far it moved in m/s)``; a free command comes back unchanged.

    ``margin`` is added to the robot's radius. Non-finite input raises ValueError.
    """
    me = obs.me
    vals = [action.vx, action.vy, me.px, me.py, me.vx, me.vy]
    for o in (*obs.humans, *obs.robots):
        vals += [o.px, o.py, o.vx, o.vy, o.radius]
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("orca_shield: non-finite action or observation")
    speed = math.hypot(action.vx, action.vy)
    pref = (action.vx, action.vy)
    if speed > me.v_pref > 0:  # ORCA clips to max speed anyway; do it here for the distance
        pref = (action.vx * me.v_pref / speed, action.vy * me.v_pref / speed)

    sim = pyrvo.RVOSimulator()
    sim.set_time_step(float(obs.dt))
    me_idx = sim.add_agent([me.px, me.py], neighbor_dist, max_neighbors, time_horizon,
                           time_horizon, me.radius + margin, me.v_pref, [me.vx, me.vy])
    # Arrived and failed teammates too, standing (v = 0): the sim counts driving into either
    # as a collision.
    for o in (*obs.humans, *obs.robots):
        # Others do not plan here (max_neighbors 0); only their presence and velocity count.
        idx = sim.add_agent([o.px, o.py], neighbor_dist, 0, time_horizon, time_horizon,
                            o.radius, max(math.hypot(o.vx, o.vy), 1e-3), [o.vx, o.vy])
        sim.set_agent_pref_velocity(idx, [o.vx, o.vy])
    n = sim.get_num_agents()
    if not 0 <= me_idx < n:  # never index outside (a bad index segfaults)
        raise RuntimeError("orca_shield: pyrvo returned an invalid agent index")
    sim.set_agent_pref_velocity(me_idx, list(pref))
    sim.do_step()
    vx, vy = sim.get_agent_velocity(me_idx).to_tuple()
    if math.hypot(vx - pref[0], vy - pref[1]) < _FLOAT32_SLACK:
        vx, vy = pref  # unconstrained: undo the float32 round trip
    if (vx, vy) == (action.vx, action.vy):
        return action, 0.0
    return Velocity(float(vx), float(vy)), math.hypot(vx - action.vx, vy - action.vy)
