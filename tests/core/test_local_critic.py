"""Eq. 5 clause by clause, with hand-computed distances.

Mobile robot: rho_pref 0.45, radius 0.3; humans radius 0.3 -> dis_s = 1.05 m, and the collision
clause fires below dis_c + 0.1 = 0.3 + 0.3 + 0.1 = 0.70 m. dt = 0.25 s, k = 4 (t+4 = 1 s).
"""

from __future__ import annotations

import math
import re

import pytest

from samalm.config import CriticConfig, SimConfig
from samalm.core.critics import CriticParams, RuleLocalCritic, local_critic, validate_score
from samalm.deadline import Deadline
from samalm.state import Velocity

from .scenes import cluster, human, me, obs

P = CriticParams()


def clauses(res) -> dict[str, float]:
    return {p.clause: p.amount for p in res.penalties}


def test_params_from_config_takes_every_field():
    cfg = CriticConfig(k=6, n_th=2, t_m={"mobile": 20.0}, time_penalty_after=25.0,
                       velocity_samples=24)
    p = CriticParams.from_config(cfg, SimConfig())
    assert (p.k, p.n_th, p.t_m, p.time_penalty_after, p.velocity_samples) == (
        6, 2, {"mobile": 20.0}, 25.0, 24)


def test_no_human_near_scores_100():
    o = obs(me(), [human(1, 5.0, 0.0)])
    res = local_critic(o, Velocity(1.0, 0.0), P, suggest=True)
    assert res.score == 100.0 and res.penalties == [] and res.suggested is None
    assert res.reason.startswith("ok: robot-0 keeps every human outside social distance 1.05 m")


def test_no_humans_at_all():
    res = local_critic(obs(me()), Velocity(0.0, 0.0), P, suggest=True)
    assert res.score == 100.0 and res.reason == "ok: robot-0 sees no humans"


def test_social_now_only():
    # human 1.00 m away now (< 1.05); moving away at (-1, 0): t+1 robot at (-0.25, 0) -> 1.25 m;
    # t+4 at (-1, 0) -> 2.0 m.  Penalty 5 -> 95.
    o = obs(me(), [human(1, 1.0, 0.0)])
    res = local_critic(o, Velocity(-1.0, 0.0), P, suggest=True)
    assert clauses(res) == {"social_now": 5.0}
    assert res.score == 95.0
    assert "robot-0 is within 1.00 m of human-1 now; social distance is 1.05 m (-5)" in res.reason
    assert "the action keeps t+1 and t+4 clear" in res.reason
    assert res.suggested is None  # nothing the action could fix


def test_collision_now_adds_to_social_now():
    # human 0.65 m away (< 0.70 and < 1.05), walking away at 1.2 m/s; robot backs off at 1.25:
    # t+1 distance 0.65 + 0.3 + 0.3125 = 1.2625 > 1.05.  Penalties 5 + 10 -> 85.
    o = obs(me(), [human(7, 0.65, 0.0, vx=1.2)])
    res = local_critic(o, Velocity(-1.25, 0.0), P, suggest=False)
    assert clauses(res) == {"social_now": 5.0, "collision_now": 10.0}
    assert res.score == 85.0
    assert "within 0.65 m of human-7 now; collision limit is 0.70 m (-15)" in res.reason


def test_social_next_only():
    # now 1.30 m (> 1.05); action (1.2, 0): t+1 robot at (0.3, 0) -> 1.00 m (< 1.05, > 0.70);
    # t+4 robot at (1.2, 0) -> 0.10 m, but one human is not more than n_th = 3.  -> 95.
    o = obs(me(id=2), [human(7, 1.3, 0.0)])
    res = local_critic(o, Velocity(1.2, 0.0), P, suggest=False)
    assert clauses(res) == {"social_next": 5.0}
    assert res.score == 95.0
    assert res.reason == ("action brings robot-2 within 1.00 m of human-7 at t+1; "
                          "social distance is 1.05 m (-5)")


