"""Where the first milliseconds of a step go: an observation's way into each robot's LLM call.

    python bench/obs_timeline.py [--robots 10] [--episodes 1] [--set K=V ...]

``samalm bench step`` tells when the last robot *started* its proposal; this says why. It runs
``samalm bench step --robots N --seq-steps 0`` (fake LLM at 100 ms, TEST DOUBLE) with
``bench/timeline_site`` on ``PYTHONPATH``, whose ``sitecustomize`` stamps, in the simulator and
every robot process, the moments of ``bench/timeline_site/sitecustomize.py``'s docstring. Per
step (steps 0 and 1 left out: first connections), every stamp is taken as milliseconds after
the simulator put the step's first observation; the medians, 90th percentiles and maxima over
robots and steps are printed, then one JSON line.

Stamps are matched to steps by time (a step's first publish opens it), so they hold for the
lock-step benchmark only, where a step's observations go out after the last one's commands.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

POINTS = ("rx", "loop", "world_text", "http_sent", "http_answered")
GAP_S = 0.02  # publishes closer than this belong to one step's burst


def step_starts(publishes: list[float]) -> list[tuple[float, float]]:
    """(first, last) publish of each step's burst, from the simulator's publish stamps (pure).

    >>> step_starts([1.0, 1.0004, 1.0009, 1.2, 1.2003])
    [(1.0, 1.0009), (1.2, 1.2003)]
    """
    bursts: list[list[float]] = []
    for t in sorted(publishes):
        if bursts and t - bursts[-1][-1] <= GAP_S:
            bursts[-1].append(t)
        else:
            bursts.append([t])
    return [(b[0], b[-1]) for b in bursts]


def offsets(starts: list[tuple[float, float]], notes: list[tuple[str, float]], skip: int = 2
            ) -> dict[str, list[float]]:
    """One robot's stamps as ms after its step's first publish; the first of each kind per
    step counts (a re-query round's later calls do not); steps before ``skip`` left out (pure).

    >>> offsets([(1.0, 1.001), (2.0, 2.001)], [("rx", 1.004), ("rx", 2.003), ("loop", 2.005)],
    ...         skip=0)
    {'rx': [4.0, 3.0], 'loop': [5.0]}
    """
    firsts = [s for s, _ in starts]
    seen: dict[tuple[int, str], float] = {}
    for what, t in notes:
        k = max((i for i, s in enumerate(firsts) if s <= t), default=-1)
        if k >= skip and (k, what) not in seen:
            seen[k, what] = t
    out: dict[str, list[float]] = {}
    for (k, what), t in sorted(seen.items()):
        out.setdefault(what, []).append(round((t - firsts[k]) * 1e3, 3))
    return out


def _pct(xs: list[float], q: float) -> float:
    ys = sorted(xs)
    return ys[min(len(ys) - 1, int(q * len(ys)))]


def summarize(directory: Path) -> dict[str, Any]:
    from samalm.benchmarks.stats import median

    sims = sorted(directory.glob("sim-*.json"))
    if not sims:
        raise SystemExit("obs_timeline: the simulator wrote no stamps (did the run start?)")
    notes = json.loads(sims[0].read_text())
    starts = step_starts([t for what, t in notes if what == "publish"])
    merged: dict[str, list[float]] = {}
    for path in sorted(directory.glob("robot-*.json")):
        for what, xs in offsets(starts, [tuple(n) for n in json.loads(path.read_text())]).items():
            merged.setdefault(what, []).extend(xs)
    spread = [(b - a) * 1e3 for a, b in starts[2:]]
    out: dict[str, Any] = {"steps": max(0, len(starts) - 2),
                           "publish_spread_ms": round(median(spread), 3) if spread else None}
    for what in POINTS:
        xs = merged.get(what, [])
        out[what] = ({"p50": round(median(xs), 2), "p90": round(_pct(xs, 0.9), 2),
                      "max": round(max(xs), 2), "n": len(xs)} if xs else None)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    if a.robots < 1 or a.episodes < 1:
        ap.error("--robots and --episodes must be >= 1")
    with tempfile.TemporaryDirectory(prefix="samalm-timeline-") as tmp:
        env = {**os.environ, "SAMALM_TIMELINE_DIR": tmp,
               "PYTHONPATH": os.pathsep.join(
                   [str(ROOT / "bench" / "timeline_site"), str(ROOT),
                    *filter(None, [os.environ.get("PYTHONPATH")])])}
        cmd = [sys.executable, "-m", "samalm.cli", "bench", "step", "--robots", str(a.robots),
               "--episodes", str(a.episodes), "--seq-steps", "0", "--json"]
        for item in a.set:
            cmd += ["--set", item]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr[-2000:])
            return proc.returncode
        step = json.loads(proc.stdout.strip().splitlines()[-1])
        out = {"bench": "obs_timeline", "robots": a.robots, "step_ms": step["step_ms"]["p50"],
               **summarize(Path(tmp))}
    print(f"obs_timeline: {a.robots} robots, {out['steps']} steps, step p50 {out['step_ms']} ms; "
          f"the simulator put all observations within {out['publish_spread_ms']} ms")
    for what in POINTS:
        v = out[what]
        if v:
            print(f"  {what:14s} p50 {v['p50']:7.2f}  p90 {v['p90']:7.2f}  max {v['max']:7.2f} ms")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
