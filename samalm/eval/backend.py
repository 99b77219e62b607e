"""The one place where eval meets the distributed runtime.

``open_stack`` starts the shared processes of an eval (a Zenoh router, and the embedded LLM
server when asked) through :class:`samalm.runtime.launcher.LocalStack`; ``episode_fn`` binds
:func:`samalm.runtime.launcher.run_episode` to one namespace per case, ``batch_fn`` binds
:func:`samalm.runtime.launcher.run_episodes` to one namespace per batch; ``crashed_record_fn``
builds the record of an episode that raised (initial state of the same seed, status
"crashed", the error text), so a crash is a counted failure, never a missing row.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec

from samalm.config import Config
from samalm.eval.llm_pool import LLMPool
from samalm.eval.store import EvalFolder

__all__ = ["Stack", "batch_fn", "crashed_record_fn", "episode_fn", "episode_timeout_s",
           "open_stack"]


class Stack(msgspec.Struct):
    """What an episode needs from the shared processes."""

    connect: list[str]
    pool: LLMPool  # the LLM endpoints (none for the non-LLM methods)
    handle: Any = None


@contextlib.contextmanager
def open_stack(cfg: Config, llm: str | list[str] | None, *, llm_servers: int = 1,
               llm_threads: int | None = None, log_dir: Path | None = None) -> Iterator[Stack]:
    """Router (+ ``llm_servers`` embedded LLM servers when ``llm == "embedded"``) for the
    duration of an eval.

    ``llm`` is None for the non-LLM methods, "embedded", or a list of endpoint URLs; each
    episode (or batch) gets the least busy endpoint (:class:`LLMPool`). The router's and
    the embedded servers' logs go to ``log_dir`` when given.
    """
    from samalm.runtime.launcher import LocalStack

    spec = llm if llm is None or isinstance(llm, str) else None
    with LocalStack(cfg, llm=spec, llm_servers=llm_servers if spec == "embedded" else 1,
                    llm_threads=llm_threads, log_dir=log_dir) as ls:
        urls = list(ls.llm_urls) if spec is not None else list(llm or [])
        yield Stack(connect=list(ls.connect), pool=LLMPool(urls), handle=ls)


def _run_name(label: str, case: int, size: int = 1) -> str:
    # One Zenoh namespace per episode (or batch): runs sharing a router never see each
    # other's keys. At most 64 characters (keys.validate_run).
    safe = re.sub(r"[^A-Za-z0-9_.-]", "-", label)[:32]
    tag = f"c{case}" if size == 1 else f"c{case}n{size}"
    return f"eval-{safe}-{tag}-{os.getpid()}-{os.urandom(3).hex()}"


def episode_timeout_s(cfg: Config) -> float:
    """The runtime's bound on one episode's wall time (every step may use its deadline)."""
    from samalm.runtime.launcher import episode_timeout_s as bound

    return float(bound(cfg))


def episode_fn(cfg: Config, stack: Stack, folder: EvalFolder, label: str, *,
               timeout_s: float | None = None) -> Callable[[int], Awaitable[Any]]:
    """``episode(case)``: case ``k`` (seed ``k``) through the runtime, in its own namespace.

    The children's logs and exact configuration stay in ``<folder>/.work/case-<k>/`` for
    post-mortems; the record itself is stored by the runner as ``case-<k>.msgpack``.
    """
    from samalm.runtime.launcher import run_episode

    work = folder.path / ".work"

    async def episode(case: int) -> Any:
        out_dir = work / f"case-{case}"
        out_dir.mkdir(parents=True, exist_ok=True)
        tmp_record = out_dir / "episode.msgpack"
        with stack.pool.lease() as llm_url:
            rec = await run_episode(cfg, case, run=_run_name(label, case), llm_url=llm_url,
                                    connect=stack.connect, out_dir=out_dir,
                                    timeout_s=timeout_s, record_path=tmp_record)
        with contextlib.suppress(FileNotFoundError):
            tmp_record.unlink()  # the runner keeps the one copy that counts
        return rec

    return episode


def batch_fn(cfg: Config, stack: Stack, folder: EvalFolder, label: str, *,
             timeout_s: float | None = None
             ) -> Callable[[list[int], Callable[[int, Any], None]], Awaitable[list[Any]]]:
    """``batch(cases, report)``: cases one after another with ONE simulator and one set of
    robot processes, in one namespace; ``report(case, record)`` as each episode ends.

    ``timeout_s`` bounds one episode; the batch gets ``timeout_s`` per case. The children's
    logs stay in ``<folder>/.work/cases-<first>-<last>/``.
    """
    from samalm.runtime.launcher import run_episodes

    work = folder.path / ".work"

    async def batch(cases: list[int], report: Callable[[int, Any], None]) -> list[Any]:
        out_dir = work / f"cases-{cases[0]}-{cases[-1]}"
        out_dir.mkdir(parents=True, exist_ok=True)
        tmp_records = [out_dir / f"episode_{k}.msgpack" for k in cases]
        try:
            with stack.pool.lease() as llm_url:
                return await run_episodes(
                    cfg, list(cases), run=_run_name(label, cases[0], len(cases)),
                    llm_url=llm_url, connect=stack.connect, out_dir=out_dir,
                    timeout_s=None if timeout_s is None else timeout_s * len(cases),
                    record_paths=tmp_records,
                    on_record=lambda i, rec: report(cases[i], rec))
        finally:
            for p in tmp_records:  # the runner keeps the one copy that counts
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()

    return batch


def crashed_record_fn(cfg: Config) -> Callable[[int, str], Any]:
    def crashed(case: int, error: str) -> Any:
        from samalm.sim.env import CrowdEnv

        env = CrowdEnv(cfg.sim)
        env.reset(seed=case)
        return env.record(decisions=[], status="crashed", name=cfg.name,
                          config=msgspec.to_builtins(cfg), error=" ".join(error.split())[:2000])

    return crashed
