"""A step over slow links: every process on its own host, one router in the middle.

    python bench/link_delay.py [--robots 5,10] [--delays 0,1,2,5] [--uplinks chain,direct]
                               [--latency 0.1] [--steps 12] [--episodes 1] [--set K=V ...]

What an engineer deploying a fleet asks first: how much does the network add to a step?
These VMs have no ``netem``, so the links are emulated: the router and the fake LLM (TEST
DOUBLE, ``--latency`` s per answer) start as in ``samalm bench step``; then, for each delay d,
a ``bench/delay_proxy.py`` process holds every byte d ms each way between the router and
whatever connects to it, and the simulator and every robot connect through it. Each process
is then a host whose link to the router is one-way d, the topology of robots on Wi-Fi to a
base station that runs the router (the LLM is reached directly: its latency is ``--latency``).
``--delays`` takes ``none`` too: no proxy at all, the benchmark's usual loopback.

A message between two processes crosses two links, 2d. With the chain uplink (the paper's) a
round is, after the LLM calls: the observations (2d), N-1 bundles one after another up the
chain (2d each), the decision fanned out (2d) and the commands (2d), so the model is
``step = critical path + framework + 2d (N + 2)``; with the direct uplink every bundle goes
straight to the leader, ``+ 8d`` for any N. Printed per case: the step (median of steps 1..),
its excess over the step at d = 0 through the proxy, the model's 2d(N+2) or 8d, the hold
times the proxy really gave, and then one JSON line. Zenoh's peer mode would bypass the proxy
(peers link directly), so it is refused here.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def model_excess_ms(delay_ms: float, robots: int, uplink: str, rounds: int = 1) -> float:
    """The links' share of a step: message hops on the step's longest path x 2d (pure).

    Per round the bundles climb N-1 hops (chain) or one (direct); between rounds the re-query
    goes down one; once per step the observations, the decision and the commands.

    >>> model_excess_ms(5.0, 10, "chain")
    120.0
    >>> model_excess_ms(5.0, 10, "direct")
    40.0
    >>> model_excess_ms(1.0, 3, "chain", rounds=2)
    16.0
    """
    up = robots - 1 if uplink == "chain" else min(1, robots - 1)
    hops = 3 + rounds * up + (rounds - 1)
    return 2.0 * delay_ms * hops


def link_kib(links: list[list[int]], steps: float) -> dict[str, float] | None:
    """Each process's link as KiB per step, into the router and out of it: the median link
    and the busiest (the simulator's: every observation out, every command in); pure. A link
    that carried nothing is left out: the port probe that saw the proxy start.

    >>> link_kib([[1024, 4096], [2048, 2048], [10240, 20480], [0, 0]], 2)
    {'links': 3, 'p50_in': 1.0, 'max_in': 5.0, 'p50_out': 2.0, 'max_out': 10.0}
    """
    links = [c for c in links if c[0] or c[1]]
    if not links or steps <= 0:
        return None
    ins = sorted(a / 1024 / steps for a, _ in links)
    outs = sorted(b / 1024 / steps for _, b in links)
    return {"links": len(links), "p50_in": round(ins[len(ins) // 2], 2),
            "max_in": round(ins[-1], 2), "p50_out": round(outs[len(outs) // 2], 2),
            "max_out": round(outs[-1], 2)}


def _parse_list(text: str, kind: type, name: str) -> list[Any]:
    try:
        return [x if x == "none" else kind(x) for x in (p.strip() for p in text.split(",")) if x]
    except ValueError:
        print(f"link_delay: --{name}: not a comma-separated list: {text!r}", file=sys.stderr)
        raise SystemExit(2) from None


async def _case(cfg: Any, seeds: list[int], stack: Any, delay: Any, out_dir: Path
                ) -> dict[str, Any]:
    from types import SimpleNamespace

    from samalm.benchmarks.anatomy import anatomy_medians
    from samalm.benchmarks.episodes import run_one
    from samalm.benchmarks.stats import median
    from samalm.runtime.procs import free_port, wait_port

    proxy = None
    via = stack
    if delay != "none":
        port = free_port()
        router = stack.connect[0].removeprefix("tcp/")
        proxy = subprocess.Popen(
            [sys.executable, str(ROOT / "bench" / "delay_proxy.py"), "--listen",
             f"127.0.0.1:{port}", "--to", router, "--delay-ms", str(delay)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        if not await asyncio.to_thread(wait_port, "127.0.0.1", port, 20.0):
            proxy.kill()
            raise SystemExit("link_delay: the delay proxy did not start")
        via = SimpleNamespace(connect=[f"tcp/127.0.0.1:{port}"], llm_url=stack.llm_url)
    runs = []
    try:
        for seed in seeds:
            runs.append(await run_one(cfg, seed, via, out_dir, count=False, cpu=False))
    finally:
        held: dict[str, Any] = {}
        if proxy is not None:
            proxy.terminate()
            out, _ = await asyncio.to_thread(proxy.communicate, timeout=20)
            lines = out.strip().splitlines()
            held = json.loads(lines[-1]) if lines else {}
    walls = [s.wall_s for r in runs for s in r.steps if s.step != 0]
    a = anatomy_medians([x for r in runs for x in r.anatomy if x.step != 0])
    return {"delay_ms": delay, "step_ms": round(median(walls) * 1e3, 2) if walls else None,
            "steps_measured": len(walls), "statuses": [r.status for r in runs],
            "last_bundle_ms": a.get("last_bundle_ms"), "decision_ms": a.get("decision_ms"),
            "hold_p50_ms": held.get("hold_p50_ms"), "hold_p90_ms": held.get("hold_p90_ms"),
            "link_kib_per_step": link_kib(held.get("links") or [],
                                          median([len(r.steps) for r in runs] or [0]))}


async def _run(a: argparse.Namespace) -> dict[str, Any]:
    from samalm.benchmarks.setup import bench_config, pick_seeds
    from samalm.benchmarks.stats import machine
    from samalm.runtime.launcher import LocalStack

    results = []
    with tempfile.TemporaryDirectory(prefix="samalm-link-") as tmp:
        stack = LocalStack(None, "fake", log_dir=Path(tmp) / "logs", fake_latency=a.latency)
        await asyncio.to_thread(stack.start)
        try:
            for n in a.robots:
                for uplink in a.uplinks:
                    cfg = bench_config(robots=n, rounds=1, steps=a.steps,
                                       extra=[f"runtime.uplink={uplink}", *a.set])
                    seeds = pick_seeds(cfg, a.episodes, a.steps)
                    base = None
                    for d in a.delays:
                        r = await _case(cfg, seeds, stack, d, Path(tmp))
                        r.update(robots=n, uplink=uplink)
                        if d == 0:
                            base = r["step_ms"]
                        if d not in ("none", 0) and base is not None and r["step_ms"]:
                            r["excess_ms"] = round(r["step_ms"] - base, 2)
                            r["model_excess_ms"] = model_excess_ms(float(d), n, uplink)
                            if r["hold_p50_ms"]:  # the delay the proxy really gave
                                r["model_at_held_ms"] = round(
                                    model_excess_ms(r["hold_p50_ms"], n, uplink), 2)
                        results.append(r)
                        print(f"link_delay robots={n} uplink={uplink} d={d} ms: "
                              f"step {r['step_ms']} ms, excess {r.get('excess_ms', '-')} ms "
                              f"(model {r.get('model_excess_ms', '-')}, at the held delay "
                              f"{r.get('model_at_held_ms', '-')}), proxy held p50 "
                              f"{r['hold_p50_ms']} ms", file=sys.stderr, flush=True)
        finally:
            await asyncio.to_thread(stack.stop)
    return {"bench": "link_delay", "latency_s": a.latency, "steps": a.steps,
            "episodes": a.episodes, "results": results, "machine": machine()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="5,10")
    ap.add_argument("--delays", default="0,1,2,5", help="one-way ms per link; 'none': no proxy")
    ap.add_argument("--uplinks", default="chain,direct")
    ap.add_argument("--latency", type=float, default=0.1)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    a.robots = _parse_list(a.robots, int, "robots")
    a.delays = _parse_list(a.delays, float, "delays")
    a.delays = [int(d) if d != "none" and float(d).is_integer() else d for d in a.delays]
    a.uplinks = _parse_list(a.uplinks, str, "uplinks")
    bad = [u for u in a.uplinks if u not in ("chain", "direct")]
    if bad or not a.uplinks:
        print(f"link_delay: --uplinks: chain and/or direct, got {bad or 'nothing'}",
              file=sys.stderr)
        return 2
    if not 0 <= a.latency <= 600:
        print(f"link_delay: --latency: must be in [0, 600] s, got {a.latency}", file=sys.stderr)
        return 2
    if any(d != "none" and not 0 <= d <= 1000 for d in a.delays) or not a.delays:
        print("link_delay: --delays: each in [0, 1000] ms or 'none'", file=sys.stderr)
        return 2
    if any(s.replace(" ", "").startswith("zenoh.mode=peer") for s in a.set):
        print("link_delay: peer links would bypass the delay proxy; use the default client "
              "mode", file=sys.stderr)
        return 2
    from samalm.errors import SamalmError

    try:
        out = asyncio.run(_run(a))
    except SamalmError as exc:
        print(f"link_delay: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
