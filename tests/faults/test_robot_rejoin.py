"""A SIGKILLed robot restarted with the same id (as systemd or Docker would restart it) rejoins
the running episode with ``runtime.rejoin``, and stays failed without it.

Real processes: a router, the fake LLM (TEST DOUBLE, 0.1 s per answer), the simulator and
three robots; the replacement robot is a new process started by PID.
"""

from __future__ import annotations

import signal
import time

import pytest

from samalm.runtime.launcher import write_config_json
from samalm.runtime.procs import samalm_argv, start_child, stop_children
from samalm.sim.records import read_record
from tests.faults.helpers import Episode, StateWatcher, alive, short_config, with_llm
from tests.helpers.llm_servers import fake_llm_server

pytestmark = pytest.mark.slow

OVERRIDES = ["method=samalm", "sim.time_limit=6.0", "sim.circle_radius=8.0",
             "runtime.step_deadline_s=2.0", "runtime.round_deadline_s=1.0", "llm.timeout_s=5.0"]
VICTIM = 2


@pytest.mark.parametrize(("mode", "rejoin"), [("lockstep", True), ("lockstep", False),
                                              ("realtime", True)])
async def test_a_restarted_robot_rejoins_the_episode(router, tmp_path, figure, mode, rejoin):
    """Real time: at 4 Hz with a decision every other tick, so that the new process first
    sees a tick between decisions, which it runs on its fallback, not deciding alone."""
    extra = ["runtime.mode=realtime", "runtime.decision_period=2"] if mode == "realtime" else []
    cfg = short_config("fov360_h5_r3", *OVERRIDES, *extra,
                       f"runtime.rejoin={str(rejoin).lower()}")
    run = f"fz-rejoin-{mode}-{rejoin}"
    with fake_llm_server(latency=0.1) as url:
        ep = Episode(with_llm(cfg, url), run, router, tmp_path)
        again = None
        async with StateWatcher(router, run) as w:
            ep.start()
            try:
                kill_step = (await w.wait_step(3, 90.0)).step
                ep.robots[VICTIM].signal(signal.SIGKILL)
                t_kill = time.monotonic()
                # Failed after --failed-after-s (1 s); then a new process with the same id.
                await w.wait_step(kill_step + 8, 30.0)
                conf = write_config_json(ep.cfg, tmp_path / f"{run}.again.json")
                again = start_child("robot-again", samalm_argv(
                    "robot", "--config-json", str(conf), "--run", run, "--id", str(VICTIM)),
                    log_path=tmp_path / f"{run}-robot-again.log")
                t_start = time.monotonic()
                assert await ep.sim.wait(90.0) == 0, ep.logs()
                # It leaves on the episode's result, as every robot does.
                assert await again.wait(15.0) == 0, again.log_tail()
            finally:
                await ep.stop()
                if again is not None:
                    await stop_children([again])
            assert alive(c.pid for c in [*ep.children, again]) == []
    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    kinds = [(e.kind, e.robot) for e in rec.events if e.kind.startswith("robot_")]
    failed_step = next(e.step for e in rec.events if e.kind == "robot_failed")
    if not rejoin:
        assert kinds == [("robot_failed", VICTIM)]
        assert rec.metrics.failed_robots == 1
        assert all(str(VICTIM) not in d.get("commands", {}) for d in rec.decisions
                   if d["step"] > failed_step)
        return
    assert kinds == [("robot_failed", VICTIM), ("robot_rejoined", VICTIM)], kinds
    back = next(e.step for e in rec.events if e.kind == "robot_rejoined")
    # From its rejoin on it is in the chain and commands the team's decision again.
    later = [d for d in rec.decisions if d["step"] > back + 2 and "chain" in d]
    assert later, [d["step"] for d in rec.decisions]
    for d in later:
        assert VICTIM in d["chain"], d["chain"]
        assert d["commands"][str(VICTIM)]["source"].split("+")[0] == "decision", d["commands"]
    if mode == "realtime":  # between decisions it holds the team's, as the others do
        held = [d for d in rec.decisions if d["step"] > back + 2 and not d["sim"]["decide"]]
        assert held and all(d["commands"][str(VICTIM)]["source"].split("+")[0] == "hold"
                            for d in held), [d.get("commands") for d in held]
    assert rec.metrics.failed_robots == 0  # it finished the episode navigating or arrived
    first_cmd = next(d["step"] for d in rec.decisions
                     if d["step"] >= back and str(VICTIM) in d.get("commands", {}))
    figure(f"rejoin ({mode}): steps from the kill to robot_failed, to robot_rejoined",
           f"{failed_step - kill_step}, {back - kill_step}")
    figure(f"rejoin ({mode}): steps from robot_rejoined to its first command", first_cmd - back)
    figure(f"rejoin ({mode}): seconds from the kill to the new process",
           round(t_start - t_kill, 2))
