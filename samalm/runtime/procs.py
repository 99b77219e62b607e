"""Child processes and signals: start roles as subprocesses, stop them (SIGTERM, then SIGKILL).

Only processes started here are ever signalled, each by its own PID (and its own process
group, so a role's own children go with it).
"""

from __future__ import annotations

import asyncio
import contextlib
import faulthandler
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = [
    "FORCED_EXIT_S",
    "Child",
    "arm_forced_exit",
    "free_port",
    "install_stop_signals",
    "samalm_argv",
    "start_child",
    "stop_children",
    "wait_port",
]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (bind port 0)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def wait_port(host: str, port: int, timeout_s: float) -> bool:
    """True once ``host:port`` accepts a TCP connection."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def samalm_argv(*args: str) -> list[str]:
    """``python -m samalm.cli ...`` with this interpreter (works without the console script)."""
    return [sys.executable, "-m", "samalm.cli", *args]


class Child:
    """A started subprocess with a name, its log file and stop helpers."""

    def __init__(self, name: str, proc: subprocess.Popen[bytes], log_path: Path | None) -> None:
        self.name = name
        self.proc = proc
        self.log_path = log_path
        self._pidfd: int | None = None
        self._pidfd_watched = False

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)

    async def wait(self, timeout_s: float | None = None) -> int | None:
        """The exit status, or None if still running after ``timeout_s``.

        Woken by the kernel (a pidfd in the event loop) rather than polling: the launcher
        waits on its simulator for a whole run, and a 50 Hz poll cost 7 ms of CPU a second
        on the cores the run itself needs. Without pidfds (Linux < 5.3) it polls.
        """
        if self.proc.poll() is not None:
            self._close_pidfd()
            return self.proc.returncode
        fd = self._pidfd_or_none()
        if fd is None or self._pidfd_watched:
            return await self._poll(timeout_s)  # (one reader per fd: a second waiter polls)
        loop = asyncio.get_running_loop()
        exited = loop.create_future()
        loop.add_reader(fd, lambda: exited.done() or exited.set_result(None))
        self._pidfd_watched = True
        try:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout_s):
                    await exited
        finally:
            loop.remove_reader(fd)
            self._pidfd_watched = False
        if self.proc.poll() is None:
            return None
        self._close_pidfd()
        return self.proc.returncode

    def _close_pidfd(self) -> None:
        if self._pidfd is not None:
            os.close(self._pidfd)
            self._pidfd = None

    def _pidfd_or_none(self) -> int | None:
        if self._pidfd is None and hasattr(os, "pidfd_open"):
            with contextlib.suppress(OSError):
                self._pidfd = os.pidfd_open(self.proc.pid)
        return self._pidfd

    async def _poll(self, timeout_s: float | None) -> int | None:
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while self.proc.poll() is None:
            if end is not None and time.monotonic() >= end:
                return None
            await asyncio.sleep(0.02)
        return self.proc.returncode

    def log_tail(self, n: int = 20) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        lines = self.log_path.read_text(errors="replace").splitlines()
        return "\n".join(lines[-n:])


# Runs in the child before it becomes ``argv``: ask the kernel for SIGTERM when the parent
# dies (Linux PR_SET_PDEATHSIG = 1; kept across execve), so that a launcher killed with
# SIGKILL leaks no router, simulator or robot. The PID stays the child's.
_ORPHAN_GUARD = (
    "import ctypes, os, sys\n"
    "try:\n"
    "    ctypes.CDLL(None, use_errno=True).prctl(1, 15, 0, 0, 0)\n"
    "except Exception:\n"
    "    pass\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit(143)\n"
    "os.execvp(sys.argv[2], sys.argv[2:])\n"
)


def start_child(
    name: str,
    argv: Sequence[str],
    *,
    log_path: Path | None = None,
    env: dict[str, str] | None = None,
    orphan_guard: bool = True,
) -> Child:
    """Start ``argv`` in its own process group, stdout+stderr to ``log_path`` (or discarded).

    With ``orphan_guard`` (Linux) the child gets SIGTERM when this process dies, even by
    SIGKILL. (The kernel ties this to the thread that started the child: start children from
    a thread that lives as long as they should.)
    """
    full_env = dict(os.environ)
    full_env.setdefault("PYTHONUNBUFFERED", "1")
    if env:
        full_env.update(env)
    cmd = list(argv)
    if orphan_guard and sys.platform.startswith("linux"):
        cmd = [sys.executable, "-S", "-c", _ORPHAN_GUARD, str(os.getpid()), *cmd]
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
    try:
        proc = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=full_env, start_new_session=True,
        )
    finally:
        if log_path:
            out.close()  # type: ignore[union-attr]
    return Child(name, proc, log_path)


async def stop_children(children: Sequence[Child], grace_s: float = 3.0) -> None:
    """SIGTERM every child still running, SIGKILL those left after ``grace_s``; reap all."""
    for c in children:
        c.signal(signal.SIGTERM)
    end = time.monotonic() + grace_s
    for c in children:
        await c.wait(max(0.0, end - time.monotonic()))
    for c in children:
        if c.alive():
            c.signal(signal.SIGKILL)
    for c in children:
        await c.wait(2.0)


# How long a role may take to finish after a stop signal before it exits anyway. The launcher
# escalates to SIGKILL after its own 3 s, but an orphan (its launcher SIGKILLed: the kernel's
# parent-death SIGTERM), a container or a unit file may have nobody who does.
FORCED_EXIT_S = 10.0
_forced_exit_armed = False


def arm_forced_exit(grace_s: float = FORCED_EXIT_S) -> None:
    """Exit (status 1) ``grace_s`` from the first call unless the process has ended by then,
    after writing every thread's stack to stderr (the role's log), so a shutdown that hangs
    says where.

    faulthandler's watchdog is a C thread: it fires even while the main thread is stuck in
    native code holding the GIL, where a Python timer thread would wait forever. Later calls
    do not move the deadline.
    """
    global _forced_exit_armed
    if _forced_exit_armed:
        return
    with contextlib.suppress(Exception):  # stderr without a file descriptor: no watchdog
        faulthandler.dump_traceback_later(grace_s, exit=True, file=sys.stderr)
        _forced_exit_armed = True


def install_stop_signals(loop: asyncio.AbstractEventLoop,
                         stop: asyncio.Event | Callable[[], object], *,
                         forced_exit_s: float | None = FORCED_EXIT_S) -> None:
    """SIGTERM and SIGINT set ``stop``, or call it (a role then finishes its ``finally``
    blocks); with ``forced_exit_s``, the process exits that long after the first signal even
    if those blocks hang (:func:`arm_forced_exit`)."""
    inner = stop.set if isinstance(stop, asyncio.Event) else stop

    def handler() -> None:
        if forced_exit_s is not None:
            arm_forced_exit(forced_exit_s)
        inner()

    for sig in (signal.SIGTERM, signal.SIGINT):
        # Not possible outside the main thread; the role then relies on its own checks.
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, handler)
