"""Algorithm 1's round controller on scripted proposers (no LLM, no transport)."""

from __future__ import annotations

import asyncio
import math

import msgspec
import pytest

from samalm.core.critics import CriticResult, Penalty
from samalm.core.rounds import (
    Decision,
    Feedback,
    ScoredProposal,
    rounds_from_callables,
    run_rounds,
)
from samalm.deadline import Deadline
from samalm.state import Velocity

GOOD = Velocity(1.0, 0.0)


def result(score: float, reason: str = "") -> CriticResult:
    return CriticResult(score=score, reason=reason or f"scored {score:g}")


def global_ok(score: float = 100.0, robots: list[int] | None = None):
    seen: list[dict[int, Velocity]] = []

    async def score_global(actions):
        seen.append(dict(actions))
        pens = [Penalty(clause="robot_collision_next", amount=10.0, robots=robots)] if robots \
            else []
        return CriticResult(score=score, reason=f"global {score:g}", penalties=pens)

    score_global.seen = seen  # type: ignore[attr-defined]
    return score_global


class Script:
    """Per-robot scripted actors: ``plan[robot](round, feedback) -> (action, score) | None``."""

    def __init__(self, plan, delays=None):
        self.plan = plan
        self.delays = delays or {}
        self.feedback: list[tuple[int, Feedback | None]] = []
        self.calls: dict[int, int] = {}
        self.last_score: dict[int, float] = {}

    async def propose(self, rid, fb, deadline):
        n = self.calls.get(rid, 0)
        self.calls[rid] = n + 1
        self.feedback.append((rid, fb))
        await asyncio.sleep(self.delays.get(rid, 0.0))
        action, score = self.plan[rid](n, fb)
        self.last_score[rid] = score
        return action, {"call": n, "score": score}

    async def score(self, rid, action, deadline):
        return result(self.last_score[rid])


def improves(n, fb):  # bad first, good once it has feedback
    return (GOOD, 100.0) if fb is not None else (Velocity(0.0, 0.0), 40.0)


def always_good(n, fb):
    return GOOD, 100.0


def never_improves(n, fb):
    return Velocity(float(n), 0.0), 40.0


async def decide(script, ids, *, z_th=90.0, round_limit=3, deadline_s=5.0, round_timeout_s=None,
                 g=None) -> Decision:
    dl = Deadline.after(deadline_s)
    propose_round = rounds_from_callables(script.propose, script.score, deadline=dl,
                                          round_timeout_s=round_timeout_s)
    return await run_rounds(ids, propose_round, g or global_ok(), z_th=z_th,
                            round_limit=round_limit, deadline=dl)


async def test_commits_at_once_when_z_passes():
    d = await decide(Script({0: always_good, 1: always_good}), [0, 1])
    t = d.trace
    assert t.stop_reason == "threshold" and len(t.rounds) == 1
    assert t.rounds[0].z == pytest.approx(100.0) and t.rounds[0].omega == pytest.approx(1.0)
    assert d.actions == {0: GOOD, 1: GOOD}


async def test_one_robot_improves_after_feedback():
    # Round 0: Q = [40, 100], Q̄ = 100.  C = [2/7, 5/7];
    # H = 2/7 ln 3.5 + 5/7 ln 1.4 = 0.357932 + 0.240337 = 0.598269; omega = 0.598269 / ln 2
    # = 0.863121; Z = 0.863121 * 70 + 0.136879 * 100 = 74.1063 < 90 -> re-query robot 0 only
    # (40 < Z; 100 is not).  Round 1: Q = [100, 100] -> omega 1, Z = 100 -> commit.
    s = Script({0: improves, 1: always_good})
    d = await decide(s, [0, 1])
    t = d.trace
    assert t.stop_reason == "threshold"
    assert [r.requested for r in t.rounds] == [[0, 1], [0]]
    assert t.rounds[0].z == pytest.approx(74.1063, abs=1e-4)
    assert t.rounds[0].omega == pytest.approx(0.863121, abs=1e-6)
    assert t.rounds[1].z == pytest.approx(100.0)
    assert d.actions == {0: GOOD, 1: GOOD}
    assert t.executed == {0: 1, 1: 0}
    # robot 0 got D_0 = [R_0, R̄] from round 0
    fb = [f for rid, f in s.feedback if rid == 0][1]
    assert fb == Feedback(local_reason="scored 40", global_reason="global 100")
    assert t.rounds[1].proposals[0].meta == {"call": 1, "score": 100.0}


async def test_one_robot_never_improves_round_limit_and_best_so_far():
    # robot 0 scores 40 in every round; ties go to the latest proposal (round 2).
    s = Script({0: never_improves, 1: always_good})
    d = await decide(s, [0, 1], round_limit=2)
    t = d.trace
    assert t.stop_reason == "round_limit" and len(t.rounds) == 3
    assert [r.requested for r in t.rounds] == [[0, 1], [0], [0]]
    assert d.actions[0] == Velocity(2.0, 0.0) and t.executed[0] == 2
    assert d.actions[1] == GOOD


