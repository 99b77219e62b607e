"""``samalm bench KIND``: runtime benchmarks (issue 9); each prints figures, then ONE JSON line.

Kinds (see :mod:`samalm.benchmarks` for what each measures)::

    samalm bench step --robots 5 --latency 0.1 --rounds 2 --json
    samalm bench overhead --robots 5 --json
    samalm bench latency --json
    samalm bench sweep --cases 2 --json
    samalm bench llm --json
    samalm bench soak --robots 5 --episodes 10 --steps 300 --json
    samalm bench startup --robots 5 --repeat 3 --json
    samalm bench realtime --robots 5 --latency 0.1 --decision-period 1 --json

The fake LLM server these start is the TEST DOUBLE ``samalm llm fake``. Figures from these
shared 2-core VMs are noisy (10-60 ms stalls): run a benchmark a few times and quote medians
(``python bench/perf_report.py`` does that for the whole set).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import sys
from collections.abc import Coroutine
from pathlib import Path
from typing import Any

from samalm.errors import ConfigError

__all__ = ["configure_parser", "run"]


def _positive_int(name: str, least: int = 1):
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {text!r}"
                                             ) from None
        if v < least:
            raise argparse.ArgumentTypeError(f"{name}: must be >= {least}, got {v}")
        return v
    return conv


def _nonneg_int(name: str):
    return _positive_int(name, least=0)


def _nonneg_float(name: str):
    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected a number, got {text!r}"
                                             ) from None
        if not math.isfinite(v) or v < 0:
            raise argparse.ArgumentTypeError(f"{name}: must be a finite number >= 0")
        return v
    return conv


def _positive_float(name: str):
    nonneg = _nonneg_float(name)

    def conv(text: str) -> float:
        v = nonneg(text)
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{name}: must be > 0")
        return v
    return conv


def _decision_period(text: str) -> int | str:
    """``--decision-period``: an integer >= 1, or ``auto`` (runtime.pacing)."""
    if text == "auto":
        return "auto"
    try:
        return _positive_int("--decision-period")(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"--decision-period: an integer >= 1 or 'auto', got {text!r}") from None


def _latency_list(text: str) -> list[float]:
    """``--latencies 0.3,0.1``: robot i's fake-LLM seconds (checked against the team later)."""
    conv = _nonneg_float("--latencies")
    parts = [p.strip() for p in text.split(",")]
    if not all(parts):
        raise argparse.ArgumentTypeError(f"--latencies: expected numbers separated by commas, "
                                         f"got {text!r}")
    return [conv(p) for p in parts]


def _stall(text: str) -> tuple[int, int | None]:
    """``--stall K[:M]``: the fake LLM hangs after K decisions, for M of them (default: all)."""
    head, sep, tail = text.partition(":")
    try:
        after = int(head)
        count = int(tail) if sep else None
    except ValueError:
        after, count = -1, None
    if after < 0 or (count is not None and count < 1):
        raise argparse.ArgumentTypeError(
            f"--stall: K[:M], K >= 0 decisions answered, then M >= 1 hung, got {text!r}")
    return after, count


