"""Every metric on hand-computed trajectories, and the Social Score formula."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from samalm.sim.events import Event
from samalm.sim.metrics import ARRIVED, FAILED, NAVIGATING, compute_metrics, social_score

from .scenes import scene

N, A, F = NAVIGATING, ARRIVED, FAILED


def _one_robot_case():
    # mobile robot (ρ_pref 0.45): (0,0) -> (1,0) -> (2,0) -> (2,1) = goal; a human stands at
    # (1,1). dis_s = 0.45 + 0.3 + 0.3 = 1.05; centre distances per state: √2, 1, √2, 1.
    robot = np.array([[[0.0, 0]], [[1.0, 0]], [[2.0, 0]], [[2.0, 1]]])
    human = np.array([[[1.0, 1.0]]] * 4)
    status = np.array([[N], [N], [N], [A]])
    events = [Event(3, 0.75, "arrival", 0, distance=0.0)]
    return compute_metrics(
        robot_pos=robot, human_pos=human, robot_status=status, robot_goals=np.array([[2.0, 1]]),
        robot_types=["mobile"], events=events, robot_radius=0.3, human_radius=0.3, dt=0.25,
    )


def test_per_robot_metrics_hand_computed():
    m = _one_robot_case()
    r = m.robots[0]
    assert r.arrived and r.arrival_time == 0.75 and r.nav_time == 0.75 and r.steps == 3
    assert r.path_length == pytest.approx(3.0)
    assert r.straight_distance == pytest.approx(math.sqrt(5))
    assert r.path_quality == pytest.approx(math.sqrt(5) / 3)
    # closest approach: centre distance 1.0 (all three transitions touch it) minus radii 0.6
    assert r.min_human_distance == pytest.approx(0.4)
    # transitions end in states 1, 2, 3: inside, outside, inside
    assert r.discomfort_steps == 2 and r.discomfort_frequency == pytest.approx(2 / 3)
    assert r.adherence == pytest.approx(1 / 3)
    assert r.discomfort_incidents == 2  # entered at states 1 and 3
    expected = 100 * (math.sqrt(5) / 3 + 1 / 3 + 1 / 3) / 3
    assert r.social_score == pytest.approx(expected)
    assert m.success and not m.collision and not m.timeout
    assert m.nav_time == 0.75 and m.steps == 3 and m.path_length == pytest.approx(3.0)
    assert m.social_score == pytest.approx(expected)
    assert m.discomfort_frequency == pytest.approx(2 / 3)
    assert m.min_human_distance == pytest.approx(0.4)


def test_episode_metrics_two_robots_with_a_failure():
    # robot 0 (dog, ρ 0.3) arrives after 2 steps; robot 1 fails before its second step.
    robot = np.array([[[0.0, 0], [5.0, 0]], [[0.5, 0], [5.0, 0.5]], [[1.0, 0], [5.0, 0.5]]])
    human = np.zeros((3, 0, 2))
    status = np.array([[N, N], [N, F], [A, F]])
    events = [Event(1, 0.25, "robot_failed", 1, detail="x"),
              Event(2, 0.5, "arrival", 0, distance=0.0)]
    m = compute_metrics(
        robot_pos=robot, human_pos=human, robot_status=status,
        robot_goals=np.array([[1.0, 0], [5.0, 4.0]]), robot_types=["dog", "drone"],
        events=events, robot_radius=0.3, human_radius=0.3, dt=0.25,
    )
    r0, r1 = m.robots
    assert r0.path_quality == 1.0 and r0.min_human_distance is None and r0.social_score == 100
    assert r1.failed and r1.steps == 1 and r1.path_length == 0.5 and r1.nav_time == 0.25
    assert r1.path_quality == 1.0 and r1.social_score == 0.0  # did not arrive
    assert not m.success and m.failed_robots == 1 and m.social_score == 0.0
    assert m.path_length == pytest.approx(0.75) and m.min_human_distance is None
    assert m.discomfort_frequency == 0.0


def test_metrics_from_a_constructed_episode():
    # dog drives straight past a standing human 1.0 m beside its path: dis_s = 0.9.
    env = scene([((0.0, 0.0), (2.0, 0.0), "dog")], [((1.0, 1.0), (1.0, 1.0), 1.0)])
    env.reset(0)
    done = False
    while not done:
        _, _, done = env.step({0: (1.0, 0.0)})
    m = env.metrics()
    r = m.robots[0]
    # arrival at x = 1.75 (0.25 from the goal) in step 7
    assert m.success and r.steps == 7 and r.nav_time == 1.75
    assert r.path_length == pytest.approx(1.75) and r.path_quality == 1.0
    assert r.min_human_distance == pytest.approx(0.4)
    assert r.discomfort_steps == 0 and r.discomfort_incidents == 0
    assert m.social_score == pytest.approx(100.0)


def test_social_score_formula():
    assert social_score(success=True, path_quality=[1], adherence=[1], incidents=[0]) == 100
    got = social_score(success=True, path_quality=[0.9, 0.6], adherence=[0.75, 0.5],
                       incidents=[0, 3])
    assert got == pytest.approx(100 * ((0.9 + 0.75 + 1) / 3 + (0.6 + 0.5 + 0.25) / 3) / 2)
    assert social_score(success=False, path_quality=[1], adherence=[1], incidents=[0]) == 0
    assert social_score(success=True, path_quality=[], adherence=[], incidents=[]) == 0
    with pytest.raises(ValueError):
        social_score(success=True, path_quality=[1, 1], adherence=[1], incidents=[0])


@given(st.lists(st.tuples(st.floats(-1, 2), st.floats(-1, 2), st.integers(0, 50)),
                min_size=1, max_size=6))
def test_social_score_is_bounded(factors):
    p, a, k = zip(*factors, strict=True)
    s = social_score(success=True, path_quality=p, adherence=a, incidents=k)
    assert 0.0 <= s <= 100.0