async def test_best_so_far_is_the_highest_local_score():
    def worsens(n, fb):  # 60, 50, 40
        return Velocity(float(n), 0.0), 60.0 - 10.0 * n

    s = Script({0: worsens, 1: always_good})
    d = await decide(s, [0, 1], round_limit=2)
    assert d.trace.stop_reason == "round_limit"
    assert d.actions[0] == Velocity(0.0, 0.0) and d.trace.executed[0] == 0


async def test_one_robot_times_out_and_gets_no_action():
    s = Script({0: always_good, 1: never_improves, 2: always_good}, delays={2: 30.0})
    d = await decide(s, [0, 1, 2], round_limit=1, deadline_s=2.0, round_timeout_s=0.2)
    t = d.trace
    assert 2 not in d.actions and t.no_action == [2]
    assert all(2 in r.missed for r in t.rounds)
    # robot 2 is asked again (without feedback) in the re-query round
    assert t.rounds[1].requested == [1, 2]
    assert [fb for rid, fb in s.feedback if rid == 2] == [None, None]
    assert set(d.actions) == {0, 1}
    assert t.duration_s < 1.5


async def test_a_round_that_overruns_the_step_deadline_is_cancelled():
    # A propose_round that ignores deadlines: round 0 answers at once, round 1 hangs.
    cancelled = asyncio.Event()

    async def propose_round(r, requests):
        if r == 0:
            return {rid: ScoredProposal(Velocity(0.5, 0.0), result(50.0)) for rid in requests}
        try:
            await asyncio.sleep(30)
        except asyncio.CancelledError:
            cancelled.set()
            raise
        return {}

    d = await run_rounds([0, 1], propose_round, global_ok(20.0), z_th=90.0, round_limit=3,
                         deadline=Deadline.after(0.3))
    assert d.trace.stop_reason == "deadline" and cancelled.is_set()
    assert d.trace.rounds[1].timed_out
    assert d.actions == {0: Velocity(0.5, 0.0), 1: Velocity(0.5, 0.0)}


@pytest.mark.parametrize("slow_one", ["score_global", "suggest_global"])
async def test_a_slow_global_scorer_ends_with_deadline(slow_one):
    async def slow(actions):
        await asyncio.sleep(30)

    # Round 0 scores 40 and re-queries, so both scorers are asked in it.
    scorers = {"score_global": global_ok(), "suggest_global": global_ok(), slow_one: slow}
    s = Script({0: never_improves})
    dl = Deadline.after(0.3)
    d = await run_rounds([0], rounds_from_callables(s.propose, s.score, deadline=dl),
                         scorers["score_global"], z_th=90.0, round_limit=2, deadline=dl,
                         suggest_global=scorers["suggest_global"])
    assert d.trace.stop_reason == "deadline" and d.trace.rounds[0].timed_out
    assert d.actions == {0: Velocity(0.0, 0.0)}  # round 0's proposal, kept


async def test_no_proposals():
    async def silent(r, requests):
        return {}

    d = await run_rounds([0, 1], silent, global_ok(), z_th=90.0, round_limit=2,
                         deadline=Deadline.after(1.0))
    assert d.trace.stop_reason == "no_proposals" and d.actions == {}
    assert d.trace.no_action == [0, 1] and len(d.trace.rounds) == 3


async def test_equal_scores_below_threshold_requery_the_lowest():
    # Q = [80, 80]: omega = 1 and Z = 80, so nobody has Q_i < Z; the lowest (both) are asked.
    def eighty(n, fb):
        return GOOD, 80.0

    d = await decide(Script({0: eighty, 1: eighty}), [0, 1], round_limit=1)
    assert [r.requested for r in d.trace.rounds] == [[0, 1], [0, 1]]
    assert d.trace.stop_reason == "round_limit"


async def test_robots_named_by_the_global_critic_are_requeried_when_none_is_below_z():
    def eighty(n, fb):
        return GOOD, 80.0

    d = await decide(Script({0: eighty, 1: eighty}), [0, 1], round_limit=1,
                     g=global_ok(50.0, robots=[1]))
    assert [r.requested for r in d.trace.rounds] == [[0, 1], [1]]


