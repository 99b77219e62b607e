"""Transport against a real router subprocess and a second client process."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from samalm.config import ZenohConfig
from samalm.runtime.messages import CmdMsg, Codec
from samalm.runtime.procs import start_child, stop_children
from samalm.runtime.transport import Transport, build_zenoh_config, zenoh_settings
from samalm.state import Velocity

ECHO = textwrap.dedent("""
    import asyncio, sys
    from samalm.config import ZenohConfig
    from samalm.runtime.transport import Transport

    async def main():
        t = await Transport.open(ZenohConfig(connect=[sys.argv[1]]))
        try:
            stop = asyncio.Event()
            def on_ping(key, payload):
                if payload == b"quit":
                    stop.set()
                t.publish("samalm/t/pong", payload[::-1])
            t.subscribe("samalm/t/ping", on_ping)
            # The token last: it says the subscription is in place (the router has both, in
            # this order, by the time a peer sees the token).
            t.declare_token("samalm/t/alive/robot/7")
            await stop.wait()
        finally:
            await t.close()

    asyncio.run(main())
""")


async def _wait_for(pred, timeout=10.0):
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, "condition not met in time"
        await asyncio.sleep(0.01)


async def test_pubsub_and_liveliness_between_processes(router_endpoint, tmp_path):
    endpoint, _router = router_endpoint
    t = await Transport.open(ZenohConfig(connect=[endpoint]))
    echo = start_child("echo", [sys.executable, "-c", ECHO, endpoint], log_path=tmp_path / "e.log")
    try:
        alive: dict[str, bool] = {}
        t.watch_liveliness("samalm/t/alive/**", lambda k, a: alive.__setitem__(k, a))
        got: list[bytes] = []
        t.subscribe("samalm/t/pong", lambda k, p: got.append(p))
        await _wait_for(lambda: alive.get("samalm/t/alive/robot/7") is True, 20.0)
        sent = [f"m{i:03d}".encode() for i in range(200)]
        for ping in sent:  # more than the 256-sample default FIFO would hold undrained
            t.publish("samalm/t/ping", ping)
        with contextlib.suppress(AssertionError):
            await _wait_for(lambda: len(got) == 200)
        missing = [p.decode() for p in sent if p[::-1] not in got]
        assert not missing, f"{len(missing)} of 200 pongs missing: {missing[:20]}"
        assert got[0] == b"000m" and got[-1] == b"991m"
        echo.signal(signal.SIGKILL)
        await _wait_for(lambda: alive["samalm/t/alive/robot/7"] is False, 5.0)
    finally:
        await stop_children([echo])
        await t.close()


async def test_handler_exception_is_counted_not_lost(router_endpoint):
    endpoint, _ = router_endpoint
    t = await Transport.open(ZenohConfig(connect=[endpoint]))
    try:
        seen = []

        def bad(key, payload):
            seen.append(payload)
            raise ValueError("boom")

        t.subscribe("samalm/x/k", bad)
        await asyncio.sleep(0.2)
        t.publish("samalm/x/k", b"a")
        t.publish("samalm/x/k", b"b")
        await _wait_for(lambda: len(seen) == 2)
        assert t.errors["ValueError"] == 2
    finally:
        await t.close()


async def test_remote_only_subscription_skips_the_sessions_own_puts(router_endpoint):
    """The broadcast chain key's subscription: a leader must not wake for what it put."""
    endpoint, _ = router_endpoint
    a = await Transport.open(ZenohConfig(connect=[endpoint]))
    b = await Transport.open(ZenohConfig(connect=[endpoint]))
    try:
        every: list[bytes] = []
        remote: list[bytes] = []
        a.subscribe("samalm/x/all/*", lambda k, p: every.append(p))
        a.subscribe("samalm/x/all/*", lambda k, p: remote.append(p), remote_only=True)
        await asyncio.sleep(0.3)
        a.publish("samalm/x/all/0", b"own")
        b.publish("samalm/x/all/1", b"other")
        await _wait_for(lambda: sorted(every) == [b"other", b"own"])
        await _wait_for(lambda: remote == [b"other"])
        await asyncio.sleep(0.2)  # and nothing else arrives late
        assert remote == [b"other"] and len(every) == 2
    finally:
        await a.close()
        await b.close()


