"""CPU time and run-queue wait of the runtime's processes per step (Linux ``/proc``).

On a shared 2-core VM a step's wall time is mostly *waiting for a core*: every chain hop wakes
another process, which then waits in the run queue behind everybody else's work. Wall time
alone cannot tell that from slow code, so the benchmarks also sample, for every descendant
process of the benchmark, ``/proc/<pid>/schedstat``: nanoseconds on a CPU and nanoseconds
runnable but waiting for one. Summed per role (router, llm, sim, robot) over the steps of a
window and divided by the steps, that is the framework's CPU cost per step (load-independent)
and the scheduling delay it suffered (load-dependent).

The window is placed on the record's absolute wall stamps: the leader's first decision hop of
each step (``decisions[i]["commands"][r]["hops"]``), available with 2 robots or more.

:func:`role_of` and :func:`window_cost` are pure:

>>> role_of(["python", "-m", "samalm.cli", "robot", "--id", "3"])
'robot'
>>> role_of(["python", "-m", "samalm.cli", "llm", "fake", "--port", "1"])
'llm'
>>> role_of(["python", "-m", "samalm.llm.llama_serve", "--model", "m.gguf"])
'llm'
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

__all__ = ["CpuSampler", "decision_walls", "merge_costs", "role_of", "snapshot_at",
           "window_cost"]

ROLES = ("router", "sim", "robot", "llm")
# The embedded model's server (samalm.llm.embedded.server_command) is a module, not a role word.
_LLM_SERVERS = ("samalm.llm.llama_serve", "llama_cpp.server")


def role_of(argv: list[str]) -> str:
    for word in argv:
        if word in ROLES:
            return word
        if word in _LLM_SERVERS:
            return "llm"
    return "other"


def _rss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)
    except (OSError, ValueError, IndexError):
        return 0


def _count(path: str) -> int:
    """Entries of a /proc directory (a process's open files, or its threads)."""
    try:
        return len(os.listdir(path))
    except OSError:
        return 0


def _argv(pid: int) -> list[str]:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return [p.decode(errors="replace") for p in f.read().split(b"\0") if p]
    except OSError:
        return []


class _ThreadStats:
    """Open ``schedstat`` and ``children`` files of every thread of one process, re-read with
    ``pread``.

    Opening each file, and listing the process's threads, on every sample made the sampler
    itself cost 61 ms of CPU a second with 5 robots and 154 ms with 20 (12 threads per
    process), on the same two cores as the processes it measures; ``pread`` on an open
    procfs file reads the current figures without either.
    """

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.fds: dict[str, tuple[int, int]] = {}  # tid -> (schedstat, children)
        self.refresh()

    def refresh(self) -> bool:
        """Open the threads started since the last call; False once the process is gone."""
        try:
            tids = os.listdir(f"/proc/{self.pid}/task")
        except OSError:
            return False
        for tid in tids:
            if tid not in self.fds:
                try:
                    stat = os.open(f"/proc/{self.pid}/task/{tid}/schedstat", os.O_RDONLY)
                except OSError:
                    continue  # a thread that just ended
                try:
                    kids = os.open(f"/proc/{self.pid}/task/{tid}/children", os.O_RDONLY)
                except OSError:
                    os.close(stat)
                    continue
                self.fds[tid] = (stat, kids)
        return True

    def read(self) -> tuple[int, int] | None:
        """Summed over the process's threads (zenoh's work runs on its own threads)."""
        on_cpu = waiting = 0
        alive = False
        for tid, (fd, _) in list(self.fds.items()):
            try:
                c, w, _ = os.pread(fd, 128, 0).split()
            except (OSError, ValueError):
                self._drop(tid)  # a thread that ended (its time leaves the sum, as before)
                continue
            alive = True
            on_cpu += int(c)
            waiting += int(w)
        return (on_cpu, waiting) if alive else None

    def children(self) -> list[int]:
        out: list[int] = []
        for tid, (_, fd) in list(self.fds.items()):
            try:
                out += [int(x) for x in os.pread(fd, 65536, 0).split()]
            except (OSError, ValueError):
                self._drop(tid)
        return out

    def _drop(self, tid: str) -> None:
        for fd in self.fds.pop(tid):
            os.close(fd)

    def close(self) -> None:
        for tid in list(self.fds):
            self._drop(tid)


class CpuSampler:
    """Samples every descendant's schedstat every ``period_s`` on a daemon thread.

    The process tree and each process's threads are re-listed every ``refresh_s`` (and the
    resident sets read then); between, a sample only re-reads open files.
    """

    def __init__(self, period_s: float = 0.02, refresh_s: float = 0.25,
                 series: bool = False) -> None:
        self.period_s = period_s
        self.refresh_s = refresh_s
        self.roles: dict[int, str] = {}
        self.rss_kib: dict[int, int] = {}  # the largest resident set seen, per pid
        # With ``series``, each refresh also appends (wall time, {pid: (rss KiB, open fds,
        # threads)}): what a soak reads for growth (benchmarks.soak).
        self.series: list[tuple[float, dict[int, tuple[int, int, int]]]] | None = (
            [] if series else None)
        # (wall time, {pid: (cpu_ns, wait_ns)}); a pid missing from a sample has exited.
        self.samples: list[tuple[float, dict[int, tuple[int, int]]]] = []
        self._procs: dict[int, _ThreadStats] = {}
        self._me: _ThreadStats | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="cpu-sampler", daemon=True)
        self.available = os.path.exists("/proc/self/schedstat")

    def __enter__(self) -> CpuSampler:
        if self.available:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for stats in [*self._procs.values(), *([self._me] if self._me else [])]:
            stats.close()
        self._procs.clear()
        self._me = None

    def _refresh(self) -> None:
        if self._me is None:
            self._me = _ThreadStats(os.getpid())
        self._me.refresh()
        todo = self._me.children()
        seen: set[int] = set()
        snap: dict[int, tuple[int, int, int]] = {}
        while todo:
            pid = todo.pop()
            seen.add(pid)
            stats = self._procs.get(pid)
            if stats is None:
                stats = self._procs[pid] = _ThreadStats(pid)
            elif not stats.refresh():
                continue
            rss = _rss_kib(pid)
            if rss > self.rss_kib.get(pid, 0):
                self.rss_kib[pid] = rss
            if self.series is not None and rss:
                snap[pid] = (rss, _count(f"/proc/{pid}/fd"), _count(f"/proc/{pid}/task"))
            if self.roles.get(pid, "other") == "other":
                # Seen between fork and exec, a child still shows the parent's argv.
                self.roles[pid] = role_of(_argv(pid))
            todo += stats.children()
        for pid in set(self._procs) - seen:  # exited (a pid is not reused that fast)
            self._procs.pop(pid).close()
        if self.series is not None:
            self.series.append((time.time(), snap))

    def _loop(self) -> None:
        next_refresh = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_refresh:
                self._refresh()
                next_refresh = now + self.refresh_s
            snap: dict[int, tuple[int, int]] = {}
            for pid, stats in self._procs.items():
                st = stats.read()
                if st is not None:
                    snap[pid] = st
            self.samples.append((time.time(), snap))
            self._stop.wait(self.period_s)

    def cost(self, t_from: float, t_to: float, steps: int) -> dict[str, Any] | None:
        out = window_cost(self.samples, self.roles, t_from, t_to, steps)
        if out is not None:
            out["rss_mib_max"] = self.rss_by_role()
        return out

    def rss_by_role(self) -> dict[str, float]:
        """The largest resident set of one process of each role, in MiB."""
        out: dict[str, float] = {}
        for pid, kib in self.rss_kib.items():
            role = self.roles.get(pid, "other")
            out[role] = max(out.get(role, 0.0), round(kib / 1024, 1))
        return dict(sorted(out.items()))


