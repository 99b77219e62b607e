"""The role commands: bad input is one line and exit 2; the router stops on signals."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest

from samalm.runtime.procs import free_port, samalm_argv, wait_port
from samalm.sim.records import read_record


def _run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    import os

    return subprocess.run(samalm_argv(*args), capture_output=True, text=True, timeout=60,
                          env={**os.environ, **(env or {})})


@pytest.mark.parametrize("args, needle", [
    (("robot",), "--id"),
    (("robot", "--id", "7"), "outside 0..2"),
    (("robot", "--id", "0", "--set", "method=samalm"), "--llm"),
    (("robot", "--id", "0", "--run", "a/b", "--set", "method=goal"), "--run"),
    (("sim", "--connect", "nohost"), "tcp/HOST:PORT"),
    (("sim", "--config-json", "/nonexistent.json"), "--config-json"),
    (("up", "--episodes", "0"), "--episodes"),
    (("up", "--set", "sim.humans=-1"), "sim.humans"),
])
def test_bad_input_is_one_line_and_status_2(args, needle):
    proc = _run(*args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_robot_id_from_the_environment_is_validated():
    proc = _run("robot", "--set", "method=goal", env={"SAMALM_ROBOT_ID": "9"})
    assert proc.returncode == 2 and "outside" in proc.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_router_exits_cleanly_on_signal(sig):
    port = free_port()
    proc = subprocess.Popen(samalm_argv("router", "--listen", f"tcp/127.0.0.1:{port}"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_port("127.0.0.1", port, 20.0)
        time.sleep(0.2)
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_router_on_a_busy_port_is_a_one_line_error():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = _run("router", "--listen", f"tcp/127.0.0.1:{port}")
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "cannot start router" in proc.stderr


@pytest.mark.parametrize("content, needle", [
    (None, "No such file"),
    ('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }', "not 'router'"),
    ('{ mode: "router", listen: ', "--zenoh-config"),
])
def test_router_zenoh_config_errors_are_one_line(tmp_path, content, needle):
    path = tmp_path / "router.json5"
    if content is not None:
        path.write_text(content)
    proc = _run("router", "--zenoh-config", str(path))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and ".rs:" not in lines[0], proc.stderr


async def test_router_from_a_zenoh_config_file_routes_an_episode(tmp_path):
    from pathlib import Path

    from samalm.config import load_config
    from samalm.runtime.launcher import run_episode

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    conf = Path(__file__).resolve().parents[2] / "deploy/zenoh/router.json5"
    proc = subprocess.Popen(samalm_argv("router", "--zenoh-config", str(conf), "--listen", ep),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening on " + ep in proc.stderr.readline()
        cfg = load_config("fov360_h5_r3", overrides=["method=goal", "sim.time_limit=1.0",
                                                     "runtime.step_deadline_s=2.0"])
        rec = await run_episode(cfg, 1, run="it-router-file", llm_url=None, connect=[ep],
                                out_dir=tmp_path)
        assert rec.status == "completed", rec.error
        assert rec.metrics.steps == 4 and all(len(d["commands"]) == 3 for d in rec.decisions)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_simulator_stopped_while_it_waits_for_its_robots_exits_at_once(router_endpoint,
                                                                          tmp_path):
    """No robot ever joins, so nothing but the signal can wake its wait (60 s here)."""
    endpoint, _ = router_endpoint
    proc = subprocess.Popen(samalm_argv(
        "sim", "--connect", endpoint, "--run", "sim-sigterm", "--set", "method=goal",
        "--wait-robots-s", "60", "--record", str(tmp_path / "ep.msgpack")),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)  # imported, connected and waiting
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()
    assert took < 5.0, took
    # The record says what happened: stopped, not "completed" with every robot failed as one
    # that never joined (it had waited 3 s of its 60).
    rec = read_record(tmp_path / "ep.msgpack")
    assert rec.status == "aborted" and rec.error == "simulator stopped by signal", rec.status
    assert [e for e in rec.events if e.kind == "robot_failed"] == []
