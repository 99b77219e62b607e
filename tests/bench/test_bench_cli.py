"""Smoke tests of ``samalm bench KIND``: tiny sizes, the last stdout line's fields and sanity.

Never timing assertions: only facts that hold on any machine (a step cannot be shorter than
the LLM latency it waits for, so ratio >= 1; the fake server saw the calls; counts add up).
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import pytest


def bench(*args: str, timeout: float = 240.0) -> tuple[int, dict, str]:
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", *args],
                          capture_output=True, text=True, timeout=timeout, check=False)
    lines = proc.stdout.strip().splitlines()
    return proc.returncode, (json.loads(lines[-1]) if lines else {}), proc.stderr


def assert_one_line_errors(kind: str, cases: tuple[tuple[list[str], str], ...]) -> None:
    """Each bad ``samalm bench KIND ARGS``: exit 2 and one stderr line naming ``needle``."""
    for args, needle in cases:
        proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", kind, *args],
                              capture_output=True, text=True, timeout=60, check=False)
        assert proc.returncode == 2 and needle in proc.stderr, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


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


def test_step_with_llms_of_different_speeds_takes_the_slowest_as_its_critical_path():
    # Robot 0's LLM answers after 150 ms, robot 1's after 50 (the fake's /lat/ route).
    rc, out, err = bench("step", "--robots", "2", "--latencies", "0.15,0.05", "--steps", "4",
                         "--seq-steps", "2", "--json")
    assert rc == 0, err
    assert out["latencies_s"] == [0.15, 0.05] and out["latency_s"] == 0.15
    assert out["critical_path_s"] == pytest.approx(0.15)
    assert out["ratio"] >= 1.0 and out["step_s"] >= 0.15
    # The robots' calls are side by side in the runtime and one after another in the
    # sequential design: 150 + 50 ms there at least.
    assert out["sequential_step_s"] >= 0.2
    assert out["anatomy_ms"]["llm_ms"] >= 50.0  # the median robot's call
    assert "latencies [0.15, 0.05] s (slowest 0.15)" in err
    assert_one_line_errors("step", ((["--latencies", "0.1,,0.2"], "--latencies"),
                                    (["--latencies", "0.1,-1"], "--latencies"),
                                    (["--robots", "2", "--latencies", "0.1,0.1,0.1"],
                                     "3 values for 2"),
                                    (["--method", "centralized", "--latencies", "0.1"],
                                     "centralized")))


def test_step_on_a_server_with_slots_counts_its_waves_in_the_critical_path():
    # 3 robots on a server that answers 2 calls at once: each round takes two waves.
    rc, out, err = bench("step", "--robots", "3", "--latency", "0.05", "--llm-slots", "2",
                         "--steps", "4", "--seq-steps", "2", "--json")
    assert rc == 0, err
    assert out["llm_slots"] == 2 and out["calls_on_path"] == 2
    assert out["critical_path_s"] == pytest.approx(2 * 0.05)
    assert out["ratio"] >= 1.0 and out["step_s"] >= 0.1
    # In process too the server has two slots: the concurrent loop waits for two waves, the
    # sequential one for three calls.
    assert out["inprocess_concurrent_step_s"] >= 0.1 and out["sequential_step_s"] >= 0.15
    assert out["fake_max_in_flight"] == 2 and out["fake_max_waiting"] >= 1
    assert "on 2 server slot(s)" in err and "waiting for a slot" in err
    assert_one_line_errors("step", ((["--llm-slots", "-1"], "--llm-slots"),
                                    (["--llm-slots", "x"], "--llm-slots"),
                                    (["--llm-slots", "2", "--latencies", "0.1"],
                                     "--latencies")))


def test_overhead_smoke():
    rc, out, err = bench("overhead", "--robots", "3", "--steps", "4", "--json")
    assert rc == 0, err
    assert out["robots"] == 3 and out["ms_per_step"] > 0 and out["steps_measured"] == 3
    m = out["messages"]["by_kind"]
    # Per step: one observation and one command per robot (the command carries the robot's
    # proposal details, prompt and answer, to the sim), one state, one trace; the chain
    # carries one bundle up each of its two links and the decision, put once for both
    # robots below the leader (fanout's broadcast key).
    assert m["obs"] == 3.0 and m["cmd"] == 3.0 and m["state"] == 1.0 and m["trace"] == 1.0
    assert m["chain"] == 3.0 and "detail" not in m and "other" not in m
    assert out["messages_per_step"] == 11.0


def test_latency_smoke():
    rc, out, err = bench("latency", "--steps", "20", "--json")
    assert rc == 0, err
    assert out["robots"] == 1 and out["method"] == "goal"
    assert 0 < out["p50_ms"] <= out["p90_ms"] <= out["p99_ms"]
    assert out["rtt_ms"]["n"] == 19  # steps 1..19


def test_soak_smoke():
    """Two episodes of 100 steps through one set of processes: every role sampled after the
    warm-up (a second of steps, 20 samples a second), the steps placed."""
    rc, out, err = bench("soak", "--robots", "2", "--episodes", "2", "--steps", "100",
                         "--sample-s", "0.05", "--json")
    assert rc == 0, err
    assert [e["status"] for e in out["episodes"]] == ["completed", "completed"]
    assert [e["steps"] for e in out["episodes"]] == [100, 100]  # the arena outlasts them
    assert [e["ended"] for e in out["episodes"]] == ["timeout", "timeout"]
    assert out["steps_measured"] == 2 * 99 and out["warmup_steps"] == 20
    procs = out["processes"]
    assert sorted(procs) == ["llm", "robot", "router", "sim"], procs
    assert procs["robot"]["processes"] == 2 and procs["sim"]["processes"] == 1
    for role, a in procs.items():
        w = a["worst"]
        assert w["samples"] >= 2, (role, w)
        assert 20 <= w["steps_seen"][0] < w["steps_seen"][1] <= 198, (role, w)
        assert all(x > 10 for x in w["rss_mib"]), (role, w)  # a Python process or zenohd
        assert min(a["threads_max"]) >= 1 and min(a["fds_max"]) >= 3, (role, a)
        assert math.isfinite(w["growth_kib_per_1k_steps"])
    assert out["step_ms_first_tenth"] > 0 and out["step_ms_last_tenth"] > 0
    assert out["step_drift"] == pytest.approx(out["step_ms_last_tenth"]
                                              / out["step_ms_first_tenth"], rel=0.01)
    assert "KiB per 1000 steps" in err
    assert_one_line_errors("soak", ((["--robots", "1"], "--robots"),
                                    (["--sample-s", "0"], "--sample-s")))


def test_startup_smoke(tmp_path):
    """Two start-ups from nothing of a 2-robot team: every process seen with its start-up
    CPU, the stamps in order, and each repeat's record and logs kept under --out."""
    rc, out, err = bench("startup", "--robots", "2", "--repeat", "2", "--out", str(tmp_path),
                         "--json")
    assert rc == 0, err
    assert out["robots"] == 2 and out["repeat"] == 2 and len(out["runs"]) == 2
    for run in out["runs"]:
        assert 0 < run["stack_s"] < run["moving_s"], run
        # The team moves once router and LLM are up, every process has joined and step 0
        # is done (each figure rounded to the millisecond).
        assert run["moving_s"] == pytest.approx(
            run["stack_s"] + run["join_s"] + run["first_step_s"], abs=2e-3)
        assert run["join_s"] > 0 and run["first_step_s"] > 0 and run["second_step_s"] > 0
        assert run["exit_s"] >= 0
        procs = {role: c["processes"] for role, c in run["cpu_ms"].items()}
        assert procs == {"llm": 1, "robot": 2, "router": 1, "sim": 1}, run["cpu_ms"]
        for role, c in run["cpu_ms"].items():
            # Every Python process has imported its role by then; zenohd's router too.
            assert c["mean"] > 10 and c["sum"] == pytest.approx(c["mean"] * c["processes"],
                                                                  abs=0.2), (role, c)
    assert out["moving_s"] == pytest.approx(
        statistics.median(r["moving_s"] for r in out["runs"]), abs=1e-3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["repeat_0", "repeat_1"]
    assert (tmp_path / "repeat_1" / "episode_0.msgpack").is_file()
    assert "the team moves" in err
    assert_one_line_errors("startup", ((["--repeat", "0"], "--repeat"),
                                       (["--method", "goal"], "--method"),
                                       (["--llm", "ftp://x"], "--llm")))


@pytest.mark.slow
@pytest.mark.embedded
def test_startup_on_the_embedded_model():
    """--llm embedded: the stack loads the real llama.cpp server (its CPU counted as the LLM's)
    and the episode runs on samalm up's CPU-sized budgets."""
    rc, out, err = bench("startup", "--robots", "1", "--repeat", "1", "--llm", "embedded",
                         "--json", timeout=280)
    assert rc == 0, err
    assert out["llm"] == "embedded"
    [run] = out["runs"]
    procs = {role: c["processes"] for role, c in run["cpu_ms"].items()}
    assert procs == {"llm": 1, "robot": 1, "router": 1, "sim": 1}, run["cpu_ms"]
    # Loading the model takes more CPU than a fake's start; a real call takes more than 0.
    assert run["cpu_ms"]["llm"]["mean"] > out["cpu_ms_at_join"]["router"]["mean"]
    assert run["first_step_s"] > 0.1


def test_tracemalloc_site_writes_robot_0s_growth(tmp_path):
    """bench/tracemalloc_site: only robot 0 traces, and it writes samalm's lines that grew."""
    import os

    site = Path(__file__).resolve().parents[2] / "bench" / "tracemalloc_site"
    env = {**os.environ, "PYTHONPATH": str(site), "SAMALM_TRACEMALLOC_DIR": str(tmp_path),
           "SAMALM_TRACEMALLOC_AT": "2", "SAMALM_TRACEMALLOC_FOR": "1"}
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", "soak", "--robots", "2",
                           "--episodes", "1", "--steps", "1500", "--json"], env=env,
                          capture_output=True, text=True, timeout=240, check=False)
    assert proc.returncode == 0, proc.stderr
    [out] = list(tmp_path.iterdir())
    assert out.name.startswith("robot0-")
    lines = out.read_text().splitlines()
    assert lines[0].startswith("samalm's live allocations grew by")
    assert len(lines) > 1 and all("/samalm/" in line for line in lines[1:])


