"""A lost observation, command, decision, bundle or re-query costs a re-send, not a deadline.

Both halves of the re-send, each against a real process over a real router, with a scripted
Zenoh session of the test process standing in for the other side and losing messages on
purpose:

* a real ``samalm sim`` with scripted robots that ignore the first observation of a step (to
  the simulator, exactly a lost command): the simulator sends it again and the step goes on
  when the answer comes; with ``resend_s=0`` (the control) the step waits its deadline;
* a real ``samalm robot`` with a scripted simulator (and scripted teammates): a repeated
  observation of a step the robot has commanded brings the same command again, a step whose
  first observation was lost starts from the repeat, a robot whose decision was lost asks its
  leader for it (``RecallMsg``) and executes it, and a leader sends a recalled decision again;
* while nobody has commanded (idle repeats), a real robot sends its bundle again and asks for
  a re-query it never had, takes a bundle or re-query it already has as redundant, and a real
  leader sends a recalled re-query again.

(The clean-clone failure that prompted this: the leader's step-0 command never reached the
simulator, which waited its whole 441 s deadline, on the embedded model.)
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import msgspec
import pytest

from samalm.benchmarks.setup import forced_rounds_overrides
from samalm.config import Config, ZenohConfig
from samalm.core.velocity_set import goal_velocity
from samalm.runtime import chain as chainlib
from samalm.runtime.keys import Keys
from samalm.runtime.launcher import write_config_json
from samalm.runtime.messages import (
    BundleMsg,
    CmdMsg,
    Codec,
    DecisionMsg,
    Entry,
    Hop,
    ObsMsg,
    RecallMsg,
    RequeryMsg,
    ResultMsg,
    TeamMember,
)
from samalm.runtime.procs import Child, samalm_argv, start_child, stop_children
from samalm.runtime.transport import Transport
from samalm.sim.env import CrowdEnv
from samalm.sim.records import read_record
from samalm.state import Velocity
from tests.faults.helpers import short_config
from tests.helpers.llm_servers import fake_llm_server, fake_stats

pytestmark = pytest.mark.slow

# What robot r does with observation (step, repeat): the scripted robots' whole behaviour.
# A float: command after that many seconds; LOST: command at once, and the command is lost;
# None: the observation itself is lost (or, while a command is scheduled, ignored: a robot
# still deciding does nothing with a repeat).
Policy = Callable[[int, int, int], "float | str | None"]
LOST = "lost"


def lose_first_command(of: int) -> Policy:
    """Robot ``of`` loses its first command of every step; every other answer arrives."""
    return lambda r, step, repeat: LOST if r == of and repeat == 0 else 0.0


class ScriptedRobots:
    """Robots 0..n-1 of ``run`` in one client session: each answers its observation with a
    zero velocity when ``policy`` says so, and logs every observation it saw."""

    def __init__(self, connect: list[str], run: str, n: int, policy: Policy) -> None:
        self.connect, self.keys, self.n, self.policy = connect, Keys(run), n, policy
        self.codec = Codec()
        self.commanded: set[tuple[int, int]] = set()  # (robot, step): sent (or lost) one
        self.seen: list[ObsMsg] = []  # every observation, as it came
        self.t: Transport | None = None

    async def __aenter__(self) -> ScriptedRobots:
        self.t = await Transport.open(ZenohConfig(connect=self.connect))
        for r in range(self.n):
            self.t.subscribe(self.keys.obs(r), self._on_obs)
            self.t.declare_token(self.keys.alive("robot", r))
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self.t is not None
        await self.t.close()

    def _on_obs(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, (ObsMsg,))
        assert msg is not None, key
        r = msg.obs.me.id
        self.seen.append(msg)
        what = self.policy(r, msg.step, msg.repeat)
        if what is None:
            return
        # As a real robot: a repeat of a step it has commanded brings that command again
        # (repeat n); one of a step it never had starts the step (a first command, 0).
        repeat = msg.repeat if (r, msg.step) in self.commanded else 0
        self.commanded.add((r, msg.step))
        if what != LOST:
            asyncio.get_running_loop().call_later(float(what), self._answer, msg, repeat)

    def _answer(self, msg: ObsMsg, repeat: int) -> None:
        assert self.t is not None
        r = msg.obs.me.id
        self.t.publish(self.keys.cmd(r), self.codec.encode(CmdMsg(
            episode=msg.episode, step=msg.step, robot=r, action=Velocity(0.0, 0.0),
            source="scripted", repeat=repeat)))


def _sim_config(*overrides: str) -> Config:
    # 4 steps of 0.25 s; goal: the simulator does not care what drives the robots.
    return short_config("fov360_h5_r3", "method=goal", "sim.time_limit=1.0", *overrides)


async def _run_sim(router: list[str], tmp: Path, run: str, cfg: Config, policy: Policy,
                   ) -> tuple[object, ScriptedRobots, str]:
    cfg = msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(
        cfg.zenoh, mode="client", connect=list(router)))
    conf = write_config_json(cfg, tmp / f"{run}.json")
    record = tmp / f"{run}.msgpack"
    log_path = tmp / f"{run}-sim.log"
    async with ScriptedRobots(router, run, cfg.sim.robots, policy) as robots:
        sim = start_child("sim", samalm_argv("sim", "--config-json", str(conf), "--run", run,
                                             "--record", str(record)), log_path=log_path)
        try:
            assert await sim.wait(120.0) == 0, sim.log_tail()
        finally:
            await stop_children([sim])
    return read_record(record), robots, log_path.read_text()


async def test_a_lost_command_costs_resend_s_not_the_deadline(router, tmp_path, figure):
    # Robot 2 "loses" its first command of every step; its answers to repeats arrive.
    cfg = _sim_config("runtime.step_deadline_s=30", "runtime.resend_s=0.5")
    rec, robots, log = await _run_sim(router, tmp_path, "fz-resend-cmd", cfg,
                                      lose_first_command(2))
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert len(steps) == rec.metrics.steps >= 1
    waits = []
    for d in steps:
        assert sorted(d["commands"]) == ["0", "1", "2"], d  # robot 2's too, every step
        assert d["sim_fallback"] == [] and d["missing"] == []
        assert d["sim"]["obs_resent"] == {"2": 1}, d["sim"]  # one repeat, to robot 2 only
        cmd_s = d["sim"]["cmd_s"]
        # The repeat went resend_s after the first command: 0.5 s, give or take the machine.
        assert 0.45 <= cmd_s["2"] - min(cmd_s["0"], cmd_s["1"]) < 5.0, cmd_s
        waits.append(d["sim"]["wait_s"])
    assert max(waits) < 5.0  # the deadline is 30 s
    # The repeats carried the budget left of the step, not the whole 30 s again.
    repeats = [m.step_deadline_s for m in robots.seen if m.repeat > 0]
    assert len(repeats) == len(steps) and all(29.0 < b < 29.6 for b in repeats), repeats
    assert all(m.team_commanded for m in robots.seen if m.repeat > 0)  # after 0's and 1's
    lines = [json.loads(x) for x in log.splitlines() if x.startswith("{")]
    resent = [x for x in lines if x.get("event") == "observation_resent"]
    assert [x["step"] for x in resent] == [d["step"] for d in steps]
    assert all(x["recovered"] == [2] for x in resent)
    done = [x for x in lines if x.get("event") == "episode_done"]
    assert done and done[0]["dropped"] == {}, done
    assert done[0]["repeats"] == {"obs_resent": len(steps), "cmd_recovered": len(steps)}
    figure("step wait with a lost command, resend_s=0.5 (s, max)", max(waits))


async def test_without_resend_a_lost_command_costs_the_deadline(router, tmp_path, figure):
    # The control: the same loss with resend_s=0 waits the whole step deadline (3 s here).
    cfg = _sim_config("runtime.step_deadline_s=3", "runtime.resend_s=0", "sim.time_limit=0.5")
    rec, robots, _ = await _run_sim(router, tmp_path, "fz-resend-off", cfg,
                                    lose_first_command(2))
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert steps and all(d["sim_fallback"] == [2] for d in steps)
    assert all(d["sim"]["wait_s"] >= 3.0 for d in steps)
    assert all("obs_resent" not in d["sim"] for d in steps)
    assert all(m.repeat == 0 for m in robots.seen)
    figure("step wait with a lost command, resend_s=0 (s, min)",
           min(d["sim"]["wait_s"] for d in steps))


async def test_with_no_command_yet_the_repeat_waits_a_tenth_of_the_deadline(router, tmp_path):
    # Every first observation "lost" (or every LLM slow: the simulator cannot tell), so no
    # command came: the repeats go after max(resend_s, step_deadline_s / 10) = 2 s, and say
    # that no robot has commanded yet (no recalls then: no decision is out).
    cfg = _sim_config("runtime.step_deadline_s=20", "runtime.resend_s=0.5", "sim.time_limit=0.5")
    rec, robots, log = await _run_sim(router, tmp_path, "fz-resend-idle", cfg,
                                      lambda r, step, repeat: 0.0 if repeat else None)
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert steps
    for d in steps:
        assert sorted(d["commands"]) == ["0", "1", "2"] and d["sim_fallback"] == []
        assert d["sim"]["obs_resent"] == {"0": 1, "1": 1, "2": 1}
        assert 1.9 <= d["sim"]["wait_s"] < 8.0, d["sim"]
    budgets = [m.step_deadline_s for m in robots.seen if m.repeat > 0]
    assert len(budgets) == 3 * len(steps) and all(12.0 < b <= 18.1 for b in budgets), budgets
    assert not any(m.team_commanded for m in robots.seen if m.repeat > 0)
    lines = [json.loads(x) for x in log.splitlines() if x.startswith("{")]
    done = [x for x in lines if x.get("event") == "episode_done"]
    assert done == []  # info: re-sends before any command are mostly a slow LLM


async def test_a_slow_leader_brings_repeats_but_no_warning(router, tmp_path):
    # Nothing lost: the leader "decides" in 1.3 s, more than step_deadline_s / 10 = 1 s;
    # every robot ignores its repeat, as a real one still deciding does, and the others
    # command right after the leader. The repeats are recorded, but at the default level
    # (warning) the log stays empty.
    cfg = _sim_config("runtime.step_deadline_s=10", "runtime.resend_s=0.5", "sim.time_limit=0.5")
    rec, _, log = await _run_sim(router, tmp_path, "fz-resend-slow", cfg,
                                 lambda r, step, repeat: None if repeat else 1.3 + 0.02 * r)
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert steps and all(d["sim"]["obs_resent"] == {"0": 1, "1": 1, "2": 1} for d in steps)
    assert all(sorted(d["commands"]) == ["0", "1", "2"] for d in steps)
    assert log.strip() == "", log


# --- the robot's half ------------------------------------------------------------------------


SEED = 5  # the scripted simulator's episode
LAST = ResultMsg(episode=SEED, status="completed", metrics={}, record="", error="", last=True)


class ScriptedPeers:
    """The simulator of ``run`` and the robots ``robots`` in one client session: it publishes
    what the test says and collects every command and every chain message to those robots."""

    def __init__(self, connect: list[str], run: str, robots: tuple[int, ...] = ()) -> None:
        self.connect, self.keys, self.robots = connect, Keys(run), robots
        self.codec = Codec()
        self.got: list[tuple[str, object]] = []  # (key, message), commands and chain messages
        self.came = asyncio.Event()
        self.robot_up = asyncio.Event()
        self.t: Transport | None = None

    async def __aenter__(self) -> ScriptedPeers:
        self.t = await Transport.open(ZenohConfig(connect=self.connect))
        self.t.subscribe(self.keys.cmd_all, self._on_msg)
        self.t.subscribe(self.keys.chain_all_in, self._on_msg)
        for r in self.robots:
            self.t.subscribe(self.keys.chain_in(r), self._on_msg)
            self.t.declare_token(self.keys.alive("robot", r))
        self.t.watch_liveliness(self.keys.alive_robots, self._on_alive)
        self.t.declare_token(self.keys.alive("sim", 0))
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self.t is not None
        await self.t.close()

    def _on_alive(self, key: str, up: bool) -> None:
        who = self.keys.alive_from_key(key)
        if up and who is not None and int(who[1]) not in self.robots:
            self.robot_up.set()  # the real robot's token, not one of ours

    def _on_msg(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, (CmdMsg, BundleMsg, DecisionMsg, RecallMsg,
                                              RequeryMsg))
        assert msg is not None, key
        self.got.append((key, msg))
        self.came.set()

    def send(self, key: str, msg: object) -> None:
        assert self.t is not None
        self.t.publish(key, self.codec.encode(msg))

    async def next(self, kind: type, timeout_s: float = 20.0) -> tuple[str, object] | None:
        """The next message of ``kind`` from now on (None if none came in time)."""
        n = len(self.got)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for key, msg in self.got[n:]:
                if isinstance(msg, kind):
                    return key, msg
            n = len(self.got)
            self.came.clear()
            try:
                await asyncio.wait_for(self.came.wait(), end - time.monotonic())
            except TimeoutError:
                break
        return None


def _robot_setup(tmp: Path, router: list[str], robots: int, *overrides: str
                 ) -> tuple[Path, list, tuple]:
    cfg = short_config("fov360_h5_r3", "method=goal", f"sim.robots={robots}", *overrides)
    cfg = msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(
        cfg.zenoh, mode="client", connect=list(router)))
    conf = write_config_json(cfg, tmp / "robot.json")
    obs = CrowdEnv(cfg.sim).reset(SEED)
    team = tuple(TeamMember(r, o.me.px, o.me.py) for r, o in sorted(obs.items()))
    return conf, [obs[r] for r in sorted(obs)], team


@contextlib.asynccontextmanager
async def _real_robot(router: list[str], tmp: Path, run: str, rid: int, conf: Path,
                      played: tuple[int, ...] = ()) -> AsyncIterator[tuple[ScriptedPeers, Child]]:
    """Robot ``rid`` as a real process, with the simulator and the robots ``played`` scripted;
    at the end of the block the episode's result, and the robot must exit 0."""
    async with ScriptedPeers(router, run, robots=played) as peers:
        robot = start_child(f"robot{rid}", samalm_argv(
            "robot", "--config-json", str(conf), "--run", run, "--id", str(rid)),
            log_path=tmp / f"robot{rid}.log", env={"SAMALM_LOG_LEVEL": "info"})
        try:
            await asyncio.wait_for(peers.robot_up.wait(), 60.0)
            yield peers, robot
            peers.send(peers.keys.result(SEED), LAST)
            assert await robot.wait(20.0) == 0, robot.log_tail()
        finally:
            await stop_children([robot])


