"""What of an LLM endpoint may be written down: its URL without credentials.

A base URL may carry a proxy's ``user:password@`` (and a query string with a token). The
processes that call it need it whole, but records, manifests and printed lines are meant to
be shared (records are 0644 and committed as results), so they get it through here.
"""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit, urlunsplit

import msgspec

__all__ = ["redact_url", "redact_urls", "redacted_config"]


def redact_url(url: str | None) -> str:
    """Drop any ``user:password@`` part (and query string) of an endpoint URL.

    >>> redact_url("https://bob:pw@proxy.example:8443/v1?token=t")
    'https://proxy.example:8443/v1'
    """
    if not url:
        return ""
    try:
        parts = urlsplit(url)
    except ValueError:
        return "<unparsable url>"
    host = parts.hostname or ""
    if parts.port:
        host = f"{host}:{parts.port}"
    return urlunsplit((parts.scheme, host, parts.path, "", ""))


def redact_urls(text: str | None) -> str:
    """:func:`redact_url` of each endpoint of a comma-separated list (``--llm A,B``)."""
    if not text:
        return ""
    return ",".join(redact_url(u.strip()) for u in text.split(","))


def redacted_config(cfg: Any) -> dict[str, Any]:
    """A Config as plain data, each endpoint (``llm``, every ``robot_llm.N``) redacted.

    >>> from samalm.config import load_config
    >>> cfg = load_config(None, None, ['llm.base_url="http://u:pw@h:1/v1"',
    ...                                'robot_llm.1.base_url="http://v:pw@g:2"'])
    >>> data = redacted_config(cfg)
    >>> data["llm"]["base_url"], data["robot_llm"][1]["base_url"]
    ('http://h:1/v1', 'http://g:2')
    """
    data = msgspec.to_builtins(cfg)
    data["llm"]["base_url"] = redact_url(data["llm"].get("base_url"))
    for sub in (data.get("robot_llm") or {}).values():
        sub["base_url"] = redact_url(sub.get("base_url"))
    return data
