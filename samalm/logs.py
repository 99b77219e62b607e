"""structlog set-up: JSON lines when stderr is not a terminal, coloured console otherwise."""

from __future__ import annotations

import logging
import os
import sys

from samalm.lean_imports import hidden

with hidden("rich"):  # structlog's rich tracebacks: samalm logs one line per error
    import structlog

__all__ = ["configure_logging", "get_logger"]

_SECRET_WORDS = ("api_key", "apikey", "password", "authorization", "secret")


def _is_secret(key: str) -> bool:
    low = key.lower()
    # "access_token" is a secret, "prompt_tokens" a count.
    return any(w in low for w in _SECRET_WORDS) or low.endswith("token")


def _redact(_logger: object, _name: str, event: dict) -> dict:
    # API keys come from the environment and must never reach a log line.
    for key in list(event):
        if _is_secret(key):
            event[key] = "***"
    return event


class _CurrentStderr:
    """``sys.stderr`` as it is at each write, not as it was when logging was configured:
    whoever swaps it later (pytest's capture of each test, a caller redirecting output) gets
    the lines, and a stream closed since is never written to."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def configure_logging(level: str | None = None, json: bool | None = None) -> None:
    level = (level or os.environ.get("SAMALM_LOG_LEVEL", "warning")).upper()
    if json is None:
        json = not sys.stderr.isatty()
    renderer = (
        structlog.processors.JSONRenderer() if json else structlog.dev.ConsoleRenderer(colors=True)
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            _redact,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(
            logging.getLevelNamesMapping().get(level, logging.WARNING)
        ),
        logger_factory=structlog.PrintLoggerFactory(file=_CurrentStderr()),
        cache_logger_on_first_use=True,
    )


def get_logger(name: str) -> structlog.typing.FilteringBoundLogger:
    return structlog.get_logger(name)