async def _fanout_after_bundle(peers: ScriptedPeers, leader: Child, kind: type, mine: Entry
                               ) -> Any:
    """Robot 1's (scripted) bundle of round 0 with ``mine``; the real leader's next fanout
    message of ``kind``, "lost" on its way to robot 1."""
    peers.send(peers.keys.chain(0, 1), BundleMsg(
        episode=SEED, step=0, round=0, sender=1, entries=(mine,), hops=()))
    got = await peers.next(kind)
    assert got is not None, leader.log_tail()
    assert got[0] == peers.keys.chain_all(0)
    return got[1]


def _exit_line(tmp: Path, rid: int) -> dict:
    lines = [json.loads(x) for x in (tmp / f"robot{rid}.log").read_text().splitlines()
             if x.startswith("{")]
    found = [x for x in lines if x.get("event") == "robot_exit"]
    assert found, lines
    return found[0]


async def test_a_robot_answers_a_repeated_observation_with_its_command(router, tmp_path):
    run = "fz-resend-robot"
    conf, obs, team = _robot_setup(tmp_path, router, 1)

    def obs_msg(step: int, repeat: int) -> ObsMsg:
        return ObsMsg(episode=SEED, step=step, obs=obs[0], team=team, step_deadline_s=10.0,
                      repeat=repeat)

    async with _real_robot(router, tmp_path, run, 0, conf) as (sim, robot):
        key = sim.keys.obs(0)
        sim.send(key, obs_msg(0, 0))
        got = await sim.next(CmdMsg)
        assert got is not None, robot.log_tail()
        first = got[1]
        assert first.step == 0 and first.repeat == 0
        # The simulator never got it: it asks again, twice; the same command comes back.
        for n in (1, 2):
            sim.send(key, obs_msg(0, n))
            got = await sim.next(CmdMsg)
            assert got is not None, robot.log_tail()
            assert got[1].repeat == n
            assert msgspec.structs.replace(got[1], repeat=0) == first
        # Step 1's first observation is lost: the repeat starts the step.
        sim.send(key, obs_msg(1, 1))
        got = await sim.next(CmdMsg)
        assert got is not None, robot.log_tail()
        assert got[1].step == 1 and got[1].repeat == 0
        # The lost original shows up after all: the step is done, no second command.
        sim.send(key, obs_msg(1, 0))
        assert await sim.next(CmdMsg, 1.5) is None
    line = _exit_line(tmp_path, 0)
    assert line["dropped"] == {}  # repeats are no drops
    stats = line["stats"]
    assert stats["obs_repeats"] == 2 and stats["cmd_resent"] == 2
    assert stats["obs_first_lost"] == 1 and stats["obs_first_after_repeat"] == 1


