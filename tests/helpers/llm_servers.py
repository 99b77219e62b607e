"""Start the fake LLM server (TEST DOUBLE) or the real embedded server for a test.

Both run as subprocesses on 127.0.0.1 and are stopped by PID in ``finally``.

>>> with fake_llm_server(latency=0.0, fault="none") as url:    # doctest: +SKIP
...     ...                                                      # url = http://127.0.0.1:PORT
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import httpx

__all__ = ["embedded_llm_server", "fake_llm_server", "fake_script", "fake_stats"]

_READY_S = 20.0


@contextlib.contextmanager
def fake_llm_server(
    latency: float = 0.0,
    fault: str = "none",
    dialect: str = "any",
    *,
    slow_s: float = 30.0,
    api_key_env: str | None = None,
    env: dict[str, str] | None = None,
    slots: int = 0,
    params: str = "any",
    reasoning_tokens: int = 0,
    retry_after_s: float = 0.3,
    base_path: str = "/v1",
) -> Iterator[str]:
    """Run ``samalm llm fake`` on a free port; yields its base URL (no ``/v1``)."""
    cmd = [sys.executable, "-m", "samalm.cli", "llm", "fake", "--port", "0",
           "--latency", str(latency), "--fault", fault, "--dialect", dialect,
           "--slow-s", str(slow_s), "--slots", str(slots), "--params", params,
           "--reasoning-tokens", str(reasoning_tokens), "--retry-after-s", str(retry_after_s),
           "--base-path", base_path]
    if api_key_env:
        cmd += ["--api-key-env", api_key_env]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL, env={**os.environ, **(env or {})})
    try:
        url = _read_url(proc)
        yield url
    finally:
        _stop(proc)


@contextlib.contextmanager
def embedded_llm_server(*, cache: bool = False, ready_timeout_s: float = 180.0) -> Iterator[str]:
    """Run the real llama.cpp server with SmolLM2 on a free port; yields its base URL."""
    from samalm.llm.embedded import EmbeddedServer

    srv = EmbeddedServer(cache=cache, ready_timeout_s=ready_timeout_s)
    try:
        yield srv.start()
    finally:
        srv.stop()


def fake_stats(url: str) -> dict:
    """The fake server's counters (``GET /fake/stats``)."""
    return httpx.get(url + "/fake/stats", timeout=5.0, trust_env=False).json()


def fake_script(url: str, faults: list[str]) -> None:
    """Queue faults, one per following chat request."""
    r = httpx.post(url + "/fake/script", json={"faults": faults}, timeout=5.0, trust_env=False)
    r.raise_for_status()


def _read_url(proc: subprocess.Popen) -> str:
    assert proc.stdout is not None
    end = time.monotonic() + _READY_S
    buf = b""
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"fake LLM server exited with status {proc.returncode}")
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready:
            chunk = os.read(proc.stdout.fileno(), 4096)
            buf += chunk
            for line in buf.decode(errors="replace").splitlines():
                if "listening on " in line:
                    return line.rsplit("listening on ", 1)[1].strip()
    raise RuntimeError("fake LLM server did not report its port in time")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
    if proc.stdout is not None:
        proc.stdout.close()
