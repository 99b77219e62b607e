"""One short episode on the real embedded model (llama.cpp + SmolLM2-135M)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from samalm.llm.embedded import free_port
from samalm.sim.records import read_record


@pytest.mark.slow
@pytest.mark.embedded
@pytest.mark.timeout(1300)
def test_samalm_up_on_the_embedded_model(tmp_path):
    pytest.importorskip("llama_cpp")
    out = tmp_path / "out"
    # A proxy set for pip, and down: the embedded server is on loopback and is reached
    # directly (its readiness probe followed HTTP_PROXY before 2026-12-18, and timed out).
    dead_proxy = f"http://127.0.0.1:{free_port()}"
    env = {**os.environ, "HTTP_PROXY": dead_proxy, "HTTPS_PROXY": dead_proxy,
           "ALL_PROXY": dead_proxy}
    for name in ("http_proxy", "https_proxy", "all_proxy", "no_proxy", "NO_PROXY"):
        env.pop(name, None)
    proc = subprocess.run(
        # One robot, one step, no re-query: a call takes 1-3 s on idle cores but minutes on
        # a loaded 2-core VM, so the deadlines are generous and the faithful (short) prompt
        # is used.
        [sys.executable, "-m", "samalm.cli", "up", "--preset", "fov360_h5_r3", "--episodes",
         "1", "--out", str(out), "--json", "--set", "sim.time_limit=0.5", "--set",
         "sim.robots=2", "--set", "profile=faithful", "--set", "critic.round_limit=0",
         "--set", "llm.timeout_s=400", "--set", "runtime.step_deadline_s=420",
         "--set", "runtime.round_deadline_s=420"],
        capture_output=True, text=True, timeout=1200, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 1
    rec = read_record(out / "episode_0.msgpack")
    assert rec.status == "completed"
    assert rec.metrics.steps == 2 and rec.metrics.missing_commands == 0
    assert (out / "episode_0.gif").exists()
    for d in rec.decisions:
        assert d["method"] == "samalm" and sorted(d["commands"]) == ["0", "1"]
        answers = [e["actor"]["answer_text"] for e in d["rounds"][0]["entries"]]
        assert any(answers), "the model answered at least one robot"


@pytest.mark.slow
@pytest.mark.embedded
@pytest.mark.timeout(1300)
def test_eval_with_two_episodes_in_flight_runs_one_embedded_server_each(tmp_path):
    pytest.importorskip("llama_cpp")
    import os

    from samalm.eval.llm_pool import embedded_layout

    servers, threads = embedded_layout(None, 2, os.cpu_count() or 1)
    out = tmp_path / "runs"
    proc = subprocess.run(
        # Two two-step episodes of two robots at once, the short (faithful) prompt, no re-query.
        [sys.executable, "-m", "samalm.cli", "eval", "--preset", "fov360_h5_r3", "--method",
         "ablation", "--profile", "faithful", "--cases", "0:2", "--parallel", "2", "--llm",
         "embedded", "--out", str(out), "--json", "--no-progress", "--render", "none",
         "--set", "sim.time_limit=0.5", "--set", "sim.robots=2"],
        capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["crashed"] == 0
    each = f"{threads} thread{'s' if threads > 1 else ''} each"
    assert f"embedded model on {servers} servers, {each}" in proc.stderr
    (folder,) = (out / "fov360_h5_r3").iterdir()
    manifest = json.loads((folder / "manifest.json").read_text())
    urls = manifest["llm_url"].removeprefix("embedded (").split(";")[0].split(",")
    assert len(set(urls)) == servers == 2
    served = []
    for i in range(servers):
        log = (folder / ".work" / f"llm-embedded-{i}.log").read_text(errors="replace")
        assert "grammar-last greedy sampling on" in log
        served.append(log.count("POST /v1/chat/completions"))
    for k in (0, 1):
        rec = read_record(folder / f"case-{k}.msgpack")
        assert rec.status == "completed" and rec.metrics.missing_commands == 0
        answers = [e["actor"]["answer_text"] for d in rec.decisions
                   for e in d["rounds"][0]["entries"]]
        assert answers and any(answers), "the model answered"
    # two episodes in flight at once: each took a server of its own
    assert all(served), f"chat requests per server: {served}"