async def test_a_robot_whose_decision_was_lost_recalls_it(router, tmp_path):
    # Real robot 1; the test plays the simulator and leader 0, which "loses" the decision.
    run = "fz-recall"
    conf, obs, team = _robot_setup(tmp_path, router, 2)
    async with _real_robot(router, tmp_path, run, 1, conf, played=(0,)) as (peers, robot):
        first = ObsMsg(episode=SEED, step=0, obs=obs[1], team=team, step_deadline_s=20.0)
        peers.send(peers.keys.obs(1), first)
        got = await peers.next(BundleMsg)
        assert got is not None, robot.log_tail()
        assert got[0] == peers.keys.chain(0, 1) and got[1].entries[0].robot == 1
        bundle = got[1]
        # A repeat before anyone commanded (a slow step, or a lost bundle or re-query): the
        # same bundle again, and a recall (which a leader still deciding leaves unanswered).
        peers.send(peers.keys.obs(1), msgspec.structs.replace(
            first, repeat=1, step_deadline_s=19.0))
        got = await peers.next(RecallMsg)
        assert got is not None, robot.log_tail()
        again = [m for k, m in peers.got if isinstance(m, BundleMsg)]
        assert again == [bundle, msgspec.structs.replace(bundle, repeat=1)], again
        # No decision came, and the others commanded: the simulator asks robot 1 again.
        peers.send(peers.keys.obs(1), msgspec.structs.replace(
            first, repeat=2, step_deadline_s=18.0, team_commanded=True))
        got = await peers.next(RecallMsg)
        assert got is not None, robot.log_tail()
        assert got[0] == peers.keys.chain(0, 1)
        assert (got[1].step, got[1].sender, got[1].episode, got[1].round) == (0, 1, SEED, 0)
        decided = Velocity(0.3, 0.1)
        peers.send(peers.keys.chain(1, 0), DecisionMsg(
            episode=SEED, step=0, sender=0, leader=0, chain=(0, 1),
            actions={0: Velocity(0.0, 0.0), 1: decided},
            hops=(Hop("decision", 0, 0, 1, time.time()),), fanout=True))
        got = await peers.next(CmdMsg)
        assert got is not None, robot.log_tail()
        cmd = got[1]
        assert (cmd.step, cmd.robot, cmd.leader, cmd.action) == (0, 1, 0, decided)
        assert cmd.source == "decision"  # the leader's, not its own proposal
    line = _exit_line(tmp_path, 1)
    assert line["dropped"] == {}
    assert line["stats"]["recalls_sent"] == 2 and line["stats"]["bundles_resent"] == 1


