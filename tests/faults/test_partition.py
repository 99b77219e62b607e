"""A robot is partitioned away from the router and comes back: the run degrades (the
simulator gives the cut-off robot the configured fallback, the chain goes on without its
bundle) and recovers when the link returns.

Robot 2 runs in its own network namespace joined to the host by a veth pair; the router also
listens on the host end. ``ip link set <host end> down`` cuts exactly robot 2 off. Needs root
and iproute2 (marked ``netns``; skipped otherwise).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import subprocess
import time

import pytest

from samalm.runtime.procs import free_port, samalm_argv, start_child, stop_children, wait_port
from samalm.sim.records import read_record
from tests.faults.helpers import Episode, StateWatcher, alive, short_config, with_llm
from tests.helpers.llm_servers import fake_llm_server

pytestmark = [pytest.mark.slow, pytest.mark.netns]

DEADLINE = 1.0
LEASE_S = 10.0  # Zenoh's default session lease: a silent link is declared dead after it


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def netns():
    """(namespace, host veth, host address, namespace address); removed afterwards."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2")
    tag = f"{os.getpid() % 100000}"
    ns, host, peer = f"fz{tag}", f"fzh{tag}", f"fzn{tag}"
    octet = os.getpid() % 200 + 20
    host_ip, ns_ip = f"10.213.{octet}.1", f"10.213.{octet}.2"
    try:
        _ip("netns", "add", ns)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot create a network namespace: {exc.stderr.decode().strip()}")
    try:
        _ip("link", "add", host, "type", "veth", "peer", "name", peer)
        _ip("link", "set", peer, "netns", ns)
        _ip("addr", "add", f"{host_ip}/30", "dev", host)
        _ip("link", "set", host, "up")
        _ip("netns", "exec", ns, "ip", "addr", "add", f"{ns_ip}/30", "dev", peer)
        _ip("netns", "exec", ns, "ip", "link", "set", peer, "up")
        _ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
        yield ns, host, host_ip
    finally:
        with contextlib.suppress(subprocess.CalledProcessError):
            _ip("link", "del", host)
        with contextlib.suppress(subprocess.CalledProcessError):
            _ip("netns", "del", ns)


@pytest.mark.parametrize("outage", [2.5, LEASE_S + 3.0], ids=["short", "past-lease"])
async def test_partitioned_robot_degrades_then_recovers(netns, tmp_path, figure, outage):
    """Short: inside the lease, the robot is cut off, not dead, and comes back. Past the
    lease: the router drops its session, the simulator marks it failed, the others go on."""
    ns, host_if, host_ip = netns
    port = free_port()
    local, far = f"tcp/127.0.0.1:{port}", f"tcp/{host_ip}:{port}"
    router = start_child("router", samalm_argv("router", "--listen", local, "--listen", far),
                         log_path=tmp_path / "router.log")
    try:
        assert wait_port("127.0.0.1", port, 20.0), router.log_tail()
        cfg = short_config("fov360_h5_r3", "method=ablation", "sim.time_limit=8.0",
                           f"runtime.step_deadline_s={DEADLINE}",
                           "runtime.round_deadline_s=0.6")
        with fake_llm_server(latency=0.05) as url:
            # The fake LLM listens on the host's loopback: robot 2 falls back throughout, so
            # only the partition changes whether its command reaches the simulator.
            ep = Episode(with_llm(cfg, url), "fz-part", [local], tmp_path,
                         robot_wrap={2: (["ip", "netns", "exec", ns], ["--connect", far])})
            async with StateWatcher([local], ep.run) as w:
                ep.start()
                try:
                    await w.wait_step(4, 90.0)
                    _ip("link", "set", host_if, "down")
                    t_down = time.monotonic()
                    await asyncio.sleep(outage)  # the loop keeps timestamping states
                    _ip("link", "set", host_if, "up")
                    t_up = time.monotonic()
                    assert await ep.sim.wait(120.0) == 0, ep.logs()
                    for r in ep.robots:
                        assert await r.wait(15.0) == 0, r.log_tail()
                finally:
                    await ep.stop()
    finally:
        await stop_children([router])
    assert alive(c.pid for c in [*ep.children, router]) == []
    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    failed = [e for e in rec.events if e.kind == "robot_failed"]
    steps = {d["step"]: d for d in rec.decisions}
    cut = [s for s, d in steps.items() if 2 in d["sim_fallback"] or "2" not in d["commands"]]
    assert cut, "the partition cost robot 2 no command"
    for s in cut:  # robots 0 and 1 kept deciding together
        assert sorted(k for k in steps[s]["commands"] if k != "2") == ["0", "1"]
    figure(f"partition {outage:g} s: outage (s)", round(t_up - t_down, 2))
    # Every step that ran without a robot's command says so in the simulator's log too.
    short = [s for s, d in steps.items() if d.get("sim_fallback") or d.get("missing")]
    said = [line for line in ep.sim.log_path.read_text().splitlines()
            if "commands_missing" in line]
    assert short and len(said) == len(short), (short, said)
    if outage > LEASE_S:
        assert [e.robot for e in failed] == [2] and "liveliness" in failed[0].detail
        t_failed = failed[0].time
        first_cut = min(cut)
        # While cut off but not yet failed, robot 2 may sit in the middle of the chain: the
        # robots behind it then miss the decision and execute their own proposals.
        behind = sum(1 for s in cut for c in steps[s]["commands"].values()
                     if c["source"].startswith("no_decision"))
        figure(f"partition {outage:g} s: commands of robots behind it on own proposal", behind)
        figure(f"partition {outage:g} s: robot 2 failed at sim step", failed[0].step)
        t_seen = next((t for t, m in w.states if m.step > failed[0].step), None)
        if t_seen is not None:
            figure(f"partition {outage:g} s: failure recorded after link down (s)",
                   round(t_seen - t_down, 1))
        figure(f"partition {outage:g} s: steps on the sim's fallback before that",
               sum(1 for s in cut if 2 in steps[s]["sim_fallback"]))
        assert t_failed >= first_cut * cfg.sim.dt
        after = [d for s, d in steps.items() if s >= failed[0].step and "chain" in d]
        assert after and all(sorted(d["chain"]) == [0, 1] for d in after)
        return
    assert failed == []
    back = [s for s, d in steps.items() if s > max(cut) and "2" in d["commands"]]
    assert back, "robot 2 never came back"
    first_back = next((t for t, m in w.states if m.step == back[0] + 1), None)
    figure(f"partition {outage:g} s: steps with robot 2 on the sim's fallback", len(cut))
    figure(f"partition {outage:g} s: first step robot 2 commanded again", back[0])
    if first_back is not None:
        figure(f"partition {outage:g} s: robot 2 back after link up (s)",
               round(first_back - t_up, 2))
