"""Eq. 6 clause by clause on hand-built joint actions.

Robots have radius 0.3, so a pair is penalised below 0.3 + 0.3 + 0.1 = 0.70 m; dt = 0.25 s.
"""

from __future__ import annotations

import pytest

from samalm.core.critics import CriticParams, GlobalCritic, RuleGlobalCritic, global_critic
from samalm.deadline import Deadline
from samalm.state import Velocity

from .scenes import cluster, me, obs

P = CriticParams(t_m={"mobile": 30.0, "dog": 30.0, "drone": 30.0})


def entry(id, px, py, vx=0.0, vy=0.0, *, type="mobile", humans=(), time=0.0, radius=0.3,
          arrived=False):
    o = obs(me(px, py, id=id, type=type, radius=radius, arrived=arrived), humans, time=time)
    return o, Velocity(vx, vy)


def clauses(res):
    return sorted((p.clause, p.amount) for p in res.penalties)


def test_robots_far_apart_score_100():
    es = [entry(0, 0, 0), entry(1, 5, 0), entry(2, 0, 5)]
    res = global_critic(es, 10.0, P, suggest=True)
    assert res.score == 100.0 and res.penalties == [] and res.suggestions == {}
    assert res.reason.startswith("ok: 3 robots keep apart")


def test_pair_too_close_now():
    # 0.60 m apart now (< 0.70); moving apart at 1 m/s each: 1.10 m at t+1.  -> 90
    es = [entry(0, 0, 0, -1.0), entry(1, 0.6, 0, 1.0), entry(2, 0, 5)]
    res = global_critic(es, 0.0, P, suggest=True)
    assert clauses(res) == [("robot_collision_now", 10.0)]
    assert res.score == 90.0
    assert res.penalties[0].robots == [0, 1]
    assert "robot-0 and robot-1 are 0.60 m apart now; collision limit is 0.70 m (-10)" in (
        res.reason)
    assert res.suggestions == {}  # nothing to change: the joint action already separates them


def test_pair_too_close_at_t_plus_1_with_suggestions():
    # 1.00 m apart, driving at each other at 1 m/s: t+1 positions 0.25 and 0.75 -> 0.50 m.
    es = [entry(0, 0, 0, 1.0), entry(1, 1.0, 0, -1.0)]
    res = global_critic(es, 0.0, P, suggest=True)
    assert clauses(res) == [("robot_collision_next", 10.0)]
    assert res.score == 90.0
    assert res.reason.startswith("joint action brings robot-0 and robot-1 within 0.50 m at t+1;"
                                 " collision limit is 0.70 m (-10)")
    assert set(res.suggestions) == {0, 1}
    s1 = res.suggestions[1]
    assert f"robot-1 try [{s1.vx:.2f}, {s1.vy:.2f}]" in res.reason
    # robot-1 taking its suggestion while robot-0 keeps its action clears the pair
    fixed = [es[0], (es[1][0], s1)]
    assert global_critic(fixed, 0.0, P, suggest=False).score == 100.0


def test_every_pair_counts_and_radii_matter():
    # three robots on a line 0.8 m apart: with radius 0.3 (limit 0.70) no pair is close; with
    # robot-1 at radius 0.5 the limits to it are 0.3 + 0.5 + 0.1 = 0.90 > 0.80: two pairs.
    es = [entry(0, 0, 0), entry(1, 0.8, 0), entry(2, 1.6, 0)]
    assert global_critic(es, 0.0, P, suggest=False).score == 100.0
    es[1] = entry(1, 0.8, 0, radius=0.5)
    res = global_critic(es, 0.0, P, suggest=False)
    # now and t+1 (nobody moves): 2 pairs each -> 4 x 10
    assert clauses(res) == [("robot_collision_next", 10.0)] * 2 + [
        ("robot_collision_now", 10.0)] * 2
    assert res.score == 60.0


