"""CPU milliseconds of each piece of one robot's round, without profiler overhead.

    python bench/robot_cpu_parts.py [--robots 5] [--repeat 200]

Builds a real observation of a ``--robots`` team (the benchmark arena, 5 humans), then times
with ``time.process_time`` (CPU, not wall: the VM's run queue does not count) each piece a
robot runs per round: world model + text, prompt messages, the HTTP round trip of the LLM
client to the fake server (TEST DOUBLE, its own process, latency 0; client side CPU only;
both ``llm.http`` stacks, alternated three times),
the rule local critic, the Entry and its bundle (MessagePack encode + decode), and the
leader's global critic. Prints one JSON line of ms per call.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cpu_ms(fn: Any, repeat: int) -> float:
    t0 = time.process_time()
    for _ in range(repeat):
        fn()
    return round((time.process_time() - t0) * 1000 / repeat, 3)


async def _acpu_ms(fn: Any, repeat: int) -> float:
    t0 = time.process_time()
    for _ in range(repeat):
        await fn()
    return round((time.process_time() - t0) * 1000 / repeat, 3)


async def _main(a: argparse.Namespace) -> dict[str, Any]:
    import msgspec

    from samalm.benchmarks.setup import bench_config
    from samalm.config import LLMConfig
    from samalm.core.critics import CriticParams, RuleLocalCritic, global_critic
    from samalm.core.world_model import build_world_model, render_text
    from samalm.deadline import Deadline
    from samalm.llm.actor import LLMActor, result_trace
    from samalm.llm.answers import ActorAnswer
    from samalm.llm.client import LLMClient, response_format
    from samalm.llm.prompts import actor_messages
    from samalm.runtime.messages import BundleMsg, Codec, Entry
    from samalm.sim.env import CrowdEnv
    from samalm.sim.policies import goal_policy
    from tests.helpers.llm_servers import fake_llm_server

    cfg = bench_config(robots=a.robots, steps=12)
    env = CrowdEnv(cfg.sim)
    obs = env.reset(0)
    prev = obs
    obs, _, _ = env.step({r: goal_policy(o) for r, o in obs.items()})
    o, p = obs[0], prev[0]
    params = CriticParams.from_config(cfg.critic, cfg.sim)
    critic = RuleLocalCritic(params, True)
    n = a.repeat
    out: dict[str, Any] = {"robots": a.robots, "humans": cfg.sim.humans}
    out["world_model_and_text"] = _cpu_ms(
        lambda: render_text(build_world_model(o, p, hints=True)), n)
    text = render_text(build_world_model(o, p, hints=True))
    out["actor_messages"] = _cpu_ms(lambda: actor_messages(o, text, None, few_shot=True), n)
    out["response_format"] = _cpu_ms(lambda: response_format("json_schema", ActorAnswer), n)
    action = goal_policy(o)
    dl = Deadline.after(60)
    out["local_critic"] = await _acpu_ms(lambda: critic.score(o, action, dl), n)
    entries = [(obs[r], goal_policy(obs[r])) for r in sorted(obs)]
    out["global_critic_team"] = _cpu_ms(lambda: global_critic(entries, 1.0, params,
                                                              suggest=True), max(10, n // 10))
    with fake_llm_server(latency=0.0) as url:
        # Both HTTP stacks under httpx (llm.http), alternated so that load hits both alike.
        for _ in range(3):
            for http in ("httpcore", "aiohttp"):
                async with LLMClient(LLMConfig(base_url=url, http=http), name="parts") as client:
                    actor = LLMActor(client, few_shot=True, fallback="stop")
                    res = await actor.propose(o, text, None, dl)
                    ms = await _acpu_ms(lambda a=actor: a.propose(o, text, None, dl), n)
                out.setdefault(f"llm_actor_call_client_side_{http}", []).append(ms)
    meta = {"actor": result_trace(res)}
    entry = Entry(robot=0, round=0, obs=o, text=text, action=res.action, score=100.0,
                  reason="ok", meta=meta)
    slim = Entry(robot=0, round=0, obs=o, action=res.action, score=100.0, reason="ok")
    # What the global critic reads of an observation: me, humans, and arrived teammates only.
    o_min = msgspec.structs.replace(o, robots=tuple(r for r in o.robots if r.arrived))
    minimal = Entry(robot=0, round=0, obs=o_min, action=res.action, score=100.0, reason="ok")
    codec = Codec()
    bundle = BundleMsg(episode=0, step=1, round=0, sender=1,
                       entries=tuple([entry] * (a.robots - 1)), hops=())
    blob = codec.encode(bundle)
    slim_bundle = msgspec.structs.replace(bundle, entries=tuple([slim] * (a.robots - 1)))
    slim_blob = codec.encode(slim_bundle)
    out["entry_bytes"] = len(codec.encode(BundleMsg(episode=0, step=1, round=0, sender=1,
                                                    entries=(entry,), hops=())))
    out["entry_bytes_without_trace"] = len(codec.encode(BundleMsg(
        episode=0, step=1, round=0, sender=1, entries=(slim,), hops=())))
    out["entry_bytes_minimal_obs"] = len(codec.encode(BundleMsg(
        episode=0, step=1, round=0, sender=1, entries=(minimal,), hops=())))
    out["bundle_bytes_at_leader"] = len(blob)
    # Every hop re-sends the entries below it: sum over depths of (N - d) entries.
    per_round = a.robots * (a.robots - 1) // 2
    out["chain_bytes_per_round"] = per_round * out["entry_bytes"]
    out["chain_bytes_per_round_minimal"] = per_round * out["entry_bytes_minimal_obs"]
    out["bundle_encode_decode_at_leader"] = _cpu_ms(
        lambda: codec.decode(codec.encode(bundle), (BundleMsg,)), max(10, n // 10))
    out["bundle_encode_decode_without_trace"] = _cpu_ms(
        lambda: codec.decode(codec.encode(slim_bundle), (BundleMsg,)), max(10, n // 10))
    out["slim_bundle_bytes_at_leader"] = len(slim_blob)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=200)
    print(json.dumps(asyncio.run(_main(ap.parse_args()))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
