"""Properties of the rule critics and the velocity set on random scenes."""

from __future__ import annotations

import math

import msgspec
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from samalm.core.checks import local_check, velocity_set_check
from samalm.core.critics import (
    CriticParams,
    _candidates,
    global_critic,
    local_critic,
    suggest_velocity,
)
from samalm.core.velocity_set import goal_velocity, velocity_set
from samalm.state import Velocity

from .scenes import human, me, obs

coord = st.floats(min_value=-4.0, max_value=4.0, allow_nan=False)
speed = st.floats(min_value=-1.2, max_value=1.2, allow_nan=False)
humans = st.lists(st.tuples(coord, coord, speed, speed), max_size=8)
action = st.tuples(speed, speed)
rtype = st.sampled_from(["mobile", "dog", "drone"])
P = CriticParams()


def scene(hs, t):
    return obs(me(type=t, gx=4.0, gy=4.0), [human(i, *h) for i, h in enumerate(hs)])


@settings(max_examples=80, deadline=None)
@given(humans, action, rtype)
def test_local_score_is_100_minus_penalties(hs, a, t):
    res = local_critic(scene(hs, t), Velocity(*a), P, suggest=False)
    assert res.score <= 100.0
    assert math.isclose(res.score, 100.0 - sum(p.amount for p in res.penalties))
    assert all(p.amount > 0 for p in res.penalties)
    assert (res.score == 100.0) == res.reason.startswith("ok")


def _suggestion_no_worse(hs, a, t) -> None:
    o = scene(hs, t)
    res = local_critic(o, Velocity(*a), P, suggest=True)
    if res.suggested is None:
        return
    s = res.suggested
    assert math.hypot(s.vx, s.vy) <= o.me.v_pref + 0.01  # inside the velocity set (cm)
    speed = math.hypot(*a)
    if speed > o.me.v_pref:  # the critic judges the proposal as executed: clamped to v_pref
        a = (a[0] * o.me.v_pref / speed, a[1] * o.me.v_pref / speed)
    chk = local_check(o, np.array([a, (s.vx, s.vy)]), k=P.k)
    pen = chk.action_penalty(P.n_th)
    # rounded to centimetres the suggested velocity can only cross a threshold by ~1 cm
    assert pen[1] <= pen[0] or np.isclose(chk.d_next[1], chk.dis_s, atol=0.01).any() or \
        np.isclose(chk.d_k[1], chk.dis_s, atol=0.01).any()


# Derandomized: a fixed seed keeps CI about this code, not about which scenes a run draws;
# run with HYPOTHESIS_PROFILE-free seeds locally to search (it found the case above).
@settings(max_examples=80, deadline=None, derandomize=True)
@given(humans, action, rtype)
def test_suggestion_never_does_worse_than_the_proposal(hs, a, t):
    _suggestion_no_worse(hs, a, t)


def test_over_speed_proposal_is_judged_as_executed():
    # Found by a random seed (2026-12-15): the dog (v_pref 1.0) proposes 1.125 m/s, which
    # clears the human at t+1 (penalty 5) where every velocity the dog can fly collides
    # (penalty 15). The critic used to score the proposal unclamped, so its suggestion looked
    # worse than a proposal the simulator would have clipped into the collision anyway.
    hs, a = [(0.0, -0.28125, 0.75, -0.5)], (0.0, 1.125)
    _suggestion_no_worse(hs, a, "dog")
    o = scene(hs, "dog")
    clamped = local_critic(o, Velocity(0.0, 1.0), P, suggest=False)
    assert local_critic(o, Velocity(*a), P, suggest=False).score == clamped.score == 70.0


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(coord, coord, speed, speed), min_size=1, max_size=5),
       st.floats(min_value=0.0, max_value=60.0))
def test_global_score_is_100_minus_penalties(robots, time):
    es = [(obs(me(x, y, id=i)), Velocity(vx, vy)) for i, (x, y, vx, vy) in enumerate(robots)]
    res = global_critic(es, time, P, suggest=True)
    assert res.score <= 100.0
    assert math.isclose(res.score, 100.0 - sum(p.amount for p in res.penalties))
    assert set(res.suggestions) <= set(range(len(robots)))


def test_velocity_set_shape_and_members():
    vs = velocity_set(1.5, 48, heading0=math.pi / 2)
    assert vs.shape == (49, 2)
    assert vs[0].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(vs[1], [0.0, 1.5], atol=1e-12)  # full speed toward heading0
    speeds = np.round(np.hypot(vs[:, 0], vs[:, 1]), 9)
    assert sorted(set(speeds.tolist())) == [0.0, 0.5, 1.0, 1.5]
    assert velocity_set(1.0, 4).shape == (13, 2)  # at least 4 headings per ring


def test_goal_velocity_does_not_overshoot():
    assert goal_velocity(0, 0, 3, 4, 1.25, 0.25) == (0.75, 1.0)
    vx, vy = goal_velocity(0, 0, 0.1, 0, 1.25, 0.25)  # 0.1 m left: 0.4 m/s for one step
    assert math.isclose(vx, 0.4) and vy == 0.0
    assert goal_velocity(1, 1, 1, 1, 1.0, 0.25) == (0.0, 0.0)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(humans, action, rtype)
def test_the_shared_velocity_set_check_gives_the_full_checks_suggestion(hs, a, t):
    # suggest_velocity reuses the world model's check of the velocity set and checks only the
    # proposal's own row; checking the whole candidate set at once must pick the same.
    o = scene(hs, t)
    act = Velocity(*a)
    whole = _candidates(o, P, act)
    assert suggest_velocity(o, act, P) == suggest_velocity(o, act, P, candidates=whole)
    v, cc = velocity_set_check(o, P.velocity_samples, k=P.k)
    np.testing.assert_array_equal(v, whole[:-1])
    np.testing.assert_array_equal(cc.clearance, local_check(o, whole, k=P.k).clearance[:-1])


def test_checks_are_memoised_per_observation_object_not_per_content():
    # Two observations of one step that differ in one human: the second must not be judged
    # with the first's cached arrays (the memo is keyed by the object, which it holds).
    a = scene([(1.0, 0.0, 0.0, 0.0)], "mobile")
    b = msgspec.structs.replace(a, humans=(human(0, 3.0, 0.0),))
    assert local_check(a, np.array([[0.0, 0.0]]), k=P.k).d_now.tolist() == [1.0]
    assert local_check(b, np.array([[0.0, 0.0]]), k=P.k).d_now.tolist() == [3.0]
    _, ca = velocity_set_check(a, P.velocity_samples, k=P.k)
    vb, cb = velocity_set_check(b, P.velocity_samples, k=P.k)
    assert not np.array_equal(ca.clearance, cb.clearance)
    assert velocity_set_check(b, P.velocity_samples, k=P.k + 1)[1].d_k.shape == cb.d_k.shape
    assert not np.array_equal(velocity_set_check(b, P.velocity_samples, k=P.k + 1)[1].d_k,
                              cb.d_k)
    assert not vb.flags.writeable  # shared between callers: nobody may change it in place
