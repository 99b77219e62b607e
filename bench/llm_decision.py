"""Benchmark: one LLM actor decision on the embedded model (SmolLM2-135M via llama.cpp).

Prints one JSON line:

* ``decision_s``: seconds per actor decision (p50, mean, min, max) over observations that share
  the static prompt prefix (T̄ + few-shot turns), after one warm-up call;
* ``prompt_tokens`` / ``completion_tokens`` per decision (mean);
* ``prefix_cache``: the gain from reusing the static prefix. llama-cpp-python keeps the KV
  cache of the previous prompt and evaluates only what follows the longest common prefix. The
  control runs the same prompts with a unique nonce at the very start of the system turn, so
  nothing can be reused. Measured twice: on full decisions, and on prefill only
  (``max_tokens=1``, no grammar), which isolates the prompt evaluation;
* ``probes``: does the model copy the goal / safer velocity of the world model's hints, with
  and without the two few-shot examples.

Usage: ``python bench/llm_decision.py [--url http://127.0.0.1:8080] [--calls 6]``
(without ``--url`` it starts the embedded server on a free port and stops it afterwards).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import statistics
import sys
import time

import httpx

from samalm.config import LLMConfig
from samalm.core.world_model import build_world_model, render_text
from samalm.deadline import Deadline
from samalm.llm.actor import LLMActor
from samalm.llm.client import LLMClient, endpoint_url
from samalm.llm.embedded import EmbeddedServer
from samalm.llm.prompts import actor_messages
from samalm.logs import configure_logging
from samalm.state import HumanObs, Observation, SelfState


def _obs(i: int) -> Observation:
    """Varied observations: robot on a circle, 2-3 humans at different offsets."""
    a = 0.7 * i
    px, py = 4.0 * math.cos(a), 4.0 * math.sin(a)
    me = SelfState(id=i % 3, type=("mobile", "dog", "drone")[i % 3], px=px, py=py,
                   vx=0.0, vy=0.0, gx=-px, gy=-py, radius=0.3,
                   v_pref=(1.25, 1.0, 1.5)[i % 3], rho_pref=(0.45, 0.3, 0.85)[i % 3],
                   heading=a + math.pi)
    humans = tuple(
        HumanObs(id=j, px=px * (0.6 - 0.25 * j) + 0.4 * j, py=py * (0.6 - 0.25 * j) - 0.3 * j,
                 vx=0.4 * math.cos(a + j), vy=0.4 * math.sin(a + j), radius=0.3)
        for j in range(2 + i % 2)
    )
    return Observation(step=i, time=0.25 * i, dt=0.25, me=me, humans=humans)


def _probe_obs() -> list[tuple[str, Observation]]:
    def one(p, g, h, rtype="mobile", v_pref=1.25, rho=0.45):
        me = SelfState(id=0, type=rtype, px=p[0], py=p[1], vx=0.0, vy=0.0, gx=g[0], gy=g[1],
                       radius=0.3, v_pref=v_pref, rho_pref=rho, heading=0.0)
        hs = tuple(HumanObs(id=k, px=x, py=y, vx=vx, vy=vy, radius=0.3)
                   for k, (x, y, vx, vy) in enumerate(h))
        return Observation(step=5, time=1.25, dt=0.25, me=me, humans=hs)

    return [
        ("free", one((-3.0, 0.0), (3.0, 0.0), [(0.0, 3.0, 0.0, -0.2)])),
        ("free2", one((1.0, 3.0), (-2.0, -1.0), [(3.0, -2.0, 0.3, 0.0)], "dog", 1.0, 0.3)),
        ("close", one((0.0, -2.0), (0.0, 3.0), [(0.1, -1.2, 0.0, -0.5)])),
        ("close2", one((2.0, 1.0), (-3.0, -2.0), [(1.0, 0.0, 0.5, 0.5), (3.0, 3.0, 0, 0)],
                       "drone", 1.5, 0.85)),
    ]


def _stats(xs: list[float]) -> dict[str, float]:
    return {"p50": round(statistics.median(xs), 3), "mean": round(statistics.fmean(xs), 3),
            "min": round(min(xs), 3), "max": round(max(xs), 3), "n": len(xs)}


async def _decisions(client: LLMClient, texts: list[tuple[Observation, str]], *, salt: bool):
    actor = LLMActor(client, few_shot=True, fallback="stop")
    lat, ptok, ctok, ok = [], [], [], 0
    for k, (obs, text) in enumerate(texts):
        if salt:  # a unique first token: no prefix in common with any earlier prompt
            msgs = actor_messages(obs, text, None, few_shot=True)
            msgs[0] = {"role": "system", "content": f"[run {time.time_ns()}-{k}] "
                       + msgs[0]["content"]}
            t0 = time.monotonic()
            try:
                from samalm.llm.answers import ActorAnswer

                done = await client.complete(msgs, ActorAnswer, Deadline.after(120))
                ok += 1
                ptok.append(done.prompt_tokens)
                ctok.append(done.completion_tokens)
            except Exception:  # counted by the client
                pass
            lat.append(time.monotonic() - t0)
        else:
            t0 = time.monotonic()
            r = await actor.propose(obs, text, None, Deadline.after(120))
            lat.append(time.monotonic() - t0)
            ok += r.ok
            ptok.append(r.prompt_tokens)
            ctok.append(r.completion_tokens)
    return lat, ptok, ctok, ok


def _prefill(url: str, texts: list[tuple[Observation, str]], *, salt: bool) -> list[float]:
    out = []
    with httpx.Client(timeout=120, trust_env=False) as http:  # the embedded server, on loopback
        for k, (obs, text) in enumerate(texts):
            msgs = actor_messages(obs, text, None, few_shot=True)
            if salt:
                msgs[0] = {"role": "system", "content": f"[run {time.time_ns()}-{k}] "
                           + msgs[0]["content"]}
            t0 = time.monotonic()
            r = http.post(endpoint_url(url), json={"messages": msgs, "max_tokens": 1,
                                               "temperature": 0.0})
            r.raise_for_status()
            out.append(time.monotonic() - t0)
    return out


async def _probes(client: LLMClient) -> list[dict]:
    results = []
    for name, obs in _probe_obs():
        wm = build_world_model(obs, None, hints=True)
        assert wm.hints is not None
        expect = wm.hints.safer_velocity or wm.hints.goal_velocity
        kind = "safer" if wm.hints.safer_velocity else "goal"
        row = {"case": name, "expect": kind, "hint": [round(expect[0], 2), round(expect[1], 2)]}
        for few in (True, False):
            r = await LLMActor(client, few_shot=few, hints=True, fallback="stop").propose(
                obs, render_text(wm), None, Deadline.after(120))
            a = r.raw_action or r.action
            copied = r.ok and math.hypot(a.vx - expect[0], a.vy - expect[1]) <= 0.05
            row["few_shot" if few else "zero_shot"] = {
                "answer": [round(a.vx, 3), round(a.vy, 3)], "ok": r.ok, "copied": copied}
        results.append(row)
    return results


async def _run(url: str, calls: int) -> dict:
    cfg = LLMConfig(base_url=url, dialect="auto", timeout_s=120.0, retries=0)
    texts = [(o, render_text(build_world_model(o, None, hints=True)))
             for o in (_obs(i) for i in range(calls))]
    async with LLMClient(cfg, name="bench") as client:
        t0 = time.monotonic()
        first = await LLMActor(client, few_shot=True, fallback="stop").propose(
            texts[0][0], texts[0][1], None, Deadline.after(120))
        cold = time.monotonic() - t0
        lat, ptok, ctok, ok = await _decisions(client, texts[1:] + texts[:1], salt=False)
        lat_nc, _, ctok_nc, ok_nc = await _decisions(client, texts[1:] + texts[:1], salt=True)
        pre = _prefill(url, texts, salt=False)
        pre_nc = _prefill(url, texts, salt=True)
        probes = await _probes(client)
        dialect = client.dialect
    return {
        "bench": "llm_decision",
        "model": "SmolLM2-135M-Instruct Q4_1 (llama-cpp-python server)",
        "dialect": dialect,
        "cold_first_decision_s": round(cold, 3),
        "first_ok": first.ok,
        "decision_s": _stats(lat),
        "decisions_ok": f"{ok}/{len(lat)}",
        "prompt_tokens": round(statistics.fmean(ptok), 1),
        "completion_tokens": round(statistics.fmean(ctok), 1),
        "prefix_cache": {
            "decision_s_shared_prefix": _stats(lat),
            "decision_s_no_reuse": _stats(lat_nc),
            "completion_tokens_no_reuse": round(statistics.fmean(ctok_nc), 1) if ctok_nc else None,
            "decisions_ok_no_reuse": f"{ok_nc}/{len(lat_nc)}",
            "decision_speedup": round(statistics.median(lat_nc) / statistics.median(lat), 2),
            "prefill_s_shared_prefix": _stats(pre),
            "prefill_s_no_reuse": _stats(pre_nc),
            "prefill_speedup": round(statistics.median(pre_nc) / statistics.median(pre), 2),
        },
        "probes": probes,
        "probe_copied": {
            "few_shot": sum(p["few_shot"]["copied"] for p in probes),
            "zero_shot": sum(p["zero_shot"]["copied"] for p in probes),
            "of": len(probes),
        },
        "loadavg_1m": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default=None, help="an already running server (default: start one)")
    ap.add_argument("--calls", type=int, default=6)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    configure_logging("warning", json=True)  # logs on stderr: stdout holds the one JSON line
    if args.calls < 2:
        print("llm_decision: --calls must be >= 2", file=sys.stderr)
        return 2
    # SIGTERM (e.g. from `timeout`) unwinds normally, so the embedded server is stopped.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if args.url:
        out = asyncio.run(_run(args.url, args.calls))
    else:
        with EmbeddedServer(n_threads=args.threads) as srv:
            out = asyncio.run(_run(srv.url, args.calls))
            out["threads"] = srv.n_threads
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
