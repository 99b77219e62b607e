"""Fixtures of the fault tests: a real router, and the figures each test measures.

Each test records its figures (recovery time, steps with fallbacks, ...) with ``figure(...)``;
they are printed at the end of the run (the README's "Failure behaviour" section quotes them)
and, when ``SAMALM_FAULT_FIGURES=PATH`` is set, written there as JSON.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from samalm.runtime.launcher import LocalStack

FIGURES: list[tuple[str, str, object]] = []


@pytest.fixture(scope="module")
def router(tmp_path_factory) -> list[str]:
    """A Zenoh router subprocess shared by one module; yields ``connect``."""
    stack = LocalStack(None, None, log_dir=Path(tmp_path_factory.mktemp("router")))
    stack.start()
    try:
        yield stack.connect
    finally:
        stack.stop()


@pytest.fixture
def figure(request):
    """``figure(name, value)``: one measured figure of this test."""

    def record(name: str, value: object) -> None:
        FIGURES.append((request.node.name, name, value))
        print(f"FIGURE {request.node.name}: {name} = {value}")

    return record


def pytest_terminal_summary(terminalreporter) -> None:
    if not FIGURES:
        return
    terminalreporter.section("fault figures")
    for test, name, value in FIGURES:
        terminalreporter.write_line(f"{test}: {name} = {value}")
    path = os.environ.get("SAMALM_FAULT_FIGURES")
    if path:
        Path(path).write_text(json.dumps([{"test": t, "name": n, "value": v}
                                          for t, n, v in FIGURES], indent=1, default=str))