def test_realtime_smoke():
    """A 100 ms LLM at the real-time default of 4 Hz: every tick runs a decision that came
    within its own period (age 0); the simulator's ticks and the commands' delays are read
    off its record."""
    rc, out, err = bench("realtime", "--robots", "2", "--latency", "0.1", "--steps", "12",
                         "--json")
    assert rc == 0, err
    assert out["period_s"] == 0.25 and out["decision_period"] == 1
    n = out["ticks"]  # steps 1..11, unless a collision ends the episode earlier
    assert 5 <= n <= 11 and [e["status"] for e in out["episodes"]] == ["completed"]
    # Each robot's command of each tick after step 0; at most the odd one of a loaded VM
    # comes after its tick's end, a tick older.
    assert sum(out["sources"].values()) == 2 * n
    assert out["sources"].get("decision", 0) >= 2 * n - 2, out["sources"]
    assert out["age_share"]["0"] >= 0.8 and out["model_ages"] == [0]
    assert out["age_ticks"]["min"] == 0
    assert out["llm_share"] >= 0.8 and out["proposals"]["llm"] >= 2 * n - 2
    # A command cannot come before its LLM answered: 100 ms after its observation at least.
    assert 100.0 <= out["delay_ms"]["p50"] < 250.0 and out["delay_ms"]["n"] >= 2 * n - 2
    assert out["late_ms"]["n"] == n and out["late_ms"]["min"] >= 0.0
    assert 0 < out["decisions_per_s"] <= 4.0
    assert "command age" in err and "tick late" in err


