"""``samalm up``: the main job on one machine.

Starts a Zenoh router, an LLM server (the embedded SmolLM2 unless ``--llm URL`` is given; none
for the ``orca``/``goal`` methods), then per episode (seeds ``0..N-1``) one simulator and one
process per robot; prints a summary and where the results are, and writes into the output
folder (default ``./runs/<UTC timestamp>``)::

    episode_<seed>.msgpack    the episode records (``samalm render`` reads them)
    episode_<seed>.gif        an animation of each episode (``--no-gif`` to skip)
    summary.json              the summary below, per episode and overall
    logs/                     every child's log

Every child is stopped when the job ends, also on Ctrl-C (SIGINT -> SIGTERM to the children
-> SIGKILL after a grace period). With ``--json`` the last stdout line is
``{"out", "episodes", "success_rate", "social_score"}``.

Flags: ``--llm URL|embedded|fake`` (env ``SAMALM_LLM_URL``), ``--episodes N`` (1),
``--out DIR``, ``--json``, ``--no-gif``, ``--fake-latency S`` (for ``--llm fake``),
``--no-llm-check`` (skip asking a given endpoint for its models before the run, see
:mod:`samalm.llm.endpoint_check`), ``--preset/--config/--set``. On the embedded model the
LLM budgets default to ``samalm.llm.embedded.EMBEDDED_BUDGETS`` (a CPU's seconds per call),
unless set.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import msgspec

from samalm.config import Config, load_config
from samalm.errors import ConfigError
from samalm.llm.embedded import embedded_budgets
from samalm.runtime.agent import LLM_METHODS

__all__ = ["configure_parser", "resolve", "run", "summarize"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from samalm.cliutil import add_config_args

    add_config_args(parser)
    parser.add_argument("--llm", default=None, help="LLM base URL, 'embedded' (default for "
                        "LLM methods) or 'fake' (test server); env SAMALM_LLM_URL")
    parser.add_argument("--episodes", type=int, default=1, help="episodes, seeds 0..N-1")
    parser.add_argument("--out", default=None, help="output folder (default ./runs/<time>)")
    parser.add_argument("--json", action="store_true", help="last line: a JSON summary")
    parser.add_argument("--no-gif", action="store_true", help="do not render GIFs")
    parser.add_argument("--fake-latency", type=float, default=0.0,
                        help="seconds per answer of --llm fake")
    parser.add_argument("--no-llm-check", action="store_true",
                        help="start without asking the LLM endpoints for their models first")


def summarize(records: list[Any], out: Path) -> dict[str, Any]:
    from samalm.eval.summary import decision_figures, sum_counts

    eps = []
    figures = [decision_figures(r.decisions) for r in records]
    for r in records:
        m = r.metrics
        eps.append({"seed": r.seed, "status": r.status, "success": m.success,
                    "collision": m.collision, "timeout": m.timeout, "nav_time": m.nav_time,
                    "steps": m.steps, "social_score": m.social_score,
                    "failed_robots": m.failed_robots, "missing_commands": m.missing_commands,
                    "error": r.error})
    n = len(eps)
    return {
        "out": str(out),
        "episodes": n,
        "success_rate": (sum(e["success"] for e in eps) / n) if n else 0.0,
        "social_score": (sum(e["social_score"] for e in eps) / n) if n else 0.0,
        "llm_calls": sum(f["llm_calls"] for f in figures),
        "llm_failures": sum_counts(f["llm_failures"] for f in figures),
        "llm_adapted": sum_counts(f["llm_adapted"] for f in figures),
        "per_episode": eps,
    }


def resolve(args: argparse.Namespace) -> tuple[Config, str | None, list[str]]:
    """The configuration, the LLM (``"embedded"``, ``"fake"``, a URL, or None for the
    methods without one) and which of ``EMBEDDED_BUDGETS`` it took (ConfigError on bad
    input)."""
    from samalm.cliutil import config_from_args

    cfg = config_from_args(args)
    llm = args.llm or os.environ.get("SAMALM_LLM_URL") or cfg.llm.base_url or None
    if cfg.method not in LLM_METHODS:
        llm = None
    elif llm is None:
        llm = "embedded"
    if llm is not None and llm not in ("embedded", "fake") and not llm.startswith(
            ("http://", "https://")):
        raise ConfigError(f"--llm: {llm!r} is not an http(s) URL, 'embedded' or 'fake'")
    taken: list[str] = []
    if llm == "embedded":
        taken = embedded_budgets(args.preset, args.config, args.set)
        cfg = load_config(args.preset, args.config, [*args.set, *taken])
    return cfg, llm, taken


def run(args: argparse.Namespace) -> int:
    cfg, llm, taken = resolve(args)
    if args.episodes < 1:
        raise ConfigError(f"--episodes: must be >= 1, got {args.episodes}")
    if args.fake_latency < 0:
        raise ConfigError("--fake-latency: must be >= 0")
    if taken:
        print(f"samalm up: budgets for the embedded model on CPU: {', '.join(taken)} "
              "(--set or --config any of them to choose your own)", file=sys.stderr)
    if not args.no_llm_check:
        from samalm.llm.endpoint_check import check_endpoints, endpoints_of

        is_url = llm is not None and llm not in ("embedded", "fake")
        for line in check_endpoints(endpoints_of(cfg, [llm] if is_url else [])):
            print(f"samalm up: warning: {line}", file=sys.stderr)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    out = Path(args.out or Path("runs") / stamp).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out: cannot create {out}: {exc.strerror}") from None
    return asyncio.run(_main(cfg, llm, args, out))


async def _main(cfg: Config, llm: str | None, args: argparse.Namespace, out: Path) -> int:
    task = asyncio.current_task()
    loop = asyncio.get_running_loop()
    interrupted = False

    def on_signal() -> None:
        nonlocal interrupted
        interrupted = True
        if task is not None:
            task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal)
    try:
        records = await _episodes(cfg, llm, args, out)
    except asyncio.CancelledError:
        if not interrupted:
            raise
        print(f"samalm up: interrupted; every child stopped; partial results in {out}",
              file=sys.stderr)
        return 130
    summary = summarize(records, out)
    from samalm.sim.records import write_atomic

    write_atomic(out / "summary.json", msgspec.json.encode(summary))
    _print_summary(summary, cfg, llm)
    if args.json:
        print(msgspec.json.encode({k: summary[k] for k in
                                   ("out", "episodes", "success_rate", "social_score",
                                    "llm_calls", "llm_failures", "llm_adapted")}).decode())
    return 0 if all(e["status"] == "completed" for e in summary["per_episode"]) else 1


async def _episodes(cfg: Config, llm: str | None, args: argparse.Namespace, out: Path
                    ) -> list[Any]:
    from samalm.runtime.launcher import LocalStack, run_episodes

    stack = LocalStack(cfg, llm, log_dir=out / "logs", fake_latency=args.fake_latency)
    if llm == "embedded":
        print("samalm up: starting the embedded model (SmolLM2-135M) ...", file=sys.stderr)
    await asyncio.to_thread(stack.start)
    try:
        print(f"samalm up: {args.episodes} episode(s), seeds 0..{args.episodes - 1}: "
              f"{cfg.sim.robots} robots, {cfg.sim.humans} humans, method {cfg.method}",
              file=sys.stderr)
        run_ns = f"up-{os.getpid()}"
        progress = await _Progress.open(stack.connect, run_ns, cfg)
        try:
            # One simulator and one process per robot serve every episode of the run.
            records = await run_episodes(cfg, list(range(args.episodes)), run=run_ns,
                                         llm_url=stack.llm_url, connect=stack.connect,
                                         out_dir=out)
        finally:
            await progress.close()
        if not args.no_gif:
            for rec in records:
                await asyncio.to_thread(_gif, rec, out / f"episode_{rec.seed}.gif")
    finally:
        await asyncio.shield(asyncio.to_thread(stack.stop))
    return records


class _Progress:
    """Prints ``step k/N`` lines to stderr from the simulator's state messages."""

    def __init__(self, transport: Any, total: int) -> None:
        self.t = transport
        self.total = total
        self.every = 10 if sys.stderr.isatty() else 40
        self.started = time.monotonic()

    @classmethod
    async def open(cls, connect: list[str], run_ns: str, cfg: Config) -> _Progress:
        from samalm.config import ZenohConfig
        from samalm.runtime.keys import Keys
        from samalm.runtime.messages import Codec, StateMsg
        from samalm.runtime.transport import Transport

        t = await Transport.open(ZenohConfig(connect=list(connect)))
        self = cls(t, math.ceil(cfg.sim.time_limit / cfg.sim.dt))
        codec = Codec()

        def on_state(key: str, payload: bytes) -> None:
            m = codec.decode(payload, (StateMsg,))
            if m is not None and m.step % self.every == 0 and not m.done:
                print(f"  seed {m.episode}: step {m.step}/{self.total}  sim {m.time:.1f} s  wall "
                      f"{time.monotonic() - self.started:.0f} s", file=sys.stderr, flush=True)

        t.subscribe(Keys(run_ns).state, on_state)
        return self

    async def close(self) -> None:
        await self.t.close()


