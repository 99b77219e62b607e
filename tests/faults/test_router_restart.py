"""The Zenoh router dies and comes back on the same port mid-episode: the run degrades (late
robots get the configured fallback) and recovers once the clients reconnect; nobody is
declared failed for the router's outage."""

from __future__ import annotations

import asyncio
import signal
import time

import pytest

from samalm.runtime.procs import free_port, samalm_argv, start_child, stop_children, wait_port
from samalm.sim.records import read_record
from tests.faults.helpers import Episode, StateWatcher, alive, short_config

pytestmark = pytest.mark.slow

DEADLINE = 1.0
OUTAGE = 1.0


def _router(port: int, log):
    child = start_child("router", samalm_argv("router", "--listen", f"tcp/127.0.0.1:{port}"),
                        log_path=log)
    assert wait_port("127.0.0.1", port, 20.0), child.log_tail()
    return child


async def test_router_restart_mid_episode_degrades_then_recovers(tmp_path, figure):
    port = free_port()
    connect = [f"tcp/127.0.0.1:{port}"]
    routers = [_router(port, tmp_path / "router1.log")]
    cfg = short_config("fov360_h5_r3", "method=goal", "sim.time_limit=5.0",
                       f"runtime.step_deadline_s={DEADLINE}")
    ep = Episode(cfg, "fz-router", connect, tmp_path)
    try:
        async with StateWatcher(connect, ep.run) as w:
            ep.start()
            await w.wait_step(4, 90.0)
            routers[0].signal(signal.SIGKILL)
            await routers[0].wait(5.0)
            t_down = time.monotonic()
            await asyncio.sleep(OUTAGE)
            routers.append(_router(port, tmp_path / "router2.log"))
            t_up = time.monotonic()
            assert await ep.sim.wait(120.0) == 0, ep.logs()
            for r in ep.robots:
                assert await r.wait(10.0) == 0, r.log_tail()
    finally:
        await ep.stop()
        await stop_children(routers)
    assert alive(c.pid for c in [*ep.children, *routers]) == []
    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    assert [e for e in rec.events if e.kind == "robot_failed"] == []
    degraded = [d["step"] for d in rec.decisions
                if d["sim_fallback"] or d["missing"] or len(d["commands"]) < len(rec.robot_types)]
    full = [d["step"] for d in rec.decisions if sorted(d["commands"]) == ["0", "1", "2"]
            and not d["sim_fallback"]]
    assert full and max(full) > max(degraded, default=-1), (degraded, full)
    first_full = min(s for s in full if s > max(degraded, default=-1))
    t_full = next((t for t, m in w.states if m.step > first_full), None)
    figure("router restart: outage (s)", round(t_up - t_down, 2))
    if t_full is not None:
        figure("router restart: first full step done after router up (s)",
               round(t_full - t_up, 2))
    figure("router restart: degraded steps", degraded)
    figure("router restart: steps", rec.metrics.steps)
