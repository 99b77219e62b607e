"""How long a server that refused a call for load asks the client to wait (pure).

A rate-limited API (OpenAI, Azure, a gateway in front of vLLM) answers HTTP 429, or 503,
with ``Retry-After``: seconds, or an HTTP date. OpenAI and Azure also send
``retry-after-ms``, which the OpenAI SDK reads first. The client waits that long before its
retry. Its own backoff starts at 50 ms, which would spend the retry inside the limit's
window. When the wait would outlast the call's budget, the client does not wait: the call
fails at once with a line that says so.
"""

from __future__ import annotations

import email.utils
import time
from collections.abc import Mapping

__all__ = ["retry_after_s"]

_MAX_S = 3600.0  # a longer ask is a misconfigured server; the budget cuts it anyway


def retry_after_s(headers: Mapping[str, str], now: float | None = None) -> float | None:
    """Seconds to wait, or None when the headers ask nothing (or nothing readable).

    ``headers`` must look names up case-insensitively (httpx's do); ``now`` is the Unix time
    to count an HTTP date from (default: the clock).

    >>> retry_after_s({"retry-after-ms": "250", "retry-after": "1"})
    0.25
    >>> retry_after_s({"retry-after": "20"})
    20.0
    >>> retry_after_s({"retry-after": "Wed, 21 Oct 2015 07:28:30 GMT"}, now=1445412500.0)
    10.0
    >>> retry_after_s({"retry-after": "soon"}) is None, retry_after_s({}) is None
    (True, True)
    """
    for name, scale in (("retry-after-ms", 0.001), ("retry-after", 1.0)):
        value = (headers.get(name) or "").strip()
        if not value:
            continue
        try:
            seconds = float(value) * scale
        except ValueError:
            if scale != 1.0:
                continue
            try:
                when = email.utils.parsedate_to_datetime(value)
            except (TypeError, ValueError):
                continue
            seconds = when.timestamp() - (time.time() if now is None else now)
        if seconds == seconds:  # not NaN
            return min(max(seconds, 0.0), _MAX_S)
    return None
