"""Hand-built observations for the core tests (no simulator needed)."""

from __future__ import annotations

from samalm.config import ROBOT_TYPES
from samalm.state import HumanObs, Observation, RobotObs, SelfState


def me(px: float = 0.0, py: float = 0.0, *, vx: float = 0.0, vy: float = 0.0,
       gx: float = 10.0, gy: float = 0.0, type: str = "mobile", id: int = 0,
       radius: float = 0.3, arrived: bool = False) -> SelfState:
    t = ROBOT_TYPES[type]
    return SelfState(id=id, type=type, px=px, py=py, vx=vx, vy=vy, gx=gx, gy=gy, radius=radius,
                     v_pref=t.v_pref, rho_pref=t.rho_pref, heading=0.0, arrived=arrived)


def human(id: int, px: float, py: float, vx: float = 0.0, vy: float = 0.0,
          radius: float = 0.3) -> HumanObs:
    return HumanObs(id=id, px=px, py=py, vx=vx, vy=vy, radius=radius)


def robot(id: int, px: float, py: float, vx: float = 0.0, vy: float = 0.0,
          type: str = "dog", radius: float = 0.3) -> RobotObs:
    return RobotObs(id=id, type=type, px=px, py=py, vx=vx, vy=vy, radius=radius)


def obs(self_state: SelfState, humans=(), robots=(), *, time: float = 0.0, dt: float = 0.25,
        step: int = 0) -> Observation:
    return Observation(step=step, time=time, dt=dt, me=self_state, humans=tuple(humans),
                       robots=tuple(robots))


# Five static humans within dis_s = 1.05 m of (1, 0) but farther than 1.05 m from (0, 0) and
# from (0.25, 0): a robot at the origin driving (1, 0) for k = 4 steps of 0.25 s meets them all
# at t+4 and none now or at t+1.
#   from (1, 0): (1, +-0.9) -> 0.90; (1.9, 0) -> 0.90; (1.6, +-0.7) -> sqrt(0.36+0.49) = 0.92
#   from (0.25, 0): sqrt(0.5625+0.81) = 1.17; 1.65; sqrt(1.8225+0.49) = 1.52
#   from (0, 0): sqrt(1+0.81) = 1.35; 1.9; sqrt(2.56+0.49) = 1.75
CLUSTER = [(1.0, 0.9), (1.0, -0.9), (1.9, 0.0), (1.6, 0.7), (1.6, -0.7)]


def cluster(dx: float = 0.0, dy: float = 0.0, n: int = 5, first_id: int = 1) -> list[HumanObs]:
    return [human(first_id + i, x + dx, y + dy) for i, (x, y) in enumerate(CLUSTER[:n])]
