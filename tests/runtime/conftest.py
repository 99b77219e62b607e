"""A real Zenoh router subprocess on a free loopback port, stopped by PID."""

from __future__ import annotations

import asyncio

import pytest

from samalm.runtime.procs import free_port, samalm_argv, start_child, stop_children, wait_port


@pytest.fixture
def router_endpoint(tmp_path):
    port = free_port()
    child = start_child("router", samalm_argv("router", "--listen", f"tcp/127.0.0.1:{port}"),
                        log_path=tmp_path / "router.log")
    try:
        assert wait_port("127.0.0.1", port, 20.0), child.log_tail()
        yield f"tcp/127.0.0.1:{port}", child
    finally:
        asyncio.run(stop_children([child]))
