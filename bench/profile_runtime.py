"""Profile the runtime's own processes (pyinstrument) during one benchmark episode.

    python bench/profile_runtime.py [--robots 5] [--rounds 1] [--latency 0] [--steps 30] [--set K=V]
                                    [--profile sim,0,4] [--out /tmp/prof]

Starts a router and the fake LLM server (TEST DOUBLE) with ``LocalStack``, then the simulator
and one process per robot exactly as ``samalm.runtime.launcher.run_episode`` does, except that
the processes named in ``--profile`` (``sim`` and/or robot ids) run under
``python -m pyinstrument`` (call trees in ``OUT/<role>.txt``) or, with ``--tool cprofile``,
under cProfile with a CPU clock (``OUT/<role>.prof``). Each process exits on
the episode's result message, which is when pyinstrument writes its report.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

TOOL = "pyinstrument"


def _argv(profile: bool, out: Path, name: str, *args: str) -> list[str]:
    if not profile:
        return [sys.executable, "-m", "samalm.cli", *args]
    if TOOL == "cprofile":
        return [sys.executable, str(Path(__file__).with_name("cprofile_role.py")),
                str(out / f"{name}.prof"), *args]
    return [sys.executable, "-m", "pyinstrument", "--interval", "0.0005", "-r", "text",
            "-o", str(out / f"{name}.txt"), "-m", "samalm.cli", *args]


async def _main(a: argparse.Namespace) -> None:
    import msgspec

    from samalm.benchmarks.episodes import step_timings
    from samalm.benchmarks.setup import bench_config
    from samalm.runtime.launcher import LocalStack, write_config_json
    from samalm.runtime.procs import start_child, stop_children
    from samalm.sim.records import read_record

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = bench_config(robots=a.robots, rounds=a.rounds, steps=a.steps, critic=a.critic,
                       extra=a.set)
    targets = set(a.profile.split(",")) if a.profile else set()
    stack = LocalStack(cfg, "fake", log_dir=out / "logs", fake_latency=a.latency)
    await asyncio.to_thread(stack.start)
    children = []
    try:
        cfg = msgspec.structs.replace(
            cfg, llm=msgspec.structs.replace(cfg.llm, base_url=stack.llm_url),
            zenoh=msgspec.structs.replace(cfg.zenoh, mode="client", connect=stack.connect))
        conf = write_config_json(cfg, out / "prof.config.json")
        common = ["--config-json", str(conf), "--run", "prof"]
        rec_path = out / "episode.msgpack"
        sim = start_child("sim", _argv("sim" in targets, out, "sim", "sim", *common, "--seed",
                                       "0", "--record", str(rec_path)),
                          log_path=out / "logs" / "sim.log")
        children.append(sim)
        for rid in range(cfg.sim.robots):
            children.append(start_child(f"robot{rid}", _argv(
                str(rid) in targets, out, f"robot{rid}", "robot", *common, "--id", str(rid)),
                log_path=out / "logs" / f"robot{rid}.log"))
        await sim.wait(600)
        for c in children[1:]:
            await c.wait(20)
    finally:
        await stop_children(children)
        await asyncio.to_thread(stack.stop)
    rows = step_timings(read_record(rec_path))
    walls = sorted(r.wall_s for r in rows if r.step)
    if walls:
        print(f"median step {1000 * walls[len(walls) // 2]:.1f} ms over {len(walls)} steps "
              f"(profiled processes run slower)", file=sys.stderr)
    for t in sorted(targets):
        name = "sim" if t == "sim" else f"robot{t}"
        print(f"--- {name}: {out / (name + '.txt')}", file=sys.stderr)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--latency", type=float, default=0.0)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--critic", default="rule")
    ap.add_argument("--profile", default="sim,0")
    ap.add_argument("--out", default="/tmp/samalm-prof")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="configuration override (repeatable), e.g. sim.circle_radius=25 for "
                         "an episode long enough that start-up does not dominate")
    ap.add_argument("--tool", default="pyinstrument", choices=["pyinstrument", "cprofile"],
                    help="cprofile: CPU-time clock, OUT/<role>.prof (default pyinstrument)")
    args = ap.parse_args()
    global TOOL
    TOOL = args.tool
    asyncio.run(_main(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
