"""Pure pieces of the benchmarks: statistics, configurations, record parsing, aggregation."""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace

import pytest

from samalm.benchmarks.counter import classify
from samalm.benchmarks.episodes import EpisodeRun, StepTiming, step_timings
from samalm.benchmarks.llm import reduce
from samalm.benchmarks.overhead import merge_messages
from samalm.benchmarks.setup import (
    arena_radius,
    bench_config,
    calls_per_round,
    forced_rounds_overrides,
)
from samalm.benchmarks.stats import percentile, summary
from samalm.benchmarks.step import aggregate
from samalm.benchmarks.sweep import extrapolate
from samalm.errors import ConfigError


def test_percentile_interpolates_like_numpy():
    xs = [4.0, 1.0, 3.0, 2.0]
    assert percentile(xs, 0) == 1.0
    assert percentile(xs, 100) == 4.0
    assert percentile(xs, 50) == 2.5
    assert percentile(xs, 90) == pytest.approx(3.7)  # pos 2.7 between 3 and 4
    assert math.isnan(percentile([], 50))


def test_summary_scales_to_ms():
    s = summary([0.001, 0.003, 0.002], scale=1000.0)
    assert s["p50"] == 2.0 and s["min"] == 1.0 and s["max"] == 3.0 and s["n"] == 3
    assert summary([]) == {"n": 0}


def test_forced_rounds_config():
    assert forced_rounds_overrides(1) == ["critic.round_limit=0"]
    cfg = bench_config(robots=4, rounds=3, steps=10)
    assert cfg.sim.robots == 4 and cfg.critic.round_limit == 2
    assert cfg.critic.z_th == 100.0 and cfg.critic.time_penalty_after == -1.0
    assert cfg.critic.t_m == {"mobile": 0.0, "dog": 0.0, "drone": 0.0}
    # 10 steps of 0.25 s (0..9): the timeout holds at t = 2.5 >= 2.375.
    assert cfg.sim.time_limit == pytest.approx(2.375)
    with pytest.raises(ConfigError):
        forced_rounds_overrides(0)
    with pytest.raises(ConfigError):
        bench_config(robots=0)


def test_arena_grows_with_the_team():
    assert arena_radius(3, 5) == 4.0
    assert arena_radius(50, 5) == 22.0  # 55 agents * 0.4 m
    assert bench_config(robots=50, steps=4).sim.circle_radius == 22.0


def test_calls_per_round():
    assert calls_per_round(bench_config(robots=2, critic="rule")) == 1
    assert calls_per_round(bench_config(robots=2, critic="llm")) == 2
    assert calls_per_round(bench_config(robots=2, critic="hybrid")) == 2
    assert calls_per_round(bench_config(robots=2, method="centralized")) == 1
    assert calls_per_round(bench_config(robots=2, method="goal")) == 0


def test_classify_keys():
    p = "samalm/r/"
    assert classify(p + "sim/obs/0", p) == "obs"
    assert classify(p + "robot/12/cmd", p) == "cmd"
    assert classify(p + "chain/3/0", p) == "chain"
    assert classify(p + "sim/state", p) == "state"
    assert classify(p + "sim/trace/0", p) == "trace"
    assert classify(p + "episode/0/result", p) == "result"
    assert classify(p + "alive/robot/0", p) == "other"


def _record(decisions):
    return SimpleNamespace(decisions=decisions)


def test_step_timings_reads_the_simulator_trace():
    ok = {"source": "decision"}
    rec = _record([
        {"step": 0, "sim": {"wait_s": 0.5, "env_step_s": 0.01}, "rounds": [{}],
         "commands": {"0": ok}},
        {"step": 1, "sim": {"wait_s": 0.2, "env_step_s": 0.001}, "rounds": [{}, {}],
         "commands": {"0": ok, "1": {"source": "decision+shield"}}},
        {"step": 2, "sim": {"wait_s": 0.3, "env_step_s": 0.0}, "rounds": [{}],
         "commands": {"0": {"source": "no_decision:own_proposal"}}},
        {"step": 3, "sim": {"wait_s": 0.3}, "sim_fallback": [1], "commands": {}},
        {"step": 4},  # a trace without the simulator's timing is left out
    ])
    rows = step_timings(rec)
    assert [r.step for r in rows] == [0, 1, 2, 3]
    assert rows[1].wall_s == pytest.approx(0.201) and rows[1].rounds == 2
    assert [r.degraded for r in rows] == [False, False, True, True]
    assert rows[3].rounds == 0


