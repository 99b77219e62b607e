"""Logging writes to ``sys.stderr`` as it is at each line, not as it was when configured."""

from __future__ import annotations

import io
import json
import sys

import structlog

from samalm.logs import configure_logging, get_logger


def test_lines_follow_a_swapped_stderr_and_never_hit_a_closed_one(monkeypatch):
    first, second = io.StringIO(), io.StringIO()
    monkeypatch.setattr(sys, "stderr", first)
    try:
        configure_logging("info", json=True)
        get_logger("t").info("one")
        first.close()  # pytest closes each test's captured stream like this
        monkeypatch.setattr(sys, "stderr", second)
        get_logger("t").warning("two", api_key="secret")  # the same cached logger class
        lines = [json.loads(x) for x in second.getvalue().splitlines()]
        assert [(x["event"], x["level"]) for x in lines] == [("two", "warning")]
        assert lines[0]["api_key"] == "***"
    finally:
        structlog.reset_defaults()
        configure_logging()
