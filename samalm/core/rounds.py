"""The round controller: Algorithm 1's propose / critique / fuse / re-query loop.

Transport-free and LLM-free: the caller hands in ``propose_round`` (ask the requested robots,
return what came back) and ``score_global`` (Q̄ and R̄ on a joint action), and gets a
:class:`Decision` with a :class:`RoundTrace`.

Round 0 asks every robot. After each round the joint action (every robot's latest proposal) is
scored globally and fused with the latest local scores (Eq. 7-10). ``Z >= z_th`` commits that
joint action ("threshold"). Otherwise the robots with ``Q_i < Z`` are re-queried with
``Feedback(R_i, R̄)``; robots that have not answered yet are asked again without feedback. When
no robot has ``Q_i < Z`` (equal local scores give ``omega = 1`` and ``Z = Q_i``, so the paper's
rule would select nobody and loop), the robots named by the global critic's penalties are
re-queried, else those with the lowest local score. The loop ends after ``round_limit``
re-query rounds ("round_limit") or when the step deadline passes ("deadline"); then each robot
executes its best-scored proposal so far (ties go to the latest), or with ``bound_commit =
"best_joint"`` the joint action of the best globally scored round (see :func:`run_rounds`).
``suggest_global`` (optional) is ``score_global`` with the global critic's velocity
suggestions: a caller whose ``score_global`` skips them (they cost the leader ~0.3 ms per
conflicted robot, on the critical path of every round) gets them only for a round that
re-queries, the one place they are handed to anyone; a committed or last round then records R̄
without them. A ``propose_round`` or ``score_global`` that overruns the deadline is cancelled;
the robots keep what they had. Robots that never answered get no action (the caller applies
its fallback) and are listed in ``RoundTrace.no_action``; if nobody ever answered, the stop
reason is "no_proposals".
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Iterable
from typing import Any, Literal

import msgspec

from samalm.core.critics import CriticResult
from samalm.core.fusion import fuse
from samalm.deadline import Deadline
from samalm.state import Velocity

__all__ = [
    "BoundCommit",
    "CallableRounds",
    "Decision",
    "Feedback",
    "ProposalRecord",
    "RoundRecord",
    "RoundTrace",
    "ScoredProposal",
    "StopReason",
    "rounds_from_callables",
    "run_rounds",
]

StopReason = Literal["threshold", "round_limit", "deadline", "no_proposals"]
BoundCommit = Literal["best_local", "best_joint", "checked_local"]


class Feedback(msgspec.Struct, frozen=True):
    """The data buffer D_i = [R_i, R̄] handed to a re-queried actor."""

    local_reason: str
    global_reason: str
    # The critics' nearest passing velocity for this robot (enhanced profile): the global
    # critic's when it names this robot, else the local one's. A small model acts on a number it
    # can copy far more reliably than on "robot-2 try [..]" buried in the team's reason.
    suggestion: Velocity | None = None


class ScoredProposal(msgspec.Struct):
    """One robot's answer in one round: its action and its local critic's verdict."""

    action: Velocity
    local: CriticResult
    meta: dict[str, Any] = {}  # whatever the caller wants in the trace (prompt, answer, ...)


class ProposalRecord(msgspec.Struct):
    robot: int
    action: Velocity
    score: float
    reason: str
    suggested: Velocity | None = None
    meta: dict[str, Any] = {}


class RoundRecord(msgspec.Struct):
    index: int
    requested: list[int]
    proposals: list[ProposalRecord]
    missed: list[int]  # requested, no (valid) answer
    invalid: list[int]  # answered with a score outside (-inf, 100]
    global_score: float | None = None
    global_reason: str = ""
    z: float | None = None
    omega: float | None = None
    entropy: float | None = None
    duration_s: float = 0.0
    timed_out: bool = False


class RoundTrace(msgspec.Struct):
    rounds: list[RoundRecord]
    stop_reason: StopReason
    z: float | None  # the last fused score
    executed: dict[int, int]  # robot -> index of the round whose proposal it executes
    no_action: list[int]  # robots that never answered
    duration_s: float
    # bound_commit = "checked_local" at the bound: Q̄ of the best local proposals' joint action
    bound_check: float | None = None


class Decision(msgspec.Struct):
    actions: dict[int, Velocity]
    trace: RoundTrace


ProposeRound = Callable[[int, dict[int, Feedback | None]], Awaitable[dict[int, ScoredProposal]]]
ScoreGlobal = Callable[[dict[int, Velocity]], Awaitable[CriticResult]]


async def run_rounds(robot_ids: Iterable[int], propose_round: ProposeRound,
                     score_global: ScoreGlobal, *, z_th: float, round_limit: int,
                     deadline: Deadline, kappa: float = 1.0,
                     global_floor: float | None = None,
                     suggest_global: ScoreGlobal | None = None,
                     bound_commit: BoundCommit = "best_local") -> Decision:
    """Run Algorithm 1 for one control step; see the module docstring for the rules.

    ``global_floor`` (not in the paper; None = faithful) also requires ``Q̄ >= global_floor``
    to commit, and re-queries the robots the global critic names when it fails: with near-equal
    local scores omega is ~1 and the fusion all but ignores Q̄ (a robot-robot conflict alone
    never lowers Z below the threshold).

    ``bound_commit`` (not in the paper) is what runs when no round committed. "best_local" (the
    paper's reading): each robot's best locally scored proposal; the local critic sees no
    teammate, so this can put together, from different rounds, a joint action that the global
    critic never scored, or scored as a collision. "best_joint": the joint action of the round
    the global critic scored best (over ``global_floor`` first, then Q̄, then Z; the earliest
    on ties); a robot missing from it takes its best local proposal. "checked_local": the best
    local proposals, their joint action scored once more (``RoundTrace.bound_check``), unless
    that Q̄ is below the best round's and below ``global_floor`` (without a floor: below the
    best round's), or the scoring overruns the deadline; then "best_joint".
    """
    t_start = time.monotonic()
    ids = sorted(set(robot_ids))
    latest: dict[int, tuple[int, ScoredProposal]] = {}
    best: dict[int, tuple[int, ScoredProposal]] = {}
    requests: dict[int, Feedback | None] = dict.fromkeys(ids)
    rounds: list[RoundRecord] = []
    stop: StopReason = "round_limit"
    z: float | None = None
    committed = False
    best_joint: tuple[tuple[bool, float, float], dict[int, tuple[int, ScoredProposal]]] | None
    best_joint = None

    for r in range(round_limit + 1):
        if deadline.expired():
            stop = "deadline"
            break
        t0 = time.monotonic()
        answers, timed_out = await _bounded(propose_round(r, dict(requests)), deadline)
        rec = RoundRecord(index=r, requested=sorted(requests), proposals=[], missed=[],
                          invalid=[], timed_out=timed_out)
        rounds.append(rec)
        for rid in sorted(requests):
            p = (answers or {}).get(rid)
            if p is None:
                rec.missed.append(rid)
                continue
            score = p.local.score
            if not (math.isfinite(score) and score <= 100.0):
                rec.invalid.append(rid)
                rec.missed.append(rid)
                continue
            latest[rid] = (r, p)
            if rid not in best or score >= best[rid][1].local.score:
                best[rid] = (r, p)
            rec.proposals.append(ProposalRecord(rid, p.action, score, p.local.reason,
                                                p.local.suggested, dict(p.meta)))
        if timed_out:
            rec.duration_s = time.monotonic() - t0
            stop = "deadline"
            break
        if not latest:
            rec.duration_s = time.monotonic() - t0
            requests = dict.fromkeys(ids)
            continue

        joint = {rid: latest[rid][1].action for rid in sorted(latest)}
        g, g_timed_out = await _bounded(score_global(joint), deadline)
        if g is None:
            rec.duration_s = time.monotonic() - t0
            rec.timed_out = rec.timed_out or g_timed_out
            stop = "deadline"
            break
        fusion = fuse([latest[rid][1].local.score for rid in sorted(latest)], g.score, kappa)
        z = fusion.z
        rec.global_score, rec.global_reason = g.score, g.reason
        rec.z, rec.omega, rec.entropy = fusion.z, fusion.omega, fusion.entropy
        rec.duration_s = time.monotonic() - t0
        global_ok = global_floor is None or g.score >= global_floor
        rank = (global_ok, g.score, fusion.z)
        if bound_commit != "best_local" and (best_joint is None or rank > best_joint[0]):
            best_joint = (rank, dict(latest))  # a copy per better round, on the leader's path
        if fusion.z >= z_th and global_ok:
            stop, committed = "threshold", True
            break
        if r == round_limit:
            stop = "round_limit"
            break
        if suggest_global is not None:
            # The same verdict with the suggestions that the re-queried robots will get.
            g_full, g_timed_out = await _bounded(suggest_global(joint), deadline)
            if g_full is None:
                rec.timed_out = rec.timed_out or g_timed_out
                stop = "deadline"
                break
            g = g_full
            rec.global_reason = g.reason
            rec.duration_s = time.monotonic() - t0
        requests = _requery(ids, latest, g, fusion.z, z_low=fusion.z < z_th,
                            global_low=not global_ok)

    chosen = latest if committed else best
    bound_check: float | None = None
    if not committed and best_joint is not None:
        joint_q = best_joint[0][1]
        if bound_commit == "checked_local":
            g_best, _ = await _bounded(
                score_global({rid: best[rid][1].action for rid in sorted(best)}), deadline)
            bound_check = None if g_best is None else g_best.score
        # best_joint never checks (bound_check None); checked_local falls back to the best
        # round when the check overran or the best local proposals scored worse together
        use_best_round = bound_check is None or (
            bound_check < joint_q and (global_floor is None or bound_check < global_floor))
        if use_best_round:
            chosen = {**best, **best_joint[1]}
    if not chosen:
        stop = "no_proposals"
    actions = {rid: chosen[rid][1].action for rid in sorted(chosen)}
    trace = RoundTrace(rounds=rounds, stop_reason=stop, z=z,
                       executed={rid: chosen[rid][0] for rid in sorted(chosen)},
                       no_action=[rid for rid in ids if rid not in chosen],
                       duration_s=time.monotonic() - t_start, bound_check=bound_check)
    return Decision(actions=actions, trace=trace)


def _requery(ids: list[int], latest: dict[int, tuple[int, ScoredProposal]],
             g: CriticResult, z: float, *, z_low: bool = True, global_low: bool = False
             ) -> dict[int, Feedback | None]:
    """Who is asked again, and with which D_i = [R_i, R̄]."""
    scores = {rid: p.local.score for rid, (_, p) in latest.items()}
    named = {rid for pen in g.penalties for rid in pen.robots}
    low = [rid for rid, q in scores.items() if q < z] if z_low else []
    if global_low:
        low = sorted(set(low) | (named & scores.keys()))
    if not low:
        low = [rid for rid in scores if rid in named]
    if not low:
        worst = min(scores.values())
        low = [rid for rid, q in scores.items() if q == worst]
    out: dict[int, Feedback | None] = {
        rid: Feedback(latest[rid][1].local.reason, g.reason,
                      g.suggestions.get(rid) or latest[rid][1].local.suggested)
        for rid in sorted(low)}
    for rid in ids:
        if rid not in latest:
            out[rid] = None
    return dict(sorted(out.items()))


async def _bounded(aw: Awaitable[Any], deadline: Deadline) -> tuple[Any, bool]:
    """Await ``aw`` until the deadline; ``(None, True)`` if it was cancelled for overrunning."""
    try:
        # asyncio.timeout, not wait_for: wait_for runs ``aw`` in a task of its own, two more
        # loop iterations (and a task) on the leader's critical path in every round.
        async with asyncio.timeout(deadline.remaining()):
            return await aw, False
    except TimeoutError:
        return None, True


# ---------------------------------------------------------------------------------------------
# adapter for per-robot callables

ProposeFn = Callable[[int, Feedback | None, Deadline], Awaitable[Any]]
ScoreLocalFn = Callable[[int, Velocity, Deadline], Awaitable[CriticResult]]


class CallableRounds:
    """``propose_round`` built from per-robot async callables (see :func:`rounds_from_callables`).

    Each requested robot runs ``propose(robot, feedback, deadline)`` (returning a
    :class:`~samalm.state.Velocity`, or ``(Velocity, meta)``) then
    ``score_local(robot, action, deadline)`` in its own task. The round waits until the round
    deadline (``round_timeout_s`` from the round's start, never past ``deadline``); robots not
    done by then are cancelled and miss the round. A robot whose callable raises misses the
    round too; the error is kept in ``errors`` (robot -> list of one-line messages).
    """

    def __init__(self, propose: ProposeFn, score_local: ScoreLocalFn, *,
                 deadline: Deadline | None = None, round_timeout_s: float | None = None) -> None:
        self._propose = propose
        self._score = score_local
        self._deadline = deadline
        self._round_timeout_s = round_timeout_s
        self.errors: dict[int, list[str]] = {}

    def _round_deadline(self) -> Deadline:
        base = self._deadline or Deadline.after(math.inf if self._round_timeout_s is None
                                                else self._round_timeout_s)
        return base.sub(self._round_timeout_s) if self._round_timeout_s is not None else base

    async def __call__(self, round_index: int, requests: dict[int, Feedback | None]
                       ) -> dict[int, ScoredProposal]:
        del round_index
        dl = self._round_deadline()
        tasks = {rid: asyncio.create_task(self._one(rid, fb, dl)) for rid, fb in requests.items()}
        if not tasks:
            return {}
        remaining = dl.remaining()
        try:
            await asyncio.wait(tasks.values(),
                               timeout=None if math.isinf(remaining) else remaining)
        finally:
            for t in tasks.values():
                if not t.done():
                    t.cancel()
            # Let the cancelled tasks unwind before the round is reported.
            await asyncio.gather(*tasks.values(), return_exceptions=True)
        out: dict[int, ScoredProposal] = {}
        for rid, t in tasks.items():
            if t.cancelled():
                continue
            exc = t.exception()
            if exc is not None:
                self.errors.setdefault(rid, []).append(
                    f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:200])
                continue
            out[rid] = t.result()
        return out

    async def _one(self, rid: int, fb: Feedback | None, dl: Deadline) -> ScoredProposal:
        answer = await self._propose(rid, fb, dl)
        action, meta = answer if isinstance(answer, tuple) else (answer, {})
        local = await self._score(rid, action, dl)
        return ScoredProposal(action=action, local=local, meta=dict(meta))


def rounds_from_callables(propose: ProposeFn, score_local: ScoreLocalFn, *,
                          deadline: Deadline | None = None,
                          round_timeout_s: float | None = None) -> CallableRounds:
    """Adapt per-robot ``propose`` / ``score_local`` callables to ``propose_round``."""
    return CallableRounds(propose, score_local, deadline=deadline,
                          round_timeout_s=round_timeout_s)