def test_realtime_with_an_llm_slower_than_a_tick_decides_every_other_step():
    """A 300 ms LLM at 4 Hz with a decision every 2 ticks (a 500 ms budget): a decision
    comes in the tick after its own and runs for two, as the timing model says."""
    rc, out, err = bench("realtime", "--robots", "2", "--latency", "0.3", "--steps", "13",
                         "--decision-period", "2", "--json")
    assert rc == 0, err
    assert out["decision_budget_s"] == 0.5 and out["model_ages"] == [1, 2]
    n = out["ticks"]
    assert 5 <= n <= 12
    assert out["delay_ms"]["p50"] >= 300.0 and out["llm_share"] >= 0.8
    assert out["age_ticks"]["min"] >= 1  # never within its own tick
    assert out["sources"].get("decision", 0) >= 2 * (n - 3), out["sources"]
    assert "hold" not in out["sources"]  # still deciding at the odd steps: nothing to hold
    assert 0.5 <= out["decisions_per_s"] <= 2.0  # one per 2 ticks of 0.25 s at most


def test_realtime_with_a_budget_shorter_than_the_llm_falls_back_on_every_proposal():
    """The same 300 ms LLM deciding at every tick (a 250 ms budget): the decisions are on
    time, and every one of them is made of fallbacks; the benchmark says so."""
    rc, out, err = bench("realtime", "--robots", "2", "--latency", "0.3", "--steps", "8",
                         "--json")
    assert rc == 0, err
    assert out["decision_budget_s"] == 0.25 and out["ticks"] >= 4
    assert out["llm_share"] == 0.0 and out["proposals"].get("timeout", 0) >= 2 * out["ticks"] - 2
    assert out["delay_ms"]["p50"] < 250.0  # cut at the budget, not the LLM's 300 ms
    assert_one_line_errors("realtime", ((["--rate", "0"], "--rate"),
                                        (["--decision-period", "0"], "--decision-period"),
                                        (["--decision-period", "often"], "--decision-period"),
                                        (["--latency", "nan"], "--latency")))


