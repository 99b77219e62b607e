"""Smoke tests of ``samalm bench KIND``: tiny sizes, the last stdout line's fields and sanity.

Never timing assertions: only facts that hold on any machine (a step cannot be shorter than
the LLM latency it waits for, so ratio >= 1; the fake server saw the calls; counts add up).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def bench(*args: str, timeout: float = 240.0) -> tuple[int, dict, str]:
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", *args],
                          capture_output=True, text=True, timeout=timeout, check=False)
    lines = proc.stdout.strip().splitlines()
    return proc.returncode, (json.loads(lines[-1]) if lines else {}), proc.stderr


def test_step_smoke():
    rc, out, err = bench("step", "--robots", "2", "--latency", "0.05", "--rounds", "2",
                         "--steps", "4", "--seq-steps", "2", "--json")
    assert rc == 0, err
    for key in ("robots", "latency_s", "rounds", "step_s", "critical_path_s", "ratio",
                "sequential_step_s", "speedup"):
        assert key in out, key
    assert out["robots"] == 2 and out["latency_s"] == 0.05 and out["rounds"] == 2
    assert out["rounds_seen"] == [2]  # forced: steps 1..3 all ran two rounds
    assert out["critical_path_s"] == pytest.approx(2 * 1 * 0.05)
    assert out["ratio"] >= 1.0 and out["step_s"] >= out["critical_path_s"]
    # Sequential: 2 robots x 2 rounds x 50 ms at least.
    assert out["sequential_step_s"] >= 0.2
    assert out["speedup"] == pytest.approx(out["sequential_step_s"] / out["step_s"], rel=0.02)
    # Steps 0..3: step 0 (1 round) + 3 forced steps (2 rounds), 2 robots: 14 actor calls.
    assert out["fake_requests"] == 2 * (1 + 3 * 2)
    assert out["fake_max_in_flight"] >= 1
    assert "runtime step" in err  # the human-readable lines
    # Where the step went: points in the order they must happen in every step.
    a = out["anatomy_ms"]
    assert a["llm_ms"] >= 50.0  # the fake answers after 50 ms, the client waits for it
    assert a["first_start_ms"] <= a["last_start_ms"] < a["last_proposal_ms"]
    assert a["last_proposal_ms"] >= a["llm_ms"]
    assert a["last_bundle_ms"] is not None  # two robots: one bundle into the leader per round
    assert 2 * 50.0 <= a["decision_ms"] <= a["last_command_ms"] <= a["step_ms"]  # two rounds
    assert "where the step goes" in err


def test_overhead_smoke():
    rc, out, err = bench("overhead", "--robots", "2", "--steps", "4", "--json")
    assert rc == 0, err
    assert out["robots"] == 2 and out["ms_per_step"] > 0 and out["steps_measured"] == 3
    m = out["messages"]["by_kind"]
    # Per step: one observation and one command per robot (the command carries the robot's
    # proposal details, prompt and answer, to the sim), one state, one trace; the chain
    # carries one bundle up and one decision down between the two robots.
    assert m["obs"] == 2.0 and m["cmd"] == 2.0 and m["state"] == 1.0 and m["trace"] == 1.0
    assert m["chain"] == 2.0 and "detail" not in m and "other" not in m
    assert out["messages_per_step"] == 8.0


def test_latency_smoke():
    rc, out, err = bench("latency", "--steps", "20", "--json")
    assert rc == 0, err
    assert out["robots"] == 1 and out["method"] == "goal"
    assert 0 < out["p50_ms"] <= out["p90_ms"] <= out["p99_ms"]
    assert out["rtt_ms"]["n"] == 19  # steps 1..19


def test_bad_input_is_one_line():
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", "step", "--robots", "0"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "--robots" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", "sweep", "--presets",
                           "nope"], capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "nope" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_sweep_smoke(tmp_path):
    rc, out, err = bench("sweep", "--cases", "1", "--presets", "fov90_h5_r3", "--methods",
                         "ablation", "--parallel", "1", "--out", str(tmp_path), "--json",
                         timeout=280)
    assert rc == 0, err
    assert out["episodes"] == 1 and out["extrapolated"] is True
    assert out["cells"][0]["rc"] == 0 and out["wall_s"] > 0
    # One cell of 1 case -> 9 cells of 50 cases.
    assert out["full_sweep_s_extrapolated"] == pytest.approx(out["cells"][0]["wall_s"] * 450,
                                                             rel=0.01)
    assert (tmp_path / "fov90_h5_r3").is_dir()


@pytest.mark.slow
@pytest.mark.embedded
@pytest.mark.timeout(900)
def test_llm_smoke():
    # About 17 calls of ~1 200-token prompts on 2 cores: minutes, not seconds.
    pytest.importorskip("llama_cpp")
    rc, out, err = bench("llm", "--calls", "2", "--json", timeout=850)
    assert rc == 0, err
    assert out["decision_s"] > 0 and out["decision_s_no_cache"] > 0
    assert out["prompt_tokens"] > 0 and out["completion_tokens"] > 0
    assert out["tokens_per_decision"] == out["prompt_tokens"] + out["completion_tokens"]


@pytest.mark.parametrize("echo", ["loop", "thread"])
def test_zenoh_rtt_times_real_round_trips(echo):
    # bench/zenoh_rtt.py: a real router and an echo process; every ping comes back.
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / "zenoh_rtt.py"
    proc = subprocess.run([sys.executable, str(script), "--count", "40", "--gap-ms", "1",
                           "--echo", echo], capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["bench"] == "zenoh_rtt" and out["echo"] == echo and out["n"] == 30
    assert 0.0 < out["p50_ms"] <= out["p90_ms"] <= out["p99_ms"]


def test_fake_server_cpu_reads_the_servers_own_cpu():
    # bench/fake_server_cpu.py: real actors against a real fake-server process.
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / "fake_server_cpu.py"
    proc = subprocess.run([sys.executable, str(script), "--robots", "3", "--rounds", "4",
                           "--latency", "0", "0.05"], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["bench"] == "fake_server_cpu" and out["robots"] == 3
    for key in ("latency_0", "latency_0.05"):
        assert out[key]["server_cpu_us_per_request"] > 0
    # A round waits for its answers: at 50 ms latency it cannot be shorter.
    assert out["latency_0.05"]["round_wall_ms"] >= 50.0
    bad = subprocess.run([sys.executable, str(script), "--rounds", "0"], capture_output=True,
                         text=True, timeout=60, check=False)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_obs_timeline_stamps_every_robot_in_order():
    # bench/obs_timeline.py: the real runtime with the stamping sitecustomize; 3 robots.
    import doctest
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / "obs_timeline.py"
    spec = importlib.util.spec_from_file_location("obs_timeline", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    result = doctest.testmod(mod)
    assert result.attempted > 0 and result.failed == 0
    proc = subprocess.run([sys.executable, str(script), "--robots", "3"], capture_output=True,
                          text=True, timeout=240, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["bench"] == "obs_timeline" and out["steps"] >= 5
    p50 = [out[w]["p50"] for w in ("rx", "loop", "world_text", "http_sent", "http_answered")]
    assert p50 == sorted(p50) and p50[0] >= 0.0
    # Every robot noted every point in every measured step (3 robots x the steps).
    assert {out[w]["n"] for w in ("rx", "loop", "http_sent")} == {3 * out["steps"]}
    assert out["http_answered"]["p50"] >= 100.0  # the fake answers after 100 ms