def test_collision_next_adds_to_social_next():
    # now 1.20 m; robot (1.2, 0), human (-1.0, 0): t+1 robot 0.30, human 0.95 -> 0.65 m (< 0.70).
    # Penalties 5 + 10 -> 85.
    o = obs(me(), [human(3, 1.2, 0.0, vx=-1.0)])
    res = local_critic(o, Velocity(1.2, 0.0), P, suggest=False)
    assert clauses(res) == {"social_next": 5.0, "collision_next": 10.0}
    assert res.score == 85.0
    assert "within 0.65 m of human-3 at t+1; collision limit is 0.70 m (-15)" in res.reason


def test_counts_every_human_inside():
    # two humans at 1.0 m now (both < 1.05), robot stands still: each is counted now and at t+1.
    o = obs(me(), [human(1, 1.0, 0.0), human(2, 0.0, 1.0)])
    res = local_critic(o, Velocity(0.0, 0.0), P, suggest=False)
    assert clauses(res) == {"social_now": 10.0, "social_next": 10.0}
    assert res.score == 80.0
    assert {p.count for p in res.penalties} == {2}


@pytest.mark.parametrize(("n_th", "expected"), [(3, 10.0), (4, 5.0), (5, None)])
def test_high_risk_at_t_plus_k(n_th, expected):
    # 5 humans inside dis_s of the t+4 position (1, 0) only (see scenes.CLUSTER):
    # penalty 5 * (5 - n_th) when 5 > n_th.
    o = obs(me(), cluster())
    res = local_critic(o, Velocity(1.0, 0.0), CriticParams(n_th=n_th), suggest=False)
    if expected is None:
        assert res.penalties == [] and res.score == 100.0
    else:
        assert clauses(res) == {"high_risk": expected}
        assert res.score == 100.0 - expected
        assert (f"at t+4 robot-0 would have 5 humans inside social distance, more than {n_th}"
                in res.reason)


def test_k_is_configurable():
    # k = 2: the robot reaches only (0.5, 0) at t+2, where 3 of the humans are inside 1.05 m:
    #   (1, +-0.9): sqrt(0.25+0.81) = 1.03; (1.9, 0): 1.4; (1.6, +-0.7): sqrt(1.21+0.49) = 1.30
    # -> 2 humans, not more than 3: no penalty.
    o = obs(me(), cluster())
    assert local_critic(o, Velocity(1.0, 0.0), CriticParams(k=2), suggest=False).score == 100.0


def test_all_clauses_sum():
    # human-9 at 0.65 m now (social 5 + collision 10 now); it stands still, so at t+1 with the
    # robot standing still it is still 0.65 m away (5 + 10); the cluster shifted so that at t+1
    # and t+4 (the robot stands still) five humans sit inside 1.05 m of the origin:
    # cluster shifted by (-1, 0): distances from (0,0) are 0.9, 0.9, 0.9, 0.92, 0.92 -> now
    # and t+1 inside too.  Now: 6 inside dis_s (30), 1 in collision (10); same at t+1 (40);
    # t+4: 6 inside -> 5 * (6 - 3) = 15.  Total 95 -> score 5.
    o = obs(me(), [*cluster(dx=-1.0), human(9, 0.0, -0.65)])
    res = local_critic(o, Velocity(0.0, 0.0), P, suggest=False)
    assert clauses(res) == {"social_now": 30.0, "collision_now": 10.0, "social_next": 30.0,
                            "collision_next": 10.0, "high_risk": 15.0}
    assert res.score == pytest.approx(5.0)


@pytest.mark.parametrize(("rtype", "dis_s", "penalised"),
                         [("dog", 0.90, False), ("mobile", 1.05, True), ("drone", 1.45, True)])