def test_realtime_auto_pacing_gives_a_slow_llm_its_time():
    """The same 300 ms LLM with ``--decision-period auto``: the simulator starts the next
    decision once the team answered, so the LLM answers the proposals (the fixed period of one
    tick cut every one of them, above) and each decision runs for the two ticks it took."""
    rc, out, err = bench("realtime", "--robots", "2", "--latency", "0.3", "--steps", "13",
                         "--decision-period", "auto", "--json")
    assert rc == 0, err
    assert out["decision_period"] == "auto" and out["decision_budget_s"] == 60.0
    n = out["ticks"]
    assert 5 <= n <= 12
    # Two proposals a decision (the last one's trace may come after the episode's end).
    assert out["llm_share"] >= 0.8, out["proposals"]
    assert out["proposals"]["llm"] >= 2 * out["decision_ticks"] - 2, out["proposals"]
    assert out["delay_ms"]["p50"] >= 300.0 and out["model_ages"] == [1, 2]
    # Ages 1-2 as the model says; a loaded VM may push a decision into a third tick.
    assert out["age_ticks"]["min"] >= 1 and out["age_ticks"]["max"] <= 4, out["age_share"]
    # A decision every other tick (one every third at most, when an answer misses a tick).
    assert n // 3 <= out["decision_ticks"] <= n // 2 + 1, out["decision_ticks"]
    assert "decisions started on" in err


