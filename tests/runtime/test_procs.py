"""Child processes: waiting on one is woken by its exit, bounded by the timeout, and leaks
no file descriptor (the wait holds a pidfd while the child runs)."""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import time

from samalm.runtime.procs import start_child, stop_children

SLEEPER = "import sys, time; time.sleep(float(sys.argv[1])); sys.exit(int(sys.argv[2]))"


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


async def test_wait_times_out_then_sees_the_exit_status(tmp_path):
    before = _fds()
    child = start_child("sleeper", [sys.executable, "-c", SLEEPER, "1.5", "3"],
                        log_path=tmp_path / "s.log")
    try:
        t0 = time.monotonic()
        assert await child.wait(0.3) is None
        waited = time.monotonic() - t0
        assert 0.25 <= waited < 1.2, waited
        assert await child.wait(30.0) == 3
        assert time.monotonic() - t0 < 10.0
        assert await child.wait(0.1) == 3  # an exited child answers at once, again
    finally:
        await stop_children([child])
    assert _fds() == before


async def test_wait_sees_a_kill_and_an_already_reaped_child(tmp_path):
    before = _fds()
    child = start_child("sleeper", [sys.executable, "-c", SLEEPER, "60", "0"],
                        log_path=tmp_path / "s.log")
    try:
        assert await child.wait(0.2) is None
        os.kill(child.pid, signal.SIGKILL)
        assert await child.wait(10.0) == -signal.SIGKILL
        other = start_child("quick", [sys.executable, "-c", SLEEPER, "0", "5"],
                            log_path=tmp_path / "q.log")
        other.proc.wait()  # reaped before anybody awaits it
        assert await other.wait(1.0) == 5
    finally:
        await stop_children([child])
    assert _fds() == before


async def test_two_waiters_on_one_child_both_see_its_exit(tmp_path):
    child = start_child("sleeper", [sys.executable, "-c", SLEEPER, "0.5", "4"],
                        log_path=tmp_path / "s.log")
    try:
        first, second = await asyncio.wait_for(
            asyncio.gather(child.wait(30.0), child.wait(30.0)), 20.0)
        assert first == second == 4
    finally:
        await stop_children([child])