async def test_a_leader_sends_a_recalled_decision_again(router, tmp_path):
    # Real leader 0; the test plays the simulator and robot 1, which "loses" the decision.
    run = "fz-recall-leader"
    conf, obs, team = _robot_setup(tmp_path, router, 2)
    async with _real_robot(router, tmp_path, run, 0, conf, played=(1,)) as (peers, robot):
        peers.send(peers.keys.obs(0), ObsMsg(episode=SEED, step=0, obs=obs[0], team=team,
                                             step_deadline_s=20.0))
        out = await _fanout_after_bundle(peers, robot, DecisionMsg, Entry(
            robot=1, round=0, obs=obs[1], action=Velocity(0.2, 0.0)))
        assert out.actions[1] == Velocity(0.2, 0.0)
        # A recall for a step the leader never had is dropped, and answers nothing.
        peers.send(peers.keys.chain(0, 1), RecallMsg(episode=SEED, step=7, sender=1))
        peers.send(peers.keys.chain(0, 1), RecallMsg(episode=SEED, step=0, sender=1))
        got = await peers.next(DecisionMsg)
        assert got is not None, robot.log_tail()
        key, again = got
        assert key == peers.keys.chain(1, 0)  # to robot 1 alone
        assert (again.step, again.leader, again.chain, again.actions) == (
            0, 0, out.chain, out.actions)
        assert again.fanout and [(h.src, h.dst) for h in again.hops] == [(0, 1)]
    line = _exit_line(tmp_path, 0)
    assert line["dropped"] == {"stale": 1}  # the recall of step 7
    assert line["stats"]["decisions_resent"] == 1


