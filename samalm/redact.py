"""What of an LLM endpoint may be written down: its URL without credentials.

A base URL may carry a proxy's ``user:password@`` (and a query string with a token). The
processes that call it need it whole, but records, manifests and printed lines are meant to
be shared (records are 0644 and committed as results), so they get it through here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any
from urllib.parse import SplitResult, parse_qsl, urlencode, urlsplit, urlunsplit

import msgspec

__all__ = ["mask_url", "masked_config", "redact_url", "redact_urls", "redacted_config"]


def redact_url(url: str | None) -> str:
    """Drop any ``user:password@`` part (and query string) of an endpoint URL.

    >>> redact_url("https://bob:pw@proxy.example:8443/v1?token=t")
    'https://proxy.example:8443/v1'
    >>> redact_url("http://h:port/v1"), redact_url("http://u:p@[::1]:80/v1")
    ('<unparsable url>', 'http://[::1]:80/v1')
    """
    return _rebuilt(url, masked=False)


def redact_urls(text: str | None) -> str:
    """:func:`redact_url` of each endpoint of a comma-separated list (``--llm A,B``)."""
    if not text:
        return ""
    return ",".join(redact_url(u.strip()) for u in text.split(","))


def mask_url(url: str | None) -> str:
    """An endpoint URL with its secrets starred, but still visible as present.

    This is for what a person reads to check a configuration (``samalm config``). Unlike
    :func:`redact_url` it keeps the user name and the query's keys, so that one can see the
    credentials were merged in, and the output is still safe to paste into a bug report.

    >>> mask_url("https://bob:pw@proxy.example:8443/v1?token=t&x=")
    'https://bob:***@proxy.example:8443/v1?token=***&x=***'
    >>> mask_url("http://127.0.0.1:8080/v1")
    'http://127.0.0.1:8080/v1'
    """
    return _rebuilt(url, masked=True)


def redacted_config(cfg: Any) -> dict[str, Any]:
    """A Config as plain data, each endpoint (``llm``, every ``robot_llm.N``) redacted.

    >>> from samalm.config import load_config
    >>> cfg = load_config(None, None, ['llm.base_url="http://u:pw@h:1/v1"',
    ...                                'robot_llm.1.base_url="http://v:pw@g:2"'])
    >>> data = redacted_config(cfg)
    >>> data["llm"]["base_url"], data["robot_llm"][1]["base_url"]
    ('http://h:1/v1', 'http://g:2')
    """
    return _with_urls(cfg, redact_url)


def masked_config(cfg: Any) -> dict[str, Any]:
    """A Config as plain data, each endpoint's secrets starred by :func:`mask_url`.

    >>> from samalm.config import load_config
    >>> cfg = load_config(None, None, ['robot_llm.1.base_url="http://v:pw@g:2"'])
    >>> masked_config(cfg)["robot_llm"][1]["base_url"]
    'http://v:***@g:2'
    """
    return _with_urls(cfg, mask_url)


def _rebuilt(url: str | None, *, masked: bool) -> str:
    """``url`` without its secrets: dropped with the query, or starred (``masked``)."""
    if not url:
        return ""
    try:
        parts = urlsplit(url)
        host = _host_port(parts)
    except ValueError:
        return "<unparsable url>"
    if not masked:
        return urlunsplit((parts.scheme, host, parts.path, "", ""))
    if parts.username is not None:
        secret = ":***" if parts.password is not None else ""
        host = f"{parts.username}{secret}@{host}"
    query = urlencode([(k, "***") for k, _ in parse_qsl(parts.query, keep_blank_values=True)],
                      safe="*")
    return urlunsplit((parts.scheme, host, parts.path, query, ""))


def _host_port(parts: SplitResult) -> str:
    host = parts.hostname or ""
    if ":" in host:  # an IPv6 address, which urlsplit hands back without its brackets
        host = f"[{host}]"
    if parts.port:  # raises ValueError on a port that is not a number
        host = f"{host}:{parts.port}"
    return host


def _with_urls(cfg: Any, rewrite: Callable[[str | None], str]) -> dict[str, Any]:
    data = msgspec.to_builtins(cfg)
    data["llm"]["base_url"] = rewrite(data["llm"].get("base_url"))
    for sub in (data.get("robot_llm") or {}).values():
        sub["base_url"] = rewrite(sub.get("base_url"))
    return data