async def test_invalid_scores_are_dropped():
    async def propose_round(r, requests):
        return {0: ScoredProposal(GOOD, result(math.nan)),
                1: ScoredProposal(GOOD, result(150.0)),
                2: ScoredProposal(GOOD, result(95.0)),
                9: ScoredProposal(GOOD, result(100.0))}  # never requested: ignored

    d = await run_rounds([0, 1, 2], propose_round, global_ok(), z_th=90.0, round_limit=0,
                         deadline=Deadline.after(1.0))
    r0 = d.trace.rounds[0]
    assert r0.invalid == [0, 1] and r0.missed == [0, 1]
    assert d.actions == {2: GOOD} and d.trace.no_action == [0, 1]


async def test_a_proposer_that_raises_misses_the_round():
    async def propose(rid, fb, dl):
        if rid == 1:
            raise RuntimeError("model\nexploded")
        return GOOD

    async def score(rid, action, dl):
        return result(100.0)

    adapter = rounds_from_callables(propose, score)
    d = await run_rounds([0, 1], adapter, global_ok(), z_th=90.0, round_limit=0,
                         deadline=Deadline.after(1.0))
    assert d.actions == {0: GOOD}
    assert adapter.errors == {1: ["RuntimeError: model exploded"]}


async def test_trace_is_plain_data():
    d = await decide(Script({0: improves, 1: always_good}), [0, 1])
    b = msgspec.to_builtins(d.trace)
    assert b["stop_reason"] == "threshold" and len(b["rounds"]) == 2
    back = msgspec.json.decode(msgspec.json.encode(d), type=Decision)
    assert back.actions == d.actions and back.trace.rounds[0].z == d.trace.rounds[0].z


async def test_global_floor_vetoes_a_commit_and_requeries_the_named_robots():
    # locals [100, 100] -> omega 1, Z = 100 whatever Q̄ is: the paper commits at once even
    # though the global critic found a robot pair too close (Q̄ = 90).
    s = Script({0: always_good, 1: always_good})
    d = await decide(s, [0, 1], g=global_ok(90.0, robots=[1]))
    assert d.trace.stop_reason == "threshold" and len(d.trace.rounds) == 1

    # With global_floor = 95 the commit also needs Q̄ >= 95: robot 1 (named) is re-queried.
    calls = {"n": 0}

    async def improving_global(actions):
        calls["n"] += 1
        bad = calls["n"] == 1
        return CriticResult(score=90.0 if bad else 100.0, reason="g",
                            penalties=[Penalty(clause="robot_collision_next", amount=10.0,
                                               robots=[0, 1])] if bad else [])

    s = Script({0: always_good, 1: always_good})
    dl = Deadline.after(5.0)
    d = await run_rounds([0, 1], rounds_from_callables(s.propose, s.score, deadline=dl),
                         improving_global, z_th=90.0, round_limit=3, deadline=dl,
                         global_floor=95.0)
    assert [r.requested for r in d.trace.rounds] == [[0, 1], [0, 1]]
    assert d.trace.stop_reason == "threshold"


async def test_suggest_global_is_asked_only_for_a_round_that_requeries():
    # Round 0 re-queries robot 0 (Z = 74 < 90), round 1 commits: the suggestions are wanted
    # once, for round 0's joint action, and they reach the feedback and round 0's record.
    plain, full = [], []

    async def score(actions):
        plain.append(dict(actions))
        return CriticResult(score=100.0, reason="pair too close")

    async def with_suggestions(actions):
        full.append(dict(actions))
        return CriticResult(score=100.0, reason="pair too close; robot-0 try [0.50, 0.00]",
                            suggestions={0: Velocity(0.5, 0.0)})

    s = Script({0: improves, 1: always_good})
    dl = Deadline.after(5.0)
    d = await run_rounds([0, 1], rounds_from_callables(s.propose, s.score, deadline=dl), score,
                         z_th=90.0, round_limit=3, deadline=dl, suggest_global=with_suggestions)
    t = d.trace
    assert t.stop_reason == "threshold" and len(t.rounds) == 2
    assert len(plain) == 2 and full == [plain[0]]
    fb = [f for rid, f in s.feedback if rid == 0][1]
    assert fb == Feedback(local_reason="scored 40",
                          global_reason="pair too close; robot-0 try [0.50, 0.00]",
                          suggestion=Velocity(0.5, 0.0))
    assert t.rounds[0].global_reason == "pair too close; robot-0 try [0.50, 0.00]"
    assert t.rounds[1].global_reason == "pair too close"  # committed: nobody was given them


async def test_suggest_global_is_not_asked_in_the_last_round():
    asked = []

    async def with_suggestions(actions):
        asked.append(dict(actions))
        return CriticResult(score=100.0, reason="g")

    s = Script({0: never_improves, 1: always_good})
    dl = Deadline.after(5.0)
    d = await run_rounds([0, 1], rounds_from_callables(s.propose, s.score, deadline=dl),
                         global_ok(), z_th=90.0, round_limit=1, deadline=dl,
                         suggest_global=with_suggestions)
    assert d.trace.stop_reason == "round_limit" and len(d.trace.rounds) == 2
    assert len(asked) == 1  # round 0 re-queried; round 1 was the last


