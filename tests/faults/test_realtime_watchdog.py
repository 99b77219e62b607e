"""Real time: a stalled LLM or a frozen robot costs fallback steering, not a stale velocity.

Real processes: a router, the fake LLM (TEST DOUBLE, 50 ms per answer, scripted to hang), the
simulator and three robots at 4 Hz with ``decision_period = "auto"``. The simulator's command
watchdog (``runtime.command_max_age_s``, 1 s = 4 ticks) replaces a command answering an
observation older than that by the fallback on the tick's own observation
(``sim_expired`` in the record), and no decision gets a longer budget.
"""

from __future__ import annotations

import signal
import time

import pytest

from samalm.benchmarks.realtime import tick_rows
from samalm.sim.records import read_record
from tests.faults.helpers import Episode, StateWatcher, alive, short_config, with_llm
from tests.helpers.llm_servers import fake_llm_server, fake_script

pytestmark = pytest.mark.slow

TICK_S = 0.25
MAX_AGE_S = 1.0
MAX_TICKS = 4
# The deadlines are the defaults (a hung call is cut at llm.timeout_s, 20 s, the round's 30 s
# or the step's 60 s), as a team configured for lock step and switched to real time has them.
REALTIME = ["method=samalm", "sim.time_limit=8.0", "sim.circle_radius=8.0",
            "runtime.mode=realtime", "runtime.decision_period=auto"]


def executed(rec) -> list:
    """The record's ticks after step 0 (what each robot executed, and how old it was)."""
    return [t for t in tick_rows(rec) if t.step > 0]


def ended(rec) -> str:
    hits = [f"{e.kind} at step {e.step}" for e in rec.events if e.kind.startswith("collision")]
    return ", ".join(hits) or f"no collision in {rec.decisions[-1]['step'] + 1} steps"


async def run_stalled(router, tmp_path, run: str, *extra: str):
    """An episode whose LLM answers the first 3 decisions (3 calls each), then hangs."""
    cfg = short_config("fov360_h5_r3", *REALTIME, *extra)
    with fake_llm_server(latency=0.05, slow_s=60.0) as url:
        fake_script(url, ["none"] * 9 + ["slow"] * 300)
        ep = Episode(with_llm(cfg, url), run, router, tmp_path)
        ep.start()
        try:
            assert await ep.sim.wait(120.0) == 0, ep.logs()
        finally:
            await ep.stop()
        assert alive(c.pid for c in ep.children) == []
    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    return rec, ep


async def test_a_stalled_llm_server_in_real_time(router, tmp_path, figure):
    """Without a limit the team runs the last answered decision to the episode's end (a hung
    call is cut after llm.timeout_s, 20 s); with 1 s, no executed command is older than 4
    ticks, the LLM is tried again every decision and the simulator steers by the fallback in
    between."""
    rec, _ = await run_stalled(router, tmp_path, "fz-stall-nolimit")
    rows = executed(rec)
    # The last answer came at about the third tick; every robot still runs it at the last
    # (the episode may end early: a robot steering by it can run into a human).
    assert rows[-1].step >= 10 and min(rows[-1].ages.values()) >= rows[-1].step - 5, rows[-1]
    assert not any(d.get("sim_expired") for d in rec.decisions)
    figure("LLM hung, no limit: oldest command executed (ticks)",
           max(a for t in rows for a in t.ages.values()))
    figure("LLM hung, no limit: how the episode ended", ended(rec))

    rec, ep = await run_stalled(router, tmp_path, "fz-stall-limit",
                                f"runtime.command_max_age_s={MAX_AGE_S}")
    rows = executed(rec)
    ages = [a for t in rows for a in t.ages.values()]
    assert ages and max(ages) <= MAX_TICKS, ages
    expired = [(t.step, r) for t in rows for r, s in t.sources.items() if s == "sim_expired"]
    assert len(expired) >= 6, expired
    for d in rec.decisions:  # every expired command was past the limit, and not executed
        for r, e in (d.get("sim_expired") or {}).items():
            assert e["age"] is None or e["age"] > MAX_TICKS, e
            assert r not in d.get("commands", {})
    decided = sum(t.decide for t in rows)
    cut = sum(t.proposals.get("timeout", 0) for t in rows)
    assert decided >= 5 and cut >= 9, (decided, cut)
    assert "command_expired" in ep.sim.log_tail(200)
    figure("LLM hung, 1 s limit: oldest command executed (ticks)", max(ages))
    figure("LLM hung, 1 s limit: robot-ticks on the simulator's fallback",
           f"{len(expired)} of {sum(len(t.sources) for t in rows)}")
    figure("LLM hung, 1 s limit: decisions started, proposals cut", f"{decided}, {cut}")
    figure("LLM hung, 1 s limit: how the episode ended", ended(rec))


