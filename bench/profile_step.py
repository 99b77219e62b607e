"""Profile one robot team's decision code in-process (pyinstrument), without Zenoh.

    python bench/profile_step.py [--robots 5] [--rounds 2] [--steps 10] [--concurrent]
                                 [--latency 0] [--html out.html]

Runs :func:`samalm.benchmarks.sequential.run_inprocess` (the runtime's RobotAgent, LeaderPlanner
and core.rounds against the in-process fake LLM server, the TEST DOUBLE) under pyinstrument and
prints the call tree, so a step's framework time can be attributed to world model, critics,
prompt building, the HTTP client or the fake server.
"""

from __future__ import annotations

import argparse
import asyncio
import sys


async def _main(args: argparse.Namespace) -> None:
    from samalm.benchmarks.sequential import run_inprocess
    from samalm.benchmarks.setup import bench_config
    from samalm.llm.fake import FakeLLMServer

    cfg = bench_config(robots=args.robots, rounds=args.rounds, steps=args.steps + 2,
                       critic=args.critic)
    server = FakeLLMServer(latency=args.latency)
    await server.start()
    try:
        url = f"http://127.0.0.1:{server.port}"
        await run_inprocess(cfg, 0, url, steps=2, concurrent=args.concurrent)  # warm up
        from pyinstrument import Profiler

        prof = Profiler(interval=0.0005, async_mode="enabled")
        prof.start()
        rows = await run_inprocess(cfg, 0, url, steps=args.steps, concurrent=args.concurrent)
        prof.stop()
    finally:
        await server.close()
    walls = sorted(w for w, _ in rows[1:])
    print(f"median step {1000 * walls[len(walls) // 2]:.1f} ms over {len(walls)} steps",
          file=sys.stderr)
    if args.html:
        with open(args.html, "w") as f:
            f.write(prof.output_html())
    print(prof.output_text(unicode=False, color=False, show_all=False))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--latency", type=float, default=0.0)
    ap.add_argument("--critic", default="rule")
    ap.add_argument("--concurrent", action="store_true")
    ap.add_argument("--html", default=None)
    asyncio.run(_main(ap.parse_args()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