@pytest.mark.parametrize(("time", "penalty"), [(29.0, 0.0), (30.0, 0.0), (36.0, 7.5)])
def test_time_penalty(time, penalty):
    # 1.25 * (t - t_m) once t > 30; t_m = 30 for every type: t = 36 -> 7.5
    res = global_critic([entry(0, 0, 0), entry(1, 5, 0)], time, P, suggest=False)
    assert res.score == 100.0 - penalty
    if penalty:
        assert clauses(res) == [("time", 7.5)]
        assert "time 36.00 s is past 30 s" in res.reason and "(-7.50)" in res.reason


def test_time_penalty_uses_the_mean_t_m_of_navigating_types():
    params = CriticParams(t_m={"mobile": 20.0, "dog": 40.0})
    es = [entry(0, 0, 0, type="mobile"), entry(1, 5, 0, type="dog")]
    # mean t_m = 30; t = 34 -> 1.25 * 4 = 5
    assert global_critic(es, 34.0, params, suggest=False).score == 95.0
    # the mobile robot arrived: only the dog navigates, t_m = 40 > 34 -> no penalty (clamped)
    es[0] = entry(0, 0, 0, type="mobile", arrived=True)
    assert global_critic(es, 34.0, params, suggest=False).score == 100.0
    # a type missing from t_m uses default_t_m (30): drone alone at t = 32 -> 2.5
    assert global_critic([entry(2, 0, 0, type="drone")], 32.0, params,
                         suggest=False).score == 97.5


@pytest.mark.parametrize(("risky", "robots", "penalty"),
                         [(1, 3, 0.0), (2, 3, 30.0), (3, 3, 45.0), (1, 2, 0.0), (2, 2, 30.0)])
def test_team_high_risk(risky, robots, penalty):
    # A robot at (0, y) driving (1, 0) with the 5-human cluster around it meets > n_th = 3
    # humans inside dis_s at t+4 (scenes.CLUSTER).  #R_hr > #R / 2 -> 15 * #R_hr.
    es = []
    for i in range(robots):
        y = 10.0 * i
        hs = cluster(dy=y, first_id=10 * i + 1) if i < risky else []
        es.append(entry(i, 0.0, y, 1.0, 0.0, humans=hs))
    res = global_critic(es, 0.0, P, suggest=False)
    assert res.score == 100.0 - penalty
    if penalty:
        (p,) = res.penalties
        assert p.clause == "team_high_risk" and p.robots == list(range(risky))
        assert f"at t+4 {risky} of {robots} robots" in res.reason


def test_arrived_robots_are_left_out():
    es = [entry(0, 0, 0, arrived=True), entry(1, 0.3, 0, arrived=True)]
    res = global_critic(es, 50.0, P, suggest=False)
    assert res.score == 100.0 and res.reason == "ok: no robot is navigating"


def test_all_clauses_sum():
    # pair now + pair at t+1 (20), t = 40 (1.25 * 10 = 12.5), two of three robots high-risk (30)
    es = [entry(0, 0.0, 0.0, 1.0, 0.0, humans=cluster()),
          entry(1, 0.0, 10.0, 1.0, 0.0, humans=cluster(dy=10.0, first_id=11)),
          entry(2, 0.0, 10.5, 1.0, 0.0)]
    res = global_critic(es, 40.0, P, suggest=False)
    assert clauses(res) == [("robot_collision_next", 10.0), ("robot_collision_now", 10.0),
                            ("team_high_risk", 30.0), ("time", 12.5)]
    assert res.score == pytest.approx(100 - 62.5)


async def test_rule_global_critic_implements_the_protocol():
    c = RuleGlobalCritic(P, suggest=False)
    assert isinstance(c, GlobalCritic)
    res = await c.score([entry(0, 0, 0, 1.0), entry(1, 1.0, 0, -1.0)], 0.0, Deadline.after(1))
    assert res.score == 90.0


def test_pair_steps_looks_further_ahead():
    # 2.0 m apart, closing at 2 m/s: t+1 1.50, t+2 1.00, t+3 0.50 m (< 0.70).
    es = [entry(0, 0, 0, 1.0), entry(1, 2.0, 0, -1.0)]
    assert global_critic(es, 0.0, P, suggest=True).score == 100.0  # the paper: t+1 only
    far = CriticParams(pair_steps=4)
    res = global_critic(es, 0.0, far, suggest=True)
    assert clauses(res) == [("robot_collision_next", 10.0)]
    assert res.reason.startswith("joint action brings robot-0 and robot-1 within 0.50 m at t+3")
    fixed = [es[0], (es[1][0], res.suggestions[1])]
    assert global_critic(fixed, 0.0, far, suggest=False).score == 100.0


