"""Run the issue-9 benchmarks several times and print the medians as Markdown tables.

    python bench/perf_report.py [--repeat 3] [--out runs/perf] [--only step,overhead,latency]
                                [--robots 3,5,10,20,50] [--rounds 1,2,3] [--latency 0.1]
                                [--sweep-cases 2] [--llm] [--set KEY=VALUE ...]

Each benchmark runs as its own ``samalm bench KIND ... --json`` subprocess (exactly the command
quoted in the table); every JSON line is appended to ``OUT/results.jsonl`` as it arrives, so an
interrupted report keeps what it measured, and ``--tables-only`` rebuilds the tables from it.
``--set`` goes to every step, overhead and latency command (compare settings in separate
``--out`` folders).
These VMs are shared and noisy: the tables quote medians over the repeats and the load seen.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def bench(args: list[str], timeout: float, cwd: Path | None = None,
          env: dict[str, str] | None = None) -> dict[str, Any] | None:
    """``samalm bench ARGS --json`` run from ``cwd`` (another checkout's code: ``-m`` puts
    the working directory first on the import path, for every process the bench starts),
    with ``env`` added to the environment (every process the bench starts inherits it)."""
    cmd = [sys.executable, "-m", "samalm.cli", "bench", *args, "--json"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False,
                              cwd=cwd, env={**os.environ, **env} if env else None)
    except subprocess.TimeoutExpired:
        print(f"  timed out: samalm bench {' '.join(args)}", file=sys.stderr)
        return None
    lines = proc.stdout.strip().splitlines()
    if not lines:
        print(f"  failed ({proc.returncode}): {proc.stderr.strip()[-300:]}", file=sys.stderr)
        return None
    out = json.loads(lines[-1])
    out["command"] = "samalm bench " + " ".join(shlex.quote(a) for a in args) + " --json"
    return out


def med(rows: list[dict[str, Any]], key: str) -> Any:
    xs = [r[key] for r in rows if isinstance(r.get(key), int | float)]
    return round(statistics.median(xs), 3) if xs else None


def plan(a: argparse.Namespace) -> list[tuple[str, list[str], float]]:
    only = set(a.only.split(","))
    robots = [int(x) for x in a.robots.split(",")]
    rounds = [int(x) for x in a.rounds.split(",")]
    jobs: list[tuple[str, list[str], float]] = []
    if "step" in only:
        for n in robots:
            for r in rounds:
                args = ["step", "--robots", str(n), "--latency", str(a.latency),
                        "--rounds", str(r), "--steps", str(a.steps)]
                if n > a.seq_max:
                    args += ["--seq-steps", "1"]
                jobs.append(("step", args, 600.0))
    if "overhead" in only:
        for n in robots:
            jobs.append(("overhead", ["overhead", "--robots", str(n), "--steps", str(a.steps)],
                         400.0))
    if "latency" in only:
        for n in (1, 3):
            jobs.append(("latency", ["latency", "--robots", str(n)], 300.0))
    if "sweep" in only:
        jobs.append(("sweep", ["sweep", "--cases", str(a.sweep_cases)], 3600.0))
    if "llm" in only:
        jobs.append(("llm", ["llm"], 1800.0))
    extra = [x for kv in a.set for x in ("--set", kv)]
    return [(name, args + extra if name in ("step", "overhead", "latency") else args, t)
            for name, args, t in jobs]


def tables(results: list[dict[str, Any]]) -> str:
    by: dict[tuple, list[dict[str, Any]]] = {}
    for r in results:
        key = (r["bench"], r.get("robots"), r.get("rounds"), r.get("latency_s"))
        by.setdefault(key, []).append(r)
    out: list[str] = []
    step = sorted((k for k in by if k[0] == "step"), key=lambda k: (k[1], k[2]))
    if step:
        out += ["| robots | rounds | step (ms) | critical path (ms) | ratio | sequential (ms) "
                "| speed-up | runs | load |", "|---|---|---|---|---|---|---|---|---|"]
        for k in step:
            rows = by[k]
            out.append(f"| {k[1]} | {k[2]} | {_ms(med(rows, 'step_s'))} | "
                       f"{_ms(med(rows, 'critical_path_s'))} | {med(rows, 'ratio')} | "
                       f"{_ms(med(rows, 'sequential_step_s'))} | {med(rows, 'speedup')} | "
                       f"{len(rows)} | {_load(rows)} |")
        out.append("")
    ov = sorted((k for k in by if k[0] == "overhead"), key=lambda k: k[1])
    if ov:
        out += ["| robots | framework ms/step (p50) | p90 | Zenoh messages/step | KiB/step "
                "| runs | load |", "|---|---|---|---|---|---|---|"]
        for k in ov:
            rows = by[k]
            p90 = statistics.median(r["step_ms"]["p90"] for r in rows)
            kib = statistics.median(r["messages"]["kbytes"] for r in rows)
            out.append(f"| {k[1]} | {med(rows, 'ms_per_step')} | {p90:.1f} | "
                       f"{med(rows, 'messages_per_step')} | {kib:.1f} | {len(rows)} | "
                       f"{_load(rows)} |")
        out.append("")
    lat = sorted((k for k in by if k[0] == "latency"), key=lambda k: k[1])
    if lat:
        out += ["| robots | p50 (ms) | p90 (ms) | p99 (ms) | runs | load |",
                "|---|---|---|---|---|---|"]
        for k in lat:
            rows = by[k]
            out.append(f"| {k[1]} | {med(rows, 'p50_ms')} | {med(rows, 'p90_ms')} | "
                       f"{med(rows, 'p99_ms')} | {len(rows)} | {_load(rows)} |")
        out.append("")
    for r in results:
        if r["bench"] == "sweep":
            out.append(f"sweep: {r['cases']} case(s) per cell, {r['wall_s']} s measured; "
                       f"whole sweep {r['full_sweep_s'] or r['full_sweep_s_extrapolated']} s"
                       f"{' (extrapolated)' if r['extrapolated'] else ''} -- {r['command']}")
        if r["bench"] == "llm":
            out.append(f"llm: {r['decision_s']} s/decision with prefix reuse, "
                       f"{r['decision_s_no_cache']} s without; {r['tokens_per_decision']} "
                       f"tokens/decision -- {r['command']}")
    return "\n".join(out)


def _ms(x: Any) -> str:
    return "-" if x is None else f"{1000 * x:.0f}"


def _load(rows: list[dict[str, Any]]) -> str:
    loads = [r.get("machine", {}).get("loadavg_1m") for r in rows]
    loads = [x for x in loads if isinstance(x, int | float)]
    return f"{statistics.median(loads):.1f}" if loads else "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="runs/perf")
    ap.add_argument("--only", default="step,overhead,latency")
    ap.add_argument("--robots", default="3,5,10,20,50")
    ap.add_argument("--rounds", default="1,2,3")
    ap.add_argument("--latency", type=float, default=0.1)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--seq-max", type=int, default=20,
                    help="bigger teams time one sequential step only (default 20)")
    ap.add_argument("--sweep-cases", type=int, default=2)
    ap.add_argument("--tables-only", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="configuration override for every step/overhead/latency run")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.jsonl"
    if not a.tables_only:
        jobs = plan(a)
        for rep in range(a.repeat):
            for _name, args, timeout in jobs:
                t0 = time.monotonic()
                print(f"[{rep + 1}/{a.repeat}] samalm bench {' '.join(args)}", file=sys.stderr,
                      flush=True)
                r = bench(args, timeout)
                if r is None:
                    continue
                r["repeat"] = rep
                with path.open("a") as f:
                    f.write(json.dumps(r) + "\n")
                print(f"    {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    results = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] \
        if path.exists() else []
    print(tables(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