async def test_a_lost_bundle_or_requery_is_sent_again_on_an_idle_repeat(router, tmp_path):
    # Real robot 1 in the middle of the chain 0 <- 1 <- 2; the test plays the simulator,
    # leader 0 and robot 2. Nobody commands, so every repeat is an idle one.
    run = "fz-resend-bundle"
    conf, obs, _ = _robot_setup(tmp_path, router, 3)
    team = tuple(TeamMember(r, float(r), 0.0) for r in range(3))  # the chain is 0, 1, 2
    async with _real_robot(router, tmp_path, run, 1, conf, played=(0, 2)) as (peers, robot):
        first = ObsMsg(episode=SEED, step=0, obs=obs[1], team=team, step_deadline_s=20.0)
        peers.send(peers.keys.obs(1), first)
        tail = Entry(robot=2, round=0, obs=obs[2], action=Velocity(0.1, 0.0))
        peers.send(peers.keys.chain(1, 2), BundleMsg(
            episode=SEED, step=0, round=0, sender=2, entries=(tail,), hops=()))
        got = await peers.next(BundleMsg)
        assert got is not None, robot.log_tail()
        assert got[0] == peers.keys.chain(0, 1)
        up = got[1]
        assert [e.robot for e in up.entries] == [1, 2]
        # Robot 2 sends its bundle again (its idle repeat): robot 1 forwards nothing new.
        peers.send(peers.keys.chain(1, 2), BundleMsg(
            episode=SEED, step=0, round=0, sender=2, entries=(tail,), hops=()))
        assert await peers.next(BundleMsg, 1.0) is None
        # The leader "lost" the bundle: on the idle repeat robot 1 sends it again, as it was.
        peers.send(peers.keys.obs(1), msgspec.structs.replace(
            first, repeat=1, step_deadline_s=19.0))
        got = await peers.next(BundleMsg)
        assert got is not None, robot.log_tail()
        assert got == (peers.keys.chain(0, 1), msgspec.structs.replace(up, repeat=1))
        # Round 1: robot 2 had the re-query and answers; robot 1's copy was lost, so it
        # holds robot 2's entry (it may be asked to propose too) ...
        tail1 = Entry(robot=2, round=1, action=Velocity(0.2, 0.0))
        peers.send(peers.keys.chain(1, 2), BundleMsg(
            episode=SEED, step=0, round=1, sender=2, entries=(tail1,), hops=()))
        assert await peers.next(BundleMsg, 1.0) is None
        # ... and asks the leader on the next repeat, without a bundle (none is ready).
        n = len(peers.got)
        peers.send(peers.keys.obs(1), msgspec.structs.replace(
            first, repeat=2, step_deadline_s=18.0))
        got = await peers.next(RecallMsg)
        assert got is not None, robot.log_tail()
        assert got[1].round == 0  # the last re-query it had: none
        assert not [m for _, m in peers.got[n:] if isinstance(m, BundleMsg)]
        # The leader sends the re-query to robot 1 alone (only robot 2 is asked): robot 1
        # forwards robot 2's entry at once.
        peers.send(peers.keys.chain(1, 0), RequeryMsg(
            episode=SEED, step=0, round=1, sender=0, chain=(0, 1, 2), requested=(2,),
            feedback={}, hops=(Hop("requery", 1, 0, 1, time.time()),), fanout=True))
        got = await peers.next(BundleMsg)
        assert got is not None, robot.log_tail()
        assert got[0] == peers.keys.chain(0, 1)
        assert (got[1].round, got[1].entries) == (1, (tail1,))
        # A second copy of the re-query changes nothing.
        peers.send(peers.keys.chain(1, 0), RequeryMsg(
            episode=SEED, step=0, round=1, sender=0, chain=(0, 1, 2), requested=(2,),
            feedback={}, hops=(Hop("requery", 1, 0, 1, time.time()),), fanout=True))
        assert await peers.next(BundleMsg, 1.0) is None
        decided = Velocity(0.3, 0.1)
        peers.send(peers.keys.chain_all(0), DecisionMsg(
            episode=SEED, step=0, sender=0, leader=0, chain=(0, 1, 2),
            actions={0: Velocity(0.0, 0.0), 1: decided, 2: Velocity(0.0, 0.0)},
            hops=(Hop("decision", 0, 0, -1, time.time()),), fanout=True))
        got = await peers.next(CmdMsg)
        assert got is not None, robot.log_tail()
        assert (got[1].robot, got[1].action, got[1].source) == (1, decided, "decision")
    line = _exit_line(tmp_path, 1)
    assert line["dropped"] == {}  # re-sends are no drops
    stats = line["stats"]
    assert stats["bundles_resent"] == 1 and stats["recalls_sent"] == 2
    assert stats["bundles_redundant"] == 1 and stats["requeries_redundant"] == 1
    assert stats["requeries_recalled"] == 2 and "bundles_recovered" not in stats