def test_realtime_auto_pacing_on_a_shared_server_decides_at_the_servers_pace():
    """3 robots on one server that answers one 150 ms call at a time: a decision waits for
    three answers in a row (450 ms, two ticks at least), and auto pacing gives it that time,
    every proposal the LLM's."""
    rc, out, err = bench("realtime", "--robots", "3", "--latency", "0.15", "--llm-slots", "1",
                         "--steps", "13", "--decision-period", "auto", "--json")
    assert rc == 0, err
    assert out["llm_slots"] == 1 and out["fake_max_waiting"] >= 1
    n = out["ticks"]
    assert 5 <= n <= 12
    assert out["llm_share"] >= 0.8, out["proposals"]
    assert out["delay_ms"]["p50"] >= 450.0  # the last of three answers in a row
    assert out["age_ticks"]["min"] >= 1
    assert out["decision_ticks"] <= n // 2 + 1, out["decision_ticks"]
    assert "1 call(s) at once" in err
    assert_one_line_errors("realtime", ((["--llm-slots", "-2"], "--llm-slots"),
                                        (["--llm-slots", "2", "--llm", "embedded"],
                                         "--llm-slots")))


def test_realtime_auto_pacing_waits_for_the_slowest_llm_as_long_as_the_round_deadline():
    """Robot 1's LLM takes 500 ms, robot 0's 50 ms. Paced by the team's answers, the team
    decides at the slow robot's pace with every proposal the LLM's; with a 150 ms round
    deadline it decides every tick, and the slow robot's proposals are cut (its fallback)."""
    common = ["realtime", "--robots", "2", "--latencies", "0.05,0.5", "--steps", "12",
              "--decision-period", "auto", "--json"]
    rc, out, err = bench(*common)
    assert rc == 0, err
    n = out["ticks"]
    assert out["latencies_s"] == [0.05, 0.5] and out["latency_s"] == 0.5
    assert out["llm_share"] >= 0.8 and out["delay_ms"]["p50"] >= 500.0
    assert out["decision_ticks"] <= n // 2 + 1, out["decision_ticks"]
    rc, out, err = bench(*common, "--set", "runtime.round_deadline_s=0.15")
    assert rc == 0, err
    n = out["ticks"]
    assert out["decision_ticks"] >= n - 2 and out["delay_ms"]["p50"] < 250.0
    assert out["proposals"].get("timeout", 0) >= n - 3 and out["proposals"]["llm"] >= n - 3
    assert "latencies [0.05, 0.5] s" in err
    assert_one_line_errors("realtime", ((["--latencies", "0.1", "--llm", "embedded"],
                                         "--latencies"),
                                        (["--latencies", "0.1,x"], "--latencies")))


def test_realtime_a_stalled_llm_costs_fallback_steering_not_a_stale_command():
    """The fake answers the first 3 decisions, then hangs on every call. With the default step
    deadline (60 s) the team runs its last decision to the episode's end; with
    runtime.command_max_age_s = 0.75 no executed command is older than 3 ticks: each decision
    is cut at 0.75 s (made of fallbacks), and in between the simulator steers an expired
    command's robot by the fallback itself."""
    common = ["realtime", "--robots", "2", "--latency", "0.05", "--steps", "24",
              "--decision-period", "auto", "--stall", "3", "--json"]
    rc, out, err = bench(*common)
    assert rc == 0, err
    assert out["stall"] == [3, None] and out["decision_budget_s"] == 60.0
    assert out["age_ticks"]["max"] >= 15, out["age_share"]  # the last answer, held on and on
    assert "sim_expired" not in out["sources"]
    rc, out, err = bench(*common, "--set", "runtime.command_max_age_s=0.75")
    assert rc == 0, err
    assert out["decision_budget_s"] == 0.75
    assert out["age_ticks"]["max"] <= 3, out["age_share"]
    assert out["sources"].get("sim_expired", 0) >= 4, out["sources"]
    assert out["proposals"].get("timeout", 0) >= 6, out["proposals"]  # the LLM was tried again
    assert out["decision_ticks"] >= 6
    assert "hung after 3 decisions for the rest" in err
    assert_one_line_errors("realtime", ((["--stall", "x"], "--stall"),
                                        (["--stall", "2:0"], "--stall"),
                                        (["--stall", "1", "--llm", "embedded"], "--stall")))


