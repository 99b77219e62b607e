import itertools
import math

import msgspec
import pytest

from samalm.config import PRESETS, ROBOT_TYPES, SimConfig, load_config
from samalm.errors import ConfigError
from samalm.sim.scenario import PLACEMENT_MARGIN, Scenario, generate_scenario


def _configs():
    for p in PRESETS:
        yield p, load_config(p).sim
    yield "square", msgspec.structs.replace(load_config("fov360_h10_r5").sim,
                                            scenario="square_crossing")


def _assert_separated(points, radii):
    for (a, ra), (b, rb) in itertools.combinations(zip(points, radii, strict=True), 2):
        assert math.dist(a, b) >= ra + rb + PLACEMENT_MARGIN - 1e-12


@pytest.mark.parametrize(("name", "cfg"), list(_configs()))
def test_no_agent_starts_or_ends_overlapping(name, cfg):
    for seed in range(50):
        sc = generate_scenario(cfg, seed)
        radii = [cfg.robot_radius] * cfg.robots + [cfg.human_radius] * cfg.humans
        _assert_separated(sc.robot_starts + sc.human_starts, radii)
        _assert_separated(sc.robot_goals + sc.human_goals, radii)
        assert len(sc.robot_types) == cfg.robots and set(sc.robot_types) <= set(cfg.robot_types)
        assert all(cfg.human_speed_min <= v <= cfg.human_speed_max for v in sc.human_speeds)


def test_circle_crossing_goals_are_opposite_starts():
    cfg = load_config("fov360_h5_r3").sim
    sc = generate_scenario(cfg, 7)
    for s, g in zip(sc.robot_starts + sc.human_starts, sc.robot_goals + sc.human_goals,
                    strict=True):
        assert g == (-s[0], -s[1])
        # on the circle, within CrowdNav's noise of at most v/2 per axis
        assert abs(math.hypot(*s) - cfg.circle_radius) <= 1.5


def test_same_seed_same_scenario_and_seeds_differ():
    cfg = load_config("fov360_h10_r5").sim
    assert generate_scenario(cfg, 3) == generate_scenario(cfg, 3)
    assert generate_scenario(cfg, 3) != generate_scenario(cfg, 4)
    # All three robot types occur across the 50 test cases, and speeds are individual.
    types = {t for k in range(50) for t in generate_scenario(cfg, k).robot_types}
    assert types == set(ROBOT_TYPES)
    assert len(set(generate_scenario(cfg, 0).human_speeds)) == cfg.humans


def test_square_crossing_sides():
    cfg = msgspec.structs.replace(SimConfig(), scenario="square_crossing", humans=8)
    sc = generate_scenario(cfg, 1)
    half = cfg.square_width / 2
    for s, g in zip(sc.robot_starts + sc.human_starts, sc.robot_goals + sc.human_goals,
                    strict=True):
        assert s[0] * g[0] <= 0  # start and goal on opposite halves
        assert abs(s[0]) <= half and abs(s[1]) <= half and abs(g[1]) <= half


def test_impossible_placement_is_a_one_line_config_error():
    cfg = msgspec.structs.replace(SimConfig(), humans=200)
    with pytest.raises(ConfigError, match="cannot place") as exc:
        generate_scenario(cfg, 0)
    assert "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match="seed"):
        generate_scenario(SimConfig(), -1)


def test_scenario_validation():
    with pytest.raises(ValueError, match="unknown robot type"):
        Scenario(robot_starts=[(0, 0)], robot_goals=[(1, 1)], robot_types=["tank"])
    with pytest.raises(ValueError, match="equal"):
        Scenario(robot_starts=[(0, 0)], robot_goals=[], robot_types=["dog"])
