"""Start the processes of a run on this machine: the shared stack, and one episode at a time.

:class:`LocalStack` starts what episodes share, a Zenoh router (``samalm router``) and an LLM
server, and stops them by PID::

    with LocalStack(cfg, llm="embedded") as stack:     # or llm=None, a URL, or "fake"
        record = asyncio.run(run_episode(cfg, 0, run="ep0", llm_url=stack.llm_url,
                                         connect=stack.connect, out_dir=Path("out")))

:func:`run_episode` starts one simulator and ``sim.robots`` robot processes in namespace
``run`` against an already running router (and LLM), waits for the episode to finish, stops
every child it started (SIGTERM, then SIGKILL) and returns the record the simulator wrote.
:func:`run_episodes` does the same for a batch of seeds with one set of processes. Episodes
in distinct namespaces may run concurrently on one router. ``on_record(i, record)`` hears of
each episode of a batch as soon as the simulator has written its record, so a caller can keep
finished episodes of a batch that is later interrupted.

``out_dir`` receives ``episode_<seed>.msgpack``, the exact configuration given to the
children (``<run>.config.json``) and their logs (``logs/<run>-<role>.log``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from samalm.config import Config, ZenohConfig
from samalm.errors import ConfigError, SamalmError
from samalm.logs import get_logger
from samalm.runtime.agent import LLM_METHODS
from samalm.runtime.keys import validate_run
from samalm.runtime.procs import (
    Child,
    free_port,
    samalm_argv,
    start_child,
    stop_children,
    wait_port,
)

__all__ = ["LocalStack", "episode_timeout_s", "run_episode", "run_episodes", "write_config_json"]

log = get_logger("samalm.launcher")

# How often a running batch looks for records the simulator has finished: a stat per pending
# episode, negligible next to an episode's seconds.
_RECORD_POLL_S = 0.25

RecordFn = Callable[[int, Any], None]


class LocalStack:
    """A router and (optionally) an LLM server as child processes of this one.

    ``llm``: None (no LLM: orca/goal), ``"embedded"`` (llama.cpp with SmolLM2), ``"fake"``
    (the fake test server with ``fake_latency`` seconds per answer, ``fake_slots`` answers at
    once, 0: any number), or a base URL to use as
    is. ``llm_url`` is the URL the robots get (None without an LLM). ``llm_servers`` embedded
    servers start at ``llm_threads`` threads each (default: ``EmbeddedServer``'s), and
    ``llm_urls`` lists them all (``llm_url`` is the first).
    """

    def __init__(self, cfg: Config | None = None, llm: str | None = None, *,
                 log_dir: Path | None = None, fake_latency: float = 0.0,
                 fake_fault: str = "none", router_port: int = 0,
                 ready_timeout_s: float = 180.0, llm_servers: int = 1,
                 llm_threads: int | None = None, fake_slots: int = 0) -> None:
        if llm_servers < 1 or (llm_servers > 1 and llm != "embedded"):
            raise ConfigError("llm_servers: more than one server only for the embedded model")
        self.cfg = cfg
        self.llm = llm
        self.log_dir = log_dir
        self.fake_latency = fake_latency
        self.fake_fault = fake_fault
        self.fake_slots = fake_slots
        self.router_port = router_port
        self.ready_timeout_s = ready_timeout_s
        self.children: list[Child] = []
        self.connect: list[str] = []
        self.llm_urls: list[str] = []
        self.llm_servers = llm_servers
        self.llm_threads = llm_threads
        self._embedded: list[Any] = []

    @property
    def llm_url(self) -> str | None:
        return self.llm_urls[0] if self.llm_urls else None

    def _log(self, name: str) -> Path | None:
        if self.log_dir is None:
            return None
        self.log_dir.mkdir(parents=True, exist_ok=True)
        return self.log_dir / f"{name}.log"

    def start(self) -> LocalStack:
        try:
            port = self.router_port or free_port()
            endpoint = f"tcp/127.0.0.1:{port}"
            router = start_child("router", samalm_argv("router", "--listen", endpoint),
                                 log_path=self._log("router"))
            self.children.append(router)
            if not wait_port("127.0.0.1", port, 30.0):
                raise SamalmError(f"router did not listen on {endpoint}: {router.log_tail()}")
            self.connect = [endpoint]
            self.llm_urls = self._start_llm()
        except BaseException:
            self.stop()
            raise
        return self

    def _start_llm(self) -> list[str]:
        llm = self.llm
        if llm is None or llm == "none":
            return []
        if llm.startswith(("http://", "https://")):
            return [llm.rstrip("/")]
        if llm == "fake":
            port = free_port()
            child = start_child("llm-fake", samalm_argv(
                "llm", "fake", "--port", str(port), "--latency", str(self.fake_latency),
                "--fault", self.fake_fault, "--slots", str(self.fake_slots)),
                log_path=self._log("llm-fake"))
            self.children.append(child)
            if not wait_port("127.0.0.1", port, 30.0):
                raise SamalmError(f"fake LLM did not start: {child.log_tail()}")
            return [f"http://127.0.0.1:{port}"]
        if llm == "embedded":
            from samalm.llm.embedded import EmbeddedServer

            for i in range(self.llm_servers):
                name = "llm-embedded" if self.llm_servers == 1 else f"llm-embedded-{i}"
                self._embedded.append(EmbeddedServer(ready_timeout_s=self.ready_timeout_s,
                                                     n_threads=self.llm_threads,
                                                     log_path=self._log(name)))
                self._embedded[-1].start()
            return [srv.url for srv in self._embedded]
        raise ConfigError(f"--llm: {llm!r} is not a URL, 'embedded', 'fake' or 'none'")

    def stop(self) -> None:
        servers, self._embedded = self._embedded, []
        for srv in servers:
            srv.stop()
        children, self.children = self.children, []
        if children:
            _run_sync(stop_children(children))

    def __enter__(self) -> LocalStack:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    async def __aenter__(self) -> LocalStack:
        return await asyncio.to_thread(self.start)

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.to_thread(self.stop)


def _run_sync(coro: Any) -> None:
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        asyncio.run(coro)
        return
    # Called from inside a loop (sync API used by async code): run it on a helper thread.
    import threading

    t = threading.Thread(target=asyncio.run, args=(coro,))
    t.start()
    t.join()


def episode_timeout_s(cfg: Config, startup_s: float = 90.0) -> float:
    """An upper bound on an episode's wall time: every step may use its whole deadline."""
    steps = math.ceil(cfg.sim.time_limit / cfg.sim.dt) + 1
    if cfg.runtime.mode == "realtime":
        per_step = cfg.sim.dt * cfg.runtime.realtime_rate
    else:
        per_step = cfg.runtime.step_deadline_s * 1.05 + 0.6
    return startup_s + steps * per_step


def write_config_json(cfg: Config, path: Path) -> Path:
    """The configuration handed to the children (atomic write).

    The children need their endpoints whole, with any ``user:password@`` in them, so the
    file is 0600: readable by the user who runs them only (records get redacted ones).
    """
    from samalm.sim.records import write_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, msgspec.json.encode(msgspec.to_builtins(cfg)), mode=0o600)
    return path