def test_realtime_a_stall_that_ends_gives_the_llm_back_the_decisions():
    """Hung for 3 decisions, then answering again: the decisions after the stall are the
    LLM's (a 0.5 s limit retries it every other tick)."""
    rc, out, err = bench("realtime", "--robots", "2", "--latency", "0.05", "--steps", "24",
                         "--decision-period", "auto", "--stall", "2:3", "--set",
                         "runtime.command_max_age_s=0.5", "--json")
    assert rc == 0, err
    # Decisions 1 (step 0's is not counted) and those after the stall, two proposals each.
    assert out["proposals"].get("timeout", 0) >= 4 and out["proposals"]["llm"] >= 8, \
        out["proposals"]
    assert out["age_ticks"]["max"] <= 2, out["age_share"]


def test_realtime_auto_pacing_with_a_fast_llm_decides_every_tick():
    rc, out, err = bench("realtime", "--robots", "2", "--latency", "0.05", "--steps", "10",
                         "--decision-period", "auto", "--json")
    assert rc == 0, err
    n = out["ticks"]
    assert out["decision_ticks"] >= n - 2 and out["age_share"]["0"] >= 0.8, out["age_share"]
    assert out["llm_share"] >= 0.8


@pytest.mark.slow
@pytest.mark.embedded
@pytest.mark.timeout(600)
def test_realtime_on_the_embedded_model():
    """Two robots on the real SmolLM2 server, a decision every 80 s (40 ticks of 2 s at
    --rate 8): the calls fit their budget, and every command executed is seconds old, as the
    timing model says (the two robots' calls queue at the one server, so each robot has its
    own delay). A call took 6-8 s on the AMD VMs and up to 20 s on a 2.0 GHz Xeon (more
    while the suite's other processes share its 2 cores), where the earlier budget of 10 s
    (40 ticks of 0.25 s) cut them."""
    rc, out, err = bench("realtime", "--llm", "embedded", "--robots", "2", "--decision-period",
                         "40", "--rate", "8", "--steps", "90", "--json", timeout=540)
    assert rc == 0, err
    assert out["llm"] == "embedded" and out["latency_s"] is None and out["fake_requests"] is None
    tick_s = out["period_s"]
    assert tick_s == 2.0
    assert out["decision_budget_s"] == 80.0 and out["llm_share"] == 1.0, out["proposals"]
    delay_s = out["delay_ms"]["p50"] / 1000.0
    assert tick_s < delay_s < 80.0
    assert out["model_ages"][0] == math.ceil(delay_s / tick_s) - 1
    # No command runs before it came: the earliest is ceil(delay / tick) - 1 ticks old.
    earliest = math.ceil(out["delay_ms"]["min"] / (tick_s * 1000.0)) - 1
    assert out["age_ticks"]["min"] >= earliest - 1, (out["age_ticks"], out["delay_ms"])
    assert out["sources"].get("decision", 0) > 0 and out["sources"].get("sim_fallback", 0) > 0
    assert "LLM embedded" in err


def test_bad_input_is_one_line():
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", "step", "--robots", "0"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "--robots" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", "sweep", "--presets",
                           "nope"], capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "nope" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", "llm", "--url",
                           "http://127.0.0.1:9", "--library-sampler"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "--library-sampler" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    # a given endpoint that nothing serves: one line after the check's wait, no team started
    for kind in ("realtime", "startup"):
        proc = subprocess.run([sys.executable, "-m", "samalm.cli", "bench", kind, "--robots",
                               "1", "--llm", "http://127.0.0.1:1/v1"],
                              capture_output=True, text=True, timeout=60, check=False)
        assert proc.returncode == 2, proc.stderr[-1500:]
        assert proc.stderr.strip().splitlines() == [
            "samalm bench: error: LLM endpoint http://127.0.0.1:1/v1 (robot 0): cannot connect: "
            "ConnectError (start it, or fix --llm or llm.base_url)"]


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
    assert out["sampler"] == "grammar-last"