def test_aggregate_ratio_against_the_critical_path():
    steps = [StepTiming(0, 9.0, 9.0, 1, False),  # step 0 is left out
             StepTiming(1, 0.22, 0.22, 2, False), StepTiming(2, 0.33, 0.33, 3, False),
             StepTiming(3, 0.24, 0.24, 2, True)]
    out = aggregate([EpisodeRun(seed=0, status="completed", steps=steps, wall_s=1.0)],
                    latency=0.1, cpr=1)
    # ratios 1.1, 1.1, 1.2 -> median 1.1; walls .22 .33 .24 -> median .24; rounds median 2.
    assert out["ratio"] == 1.1 and out["step_s"] == 0.24 and out["critical_path_s"] == 0.2
    assert out["rounds_seen"] == [2, 3] and out["steps_measured"] == 3
    assert out["degraded_steps"] == 1


def test_merge_messages_weights_by_steps():
    a = {"messages": 10.0, "by_kind": {"obs": 4.0, "chain": 6.0}, "kbytes": 1.0}
    b = {"messages": 20.0, "by_kind": {"obs": 8.0, "chain": 12.0}, "kbytes": 4.0}
    m = merge_messages([a, b], [1, 3])
    assert m == {"messages": 17.5, "by_kind": {"obs": 7.0, "chain": 10.5}, "kbytes": 3.25}


def test_extrapolate_is_linear_per_cell():
    assert extrapolate([{"wall_s": 10.0}, {"wall_s": 20.0}], 5) == 300.0


def test_reduce_llm_figures():
    r = reduce({"decision_s": {"p50": 1.5}, "prompt_tokens": 310.0, "completion_tokens": 40.0,
                "prefix_cache": {"decision_s_no_reuse": {"p50": 3.0}, "decision_speedup": 2.0}})
    assert r["decision_s"] == 1.5 and r["decision_s_no_cache"] == 3.0
    assert r["tokens_per_decision"] == 350.0 and r["cache_speedup"] == 2.0


@pytest.mark.parametrize("rounds", [1, 2, 3])
def test_forced_rounds_really_run_in_the_decision_loop(rounds):
    """The rule critics and core.rounds run exactly r rounds per step once t > 0."""
    from samalm.benchmarks.sequential import run_inprocess
    from samalm.llm.fake import FakeLLMServer

    async def go():
        server = FakeLLMServer(latency=0.0)
        await server.start()
        try:
            cfg = bench_config(robots=3, rounds=rounds, steps=5)
            rows = await run_inprocess(cfg, 0, f"http://127.0.0.1:{server.port}", steps=4)
            # 3 robots ask once per round: the server saw every call.
            return rows, server.stats.chat_requests
        finally:
            await server.close()

    rows, calls = asyncio.run(go())
    assert len(rows) == 4
    assert [r for _, r in rows[1:]] == [rounds] * 3
    assert calls == 3 * sum(r for _, r in rows)


def test_cpu_window_cost_per_role():
    from samalm.benchmarks.cpu import merge_costs, role_of, window_cost

    assert role_of(["python", "-m", "samalm.cli", "sim", "--seed", "0"]) == "sim"
    assert role_of(["python", "-m", "samalm.cli", "bench", "step"]) == "other"
    samples = [
        (10.0, {1: (1_000_000, 0), 2: (0, 0)}),
        (11.0, {1: (5_000_000, 2_000_000), 2: (1_000_000, 0), 3: (9_000_000, 0)}),
        (12.0, {1: (9_000_000, 4_000_000), 2: (3_000_000, 1_000_000)}),
    ]
    roles = {1: "robot", 2: "sim", 3: "robot"}
    # 10.5 -> the sample at 10.0; 12.0 -> the last one; pid 3 has no baseline and is skipped.
    c = window_cost(samples, roles, 10.5, 12.0, 4)
    assert c["cpu_ms_per_step"] == {"robot": 2.0, "sim": 0.75, "total": 2.75}
    assert c["runqueue_wait_ms_per_step"] == {"robot": 1.0, "sim": 0.25, "total": 1.25}
    assert window_cost(samples, roles, 10.1, 10.2, 1) is None  # one sample: no window
    assert merge_costs([None]) is None
    assert merge_costs([c, c])["cpu_ms_per_step"]["total"] == 2.75