def _team_args(p: argparse.ArgumentParser, robots: int) -> None:
    p.add_argument("--robots", type=_positive_int("--robots"), default=robots,
                   help=f"robots in the team (default {robots})")
    p.add_argument("--steps", type=_positive_int("--steps"), default=12,
                   help="simulator steps per episode (default 12; step 0 is not measured)")
    p.add_argument("--episodes", type=_positive_int("--episodes"), default=1,
                   help="episodes (seeds 0..K-1), one after another (default 1)")
    p.add_argument("--preset", default="default", help="base preset (default: default)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="extra configuration override (repeatable)")
    p.add_argument("--json", action="store_true", help="(always on) last line is JSON")


def _llm_slots_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--llm-slots", type=_nonneg_int("--llm-slots"), default=0, metavar="K",
                   help="the fake serves K calls at once and queues the rest, as one GPU "
                   "server shared by the team (0: no limit; default)")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="kind", required=True)

    p = sub.add_parser("step", help="step wall time vs the LLM critical path; sequential design")
    _team_args(p, 5)
    p.add_argument("--latency", type=_nonneg_float("--latency"), default=0.1,
                   help="fake LLM seconds per answer (default 0.1)")
    p.add_argument("--latencies", type=_latency_list, default=None, metavar="S0,S1,...",
                   help="robot i's LLM answers after the i-th value instead, the last repeating "
                   "(LLMs of different speeds; the critical path takes the slowest)")
    p.add_argument("--rounds", type=_positive_int("--rounds"), default=1,
                   help="rounds forced per step (default 1)")
    _llm_slots_arg(p)
    p.add_argument("--critic", default="rule", choices=["rule", "llm", "hybrid"])
    p.add_argument("--method", default="samalm", choices=["samalm", "ablation", "centralized"])
    p.add_argument("--seq-steps", type=int, default=3,
                   help="steps of the sequential in-process design (0: skip; default 3)")

    p = sub.add_parser("overhead", help="framework ms and Zenoh messages per step (latency 0)")
    _team_args(p, 5)
    p.add_argument("--rounds", type=_positive_int("--rounds"), default=1)
    p.add_argument("--method", default="samalm",
                   choices=["samalm", "ablation", "centralized", "goal", "orca"])

    p = sub.add_parser("latency", help="observation-to-command round trip over Zenoh")
    _team_args(p, 1)
    p.set_defaults(steps=200)
    p.add_argument("--method", default="goal", choices=["goal", "orca"],
                   help="a zero-latency actor (default goal)")

    p = sub.add_parser("sweep", help="wall time of the Table I sweep with the zero-latency fake")
    p.add_argument("--cases", type=_positive_int("--cases"), default=50,
                   help="cases per cell (default 50, the whole sweep)")
    p.add_argument("--presets", default="fov90_h5_r3,fov360_h5_r3,fov360_h10_r5")
    p.add_argument("--methods", default="centralized,ablation,samalm")
    p.add_argument("--parallel", type=_positive_int("--parallel"), default=2,
                   help="episodes (or batches) at once per eval (default 2)")
    p.add_argument("--batch", type=_positive_int("--batch"), default=1,
                   help="cases per set of simulator and robot processes, passed to every "
                        "`samalm eval --batch` (default 1: one episode each)")
    p.add_argument("--out", default=None, help="keep the eval folders here (default: temp)")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("soak", help="a long run: memory, files, threads and step time vs "
                       "steps, through one set of long-lived processes")
    _team_args(p, 5)
    p.set_defaults(steps=300, episodes=10)
    p.add_argument("--latency", type=_nonneg_float("--latency"), default=0.0,
                   help="fake LLM seconds per answer (default 0: the framework's own pace)")
    p.add_argument("--rounds", type=_positive_int("--rounds"), default=1,
                   help="rounds forced per step (default 1)")
    p.add_argument("--method", default="samalm",
                   choices=["samalm", "ablation", "centralized", "goal", "orca"])
    p.add_argument("--sample-s", type=_nonneg_float("--sample-s"), default=1.0,
                   help="seconds between samples of every process (default 1)")
    p.add_argument("--out", default=None,
                   help="keep the episode records and logs here (default: a temp folder)")

    p = sub.add_parser("startup", help="launch to the team's first move: router, LLM, joins, "
                       "first steps, exit, and each process's start-up CPU")
    p.add_argument("--robots", type=_positive_int("--robots"), default=5,
                   help="robots in the team (default 5)")
    p.add_argument("--repeat", type=_positive_int("--repeat"), default=3,
                   help="start-ups from nothing, one after another (default 3; medians)")
    p.add_argument("--method", default="samalm", choices=["samalm", "ablation", "centralized"])
    p.add_argument("--llm", default="fake",
                   help="'fake' (the test server, answering at once; default), 'embedded' "
                        "(llama.cpp with SmolLM2, loaded at each start-up) or the base URL of "
                        "a running server")
    p.add_argument("--preset", default="default", help="base preset (default: default)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="extra configuration override (repeatable)")
    p.add_argument("--out", default=None,
                   help="keep each repeat's record and logs here (default: a temp folder)")
    p.add_argument("--json", action="store_true", help="(always on) last line is JSON")

    p = sub.add_parser("realtime", help="real time: how old each executed command is, and "
                       "how late the simulator's ticks run")
    _team_args(p, 5)
    p.set_defaults(steps=40)
    p.add_argument("--latency", type=_nonneg_float("--latency"), default=0.1,
                   help="fake LLM seconds per answer (default 0.1)")
    p.add_argument("--rate", type=_positive_float("--rate"), default=1.0,
                   help="wall seconds per simulated second (runtime.realtime_rate; default 1: "
                        "a tick every sim.dt, 0.25 s)")
    p.add_argument("--latencies", type=_latency_list, default=None, metavar="S0,S1,...",
                   help="robot i's fake LLM answers after the i-th value instead, the last "
                        "repeating (LLMs of different speeds)")
    p.add_argument("--decision-period", type=_decision_period, default=1,
                   help="ticks per decision (runtime.decision_period; default 1), or 'auto': "
                        "the next decision at the first tick after the team answered the last")
    p.add_argument("--stall", type=_stall, default=None, metavar="K[:M]",
                   help="the fake LLM answers the first K decisions of each episode, then "
                        "hangs on every call of the next M (default: the rest), as a stalled "
                        "server does; see runtime.command_max_age_s")
    _llm_slots_arg(p)
    p.add_argument("--llm", default="fake",
                   help="'fake' (the test server, answering after --latency; default), "
                        "'embedded' (llama.cpp with SmolLM2) or the base URL of a running server")
    p.add_argument("--rounds", type=_positive_int("--rounds"), default=1,
                   help="rounds forced per decision (default 1)")
    p.add_argument("--method", default="samalm", choices=["samalm", "ablation", "centralized"])

    p = sub.add_parser("llm", help="seconds and tokens per decision with the embedded model")
    p.add_argument("--url", default=None, help="an already running server (default: start one)")
    p.add_argument("--calls", type=_positive_int("--calls"), default=6)
    p.add_argument("--library-sampler", action="store_true",
                   help="start the server with llama-cpp-python's own sampler (the grammar "
                        "over the whole vocabulary at every token; same answers, slower)")
    p.add_argument("--json", action="store_true")


def _run_async(coro: Coroutine[Any, Any, dict[str, Any]]) -> dict[str, Any]:
    """Run a benchmark; SIGTERM/SIGINT cancel it, so every child it started is stopped."""

    async def main() -> dict[str, Any]:
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, task.cancel)  # type: ignore[union-attr]
        return await coro

    try:
        return asyncio.run(main())
    except asyncio.CancelledError:
        raise KeyboardInterrupt from None


