"""Logging writes to the stderr of the test that runs (a CLI test may have configured it
against an earlier test's captured stream)."""

from __future__ import annotations

import pytest

from samalm.logs import configure_logging


@pytest.fixture(autouse=True)
def _fresh_logging() -> None:
    configure_logging()