def snapshot_at(samples: list[tuple[float, dict[int, tuple[int, int]]]], t: float
                ) -> dict[int, tuple[int, int]] | None:
    """The last sample at or before ``t`` (None before the first; pure)."""
    best = None
    for ts, snap in samples:
        if ts <= t:
            best = snap
        else:
            break
    return best


def window_cost(samples: list[tuple[float, dict[int, tuple[int, int]]]], roles: dict[int, str],
                t_from: float, t_to: float, steps: int) -> dict[str, Any] | None:
    """CPU ms and run-queue wait ms per step, per role, between two wall times (pure).

    >>> s = [(0.0, {1: (0, 0), 2: (0, 0)}), (1.0, {1: (4_000_000, 1_000_000),
    ...                                           2: (2_000_000, 6_000_000)})]
    >>> window_cost(s, {1: "robot", 2: "sim"}, 0.0, 1.0, 2)["cpu_ms_per_step"]
    {'robot': 2.0, 'sim': 1.0, 'total': 3.0}
    """
    a, b = snapshot_at(samples, t_from), snapshot_at(samples, t_to)
    if a is None or b is None or steps <= 0 or a is b:
        return None
    cpu: dict[str, float] = {}
    wait: dict[str, float] = {}
    for pid, (c1, w1) in b.items():
        if pid not in a:
            continue  # started inside the window: no baseline
        c0, w0 = a[pid]
        role = roles.get(pid, "other")
        cpu[role] = cpu.get(role, 0.0) + (c1 - c0) / 1e6
        wait[role] = wait.get(role, 0.0) + (w1 - w0) / 1e6

    def per(d: dict[str, float]) -> dict[str, float]:
        out = {k: round(v / steps, 2) for k, v in sorted(d.items())}
        out["total"] = round(sum(d.values()) / steps, 2)
        return out

    return {"cpu_ms_per_step": per(cpu), "runqueue_wait_ms_per_step": per(wait),
            "window_steps": steps}