_SPINNER = """
import sys, threading, time
def spin():
    t0 = time.thread_time()
    while time.thread_time() - t0 < 0.4:
        pass
    time.sleep(3)
time.sleep(0.3)  # the sampler has opened this process's files by now
threading.Thread(target=spin, daemon=True).start()
while time.process_time() < 0.4:
    time.sleep(0.01)
print(time.process_time(), flush=True)
time.sleep(3)
"""


def test_cpu_sampler_reads_a_real_child_and_a_thread_it_started_late():
    """The sampler keeps each thread's procfs files open between samples; a thread born after
    the first sample must still be found, its CPU must match what the child measured, and
    no file may stay open after the sampler."""
    import os
    import subprocess
    import sys
    import time

    from samalm.benchmarks.cpu import CpuSampler

    fds_before = len(os.listdir("/proc/self/fd"))
    child = subprocess.Popen([sys.executable, "-c", _SPINNER], stdout=subprocess.PIPE, text=True)
    try:
        with CpuSampler(period_s=0.02, refresh_s=0.1) as sampler:
            own_cpu_s = float(child.stdout.readline())
            time.sleep(0.2)
            first = next(snap[child.pid] for _, snap in sampler.samples if child.pid in snap)
            last = sampler.samples[-1][1][child.pid]
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
    assert first[0] < 0.2e9  # before the spinner started
    assert 0.9 * own_cpu_s <= last[0] / 1e9 <= own_cpu_s + 0.2
    assert sampler.roles[child.pid] == "other"
    assert len(os.listdir("/proc/self/fd")) == fds_before


_FILE_OPENER = """
import sys, tempfile, time
held = []
print(flush=True)
for _ in range(8):
    held.append(tempfile.TemporaryFile())
    time.sleep(0.05)
time.sleep(30)
"""


def test_cpu_sampler_series_sees_a_child_open_files():
    """With ``series`` each refresh records every descendant's resident set, open files and
    threads: a child that opens 8 files one by one must show them in the series."""
    import subprocess
    import sys
    import time

    from samalm.benchmarks.cpu import CpuSampler

    child = subprocess.Popen([sys.executable, "-c", _FILE_OPENER], stdout=subprocess.PIPE,
                             text=True)
    try:
        child.stdout.readline()
        with CpuSampler(period_s=0.02, refresh_s=0.05, series=True) as sampler:
            time.sleep(0.8)
        mine = [snap[child.pid] for _, snap in sampler.series if child.pid in snap]
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
    assert len(mine) >= 5
    assert mine[-1][1] - mine[0][1] >= 6  # open files grew by the files it opened
    assert all(rss > 0 and threads >= 1 for rss, _, threads in mine)


def test_soak_summary_finds_the_growing_process_and_the_drift():
    from samalm.benchmarks.soak import summarize

    walls = [1000.0 + 0.01 * i for i in range(1000)]  # 1 000 steps over 10 s
    step_walls = [0.010] * 500 + [0.020] * 500
    roles = {1: "robot", 2: "robot", 3: "sim", 99: "other"}
    series = []
    for k in range(41):  # every 0.25 s from t = 1000
        t = 1000.0 + 0.25 * k
        done = min(1000, int(25 * k) + 1)
        series.append((t, {1: (50_000 + 2 * done, 30, 14),  # 2 KiB per step
                           2: (60_000, 30 + (k > 20), 14),
                           3: (80_000, 20, 12), 99: (1, 1, 1)}))
    out = summarize(series, roles, walls, step_walls)
    assert out["steps_measured"] == 1000 and out["warmup_steps"] == 100
    robot = out["processes"]["robot"]
    assert robot["processes"] == 2
    assert robot["worst"]["pid"] == 1
    assert robot["worst"]["growth_kib_per_1k_steps"] == pytest.approx(2000.0, rel=0.01)
    assert robot["worst"]["steps_seen"][0] >= 100  # the warm-up tenth is left out
    assert robot["fds_max"] == [30, 31] and robot["threads_max"] == [14, 14]
    sim = out["processes"]["sim"]
    assert sim["worst"]["growth_kib_per_1k_steps"] == 0.0 and sim["processes"] == 1
    assert "other" not in out["processes"]
    assert out["step_ms_first_tenth"] == 10.0 and out["step_ms_last_tenth"] == 20.0
    assert out["step_drift"] == 2.0