def _exit_on_sigterm() -> None:
    """Synchronous benchmarks: SIGTERM unwinds like Ctrl-C (``finally`` blocks stop children)."""

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def run(args: argparse.Namespace) -> int:
    kind = args.kind
    if kind == "step":
        from samalm.benchmarks.step import run_step

        out = _run_async(run_step(
            robots=args.robots, latency=args.latency, rounds=args.rounds, steps=args.steps,
            episodes=args.episodes, seq_steps=args.seq_steps, critic=args.critic,
            method=args.method, preset=args.preset, extra=args.set, latencies=args.latencies,
            slots=args.llm_slots))
        _lines_step(out)
    elif kind == "overhead":
        from samalm.benchmarks.overhead import run_overhead

        out = _run_async(run_overhead(robots=args.robots, rounds=args.rounds, steps=args.steps,
                                       episodes=args.episodes, method=args.method,
                                       preset=args.preset, extra=args.set))
        _lines_overhead(out)
    elif kind == "latency":
        from samalm.benchmarks.latency import run_latency

        out = _run_async(run_latency(robots=args.robots, steps=args.steps,
                                      episodes=args.episodes, method=args.method,
                                      preset=args.preset, extra=args.set))
        _lines_latency(out)
    elif kind == "sweep":
        from samalm.benchmarks.sweep import run_sweep

        _exit_on_sigterm()
        out = run_sweep(cases=args.cases, presets=_csv(args.presets), methods=_csv(args.methods),
                        parallel=args.parallel, batch=args.batch, out=args.out)
        _lines_sweep(out)
    elif kind == "soak":
        from samalm.benchmarks.soak import run_soak

        out = _run_async(run_soak(robots=args.robots, steps=args.steps, episodes=args.episodes,
                                  latency=args.latency, rounds=args.rounds, method=args.method,
                                  preset=args.preset, extra=args.set, sample_s=args.sample_s,
                                  out_dir=None if args.out is None else Path(args.out)))
        _lines_soak(out)
    elif kind == "startup":
        from samalm.benchmarks.startup import run_startup

        out = _run_async(run_startup(robots=args.robots, repeat=args.repeat, method=args.method,
                                     llm=args.llm, preset=args.preset, extra=args.set,
                                     out_dir=None if args.out is None else Path(args.out)))
        _lines_startup(out)
    elif kind == "realtime":
        from samalm.benchmarks.realtime import run_realtime

        out = _run_async(run_realtime(
            robots=args.robots, latency=args.latency, steps=args.steps, episodes=args.episodes,
            rate=args.rate, decision_period=args.decision_period, rounds=args.rounds,
            method=args.method, preset=args.preset, llm=args.llm, extra=args.set,
            latencies=args.latencies, stall=args.stall, slots=args.llm_slots))
        _lines_realtime(out)
    elif kind == "llm":
        from samalm.benchmarks.llm import run_llm

        _exit_on_sigterm()
        out = run_llm(url=args.url, calls=args.calls, grammar_last=not args.library_sampler)
        _lines_llm(out)
    else:  # argparse guarantees a kind
        raise ConfigError(f"bench: unknown kind {kind!r}")
    print(json.dumps(out, separators=(",", ":")), flush=True)
    return 0 if out.get("ok", True) else 1