@pytest.mark.parametrize("bound_commit", ["best_local", "best_joint", "checked_local"])
async def test_at_the_round_limit_best_joint_runs_a_joint_action_the_global_critic_passed(
        bound_commit):
    # Robot 1 proposes A, B, C, D in rounds 0-3 with local scores 95, 95, 100, 95; the global
    # critic finds a robot pair too close (Q̄ 90) unless robot 1 takes B. No round commits
    # (round 1: Z ~ 97.5 < 99; round 2: Z = 100 but Q̄ 90 < the floor). Best locally scored,
    # robot 1 runs C, which the global critic scored as a collision; best joint, round 1's B;
    # checked, C's joint action is scored once more (90, under the floor): round 1's B too.
    a, b, c, d_ = (Velocity(float(k), 1.0) for k in range(4))
    plan = [(a, 95.0), (b, 95.0), (c, 100.0), (d_, 95.0)]
    s = Script({0: always_good, 1: lambda n, fb: plan[n]})

    async def pair_check(actions):
        ok = actions[1] == b
        return CriticResult(score=100.0 if ok else 90.0, reason="g", penalties=[] if ok else [
            Penalty(clause="robot_collision_next", amount=10.0, robots=[1])])

    dl = Deadline.after(5.0)
    d = await run_rounds([0, 1], rounds_from_callables(s.propose, s.score, deadline=dl),
                         pair_check, z_th=99.0, round_limit=3, deadline=dl, global_floor=95.0,
                         bound_commit=bound_commit)
    t = d.trace
    assert t.stop_reason == "round_limit" and [r.requested for r in t.rounds] == [
        [0, 1], [1], [1], [1]]
    assert [r.global_score for r in t.rounds] == [90.0, 100.0, 90.0, 90.0]
    if bound_commit == "best_local":
        assert d.actions == {0: GOOD, 1: c} and t.executed == {0: 0, 1: 2}
    else:
        assert d.actions == {0: GOOD, 1: b} and t.executed == {0: 0, 1: 1}
    assert t.bound_check == (90.0 if bound_commit == "checked_local" else None)


async def test_checked_local_keeps_the_best_local_proposals_when_their_joint_passes():
    # Round 0: robot 0 P (100), robot 1 A (95), and the global critic fails A (90). Round 1:
    # robot 0 Q (95), robot 1 C (100), passed (100), but Z ~ 97.5 < 99. The best local
    # proposals, P and C, were never scored together: best joint runs round 1's Q and C;
    # checked, P and C score 100 once more and run.
    p_, q = Velocity(1.0, 0.0), Velocity(0.5, 0.0)
    a, c = Velocity(0.0, 1.0), Velocity(0.0, 2.0)
    s = Script({0: lambda n, fb: [(p_, 100.0), (q, 95.0)][n],
                1: lambda n, fb: [(a, 95.0), (c, 100.0)][n]})

    async def pair_check(actions):
        ok = actions[1] == c
        return CriticResult(score=100.0 if ok else 90.0, reason="g", penalties=[] if ok else [
            Penalty(clause="robot_collision_next", amount=10.0, robots=[0, 1])])

    async def decide_with(rule):
        dl = Deadline.after(5.0)
        return await run_rounds([0, 1], rounds_from_callables(s.propose, s.score, deadline=dl),
                                pair_check, z_th=99.0, round_limit=1, deadline=dl,
                                global_floor=95.0, bound_commit=rule)

    d = await decide_with("checked_local")
    assert [r.requested for r in d.trace.rounds] == [[0, 1], [0, 1]]
    assert d.trace.stop_reason == "round_limit" and d.trace.bound_check == 100.0
    assert d.actions == {0: p_, 1: c} and d.trace.executed == {0: 0, 1: 1}
    s.calls.clear()
    d = await decide_with("best_joint")
    assert d.actions == {0: q, 1: c} and d.trace.executed == {0: 1, 1: 1}


async def test_best_joint_without_a_scored_round_falls_back_to_the_best_local():
    # the global scorer overruns the deadline in round 0: no round has a Q̄ to rank by
    async def hangs(actions):
        await asyncio.sleep(10.0)

    s = Script({0: always_good, 1: never_improves})
    dl = Deadline.after(0.3)
    d = await run_rounds([0, 1], rounds_from_callables(s.propose, s.score, deadline=dl), hangs,
                         z_th=90.0, round_limit=3, deadline=dl, bound_commit="best_joint")
    assert d.trace.stop_reason == "deadline"
    assert d.actions == {0: GOOD, 1: Velocity(0.0, 0.0)} and d.trace.executed == {0: 0, 1: 0}
