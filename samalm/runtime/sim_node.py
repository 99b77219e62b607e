"""The simulator node, the ground truth of an episode (``samalm sim`` runs one, see
:mod:`samalm.runtime.sim_role`).

Lock-step mode (evaluation; ``runtime.mode = "lockstep"``), per step:

1. publish each navigating robot's observation on ``sim/obs/<id>`` with the roster of
   navigating robots (the chain is computed from it);
2. wait until every navigating robot whose liveliness token is alive has sent its command
   for this step, or ``runtime.step_deadline_s`` (+ a small grace) passed; meanwhile a robot
   whose command is still missing ``runtime.resend_s`` after the step's first command came
   (or every ``max(resend_s, step_deadline_s / 10)`` while none has) gets its observation
   again (``ObsMsg.repeat``), and a robot that had commanded answers with its command
   again: a lost observation or command costs that long, not the whole deadline;
3. a late robot gets ``runtime.fallback`` (recorded as ``sim_fallback`` in the step's trace);
   a robot whose token vanished is marked failed (``env.mark_failed``) unless the token is
   back within ``--failed-after-s`` (1 s: a router restart drops every token for about
   0.5 s; when the simulator's own link was down too, 4 s more, one zenoh reconnect period,
   since a robot may retry the new router that much later); until then it is still waited
   for, and a command it never sent is left out, which the env records as
   ``missing_command``; with ``runtime.rejoin`` a failed robot whose token comes back
   navigates again from the next step (``env.mark_rejoined``);
4. step the env, publish ``sim/state``.

Real-time mode: the sim steps at a fixed wall-clock rate (``sim.dt * runtime.realtime_rate``
seconds per step) with the latest command of each robot (or its fallback when it has none,
or when the command is older than ``runtime.command_max_age_s``: :mod:`.command_age`). A
robot unheard for longer than a decision may take is left out of the roster in the
observations (``_note_silent``): the team's chain and the pacing stop waiting for it.

Each observation says whether the team decides that step (``ObsMsg.decide``, from
:mod:`samalm.runtime.pacing`): every ``runtime.decision_period``-th step, or, with
``"auto"`` in real time, the first tick after the team answered the decision in flight.

At the end it writes the episode record atomically (with the decision traces the leader sent
on ``sim/trace/<leader>``, the prompts and answers each robot sent with its command or on
``robot/<id>/detail`` merged back into them, and the commands as they arrived, including
the hops the decision took); :mod:`samalm.runtime.sim_batch` then publishes
``episode/<seed>/result``, and robots exit when they see it.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

from samalm.config import Config
from samalm.deadline import wait_event
from samalm.logs import get_logger
from samalm.runtime import detail_merge
from samalm.runtime.command_age import CommandAges, watchdog_fallback
from samalm.runtime.keys import Keys
from samalm.runtime.messages import (
    CmdMsg,
    Codec,
    DetailMsg,
    ObsMsg,
    StateMsg,
    TeamMember,
    TraceMsg,
)
from samalm.runtime.pacing import DecisionPacer, decision_budget_s
from samalm.runtime.transport import Transport
from samalm.sim.spill import DecisionSpill, write_spilled_record
from samalm.state import Observation, Velocity

__all__ = ["SimNode"]

log = get_logger("samalm.sim_role")  # the role's name, as before the node had a module

GRACE_S = 0.5  # the sim waits this much longer than the robots' own step deadline
# Zenoh clients retry a lost router 1, 2, 4, 4, ... s apart (connect.retry defaults), so after
# a router restart a robot can be back up to one period (4 s) after the simulator itself.
ZENOH_RETRY_MAX_S = 4.0
TRACE_WAIT_S = 0.5  # at the end, how long to wait for the last decision trace


class SimNode:
    """The simulator on an open :class:`Transport`: one episode at a time (:meth:`begin`)."""

    def __init__(self, cfg: Config, run: str, transport: Transport, seed: int, *,
                 failed_after_s: float = 1.0) -> None:
        from samalm.sim.env import CrowdEnv

        self.cfg = cfg
        # Fixed by the configuration: a real-time tick, and one decision's budget.
        self.period_s = cfg.sim.dt * cfg.runtime.realtime_rate
        self.budget_s = decision_budget_s(cfg)
        self.keys = Keys(run)
        self.t = transport
        self.seed = seed
        self.failed_after_s = failed_after_s
        self.link_down_at: float | None = None  # when this session last had no router
        self.codec = Codec()
        self.env = CrowdEnv(cfg.sim)
        self.obs: dict[int, Observation] = {}
        self.alive: set[int] = set()
        self.failed: set[int] = set()
        self.rejoining: set[int] = set()  # failed robots whose token is back (runtime.rejoin)
        # When each robot's token last went, so that a grace timer speaks only for its own
        # loss: a token that flapped (gone, back, gone) had an older timer fail the robot
        # earlier than failed_after_s after its second loss.
        self.lost_at: dict[int, float] = {}
        self.cmds: dict[int, CmdMsg] = {}  # this step's commands
        self.cmd_at: dict[int, float] = {}  # when each of them came (monotonic)
        self.step_obs: dict[int, ObsMsg] = {}  # this step's observations, for re-sending
        self.decide = True  # does this step start a decision (the pacer's word)
        self.resent: dict[int, int] = {}  # this step: observations re-sent, by robot
        self.resent_late = False  # this step: some went after the first command came
        # Over the process: re-sends and their echoes, which are no drops (logged at the end).
        self.repeats: Counter[str] = Counter()
        self.latest: dict[int, CmdMsg] = {}  # real time: the newest command of each robot
        # Real time: when each robot's newest command came, and when each recent step's
        # observations went out (monotonic), so the record can say how late each command was.
        self.latest_at: dict[int, float] = {}
        self.tick_at: dict[int, float] = {}
        # Real time: when each robot was last heard (a command, its first tick, its rejoin);
        # one silent for longer than a decision may take is left out of the roster.
        self.heard_at: dict[int, float] = {}
        self.silent: set[int] = set()
        self.ages = self._new_ages()  # real time: how old each robot's newest command is
        self.expired_streak: set[int] = set()  # robots whose command expired at the last tick
        self.expired_ticks = 0  # this episode: robot-ticks run on the watchdog's fallback
        self.last_action: dict[int, Velocity] = {}
        self.traces: dict[int, dict[str, Any]] = {}
        self.details: dict[int, dict[detail_merge.DetailKey, DetailMsg]] = {}  # by step
        self.step_info: dict[int, dict[str, Any]] = {}
        # The record entries of the steps whose traces and details can no longer come
        # (``_recent``), merged, encoded and out of memory: a long episode's simulator would
        # otherwise hold 35 MiB of decoded traces and prompts per 1 000 steps at 5 robots.
        self.spill = DecisionSpill()
        self.changed = asyncio.Event()
        self.detail_came = asyncio.Event()  # apart from `changed`: no command-wait wake-ups
        self.stop = asyncio.Event()
        self.step_times: list[float] = []
        self.pacer = self._new_pacer()

    def _new_pacer(self) -> DecisionPacer:
        return DecisionPacer(self.cfg.runtime.decision_period, self.budget_s, self._grace_s())

    def _new_ages(self) -> CommandAges:
        return CommandAges(self.cfg.runtime.command_max_age_s, self.period_s)

    def _grace_s(self) -> float:
        """How much longer than a decision's budget the simulator waits for its commands: in
        lock step (the budget is the step deadline) for the commands robots send at their own
        deadline; in real time (``"auto"``) for a robot that never answers (frozen, or cut off
        with its token still there), so at most a tick: the team's next decision waits on it,
        and ``runtime.command_max_age_s`` may be as short as the budget."""
        if self.cfg.runtime.mode == "realtime":
            return min(GRACE_S, self.period_s) + 0.05 * self.budget_s
        return GRACE_S + 0.05 * self.budget_s

    def begin(self, seed: int, spill_dir: Path | None = None) -> None:
        """Start episode ``seed`` (a batch runs several in one process, robots stay);
        ``spill_dir``: where its finished steps wait for the record (the record's folder;
        None: in memory)."""
        from samalm.sim.env import CrowdEnv

        self.seed = seed
        self.env = CrowdEnv(self.cfg.sim)
        self.obs = self.env.reset(seed)
        self.failed, self.rejoining = set(), set()
        self.cmds, self.latest, self.last_action = {}, {}, {}
        self.latest_at, self.tick_at, self.heard_at, self.silent = {}, {}, {}, set()
        self.ages, self.expired_streak, self.expired_ticks = self._new_ages(), set(), 0
        self.traces, self.step_info, self.details = {}, {}, {}
        self.spill.close()
        self.spill = DecisionSpill(spill_dir)
        self.step_times = []
        self.pacer = self._new_pacer()

    def start(self) -> None:
        k = self.keys
        self.t.subscribe(k.cmd_all, self._on_cmd)
        self.t.subscribe(k.trace_all, self._on_trace)
        self.t.subscribe(k.detail_all, self._on_detail)
        self.t.watch_liveliness(k.alive_robots, self._on_alive)
        self.t.declare_token(k.alive("sim", 0))
        self._watch_link()

    def _note_link(self) -> None:
        """Remember the last moment this session had no router (nobody's death is known)."""
        if not self.t.connected():
            self.link_down_at = time.monotonic()

    def request_stop(self) -> None:
        """SIGTERM/SIGINT: stop, and wake every wait. A wait for robots or commands sleeps on
        `changed`, which nothing sets once the robots are gone: a simulator stopped before its
        robots had joined slept out the whole --wait-robots-s (60 s)."""
        self.stop.set()
        self.changed.set()
        self.detail_came.set()

    def _watch_link(self) -> None:
        # Our own router link, 4 times a second. A router restart shorter than
        # --failed-after-s used to go unseen (the link was checked only then, and was up
        # again), so robots that reconnect up to one retry period after us were failed.
        self._note_link()
        if not self.stop.is_set():
            asyncio.get_running_loop().call_later(0.25, self._watch_link)

    # --- handlers ------------------------------------------------------------------------------

    def _on_alive(self, key: str, alive: bool) -> None:
        who = self.keys.alive_from_key(key)
        if who is None or who[0] != "robot" or not who[1].isdigit():
            return
        rid = int(who[1])
        if rid not in self.env.robot_types:
            return
        if alive:
            self.alive.add(rid)
            self.lost_at.pop(rid, None)
            if rid in self.failed and self.cfg.runtime.rejoin:
                self.rejoining.add(rid)  # from the next step on: this one's went out without it
        else:
            self.alive.discard(rid)
            self._note_link()  # the token may have gone with our own link, not the robot
            # Not waited for from now on; failed unless the token is back within the grace
            # (a router restart drops every token for ~0.5 s, a SIGKILL for good).
            lost = self.lost_at[rid] = time.monotonic()
            asyncio.get_running_loop().call_later(self.failed_after_s, self._confirm_lost,
                                                  rid, lost)
        self.changed.set()

    def _confirm_lost(self, rid: int, lost: float) -> None:
        # Stopping, the robots' tokens go with the rest of the run (a launcher stops every
        # process at once): no robot failed, and failing them all would end the env as done.
        if rid in self.alive or self.env.done or self.stop.is_set():
            return
        if self.lost_at.get(rid) != lost:
            return  # the token came back and went again since: that loss has its own timer
        self._note_link()
        now = time.monotonic()
        back_by = self.failed_after_s + ZENOH_RETRY_MAX_S
        if self.link_down_at is not None and now - self.link_down_at < back_by:
            asyncio.get_running_loop().call_later(0.25, self._confirm_lost, rid, lost)
            return
        if self.env.mark_failed(rid, "robot process vanished (liveliness token lost)"):
            self.failed.add(rid)
            log.warning("robot_failed", robot=rid, step=self.env.step_index)
        self.changed.set()

    def _apply_rejoins(self) -> None:
        """Before a step: every failed robot whose token came back navigates again."""
        for rid in sorted(self.rejoining):
            if rid in self.alive and self.env.mark_rejoined(rid):
                self.failed.discard(rid)
                # Its last command before it failed is not its command now.
                self.latest.pop(rid, None)
                self.latest_at.pop(rid, None)
                self.ages.answered.pop(rid, None)
                self.heard_at[rid] = time.monotonic()
                log.warning("robot_rejoined", robot=rid, step=self.env.step_index)
        self.rejoining.clear()

    def _on_cmd(self, key: str, payload: bytes) -> None:
        msg: CmdMsg | None = self.codec.decode(payload, (CmdMsg,))
        if msg is None:
            return
        if Keys.robot_from_key(key, self.keys.cmd_prefix, "/cmd") != msg.robot:
            self.codec.drop("sender")  # robot 1 may not speak for robot 2
            return
        if msg.robot not in self.env.robot_types:
            self.codec.drop("sender")
            return
        if msg.episode != self.seed:
            self.codec.drop("episode")  # a late command of an earlier episode of the batch
            return
        if msg.repeat > 0 and (msg.step != self.env.step_index or msg.robot in self.cmds
                               or self.cfg.runtime.mode == "realtime"):
            # The echo of a re-sent observation whose first command came after all (or a
            # step ago): expected, and its details came with that first command.
            self.repeats["cmd_echo_redundant"] += 1
            return
        if msg.repeat > 0:
            self.repeats["cmd_recovered"] += 1  # the first command was lost; this one counts
        for d in msg.details:
            self._accept_detail(DetailMsg(episode=msg.episode, step=msg.step, round=d.round,
                                          robot=msg.robot, seq=d.seq, detail=d.detail))
        if self.cfg.runtime.mode == "realtime":
            if msg.step > self.env.step_index:
                # Nobody has observed that step yet; kept as the newest, it would shadow every
                # real command until the episode caught up with it.
                self.codec.drop("future")
                return
            old = self.latest.get(msg.robot)
            self.heard_at[msg.robot] = time.monotonic()
            if old is None or msg.step > old.step:
                self.latest[msg.robot] = msg
                self.latest_at[msg.robot] = time.monotonic()
                self.ages.accepted(msg)
            elif msg.step == old.step:
                self.latest[msg.robot] = msg  # the same step again: keep when it first came
                self.ages.accepted(msg)
            return
        if msg.step != self.env.step_index:
            self.codec.drop("future" if msg.step > self.env.step_index else "stale")
            return
        if msg.robot not in self.cmds:
            self.cmds[msg.robot] = msg
            self.cmd_at[msg.robot] = time.monotonic()
        self.changed.set()

    def _on_trace(self, key: str, payload: bytes) -> None:
        msg: TraceMsg | None = self.codec.decode(payload, (TraceMsg,))
        if msg is None:
            return
        if msg.sender not in self.env.robot_types or self.keys.trace_sender(key) != msg.sender:
            self.codec.drop("sender")  # robot 1 may not send a trace as robot 2
            return
        if msg.episode != self.seed:
            self.codec.drop("episode")
            return
        if not self._recent(msg.step):
            self.codec.drop("stale")  # a trace of a step not run, or long finished
            return
        # A leader that took over mid-step may send a second trace: keep both leaders' views.
        if msg.step in self.traces:
            self.traces[msg.step].setdefault("other_traces", []).append(msg.trace)
        else:
            self.traces[msg.step] = dict(msg.trace)
        self.changed.set()

    def _recent(self, step: int) -> bool:
        """Is ``step`` one whose trace (or details) may still come?"""
        oldest = self.env.step_index - 1 - 2 * self.pacer.window(self.env.step_index)
        return oldest <= step <= self.env.step_index

    def _on_detail(self, key: str, payload: bytes) -> None:
        msg: DetailMsg | None = self.codec.decode(payload, (DetailMsg,))
        if msg is None:
            return
        if Keys.robot_from_key(key, self.keys.cmd_prefix, "/detail") != msg.robot \
                or msg.robot not in self.env.robot_types:
            self.codec.drop("sender")  # a robot sends only the details of its own proposals
            return
        if msg.episode != self.seed:
            self.codec.drop("episode")
            return
        self._accept_detail(msg)

    def _accept_detail(self, msg: DetailMsg) -> None:
        """A detail from its own robot (the key was checked) of this episode."""
        if not self._recent(msg.step):
            self.codec.drop("stale")
            return
        if msg.round < 0 or not detail_merge.valid_detail(msg.detail):
            self.codec.drop("malformed")  # it may not overwrite anything but prompt/answer
            return
        got = self.details.setdefault(msg.step, {})
        key3 = (msg.robot, msg.round, msg.seq)
        if key3 in got:
            self.codec.drop("duplicate")
            return
        if len(got) >= self._details_per_step():
            self.codec.drop("flood")  # more than every robot proposing in every round
            return
        got[key3] = msg
        self.detail_came.set()

    def _details_per_step(self) -> int:
        # Every robot proposes at most once per round; +2 leaves room for a round re-opened
        # by a new leader after a death.
        return len(self.env.robot_types) * (self.cfg.critic.round_limit + 2)

    # --- the episode ---------------------------------------------------------------------------

    async def wait_for_robots(self, timeout_s: float) -> None:
        """Bounded wait for every robot's token; robots that never came are marked failed."""
        end = time.monotonic() + timeout_s
        want = set(self.env.robot_types)
        while not want <= self.alive and time.monotonic() < end and not self.stop.is_set():
            self.changed.clear()
            if not await wait_event(self.changed, end - time.monotonic()):
                break
        if self.stop.is_set():
            # Stopped while it waited: the episode is aborted, and its record must not say
            # that the robots never came (they were marked so, and the record "completed").
            return
        for rid in sorted(want - self.alive):
            if self.env.mark_failed(rid, f"robot never joined within {timeout_s:g} s"):
                self.failed.add(rid)

    def _publish_obs(self) -> None:
        agents = self.env.agents
        now = time.monotonic()
        self._note_silent(now)
        team = tuple(TeamMember(r, self.obs[r].me.px, self.obs[r].me.py) for r in agents
                     if r not in self.silent)
        step = self.env.step_index
        self.decide = self.pacer.decides(step, now, self._answered)
        self.step_obs = {r: ObsMsg(episode=self.seed, step=step, obs=self.obs[r], team=team,
                                   step_deadline_s=self.budget_s, decide=self.decide)
                         for r in agents}
        for r, msg in self.step_obs.items():
            self.t.publish(self.keys.obs(r), self.codec.encode(msg))

    def _answered(self, step: int) -> bool:
        """Real time: has every robot that can still answer commanded ``step`` or later? (A
        robot whose token is gone cannot; one that missed the step's observation holds and
        commands a later one.)"""
        return all((c := self.latest.get(r)) is not None and c.step >= step
                   for r in self.env.agents if r in self.alive and r not in self.silent)

    def _silent_after_s(self) -> float:
        """Real time: how long a robot may be unheard before the team stops waiting for it:
        longer than any decision can keep a live robot quiet (its budget, the grace and the
        tick in which its command may still come)."""
        return self.budget_s + self._grace_s() + self.period_s

    def _note_silent(self, now: float) -> None:
        """Real time: which navigating robots, alive by their tokens, have been unheard for
        longer than a decision may take (a frozen process, a one-way cut). They still get
        their observations, but the roster in them leaves them out, so the team's chain and
        the pacer stop waiting for them (such a robot decides alone) until they are heard."""
        if self.cfg.runtime.mode != "realtime":
            return
        limit = self._silent_after_s()
        listening = [r for r in self.env.agents if r in self.alive]
        now_silent = {r for r in listening if now - self.heard_at.setdefault(r, now) > limit}
        for r in sorted(now_silent - self.silent):
            log.warning("robot_silent", robot=r, step=self.env.step_index,
                        unheard_s=round(now - self.heard_at[r], 3))
        for r in sorted((self.silent - now_silent) & set(listening)):
            log.info("robot_heard_again", robot=r, step=self.env.step_index)
        self.silent = now_silent

    def _resend_obs(self, robots: list[int], elapsed_s: float, *, late: bool) -> None:
        """Send this step's observation again to ``robots``, with the budget left of it
        (``late``: after the step's first command came)."""
        for r in robots:  # navigating robots: every one of them had an observation
            msg = self.step_obs[r]
            n = self.resent.get(r, 0) + 1
            self.resent[r] = n
            self.repeats["obs_resent" if late else "obs_resent_idle"] += 1
            left = max(0.0, msg.step_deadline_s - elapsed_s)
            self.t.publish(self.keys.obs(r), self.codec.encode(msgspec.structs.replace(
                msg, repeat=n, step_deadline_s=left, team_commanded=late)))

    def _fallback(self, rid: int, kind: str | None = None) -> Velocity:
        from samalm.llm.fallback import fallback_velocity

        return fallback_velocity(kind or self.cfg.runtime.fallback, self.obs[rid],
                                 self.last_action.get(rid))

    async def _wait_commands(self, t0: float, deadline_at: float) -> list[int]:
        """Wait for every navigating robot's command, re-sending observations to the robots
        still without one (``runtime.resend_s``); the robots still without one at the end."""
        rt = self.cfg.runtime
        # Until some command came, slow LLMs and a lost message look alike: re-send rarely
        # (a robot still deciding ignores it; one whose observation was lost starts the
        # step, in time for the leader's collect, which waits for it up to the round deadline).
        idle_period = max(rt.resend_s, rt.step_deadline_s / 10)
        last_resend = t0
        while not self.stop.is_set():
            # Every navigating robot is waited for, also one whose token is gone but not yet
            # for --failed-after-s: else a router outage would race the episode to its end.
            waiting = [r for r in self.env.agents if r not in self.cmds]
            now = time.monotonic()
            remaining = deadline_at - now
            if not waiting or remaining <= 0:
                break
            wake_in = remaining
            if rt.resend_s > 0:
                if self.cmd_at:
                    due = max(last_resend, min(self.cmd_at.values())) + rt.resend_s
                else:
                    due = last_resend + idle_period
                if now >= due:
                    # Not to a robot whose token is gone: it cannot hear it, and is failed or
                    # back (with a fresh re-send) within --failed-after-s.
                    targets = [r for r in waiting if r in self.alive]
                    late = bool(self.cmd_at)  # then a robot lags its team: worth a warning
                    self.resent_late = self.resent_late or late
                    self._resend_obs(targets, now - t0, late=late)
                    last_resend = now
                    continue  # the next re-send is due from now
                wake_in = min(remaining, due - now)
            self.changed.clear()
            await wait_event(self.changed, wake_in)
        return [r for r in self.env.agents if r not in self.cmds]

    def _actions(self, cmds: dict[int, CmdMsg]) -> tuple[dict[int, Velocity], dict[str, Any]]:
        actions: dict[int, Velocity] = {}
        info: dict[str, Any] = {"commands": {}, "sim_fallback": [], "missing": []}
        step = self.env.step_index
        expired: dict[str, Any] = {}
        for r in self.env.agents:
            c = cmds.get(r)
            if c is not None and self.ages.expired(c, step):
                # Too old to steer by (a stalled LLM): the fallback on this tick's observation.
                actions[r] = self._fallback(r, watchdog_fallback(self.cfg.runtime.fallback))
                expired[str(r)] = {"step": c.step, "source": c.source,
                                   "age": self.ages.age(c, step)}
            elif c is not None:
                actions[r] = c.action
                info["commands"][str(r)] = {
                    "action": [c.action.vx, c.action.vy], "source": c.source, "step": c.step,
                    "leader": c.leader, "hops": msgspec.to_builtins(c.hops)}
            elif r in self.alive:
                actions[r] = self._fallback(r)
                info["sim_fallback"].append(r)
            else:
                info["missing"].append(r)  # the env records missing_command
        if expired or self.expired_streak:
            self._note_expired(step, expired)
            if expired:
                info["sim_expired"] = expired
        return actions, info

    def _note_expired(self, step: int, expired: dict[str, Any]) -> None:
        """Say once per streak that a robot's command expired, and when it steers again."""
        now = {int(r) for r in expired}
        self.expired_ticks += len(now)
        for r in sorted(now - self.expired_streak):
            log.warning("command_expired", step=step, robot=r, age_ticks=expired[str(r)]["age"],
                        max_age_s=self.cfg.runtime.command_max_age_s,
                        fallback=watchdog_fallback(self.cfg.runtime.fallback))
        for r in sorted((self.expired_streak - now) & set(self.env.agents)):
            log.info("command_fresh_again", step=step, robot=r)  # (not one that left)
        self.expired_streak = now

    async def run_lockstep(self) -> None:
        grace = self._grace_s()
        while not self.env.done and not self.stop.is_set():
            self._apply_rejoins()
            step = self.env.step_index
            self.cmds, self.cmd_at, self.resent, self.resent_late = {}, {}, {}, False
            wall0, t0 = time.time(), time.monotonic()
            self._publish_obs()
            late = await self._wait_commands(t0, t0 + self.cfg.runtime.step_deadline_s + grace)
            if self.stop.is_set() or self.env.done:  # done: every robot failed meanwhile
                break
            t_wait = time.monotonic() - t0
            if late:
                # Said in the log, not only in the record: a command that never came costs the
                # whole step deadline, and the logs are where a stalled run is looked at first.
                log.warning("commands_missing", step=step, robots=late, waited_s=round(t_wait, 3),
                            alive=sorted(r for r in late if r in self.alive))
            # published_wall and cmd_s time the step's parts against the robots' own wall
            # clocks in the trace (samalm.benchmarks.anatomy).
            timing: dict[str, Any] = {
                "wait_s": round(t_wait, 5), "published_wall": wall0,
                "cmd_s": {str(r): round(t - t0, 5) for r, t in sorted(self.cmd_at.items())}}
            if self.resent:
                timing["obs_resent"] = {str(r): n for r, n in sorted(self.resent.items())}
                # At info when all went before any command came: mostly a slow LLM, no loss.
                emit = log.warning if self.resent_late else log.info
                emit("observation_resent", step=step, robots=timing["obs_resent"],
                     recovered=sorted(r for r in self.resent if r in self.cmds))
            self._step(step, self.cmds, timing)

    async def run_realtime(self) -> None:
        period = self.period_s
        next_tick = time.monotonic()
        while not self.env.done and not self.stop.is_set():
            self._apply_rejoins()
            step = self.env.step_index
            wall0, t0 = time.time(), time.monotonic()
            self.tick_at[step] = t0
            self._publish_obs()
            next_tick += period
            if await wait_event(self.stop, next_tick - time.monotonic()):
                break
            if self.env.done:
                break
            # late_s: how far the tick slipped past its schedule (the event loop's delay);
            # cmd_s: from the observations a command answers going out to that command coming,
            # so a command's age at this tick is its staleness in steps and seconds
            # (samalm.benchmarks.realtime).
            cmds = dict(self.latest)
            timing: dict[str, Any] = {
                "period_s": period, "late_s": round(time.monotonic() - next_tick, 5),
                "published_wall": wall0, "decide": self.decide,
                **({"silent": sorted(self.silent)} if self.silent else {}),
                "cmd_s": {str(r): round(self.latest_at[r] - self.tick_at[c.step], 5)
                          for r, c in sorted(cmds.items())
                          if c.step in self.tick_at and r in self.latest_at}}
            self._step(step, cmds, timing)
            horizon = step - 64 * self.pacer.window(step)
            for old in [s for s in self.tick_at if s < horizon]:
                del self.tick_at[old]

    def _step(self, step: int, cmds: dict[int, CmdMsg], timing: dict[str, Any]) -> None:
        actions, info = self._actions(cmds)
        t1 = time.monotonic()
        self.obs, events, done = self.env.step(actions)
        self.step_times.append(time.monotonic() - t1)
        for r, a in actions.items():
            self.last_action[r] = a
        info["sim"] = {**timing, "env_step_s": round(self.step_times[-1], 5)}
        self.step_info[step] = info
        st = self.env.state()
        self.t.publish(self.keys.state, self.codec.encode(StateMsg(
            episode=self.seed, step=self.env.step_index, time=self.env.time, done=done,
            robots=tuple(TeamMember(i, p[0], p[1]) for i, p in enumerate(st.robot_pos)),
            humans=tuple(TeamMember(i, p[0], p[1]) for i, p in enumerate(st.human_pos)),
            events=msgspec.to_builtins(events))))
        self._spill_old_steps()

    def _spill_old_steps(self) -> None:
        """Spill every step older than ``_recent``'s window: nothing of it can come any
        more (a late trace or detail is dropped as stale), so its record entry is final."""
        oldest = self.env.step_index - 1 - 2 * self.pacer.window(self.env.step_index)
        for step in sorted(s for s in {*self.step_info, *self.traces, *self.details}
                           if s < oldest):
            self.spill.append(self._decision(step))
            self.step_info.pop(step, None)
            self.traces.pop(step, None)
            self.details.pop(step, None)

    async def finish_traces(self) -> None:
        """Wait briefly for the decision trace of the last decided step, then its details.

        The details its entries announce (none for the non-LLM methods: no wait) were sent
        before the trace, so this second wait is almost always over at once.
        """
        want = {s for s, i in self.step_info.items() if any(
            c["source"].startswith("decision") for c in i["commands"].values())}
        await _wait_until(lambda: want <= self.traces.keys(), self.changed, TRACE_WAIT_S)
        last = max(want & self.traces.keys(), default=None)
        if last is None:
            return
        expected = detail_merge.expected_details(self.traces[last])
        await _wait_until(lambda: expected <= self.details.get(last, {}).keys(),
                          self.detail_came, TRACE_WAIT_S)

    def recent_decisions(self) -> list[dict[str, Any]]:
        """The record entries of the steps not spilled yet, in step order."""
        recent = sorted(set(self.step_info) | set(self.traces) | set(self.details))
        return [self._decision(step) for step in recent]

    def write_record(self, path: Path, *, status: str, error: str) -> Any:
        """Write this episode's record (the spilled steps, then the recent ones) atomically;
        returns its metrics."""
        from samalm.redact import redacted_config  # records are shared: no credentials

        record = self.env.record(self.recent_decisions(), status=status, name=self.cfg.name,
                                 config=redacted_config(self.cfg), error=error)
        write_spilled_record(path, record, self.spill)
        return record.metrics

    def _decision(self, step: int) -> dict[str, Any]:
        d: dict[str, Any] = {"step": step}
        details = [(r, n, s, m.detail) for (r, n, s), m in self.details.get(step, {}).items()]
        trace, late = detail_merge.merge_trace(self.traces.get(step, {}), details)
        d.update(trace)
        if late:  # proposals that missed their round: kept, so no LLM call goes unrecorded
            d["late_details"] = late
        d.update(self.step_info.get(step, {}))
        return d


async def _wait_until(done: Callable[[], bool], event: asyncio.Event, timeout_s: float) -> None:
    """Wait until ``done()`` holds (re-checked whenever ``event`` fires), or ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while not done() and time.monotonic() < end:
        event.clear()
        if not await wait_event(event, end - time.monotonic()):
            break
