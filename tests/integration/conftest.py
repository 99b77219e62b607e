"""Real processes for integration tests: a router per module, episodes started by PID."""

from __future__ import annotations

from pathlib import Path

import pytest

from samalm.runtime.launcher import LocalStack


@pytest.fixture(scope="module")
def router(tmp_path_factory) -> list[str]:
    """A Zenoh router subprocess shared by the tests of one module; yields ``connect``."""
    stack = LocalStack(None, None, log_dir=Path(tmp_path_factory.mktemp("router")))
    stack.start()
    try:
        yield stack.connect
    finally:
        stack.stop()
