"""Per-step CPU of each function: a long profiled episode minus a short one (start-up cancels).

    python bench/profile_runtime.py --robots 5 --latency 0.1 --steps 12 --profile 2 \\
        --tool cprofile --out /tmp/profS
    python bench/profile_runtime.py --robots 5 --latency 0.1 --steps 400 \\
        --set sim.circle_radius=40 --profile 2 --tool cprofile --out /tmp/profL
    python bench/prof_diff.py /tmp/profL/robot2.prof /tmp/profS/robot2.prof --steps 116

A profile of a robot process is mostly its start-up (imports, the first connections) unless
the episode is long; subtracting a short episode's profile leaves what the extra steps cost.
``--steps`` is the difference in measured steps (``profile_runtime`` prints each episode's).
Times are cProfile's CPU clock, so calls into many small Python functions read higher than
they run without the profiler: compare functions with each other, not with wall time.
"""

from __future__ import annotations

import argparse
import pstats
import sys


def per_step(long_path: str, short_path: str, steps: float
             ) -> list[tuple[float, float, float, str]]:
    """``(tottime_us, cumtime_us, calls)`` per step and the function's name, heaviest first."""
    long_stats = pstats.Stats(long_path).stats  # type: ignore[attr-defined]
    short_stats = pstats.Stats(short_path).stats  # type: ignore[attr-defined]
    rows = []
    for func, (_, calls, tot, cum, _) in long_stats.items():
        _, s_calls, s_tot, s_cum, _ = short_stats.get(func, (0, 0, 0.0, 0.0, None))
        file, line, name = func
        where = file.split("site-packages/")[-1]
        rows.append(((tot - s_tot) / steps * 1e6, (cum - s_cum) / steps * 1e6,
                     (calls - s_calls) / steps, f"{where}:{line}({name})"))
    return sorted(rows, key=lambda r: -r[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("long")
    ap.add_argument("short")
    ap.add_argument("--steps", type=float, required=True,
                    help="measured steps of the long episode minus the short one's")
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--sort", choices=["tottime", "cumtime"], default="tottime")
    a = ap.parse_args()
    if a.steps <= 0:
        print("--steps: must be > 0", file=sys.stderr)
        return 2
    rows = per_step(a.long, a.short, a.steps)
    if a.sort == "cumtime":
        rows.sort(key=lambda r: -r[1])
    print(f"per step: {sum(r[0] for r in rows) / 1000:.2f} ms of CPU (profiled)")
    for tot, cum, calls, name in rows[:a.top]:
        print(f"{tot:8.1f} us own {cum:8.1f} us with callees {calls:6.1f} calls  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
