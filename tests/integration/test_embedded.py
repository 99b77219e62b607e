"""One short episode on the real embedded model (llama.cpp + SmolLM2-135M)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from samalm.sim.records import read_record


@pytest.mark.slow
@pytest.mark.embedded
@pytest.mark.timeout(1300)
def test_samalm_up_on_the_embedded_model(tmp_path):
    pytest.importorskip("llama_cpp")
    out = tmp_path / "out"
    proc = subprocess.run(
        # One robot, one step, no re-query: a call takes 1-3 s on idle cores but minutes on
        # a loaded 2-core VM, so the deadlines are generous and the faithful (short) prompt
        # is used.
        [sys.executable, "-m", "samalm.cli", "up", "--preset", "fov360_h5_r3", "--episodes",
         "1", "--out", str(out), "--json", "--set", "sim.time_limit=0.5", "--set",
         "sim.robots=2", "--set", "profile=faithful", "--set", "critic.round_limit=0",
         "--set", "llm.timeout_s=400", "--set", "runtime.step_deadline_s=420",
         "--set", "runtime.round_deadline_s=420"],
        capture_output=True, text=True, timeout=1200)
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
