"""Schedule the episodes of one eval: resume, parallelism, crash capture, progress.

The runner knows nothing about how an episode runs: it is given ``episode(case)`` (an async
callable returning an EpisodeRecord; the CLI binds it to the distributed runtime) and
``crashed(case, error)`` (builds the record of an episode that raised). Every finished case is
written at once, atomically, so an interrupted eval loses at most the episodes in flight.

With ``batch_episode(cases, report)`` instead, the to-do cases run in batches of up to
``batch`` consecutive cases (one set of processes per batch, see :func:`plan_batches`);
``report(case, record)`` saves an episode of a batch as soon as the runtime has it, and every
case of a batch that is neither reported nor returned is saved as crashed, never dropped.
``parallel`` bounds the batches in flight and ``timeout_s`` (per episode) scales with the
batch's size.
"""

from __future__ import annotations

import asyncio
import sys
import time
import traceback
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

import msgspec

from samalm.eval.store import EvalFolder, load_record, save_record, was_interrupted
from samalm.eval.summary import EpisodeSummary, summarize
from samalm.logs import get_logger

__all__ = ["BatchFn", "RunResult", "plan", "plan_batches", "run_cases"]


def _log():  # looked up per use: logging may be reconfigured after import (tests, CLI)
    return get_logger("samalm.eval.runner")


EpisodeFn = Callable[[int], Awaitable[Any]]
CrashFn = Callable[[int, str], Any]
ReportFn = Callable[[int, Any], None]
# ``batch_episode(cases, report)``: one record per case, in order; may ``report`` some earlier.
BatchFn = Callable[[list[int], ReportFn], Awaitable[list[Any]]]


class RunResult(msgspec.Struct, kw_only=True):
    summaries: dict[int, EpisodeSummary]  # every requested case, resumed or run now
    ran: list[int]  # cases run by this invocation
    skipped: list[int]  # cases whose readable record was already there
    rerun_unreadable: list[int]  # cases whose record existed but could not be read
    crashed: list[int]  # cases run now that crashed
    wall_s: float


def plan(folder: EvalFolder, cases: Sequence[int]) -> tuple[dict[int, EpisodeSummary],
                                                          list[int], list[int]]:
    """Split ``cases`` into done (with their summaries), to-do, and unreadable (also to-do);
    a record of an episode the simulator aborted on a signal is to-do as well."""
    done: dict[int, EpisodeSummary] = {}
    todo: list[int] = []
    unreadable: list[int] = []
    for k in cases:
        path = folder.case_path(k)
        if not path.exists():
            todo.append(k)
            continue
        rec = load_record(path)
        if rec is None:
            _log().warning("rerun_unreadable_record", case=k, path=str(path))
            unreadable.append(k)
            todo.append(k)
        elif was_interrupted(rec):
            _log().warning("rerun_aborted_record", case=k, path=str(path))
            todo.append(k)
        else:
            done[k] = summarize(rec, case=k)
    return done, todo, unreadable


def plan_batches(todo: Sequence[int], size: int) -> list[list[int]]:
    """``todo`` in order, cut into batches of up to ``size`` consecutive cases (pure).

    >>> plan_batches([0, 2, 3, 5, 6], 2)
    [[0, 2], [3, 5], [6]]
    """
    size = max(1, size)
    return [list(todo[i:i + size]) for i in range(0, len(todo), size)]


def _one_by_one(episode: EpisodeFn) -> BatchFn:
    """A batch made of single episodes, each reported as it ends."""

    async def batch(cases: list[int], report: ReportFn) -> list[Any]:
        records = []
        for k in cases:
            rec = await episode(k)
            if rec is not None:
                report(k, rec)
            records.append(rec)
        return records

    return batch


async def run_cases(
    folder: EvalFolder,
    cases: Sequence[int],
    episode: EpisodeFn | None,
    crashed: CrashFn,
    *,
    parallel: int = 1,
    timeout_s: float | None = None,
    progress: bool = True,
    batch: int = 1,
    batch_episode: BatchFn | None = None,
) -> RunResult:
    """Run every case of ``cases`` that has no readable record in ``folder``.

    ``episode`` runs one case; ``batch_episode`` (when given, it is used instead) runs up to
    ``batch`` cases with one set of processes. ``timeout_s`` bounds one episode.
    """
    if batch_episode is not None:
        run_batch = batch_episode
    elif episode is not None:
        run_batch = _one_by_one(episode)
    else:
        raise ValueError("run_cases: give episode or batch_episode")
    t0 = time.monotonic()
    done, todo, unreadable = plan(folder, cases)
    result = RunResult(summaries=dict(done), ran=[], skipped=sorted(done),
                       rerun_unreadable=unreadable, crashed=[], wall_s=0.0)
    sem = asyncio.Semaphore(max(1, parallel))
    bar = _Progress(len(cases), done, enabled=progress, title=f"{folder.preset}/{folder.label}")

    def finish(k: int, rec: Any) -> None:
        save_record(folder.case_path(k), rec)
        s = summarize(rec, case=k)
        result.summaries[k] = s
        result.ran.append(k)
        if s.crashed:
            result.crashed.append(k)
        bar.advance(s)

    async def one_batch(ks: list[int]) -> None:
        async with sem:
            await _run_batch(ks, run_batch, crashed, finish, timeout_s)

    try:
        with bar:
            await asyncio.gather(*(one_batch(ks) for ks in plan_batches(todo, batch)))
    finally:
        result.ran.sort()
        result.crashed.sort()
        result.wall_s = time.monotonic() - t0
    return result


