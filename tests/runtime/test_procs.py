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


# A role whose stop hangs in a busy loop (holding the GIL, as native code might): only a
# watchdog outside Python's threads can end it. GRACE becomes its forced_exit_s.
HANGS_ON_STOP = """
import asyncio
from samalm.runtime.procs import install_stop_signals

def stop_that_hangs():
    while True:
        pass

async def main():
    install_stop_signals(asyncio.get_running_loop(), stop_that_hangs,
                         forced_exit_s=GRACE)
    print("ready", flush=True)
    await asyncio.sleep(120)

asyncio.run(main())
"""


async def _start_role_that_hangs(log, grace: str):
    script = HANGS_ON_STOP.replace("GRACE", grace)
    child = start_child("hangs", [sys.executable, "-c", script], log_path=log)
    end = time.monotonic() + 30
    while "ready" not in log.read_text() and time.monotonic() < end:
        await asyncio.sleep(0.05)
    if "ready" not in log.read_text():
        await stop_children([child], grace_s=0.1)
        raise AssertionError(f"the role never got ready: {log.read_text()}")
    return child


async def test_a_stop_that_hangs_still_exits_and_logs_where(tmp_path):
    log = tmp_path / "role.log"
    child = await _start_role_that_hangs(log, "1.0")
    try:
        child.signal(signal.SIGTERM)
        assert await child.wait(30.0) == 1, log.read_text()
        text = log.read_text()
        assert "Timeout (0:00:01)!" in text
        assert "in stop_that_hangs" in text  # the stack says where the shutdown hung
    finally:
        await stop_children([child], grace_s=0.1)


async def test_without_forced_exit_a_stop_that_hangs_keeps_running(tmp_path):
    # The control: the same role with the watchdog off is still alive long after the signal,
    # so the test above measures the watchdog, not some other way out.
    child = await _start_role_that_hangs(tmp_path / "role.log", "None")
    try:
        child.signal(signal.SIGTERM)
        assert await child.wait(3.0) is None
        assert child.alive()
    finally:
        await stop_children([child], grace_s=0.1)
