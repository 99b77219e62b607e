"""The simulator dies (SIGKILL) mid-episode: the robots notice through liveliness, wait
``runtime.sim_wait_s`` for it to come back, then exit cleanly (status 0), without spinning."""

from __future__ import annotations

import signal
import time

import pytest

from tests.faults.helpers import Episode, StateWatcher, alive, cpu_seconds, short_config

pytestmark = pytest.mark.slow

SIM_WAIT = 2.0


async def test_robots_exit_after_sim_wait_when_the_simulator_is_killed(router, tmp_path, figure):
    cfg = short_config("fov360_h5_r3", "method=goal", "sim.time_limit=60",
                       f"runtime.sim_wait_s={SIM_WAIT}", "runtime.mode=realtime",
                       "runtime.realtime_rate=1.0")
    ep = Episode(cfg, "fz-simdeath", router, tmp_path)
    async with StateWatcher(router, ep.run) as w:
        ep.start()
        try:
            await w.wait_step(4, 90.0)
            cpu0 = {r.pid: cpu_seconds(r.pid) for r in ep.robots}
            t_kill = time.monotonic()
            ep.sim.signal(signal.SIGKILL)
            exits, cpu = [], []
            for r in ep.robots:
                last = cpu_seconds(r.pid)
                while r.alive() and time.monotonic() - t_kill < SIM_WAIT + 10:
                    last = max(last, cpu_seconds(r.pid))
                    await r.wait(0.05)
                assert await r.wait(0.1) == 0, r.log_tail()
                exits.append(time.monotonic() - t_kill)
                cpu.append(last - cpu0[r.pid])
        finally:
            await ep.stop()
    assert alive(c.pid for c in ep.children) == []
    assert all(SIM_WAIT - 0.2 < t < SIM_WAIT + 2.0 for t in exits), exits
    # Waiting is one timer (set when the token went), not a poll: well under 10% of one core.
    assert all(c < 0.1 * (SIM_WAIT + 2.0) for c in cpu), cpu
    for r in ep.robots:
        assert "sim_gone" in r.log_tail(50)
    figure("robot exit after sim SIGKILL (s), sim_wait_s=2", [round(t, 2) for t in exits])
    figure("robot CPU while waiting for the dead sim (s)", [round(c, 3) for c in cpu])