def _gif(record: Any, path: Path) -> None:
    try:
        from samalm.sim.render import render_gif

        render_gif(record, path)
    except Exception as exc:  # a rendering problem must not lose the records
        print(f"samalm up: GIF not written ({type(exc).__name__}: {exc})", file=sys.stderr)


def _print_summary(summary: dict[str, Any], cfg: Config, llm: str | None) -> None:
    from samalm.redact import redact_url

    shown = llm if llm in (None, "embedded", "fake") else redact_url(llm)
    shown = shown or "none"
    print(f"SAMALM {cfg.method} ({cfg.profile}) on {cfg.name}: {cfg.sim.robots} robots, "
          f"{cfg.sim.humans} humans, FOV {cfg.sim.fov_deg:g} deg; LLM: {shown}")
    for e in summary["per_episode"]:
        what = "success" if e["success"] else ("collision" if e["collision"] else
                                               "timeout" if e["timeout"] else e["status"])
        print(f"  seed {e['seed']:>3}: {what:<9} steps {e['steps']:>4}  nav_time "
              f"{e['nav_time']:6.2f} s  SS {e['social_score']:5.1f}"
              + (f"  ({e['error']})" if e["error"] else ""))
    print(f"success rate {summary['success_rate']:.2f}, mean social score "
          f"{summary['social_score']:.1f} over {summary['episodes']} episode(s)")
    print(f"results: {summary['out']}")
    from samalm.eval.summary import llm_adapted_note, llm_failure_note

    note = llm_failure_note(summary["llm_calls"], summary["llm_failures"])
    if note is not None:
        print(f"samalm up: warning: {note} (the robots' logs: {summary['out']}/logs)",
              file=sys.stderr)
    note = llm_adapted_note(summary["llm_calls"], summary["llm_adapted"])
    if note is not None:
        print(f"samalm up: warning: {note}", file=sys.stderr)