def decision_walls(record: Any) -> dict[int, float]:
    """Step -> wall time (time.time()) of the leader's first decision hop of that step."""
    out: dict[int, float] = {}
    for d in record.decisions:
        walls = [h[4] for c in (d.get("commands") or {}).values() for h in (c.get("hops") or [])
                 if isinstance(h, list | tuple) and len(h) >= 5 and h[0] == "decision"]
        if walls:
            out[int(d.get("step", -1))] = min(walls)
    return out


def merge_costs(costs: list[dict[str, Any] | None]) -> dict[str, Any] | None:
    """Step-weighted mean of several :func:`window_cost` results (pure).

    >>> a = {"cpu_ms_per_step": {"sim": 1.0, "total": 1.0},
    ...      "runqueue_wait_ms_per_step": {"sim": 2.0, "total": 2.0}, "window_steps": 1}
    >>> b = {"cpu_ms_per_step": {"sim": 4.0, "total": 4.0},
    ...      "runqueue_wait_ms_per_step": {"sim": 0.0, "total": 0.0}, "window_steps": 3}
    >>> merge_costs([a, None, b])["cpu_ms_per_step"]
    {'sim': 3.25, 'total': 3.25}
    """
    ok = [c for c in costs if c]
    n = sum(c["window_steps"] for c in ok)
    if not ok or n == 0:
        return None
    out: dict[str, Any] = {"window_steps": n}
    rss = [c["rss_mib_max"] for c in ok if c.get("rss_mib_max")]
    if rss:
        out["rss_mib_max"] = {r: max(x.get(r, 0.0) for x in rss)
                              for r in sorted({r for x in rss for r in x})}
    for key in ("cpu_ms_per_step", "runqueue_wait_ms_per_step"):
        roles = sorted({r for c in ok for r in c[key]})
        out[key] = {r: round(sum(c[key].get(r, 0.0) * c["window_steps"] for c in ok) / n, 2)
                    for r in roles}
    return out
