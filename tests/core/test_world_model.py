"""World model G_i (Eq. 1) and its text T_i: content, determinism, the faithful profile."""

from __future__ import annotations

import random
import re

import pytest

from samalm.core.critics import CriticParams, local_critic
from samalm.core.world_model import (
    TASK_DESCRIPTION,
    TASK_DESCRIPTION_HINTS,
    build_world_model,
    render_text,
    task_description,
)
from samalm.state import Velocity

from .scenes import human, me, obs, robot


def scene():
    # prev (t = 0): robot at (-0.25, 0); human-1 at (2, 0) with v (-0.5, 0); robot-1 at
    # (-0.25, 2).  now (t = 0.25): robot at (0, 0), v (1, 0), goal (3, 4) -> 5.00 m;
    # human-1 at (1.9, 0), v (-0.6, 0): distance 2.25 -> 1.90, rate (1.90 - 2.25) / 0.25 =
    # -1.40 (shrinking), dv = 0.6 - 0.5 = +0.10, next = 1.9 - 0.6 * 0.25 = 1.75;
    # human-2 (new) at (0, -3), v (0, 0.4): rate from velocities = p_rel . v_rel / |p_rel|
    # = (0, -3) . (-1, 0.4) / 3 = -0.40, next (0, -2.9);
    # robot-1 at (0, 2) v (1, 0): 2.00 m before and now -> stable, dv 0.00, next (0.25, 2).
    prev = obs(me(-0.25, 0.0, vx=1.0, gx=3.0, gy=4.0),
               [human(1, 2.0, 0.0, vx=-0.5)], [robot(1, -0.25, 2.0, vx=1.0)], time=0.0)
    now = obs(me(0.0, 0.0, vx=1.0, gx=3.0, gy=4.0),
              [human(2, 0.0, -3.0, vy=0.4), human(1, 1.9, 0.0, vx=-0.6)],
              [robot(1, 0.0, 2.0, vx=1.0)], time=0.25, step=1)
    return now, prev


def test_graph_nodes_and_edges():
    now, prev = scene()
    wm = build_world_model(now, prev, hints=False)
    assert wm.me.p == (0.0, 0.0) and wm.me.g == (3.0, 4.0) and wm.goal_distance == 5.0
    assert [h.id for h in wm.humans] == [1, 2]  # sorted by id
    e = {(s.kind, s.id): s for s in wm.spatial}
    assert e["human", 1].trend == "shrinking" and e["human", 1].source == "history"
    assert e["human", 1].rate == pytest.approx(-1.4)
    assert e["human", 2].source == "velocity" and e["human", 2].rate == pytest.approx(-0.4)
    assert e["robot", 1].trend == "stable" and e["robot", 1].rate == pytest.approx(0.0)
    t = {(s.kind, s.id): s for s in wm.temporal}
    assert t["human", 1].speed_change == pytest.approx(0.1)
    assert t["human", 1].next_p == pytest.approx((1.75, 0.0))
    assert t["human", 2].speed_change is None
    assert t["robot", 1].next_p == pytest.approx((0.25, 2.0))
    assert wm.hints is None


def test_text_faithful():
    now, prev = scene()
    text = render_text(build_world_model(now, prev, hints=False))
    assert text.splitlines() == [
        "t=0.25s me robot-0 mobile p(0.00,0.00) v(1.00,0.00) g(3.00,4.00) 5.00m to goal",
        "human-1 p(1.90,0.00) v(-0.60,0.00) d1.90 shrinking 1.40 dv+0.10 next(1.75,0.00)",
        "human-2 p(0.00,-3.00) v(0.00,0.40) d3.00 shrinking 0.40 next(0.00,-2.90)",
        "robot-1 dog p(0.00,2.00) v(1.00,0.00) d2.00 stable dv0.00 next(0.25,2.00)",
    ]
    assert not re.search(r"cpa|goal velocity|safer", text)


def test_text_with_hints():
    # goal velocity = (3, 4) / 5 * 1.25 = (0.75, 1.00).
    # human-1: r = (1.9, 0), w = v_h - v_goal = (-1.35, -1.0), |w|^2 = 2.8225,
    #   tca = -(r . w) / |w|^2 = 2.565 / 2.8225 = 0.909 s, closest |r + w tca| = 1.131 m
    # human-2: r . w = (0, -3) . (-0.75, -0.6) = 1.8 > 0 -> moving apart: tca 0, closest 3.00
    # neither comes inside 1.05 m within 4 steps -> no safer velocity.
    now, prev = scene()
    wm = build_world_model(now, prev, hints=True)
    assert wm.hints is not None and wm.hints.goal_velocity == pytest.approx((0.75, 1.0))
    lines = render_text(wm).splitlines()
    assert lines[1].endswith("next(1.75,0.00) cpa 1.13@0.9s")
    assert lines[2].endswith("cpa 3.00@0.0s")
    assert lines[-1] == "goal velocity [0.75, 1.00]"
    assert wm.hints.safer_velocity is None


