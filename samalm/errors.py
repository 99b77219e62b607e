"""SAMALM's exceptions, one small tree.

::

    SamalmError
     +-- ConfigError          invalid configuration file, preset or CLI flag (exit status 2)
     +-- TransportError       Zenoh session could not be opened or a message could not be sent
     +-- LLMError             an LLM call did not yield a usable answer
          +-- LLMTimeout      the call's total deadline passed
          +-- LLMHTTPError    the server answered with a non-2xx status
          +-- LLMConnectError the server could not be reached
          +-- LLMParseError   the answer was not valid JSON for the schema (garbage, truncated,
                              NaN/inf, wrong types, extra prose)

Every LLMError carries a short ``kind`` string used as the counter name per robot.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "LLMConnectError",
    "LLMError",
    "LLMHTTPError",
    "LLMParseError",
    "LLMTimeout",
    "SamalmError",
    "TransportError",
]


class SamalmError(Exception):
    """Base of every error SAMALM raises on purpose."""


class ConfigError(SamalmError):
    """Invalid configuration; the message is one line naming the offending key."""


class TransportError(SamalmError):
    """A Zenoh session or message failed."""


class LLMError(SamalmError):
    kind = "error"


class LLMTimeout(LLMError):
    kind = "timeout"


class LLMHTTPError(LLMError):
    kind = "http"


class LLMConnectError(LLMError):
    kind = "connect"


class LLMParseError(LLMError):
    kind = "parse"
