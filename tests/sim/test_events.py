"""Each event kind, triggered by a constructed scene (dt and speeds chosen for exact numbers)."""

import math

import pytest

from samalm.sim.events import EVENT_KINDS
from samalm.state import Velocity

from .scenes import scene


def kinds(events):
    return [e.kind for e in events]


def test_arrival_parks_the_robot_and_ends_a_single_robot_episode():
    env = scene([((0.0, 0.0), (1.0, 0.0), "mobile")])
    env.reset(0)
    for expected_x in (0.3125, 0.625):
        obs, ev, done = env.step({0: (1.25, 0.0)})
        assert ev == [] and not done and math.isclose(obs[0].me.px, expected_x)
    obs, ev, done = env.step({0: (1.25, 0.0)})
    assert kinds(ev) == ["arrival"] and done
    assert ev[0].step == 3 and math.isclose(ev[0].time, 0.75)
    assert math.isclose(ev[0].distance, 0.0625)
    me = obs[0].me
    assert me.arrived and (me.vx, me.vy) == (0.0, 0.0) and math.isclose(me.px, 0.9375)
    assert env.agents == [] and env.metrics().success


def test_arrival_is_swept_and_stops_at_the_closest_point():
    # dt 1 s, drone 1.5 m/s passing 0.25 m beside its goal: the end point is 0.56 m away.
    env = scene([((-1.0, 0.25), (0.0, 0.0), "drone"), ((5.0, 5.0), (5.0, -5.0), "dog")], dt=1.0)
    env.reset(0)
    obs, ev, done = env.step({0: (1.5, 0.0), 1: (0.0, 0.0)})
    assert kinds(ev) == ["arrival"] and ev[0].robot == 0 and not done
    assert math.isclose(ev[0].distance, 0.25)
    assert math.isclose(obs[0].me.px, 0.0, abs_tol=1e-12) and math.isclose(obs[0].me.py, 0.25)
    assert env.agents == [1]
    # The parked robot stays put and ignores commands; it is still observed by its teammate.
    obs, ev, done = env.step({0: (1.5, 0.0), 1: (0.0, -1.0)})
    assert math.isclose(obs[0].me.px, 0.0, abs_tol=1e-12) and env.dropped_actions == 1
    assert obs[1].robots[0].arrived and obs[1].robots[0].id == 0


def test_collision_with_human_is_swept_no_tunnelling():
    # dt 1 s: robot jumps from x=-0.75 to x=0.75 across a standing human at the origin.
    env = scene([((-0.75, 0.0), (5.0, 0.0), "drone")], [((0.0, 0.0), (0.0, 0.0), 1.0)], dt=1.0)
    env.reset(0)
    _, ev, done = env.step({0: (1.5, 0.0)})
    assert kinds(ev) == ["collision_human"] and done
    assert ev[0].other == 0 and ev[0].distance == pytest.approx(0.0, abs=1e-6)
    m = env.metrics()
    assert m.collision and m.collision_human and not m.success and m.social_score == 0.0
    assert m.robots[0].collision == "human"
    with pytest.raises(RuntimeError, match="reset"):
        env.step({0: (0.0, 0.0)})


def test_collision_between_robots():
    env = scene([((-1.0, 0.0), (3.0, 0.0), "mobile"), ((1.0, 0.0), (-3.0, 0.0), "mobile")])
    env.reset(0)
    done, step = False, 0
    while not done:
        _, ev, done = env.step({0: (1.25, 0.0), 1: (-1.25, 0.0)})
        step += 1
    assert kinds(ev) == ["collision_robot"] and (ev[0].robot, ev[0].other) == (0, 1)
    # gap 2.0 closes 0.625 m per step: 0.75 after step 2, 0.125 (< 0.6) at the end of step 3.
    assert step == 3 and ev[0].distance == pytest.approx(0.125)
    m = env.metrics()
    assert m.collision_robot and not m.collision_human and m.robots[1].collision == "robot"


def test_timeout_one_event_per_navigating_robot():
    env = scene([((0.0, 0.0), (3.0, 0.0), "dog"), ((0.0, 2.0), (3.0, 2.0), "dog")],
                time_limit=1.0)
    env.reset(0)
    for _ in range(3):
        _, ev, done = env.step({0: (0.0, 0.0), 1: (0.0, 0.0)})
        assert not done
    _, ev, done = env.step({0: (0.0, 0.0), 1: (0.0, 0.0)})
    assert done and kinds(ev) == ["timeout", "timeout"] and [e.robot for e in ev] == [0, 1]
    assert env.time == 1.0 and env.metrics().timeout and not env.metrics().success