def test_a_parked_robot_is_still_an_obstacle():
    # robot-1 arrived and parks at (1, 0). robot-0 at the origin drives (1.6, 0): t+1 at
    # (0.4, 0), 0.60 m from the parked robot (< 0.70) -> -10.  Parked robots add no time
    # penalty of their own (t_m from navigating robots only) and are never suggested to move.
    from .scenes import robot

    es = [entry(0, 0, 0, 1.6), entry(1, 1.0, 0.0, arrived=True)]
    res = global_critic(es, 0.0, P, suggest=True)
    assert clauses(res) == [("robot_collision_next", 10.0)]
    assert res.penalties[0].robots == [0, 1] and set(res.suggestions) == {0}
    # the same when the parked robot is known only from robot-0's observation
    o0 = obs(me(0.0, 0.0, id=0), robots=[robot(1, 1.0, 0.0, type="mobile")])
    o0 = obs(o0.me, robots=[msgspec_replace(o0.robots[0], arrived=True)])
    res2 = global_critic([(o0, Velocity(1.6, 0.0))], 0.0, P, suggest=False)
    assert clauses(res2) == [("robot_collision_next", 10.0)]
    # slower, it keeps clear: t+1 at (0.25, 0), 0.75 m
    assert global_critic([(o0, Velocity(1.0, 0.0))], 0.0, P, suggest=False).score == 100.0


def test_a_failed_robot_is_an_obstacle_where_it_stopped():
    # robot-1's process is gone mid-crossing: it has no entry of its own, only its teammates'
    # observations show it, standing at (1, 0). Driving into it is a collision in the sim.
    from .scenes import robot

    stopped = msgspec_replace(robot(1, 1.0, 0.0, type="mobile"), failed=True)
    o0 = obs(me(0.0, 0.0, id=0), robots=[stopped])
    res = global_critic([(o0, Velocity(1.6, 0.0))], 0.0, P, suggest=True)
    assert clauses(res) == [("robot_collision_next", 10.0)]
    assert res.penalties[0].robots == [0, 1] and set(res.suggestions) == {0}
    # the suggestion clears it, and the same robot navigating (not failed) is not an obstacle
    # here: without an entry of its own its action is unknown, as before
    assert global_critic([(o0, res.suggestions[0])], 0.0, P, suggest=False).score == 100.0
    alive = obs(o0.me, robots=[msgspec_replace(stopped, failed=False)])
    assert global_critic([(alive, Velocity(1.6, 0.0))], 0.0, P, suggest=False).score == 100.0


def msgspec_replace(x, **kw):
    import msgspec

    return msgspec.structs.replace(x, **kw)


def test_team_high_risk_counts_match_one_local_check_per_robot():
    """The global critic counts every robot's humans inside dis_s at t+k in one pass; it must
    agree with Eq. 5's own check (``local_check``) robot by robot, borderline cases too."""
    import random

    import numpy as np

    from samalm.core.checks import local_check
    from samalm.core.critics import _humans_inside_at_k

    from .scenes import human

    rng = random.Random(7)
    for _ in range(300):
        nav = []
        for rid in range(rng.randint(1, 6)):
            hs = [human(10 * rid + j, rng.uniform(-3, 3), rng.uniform(-3, 3),
                        rng.uniform(-1, 1), rng.uniform(-1, 1)) for j in range(rng.randint(0, 8))]
            o, a = entry(rid, rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1),
                         rng.uniform(-1, 1), humans=hs)
            nav.append((o, a))
        k = rng.randint(1, 6)
        want = [int(local_check(o, np.array([[a.vx, a.vy]]), k=k).social_k[0].sum())
                for o, a in nav]
        assert _humans_inside_at_k(nav, k).tolist() == want