def _csv(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ConfigError(f"expected a comma-separated list, got {text!r}")
    return items


def _p(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _ms(x: Any) -> str:
    return "-" if x is None else f"{1000 * x:.1f} ms"


def _lines_step(o: dict[str, Any]) -> None:
    lat = (f"latencies {o['latencies_s']} s (slowest {o['latency_s']})" if o.get("latencies_s")
           else f"latency {o['latency_s']} s")
    _p(f"step: {o['robots']} robots, {lat}, {o['rounds']} round(s) forced "
       f"(seen {o['rounds_seen']}), {o['calls_per_round']} LLM call(s) per round on the chain")
    _p(f"  runtime step        {_ms(o['step_s'])}  (median of {o['steps_measured']} steps, "
       f"{o['degraded_steps']} degraded)")
    slots = (f"  ({o['calls_on_path']} answers per round on {o['llm_slots']} server slot(s))"
             if o.get("llm_slots") else "")
    _p(f"  critical path       {_ms(o['critical_path_s'])}   ratio {o['ratio']}{slots}")
    _p(f"  sequential design   {_ms(o['sequential_step_s'])}   speed-up {o['speedup']}")
    _p(f"  in-process, concurrent (no Zenoh) {_ms(o.get('inprocess_concurrent_step_s'))}")
    waiting = (f", up to {o['fake_max_waiting']} waiting for a slot"
               if o.get("llm_slots") else "")
    _p(f"  fake server: {o['fake_requests']} requests, up to {o['fake_max_in_flight']} at once"
       f"{waiting}")
    a = o.get("anatomy_ms") or {}
    if a.get("step_ms") is not None:
        _p("  where the step goes (ms after the observations): last robot starts "
           f"{a['last_start_ms']}, LLM {a['llm_ms']}, last proposal {a['last_proposal_ms']}, "
           f"last bundle {a['last_bundle_ms']}, decision {a['decision_ms']}, last command "
           f"{a['last_command_ms']}")
    _cpu_lines(o.get("cpu") or {})


def _cpu_lines(c: dict[str, Any]) -> None:
    if c.get("cpu_ms_per_step"):
        _p(f"  CPU ms per step by role      {c['cpu_ms_per_step']}")
        _p(f"  run-queue wait ms per step   {c['runqueue_wait_ms_per_step']}")
    if c.get("rss_mib_max"):
        _p(f"  resident memory MiB (max)    {c['rss_mib_max']}")


def _lines_overhead(o: dict[str, Any]) -> None:
    m = o["messages"]
    _p(f"overhead: {o['robots']} robots, method {o['method']}, latency 0 "
       f"({o['steps_measured']} steps)")
    _p(f"  framework time per step  p50 {o['ms_per_step']} ms  p90 {o['step_ms'].get('p90')} ms")
    _p(f"  Zenoh messages per step  {m['messages']}  {m['by_kind']}  ({m['kbytes']} KiB)")
    _cpu_lines({"cpu_ms_per_step": o.get("cpu_ms_per_step"),
                "runqueue_wait_ms_per_step": o.get("runqueue_wait_ms_per_step"),
                "rss_mib_max": o.get("rss_mib_max")})
    _p(f"  per episode, outside its steps (start-up, shutdown): {o['episode_overhead_s']} s")


def _lines_latency(o: dict[str, Any]) -> None:
    _p(f"latency: observation -> command over Zenoh, {o['robots']} robot(s), method "
       f"{o['method']}, {o['rtt_ms'].get('n')} steps")
    _p(f"  p50 {o['p50_ms']} ms  p90 {o['p90_ms']} ms  p99 {o['p99_ms']} ms")


def _lines_sweep(o: dict[str, Any]) -> None:
    _p(f"sweep: {len(o['cells'])} cells x {o['cases']} cases, parallel {o['parallel']}, "
       f"batch {o['batch']}: "
       f"{o['wall_s']} s ({o['episodes']} episodes, {o['s_per_episode']} s each)")
    if o.get("extrapolated"):
        _p(f"  EXTRAPOLATED to the whole sweep (3 x 50 x 3 = 450 episodes): "
           f"{o['full_sweep_s_extrapolated']} s")


def _lines_llm(o: dict[str, Any]) -> None:
    _p(f"llm: {o.get('model')}: {o.get('decision_s')} s per decision, "
       f"{o.get('prompt_tokens')} prompt + {o.get('completion_tokens')} completion tokens")
    _p(f"  without prefix reuse {o.get('decision_s_no_cache')} s "
       f"(speed-up {o.get('cache_speedup')}); prefill {o.get('prefill_s')} s vs "
       f"{o.get('prefill_s_no_cache')} s")


def _lines_soak(o: dict[str, Any]) -> None:
    _p(f"soak: {o['robots']} robots, method {o['method']}, latency {o['latency_s']} s, "
       f"{len(o['episodes'])} episode(s) of up to {o['steps_per_episode']} steps through one "
       f"set of processes: {o['steps_measured']} steps in {o['wall_s']} s "
       f"({o['degraded_steps']} degraded)")
    ends: dict[str, int] = {}
    for e in o["episodes"]:
        ends[e["ended"]] = ends.get(e["ended"], 0) + 1
    _p(f"  episodes ended: {ends}")
    if o["step_ms_first_tenth"] is None:
        _p("  step time: none measured (in real time the period sets it)")
    else:
        _p(f"  step p50 first tenth {o['step_ms_first_tenth']} ms, last tenth "
           f"{o['step_ms_last_tenth']} ms (drift {o.get('step_drift')})")
    if o.get("cpu_ms_per_step_first_tenth"):
        _p(f"  CPU ms per step, first tenth {o['cpu_ms_per_step_first_tenth']}")
        _p(f"  CPU ms per step, last tenth  {o['cpu_ms_per_step_last_tenth']}")
    for role, a in o["processes"].items():
        w = a["worst"]
        _p(f"  {role:6} x{a['processes']}: resident {w['rss_mib'][0]} -> {w['rss_mib'][1]} MiB, "
           f"{w['growth_kib_per_1k_steps']} KiB per 1000 steps (the fastest-growing one, "
           f"steps {w['steps_seen'][0]}-{w['steps_seen'][1]}); open files "
           f"{a['fds_max'][0]} -> {a['fds_max'][1]}, threads {a['threads_max'][0]} -> "
           f"{a['threads_max'][1]}")


def _lines_startup(o: dict[str, Any]) -> None:
    _p(f"startup: {o['robots']} robots, method {o['method']}, LLM {o['llm']}, medians of "
       f"{o['repeat']} start-ups from nothing")
    _p(f"  router and LLM listening  {o['stack_s']} s")
    _p(f"  simulator and robots joined (step 0 published)  {o['join_s']} s later")
    _p(f"  step 0 {_ms(o['first_step_s'])}, step 1 {_ms(o['second_step_s'])}; the team moves "
       f"{o['moving_s']} s after launch; exit {o['exit_s']} s after the last step")
    _p("  CPU ms by step 0's publish, per process (mean) and all together: "
       + ", ".join(f"{r} {c['mean']:.0f} / {c['sum']:.0f}"
                   for r, c in o["cpu_ms_at_join"].items())
       + f"; total {o['cpu_ms_at_join_total']:.0f}")


def _pacing(period: int | str) -> str:
    if period == "auto":
        return "the next decision once the team answered (auto)"
    return f"a decision every {period} tick(s)"


def _lines_realtime(o: dict[str, Any]) -> None:
    llm = f"latency {o['latency_s']} s" if o["llm"] == "fake" else f"LLM {o['llm']}"
    if o.get("latencies_s"):
        llm = f"latencies {o['latencies_s']} s"
    if o.get("stall"):
        k, m = o["stall"]
        llm += f", hung after {k} decisions for {'the rest' if m is None else m}"
    if o.get("llm_slots"):
        llm += f", {o['llm_slots']} call(s) at once (up to {o['fake_max_waiting']} waiting)"
    _p(f"realtime: {o['robots']} robots, method {o['method']}, {llm}, a "
       f"tick every {_ms(o['period_s'])}, {_pacing(o['decision_period'])} "
       f"(decisions started on {o['decision_ticks']} ticks) "
       f"(budget {_ms(o['decision_budget_s'])}); {o['ticks']} ticks after step 0")
    late, age, delay = o["late_ms"], o["age_ticks"], o["delay_ms"]
    _p(f"  tick late          p50 {late.get('p50')} ms  p90 {late.get('p90')} ms  max "
       f"{late.get('max')} ms")
    shares = o["age_share"] if len(o["age_share"]) <= 10 else f"{len(o['age_share'])} ages"
    model = o["model_ages"]
    if model is not None and len(model) > 10:
        model = f"{model[0]} to {model[-1]}"
    _p(f"  command age        p50 {age.get('p50')}  p90 {age.get('p90')}  max {age.get('max')} "
       f"ticks (mean {o['age_ms_mean']} ms); share by age {shares}; model {model}")
    _p(f"  observation -> command at the simulator  p50 {delay.get('p50')} ms  p90 "
       f"{delay.get('p90')} ms; {o['decisions_per_s']} decisions per robot and second")
    _p(f"  executed, robot-ticks by source  {o['sources']}; left out of the roster "
       f"{o.get('silent_robot_ticks', 0)}")
    _p(f"  proposals the LLM answered  {o['llm_share']} (by outcome {o['proposals']})")