def test_safer_velocity_when_a_human_is_on_the_way():
    # human-4 walks head-on at 1 m/s, 1.5 m ahead: the goal velocity (1.25, 0) would bring it
    # inside 1.05 m at once; the safer velocity keeps it outside at every step up to t+4.
    o = obs(me(gx=10.0, gy=0.0), [human(4, 1.5, 0.0, vx=-1.0)])
    wm = build_world_model(o, None, hints=True)
    sv = wm.hints.safer_velocity
    assert sv is not None and wm.hints.safer_from == [4]
    assert render_text(wm).splitlines()[-1] == (
        f"safer velocity [{sv[0]:.2f}, {sv[1]:.2f}] (avoids human-4)")
    res = local_critic(o, Velocity(*sv), CriticParams(), suggest=False)
    assert res.score == 100.0


def test_deterministic_and_order_independent():
    rng = random.Random(3)
    hs = [human(i, rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-1, 1),
                rng.uniform(-1, 1)) for i in range(5)]
    a = obs(me(), hs, [robot(2, 1, 1), robot(1, -1, -1)], time=3.0)
    b = obs(me(), list(reversed(hs)), [robot(1, -1, -1), robot(2, 1, 1)], time=3.0)
    for hints in (False, True):
        ta = render_text(build_world_model(a, None, hints=hints))
        assert ta == render_text(build_world_model(b, None, hints=hints))
        assert ta == render_text(build_world_model(a, None, hints=hints))


def test_short_enough_for_a_small_model():
    rng = random.Random(7)
    hs = [human(i, rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-1, 1),
                rng.uniform(-1, 1)) for i in range(5)]
    faithful = render_text(build_world_model(obs(me(), hs, time=12.5), None, hints=False))
    enhanced = render_text(build_world_model(obs(me(), hs, time=12.5), None, hints=True))
    assert len(faithful) < 500 and len(enhanced) < 650


def test_humans_that_left_the_view_are_ignored_and_no_prev_is_fine():
    now, prev = scene()
    prev = obs(prev.me, [*prev.humans, human(9, 5, 5)], prev.robots, time=0.0)
    text = render_text(build_world_model(now, prev, hints=False))
    assert "human-9" not in text
    assert "dv" not in render_text(build_world_model(now, None, hints=False))


def test_task_description_is_static():
    assert not re.search(r"\d", TASK_DESCRIPTION)  # no per-robot numbers: cacheable prefix
    assert task_description(False) == TASK_DESCRIPTION
    assert task_description(True) == TASK_DESCRIPTION_HINTS
    assert TASK_DESCRIPTION_HINTS.startswith(TASK_DESCRIPTION)
    assert "safer velocity" in TASK_DESCRIPTION_HINTS and "safer" not in TASK_DESCRIPTION


def test_arrived_teammates_are_marked():
    import msgspec

    mate = msgspec.structs.replace(robot(1, 0.0, 2.0), arrived=True)
    text = render_text(build_world_model(obs(me(), robots=[mate]), None, hints=False))
    assert "robot-1 dog arrived p(0.00,2.00)" in text
    failed = msgspec.structs.replace(robot(1, 0.0, 2.0), failed=True)
    text = render_text(build_world_model(obs(me(), robots=[failed]), None, hints=False))
    assert "robot-1 dog stopped (failed) p(0.00,2.00)" in text
    plain = render_text(build_world_model(obs(me(), robots=[robot(1, 0.0, 2.0)]), None,
                                          hints=False))
    assert "robot-1 dog p(0.00,2.00)" in plain and "stopped" not in plain


def test_small_negatives_read_as_zero_and_real_negatives_keep_their_sign():
    # -0.001 formats as "-0.00"; the text drops that sign, and only that one.
    o = obs(me(-0.001, -0.004, vx=-0.002, gx=-0.003, gy=4.0),
            [human(1, -10.0, -0.001, vx=-0.6, vy=-0.0049), human(2, 0.5, -20.004)])
    text = render_text(build_world_model(o, None, hints=True))
    assert "-0.00" not in text
    assert "p(0.00,0.00) v(0.00,0.00) g(0.00,4.00)" in text
    assert "human-1 p(-10.00,0.00) v(-0.60,0.00)" in text
    assert "human-2 p(0.50,-20.00)" in text
