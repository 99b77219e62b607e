"""A lost observation or command costs ``runtime.resend_s``, not the whole step deadline.

Both halves of the re-send, each against a real process over a real router, with a scripted
Zenoh session of the test process standing in for the other side and losing messages on
purpose:

* a real ``samalm sim`` with scripted robots that ignore the first observation of a step (to
  the simulator, exactly a lost command): the simulator sends it again and the step goes on
  when the answer comes; with ``resend_s=0`` (the control) the step waits its deadline;
* a real ``samalm robot`` with a scripted simulator: a repeated observation of a step the
  robot has commanded brings the same command again, and a step whose first observation was
  lost starts from the repeat.

(The clean-clone failure that prompted this: the leader's step-0 command never reached the
simulator, which waited its whole 441 s deadline, on the embedded model.)
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest

from samalm.config import Config, ZenohConfig
from samalm.runtime.keys import Keys
from samalm.runtime.launcher import write_config_json
from samalm.runtime.messages import CmdMsg, Codec, ObsMsg, ResultMsg, TeamMember
from samalm.runtime.procs import samalm_argv, start_child, stop_children
from samalm.runtime.transport import Transport
from samalm.sim.env import CrowdEnv
from samalm.sim.records import read_record
from samalm.state import Velocity
from tests.faults.helpers import short_config

pytestmark = pytest.mark.slow

# Answer this (robot, step, repeat)? The scripted robots' whole behaviour.
Policy = Callable[[int, int, int], bool]


class ScriptedRobots:
    """Robots 0..n-1 of ``run`` in one client session: each answers its observation with a
    zero velocity when ``policy`` says so, and logs every observation it saw."""

    def __init__(self, connect: list[str], run: str, n: int, policy: Policy) -> None:
        self.connect, self.keys, self.n, self.policy = connect, Keys(run), n, policy
        self.codec = Codec()
        self.seen: list[tuple[int, int, int, float]] = []  # (robot, step, repeat, budget)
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
        self.seen.append((r, msg.step, msg.repeat, msg.step_deadline_s))
        if self.policy(r, msg.step, msg.repeat):
            assert self.t is not None
            self.t.publish(self.keys.cmd(r), self.codec.encode(CmdMsg(
                episode=msg.episode, step=msg.step, robot=r, action=Velocity(0.0, 0.0),
                source="scripted", repeat=msg.repeat)))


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
                                      lambda r, step, repeat: r != 2 or repeat > 0)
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
    repeats = [b for r, _, n, b in robots.seen if n > 0]
    assert len(repeats) == len(steps) and all(29.0 < b < 29.6 for b in repeats), repeats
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
                                    lambda r, step, repeat: r != 2 or repeat > 0)
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert steps and all(d["sim_fallback"] == [2] for d in steps)
    assert all(d["sim"]["wait_s"] >= 3.0 for d in steps)
    assert all("obs_resent" not in d["sim"] for d in steps)
    assert all(n == 0 for _, _, n, _ in robots.seen)
    figure("step wait with a lost command, resend_s=0 (s, min)",
           min(d["sim"]["wait_s"] for d in steps))


async def test_with_no_command_yet_the_repeat_waits_a_tenth_of_the_deadline(router, tmp_path):
    # Every first observation "lost" (or every LLM slow: the simulator cannot tell), so no
    # command came: the repeat goes after max(resend_s, step_deadline_s / 10) = 2 s.
    cfg = _sim_config("runtime.step_deadline_s=20", "runtime.resend_s=0.5", "sim.time_limit=0.5")
    rec, robots, _ = await _run_sim(router, tmp_path, "fz-resend-idle", cfg,
                                    lambda r, step, repeat: repeat > 0)
    assert rec.status == "completed", rec.error
    steps = [d for d in rec.decisions if "commands" in d]
    assert steps
    for d in steps:
        assert sorted(d["commands"]) == ["0", "1", "2"] and d["sim_fallback"] == []
        assert d["sim"]["obs_resent"] == {"0": 1, "1": 1, "2": 1}
        assert 1.9 <= d["sim"]["wait_s"] < 8.0, d["sim"]
    budgets = [b for _, _, n, b in robots.seen if n > 0]
    assert len(budgets) == 3 * len(steps) and all(12.0 < b <= 18.1 for b in budgets), budgets


# --- the robot's half ------------------------------------------------------------------------


class ScriptedSim:
    """The simulator of ``run`` in one client session: it publishes what the test says and
    collects every command."""

    def __init__(self, connect: list[str], run: str) -> None:
        self.connect, self.keys = connect, Keys(run)
        self.codec = Codec()
        self.cmds: list[CmdMsg] = []
        self.came = asyncio.Event()
        self.robot_up = asyncio.Event()
        self.t: Transport | None = None

    async def __aenter__(self) -> ScriptedSim:
        self.t = await Transport.open(ZenohConfig(connect=self.connect))
        self.t.subscribe(self.keys.cmd_all, self._on_cmd)
        self.t.watch_liveliness(self.keys.alive_robots,
                                lambda key, up: self.robot_up.set() if up else None)
        self.t.declare_token(self.keys.alive("sim", 0))
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self.t is not None
        await self.t.close()

    def _on_cmd(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, (CmdMsg,))
        assert msg is not None
        self.cmds.append(msg)
        self.came.set()

    def send(self, msg: ObsMsg | ResultMsg, key: str) -> None:
        assert self.t is not None
        self.t.publish(key, self.codec.encode(msg))

    async def next_cmd(self, timeout_s: float = 20.0) -> CmdMsg | None:
        n = len(self.cmds)
        end = time.monotonic() + timeout_s
        while len(self.cmds) == n and time.monotonic() < end:
            self.came.clear()
            try:
                await asyncio.wait_for(self.came.wait(), end - time.monotonic())
            except TimeoutError:
                break
        return self.cmds[n] if len(self.cmds) > n else None


async def test_a_robot_answers_a_repeated_observation_with_its_command(router, tmp_path):
    run, seed = "fz-resend-robot", 5
    cfg = short_config("fov360_h5_r3", "method=goal", "sim.robots=1")
    cfg = msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(
        cfg.zenoh, mode="client", connect=list(router)))
    conf = write_config_json(cfg, tmp_path / "robot.json")
    obs = CrowdEnv(cfg.sim).reset(seed)[0]
    team = (TeamMember(0, obs.me.px, obs.me.py),)

    def obs_msg(step: int, repeat: int) -> ObsMsg:
        return ObsMsg(episode=seed, step=step, obs=obs, team=team, step_deadline_s=10.0,
                      repeat=repeat)

    async with ScriptedSim(router, run) as sim:
        robot = start_child("robot", samalm_argv(
            "robot", "--config-json", str(conf), "--run", run, "--id", "0"),
            log_path=tmp_path / "robot.log", env={"SAMALM_LOG_LEVEL": "info"})
        try:
            await asyncio.wait_for(sim.robot_up.wait(), 60.0)
            key = sim.keys.obs(0)
            sim.send(obs_msg(0, 0), key)
            first = await sim.next_cmd()
            assert first is not None and first.step == 0 and first.repeat == 0
            # The simulator never got it: it asks again, twice; the same command comes back.
            for n in (1, 2):
                sim.send(obs_msg(0, n), key)
                again = await sim.next_cmd()
                assert again is not None, robot.log_tail()
                assert again.repeat == n
                assert msgspec.structs.replace(again, repeat=0) == first
            # Step 1's first observation is lost: the repeat starts the step.
            sim.send(obs_msg(1, 1), key)
            late = await sim.next_cmd()
            assert late is not None and late.step == 1 and late.repeat == 0, robot.log_tail()
            # The lost original shows up after all: the step is done, no second command.
            sim.send(obs_msg(1, 0), key)
            assert await sim.next_cmd(1.5) is None
            sim.send(ResultMsg(episode=seed, status="completed", metrics={}, record="",
                               error="", last=True), sim.keys.result(seed))
            assert await robot.wait(20.0) == 0, robot.log_tail()
        finally:
            await stop_children([robot])
    lines = [json.loads(x) for x in (tmp_path / "robot.log").read_text().splitlines()
             if x.startswith("{")]
    exit_line = [x for x in lines if x.get("event") == "robot_exit"]
    assert exit_line, lines
    assert exit_line[0]["dropped"] == {}  # repeats are no drops
    stats = exit_line[0]["stats"]
    assert stats["obs_repeats"] == 2 and stats["cmd_resent"] == 2
    assert stats["obs_first_lost"] == 1 and stats["obs_first_after_repeat"] == 1
