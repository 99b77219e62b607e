"""decision_period, real-time mode, the simulator vanishing, and `samalm up` end to end."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import msgspec

from samalm.config import load_config
from samalm.runtime.launcher import run_episode, write_config_json
from samalm.runtime.procs import samalm_argv, start_child, stop_children
from samalm.sim.records import read_record
from tests.helpers.llm_servers import fake_llm_server, fake_stats
from tests.integration.helpers import wait_state_step


async def test_decision_period_holds_the_committed_command(router, tmp_path):
    cfg = load_config("fov360_h5_r3", overrides=[
        "method=ablation", "sim.time_limit=1.5", "runtime.decision_period=3",
        "runtime.step_deadline_s=5.0"])
    with fake_llm_server(latency=0.0) as url:
        rec = await run_episode(cfg, 0, run="it-period", llm_url=url, connect=router,
                                out_dir=tmp_path)
        calls = fake_stats(url)["chat_requests"]
    assert rec.status == "completed", rec.error
    steps = rec.metrics.steps
    assert steps == 6
    decided = [d["step"] for d in rec.decisions if "leader" in d]
    assert decided == [0, 3]  # one decision every 3 steps
    assert calls == 3 * 2  # 3 robots, 2 decisions
    assert [d["step"] for d in rec.decisions] == list(range(steps))
    for d in rec.decisions:
        if d["step"] % 3:
            decision = rec.decisions[d["step"] - d["step"] % 3]
            held = decision["commands"]
            for rid, c in d["commands"].items():
                assert c["source"] == "hold"
                # Seen once in CI (2026-12-17, a slow VM): robot 0 had no command at its
                # decision step. Say what the simulator did then, for the next time.
                assert rid in held, (
                    f"robot {rid} had no command at step {decision['step']}: sim_fallback "
                    f"{decision.get('sim_fallback')}, missing {decision.get('missing')}, "
                    f"sim {decision.get('sim')}, commands {sorted(held)}")
                assert c["action"] == held[rid]["action"]


async def test_robots_take_their_decision_steps_from_the_simulator(router, tmp_path):
    """The simulator decides every 3rd step while the robots' own configuration says every
    step: they hold at the simulator's word (``ObsMsg.decide``), so a team whose hosts
    disagree still decides together, at the simulator's steps."""
    base = ["method=ablation", "sim.time_limit=1.5", "runtime.step_deadline_s=5.0"]
    run = "it-decide"

    def conf(period: int, name: str) -> str:
        cfg = load_config("fov360_h5_r3", overrides=[*base, f"runtime.decision_period={period}"])
        cfg = msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(cfg.zenoh,
                                                                         connect=router))
        return str(write_config_json(cfg, tmp_path / name))

    record = tmp_path / "e.msgpack"
    with fake_llm_server(latency=0.0) as url:
        sim = start_child("sim", samalm_argv("sim", "--config-json", conf(3, "sim.json"),
                                             "--run", run, "--record", str(record)),
                          log_path=tmp_path / "sim.log")
        robot_conf = conf(1, "robot.json")
        robots = [start_child(f"r{i}", samalm_argv("robot", "--config-json", robot_conf,
                                                   "--run", run, "--id", str(i), "--llm", url),
                              log_path=tmp_path / f"r{i}.log") for i in range(3)]
        try:
            assert await sim.wait(90.0) == 0, sim.log_tail()
            for r in robots:
                assert await r.wait(15.0) == 0, r.log_tail()
        finally:
            await stop_children([sim, *robots])
        calls = fake_stats(url)["chat_requests"]
    rec = read_record(record)
    assert rec.status == "completed" and rec.metrics.steps == 6, rec.error
    assert [d["step"] for d in rec.decisions if "leader" in d] == [0, 3]
    assert calls == 3 * 2  # 3 robots, 2 decisions
    for d in rec.decisions:
        want = "hold" if d["step"] % 3 else "decision"
        assert {c["source"].split("+")[0] for c in d["commands"].values()} == {want}, \
            d["commands"]  # (a "+shield" suffix: the shield moved it)


async def test_realtime_mode_steps_at_a_fixed_rate(router, tmp_path):
    # 0.25 s of sim time per 0.1 s of wall time; robots act on the latest observation.
    cfg = load_config("fov360_h5_r3", overrides=[
        "method=goal", "sim.time_limit=2.0", "runtime.mode=realtime",
        "runtime.realtime_rate=0.4"])
    t0 = time.monotonic()
    rec = await run_episode(cfg, 2, run="it-realtime", llm_url=None, connect=router,
                            out_dir=tmp_path)
    assert rec.status == "completed", rec.error
    assert time.monotonic() - t0 < 30
    n = rec.metrics.steps
    assert n >= 4
    # After the first tick every robot's latest command is in (they answer in milliseconds).
    with_cmd = [d for d in rec.decisions if sorted(d["commands"]) == ["0", "1", "2"]]
    assert len(with_cmd) >= n // 2  # (a loaded VM may delay a robot past one tick)
    assert all(d["sim"]["period_s"] == 0.1 for d in rec.decisions)


