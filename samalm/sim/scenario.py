"""Seeded test cases: CrowdNav's circle crossing and square crossing, without overlaps.

Test case k of a configuration is ``generate_scenario(cfg, seed=k)``: every random draw comes
from one ``numpy.random.Generator(PCG64(seed))`` in a fixed order, so a seed gives the same
scenario on every run and machine. Placement follows CrowdNav (vita-epfl/CrowdNav,
``crowd_sim.py``): on a circle of radius ``circle_radius`` with a small uniform noise and the
goal opposite the start, or on one side of a square with the goal on the other side. A
candidate is rejected while its start (or goal) is closer than ``r_a + r_b + PLACEMENT_MARGIN``
to any start (or goal) already placed, robots and humans alike.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from samalm.config import ROBOT_TYPES, SimConfig
from samalm.errors import ConfigError

__all__ = [
    "PLACEMENT_MARGIN",
    "Scenario",
    "generate_scenario",
    "make_rng",
    "sample_human_goal",
]

# CrowdNav's ``discomfort_dist`` (0.2 m), used there for the same rejection test.
PLACEMENT_MARGIN = 0.2
_MAX_TRIES = 2000
# Robots in square crossing must cross at least this share of the square's width.
_MIN_SQUARE_TRIP = 0.5
# A new goal for a walking human is at least this far from where it stands.
_MIN_NEW_GOAL_DIST = 1.0

Point = tuple[float, float]


class Scenario(msgspec.Struct, frozen=True, kw_only=True):
    """Initial state of one episode; build one by hand to construct a test situation.

    ``resample_goals=False`` makes humans stop at their goals (no new goals on arrival, no
    random goal changes), which constructed test scenes need to stay predictable.
    """

    robot_starts: list[Point]
    robot_goals: list[Point]
    robot_types: list[str]
    human_starts: list[Point] = []
    human_goals: list[Point] = []
    human_speeds: list[float] = []
    resample_goals: bool = True

    def __post_init__(self) -> None:
        n = len(self.robot_starts)
        if n == 0 or len(self.robot_goals) != n or len(self.robot_types) != n:
            raise ValueError(
                "scenario: robot_starts, robot_goals, robot_types need equal, >0 length"
            )
        for t in self.robot_types:
            if t not in ROBOT_TYPES:
                raise ValueError(f"scenario: unknown robot type {t!r}")
        h = len(self.human_starts)
        if len(self.human_goals) != h or len(self.human_speeds) != h:
            raise ValueError("scenario: human_starts, human_goals, human_speeds need equal length")
        if any(not s > 0 for s in self.human_speeds):
            raise ValueError("scenario: human speeds must be > 0")


def make_rng(seed: int, stream: int = 0) -> np.random.Generator:
    """The generator of one seed: stream 0 builds the scenario, stream 1 drives the dynamics."""
    if stream == 0:
        return np.random.Generator(np.random.PCG64(seed))
    return np.random.Generator(np.random.PCG64([seed, stream]))


def generate_scenario(cfg: SimConfig, seed: int) -> Scenario:
    """Test case ``seed`` of ``cfg``: robot types, starts, goals and human speeds."""
    if seed < 0:
        raise ConfigError(f"seed: must be >= 0, got {seed}")
    rng = make_rng(seed)
    types = [cfg.robot_types[int(k)] for k in rng.integers(0, len(cfg.robot_types), cfg.robots)]
    placer = _Placer(cfg, rng, seed)
    robot_starts, robot_goals = [], []
    for t in types:
        s, g = placer.place(cfg.robot_radius, ROBOT_TYPES[t].v_pref, robot=True)
        robot_starts.append(s)
        robot_goals.append(g)
    speeds = rng.uniform(cfg.human_speed_min, cfg.human_speed_max, cfg.humans)
    human_starts, human_goals = [], []
    for v in speeds:
        s, g = placer.place(cfg.human_radius, float(v), robot=False)
        human_starts.append(s)
        human_goals.append(g)
    return Scenario(
        robot_starts=robot_starts,
        robot_goals=robot_goals,
        robot_types=types,
        human_starts=human_starts,
        human_goals=human_goals,
        human_speeds=[float(v) for v in speeds],
    )


def sample_human_goal(
    cfg: SimConfig, rng: np.random.Generator, pos: np.ndarray, speed: float
) -> Point:
    """A new goal for a human standing at ``pos`` (arrival or random goal change)."""
    g: Point = (float(pos[0]), float(pos[1]))
    for _ in range(20):
        if cfg.scenario == "circle_crossing":
            angle = rng.random() * 2.0 * math.pi
            nx, ny = (rng.random() - 0.5) * speed, (rng.random() - 0.5) * speed
            g = (cfg.circle_radius * math.cos(angle) + nx, cfg.circle_radius * math.sin(angle) + ny)
        else:
            side = -1.0 if pos[0] > 0 else 1.0
            w = cfg.square_width
            g = (rng.random() * w * 0.5 * side, (rng.random() - 0.5) * w)
        if math.hypot(g[0] - pos[0], g[1] - pos[1]) >= _MIN_NEW_GOAL_DIST:
            break
    return g


# ---------------------------------------------------------------------------------------------
# private helpers


class _Placer:
    """Rejection sampling of non-overlapping starts and goals, in the order agents are added."""

    def __init__(self, cfg: SimConfig, rng: np.random.Generator, seed: int) -> None:
        self.cfg, self.rng, self.seed = cfg, rng, seed
        self.starts: list[Point] = []
        self.goals: list[Point] = []
        self.radii: list[float] = []

    def _free(self, p: Point, points: list[Point], radius: float) -> bool:
        if not points:
            return True
        arr = np.asarray(points)
        d = np.hypot(arr[:, 0] - p[0], arr[:, 1] - p[1])
        return bool(np.all(d >= np.asarray(self.radii) + radius + PLACEMENT_MARGIN))

    def _fail(self) -> ConfigError:
        n = len(self.starts) + 1
        return ConfigError(
            f"sim: cannot place agent {n} without overlap (seed {self.seed}); enlarge "
            f"sim.circle_radius or sim.square_width, or lower sim.humans/sim.robots"
        )

    def place(self, radius: float, speed: float, *, robot: bool) -> tuple[Point, Point]:
        if self.cfg.scenario == "circle_crossing":
            start, goal = self._circle(radius, speed)
        else:
            start, goal = self._square(radius, robot=robot)
        self.starts.append(start)
        self.goals.append(goal)
        self.radii.append(radius)
        return start, goal

    def _circle(self, radius: float, speed: float) -> tuple[Point, Point]:
        rng, r = self.rng, self.cfg.circle_radius
        for _ in range(_MAX_TRIES):
            angle = rng.random() * 2.0 * math.pi
            nx, ny = (rng.random() - 0.5) * speed, (rng.random() - 0.5) * speed
            start = (r * math.cos(angle) + nx, r * math.sin(angle) + ny)
            goal = (-start[0], -start[1])
            if self._free(start, self.starts, radius) and self._free(goal, self.goals, radius):
                return start, goal
        raise self._fail()

    def _square(self, radius: float, *, robot: bool) -> tuple[Point, Point]:
        rng, w = self.rng, self.cfg.square_width
        sign = 1.0 if rng.random() > 0.5 else -1.0
        for _ in range(_MAX_TRIES):
            start = (rng.random() * w * 0.5 * sign, (rng.random() - 0.5) * w)
            if self._free(start, self.starts, radius):
                break
        else:
            raise self._fail()
        for _ in range(_MAX_TRIES):
            goal = (rng.random() * w * 0.5 * -sign, (rng.random() - 0.5) * w)
            far = math.hypot(goal[0] - start[0], goal[1] - start[1]) >= _MIN_SQUARE_TRIP * w
            if (far or not robot) and self._free(goal, self.goals, radius):
                return start, goal
        raise self._fail()