async def test_client_without_router_fails_in_bounded_time():
    z = ZenohConfig(connect=["tcp/127.0.0.1:1"], connect_timeout_ms=300)
    start = time.monotonic()
    with pytest.raises(Exception, match="cannot open zenoh session"):
        await Transport.open(z)
    assert time.monotonic() - start < 5.0


def test_settings_precedence_flag_over_env_over_config(monkeypatch):
    base = ZenohConfig(connect=["tcp/10.0.0.1:7447"])
    assert zenoh_settings(base).connect == ["tcp/10.0.0.1:7447"]
    monkeypatch.setenv("SAMALM_CONNECT", "tcp/10.0.0.2:7447, tcp/10.0.0.3:7447")
    assert zenoh_settings(base).connect == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    assert zenoh_settings(base, connect=["tcp/h:1"]).connect == ["tcp/h:1"]
    monkeypatch.setenv("SAMALM_ZENOH_MODE", "peer")
    assert zenoh_settings(base).mode == "peer"


def test_zenoh_config_is_explicit():
    import json

    conf = build_zenoh_config(ZenohConfig(mode="peer", connect=["tcp/127.0.0.1:9"]))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/delay")) == 0
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]


def test_codec_drops_by_reason():
    import msgspec

    c = Codec(max_bytes=200)
    ok = c.encode(CmdMsg(episode=0, step=1, robot=2, action=Velocity(1.0, 0.0)))
    assert c.decode(ok, (CmdMsg,)).robot == 2
    assert c.decode(b"\xc1", (CmdMsg,)) is None
    assert c.decode(b"x" * 201, (CmdMsg,)) is None
    from samalm.runtime.messages import VERSION

    newer = msgspec.msgpack.encode({"t": "cmd", "v": VERSION + 1, "episode": 0, "step": 1,
                                    "robot": 2, "action": [0, 0], "extra": 1})
    assert c.decode(newer, (CmdMsg,)) is None
    same_v_extra = msgspec.msgpack.encode({"t": "cmd", "v": VERSION, "episode": 0, "step": 1,
                                           "robot": 2, "action": [0, 0], "extra": 1})
    assert c.decode(same_v_extra, (CmdMsg,)) is None
    from samalm.runtime.messages import TraceMsg

    assert c.decode(c.encode(TraceMsg(episode=0, step=0, sender=0, trace={})), (CmdMsg,)) is None
    assert dict(c.dropped) == {"malformed": 2, "oversized": 1, "version": 1, "kind": 1}


_RUNTIME_PROBE = textwrap.dedent("""
    import os, sys
    from samalm.config import ZenohConfig
    from samalm.errors import ConfigError
    from samalm.runtime.transport import Transport
    z = ZenohConfig(mode="peer", connect=[], listen=["tcp/127.0.0.1:0"])
    try:
        s = Transport.open_blocking(z)
    except ConfigError as exc:
        print("config-error", exc)
        sys.exit(2)
    print("runtime", os.environ.get("ZENOH_RUNTIME"), "threads", len(os.listdir("/proc/self/task")))
    s.close()
""")


def _probe(env_runtime: str | None) -> subprocess.CompletedProcess[str]:
    import os

    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if env_runtime is not None:
        env["ZENOH_RUNTIME"] = env_runtime
    return subprocess.run([sys.executable, "-c", _RUNTIME_PROBE], env=env, capture_output=True,
                          text=True, timeout=60)


def test_zenoh_runtime_is_the_users() -> None:
    """Not set by samalm (see transport.py: a handover default lost commands in a partition);
    a value the user sets reaches zenoh unchanged."""
    ours = _probe(None)
    assert ours.returncode == 0, ours.stderr
    assert "runtime None " in ours.stdout
    theirs = _probe("(rx: (worker_threads: 2))")  # zenoh's own default, set by hand
    assert theirs.returncode == 0, theirs.stderr
    assert "runtime (rx: (worker_threads: 2)) " in theirs.stdout


def test_bad_zenoh_runtime_is_one_line() -> None:
    bad = _probe("(bogus: (x: 1))")
    assert bad.returncode == 2
    assert bad.stdout.startswith("config-error zenoh refused to start")
    assert "ZENOH_RUNTIME" in bad.stdout
    assert "Traceback" not in bad.stderr
