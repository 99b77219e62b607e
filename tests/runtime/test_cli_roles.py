"""The role commands: bad input is one line and exit 2; the router stops on signals."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest

from samalm.runtime.procs import free_port, samalm_argv, wait_port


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