async def test_robots_exit_cleanly_when_the_simulator_vanishes(router, tmp_path):
    cfg = load_config("fov360_h5_r3", overrides=[
        "method=goal", "sim.time_limit=30", "runtime.sim_wait_s=1.0",
        "runtime.mode=realtime", "runtime.realtime_rate=1.0"])
    cfg = msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(cfg.zenoh, connect=router))
    conf = write_config_json(cfg, tmp_path / "cfg.json")
    common = ["--config-json", str(conf), "--run", "it-simgone"]
    sim = start_child("sim", samalm_argv("sim", *common, "--record", str(tmp_path / "e.msgpack")),
                      log_path=tmp_path / "sim.log")
    robots = [start_child(f"r{i}", samalm_argv("robot", *common, "--id", str(i)),
                          log_path=tmp_path / f"r{i}.log") for i in range(3)]
    try:
        await wait_state_step(router, "it-simgone", 2)  # the episode runs
        assert all(r.alive() for r in robots)
        sim.signal(signal.SIGKILL)
        t0 = time.monotonic()
        for r in robots:  # sim_wait_s = 1 s, then a clean exit
            assert await r.wait(15.0) == 0, r.log_tail()
        assert time.monotonic() - t0 < 1.0 + 10.0
    finally:
        await stop_children([sim, *robots])


def test_samalm_up_writes_records_and_gif_and_a_json_summary(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "samalm.cli", "up", "--llm", "fake", "--episodes", "2",
         "--out", str(out), "--json", "--set", "sim.time_limit=1.0",
         "--set", "runtime.step_deadline_s=5.0"],
        capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    summary = json.loads(lines[-1])
    assert summary["out"] == str(out.resolve()) and summary["episodes"] == 2
    assert 0.0 <= summary["success_rate"] <= 1.0
    assert any(f"results: {out.resolve()}" in line for line in lines)
    for seed in (0, 1):
        assert (out / f"episode_{seed}.msgpack").stat().st_size > 0
        assert (out / f"episode_{seed}.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    written = json.loads((out / "summary.json").read_text())
    assert written["episodes"] == 2 and written["llm_calls"] > 0
    assert written["llm_failures"] == {} and "LLM calls failed" not in proc.stderr


def test_samalm_up_on_a_dead_endpoint_says_every_call_failed(tmp_path):
    # --no-llm-check gets past the check before the run (tests/llm/test_endpoint_check.py);
    # the episode then runs on the robots' fallbacks and the run says so at its end
    from samalm.runtime.procs import free_port

    out = tmp_path / "out"
    url = f"http://127.0.0.1:{free_port()}/v1"
    proc = subprocess.run(
        [sys.executable, "-m", "samalm.cli", "up", "--llm", url, "--no-llm-check",
         "--out", str(out), "--no-gif", "--set", "sim.time_limit=1.0",
         "--set", "runtime.step_deadline_s=5.0"],
        capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    written = json.loads((out / "summary.json").read_text())
    calls = written["llm_calls"]
    assert calls > 0 and written["llm_failures"] == {"connect": calls}
    assert (f"samalm up: warning: {calls} of the run's {calls} LLM calls failed (connect "
            f"{calls})") in proc.stderr


def test_samalm_up_ctrl_c_stops_every_child(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "samalm.cli", "up", "--llm", "fake", "--fake-latency", "0.2",
         "--out", str(out), "--set", "sim.time_limit=60", "--no-gif"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not list((out / "logs").glob("*-robot2.log")) and time.monotonic() < deadline:
            time.sleep(0.2)
        # The episode is running: the simulator has stepped twice (on a busy machine the
        # robots may take seconds more to join after their logs appear).
        run = next((out / "logs").glob("*-robot2.log")).name.removesuffix("-robot2.log")
        endpoint = (out / "logs" / "router.log").read_text().split("listening on ")[1].split()[0]
        asyncio.run(wait_state_step([endpoint], run, 2))
        children = _children_of(proc.pid)
        assert len(children) >= 5  # router, fake LLM, sim, 3 robots
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err[-2000:]
        assert "interrupted" in err
        time.sleep(0.5)
        assert [p for p in children if _running(p)] == []
        # Nothing of the episode is lost: the simulator wrote the steps so far, marked as cut.
        rec = read_record(out / "episode_0.msgpack")
        assert rec.status == "aborted" and rec.error == "simulator stopped by signal", rec.error
        assert len(rec.steps) >= 2 and rec.decisions, (len(rec.steps), len(rec.decisions))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_samalm_up_killed_with_sigkill_leaks_no_child(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "samalm.cli", "up", "--llm", "fake", "--fake-latency", "0.2",
         "--out", str(out), "--set", "sim.time_limit=60", "--no-gif"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    children: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while not list((out / "logs").glob("*-robot2.log")) and time.monotonic() < deadline:
            time.sleep(0.2)
        # router, LLM, sim and three robots; on a loaded machine they appear one by one
        while len(children := _children_of(proc.pid)) < 6 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(children) >= 5
        proc.kill()  # no chance to clean up: the kernel's parent-death signal must do it
        proc.wait()
        # Each role exits on the kernel's SIGTERM, at the latest after its forced-exit grace
        # (FORCED_EXIT_S, 10 s), which writes its threads' stacks to its log.
        end = time.monotonic() + 15
        while [p for p in children if _running(p)] and time.monotonic() < end:
            time.sleep(0.2)
        left = {p: _cmdline(p) for p in children if _running(p)}
        logs = {f.name: f.read_text(errors="replace")[-1500:]
                for f in sorted((out / "logs").glob("*.log"))}
        assert left == {}, f"still running: {left}; logs: {logs}"
        forced = [name for name, text in logs.items() if "Timeout (0:00:" in text]
        assert forced == [], f"exited only when forced: {forced}; logs: {logs}"
    finally:
        for p in children:  # only if the test failed: these are our own children
            if _running(p):
                os.kill(p, signal.SIGKILL)


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-eo", "pid=,ppid="], capture_output=True, text=True).stdout
    return [int(a) for a, b in (line.split() for line in out.splitlines()) if int(b) == pid]


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")[-200:]
    except FileNotFoundError:
        return "?"


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