async def run_episode(cfg: Config, seed: int, *, run: str, llm_url: str | None,
                      connect: list[str], out_dir: Path, timeout_s: float | None = None,
                      record_path: Path | None = None) -> Any:
    """Run episode ``seed`` in namespace ``run``; returns its ``EpisodeRecord``.

    The record is the simulator's. If the simulator produced none (it was killed, or never
    started), a record with status "crashed" and the reason is returned, so an episode is
    never silently missing.
    """
    records = await run_episodes(cfg, [seed], run=run, llm_url=llm_url, connect=connect,
                                 out_dir=out_dir, timeout_s=timeout_s,
                                 record_paths=None if record_path is None else [record_path])
    return records[0]


def process_zenoh(zcfg: ZenohConfig, connect: Sequence[str]) -> ZenohConfig:
    """The Zenoh settings of the simulator and robot processes the launcher starts.

    They connect to the stack's router. ``zenoh.mode = "peer"`` is kept: the processes then
    also open direct links to each other (found through the router's gossip), so a message
    skips the router's hop and its process wake-up, and a router that dies after start-up
    costs nothing. Anything else (the default "client", or "router") runs as a client.
    ``listen`` is cleared: the processes share one host, so each peer listens on a port of
    its own (``tcp/127.0.0.1:0``) rather than all on one configured endpoint.

    >>> z = process_zenoh(ZenohConfig(mode="peer", listen=["tcp/0.0.0.0:7448"]),
    ...                   ["tcp/127.0.0.1:7447"])
    >>> z.mode, z.connect, z.listen
    ('peer', ['tcp/127.0.0.1:7447'], [])
    >>> process_zenoh(ZenohConfig(mode="router"), []).mode
    'client'
    """
    mode = "peer" if zcfg.mode == "peer" else "client"
    return msgspec.structs.replace(zcfg, mode=mode, connect=list(connect), listen=[])


