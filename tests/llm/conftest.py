"""Fixtures of the LLM layer's tests: observations and fake servers (the TEST DOUBLE)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from samalm.config import LLMConfig
from samalm.state import HumanObs, Observation, SelfState
from tests.helpers.llm_servers import fake_llm_server, fake_stats


def make_obs(*, px=0.0, py=0.0, gx=0.0, gy=4.0, vx=0.0, vy=0.0, humans=(), rtype="mobile",
             v_pref=1.25, rho_pref=0.45, rid=0, dt=0.25) -> Observation:
    me = SelfState(id=rid, type=rtype, px=px, py=py, vx=vx, vy=vy, gx=gx, gy=gy, radius=0.3,
                   v_pref=v_pref, rho_pref=rho_pref, heading=1.5707963)
    hs = tuple(HumanObs(id=i, px=h[0], py=h[1], vx=h[2], vy=h[3], radius=0.3)
               for i, h in enumerate(humans))
    return Observation(step=3, time=0.75, dt=dt, me=me, humans=hs)


def llm_cfg(url: str = "", **kw) -> LLMConfig:
    base = dict(base_url=url, model="samalm-fake", timeout_s=5.0, retries=0)
    base.update(kw)
    return LLMConfig(**base)


def samalm_up_on(llm: str, out: Path) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    """``samalm up --json`` of a short episode (3 steps) on the endpoint ``llm``: the process
    and the summary of its last line."""
    proc = subprocess.run(
        [sys.executable, "-m", "samalm.cli", "up", "--llm", llm, "--out", str(out),
         "--no-gif", "--json", "--set", 'llm.model="samalm-fake"', "--set",
         "sim.time_limit=0.75"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc, json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def fake_url():
    """One fake server (any dialect, no latency) shared by a module; faults are scripted."""
    with fake_llm_server() as url:
        yield url


@pytest.fixture
def fresh_fake(fake_url):
    """The shared server with its fault queue checked empty after the test."""
    yield fake_url
    assert fake_stats(fake_url)["queued"] == 0, "a scripted fault was left unconsumed"
