"""The floor under `samalm bench step`: the same processes and messages with no work between.

    python bench/floor_step.py [--robots 20] [--latency 0.1] [--steps 40] [--json]

What a step of N robot processes costs on these cores before any of samalm's own work: a
router, the fake LLM server (`samalm llm fake`, a TEST DOUBLE) answering every call after
``--latency`` s, and N processes that each do only what a robot's step must do over samalm's
own :class:`~samalm.runtime.transport.Transport` and :class:`~samalm.llm.client.LLMClient`:

* wake on its observation (msgpack, from this process, which plays the simulator),
* one LLM call (a one-line prompt; the fake answers with a velocity),
* its bundle up the paper's chain (robot i waits for i+1's, adds its entry, sends it to i-1),
* the leader puts one decision for everybody; every robot answers it with its command.

That is 3N messages a step (samalm's 3N + 2 less the decision trace and the state), with no
world model, critic, fusion, prompt text or record. The step is timed from the observations'
publish to the last command, and reported as the ratio to the critical path (one call,
``--latency``) beside the CPU of every process per step (``/proc/<pid>/*/schedstat`` at
the first and the last measured step, divided by the steps, as `samalm bench step` reports
it; this process, the simulator's stand-in, included). Run both in one sitting to compare:
what this floor takes over the critical path no change inside samalm's decision can take
back.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import msgspec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from samalm.config import LLMConfig, ZenohConfig
from samalm.deadline import Deadline
from samalm.llm.answers import ActorAnswer
from samalm.llm.client import LLMClient
from samalm.runtime.procs import free_port, samalm_argv
from samalm.runtime.transport import Transport


class Obs(msgspec.Struct, array_like=True):
    step: int
    x: float
    y: float


class Entry(msgspec.Struct, array_like=True):
    robot: int
    vx: float
    vy: float


class Bundle(msgspec.Struct, array_like=True):
    step: int
    entries: list[Entry]


class Cmd(msgspec.Struct, array_like=True):
    step: int
    robot: int
    vx: float
    vy: float


ENC = msgspec.msgpack.Encoder()
WARM_STEPS = 3  # left out of the figures: the first steps open the routes and connections
MESSAGES = [{"role": "system", "content": "You steer a robot. Answer in JSON."},
            {"role": "user", "content": "Goal direction: [1.00, 0.00]. Velocity?"}]


async def _robot(rid: int, n: int, endpoint: str, llm_url: str, run: str) -> None:
    t = await Transport.open(ZenohConfig(connect=[endpoint], listen=[]))
    client = LLMClient(LLMConfig(base_url=llm_url, dialect="json_object", retries=0),
                       name=f"floor-{rid}")
    obs_dec, bundle_dec = msgspec.msgpack.Decoder(Obs), msgspec.msgpack.Decoder(Bundle)
    mine: dict[int, Entry] = {}
    below: dict[int, list[Entry]] = {}
    stop = asyncio.Event()

    def forward(step: int) -> None:
        if step not in mine or (rid < n - 1 and step not in below):
            return
        entries = [mine.pop(step), *below.pop(step, [])]
        if rid == 0:  # the leader: one decision for everybody, its own command as well
            decision = ENC.encode(Bundle(step, entries))
            t.publish(f"{run}/decision", decision)
            on_decision("", decision)
        else:
            t.publish(f"{run}/chain/{rid - 1}", ENC.encode(Bundle(step, entries)))

    async def propose(o: Obs) -> None:
        done = await client.complete(MESSAGES, ActorAnswer, Deadline.after(30.0))
        ans = done.value
        mine[o.step] = Entry(rid, float(ans.vx), float(ans.vy))
        forward(o.step)

    def on_obs(_key: str, payload: bytes) -> None:
        o = obs_dec.decode(payload)
        if o.step < 0:
            stop.set()
            return
        asyncio.get_running_loop().create_task(propose(o))

    def on_chain(_key: str, payload: bytes) -> None:
        b = bundle_dec.decode(payload)
        below[b.step] = b.entries
        forward(b.step)

    def on_decision(_key: str, payload: bytes) -> None:
        b = bundle_dec.decode(payload)
        e = next(e for e in b.entries if e.robot == rid)
        t.publish(f"{run}/cmd/{rid}", ENC.encode(Cmd(b.step, rid, e.vx, e.vy)))

    t.subscribe(f"{run}/obs/{rid}", on_obs)
    t.subscribe(f"{run}/chain/{rid}", on_chain)
    t.subscribe(f"{run}/decision", on_decision, remote_only=True)
    t.declare_token(f"{run}/alive/{rid}")
    try:
        await stop.wait()
    finally:
        await client.aclose()
        await t.close()


def _schedstat_ns(pids: list[int]) -> int:
    total = 0
    for pid in pids:
        try:
            for tid in os.listdir(f"/proc/{pid}/task"):
                with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                    total += int(f.read().split()[0])
        except (OSError, ValueError):
            pass  # a thread that ended between the listing and the read
    return total


async def _sim(n: int, steps: int, endpoint: str, run: str, pids: list[int]
               ) -> tuple[list[float], float]:
    t = await Transport.open(ZenohConfig(connect=[endpoint], listen=[]))
    cmd_dec = msgspec.msgpack.Decoder(Cmd)
    alive: set[str] = set()
    got: set[int] = set()
    all_in = asyncio.Event()
    step_now = [0]

    def on_cmd(_key: str, payload: bytes) -> None:
        c = cmd_dec.decode(payload)
        if c.step == step_now[0]:
            got.add(c.robot)
            if len(got) == n:
                all_in.set()

    t.watch_liveliness(f"{run}/alive/*", lambda k, a: alive.add(k) if a else None)
    t.subscribe(f"{run}/cmd/*", on_cmd)
    walls: list[float] = []
    try:
        end = time.monotonic() + 120
        while len(alive) < n:
            if time.monotonic() > end:
                raise SystemExit(f"floor_step: {len(alive)} of {n} robots up after 120 s")
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)  # every subscriber reaches the router
        cpu0 = 0
        for step in range(steps):
            if step == WARM_STEPS:  # sampled twice, not per step: reading /proc costs CPU too
                cpu0 = _schedstat_ns([*pids, os.getpid()])
            step_now[0] = step
            got.clear()
            all_in.clear()
            t0 = time.perf_counter()
            for rid in range(n):
                t.publish(f"{run}/obs/{rid}", ENC.encode(Obs(step, float(rid), 0.0)))
            await asyncio.wait_for(all_in.wait(), 60)
            walls.append(time.perf_counter() - t0)
            await asyncio.sleep(0.02)  # the simulator's own step work, roughly
        cpu_ms = (_schedstat_ns([*pids, os.getpid()]) - cpu0) / 1e6 / (steps - WARM_STEPS)
        for rid in range(n):
            t.publish(f"{run}/obs/{rid}", ENC.encode(Obs(-1, 0.0, 0.0)))
        await asyncio.sleep(0.3)
    finally:
        await t.close()
    return walls, cpu_ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--latency", type=float, default=0.1)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--role", choices=("sim", "robot"), default="sim", help=argparse.SUPPRESS)
    ap.add_argument("--id", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default="", help=argparse.SUPPRESS)
    ap.add_argument("--llm-url", default="", help=argparse.SUPPRESS)
    ap.add_argument("--run", default="", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role == "robot":
        asyncio.run(_robot(a.id, a.robots, a.endpoint, a.llm_url, a.run))
        return 0
    if a.robots < 1 or a.steps < 5 or a.latency < 0:
        print("floor_step: --robots >= 1, --steps >= 5, --latency >= 0", file=sys.stderr)
        return 2
    run = f"floor{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    llm_port = free_port()
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen(samalm_argv("router", "--listen", endpoint), **quiet),
             subprocess.Popen(samalm_argv("llm", "fake", "--port", str(llm_port),
                                          "--latency", str(a.latency)), **quiet)]
    me = [sys.executable, str(Path(__file__).resolve())]
    try:
        time.sleep(1.0)
        for rid in range(a.robots):
            procs.append(subprocess.Popen(
                [*me, "--role", "robot", "--id", str(rid), "--robots", str(a.robots),
                 "--endpoint", endpoint, "--llm-url", f"http://127.0.0.1:{llm_port}/v1",
                 "--run", run], **quiet))
        walls, cpu_ms = asyncio.run(_sim(a.robots, a.steps, endpoint, run,
                                       [p.pid for p in procs]))
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    warm_w = walls[WARM_STEPS:]
    step_ms = statistics.median(warm_w) * 1000.0
    out = {"bench": "floor_step", "robots": a.robots, "latency_s": a.latency,
           "steps": len(warm_w), "step_ms": round(step_ms, 2),
           "over_ms": round(step_ms - a.latency * 1000.0, 2),
           "ratio": round(step_ms / (a.latency * 1000.0), 3) if a.latency > 0 else None,
           "cpu_ms_per_step": round(cpu_ms, 1),
           "messages_per_step": 3 * a.robots, "load": round(os.getloadavg()[0], 1)}
    if not a.json:
        print(f"{a.robots} robots, {a.latency * 1000:.0f} ms calls: step {step_ms:.1f} ms "
              f"({out['over_ms']} ms over the call), CPU {out['cpu_ms_per_step']} ms per step")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