async def test_a_frozen_robot_in_real_time(router, tmp_path, figure):
    """A robot SIGSTOPped for 12 ticks (its token stays, within the 10 s lease): its last
    command expires after 4 ticks and the simulator steers it by the fallback; once it has been
    unheard for longer than a decision may take, the others decide without it, every tick;
    once SIGCONTed it is heard, and back in their chain."""
    cfg = short_config("fov360_h5_r3", *REALTIME, f"runtime.command_max_age_s={MAX_AGE_S}",
                       "runtime.step_deadline_s=2.0")
    run = "fz-freeze"
    victim = 1
    with fake_llm_server(latency=0.05) as url:
        ep = Episode(with_llm(cfg, url), run, router, tmp_path)
        async with StateWatcher(router, run) as w:
            ep.start()
            try:
                st = await w.wait_step(6, 90.0)
                frozen_at = st.step
                ep.robots[victim].signal(signal.SIGSTOP)
                t0 = time.monotonic()
                st = await w.wait_step(frozen_at + 12, 30.0)
                ep.robots[victim].signal(signal.SIGCONT)
                thawed_at = st.step
                figure("freeze: seconds stopped", round(time.monotonic() - t0, 2))
                assert await ep.sim.wait(90.0) == 0, ep.logs()
            finally:
                ep.robots[victim].signal(signal.SIGCONT)
                await ep.stop()
            assert alive(c.pid for c in ep.children) == []
    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    assert not [e for e in rec.events if e.kind == "robot_failed"]
    rows = executed(rec)
    ages = [a for t in rows for a in t.ages.values()]
    assert ages and max(ages) <= MAX_TICKS, ages
    # (A state names the step after the tick; the thawed robot answers within the tick in
    # flight at SIGCONT, so the freeze's last expired tick is the one before.)
    during = [t for t in rows if frozen_at + MAX_TICKS + 2 <= t.step < thawed_at - 1]
    assert during and all(t.sources.get(victim) == "sim_expired" for t in during), \
        [(t.step, t.sources) for t in rows]
    # Unheard for longer than a decision may take (1 s budget + 0.3 s grace + a tick), the
    # frozen robot leaves the roster: the others' chain and the pacer stop waiting for it.
    silent = [d["step"] for d in rec.decisions if victim in d.get("sim", {}).get("silent", [])]
    assert silent, [d.get("sim") for d in rec.decisions]
    silent_at = silent[0]
    assert silent_at - frozen_at <= 9, (frozen_at, silent_at)
    team = [d for d in rec.decisions if silent_at <= d["step"] < thawed_at - 1 and "chain" in d]
    assert team and all(d["chain"] == [0, 2] for d in team), [d.get("chain") for d in team]
    for other in (0, 2):
        alone = [t for t in rows if silent_at + 1 <= t.step < thawed_at - 1]
        assert alone and all(t.sources.get(other) != "sim_expired"
                             and t.ages.get(other, 99) <= 1 for t in alone), \
            (other, [(t.step, t.ages, t.sources) for t in alone])
        assert all(t.sources.get(other) != "sim_expired" for t in rows
                   if t.step < frozen_at - 1), other
    # Heard again after SIGCONT: back in the team's chain.
    assert any(victim in d.get("chain", []) for d in rec.decisions if d["step"] > thawed_at)
    figure("freeze: ticks from the stop until the team stopped waiting for it",
           silent_at - frozen_at)
    stopped = [t for t in rows if frozen_at <= t.step < thawed_at - 1]
    figure("freeze: the others' robot-ticks on the simulator's fallback while it was stopped",
           f"{sum(t.sources.get(o) == 'sim_expired' for t in stopped for o in (0, 2))} of "
           f"{2 * len(stopped)}")
    first = min(t.step for t in rows if t.sources.get(victim) == "sim_expired")
    after = [t for t in rows if t.step > thawed_at + 8]
    assert after and all(t.sources.get(victim) != "sim_expired" for t in after), \
        [(t.step, t.sources) for t in rows]
    figure("freeze: ticks from the stop to the simulator's fallback", first - frozen_at)
    figure("freeze: robot-ticks on the simulator's fallback",
           sum(t.sources.get(victim) == "sim_expired" for t in rows))
