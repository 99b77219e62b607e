"""``LocalStack``: two embedded servers and the router all serve, and stop leaves none of
them running; a start that fails stops what it had launched."""

from __future__ import annotations

import os

import httpx
import pytest

from samalm.errors import ConfigError
from samalm.runtime.launcher import LocalStack


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow
@pytest.mark.embedded
def test_two_embedded_servers_and_the_router_serve_and_stop(tmp_path):
    stack = LocalStack(None, "embedded", log_dir=tmp_path, llm_servers=2, llm_threads=1)
    with stack:
        assert len(stack.llm_urls) == 2 and len(set(stack.llm_urls)) == 2
        for url in stack.llm_urls:
            assert httpx.get(url + "/v1/models", timeout=10).status_code == 200
        assert stack.connect and stack.connect[0].startswith("tcp/127.0.0.1:")
        pids = [srv.proc.pid for srv in stack._embedded] + [c.proc.pid for c in stack.children]
        assert len(pids) == 3 and all(_alive(p) for p in pids)
    assert not any(_alive(p) for p in pids)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "llm-embedded-0.log", "llm-embedded-1.log", "router.log"]


def test_an_unknown_llm_stops_the_router_it_launched(tmp_path):
    stack = LocalStack(None, "ftp://nowhere", log_dir=tmp_path)
    launched: list[int] = []
    stop = stack.stop

    def stop_noting_pids() -> None:
        launched.extend(c.proc.pid for c in stack.children)
        stop()
    stack.stop = stop_noting_pids  # type: ignore[method-assign]
    with pytest.raises(ConfigError, match="--llm"):
        stack.start()
    assert len(launched) == 1 and not _alive(launched[0])  # the router, stopped
    assert stack.children == []
