"""A bounded soak: many short episodes back to back against one router and one fake LLM.

Phase 1 runs episodes the evaluation's way (a fresh simulator and robots per episode); phase 2
runs a batch through one set of long-lived simulator and robot processes. Checked: the
long-lived processes keep flat memory, open files, threads and sockets; the router is left
with exactly the Zenoh sessions it had before; nothing started is left running.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import statistics
import time
from pathlib import Path

import pytest

from samalm.config import load_config
from samalm.runtime.launcher import LocalStack, run_episode, run_episodes
from tests.faults.helpers import descendants, established_to, open_fds, rss_kib, sockets, threads

pytestmark = pytest.mark.slow

PHASE1 = 10
PHASE2 = 100  # ~10 s: enough samples after the first record to see a trend


def _shm_fds(pid: int) -> int:
    n = 0
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            n += os.readlink(fd).startswith("/dev/shm/")
    return n


def _probe(pid: int) -> dict[str, int]:
    return {"rss_kib": rss_kib(pid), "fds": open_fds(pid), "threads": threads(pid),
            "sockets": sockets(pid), "shm": _shm_fds(pid)}


async def _sample(pids_of: dict[str, int], samples: dict[str, list[int]], stop: asyncio.Event,
                  warm: asyncio.Event) -> None:
    # From the first record on: before it the batch's processes are still importing (the
    # LLM client loads its HTTP stack lazily), which is start-up, not growth.
    while not stop.is_set() and not warm.is_set():
        await asyncio.sleep(0.05)
    while not stop.is_set():
        for name, pid in pids_of.items():
            r = rss_kib(pid)
            if r:
                samples.setdefault(name, []).append(r)
        await asyncio.sleep(0.1)


async def test_soak_many_short_episodes(tmp_path, figure):
    cfg = load_config("fov360_h5_r3", overrides=["method=ablation", "sim.time_limit=2.0",
                                                 "runtime.step_deadline_s=2.0"])
    me = os.getpid()
    fds0, threads0 = open_fds(me), threads(me)
    t_start = time.monotonic()
    stack = LocalStack(cfg, "fake", log_dir=tmp_path / "stack")
    await asyncio.to_thread(stack.start)
    try:
        router, llm = stack.children[0].pid, stack.children[1].pid
        port = int(stack.connect[0].rsplit(":", 1)[1])
        sessions0 = established_to(port)
        # Phase 1: the eval's way, new processes per episode.
        rec = await run_episode(cfg, 0, run="soak-warm", llm_url=stack.llm_url,
                                connect=stack.connect, out_dir=tmp_path / "p1")
        assert rec.status == "completed", rec.error
        base = {"router": _probe(router), "llm": _probe(llm)}
        t1 = time.monotonic()
        for seed in range(1, PHASE1 + 1):
            rec = await run_episode(cfg, seed, run=f"soak-{seed}", llm_url=stack.llm_url,
                                    connect=stack.connect, out_dir=tmp_path / "p1")
            assert rec.status == "completed", rec.error
        phase1_s = time.monotonic() - t1
        after1 = {"router": _probe(router), "llm": _probe(llm)}
        assert established_to(port) == sessions0  # every episode's sessions closed
        # Phase 2: one batch, long-lived sim and robots.
        samples: dict[str, list[int]] = {}
        stop = asyncio.Event()
        pids: dict[str, int] = {"router": router, "llm": llm}

        async def find_batch() -> None:
            while not stop.is_set() and len(pids) < 6:
                for pid in descendants(me):
                    if pid in pids.values():
                        continue
                    try:
                        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                    except OSError:
                        continue
                    if b"sim" in cmd:
                        pids["sim"] = pid
                    elif b"--id" in cmd:
                        pids[f"robot{cmd[cmd.index(b'--id') + 1].decode()}"] = pid
                await asyncio.sleep(0.2)

        finder = asyncio.create_task(find_batch())
        warm = asyncio.Event()
        sampler = asyncio.create_task(_sample(pids, samples, stop, warm))
        t2 = time.monotonic()
        try:
            recs = await run_episodes(cfg, list(range(100, 100 + PHASE2)), run="soak-batch",
                                      llm_url=stack.llm_url, connect=stack.connect,
                                      out_dir=tmp_path / "p2",
                                      on_record=lambda i, rec: warm.set())
        finally:
            stop.set()
            await asyncio.gather(finder, sampler)
        phase2_s = time.monotonic() - t2
        assert [r.status for r in recs] == ["completed"] * PHASE2, [r.error for r in recs]
        assert all(r.metrics.missing_commands == 0 for r in recs)
        after2 = {"router": _probe(router), "llm": _probe(llm)}
        assert established_to(port) == sessions0
        family = descendants(me)
        assert sorted(family) == sorted([router, llm]), family  # no episode process left
    finally:
        await asyncio.to_thread(stack.stop)
    total_s = time.monotonic() - t_start
    assert descendants(me) == []
    assert open_fds(me) <= fds0 + 2 and threads(me) <= threads0 + 2  # the launcher leaks none
    growth = {}
    for name in ("router", "llm"):
        assert after2[name]["shm"] == 0, after2  # no shared-memory segment held
        for key in ("fds", "sockets"):
            assert after2[name][key] <= base[name][key] + 2, (name, key, base, after2)
        # Zenoh's runtime starts and retires pool threads on demand: bounded, not flat.
        assert after2[name]["threads"] <= base[name]["threads"] + 8, (name, base, after2)
        growth[name] = round((after2[name]["rss_kib"] - base[name]["rss_kib"]) / 1024, 1)
        assert growth[name] < 16, (name, base[name], after1[name], after2[name])
    batch_growth = {}
    assert sorted(n for n in samples if n not in ("router", "llm")) == [
        "robot0", "robot1", "robot2", "sim"], samples.keys()
    for name, rss in samples.items():
        if name in ("router", "llm"):
            continue
        assert len(rss) >= 20, (name, len(rss))  # else the trend below says nothing
        q = len(rss) // 4
        early, late = statistics.median(rss[q:2 * q]), statistics.median(rss[-q:])
        batch_growth[name] = round((late - early) / 1024, 1)
        assert late - early < 16 * 1024, (name, early, late)
    assert total_s < 240
    figure("soak: episodes (new processes / one batch)", (PHASE1 + 1, PHASE2))
    figure("soak: wall s (phase 1, phase 2, total)",
           (round(phase1_s, 1), round(phase2_s, 1), round(total_s, 1)))
    figure("soak: RSS growth MiB router/llm over both phases", growth)
    figure("soak: RSS growth MiB of batch processes (2nd quarter -> last)", batch_growth)
    figure("soak: router fds/threads/sockets before -> after",
           {k: (base["router"][k], after2["router"][k]) for k in ("fds", "threads", "sockets")})