async def test_a_leader_sends_a_recalled_requery_again(router, tmp_path):
    # Real leader 0 (samalm, two rounds forced, the fake LLM: a TEST DOUBLE); the test plays
    # the simulator and robot 1, whose copy of the re-query is "lost".
    run = "fz-recall-requery"
    with fake_llm_server(latency=0.0) as url:
        conf, obs, team = _robot_setup(tmp_path, router, 2, "method=samalm",
                                       f"llm.base_url={url}", *forced_rounds_overrides(2))
        # t > 0: the forced time penalty holds, so round 0 is re-queried.
        later = [msgspec.structs.replace(o, time=1.0) for o in obs]
        async with _real_robot(router, tmp_path, run, 0, conf, played=(1,)) as (peers, robot):
            peers.send(peers.keys.obs(0), ObsMsg(episode=SEED, step=0, obs=later[0],
                                                 team=team, step_deadline_s=20.0))
            # Once the leader has the step (its own call reached the LLM), a recall before
            # any re-query: nothing to send again. (Sooner, it is dropped as stale.)
            end = time.monotonic() + 20.0
            while (await asyncio.to_thread(fake_stats, url))["chat_requests"] < 1 and \
                    time.monotonic() < end:
                await asyncio.sleep(0.05)
            peers.send(peers.keys.chain(0, 1), RecallMsg(episode=SEED, step=0, sender=1))
            out = await _fanout_after_bundle(peers, robot, RequeryMsg, Entry(
                robot=1, round=0, obs=later[1], action=Velocity(0.2, 0.0),
                score=10.0, reason="too close"))  # low: robot 1 is re-queried
            assert out.round == 1 and 1 in out.requested
            peers.send(peers.keys.chain(0, 1), RecallMsg(episode=SEED, step=0, sender=1))
            got = await peers.next(RequeryMsg)
            assert got is not None, robot.log_tail()
            key, again = got
            assert key == peers.keys.chain(1, 0)  # to robot 1 alone
            assert msgspec.structs.replace(again, hops=(), fanout=False) == \
                msgspec.structs.replace(out, hops=(), fanout=False)
            assert again.fanout and [(h.src, h.dst) for h in again.hops] == [(0, 1)]
            # A recall from a robot that has round 1's re-query: nothing to send again.
            peers.send(peers.keys.chain(0, 1), RecallMsg(episode=SEED, step=0, sender=1,
                                                         round=1))
            # Robot 1 answers round 1.
            peers.send(peers.keys.chain(0, 1), BundleMsg(
                episode=SEED, step=0, round=1, sender=1, hops=(),
                entries=(Entry(robot=1, round=1, action=Velocity(0.1, 0.0)),)))
            got = await peers.next(DecisionMsg)
            assert got is not None, robot.log_tail()
            assert got[1].actions[1] in (Velocity(0.1, 0.0), Velocity(0.2, 0.0))
    line = _exit_line(tmp_path, 0)
    assert line["dropped"] == {}
    stats = line["stats"]
    assert stats["requeries_resent"] == 1 and stats["recalls_unanswered"] == 2


