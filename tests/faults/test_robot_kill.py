"""SIGKILL of a robot mid-episode: the chain re-forms within one step deadline, the simulator
records the robot as failed, the episode finishes and every process exits.

Real processes: a router, the fake LLM (TEST DOUBLE, 0.2 s per answer, so every kill lands
while LLM calls are in flight), the simulator and three robot processes.
"""

from __future__ import annotations

import signal
import time

import pytest

from samalm.runtime.chain import chain_order
from samalm.sim.records import read_record
from tests.faults.helpers import Episode, StateWatcher, alive, short_config, with_llm
from tests.helpers.llm_servers import fake_llm_server

pytestmark = pytest.mark.slow

DEADLINE = 2.0
OVERRIDES = ["method=samalm", "sim.time_limit=3.0", f"runtime.step_deadline_s={DEADLINE}",
             "runtime.round_deadline_s=1.0", "llm.timeout_s=5.0"]


@pytest.mark.parametrize("role", ["middle", "leader"])
async def test_sigkill_robot_mid_episode(router, tmp_path, figure, role):
    cfg = short_config("fov360_h5_r3", *OVERRIDES)
    run = f"fz-kill-{role}"
    with fake_llm_server(latency=0.2) as url:
        cfg = with_llm(cfg, url)
        ep = Episode(cfg, run, router, tmp_path)
        async with StateWatcher(router, run) as w:
            ep.start()
            try:
                st = await w.wait_step(3, 90.0)
                order = chain_order({r.id: (r.px, r.py) for r in st.robots}, {0, 1, 2})
                victim = order[0] if role == "leader" else order[1]
                t_kill, t_kill_wall = time.monotonic(), time.time()
                ep.robots[victim].signal(signal.SIGKILL)
                assert await ep.sim.wait(90.0) == 0, ep.logs()
                t_end = time.monotonic()
                others = [r for i, r in enumerate(ep.robots) if i != victim]
                for r in others:  # they leave on the episode result
                    assert await r.wait(10.0) == 0, r.log_tail()
                exit_s = time.monotonic() - t_end
            finally:
                await ep.stop()
            assert alive(c.pid for c in ep.children) == []
            nxt = w.first_after(t_kill)
    assert nxt is not None
    recovery = nxt[0] - t_kill
    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    failed = [e for e in rec.events if e.kind == "robot_failed"]
    assert [e.robot for e in failed] == [victim]
    assert "liveliness" in failed[0].detail
    assert rec.metrics.failed_robots == 1 and not rec.metrics.success
    k = failed[0].step
    after = [d for d in rec.decisions if d["step"] > k and "chain" in d]
    assert after, "the episode went on after the kill"
    survivors = sorted(set(order) - {victim})
    for d in after:
        assert victim not in d["chain"] and sorted(d["chain"]) == survivors
        assert sorted(d["commands"]) == [str(r) for r in survivors]
        assert d["sim_fallback"] == []
    if role == "leader":
        before = [d for d in rec.decisions if d["step"] < k and "leader" in d]
        assert before and all(d["leader"] == victim for d in before)
        assert all(d["leader"] == survivors[0] for d in after)
        # The new leader ran the global critic and the fusion itself.
        for d in after:
            r0 = d["rounds_trace"]["rounds"][0]
            assert r0["z"] is not None and r0["omega"] is not None
    # The step in flight at the kill ended within one step deadline (plus the sim's grace).
    assert recovery < DEADLINE, recovery
    kill_step = next(d for d in rec.decisions if d["step"] == k)
    fallback_steps = sum(1 for d in rec.decisions if d["sim_fallback"] or any(
        not c["source"].startswith("decision") for c in d["commands"].values()))
    figure(f"kill {role}: step in flight completed after (s)", round(recovery, 3))
    figure(f"kill {role}: sim wait in the kill step (s)", kill_step["sim"]["wait_s"])
    figure(f"kill {role}: steps with any fallback", fallback_steps)
    figure(f"kill {role}: leader(s) of the step in flight", kill_step.get("leaders"))
    hop0 = kill_step.get("decision_hop0") or []
    if hop0 and hop0[0][4] > t_kill_wall:  # the step was decided after the kill
        figure(f"kill {role}: decision of the step in flight sent after (s)",
               round(hop0[0][4] - t_kill_wall, 3))
    figure(f"kill {role}: survivors exited after the result (s)", round(exit_s, 3))


async def test_sigkill_leader_in_real_time_with_paced_decisions(router, tmp_path, figure):
    """Real time, ``decision_period = "auto"``, a 300 ms LLM at 4 Hz (a decision every other
    tick): the leader is SIGKILLed. The simulator stops waiting for it when its token goes,
    the next robot leads, and the team decides again within the LLM's own cycle and the
    chain's re-forming, not the decision's 2 s budget."""
    cfg = short_config("fov360_h5_r3", "method=samalm", "sim.time_limit=6.0",
                       "runtime.mode=realtime", "runtime.decision_period=auto",
                       f"runtime.step_deadline_s={DEADLINE}", "runtime.round_deadline_s=1.0",
                       "llm.timeout_s=5.0")
    run = "fz-kill-rt"
    with fake_llm_server(latency=0.3) as url:
        ep = Episode(with_llm(cfg, url), run, router, tmp_path)
        async with StateWatcher(router, run) as w:
            ep.start()
            try:
                st = await w.wait_step(6, 90.0)
                victim = chain_order({r.id: (r.px, r.py) for r in st.robots}, {0, 1, 2})[0]
                ep.robots[victim].signal(signal.SIGKILL)
                assert await ep.sim.wait(90.0) == 0, ep.logs()
            finally:
                await ep.stop()
            assert alive(c.pid for c in ep.children) == []
    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    failed = [e for e in rec.events if e.kind == "robot_failed"]
    assert [e.robot for e in failed] == [victim]
    survivors = sorted({0, 1, 2} - {victim})
    decide = [d["step"] for d in rec.decisions if d.get("sim", {}).get("decide")]
    led = {d["step"]: d["leader"] for d in rec.decisions if "leader" in d}
    before = [s for s in decide if led.get(s) == victim]
    after = [s for s in decide if led.get(s) == survivors[0]]
    assert before and after, (decide, led)
    gap_ticks = after[0] - before[-1]
    # Two LLM cycles (the one in flight, re-opened by the new leader) and a tick each side.
    assert gap_ticks * 0.25 < DEADLINE, (decide, led)
    # Once the victim is failed (until then its last command runs on) and the new leader
    # has decided, every command is a survivor's, and the team's.
    for d in rec.decisions:
        if d["step"] > max(after[0], failed[0].step):
            assert sorted(d["commands"]) == [str(r) for r in survivors], d["commands"]
            assert all(c["source"].split("+")[0] in ("decision", "hold")  # (+shield)
                       for c in d["commands"].values()), d["commands"]
    figure("kill leader in real time (auto): ticks from its last decision to the next",
           gap_ticks)
