"""One robot of the team: the chain protocol it speaks (``samalm robot`` runs one, see
:mod:`samalm.runtime.robot_role`).

One control step, as this robot sees it (DESIGN.md, "One control step"):

1. ``sim/obs/<me>`` brings the observation and the roster of navigating robots. Every robot
   computes the same chain from the roster (:mod:`samalm.runtime.chain`): leader = lowest id,
   then nearest neighbour. Robots whose liveliness token vanished are left out.
2. Every robot starts its own proposal at once (so the LLM calls of a round run concurrently).
3. Bundles travel *up*: a robot sends its parent one bundle holding its own entry and all
   entries it got from its child, once both are there (or its hop deadline passed; anything
   late is forwarded on its own). Each hop is recorded. The entries are light: a robot sends
   the prompt and answer of its own proposal once, straight to the simulator, inside its
   command (``CmdMsg.details``), or on ``robot/<me>/detail`` for a proposal that finished
   after the command or a step left without one (:mod:`samalm.runtime.detail_merge`).
4. The leader collects the round, runs the global critic, fusion and the round controller
   (``samalm.core.rounds.run_rounds``); a re-query travels *down* carrying each re-queried
   robot's feedback D_i, and the bundles of that round come back up the chain.
5. The decision travels *down*; every robot publishes its own command (``robot/<me>/cmd``,
   with the hops the decision took). The leader sends the step's decision trace to the
   simulator (``sim/trace/<me>``).

Down-going messages (re-queries, the decision) add nothing on the way, so by default
(``runtime.downlink = "fanout"``) the leader puts each one once on ``chain/all/<leader>``,
which every robot subscribes to: one hop for everyone instead of up to N-1 sequential ones,
and one encode and put on the leader instead of N-1 (the router makes the copies).
``"chain"`` passes them down hop by hop. The bundles aggregate up the chain
(``runtime.uplink = "chain"``, the paper's message chain), or each robot sends its own
entry straight to the leader (``"direct"``): through a Zenoh router every robot reaches the
leader in one hop anyway, and the chain's N-1 sequential wake-ups are then pure latency.

Bounds: every robot's step ends at ``runtime.step_deadline_s`` after its observation arrived;
a robot that by then has no decision executes its best own proposal, else the configured
fallback. A hop gives up waiting for its child ``hop_margin`` earlier than its parent does, so
one dead or slow robot costs one deadline, not one per hop. A robot that vanishes is dropped
from the chain at once (its child re-sends to the new parent); a dead leader is replaced by the
next id, who leads the rest of the step with whatever reached it. The simulator re-sends the
observation of a robot whose command it lacks (``runtime.resend_s``): one that has commanded
the step sends the same command again (its first was lost); one still waiting for the decision
asks the leader for it when the others have commanded (``RecallMsg``), and the leader sends
it again to that robot alone; a robot whose first observation was lost starts the step then,
with the budget left. While nobody has commanded (the simulator re-sends then only every tenth
of the step deadline), a robot that has forwarded its bundle sends it again, and one with
nothing in flight asks the leader for a re-query later than the last it had, which the
leader sends again: a lost bundle or re-query costs that tenth, not the round.

Lifetime: a robot serves the episodes of its namespace (one, or a batch of ``samalm sim
--seeds``), resetting its memory between them, and exits 0 after the result of the last one;
it exits 0 as well when the simulator's token has been gone ``runtime.sim_wait_s``, and 1 if
no simulator appeared within ``--startup-wait-s``. SIGTERM/SIGINT: a clean exit.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import msgspec

from samalm.config import Config
from samalm.deadline import Deadline
from samalm.logs import get_logger
from samalm.runtime import chain as chainlib
from samalm.runtime.agent import LeaderPlanner, RobotAgent
from samalm.runtime.detail_merge import split_entry
from samalm.runtime.keys import BROADCAST, Keys
from samalm.runtime.messages import (
    BundleMsg,
    CmdMsg,
    Codec,
    DecisionMsg,
    DetailMsg,
    Entry,
    EntryDetail,
    Hop,
    ObsMsg,
    RecallMsg,
    RequeryMsg,
    ResultMsg,
    TraceMsg,
    feedback_from_wire,
)
from samalm.runtime.pacing import cut_call_advice
from samalm.runtime.step_state import RoundState, StepState
from samalm.runtime.transport import Transport
from samalm.state import Observation, Velocity

__all__ = ["RobotNode", "RoundState", "StepState", "cut_call_advice"]

log = get_logger("samalm.robot")

PENDING_MAX = 256  # chain messages held per future step until its observation arrives
# LLM calls in a row cut at their budget before the robot says so (once per such run): its
# decisions are then on time and made of fallbacks, which no other figure shows.
CUT_CALLS_WARN = 3


class RobotNode:
    """Robot ``robot_id`` of run ``run`` on an open :class:`Transport`."""

    def __init__(self, cfg: Config, robot_id: int, run: str, transport: Transport,
                 agent: RobotAgent, planner: LeaderPlanner) -> None:
        self.cfg = cfg
        self.id = robot_id
        self.keys = Keys(run)
        self.t = transport
        self.codec = Codec()
        self.agent = agent
        self.planner = planner
        self.gone: set[int] = set()  # robots whose token vanished
        self.alive: set[int] = set()
        self.sim_seen = False
        self.sim_alive = False
        self.sim_lost_at: float | None = None
        self.steps: dict[int, StepState] = {}
        self.pending: dict[int, list[Any]] = defaultdict(list)  # chain msgs before their obs
        self.prev_obs: Observation | None = None
        self.memory = _human_memory(cfg)
        self.committed: Velocity | None = None
        self.current: StepState | None = None
        self.stop = asyncio.Event()
        self.exit_code = 0  # 1: the simulator never appeared
        self.result: ResultMsg | None = None
        self.episode: int | None = None  # from our first observation
        self.stats: dict[str, int] = defaultdict(int)
        self.calls_cut = 0  # this robot's LLM calls in a row cut at their budget
        # Numbers this robot's details (unique over the process: a step may see two
        # proposals of one round, when a new leader re-opened the rounds).
        self._detail_seq = itertools.count()

    # --- wiring -------------------------------------------------------------------------------

    def start(self) -> None:
        k = self.keys
        self.t.subscribe(k.obs(self.id), self._on_obs)
        self.t.subscribe(k.chain_in(self.id), self._on_chain)
        # Not our own: leading, we would wake for each re-query and decision we put.
        self.t.subscribe(k.chain_all_in, self._on_chain_all, remote_only=True)
        self.t.subscribe(k.results, self._on_result)
        self.t.watch_liveliness(k.alive_all, self._on_alive)
        # Declared last: the simulator waits for this token, so our subscriptions must exist.
        self.t.declare_token(k.alive("robot", self.id))

    def _on_alive(self, key: str, alive: bool) -> None:
        who = self.keys.alive_from_key(key)
        if who is None:
            return
        role, ident = who
        if role == "sim":
            self.sim_alive = alive
            self.sim_seen = self.sim_seen or alive
            self.sim_lost_at = None if alive else time.monotonic()
            if not alive:
                asyncio.get_running_loop().call_later(
                    self.cfg.runtime.sim_wait_s, self._sim_gone_check, self.sim_lost_at)
            return
        if role != "robot" or not ident.isdigit():
            return
        rid = int(ident)
        if alive:
            self.alive.add(rid)
            self.gone.discard(rid)
        else:
            self.alive.discard(rid)
            self.gone.add(rid)
            self._membership_changed()

    def _on_result(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, (ResultMsg,))
        if msg is None:
            return
        # Only the result of our own episode ends this robot (known from our observations;
        # before the first one no result is ours, and the sim-gone wait bounds the robot).
        if key != self.keys.result(msg.episode) or msg.episode != self.episode:
            self.codec.drop("episode")
            return
        self.result = msg
        if msg.last:
            self.stop.set()
        else:
            self._new_episode()  # a batch: the sim's next episode follows

    def _ep(self) -> int:
        return -1 if self.episode is None else self.episode

    def _new_episode(self) -> None:
        """Forget everything of the episode that ended (a batch runs many in one process)."""
        for st in list(self.steps.values()):
            self._end_step(st)
        self.steps.clear()
        self.pending.clear()
        self.current = None
        self.prev_obs = None
        self.memory = _human_memory(self.cfg)
        self.committed = None
        self.episode = None  # the next observation names the next episode
        self.agent = self.agent.fresh()

    # --- observations -------------------------------------------------------------------------

    def _on_obs(self, key: str, payload: bytes) -> None:
        msg: ObsMsg | None = self.codec.decode(payload, (ObsMsg,))
        if msg is None:
            return
        if msg.obs.me.id != self.id:
            self.codec.drop("sender")
            return
        if self.episode is not None and msg.episode != self.episode:
            if msg.step != 0 or (self.current is not None and not self.current.decided):
                self.codec.drop("episode")
                return
            self._new_episode()  # the next episode began while its result never reached us
        if msg.step in self.steps:
            self._on_obs_again(self.steps[msg.step], msg)
            return
        if self.current is not None and msg.step < self.current.step:
            self.codec.drop("stale")  # an old observation must not end the step in flight
            return
        self.episode = msg.episode
        cur = self.current
        if cur is not None and not cur.decided and self.cfg.runtime.mode == "realtime":
            # Real time: keep working on the step in flight; the sim uses our latest command.
            self.stats["skipped_obs"] += 1
            return
        if cur is not None:
            self._end_step(cur)
        if self.memory is not None:
            msg = msgspec.structs.replace(msg, obs=self.memory.update(msg.obs))
        prev = self.prev_obs
        self.prev_obs = msg.obs
        st = StepState(msg, prev)
        if msg.repeat:
            self.stats["obs_first_lost"] += 1  # this step starts late, with the budget left
        self.steps[st.step] = st
        self.current = st
        for old in [s for s in self.steps if s < st.step - 2]:
            del self.steps[old]
        for old in [s for s in self.pending if s < st.step]:
            del self.pending[old]
        if not msg.decide:
            # Between decisions a robot holds its committed command (no chain traffic); the
            # simulator says which steps are decisions, so that the team's steps agree. One
            # without a command yet (restarted within the episode: runtime.rejoin) runs its
            # fallback until the team's next decision rather than deciding alone, out of step.
            self._execute(st, self.committed, "hold", leader=-1, hops=())
            return
        st.chain = self._chain(st)
        st.timers.append(asyncio.get_running_loop().call_at(
            _loop_time(st.deadline), self._step_timeout, st))
        r0 = self._round(st, 0, requested=True)
        self._spawn(st, self._propose(st, r0, None))
        if st.chain and st.chain[0] == self.id:
            self._become_leader(st)
        for m in self.pending.pop(st.step, []):
            self._dispatch(st, m)

    def _on_obs_again(self, st: StepState, msg: ObsMsg) -> None:
        """The simulator lacks our command of ``st`` and sent its observation again: send the
        command again (it was lost), recall the decision (the others have commanded, so ours
        was lost), or go on working (the command comes when decided)."""
        if msg.repeat == 0:
            if st.obs_repeat == 0:
                self.codec.drop("duplicate")  # nobody sends a first observation twice
            else:
                self.stats["obs_first_after_repeat"] += 1  # the first was late, not lost
            return
        self.stats["obs_repeats"] += 1
        if st.cmd is not None:
            self.stats["cmd_resent"] += 1
            self.t.publish(self.keys.cmd(self.id), self.codec.encode(
                msgspec.structs.replace(st.cmd, repeat=msg.repeat)))
        elif st.leading or not st.chain or st.chain[0] == self.id:
            return  # the leader decides in time or not at all: nothing of ours to recover
        elif msg.team_commanded:
            # Others have commanded: the decision is out and ours was lost. Ask the leader
            # instead of waiting out the deadline (one that has not decided, say a new
            # leader, ignores it).
            self._recall(st)
        else:
            self._on_idle_repeat(st, msg.repeat)

    def _on_idle_repeat(self, st: StepState, repeat: int) -> None:
        """Nobody has commanded yet. Mostly the LLMs are slow; but if our bundle or the
        leader's re-query was lost, the round would wait for its deadline. So once this robot
        has nothing left to wait for below it, it sends its bundle again (its parent takes a
        copy it already has as redundant) and asks the leader for a re-query it may have
        missed."""
        rs = st.latest_round()
        if rs is None:
            return
        if rs.forwarded_to is not None:
            self._resend_bundle(st, rs, repeat)
        elif not (rs.index > 0 and rs.leader == -1):
            return  # our own proposal or our child's bundle is still to come
        # (else: a re-query round known only from our child's bundle: its re-query was lost)
        self._recall(st)

    def _recall(self, st: StepState) -> None:
        self.stats["recalls_sent"] += 1
        # A round opened only by our child's bundle (leader -1) is one whose re-query we lack.
        heard = max((i for i, r in st.rounds.items() if i == 0 or r.leader != -1), default=0)
        self._send(st.chain[0], RecallMsg(episode=self._ep(), step=st.step, sender=self.id,
                                          round=heard))

    def _resend_bundle(self, st: StepState, rs: RoundState, repeat: int) -> None:
        par = chainlib.parent(st.chain, self.id, direct=self.direct_uplink)
        if par is None or (not rs.entries and self.direct_uplink):
            return  # (an empty bundle up the chain tells the parent not to wait for us)
        # Every entry we hold, with the hops as first sent: no new hop, so that the trace
        # and the step's anatomy keep the bundles' first sending.
        self.stats["bundles_resent"] += 1
        self._send(par, self._bundle(st, rs, [e for _, e in sorted(rs.entries.items())],
                                     repeat=repeat))

    def _bundle(self, st: StepState, rs: RoundState, entries: list[Entry],
                repeat: int = 0) -> BundleMsg:
        return BundleMsg(episode=self._ep(), step=st.step, round=rs.index, sender=self.id,
                         entries=tuple(entries), hops=tuple(rs.hops), repeat=repeat)

    def _chain(self, st: StepState) -> list[int]:
        if self.id not in st.team:
            # The simulator left us out of the roster (real time: unheard for longer than a
            # decision may take, as after a freeze), so the team does not wait for us: decide
            # alone until it hears us again, rather than send bundles nobody expects.
            st.team[self.id] = (st.obs.me.px, st.obs.me.py)
            return [self.id]
        members = [r for r in st.team if r not in self.gone]
        return chainlib.chain_order(st.team, members)

    def _round(self, st: StepState, index: int, *, requested: bool) -> RoundState:
        rs = st.rounds.get(index)
        if rs is None:
            rnd = Deadline.after(self.cfg.runtime.round_deadline_s)
            rnd = Deadline(min(rnd.at, st.deadline.at))
            rs = RoundState(index, requested, rnd)
            st.rounds[index] = rs
            self._set_hop_deadline(st, rs)
        elif requested and not rs.requested:
            rs.requested, rs.own_done = True, False
        return rs

    def _set_hop_deadline(self, st: StepState, rs: RoundState) -> None:
        # Each hop stops waiting one margin before its parent does. The leader's own proposal
        # has the leader's collect for its parent, so it is one hop away too: at depth 0 its
        # LLM call timed out in the very moment the collect did, and on a busy machine the
        # collect sometimes won and the leader missed its own entry
        # (tests/faults/test_llm_faults.py, "slow": 2 runs in 10).
        d = max(1, chainlib.depth(st.chain, self.id, direct=self.direct_uplink))
        hop, commit = chainlib.margins(st.budget_s, len(st.chain),
                                       fanout=self.cfg.runtime.downlink == "fanout")
        rs.hop_deadline = Deadline(min(rs.deadline.at, st.deadline.at - commit) - hop * d)
        st.timers.append(asyncio.get_running_loop().call_at(
            _loop_time(rs.hop_deadline), self._pump, st, rs))

    # --- proposals and the up pass ------------------------------------------------------------

    async def _propose(self, st: StepState, rs: RoundState, feedback: Any | None) -> None:
        try:
            entry = await self.agent.propose(st.obs, st.prev, rs.index, feedback, rs.hop_deadline)
        except Exception as exc:  # a bug in one proposal must not stop the chain
            log.error("propose_failed", robot=self.id, step=st.step, error=repr(exc))
            self.stats["propose_errors"] += 1
            entry = Entry(robot=self.id, round=rs.index, obs=st.obs if rs.index == 0 else None,
                          meta={"error": repr(exc)[:200]})
        self._note_cut_call(st, entry.meta.get("actor") or {})
        # The chain carries the light entry; the prompt and answer go once, to the sim.
        seq = next(self._detail_seq)
        central = self.cfg.method == "centralized"  # its leader prompts with T_i and obs
        light, detail = split_entry(entry, keep_text=central, seq=seq, trim_obs=not central)
        rs.entries[self.id] = light
        rs.own_done = True
        self._pump(st, rs)
        if detail is not None:
            st.details.append(EntryDetail(round=rs.index, seq=seq, detail=detail))
            if st.decided:  # a proposal that finished after the command left
                self._flush_details(st)

    def _note_cut_call(self, st: StepState, actor: dict[str, Any]) -> None:
        """Warn, with what to change, once the LLM has missed its budget CUT_CALLS_WARN times
        in a row (again after it has answered in time once); ``actor``: the call's trace."""
        if actor.get("error_kind") == "timeout":
            self.calls_cut += 1
            if self.calls_cut == CUT_CALLS_WARN:
                log.warning("llm_calls_cut", robot=self.id, calls=self.calls_cut,
                            budget_s=round(st.budget_s, 3), advice=cut_call_advice(self.cfg))
        elif actor and not actor.get("fallback_used"):
            self.calls_cut = 0

    def _take_details(self, st: StepState) -> tuple[EntryDetail, ...]:
        """The step's details not sent yet, counted as sent: the caller sends them now."""
        out = tuple(st.details)
        st.details.clear()
        self.stats["details_sent"] += len(out)
        return out

    def _flush_details(self, st: StepState) -> None:
        for d in self._take_details(st):
            self.t.publish(self.keys.detail(self.id), self.codec.encode(DetailMsg(
                episode=self._ep(), step=st.step, round=d.round, robot=self.id, seq=d.seq,
                detail=d.detail)))

    def _pump(self, st: StepState, rs: RoundState) -> None:
        """Forward what this robot holds for round ``rs`` to its parent, when it is time."""
        if st.decided and not st.leading:
            return
        if st.leading:
            st.changed.set()
            return
        par = chainlib.parent(st.chain, self.id, direct=self.direct_uplink)
        if par is None:
            return
        if rs.forwarded_to is not None and par != rs.forwarded_to:
            rs.forwarded_to, rs.sent = None, set()  # the parent changed: re-send everything
        if rs.forwarded_to is None:
            kid = chainlib.child(st.chain, self.id, direct=self.direct_uplink)
            ready = rs.own_done and (kid is None or kid in rs.senders)
            if not ready and not rs.hop_deadline.expired():
                return
            if not rs.entries and (not ready or self.direct_uplink):
                return  # (direct: nobody waits for an empty bundle from a robot not asked)
        new = [e for r, e in sorted(rs.entries.items()) if r not in rs.sent]
        if not new and rs.forwarded_to is not None:
            return
        hop = Hop("bundle", rs.index, self.id, par, time.time())
        rs.add_hops([hop])
        self._send(par, self._bundle(st, rs, new))
        rs.forwarded_to = par
        rs.sent.update(e.robot for e in new)

    # --- chain messages -----------------------------------------------------------------------

    def _on_chain_all(self, key: str, payload: bytes) -> None:
        """A re-query or decision the leader put once for every robot (fanout)."""
        msg = self.codec.decode(payload, (RequeryMsg, DecisionMsg))
        if msg is None or not self._this_episode(msg):
            return
        if msg.sender == self.id or msg.sender < 0 or \
                self.keys.chain_all_sender(key) != msg.sender:
            self.codec.drop("sender")
            return
        if self.id not in msg.chain:
            return  # not addressed to us: a per-robot copy would not have been sent here
        # Recorded with our id as its destination, as a copy of our own would have been.
        hops = tuple(msgspec.structs.replace(h, dst=self.id) if h.dst == BROADCAST else h
                     for h in msg.hops)
        self._on_chain_msg(msgspec.structs.replace(msg, hops=hops))

    def _on_chain(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, (BundleMsg, RequeryMsg, DecisionMsg, RecallMsg))
        if msg is None or not self._this_episode(msg):
            return
        if msg.sender == self.id or msg.sender < 0 or \
                self.keys.chain_sender(key, self.id) != msg.sender:
            self.codec.drop("sender")  # robot 1 may not speak for robot 2
            return
        if isinstance(msg, RequeryMsg) and msg.fanout:
            self.stats["requeries_recalled"] += 1  # on our own key: the answer to a recall
        self._on_chain_msg(msg)

    def _this_episode(self, msg: Any) -> bool:
        if self.episode is not None and msg.episode != self.episode:
            self.codec.drop("episode")
            return False
        return True

    def _on_chain_msg(self, msg: Any) -> None:
        st = self.steps.get(msg.step)
        if st is None and isinstance(msg, RecallMsg):
            self.codec.drop("stale")  # we never had the step: nothing to send again
            return
        if st is None:
            base = -1 if self.current is None else self.current.step
            if msg.step > base + 2 or len(self.pending[msg.step]) >= PENDING_MAX:
                self.codec.drop("future")  # bounded: no step runs that far ahead of ours
            elif msg.step > base:
                self.pending[msg.step].append(msg)  # our observation is still on its way
            else:
                self.codec.drop("stale")
            return
        self._dispatch(st, msg)

    def _dispatch(self, st: StepState, msg: Any) -> None:
        if msg.sender not in st.team:
            self.codec.drop("sender")
            return
        if isinstance(msg, BundleMsg):
            self._on_bundle(st, msg)
        elif isinstance(msg, RequeryMsg):
            self._on_requery(st, msg)
        elif isinstance(msg, DecisionMsg):
            self._on_decision(st, msg)
        elif isinstance(msg, RecallMsg):
            self._on_recall(st, msg)

    def _on_recall(self, st: StepState, msg: RecallMsg) -> None:
        """Send the robot what it may have lost of ours: the decision, or while we are still
        deciding, the re-query of the round in flight, if it is later than the robot's."""
        if st.decision is not None and msg.sender in st.decision.chain:
            self.stats["decisions_resent"] += 1
            hop = Hop("decision", 0, self.id, msg.sender, time.time())
            self._send(msg.sender, msgspec.structs.replace(st.decision, hops=(hop,)))
            return
        rs = st.latest_round() if st.leading and st.decision is None else None
        req = None if rs is None else rs.requery
        if req is None or msg.sender not in req.chain or rs.index <= msg.round:
            # Nothing they lack: no decision or re-query of ours yet, or they have it.
            self.stats["recalls_unanswered"] += 1
            return
        self.stats["requeries_resent"] += 1
        hop = Hop("requery", rs.index, self.id, msg.sender, time.time())
        self._send(msg.sender, msgspec.structs.replace(req, hops=(hop,), fanout=True))

    def _on_bundle(self, st: StepState, msg: BundleMsg) -> None:
        # A re-query round we have not heard of: our child's bundle overtook our copy of the
        # re-query (fanout). Until the copy says, we may have to propose ourselves, so hold
        # the child's entries (up to the hop deadline) instead of forwarding them at once.
        unheard = msg.round > 0 and msg.round not in st.rounds and not st.leading
        rs = self._round(st, msg.round, requested=unheard)
        if msg.sender in rs.senders and all(
                rs.entries.get(e.robot) == e for e in msg.entries):
            self.stats["bundles_redundant"] += 1  # a re-send of one that came (idle repeat)
            return
        if msg.repeat:
            self.stats["bundles_recovered"] += 1  # the first copy was lost (or late)
        rs.senders.add(msg.sender)
        for e in msg.entries:
            if e.round != msg.round or e.robot not in st.team:
                self.codec.drop("entry")
                continue
            old = rs.entries.get(e.robot)
            if old is None or (old.action is None and e.action is not None):
                rs.entries[e.robot] = e
        rs.add_hops(msg.hops)
        self._pump(st, rs)

    def _on_requery(self, st: StepState, msg: RequeryMsg) -> None:
        if st.decided or st.leading:
            return  # (leading: an old leader's re-query that crossed our take-over)
        leader = msg.chain[0] if msg.chain else msg.sender
        old = st.rounds.get(msg.round)
        if old is not None:
            if old.leader == leader:
                self.stats["requeries_redundant"] += 1  # a recalled copy of one that came
                return
            if old.leader == -1:
                # Opened by our child's bundle, which overtook this re-query (fanout): keep
                # what the child sent and join the round, as asked or not.
                old.leader = leader
                if self.id not in msg.requested:
                    old.requested, old.own_done = False, True
                self.stats["bundle_before_requery"] += 1
            elif old.leader != leader:
                del st.rounds[msg.round]  # a new leader restarted the rounds after a death
        hop_in = list(msg.hops)
        nxt = None if msg.fanout else self._next_down(msg.chain)
        if nxt is not None:  # forward first: the robots below start their calls sooner
            hops = (*hop_in, Hop("requery", msg.round, self.id, nxt, time.time()))
            self._send(nxt, msgspec.structs.replace(msg, sender=self.id, hops=hops))
        asked = self.id in msg.requested
        rs = self._round(st, msg.round, requested=asked)
        rs.leader = leader
        rs.add_hops(hop_in)
        if asked:
            mine = msg.feedback.get(self.id)
            fb = None if mine is None else feedback_from_wire(mine)
            self._spawn(st, self._propose(st, rs, fb))
        else:
            self._pump(st, rs)

    def _on_decision(self, st: StepState, msg: DecisionMsg) -> None:
        if st.decided:
            return
        if st.leading and (msg.leader > self.id or self.id not in msg.chain):
            return  # (not in its chain: the team's decision, while we decide alone)
        nxt = None if msg.fanout else self._next_down(msg.chain)
        hops = tuple(msg.hops)
        if nxt is not None:
            hops_out = (*hops, Hop("decision", 0, self.id, nxt, time.time()))
            self._send(nxt, msgspec.structs.replace(msg, sender=self.id, hops=hops_out))
        self._execute(st, msg.actions.get(self.id), "decision", leader=msg.leader, hops=hops)

    def _next_down(self, chain: tuple[int, ...] | list[int]) -> int | None:
        return chainlib.next_live_down(chain, self.id, self.gone)

    @property
    def direct_uplink(self) -> bool:
        """Does this robot send its entries straight to the leader (``runtime.uplink``)?"""
        return self.cfg.runtime.uplink == "direct"

    @property
    def fanout(self) -> bool:
        """Does this robot, leading, send re-queries and decisions to everyone at once?"""
        return self.cfg.runtime.downlink == "fanout"

    def down_targets(self, chain: tuple[int, ...] | list[int]) -> list[int]:
        """Who this robot (leading) sends a re-query or decision to: every other live robot
        of the chain (``runtime.downlink = "fanout"``), or only the next one ("chain").

        Fanout reaches them all with one put (:meth:`send_down`), and the router delivers
        its copies in its own order: a child's bundle can then reach its parent before the
        parent's own copy; ``_on_bundle`` and ``_on_requery`` handle it."""
        return chainlib.down_targets(chain, self.id, self.gone, fanout=self.fanout)

    def _send(self, robot: int, msg: Any) -> None:
        self.t.publish(self.keys.chain(robot, self.id), self.codec.encode(msg))
        self.stats["chain_sent"] += 1

    def send_down(self, chain: tuple[int, ...] | list[int], what: str, index: int,
                  build: Callable[[Hop], Any]) -> list[Hop]:
        """Send a re-query or decision (``build(hop)``) down (``runtime.downlink``), and
        return the hops to record, one per robot it is for.

        Fanout puts it once on the broadcast key instead of N-1 encodes and puts on the
        leader, in the moment the whole team waits for it; each robot of ``chain`` takes it
        as its own copy."""
        targets = self.down_targets(chain)
        if not targets:
            return []
        now = time.time()
        if not self.fanout:
            hop = Hop(what, index, self.id, targets[0], now)
            self._send(targets[0], build(hop))
            return [hop]
        msg = build(Hop(what, index, self.id, BROADCAST, now))
        self.t.publish(self.keys.chain_all(self.id), self.codec.encode(msg))
        self.stats["chain_sent"] += 1
        return [Hop(what, index, self.id, dst, now) for dst in targets]

    # --- membership ---------------------------------------------------------------------------

    def _membership_changed(self) -> None:
        st = self.current
        if st is None or st.decided:
            return
        new = self._chain(st)
        if new == st.chain:
            return
        st.chain = new
        if new and new[0] == self.id and not st.leading:
            self._become_leader(st)
        for rs in list(st.rounds.values()):
            self._pump(st, rs)
        st.changed.set()

    # --- the leader ---------------------------------------------------------------------------

    def _become_leader(self, st: StepState) -> None:
        st.leading = True
        st.leaders.append(self.id)
        self._spawn(st, self._lead(st))

    async def _lead(self, st: StepState) -> None:
        from samalm.runtime.leader import lead_step

        try:
            actions, trace = await lead_step(self, st)
        except Exception as exc:
            log.error("lead_failed", robot=self.id, step=st.step, error=repr(exc))
            self.stats["lead_errors"] += 1
            actions, trace = {}, {"error": repr(exc)[:300]}
        if st.decided:
            return
        self.decide(st, actions, trace)

    def decide(self, st: StepState, actions: dict[int, Velocity], trace: dict[str, Any]) -> None:
        """Send the decision down (``runtime.downlink``), execute our own part, send the
        trace to the sim."""
        chain = tuple(st.chain)
        sent = self.send_down(chain, "decision", 0, lambda hop: DecisionMsg(
            episode=self._ep(), step=st.step, sender=self.id, leader=self.id, chain=chain,
            actions=actions, hops=(hop,), fanout=self.fanout))
        # Kept for a robot that recalls it; fanout: the robot takes it and forwards nothing.
        st.decision = DecisionMsg(episode=self._ep(), step=st.step, sender=self.id,
                                  leader=self.id, chain=chain, actions=actions, hops=(),
                                  fanout=True)
        self._execute(st, actions.get(self.id), "decision", leader=self.id, hops=())
        trace = {**trace, "decision_hop0": msgspec.to_builtins(sent)}
        self.t.publish(self.keys.trace(self.id), self.codec.encode(
            TraceMsg(episode=self._ep(), step=st.step, sender=self.id, trace=trace)))

    # --- commands -----------------------------------------------------------------------------

    def _step_timeout(self, st: StepState) -> None:
        if not st.decided:
            self.stats["no_decision"] += 1
            self._execute(st, None, "no_decision", leader=-1, hops=())

    def _execute(self, st: StepState, action: Velocity | None, source: str, *, leader: int,
                 hops: tuple[Hop, ...]) -> None:
        if st.decided:
            return
        if action is None:
            own = self.best_own(st)
            if own is not None:
                action, source = own, f"{source}:own_proposal"
            else:
                action = self.agent.fallback(st.obs)
                source = f"{source}:fallback:{self.cfg.runtime.fallback}"
        action, moved = self.agent.shielded(st.obs, action)
        if moved > 1e-9:
            source += "+shield"
        st.decided = True
        if not source.startswith("hold"):
            self.committed = action
        self.agent.last_command = action
        st.cmd = CmdMsg(episode=self._ep(), step=st.step, robot=self.id, action=action,
                        source=source, leader=leader, hops=hops, details=self._take_details(st))
        self.t.publish(self.keys.cmd(self.id), self.codec.encode(st.cmd))
        self._end_step(st, keep_tasks=True)

    def best_own(self, st: StepState) -> Velocity | None:
        """This robot's best-scored proposal of the step (None if it has none)."""
        best: Entry | None = None
        for rs in st.rounds.values():
            e = rs.entries.get(self.id)
            if e is None or e.action is None:
                continue
            if best is None or (e.score if e.score is not None else 100.0) > (
                    best.score if best.score is not None else 100.0):
                best = e
        return best.action if best is not None else None

    def _end_step(self, st: StepState, keep_tasks: bool = False) -> None:
        self._flush_details(st)  # a step left without a command still reports its prompts
        for h in st.timers:
            h.cancel()
        st.timers.clear()
        if not keep_tasks:
            for task in list(st.tasks):
                task.cancel()

    def _spawn(self, st: StepState, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        st.tasks.add(task)
        task.add_done_callback(st.tasks.discard)

    # --- lifetime -----------------------------------------------------------------------------

    async def run_until_done(self, startup_wait_s: float) -> int:
        """Serve until the episode result arrives, the sim is gone too long, or SIGTERM.

        Both sim checks are timers set when their wait begins, not a poll: a 10 Hz
        ``wait_for`` poll cost 4.6 ms of CPU per second per robot (each wake-up with cold
        caches), about 2 % of a 5-robot team's step at 100 ms per LLM call.
        """
        wait = max(startup_wait_s, self.cfg.runtime.sim_wait_s)
        asyncio.get_running_loop().call_later(wait, self._sim_never_seen_check)
        await self.stop.wait()
        return self.exit_code

    def _sim_never_seen_check(self) -> None:
        if not self.sim_seen and not self.stop.is_set():
            log.warning("sim_never_seen", robot=self.id)
            self.exit_code = 1
            self.stop.set()

    def _sim_gone_check(self, lost_at: float) -> None:
        # Only the loss that set this timer: a sim that came back (and maybe left again since,
        # with a timer of its own) does not end the robot.
        if self.sim_lost_at == lost_at and not self.sim_alive and not self.stop.is_set():
            log.warning("sim_gone", robot=self.id, waited_s=self.cfg.runtime.sim_wait_s)
            self.stop.set()

    async def shutdown(self) -> None:
        for st in list(self.steps.values()):
            self._end_step(st)
            tasks = list(st.tasks)
            for task in tasks:
                task.cancel()
            if tasks:
                await asyncio.gather(*tasks, return_exceptions=True)


def _loop_time(deadline: Deadline) -> float:
    # Deadline uses time.monotonic(); the default asyncio loop clock is the same clock.
    loop = asyncio.get_running_loop()
    return loop.time() + deadline.remaining()


def _human_memory(cfg: Config) -> Any:
    """Enhanced profile: humans seen in the last ``critic.human_memory_s`` stay in the model.

    With a 90 degree FOV a robot otherwise forgets a human the moment it turns away, and the
    critics pass actions that walk into that human (core tests: 19 -> 14 of 20 collisions).
    """
    horizon = cfg.critic.human_memory_s
    if cfg.method in ("orca", "goal"):
        return None  # the references act on the raw observation, as in the in-process sim
    if not isinstance(horizon, float | int) or horizon <= 0:
        return None
    from samalm.core.memory import HumanMemory

    return HumanMemory(float(horizon))
