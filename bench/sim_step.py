"""Milliseconds per simulator step for 10, 50, 200 and 1000 humans with 5 robots.

Run: ``.venv/bin/python bench/sim_step.py [--steps 300] [--repeat 3]``. Prints one JSON object
per line (``{"humans": N, "ms_per_step": ...}``) and a last line with the 2 ms target check at
200 humans. ``ms_per_step`` is the median wall time of a step (see ``samalm.sim.bench``); with
``--repeat`` the best of the repeats is kept, as ``timeit`` does, because on a shared machine
other processes only ever add time. Pin it to one core with ``taskset -c 0``.
"""

from __future__ import annotations

import argparse
import json

from samalm.sim.bench import bench_config, measure

SWEEP = (10, 50, 200, 1000)
TARGET_MS_AT_200 = 2.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--robots", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    results = {}
    for n in SWEEP:
        runs = [measure(bench_config(n, args.robots), args.steps, seed=k)
                for k in range(max(1, args.repeat))]
        best = min(runs, key=lambda r: r["ms_per_step"])
        results[n] = best["ms_per_step"]
        print(json.dumps({"humans": n, "robots": args.robots, "repeats": len(runs),
                          **{k: round(v, 4) for k, v in best.items()}}), flush=True)
    print(json.dumps({"target_ms_at_200": TARGET_MS_AT_200,
                      "met": results[200] < TARGET_MS_AT_200}))


if __name__ == "__main__":
    main()
