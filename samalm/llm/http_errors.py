"""What a failed call was, as one :class:`~samalm.errors.LLMError` (pure; httpx's and
aiohttp's exceptions in, samalm's out), and whether another attempt may cure it.

Messages name the failure's class and status only, never a header, so they can be logged and
recorded.
"""

from __future__ import annotations

from samalm.lean_imports import hidden

with hidden("click", "rich"):  # httpx's command-line client, which samalm never runs
    import httpx

from samalm.errors import LLMConnectError, LLMError, LLMHTTPError, LLMParseError, LLMTimeout
from samalm.llm.wire import Usage

__all__ = [
    "LLMDropped",
    "LLMNoText",
    "http_error",
    "no_text_detail",
    "past_budget",
    "retryable",
    "transport_error",
]


class LLMDropped(LLMConnectError):
    """The connection closed (or broke) before the whole response arrived."""

    kind = "dropped"


class LLMNoText(LLMParseError):
    """The server cut the answer at its token limit before any text: sending the same call
    again gets the same cut, so it is not retried."""

    kind = "no_text"


def no_text_detail(usage: Usage | None) -> str:
    """The error of an answer cut before any text, with the reasoning tokens it spent.

    >>> from samalm.llm.wire import Details
    >>> print(no_text_detail(Usage(completion_tokens=96,
    ...                            completion_tokens_details=Details(90))))
    cut at the token limit before any text (90 of 96 tokens were reasoning): raise llm.max_tokens
    """
    spent = ""
    details = usage.completion_tokens_details if usage is not None else None
    if usage is not None and details is not None and details.reasoning_tokens:
        spent = f" ({details.reasoning_tokens} of {usage.completion_tokens} tokens were reasoning)"
    return f"cut at the token limit before any text{spent}: raise llm.max_tokens"


def dropped_under_aiohttp(exc: httpx.HTTPError) -> bool:
    """httpx-aiohttp maps a server that hung up mid-answer to ``ConnectError``; the cause
    says whether a connection was ever made (refused: connect) or broke (dropped)."""
    cause = exc.__cause__
    if cause is None or type(cause).__module__.split(".")[0] != "aiohttp":
        return False
    import aiohttp

    if isinstance(cause, aiohttp.ClientConnectorError):
        return False
    return isinstance(cause, aiohttp.ServerDisconnectedError | aiohttp.ClientOSError
                      | aiohttp.ClientPayloadError)


def transport_error(exc: httpx.HTTPError) -> LLMError:
    # httpx messages can carry the URL (never headers); the class alone keeps traces short.
    if dropped_under_aiohttp(exc):
        return LLMDropped(f"connection dropped: {type(exc.__cause__).__name__}")
    status = proxy_status(exc)
    if status is not None:  # the proxy answered a CONNECT (https) with an error
        return http_error(status, "from the proxy")
    if isinstance(exc, httpx.TimeoutException) and not isinstance(exc, httpx.ConnectTimeout):
        return LLMTimeout(f"{type(exc).__name__} before the budget ran out")
    if isinstance(exc, httpx.ConnectError | httpx.ConnectTimeout):
        return LLMConnectError(f"cannot connect: {type(exc).__name__}")
    if isinstance(exc, httpx.RemoteProtocolError | httpx.ReadError | httpx.WriteError):
        return LLMDropped(f"connection dropped: {type(exc).__name__}")
    return LLMConnectError(f"transport error: {type(exc).__name__}")


def proxy_status(exc: httpx.HTTPError) -> int | None:
    """The HTTP status a proxy refused a tunnel with, on either stack (else None).

    >>> import httpx
    >>> proxy_status(httpx.ProxyError("407 Proxy Authentication Required"))
    407
    >>> proxy_status(httpx.ProxyError("Cannot connect to host 127.0.0.1:3128")) is None
    True
    """
    if not isinstance(exc, httpx.ProxyError):
        return None
    status = getattr(exc.__cause__, "status", None)  # aiohttp's ClientHttpProxyError
    if isinstance(status, int):
        return status
    head = str(exc)[:4]  # httpcore's message is the proxy's status line
    return int(head[:3]) if len(head) == 4 and head[:3].isdigit() and head[3] == " " else None


def http_error(status: int, detail: str) -> LLMHTTPError:
    if status == 407:  # only a proxy sends it, and its body is about the proxy, if anything
        detail = "from the proxy"
    err = LLMHTTPError(f"HTTP {status}: {' '.join(detail.split())[:160]}")
    err.status = status  # type: ignore[attr-defined]
    return err


def past_budget(exc: LLMError, asked: float, left: float) -> LLMHTTPError:
    """The refusal, saying that its Retry-After does not fit the budget (so no retry waits)."""
    err = LLMHTTPError(f"{exc}; the server asks to wait {asked:.3g} s, more than the call's "
                       f"{left:.3g} s left")
    err.status = getattr(exc, "status", 429)  # type: ignore[attr-defined]
    return err


def retryable(exc: LLMError) -> bool:
    if isinstance(exc, LLMHTTPError):
        status = getattr(exc, "status", 500)
        return status >= 500 or status in (408, 429)
    return isinstance(exc, LLMConnectError | LLMParseError) and not isinstance(exc, LLMNoText)
