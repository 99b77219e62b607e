"""Two "hosts" (network namespaces) joined only by their Zenoh routers complete an episode.

Host A runs a router from deploy/zenoh/router-host-a.json5, the simulator, robot 0 and a fake
LLM; host B runs its own router linked to A's (``samalm router --listen tcp/127.0.0.1:7447
--connect tcp/HOST_A:7447``, the README command), robots 1 and 2 and their own fake LLM. Every
role connects to the router on its own host (127.0.0.1), so the only traffic between the hosts
is router to router, over a veth pair with private addresses inside the namespaces this test
creates. The chain (leader robot 0 on A, robots 1 and 2 on B) spans both hosts.
Everything started here is stopped by PID and both namespaces are deleted in ``finally``.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
SET = ["--set", "sim.time_limit=3", "--set", "sim.humans=2"]

pytestmark = [pytest.mark.slow, pytest.mark.netns]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check,
                          timeout=30)


def _netns_skip_reason() -> str | None:
    if os.geteuid() != 0:
        return "needs root (creates network namespaces)"
    if shutil.which("ip") is None:
        return "iproute2 'ip' not installed"
    probe = f"samalm-probe-{os.getpid()}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"'ip netns add' not permitted here: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


class Host:
    """A network namespace and the processes this test started in it."""

    def __init__(self, name: str, logs: Path) -> None:
        self.name = name
        self.logs = logs
        self.procs: list[tuple[str, subprocess.Popen[bytes]]] = []

    def start(self, label: str, argv: list[str]) -> subprocess.Popen[bytes]:
        log = open(self.logs / f"{self.name}-{label}.log", "wb")  # noqa: SIM115
        proc = subprocess.Popen(["ip", "netns", "exec", self.name, *argv], stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "SAMALM_LOG_LEVEL": "warning"})
        log.close()
        self.procs.append((label, proc))
        return proc

    def wait_tcp(self, host: str, port: int, timeout: float = 20.0) -> None:
        code = (f"import socket,time\nend=time.time()+{timeout}\n"
                f"while time.time()<end:\n"
                f"  try: socket.create_connection(('{host}',{port}),0.5).close(); break\n"
                f"  except OSError: time.sleep(0.1)\nelse: raise SystemExit(1)")
        r = subprocess.run(["ip", "netns", "exec", self.name, PY, "-c", code], timeout=timeout + 10)
        assert r.returncode == 0, f"{self.name}: nothing listens on {host}:{port}"

    def stop_all(self) -> None:
        for _, proc in self.procs:  # each in its own session: signal its group, by PID
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 10
        for _, proc in self.procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()

    def log(self, label: str) -> str:
        p = self.logs / f"{self.name}-{label}.log"
        return p.read_text(errors="replace")[-2000:] if p.exists() else ""


@pytest.mark.timeout(240)
def test_episode_across_two_hosts_joined_by_routers(tmp_path: Path) -> None:
    reason = _netns_skip_reason()
    if reason:
        pytest.skip(reason)
    tag = f"{os.getpid() % 100000}"
    subnet = f"10.{200 + os.getpid() % 50}.{os.getpid() % 250}"
    a, b = Host(f"samalm-a{tag}", tmp_path), Host(f"samalm-b{tag}", tmp_path)
    created: list[str] = []
    try:
        for h in (a, b):
            _ip("netns", "add", h.name)
            created.append(h.name)
            _ip("-n", h.name, "link", "set", "lo", "up")
        _ip("link", "add", f"sva{tag}", "netns", a.name, "type", "veth",
            "peer", "name", f"svb{tag}", "netns", b.name)
        _ip("-n", a.name, "addr", "add", f"{subnet}.1/24", "dev", f"sva{tag}")
        _ip("-n", b.name, "addr", "add", f"{subnet}.2/24", "dev", f"svb{tag}")
        _ip("-n", a.name, "link", "set", f"sva{tag}", "up")
        _ip("-n", b.name, "link", "set", f"svb{tag}", "up")
        host_a = f"{subnet}.1"

        samalm = [PY, "-m", "samalm.cli"]
        # Host A: the hub router from the deploy config as is (listens on 0.0.0.0:7447).
        a.start("router", [PY, str(ROOT / "deploy/zenoh/run_router.py"),
                           str(ROOT / "deploy/zenoh/router-host-a.json5")])
        a.wait_tcp("127.0.0.1", 7447)
        # Host B: the README command, a local router linked to host A's.
        b.start("router", [*samalm, "router", "--listen", "tcp/127.0.0.1:7447",
                           "--connect", f"tcp/{host_a}:7447"])
        b.wait_tcp("127.0.0.1", 7447)
        for h in (a, b):  # each host has its own LLM endpoint (HTTP never crosses hosts)
            h.start("llm", [*samalm, "llm", "fake", "--port", "18080"])
            h.wait_tcp("127.0.0.1", 18080)

        local = ["--connect", "tcp/127.0.0.1:7447", "--llm", "http://127.0.0.1:18080/v1"]
        run = ["--run", f"netns{tag}"]
        a.start("robot0", [*samalm, "robot", "--id", "0", *run, *local, *SET])
        for rid in (1, 2):
            b.start(f"robot{rid}", [*samalm, "robot", "--id", str(rid), *run, *local, *SET])
        record = tmp_path / "case-0.msgpack"
        sim = a.start("sim", [*samalm, "sim", *run, "--seed", "0", "--record", str(record),
                              "--wait-robots-s", "60", "--connect", "tcp/127.0.0.1:7447",
                              *SET])
        try:
            code = sim.wait(timeout=150)
        except subprocess.TimeoutExpired:
            code = None
        diag = "\n".join(f"--- {h.name} {label}\n{h.log(label)}" for h in (a, b)
                         for label, _ in h.procs)
        assert code == 0, diag

        # Robots exit by themselves once the result arrives (they saw it across the link).
        for h in (a, b):
            for label, proc in h.procs:
                if label.startswith("robot"):
                    assert proc.wait(timeout=30) == 0, diag

        from samalm.sim.records import read_record

        rec = read_record(record)
        assert rec.status == "completed"
        assert len(rec.steps) == rec.metrics.steps + 1 and rec.metrics.steps >= 1
        assert rec.metrics.failed_robots == 0 and rec.metrics.missing_commands == 0
        # Every step was decided by the whole team, chain led by robot 0 on host A.
        assert rec.decisions and all(d["leader"] == 0 for d in rec.decisions)
        assert all(sorted(d["chain"]) == [0, 1, 2] for d in rec.decisions), rec.decisions[0]
    finally:
        a.stop_all()
        b.stop_all()
        for name in created:
            _ip("netns", "del", name, check=False)
        left = _ip("netns", "list").stdout
        assert a.name not in left and b.name not in left