class LossyRobot:
    """Robot ``rid`` of ``run``, scripted, on a team of real robots: its bundle of each step's
    first observation is "lost"; on a repeat it sends it (with the goal velocity, the
    method of its teammates); a child's bundle it passes up at once; a decision brings its
    command."""

    def __init__(self, connect: list[str], run: str, rid: int) -> None:
        self.connect, self.keys, self.id = connect, Keys(run), rid
        self.codec = Codec()
        self.seen: list[ObsMsg] = []
        self.held: list[BundleMsg] = []  # a child's, come before our observation
        self.t: Transport | None = None

    async def __aenter__(self) -> LossyRobot:
        self.t = await Transport.open(ZenohConfig(connect=self.connect))
        self.t.subscribe(self.keys.obs(self.id), self._on_obs)
        self.t.subscribe(self.keys.chain_all_in, self._on_decision)
        self.t.subscribe(self.keys.chain_in(self.id), self._on_decision)
        self.t.declare_token(self.keys.alive("robot", self.id))
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self.t is not None
        await self.t.close()

    def _bundle(self, msg: ObsMsg, entries: tuple[Entry, ...], repeat: int = 0) -> None:
        order = chainlib.chain_order({m.id: (m.px, m.py) for m in msg.team},
                                     [m.id for m in msg.team])
        par = chainlib.parent(order, self.id)
        assert par is not None, order
        assert self.t is not None
        self.t.publish(self.keys.chain(par, self.id), self.codec.encode(BundleMsg(
            episode=msg.episode, step=msg.step, round=0, sender=self.id, entries=entries,
            hops=(), repeat=repeat)))

    def _on_obs(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, (ObsMsg,))
        assert msg is not None, key
        self.seen.append(msg)
        for b in [b for b in self.held if b.step == msg.step]:
            self.held.remove(b)
            self._bundle(msg, b.entries)
        if msg.repeat == 0:
            return  # our own bundle "lost"
        me = msg.obs.me
        goal = Velocity(*goal_velocity(me.px, me.py, me.gx, me.gy, me.v_pref, msg.obs.dt))
        self._bundle(msg, (Entry(robot=self.id, round=0, obs=msg.obs, action=goal),),
                     repeat=msg.repeat)

    def _on_decision(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, (DecisionMsg, RequeryMsg, BundleMsg))
        if isinstance(msg, BundleMsg):  # from our child: pass it up (once we know the step)
            obs = [m for m in self.seen if m.step == msg.step]
            if obs:
                self._bundle(obs[0], msg.entries)
            else:
                self.held.append(msg)
            return
        if not isinstance(msg, DecisionMsg) or self.id not in msg.actions:
            return
        assert self.t is not None
        self.t.publish(self.keys.cmd(self.id), self.codec.encode(CmdMsg(
            episode=msg.episode, step=msg.step, robot=self.id, action=msg.actions[self.id],
            leader=msg.leader)))


