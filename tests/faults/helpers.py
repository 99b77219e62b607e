"""Real processes for fault tests: one episode's sim and robots started by PID, and /proc probes.

Everything here starts processes with :func:`samalm.runtime.procs.start_child` (own process
group, log file) and stops only those, by PID. The probes read ``/proc`` of our own children.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import msgspec

from samalm.config import Config, ZenohConfig, load_config
from samalm.runtime.launcher import write_config_json
from samalm.runtime.procs import Child, samalm_argv, start_child, stop_children

CLK = os.sysconf("SC_CLK_TCK")


class Episode:
    """The sim and robot processes of one episode in namespace ``run`` (not yet awaited)."""

    def __init__(self, cfg: Config, run: str, connect: list[str], tmp: Path, *, seed: int = 0,
                 env: dict[str, str] | None = None,
                 robot_wrap: dict[int, tuple[list[str], list[str]]] | None = None) -> None:
        self.cfg = msgspec.structs.replace(
            cfg, zenoh=msgspec.structs.replace(cfg.zenoh, mode="client", connect=list(connect)))
        self.run = run
        self.tmp = tmp
        self.seed = seed
        self.env = env
        # robot id -> (argv prefix, extra flags): (["ip", "netns", "exec", NS], ["--connect", EP])
        self.robot_wrap = robot_wrap or {}
        self.record_path = tmp / f"{run}.msgpack"
        self.sim: Child | None = None
        self.robots: list[Child] = []

    def start(self) -> Episode:
        conf = write_config_json(self.cfg, self.tmp / f"{self.run}.config.json")
        common = ["--config-json", str(conf), "--run", self.run]
        self.sim = start_child("sim", samalm_argv("sim", *common, "--seed", str(self.seed),
                                                  "--record", str(self.record_path)),
                               log_path=self.tmp / f"{self.run}-sim.log", env=self.env)
        self.robots = [
            start_child(f"robot{i}", [*self.robot_wrap.get(i, ([], []))[0], *samalm_argv(
                "robot", *common, "--id", str(i), *self.robot_wrap.get(i, ([], []))[1])],
                log_path=self.tmp / f"{self.run}-robot{i}.log", env=self.env)
            for i in range(self.cfg.sim.robots)
        ]
        return self

    @property
    def children(self) -> list[Child]:
        return [c for c in [self.sim, *self.robots] if c is not None]

    async def stop(self) -> None:
        await stop_children(self.children)

    def logs(self) -> str:
        return "\n".join(f"--- {c.name}\n{c.log_tail(15)}" for c in self.children)


def short_config(preset: str = "fov360_h5_r3", *overrides: str) -> Config:
    return load_config(preset, overrides=list(overrides))


async def wait_state(connect: list[str], run: str, step: int, timeout_s: float = 60.0) -> float:
    """Wait until the sim of ``run`` published the state after ``step``; returns monotonic t."""
    from samalm.runtime.keys import Keys
    from samalm.runtime.messages import Codec, StateMsg
    from samalm.runtime.transport import Transport

    t = await Transport.open(ZenohConfig(connect=list(connect)))
    codec = Codec()
    reached = asyncio.Event()

    def on_state(key: str, payload: bytes) -> None:
        m = codec.decode(payload, (StateMsg,))
        if m is not None and m.step >= step:
            reached.set()

    try:
        t.subscribe(Keys(run).state, on_state)
        await asyncio.wait_for(reached.wait(), timeout_s)
        return time.monotonic()
    finally:
        await t.close()


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (0.0 once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLK


def rss_kib(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except FileNotFoundError:
        pass
    return 0


def open_fds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except FileNotFoundError:
        return 0


def sockets(pid: int) -> int:
    n = 0
    with contextlib.suppress(FileNotFoundError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                if os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:"):
                    n += 1
    return n


def threads(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/task"))
    except FileNotFoundError:
        return 0


def descendants(pid: int) -> list[int]:
    """Every living (non-zombie) process below ``pid``."""
    kids: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if stat[0] != "Z":
            kids.setdefault(int(stat[1]), []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        for k in kids.get(todo.pop(), []):
            out.append(k)
            todo.append(k)
    return out


def alive(pids: Iterable[int]) -> list[int]:
    out = []
    for p in pids:
        try:
            if Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                out.append(p)
        except OSError:
            pass
    return out


def established_to(port: int) -> int:
    """TCP connections (either direction) involving local port ``port`` on loopback."""
    n = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(FileNotFoundError):
            for line in Path(table).read_text().splitlines()[1:]:
                parts = line.split()
                local, remote, state = parts[1], parts[2], parts[3]
                if state == "01" and (int(local.split(":")[1], 16) == port
                                      or int(remote.split(":")[1], 16) == port):
                    n += 1
    return n


def step_commands(rec: Any) -> dict[int, dict[str, Any]]:
    """step -> its decision dict."""
    return {d["step"]: d for d in rec.decisions}


class StateWatcher:
    """A separate client session that timestamps every ``sim/state`` of one run."""

    def __init__(self, connect: list[str], run: str) -> None:
        self.connect = list(connect)
        self.run = run
        self.states: list[tuple[float, Any]] = []  # (monotonic time, StateMsg)
        self._t: Any = None
        self._event = asyncio.Event()

    async def __aenter__(self) -> StateWatcher:
        from samalm.runtime.keys import Keys
        from samalm.runtime.messages import Codec, StateMsg
        from samalm.runtime.transport import Transport

        self._t = await Transport.open(ZenohConfig(connect=self.connect))
        codec = Codec()

        def on_state(key: str, payload: bytes) -> None:
            m = codec.decode(payload, (StateMsg,))
            if m is not None:
                self.states.append((time.monotonic(), m))
                self._event.set()

        self._t.subscribe(Keys(self.run).state, on_state)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._t.close()

    async def wait_step(self, step: int, timeout_s: float = 60.0) -> Any:
        """The first state with ``step >= step`` (TimeoutError after ``timeout_s``)."""
        end = time.monotonic() + timeout_s
        while True:
            for _, m in self.states:
                if m.step >= step:
                    return m
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no state of step {step} within {timeout_s} s")
            self._event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._event.wait(), min(left, 0.5))

    def first_after(self, t: float) -> tuple[float, Any] | None:
        return next(((ts, m) for ts, m in self.states if ts > t), None)

    def gaps_after(self, t: float) -> list[float]:
        """Seconds between consecutive states from the first one before ``t`` on."""
        times = [ts for ts, _ in self.states]
        before = [x for x in times if x <= t]
        seq = ([before[-1]] if before else []) + [x for x in times if x > t]
        return [b - a for a, b in itertools.pairwise(seq)]


def with_llm(cfg: Config, url: str) -> Config:
    return msgspec.structs.replace(cfg, llm=msgspec.structs.replace(cfg.llm, base_url=url))