def test_soak_summary_of_a_run_without_decided_steps_says_so():
    from samalm.benchmarks.soak import summarize

    out = summarize([(1.0, {1: (100, 3, 1)})], {1: "robot"}, [], [])
    assert out["steps_measured"] == 0 and out["processes"] == {}
    assert out["step_ms_first_tenth"] is None and "step_drift" not in out


def test_soak_radius_outlasts_the_steps():
    from samalm.benchmarks.soak import soak_radius
    from samalm.config import ROBOT_TYPES

    v = max(t.v_pref for t in ROBOT_TYPES.values())
    for steps in (40, 300, 3000):
        r = soak_radius(steps, dt=0.25, v_max=v)
        assert 2 * r / (v * 0.25) > steps  # the fastest robot cannot cross in time


def test_decision_walls_from_command_hops():
    from samalm.benchmarks.cpu import decision_walls

    rec = _record([
        {"step": 1, "commands": {"0": {"hops": []},
                                 "1": {"hops": [["decision", 0, 0, 1, 100.5]]},
                                 "2": {"hops": [["decision", 0, 0, 1, 100.5],
                                                ["decision", 0, 1, 2, 100.7]]}}},
        {"step": 2, "commands": {"0": {"hops": []}}},
    ])
    assert decision_walls(rec) == {1: 100.5}


def test_pick_seeds_skips_episodes_cut_short():
    from samalm.benchmarks.setup import pick_seeds
    from samalm.sim.env import CrowdEnv
    from samalm.sim.policies import goal_policy

    cfg = bench_config(robots=3, steps=12)
    seeds = pick_seeds(cfg, 2, 12)
    assert len(seeds) == 2 and seeds == sorted(seeds)
    for seed in seeds:  # each really lasts 12 steps with the goal policy
        env = CrowdEnv(cfg.sim)
        obs = env.reset(seed)
        for k in range(12):
            assert not env.done, (seed, k)
            obs, _, _ = env.step({r: goal_policy(o) for r, o in obs.items()})


def test_prof_diff_leaves_the_per_step_cost_of_each_function(tmp_path):
    # bench/prof_diff.py: a "long" profile of 1 start-up + 11 steps minus a "short" one of
    # 1 start-up + 1 step leaves 10 steps, each one call of step(), start-up cancelled.
    import cProfile
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "prof_diff", Path(__file__).resolve().parents[2] / "bench" / "prof_diff.py")
    assert spec is not None and spec.loader is not None
    prof_diff = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(prof_diff)

    def startup() -> int:
        return sum(range(200_000))

    def step() -> int:
        return sum(range(20_000))

    paths = []
    for n in (11, 1):
        prof = cProfile.Profile()
        prof.enable()
        startup()
        for _ in range(n):
            step()
        prof.disable()
        paths.append(tmp_path / f"{n}.prof")
        prof.dump_stats(paths[-1])
    rows = {name.rsplit("(", 1)[1].rstrip(")"): (tot, cum, calls)
            for tot, cum, calls, name in prof_diff.per_step(str(paths[0]), str(paths[1]), 10)}
    assert rows["step"][2] == pytest.approx(1.0)  # one call per step
    assert rows["startup"][2] == pytest.approx(0.0)
    assert rows["step"][1] > 0
    assert abs(rows["startup"][1]) < rows["step"][1]  # start-up mostly cancels out