async def run_episodes(cfg: Config, seeds: list[int], *, run: str, llm_url: str | None,
                       connect: list[str], out_dir: Path, timeout_s: float | None = None,
                       record_paths: list[Path] | None = None,
                       on_record: RecordFn | None = None) -> list[Any]:
    """Episodes ``seeds`` one after another with one simulator and one set of robot processes.

    Saves the start-up of ``1 + sim.robots`` processes per episode (seconds on a busy
    machine). A robot that dies stays dead for the rest of the batch (the later episodes count
    it failed), so fault experiments should run one episode per batch.

    ``on_record(i, record)`` is called once for each episode ``seeds[i]`` whose record the
    simulator wrote, while the batch still runs (it writes each record before the next
    episode starts). The records of episodes that never finished are returned as "crashed"
    and are not reported. An exception from ``on_record`` stops the batch.
    """
    validate_run(run)
    if not seeds:
        return []
    out_dir = Path(out_dir)
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    if llm_url:
        cfg = msgspec.structs.replace(cfg, llm=msgspec.structs.replace(cfg.llm, base_url=llm_url))
    if cfg.method in LLM_METHODS and not any(
            cfg.llm_for(r).base_url for r in range(cfg.sim.robots)):
        raise ConfigError(f"method {cfg.method!r} needs an LLM endpoint (llm_url)")
    cfg = msgspec.structs.replace(cfg, zenoh=process_zenoh(cfg.zenoh, connect))
    conf = write_config_json(cfg, out_dir / f"{run}.config.json")
    paths = [Path(p) for p in record_paths] if record_paths else [
        out_dir / f"episode_{s}.msgpack" for s in seeds]
    if len(paths) != len(seeds):
        raise ConfigError("run_episodes: one record path per seed")
    if len(seeds) == 1:
        sources = paths  # the simulator writes the one record in place
        sim_args = ["--seed", str(seeds[0]), "--record", str(paths[0])]
    else:
        batch_dir = out_dir / f".{run}-records"
        batch_dir.mkdir(parents=True, exist_ok=True)
        sources = [batch_dir / f"episode_{s}.msgpack" for s in seeds]
        sim_args = ["--seeds", ",".join(map(str, seeds)), "--record-dir", str(batch_dir)]
    for p in {*paths, *sources}:
        p.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            p.unlink()  # never return a stale record of an earlier attempt
    common = ["--config-json", str(conf), "--run", run]
    collector = _Collector(sources, paths, on_record)
    children: list[Child] = []
    t0 = time.monotonic()
    error = ""
    try:
        sim = start_child("sim", samalm_argv("sim", *common, *sim_args),
                          log_path=logs / f"{run}-sim.log")
        children.append(sim)
        for rid in range(cfg.sim.robots):
            children.append(start_child(f"robot{rid}", samalm_argv(
                "robot", *common, "--id", str(rid)), log_path=logs / f"{run}-robot{rid}.log"))
        budget = timeout_s if timeout_s is not None else (
            episode_timeout_s(cfg) + (len(seeds) - 1) * episode_timeout_s(cfg, startup_s=5.0))
        rc = await _wait_collecting(sim, budget, collector)
        if rc is None:
            error = f"episodes exceeded {budget:.0f} s; simulator stopped"
            await stop_children([sim], grace_s=5.0)
        elif rc not in (0, 1):
            error = f"simulator exited with status {rc}: {sim.log_tail(3)}"
        # Robots leave on the last result message; give them a moment before signalling.
        end = time.monotonic() + 3.0
        for c in children[1:]:
            await c.wait(max(0.0, end - time.monotonic()))
    finally:
        await stop_children(children)
    collector.collect()  # the last record(s), written just before the simulator exited
    records = [rec if rec is not None else _crashed(cfg, s, error or collector.errors[i])
               for i, (s, rec) in enumerate(zip(seeds, collector.records, strict=True))]
    log.info("episodes", run=run, seeds=len(seeds), wall_s=round(time.monotonic() - t0, 2),
             statuses=[r.status for r in records])
    return records


class _Collector:
    """Moves each record the simulator finished to its path, reads it, reports it once."""

    def __init__(self, sources: list[Path], paths: list[Path],
                 on_record: RecordFn | None) -> None:
        self.sources = sources
        self.paths = paths
        self.on_record = on_record
        self.records: list[Any] = [None] * len(paths)
        self.errors = [f"{p}: no such episode file" for p in paths]

    def collect(self) -> None:
        from samalm.sim.records import RecordError, read_record

        for i, (src, dst) in enumerate(zip(self.sources, self.paths, strict=True)):
            # The simulator writes atomically (temp file + rename): a visible file is whole.
            if self.records[i] is not None or not src.exists():
                continue
            if src != dst:
                src.replace(dst)  # atomic on one file system
            try:
                self.records[i] = read_record(dst)
            except RecordError as exc:
                self.errors[i] = str(exc)
                continue
            if self.on_record is not None:
                self.on_record(i, self.records[i])


async def _wait_collecting(sim: Child, budget: float, collector: _Collector) -> int | None:
    """``sim.wait(budget)``, collecting finished records every ``_RECORD_POLL_S``."""
    end = time.monotonic() + budget
    while True:
        rc = await sim.wait(max(0.0, min(_RECORD_POLL_S, end - time.monotonic())))
        collector.collect()
        if rc is not None or time.monotonic() >= end:
            return rc


def _crashed(cfg: Config, seed: int, error: str) -> Any:
    from samalm.sim.env import CrowdEnv

    env = CrowdEnv(cfg.sim)
    env.reset(seed)
    return env.record(decisions=[], status="crashed", name=cfg.name,
                      config=msgspec.to_builtins(cfg), error=" ".join(error.split())[:2000])