def test_social_distance_follows_robot_type(rtype, dis_s, penalised):
    # human 1.00 m away, robot stands still: inside dis_s for mobile (1.05) and drone (1.45),
    # outside for the dog (0.3 + 0.3 + 0.3 = 0.90).
    res = local_critic(obs(me(type=rtype), [human(1, 1.0, 0.0)]), Velocity(0.0, 0.0), P,
                       suggest=False)
    assert (res.score < 100.0) is penalised
    if penalised:
        assert f"social distance is {dis_s:.2f} m" in res.reason
        assert res.penalties[0].limit == pytest.approx(dis_s)


def test_human_radius_counts():
    # a 0.5 m human: dis_s = 0.45 + 0.3 + 0.5 = 1.25; at 1.2 m it is inside.
    res = local_critic(obs(me(), [human(1, 1.2, 0.0, radius=0.5)]), Velocity(0.0, 0.0), P,
                       suggest=False)
    assert res.penalties[0].limit == pytest.approx(1.25) and res.score == 90.0


def test_suggestion_passes_and_is_in_the_reason():
    o = obs(me(), [human(3, 1.2, 0.0, vx=-1.0)])
    res = local_critic(o, Velocity(1.2, 0.0), P, suggest=True)
    assert res.suggested is not None
    m = re.search(r"try \[(-?\d+\.\d\d), (-?\d+\.\d\d)\]", res.reason)
    assert m and (float(m[1]), float(m[2])) == (res.suggested.vx, res.suggested.vy)
    again = local_critic(o, res.suggested, P, suggest=True)
    # the suggested velocity passes every clause the action can change
    assert not any(p.clause.endswith(("_next",)) or p.clause == "high_risk"
                   for p in again.penalties)
    assert math.hypot(res.suggested.vx, res.suggested.vy) <= 1.25 + 1e-9


def test_suggestion_prefers_the_nearest_passing_velocity():
    # human straight ahead at 1.3 m, static; proposal (1.2, 0) fails at t+1.  Standing still
    # passes (1.3 m at t+1), but the nearest passing candidate to (1.2, 0) is not zero: any
    # member of the velocity set nearer to (1.2, 0) than |(1.2, 0) - s| and passing is chosen.
    o = obs(me(), [human(7, 1.3, 0.0)])
    res = local_critic(o, Velocity(1.2, 0.0), P, suggest=True)
    s = res.suggested
    assert s is not None
    assert math.hypot(s.vx - 1.2, s.vy) < 1.2  # nearer than standing still
    assert local_critic(o, s, P, suggest=False).score == 100.0


def test_least_bad_when_nothing_passes():
    # human on top of the robot (0.2 m): no single step of at most 0.3125 m gets out of 1.05 m.
    o = obs(me(), [human(1, 0.2, 0.0)])
    res = local_critic(o, Velocity(0.5, 0.0), P, suggest=True)
    assert res.suggested is not None and "(least bad)" in res.reason
    # it moves away from the human
    assert res.suggested.vx < 0


def test_suggest_false_names_no_velocity():
    o = obs(me(), [human(3, 1.2, 0.0, vx=-1.0)])
    res = local_critic(o, Velocity(1.2, 0.0), P, suggest=False)
    assert res.suggested is None and "try" not in res.reason


async def test_rule_local_critic_implements_the_protocol():
    from samalm.core.critics import LocalCritic

    c = RuleLocalCritic(P, suggest=False)
    assert isinstance(c, LocalCritic)
    res = await c.score(obs(me(), [human(7, 1.3, 0.0)]), Velocity(1.2, 0.0), Deadline.after(1))
    assert res.score == 95.0


def test_non_finite_action_is_rejected():
    with pytest.raises(ValueError, match="finite"):
        local_critic(obs(me()), Velocity(math.nan, 0.0), P, suggest=False)


@pytest.mark.parametrize("x", [100, 100.0, 0, -5.5, -1e9])
def test_validate_score_accepts(x):
    assert validate_score(x) == float(x)


@pytest.mark.parametrize("x", [100.01, math.inf, -math.inf, math.nan, True, "90", None])
def test_validate_score_rejects(x):
    with pytest.raises(ValueError):
        validate_score(x)
