"""What the current leader does within one step: collect rounds, critique, fuse, decide.

``lead_step(node, st)`` returns the joint action and the step's decision trace. The rounds
themselves travel over the chain (:mod:`samalm.runtime.robot_node`); here the leader waits for
a round's entries (bounded by the round and step deadlines), and, for ``samalm``, hands the
loop to ``samalm.core.rounds.run_rounds`` with a ``propose_round`` that sends the re-query down
the chain and waits for the bundles to come back up.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import msgspec

from samalm.deadline import Deadline, wait_event
from samalm.runtime.agent import entry_to_critic
from samalm.runtime.chain import margins
from samalm.runtime.messages import Entry, FeedbackWire, RequeryMsg
from samalm.state import Observation, Velocity

if TYPE_CHECKING:
    from samalm.runtime.robot_node import RobotNode
    from samalm.runtime.step_state import RoundState, StepState

__all__ = ["collect", "entry_trace", "lead_step"]


def entry_trace(e: Entry) -> dict[str, Any]:
    """A compact record of one entry (the observation itself is in the sim's steps)."""
    out: dict[str, Any] = {"robot": e.robot, "round": e.round,
                           "action": None if e.action is None else [e.action.vx, e.action.vy]}
    if e.score is not None:
        out["score"] = e.score
        out["reason"] = e.reason
    if e.suggested is not None:
        out["suggested"] = [e.suggested.vx, e.suggested.vy]
    if e.penalties:
        out["penalties"] = e.penalties
    out.update(e.meta)
    return out


async def collect(node: RobotNode, st: StepState, rs: RoundState, deadline: Deadline
                  ) -> dict[int, Entry]:
    """Wait until every expected robot still in the chain answered ``rs``, or ``deadline``."""
    while True:
        expected = set(st.chain) if rs.requested_ids is None else rs.requested_ids & set(st.chain)
        if expected <= rs.entries.keys():
            break
        remaining = deadline.remaining()
        if remaining <= 0:
            break
        st.changed.clear()
        if not await wait_event(st.changed, remaining):
            break
    return dict(rs.entries)


def _round_deadline(node: RobotNode, st: StepState, commit_by: Deadline) -> Deadline:
    return Deadline(min(commit_by.at, time.monotonic() + node.cfg.runtime.round_deadline_s))


async def lead_step(node: RobotNode, st: StepState) -> tuple[dict[int, Velocity], dict[str, Any]]:
    cfg = node.cfg
    t0 = time.monotonic()
    # Commit early enough for the decision to travel down the chain before the step ends.
    _, commit = margins(st.budget_s, len(st.chain), fanout=cfg.runtime.downlink == "fanout")
    commit_by = Deadline(st.deadline.at - commit)
    rs0 = st.rounds[0]
    rs0.requested_ids = None
    trace: dict[str, Any] = {"step": st.step, "leader": node.id, "chain": list(st.chain),
                             "method": cfg.method, "profile": cfg.profile}
    observations: dict[int, Observation] = {}
    texts: dict[int, str] = {}
    rounds_out: list[dict[str, Any]] = []

    def note_round(rs: RoundState, entries: dict[int, Entry], requested: list[int]) -> None:
        for e in entries.values():
            if e.obs is not None:
                observations.setdefault(e.robot, e.obs)
            if e.text:
                texts.setdefault(e.robot, e.text)
        rounds_out.append({
            "round": rs.index, "requested": requested,
            "entries": [entry_trace(entries[r]) for r in sorted(entries)],
            "missed": sorted(set(requested) - set(entries)),
            "hops": msgspec.to_builtins(sorted(rs.hops, key=lambda h: h.wall)),
        })

    actions: dict[int, Velocity] = {}
    if cfg.method == "samalm":
        actions, rtrace = await _samalm(node, st, commit_by, note_round, observations)
        trace["rounds_trace"] = rtrace
    else:
        entries = await collect(node, st, rs0, _round_deadline(node, st, commit_by))
        note_round(rs0, entries, list(st.chain))
        if cfg.method == "centralized":
            obs_ok = {r: o for r, o in observations.items() if r in st.chain}
            if obs_ok:
                results = await node.planner.propose_all(
                    obs_ok, {r: texts.get(r, "") for r in obs_ok}, commit_by)
                actions = {r: res.action for r, res in results.items()}
                from samalm.llm.actor import result_trace

                first = next(iter(results.values()), None)
                trace["central"] = {
                    "actor": result_trace(first) if first is not None else None,
                    "actions": {str(r): [a.vx, a.vy] for r, a in actions.items()},
                    "fallbacks": {str(r): res.fallback_used for r, res in results.items()
                                  if res.fallback_used},
                }
                if first is not None:  # the team's one call: cut at its budget, it warns
                    node._note_cut_call(st, trace["central"]["actor"])
        else:  # ablation, orca, goal: the first proposal is executed
            actions = {r: e.action for r, e in entries.items() if e.action is not None}
    trace["rounds"] = rounds_out
    trace["actions"] = {str(r): [a.vx, a.vy] for r, a in sorted(actions.items())}
    trace["no_action"] = [r for r in st.chain if r not in actions]
    trace["fallbacks"] = _fallbacks(rounds_out)
    trace["chain_final"] = list(st.chain)  # differs from "chain" when a robot died meanwhile
    trace["leaders"] = list(st.leaders)
    trace["lead_s"] = round(time.monotonic() - t0, 4)
    return actions, trace


async def _samalm(node: RobotNode, st: StepState, commit_by: Deadline, note_round: Any,
                  observations: dict[int, Observation]) -> tuple[dict[int, Velocity], Any]:
    from samalm.core.rounds import ScoredProposal, run_rounds

    cfg = node.cfg

    async def propose_round(index: int, requests: dict[int, Any]) -> dict[int, ScoredProposal]:
        rs = st.rounds.get(index)
        requested = sorted(requests)
        if index > 0:
            rs = _start_requery(node, st, index, requests)
        assert rs is not None
        rs.requested_ids = set(requests)
        entries = await collect(node, st, rs, _round_deadline(node, st, commit_by))
        note_round(rs, entries, requested)
        out: dict[int, ScoredProposal] = {}
        for r, e in entries.items():
            if r in requests and e.action is not None:
                out[r] = ScoredProposal(action=e.action, local=entry_to_critic(e),
                                        meta={"round": index})
        return out

    score_global, suggest_global = node.planner.round_scorers(observations, st.obs.time)
    decision = await run_rounds(list(st.chain), propose_round, score_global,
                                z_th=cfg.critic.z_th, round_limit=cfg.critic.round_limit,
                                deadline=commit_by, kappa=cfg.critic.kappa,
                                global_floor=cfg.critic.global_floor,
                                suggest_global=suggest_global,
                                bound_commit=cfg.critic.bound_commit)
    return dict(decision.actions), msgspec.to_builtins(decision.trace)


def _start_requery(node: RobotNode, st: StepState, index: int, requests: dict[int, Any]
                   ) -> RoundState:
    """Open round ``index`` here and send the re-query down (``runtime.downlink``)."""
    st.rounds.pop(index, None)  # a round an earlier (now dead) leader opened here
    rs = node._round(st, index, requested=node.id in requests)
    rs.leader = node.id
    feedback = {r: FeedbackWire(fb.local_reason, fb.global_reason,
                                None if fb.suggestion is None
                                else (fb.suggestion.vx, fb.suggestion.vy))
                for r, fb in requests.items() if fb is not None}
    chain, requested = tuple(st.chain), tuple(sorted(requests))
    # Kept for a robot that recalls it (its copy was lost); fanout: it forwards nothing.
    rs.requery = RequeryMsg(episode=node._ep(), step=st.step, round=index, sender=node.id,
                            chain=chain, requested=requested, feedback=feedback, hops=(),
                            fanout=True)
    rs.add_hops(node.send_down(chain, "requery", index, lambda hop: msgspec.structs.replace(
        rs.requery, hops=(hop,), fanout=node.fanout)))
    if node.id in requests:
        fb = requests[node.id]
        node._spawn(st, node._propose(st, rs, fb))
    return rs


def _fallbacks(rounds_out: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for rd in rounds_out:
        for e in rd["entries"]:
            actor = e.get("actor") or {}
            if actor.get("fallback_used"):
                out[f"{e['robot']}@{rd['round']}"] = {"kind": actor["fallback_used"],
                                                      "error": actor.get("error_kind")}
    return out

