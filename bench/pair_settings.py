"""Compare two settings on the same benchmarks, interleaved, and print the medians side by side.

    python bench/pair_settings.py --a zenoh.mode=client --b zenoh.mode=peer [--repeat 3] \\
        [--out runs/pair.jsonl] "latency --robots 3 --episodes 2" "overhead --robots 5" ...

Each quoted benchmark runs as ``samalm bench ... --set A --json``, then with ``--set B``, and
that pair ``--repeat`` times (A, B, A, B, ...), so that the machine's load drifts over both
settings alike: on these shared VMs only figures measured in one sitting are comparable.
``--a``/``--b`` take several ``KEY=VALUE`` separated by commas, or ``-`` for the defaults;
``--a-dir``/``--b-dir`` run that side from another checkout (old code against new:
``git worktree add /tmp/old COMMIT``, then ``--a - --a-dir /tmp/old --b -``);
``--a-env``/``--b-env`` add ``KEY=VALUE`` to that side's environment (repeatable; every
process of the benchmark inherits it: ``--b-env 'ZENOH_RUNTIME=(rx: (worker_threads: 1))'``).
Every JSON line goes to ``--out`` as it arrives. The figure compared is the benchmark's
headline: ``ratio`` (step), ``ms_per_step`` (overhead), ``p50_ms``/``p90_ms`` (latency),
``wall_s`` (sweep), ``join_s``/``moving_s`` (startup); plus the whole-system CPU per step
where the benchmark reports it (``cpu_ms``), or by the joins (startup's ``cpu_ms_at_join``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from perf_report import bench

HEADLINE = ("ratio", "ms_per_step", "p50_ms", "p90_ms", "wall_s", "join_s", "moving_s",
            "cpu_ms_at_join_total")


def figures(out: dict[str, Any]) -> dict[str, float]:
    got = {k: float(out[k]) for k in HEADLINE if isinstance(out.get(k), int | float)}
    cpu = out.get("cpu_ms_per_step") or (out.get("cpu") or {}).get("cpu_ms_per_step")
    if isinstance(cpu, dict) and isinstance(cpu.get("total"), int | float):
        got["cpu_ms"] = float(cpu["total"])
    return got


def sets(spec: str) -> list[str]:
    if spec.strip() in ("", "-"):
        return []
    return [a for kv in spec.split(",") if kv.strip() for a in ("--set", kv.strip())]


def envs_of(items: list[str], ap: argparse.ArgumentParser) -> dict[str, str]:
    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            ap.error(f"--a-env/--b-env: expected KEY=VALUE, got {item!r}")
        out[key] = value
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True)
    ap.add_argument("--b", required=True)
    ap.add_argument("--a-dir", type=Path, default=None)
    ap.add_argument("--b-dir", type=Path, default=None)
    ap.add_argument("--a-env", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--b-env", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--out", type=Path, default=Path("runs/pair.jsonl"))
    ap.add_argument("benchmarks", nargs="+")
    a = ap.parse_args()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    envs = {"a": envs_of(a.a_env, ap), "b": envs_of(a.b_env, ap)}
    rows: dict[tuple[str, str], list[dict[str, float]]] = {}
    for i in range(a.repeat):
        for b in a.benchmarks:
            for side, spec, cwd in (("a", a.a, a.a_dir), ("b", a.b, a.b_dir)):
                out = bench([*shlex.split(b), *sets(spec)], a.timeout, cwd, envs[side])
                if out is None:
                    continue
                out.update(pair_side=side, pair_setting=spec, pair_run=i,
                           pair_dir=str(cwd or Path.cwd()), pair_env=envs[side])
                with a.out.open("a") as f:
                    f.write(json.dumps(out) + "\n")
                rows.setdefault((b, side), []).append(figures(out))
                print(f"{b} [{side}: {spec} {cwd or ''}] run {i}: {figures(out)}", flush=True)
    name = {s: f"{spec}{f' ({d})' if d else ''}"
               f"{''.join(f' {k}={v}' for k, v in envs[s].items())}" for s, spec, d in
            (("a", a.a, a.a_dir), ("b", a.b, a.b_dir))}
    print(f"\n| benchmark | figure | {name['a']} | {name['b']} |\n|---|---|---:|---:|")
    for b in a.benchmarks:
        keys = sorted({k for side in "ab" for r in rows.get((b, side), []) for k in r})
        for k in keys:
            cells = []
            for side in "ab":
                xs = [r[k] for r in rows.get((b, side), []) if k in r]
                runs = " / ".join(f"{x:g}" for x in xs)
                cells.append(f"{statistics.median(xs):g} ({runs})" if xs else "-")
            print(f"| `samalm bench {b}` | {k} | {cells[0]} | {cells[1]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
