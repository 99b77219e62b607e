"""The LLM endpoint misbehaves: every step still completes within its deadline, with the
configured fallback, and the record counts the fallbacks per kind.

One episode per fault through the real runtime (router, simulator, three robot processes) and
the fake LLM server (TEST DOUBLE) answering every request with that fault; "refused" points the
robots at a port nobody listens on.
"""

from __future__ import annotations

from collections import Counter

import pytest

from samalm.config import ROBOT_TYPES
from samalm.runtime.launcher import run_episode
from samalm.runtime.procs import free_port
from tests.faults.helpers import short_config
from tests.helpers.llm_servers import fake_llm_server, fake_stats

pytestmark = pytest.mark.slow

DEADLINE = 1.5
STEPS = 3
OVERRIDES = ["method=samalm", f"sim.time_limit={STEPS * 0.25}",
             f"runtime.step_deadline_s={DEADLINE}", "runtime.round_deadline_s=0.8",
             "llm.timeout_s=10.0"]

# fault -> the error kind the actor reports (None: a usable answer, no fallback)
CASES = {
    "slow": "timeout",  # the server stalls 30 s, far past the deadline
    "http500": "http",
    "refused": "connect",
    "drop": "dropped",
    "garbage": "parse",
    "truncated": "parse",
    "nan": "parse",
    "bigbody": "parse",
    "huge": None,  # valid JSON, 1e6 m/s: clamped to the robot's preferred speed
}


@pytest.mark.parametrize("fault", list(CASES))
async def test_llm_fault_costs_a_fallback_never_a_step(router, tmp_path, figure, fault):
    cfg = short_config("fov360_h5_r3", *OVERRIDES)
    if fault == "refused":
        url, stats = f"http://127.0.0.1:{free_port()}", None
        rec = await run_episode(cfg, 0, run=f"fz-llm-{fault}", llm_url=url, connect=router,
                                out_dir=tmp_path)
    else:
        with fake_llm_server(latency=0.0, fault=fault, slow_s=30.0) as url:
            rec = await run_episode(cfg, 0, run=f"fz-llm-{fault}", llm_url=url,
                                    connect=router, out_dir=tmp_path)
            stats = fake_stats(url)
    assert rec.status == "completed", rec.error
    assert rec.metrics.steps == STEPS and rec.metrics.missing_commands == 0
    kinds: Counter[str] = Counter()
    calls = 0
    waits = []
    missed = 0
    sources: Counter[str] = Counter()
    for d in rec.decisions:
        missed += sum(len(rd["missed"]) for rd in d["rounds"])
        sources.update(c["source"] for c in d["commands"].values())
        waits.append(d["sim"]["wait_s"])
        # Every robot sent its own command before the simulator's deadline.
        assert sorted(d["commands"]) == ["0", "1", "2"] and d["sim_fallback"] == []
        assert d["sim"]["wait_s"] < DEADLINE + 0.3
        for rd in d["rounds"]:
            for e in rd["entries"]:
                calls += 1
                actor = e["actor"]
                if actor["fallback_used"]:
                    assert actor["fallback_used"] == "safe_heading"
                    kinds[actor["error_kind"]] += 1
        for rid, (vx, vy) in ((int(r), a) for r, a in d["actions"].items()):
            vmax = ROBOT_TYPES[rec.robot_types[rid]].v_pref
            assert (vx * vx + vy * vy) ** 0.5 <= vmax + 1e-6
    expected = CASES[fault]
    if expected is None:
        assert kinds == Counter()
        clamped = [e["actor"]["clamped"] for d in rec.decisions for rd in d["rounds"]
                   for e in rd["entries"]]
        assert clamped and all(clamped)
    else:
        assert kinds == Counter({expected: calls}), kinds  # every call fell back, by kind
        # A proposal that missed the leader's round is executed by its robot itself.
        assert sources["decision:own_proposal"] >= (missed > 0)
        assert sum(len(d["fallbacks"]) for d in rec.decisions) == calls
    if stats is not None:
        assert stats["chat_requests"] >= calls
    # A robot whose every call is cut says so once, with what to change; no other fault
    # is a budget problem.
    logs = [(tmp_path / "logs" / f"fz-llm-{fault}-robot{r}.log").read_text() for r in range(3)]
    warned = [r for r, text in enumerate(logs) if "llm_calls_cut" in text]
    assert warned == ([0, 1, 2] if fault == "slow" else []), warned
    figure(f"{fault}: actor calls / fallbacks by kind", f"{calls} / {dict(kinds)}")
    figure(f"{fault}: proposals that missed the leader's round", missed)
    figure(f"{fault}: command sources", dict(sources))
    figure(f"{fault}: max sim wait per step (s)", max(waits))


@pytest.mark.parametrize(("fault", "kind"), [("slow", "timeout"), ("garbage", "parse")])
async def test_centralized_llm_fault_falls_back_for_the_whole_team(router, tmp_path, figure,
                                                                   fault, kind):
    cfg = short_config("fov360_h5_r3", *OVERRIDES[1:], "method=centralized")
    with fake_llm_server(latency=0.0, fault=fault, slow_s=30.0) as url:
        rec = await run_episode(cfg, 0, run=f"fz-central-{fault}", llm_url=url,
                                connect=router, out_dir=tmp_path)
    assert rec.status == "completed", rec.error
    assert rec.metrics.steps == STEPS and rec.metrics.missing_commands == 0
    waits = []
    for d in rec.decisions:
        waits.append(d["sim"]["wait_s"])
        assert sorted(d["commands"]) == ["0", "1", "2"] and d["sim_fallback"] == []
        assert d["sim"]["wait_s"] < DEADLINE + 0.3
        assert d["central"]["actor"]["error_kind"] == kind
        assert sorted(d["central"]["fallbacks"]) == ["0", "1", "2"]
    # The leader's one call for the team was cut at every step: it warns, nobody else calls.
    logs = [(tmp_path / "logs" / f"fz-central-{fault}-robot{r}.log").read_text()
            for r in range(3)]
    warned = [r for r, text in enumerate(logs) if "llm_calls_cut" in text]
    assert warned == ([0] if fault == "slow" else []), warned
    figure(f"centralized {fault}: max sim wait per step (s)", max(waits))