async def _run_batch(ks: list[int], batch_episode: BatchFn, crashed: CrashFn,
                     finish: Callable[[int, Any], None], timeout_s: float | None) -> None:
    """One batch: save what it reports at once, then the rest of its records (or crashes)."""
    saved: set[int] = set()

    def report(k: int, rec: Any) -> None:
        if k in ks and k not in saved and rec is not None:
            saved.add(k)
            finish(k, rec)

    records: list[Any] = []
    error = "the runtime returned no record"
    try:
        run = batch_episode(list(ks), report)
        if timeout_s is not None:
            records = await asyncio.wait_for(run, timeout_s * len(ks))
        else:
            records = await run
        if records is None or len(records) != len(ks):
            got = "no" if records is None else str(len(records))
            raise RuntimeError(f"the runtime returned {got} records for {len(ks)} case(s)")
    except asyncio.CancelledError:
        raise
    except Exception as exc:  # a crashed episode is a result, never dropped
        records = []
        error = _crash_text(exc, len(ks), timeout_s)
        if not isinstance(exc, TimeoutError):
            _log().warning("episode_crashed", cases=ks, error=error)
    for i, k in enumerate(ks):
        if k in saved:
            continue
        rec = records[i] if i < len(records) else None
        saved.add(k)
        finish(k, rec if rec is not None else crashed(k, error))


class _Progress:
    """rich progress bar on a terminal; one plain line per episode otherwise (log files)."""

    def __init__(self, total: int, done: dict[int, EpisodeSummary], *, enabled: bool,
                 title: str) -> None:
        self.total = total
        self.enabled = enabled
        self.title = title
        self.finished = len(done)
        self.successes = sum(1 for s in done.values() if s.success)
        self.t0 = time.monotonic()
        self.ran = 0
        self._progress: Any = None
        self._task: Any = None

    def _sr(self) -> str:
        return f"{100.0 * self.successes / self.finished:.0f}%" if self.finished else "–"

    def __enter__(self) -> _Progress:
        if not self.enabled:
            return self
        from rich.console import Console

        console = Console(stderr=True)
        if console.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("SR so far {task.fields[sr]}"), TimeElapsedColumn(),
                TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=False)
            self._progress.__enter__()
            self._task = self._progress.add_task(self.title, total=self.total,
                                                 completed=self.finished, sr=self._sr())
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(None, None, None)

    def advance(self, s: EpisodeSummary) -> None:
        self.finished += 1
        self.ran += 1
        self.successes += 1 if s.success else 0
        if not self.enabled:
            return
        if self._progress is not None:
            self._progress.update(self._task, advance=1, sr=self._sr())
            return
        elapsed = time.monotonic() - self.t0
        left = self.total - self.finished
        eta = elapsed / self.ran * left
        outcome = ("crashed" if s.crashed else "success" if s.success
                   else "collision" if s.collision else "timeout" if s.timeout else "failed")
        print(f"[{self.finished}/{self.total}] {self.title} case {s.case}: {outcome}; "
              f"SR so far {self._sr()}; ETA {_hms(eta)}", file=sys.stderr, flush=True)


def _crash_text(exc: Exception, n: int, timeout_s: float | None) -> str:
    """The error a crashed record carries: the eval's timeout, or the exception's last line."""
    if isinstance(exc, TimeoutError) and timeout_s is not None:
        if n == 1:
            return f"episode exceeded the eval timeout of {_secs(timeout_s)} s"
        return (f"batch of {n} episodes exceeded the eval timeout of {_secs(timeout_s * n)} s "
                f"({_secs(timeout_s)} s per episode)")
    return traceback.format_exception_only(type(exc), exc)[-1].strip()


def _secs(seconds: float) -> str:
    return f"{seconds:.0f}" if seconds >= 10 else f"{seconds:.1f}"


def _hms(seconds: float) -> str:
    seconds = int(max(0.0, seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"