BENCH_DIR = Path(__file__).resolve().parents[2] / "bench"


def _run_bench_script(name: str, *args: str, timeout: float = 120.0) -> dict:
    """Run ``bench/<name>`` with ``args``; its last line, a JSON object (exit 0 asserted)."""
    proc = subprocess.run([sys.executable, str(BENCH_DIR / name), *args], capture_output=True,
                          text=True, timeout=timeout, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("echo", ["loop", "thread"])
def test_zenoh_rtt_times_real_round_trips(echo):
    # bench/zenoh_rtt.py: a real router and an echo process; every ping comes back.
    out = _run_bench_script("zenoh_rtt.py", "--count", "40", "--gap-ms", "1", "--echo", echo)
    assert out["bench"] == "zenoh_rtt" and out["echo"] == echo and out["n"] == 30
    assert 0.0 < out["p50_ms"] <= out["p90_ms"] <= out["p99_ms"]


def test_floor_step_runs_a_real_chain_of_bare_robots():
    # bench/floor_step.py: a router, the fake LLM and 3 robot processes with no decision
    # work; every step waits for its call and ends with every robot's command.
    out = _run_bench_script("floor_step.py", "--robots", "3", "--steps", "6", "--latency",
                            "0.05", "--json", timeout=180)
    assert out["bench"] == "floor_step" and out["robots"] == 3 and out["steps"] == 3
    assert out["step_ms"] >= 50.0 and out["ratio"] >= 1.0  # the call is on every step's path
    assert out["cpu_ms_per_step"] > 0 and out["messages_per_step"] == 9


def test_fake_server_cpu_reads_the_servers_own_cpu():
    # bench/fake_server_cpu.py: real actors against a real fake-server process.
    out = _run_bench_script("fake_server_cpu.py", "--robots", "3", "--rounds", "4",
                            "--latency", "0", "0.05")
    assert out["bench"] == "fake_server_cpu" and out["robots"] == 3
    for key in ("latency_0", "latency_0.05"):
        assert out[key]["server_cpu_us_per_request"] > 0
    # A round waits for its answers: at 50 ms latency it cannot be shorter.
    assert out["latency_0.05"]["round_wall_ms"] >= 50.0
    script = BENCH_DIR / "fake_server_cpu.py"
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


def _bench_script(name: str):
    """bench/<name>.py imported as a module (its doctests run through ``doctest``)."""
    import doctest
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    result = doctest.testmod(mod)
    assert result.attempted > 0 and result.failed == 0
    return path


def test_delay_proxy_holds_every_chunk_in_order():
    # bench/delay_proxy.py as a real process between this client and a real echo server.
    import asyncio
    import time

    from samalm.runtime.procs import free_port, wait_port

    script = _bench_script("delay_proxy")

    async def scenario() -> tuple[list[float], bytes, dict]:
        async def echo(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
            while data := await r.read(65536):
                w.write(data)
                await w.drain()
            w.close()

        server = await asyncio.start_server(echo, "127.0.0.1", 0)
        target = server.sockets[0].getsockname()[1]
        port = free_port()
        proxy = subprocess.Popen([sys.executable, str(script), "--listen", f"127.0.0.1:{port}",
                                  "--to", f"127.0.0.1:{target}", "--delay-ms", "20"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert await asyncio.to_thread(wait_port, "127.0.0.1", port, 20.0)
            r, w = await asyncio.open_connection("127.0.0.1", port)
            rtts = []
            for i in range(5):
                t0 = time.perf_counter()
                w.write(b"%04d" % i)
                await w.drain()
                assert await r.readexactly(4) == b"%04d" % i
                rtts.append(time.perf_counter() - t0)
            burst = b"".join(b"%04d" % i for i in range(300))
            for i in range(300):  # many small writes: chunks falling due together
                w.write(b"%04d" % i)
            await w.drain()
            got = await r.readexactly(len(burst))
            w.close()
        finally:
            proxy.terminate()
            out, err = await asyncio.to_thread(proxy.communicate, timeout=20)
            server.close()
        assert proxy.returncode == 0 and "Traceback" not in err, err
        return rtts, got, json.loads(out.strip().splitlines()[-1])

    rtts, got, stats = asyncio.run(scenario())
    assert min(rtts) >= 0.040  # 20 ms to the echo and 20 ms back, never less
    assert got == b"".join(b"%04d" % i for i in range(300))
    assert stats["bench"] == "delay_proxy" and stats["delay_ms"] == 20.0
    assert stats["bytes"] == 2 * (5 * 4 + 1200)  # every byte, both ways
    assert stats["hold_p50_ms"] >= 20.0
    bad = subprocess.run([sys.executable, str(script), "--listen", "7447", "--to",
                          "127.0.0.1:1", "--delay-ms", "1"], capture_output=True, text=True,
                         timeout=60, check=False)
    assert bad.returncode == 2 and "HOST:PORT" in bad.stderr and "Traceback" not in bad.stderr


def test_link_delay_adds_at_least_the_links_hops():
    # bench/link_delay.py: the real runtime, every process connected through a 5 ms proxy.
    script = _bench_script("link_delay")
    proc = subprocess.run([sys.executable, str(script), "--robots", "3", "--delays", "0,5",
                           "--steps", "5"], capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["bench"] == "link_delay"
    slow = {r["uplink"]: r for r in out["results"] if r["delay_ms"] == 5}
    assert set(slow) == {"chain", "direct"}
    for uplink, r in slow.items():
        assert r["hold_p50_ms"] >= 5.0 and r["steps_measured"] == 4, r
        # A step cannot be shorter than its LLM call and the links its messages cross one
        # after another, each held 5 ms at least: the model's hops are a floor.
        assert r["model_excess_ms"] == (50.0 if uplink == "chain" else 40.0)
        assert r["step_ms"] >= 100.0 + r["model_excess_ms"], r
        assert "excess_ms" in r and "model_at_held_ms" in r
    for args, needle in ((["--uplinks", "ring"], "--uplinks"), (["--delays", "-1"], "--delays"),
                         (["--robots", "five"], "--robots"), (["--latency", "-1"], "--latency"),
                         (["--set", "zenoh.mode=peer"], "bypass")):
        bad = subprocess.run([sys.executable, str(script), *args], capture_output=True,
                             text=True, timeout=60, check=False)
        assert bad.returncode == 2 and needle in bad.stderr and "Traceback" not in bad.stderr


def test_llm_servers_refuses_bad_layouts_in_one_line(capsys):
    mod_path = _bench_script("llm_servers")  # its doctests, then its flag checks
    import importlib.util

    spec = importlib.util.spec_from_file_location("llm_servers_cli", mod_path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for argv in (["--layouts", "2x0"], ["--layouts", "two"], ["--workers", "0"]):
        assert mod.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("llm_servers: ") and len(err.splitlines()) == 1, err


@pytest.mark.slow
@pytest.mark.embedded
@pytest.mark.timeout(900)
def test_llm_servers_gives_the_same_answers_on_one_or_two_real_servers():
    # bench/llm_servers.py on the real embedded model: two workers, one decision each, on one
    # 1-thread server and on two; the thread layout changes the time, not the answer.
    pytest.importorskip("llama_cpp")
    path = Path(__file__).resolve().parents[2] / "bench" / "llm_servers.py"
    proc = subprocess.run([sys.executable, str(path), "--layouts", "1x1,2x1", "--workers", "2",
                           "--decisions", "1", "--repeat", "1"],
                          capture_output=True, text=True, timeout=850)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [r["layout"] for r in out["runs"]] == ["1x1", "2x1"]
    for run in out["runs"]:
        assert run["decisions"] == 2 and run["decisions_per_s"] > 0
        assert all(a is not None for worker in run["answers"] for a in worker), run
    assert out["answers_identical"] is True