async def _run_team(router: list[str], tmp: Path, run: str, cfg: Config
                    ) -> tuple[object, LossyRobot]:
    """A real simulator and real robots 0 and 1, with robot 2 a LossyRobot."""
    cfg = msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(
        cfg.zenoh, mode="client", connect=list(router)))
    conf = write_config_json(cfg, tmp / f"{run}.json")
    record = tmp / f"{run}.msgpack"
    async with LossyRobot(router, run, 2) as tail:
        robots = [start_child(f"robot{r}", samalm_argv(
            "robot", "--config-json", str(conf), "--run", run, "--id", str(r)),
            log_path=tmp / f"{run}-robot{r}.log", env={"SAMALM_LOG_LEVEL": "info"})
            for r in (0, 1)]
        sim = start_child("sim", samalm_argv("sim", "--config-json", str(conf), "--run", run,
                                             "--record", str(record)),
                          log_path=tmp / f"{run}-sim.log")
        try:
            assert await sim.wait(120.0) == 0, sim.log_tail()
            for r in robots:
                assert await r.wait(20.0) == 0, r.log_tail()
        finally:
            await stop_children([sim, *robots])
    return read_record(record), tail


async def test_a_lost_bundle_costs_a_tenth_of_the_deadline_not_the_round(router, tmp_path,
                                                                         figure):
    # Real simulator and robots 0 and 1; robot 2's bundle of every step is lost, and sent
    # again on the simulator's idle repeat, after max(resend_s, 10 s / 10) = 1 s.
    cfg = _sim_config("runtime.step_deadline_s=10", "runtime.resend_s=0.5",
                      "sim.time_limit=0.5")
    rec, tail = await _run_team(router, tmp_path, "fz-resend-bundle-e2e", cfg)
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert steps
    for d in steps:
        assert sorted(d["commands"]) == ["0", "1", "2"] and d["sim_fallback"] == []
        assert d["commands"]["2"]["source"] == "decision"  # the leader had its entry
        assert "2" in d["sim"]["obs_resent"]
        assert 0.9 <= d["sim"]["wait_s"] < 5.0, d["sim"]  # the collect would wait ~8 s
    assert all(not m.team_commanded for m in tail.seen if m.repeat > 0)
    # Robot 2's parent took each repeat as a bundle it had lost.
    recovered = 0
    for r in (0, 1):
        lines = [json.loads(x) for x in (tmp_path / f"fz-resend-bundle-e2e-robot{r}.log")
                 .read_text().splitlines() if x.startswith("{")]
        exits = [x for x in lines if x.get("event") == "robot_exit"]
        assert exits and exits[0]["dropped"] == {}, exits
        recovered += exits[0]["stats"].get("bundles_recovered", 0)
    assert recovered == len(steps)
    figure("step wait with a lost bundle, deadline 10 s (s, max)",
           max(d["sim"]["wait_s"] for d in steps))


async def test_without_resend_a_lost_bundle_costs_the_round(router, tmp_path, figure):
    # The control: with resend_s=0 nobody re-sends, the leader decides at its collect
    # deadline without robot 2, whose entry never comes.
    cfg = _sim_config("runtime.step_deadline_s=10", "runtime.resend_s=0", "sim.time_limit=0.3")
    rec, _ = await _run_team(router, tmp_path, "fz-resend-bundle-off", cfg)
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert steps and all(d["sim"]["wait_s"] >= 5.0 for d in steps), steps
    # The leader decided without robot 2, which then got nothing to execute.
    assert all(d["sim_fallback"] == [2] and "obs_resent" not in d["sim"] for d in steps)
    figure("step wait with a lost bundle, resend_s=0, deadline 10 s (s, min)",
           min(d["sim"]["wait_s"] for d in steps))