def test_human_overlap_is_counted_once_per_onset_and_does_not_end_the_episode():
    # Two humans walk through each other (max_neighbors 0: they do not avoid anyone).
    env = scene([((0.0, -5.0), (0.0, -9.0), "dog")],
                [((-1.5, 5.0), (1.5, 5.0), 1.0), ((1.5, 5.0), (-1.5, 5.0), 1.0)],
                orca_max_neighbors=0)
    env.reset(0)
    overlaps = []
    for _ in range(10):
        _, ev, done = env.step({0: (0.0, 0.0)})
        overlaps += [e for e in ev if e.kind == "human_overlap"]
        assert not done
    assert len(overlaps) == 1
    e = overlaps[0]
    assert (e.robot, e.human, e.other) == (-1, 0, 1) and e.distance < 0.6
    # gap 3.0 closes at 2 m/s: first below 0.6 at the end of step 5 (gap 0.5).
    assert e.step == 5 and e.distance == pytest.approx(0.5, abs=1e-5)
    assert env.metrics().human_overlaps == 1


def test_missing_and_invalid_commands_leave_the_robot_standing():
    env = scene([((0.0, 0.0), (3.0, 0.0), "dog"), ((0.0, 2.0), (3.0, 2.0), "dog")])
    env.reset(0)
    obs, ev, _ = env.step({1: Velocity(1.0, 0.0)})
    assert kinds(ev) == ["missing_command"] and ev[0].robot == 0 and ev[0].detail == "absent"
    assert (obs[0].me.px, obs[0].me.vx) == (0.0, 0.0) and obs[1].me.px == 0.25
    obs, ev, _ = env.step({0: (float("nan"), 0.0), 1: "fast"})
    assert [(e.robot, e.detail) for e in ev] == [(0, "invalid"), (1, "invalid")]
    assert obs[1].me.px == 0.25
    assert env.metrics().missing_commands == 3
    # commands for robots that do not exist are counted and dropped
    env.step({0: (0.0, 0.0), 1: (0.0, 0.0), 7: (1.0, 0.0), 1.5: (1.0, 0.0), "x": (1.0, 0.0)})
    assert env.dropped_actions == 3


def test_robot_failed_stops_it_and_fails_the_episode():
    env = scene([((0.0, 0.0), (1.0, 0.0), "mobile"), ((0.0, 2.0), (3.0, 2.0), "dog")])
    env.reset(0)
    env.step({0: (1.25, 0.0), 1: (1.0, 0.0)})
    assert env.mark_failed(1, "process exited\nwith code -9")
    assert env.agents == [0] and env.events[-1].kind == "robot_failed"
    assert env.events[-1].detail == "process exited with code -9" and env.events[-1].step == 1
    assert not env.mark_failed(1, "again")  # already failed: nothing changes
    done = False
    while not done:
        obs, _, done = env.step({0: (1.25, 0.0)})
    assert obs[1].me.vx == 0.0 and obs[1].me.px == 0.25  # it stopped where it was
    # and its teammate sees it so, standing: the critics keep it as an obstacle
    mate = obs[0].robots[0]
    assert mate.id == 1 and mate.failed and not mate.arrived and (mate.vx, mate.vy) == (0, 0)
    m = env.metrics()
    assert not m.success and m.failed_robots == 1 and m.robots[1].failed and m.social_score == 0
    assert m.robots[1].steps == 1  # navigated only until it failed
    with pytest.raises(ValueError, match="no robot"):
        env.mark_failed(7, "x")


def test_all_robots_failed_ends_the_episode():
    env = scene([((0.0, 0.0), (1.0, 0.0), "mobile")])
    env.reset(0)
    env.mark_failed(0, "gone")
    assert env.done and env.agents == []


def test_a_rejoined_robot_navigates_again_from_where_it_stopped():
    env = scene([((0.0, 0.0), (1.0, 0.0), "mobile"), ((0.0, 2.0), (1.0, 2.0), "mobile")])
    env.reset(0)
    env.step({0: (0.5, 0.0), 1: (0.5, 0.0)})
    assert not env.mark_rejoined(1)  # navigating: nothing to rejoin
    env.mark_failed(1, "gone")
    obs, _, _ = env.step({0: (0.5, 0.0), 1: (1.0, 0.0)})  # a failed robot's command is dropped
    assert obs[1].me.px == 0.125 and env.agents == [0]
    assert env.mark_rejoined(1) and env.agents == [0, 1]
    assert [e.kind for e in env.events][-2:] == ["robot_failed", "robot_rejoined"]
    assert env.events[-1].step == 2 and env.events[-1].robot == 1
    done = False
    while not done:
        obs, _, done = env.step({0: (1.25, 0.0), 1: (1.25, 0.0)})
    m = env.metrics()
    assert m.success and m.failed_robots == 0 and obs[1].me.arrived
    with pytest.raises(ValueError, match="no robot"):
        env.mark_rejoined(7)


def test_no_robot_rejoins_a_finished_episode():
    env = scene([((0.0, 0.0), (1.0, 0.0), "mobile")])
    env.reset(0)
    env.mark_failed(0, "gone")
    assert env.done and not env.mark_rejoined(0) and env.agents == []


def test_every_kind_is_covered_here():
    assert set(EVENT_KINDS) == {"arrival", "collision_human", "collision_robot", "timeout",
                                "human_overlap", "missing_command", "robot_failed",
                                "robot_rejoined"}
