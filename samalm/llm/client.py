"""Async client for OpenAI-compatible ``/v1/chat/completions`` endpoints.

One :class:`LLMClient` per robot (its own base URL, model and API key), so a team can mix
backends. A call (:meth:`LLMClient.complete`) sends the answer's JSON schema in the server's
structured-output dialect, validates the answer with msgspec and returns a :class:`Completion`,
or raises one :class:`~samalm.errors.LLMError`:

=================  ==========================================================================
kind               cause
=================  ==========================================================================
``timeout``        the call's total budget passed (retries, back-off and dialect switch included)
``http``           a non-2xx status that retrying did not cure
``connect``        the server could not be reached
``dropped``        the connection closed before a whole response arrived
``parse``          the answer was not valid JSON for the schema (garbage, truncated, NaN, prose)
=================  ==========================================================================

Dialects (``LLMConfig.dialect``): ``json_schema`` (vLLM, OpenAI, llama.cpp's C++ server),
``json_object`` (llama-cpp-python's server, which answers HTTP 500 to the former), ``none``
(prompt-only; the JSON is extracted from the text). ``auto`` starts with ``json_schema`` and, when
the server rejects the ``response_format`` (HTTP 400/422/500 naming it), moves to the next
dialect once and remembers it for that endpoint in this process.

The request and response shapes are :mod:`samalm.llm.wire`'s, and the mapping of a failed
call to its error is :mod:`samalm.llm.http_errors`'; this module holds the connection, the
attempts and what the client learned about its endpoint (dialect, refused parameters).

The API key is read from the environment variable named by ``LLMConfig.api_key_env`` when the
client is built; it lives only in the httpx client's headers and is never logged, recorded or
put in an exception message.
"""

from __future__ import annotations

import asyncio
import base64
import math
import os
import time
from typing import Any

from samalm.lean_imports import hidden

with hidden("click", "rich"):  # httpx's command-line client, which samalm never runs
    import httpx
import msgspec

from samalm.config import LLMConfig
from samalm.deadline import Deadline
from samalm.errors import ConfigError, LLMError, LLMParseError, LLMTimeout
from samalm.llm.http_errors import (
    LLMDropped,
    LLMNoText,
    http_error,
    no_text_detail,
    past_budget,
    retryable,
    transport_error,
)
from samalm.llm.param_compat import adapted_body, rejected_param
from samalm.llm.param_compat import why as param_why
from samalm.llm.parse import parse_answer
from samalm.llm.proxy_env import proxy_for
from samalm.llm.retry_after import retry_after_s
from samalm.llm.wire import (
    ChatResponse,
    ConcreteDialect,
    ModelList,
    encoded_response_format,
    endpoint_url,
    response_format,
)
from samalm.logs import get_logger
from samalm.redact import redact_url

__all__ = [
    "DIALECTS",
    "Completion",
    "LLMClient",
    "LLMDropped",
    "LLMNoText",
    "LLMStats",
    "endpoint_url",
    "response_format",
]

log = get_logger("samalm.llm.client")

DIALECTS: tuple[ConcreteDialect, ...] = ("json_schema", "json_object", "none")
MAX_RESPONSE_BYTES = 1_000_000
_BACKOFF_S = 0.05  # first retry delay; doubled per retry, never past the budget

# Process-wide memory of what "auto" found per endpoint, so every client of one server (the
# robots of one process, the critic beside the actor) pays for the detection once.
_DETECTED: dict[str, ConcreteDialect] = {}
# The same for the parameters an endpoint refused, per endpoint and model (param_compat).
_ADAPTED: dict[tuple[str, str], frozenset[str]] = {}


class Completion(msgspec.Struct, frozen=True):
    """One successful call.

    ``how`` says how the answer was read: ``json`` (clean), ``extracted`` (the first ``{...}``
    inside prose) or ``salvaged`` (numbers recovered from an answer cut at ``max_tokens``).
    """

    value: Any
    text: str
    prompt_tokens: int
    completion_tokens: int
    latency_s: float
    attempts: int = 1
    how: str = "json"
    finish_reason: str = ""
    dialect: str = ""
    adapted: tuple[str, ...] = ()  # the body changes in effect (param_compat), sorted


# Latencies kept for p50: the latest 1 000 to 2 000 successful calls. A robot calls its LLM
# every step for as long as it runs (36 calls a second in `samalm bench soak` with the fake at
# latency 0); one float per call kept forever was a robot process's only steady growth.
LATENCY_WINDOW = 1000


class LLMStats(msgspec.Struct):
    """Counters of one client (one robot), and the latencies of its latest calls."""

    calls: int = 0
    ok: int = 0
    failures: dict[str, int] = msgspec.field(default_factory=dict)
    retries: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latencies: list[float] = msgspec.field(default_factory=list)  # seconds, latest ok calls
    extracted: int = 0
    salvaged: int = 0
    dialect_switches: int = 0
    param_adaptations: int = 0  # parameters the endpoint refused, changed and sent again

    def add_latency(self, seconds: float) -> None:
        self.latencies.append(seconds)
        if len(self.latencies) > 2 * LATENCY_WINDOW:
            del self.latencies[:-LATENCY_WINDOW]  # once per 1 000 calls, not a shift per call

    @property
    def p50(self) -> float:
        """Median latency of the latest successful calls (NaN when there is none)."""
        if not self.latencies:
            return math.nan
        xs = sorted(self.latencies)
        n = len(xs)
        return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])

    def snapshot(self) -> dict[str, Any]:
        out = msgspec.to_builtins(self)
        out["p50_s"] = None if not self.latencies else self.p50
        return out


class _SetCookieOnly(httpx.Cookies):
    """httpx's cookie jar, consulted only when a response sets a cookie.

    httpx wraps every response and request in urllib's cookie adapters to look for
    ``Set-Cookie``; that was ~15 % of the client's CPU per call. An LLM endpoint almost never
    sets one, but a load balancer's sticky-session cookie (which keeps a robot's prompt
    prefix cached on one replica) still works.
    """

    def extract_cookies(self, response: httpx.Response) -> None:
        if "set-cookie" in response.headers:
            super().extract_cookies(response)


class _AsyncClient(httpx.AsyncClient):
    def __init__(self, **kwargs: Any) -> None:
        cookies = kwargs.pop("cookies", None)
        super().__init__(**kwargs)
        self.cookies = cookies  # through our setter: the base class sets its own attribute

    @property  # type: ignore[override]
    def cookies(self) -> httpx.Cookies:
        return self._samalm_cookies

    @cookies.setter
    def cookies(self, cookies: Any) -> None:
        self._samalm_cookies = _SetCookieOnly(cookies)


class LLMClient:
    """One robot's connection to its chat endpoint.

    ``base_url`` overrides ``cfg.base_url`` (the runtime passes the embedded server's URL when
    the configuration leaves it empty); ``transport`` is for httpx transports, not for tests
    (tests use the fake server over real HTTP).
    """

    def __init__(
        self,
        cfg: LLMConfig,
        *,
        name: str,
        base_url: str | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        url = base_url or cfg.base_url
        if not url:
            raise ConfigError(
                "llm.base_url: empty and no URL given (start `samalm llm serve` and pass its URL)"
            )
        if not url.startswith(("http://", "https://")):
            raise ConfigError(f"llm.base_url: must start with http:// or https://, got {url!r}")
        headers = {}
        key = os.environ.get(cfg.api_key_env, "") if cfg.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        url, basic = _split_credentials(url)
        if basic is not None:
            if key:
                raise ConfigError(
                    "llm.base_url: a user:password in the URL and an API key in "
                    f"${cfg.api_key_env} (llm.api_key_env) both set; give one of them")
            headers["Authorization"] = basic
        self.cfg = cfg
        self.name = name
        self.url = endpoint_url(url)  # without the credentials: it names the client in logs
        self._models_url = endpoint_url(url, "models")
        self._chat_url = httpx.URL(self.url)  # parsed once: httpx re-parses a str per call
        self.stats = LLMStats()
        self._dialect: ConcreteDialect = (
            _DETECTED.get(self.url, "json_schema") if cfg.dialect == "auto" else cfg.dialect
        )
        self._adapted: frozenset[str] = _ADAPTED.get((self.url, cfg.model), frozenset())
        limits = httpx.Limits(max_connections=8, max_keepalive_connections=4)
        # A plain-HTTP endpoint never uses TLS; building the default SSL context costs
        # ~85 ms of CPU at every robot process start (perf benchmark).
        verify = not url.startswith("http://")
        # httpx reads HTTP(S)_PROXY only for a transport it builds itself; this one is ours.
        self.proxy = proxy_for(url, os.environ)
        if transport is None:
            proxy = httpx.Proxy(self.proxy.url) if self.proxy is not None else None
            transport = (_aiohttp_transport(verify, limits, proxy) if cfg.http == "aiohttp"
                         else httpx.AsyncHTTPTransport(verify=verify, limits=limits, proxy=proxy))
            if self.proxy is not None:
                log.info("llm_proxy", client=name, url=redact_url(self.url),
                         via=self.proxy.describe())
        self._transport = transport
        self._http = _AsyncClient(  # owns the transport; the chat call goes to it directly
            headers=headers,
            transport=transport,
            timeout=httpx.Timeout(cfg.timeout_s),
            limits=limits,
            verify=verify,
        )
        self._chat_headers = [*self._http.headers.raw, (b"Content-Type", b"application/json")]

    def __repr__(self) -> str:  # no headers, hence no key
        return f"LLMClient(name={self.name!r}, url={self.url!r}, model={self.cfg.model!r})"

    @property
    def dialect(self) -> str:
        """The dialect the next call will use."""
        return self._dialect

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> LLMClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def complete(
        self,
        messages: list[dict[str, str]],
        answer_type: type[msgspec.Struct],
        deadline: Deadline,
        *,
        max_tokens: int | None = None,
    ) -> Completion:
        """Ask for one answer of ``answer_type`` before ``deadline`` (and ``cfg.timeout_s``).

        Retries (``cfg.retries``) connection failures, dropped connections, HTTP 5xx/429/408 and
        parse failures; never past the budget. Cancelling the awaiting task closes the request.
        """
        budget = deadline.sub(self.cfg.timeout_s)
        self.stats.calls += 1
        t0 = time.monotonic()
        try:
            if budget.expired():
                raise LLMTimeout("deadline already passed")
            try:
                async with asyncio.timeout(budget.remaining()):
                    result = await self._attempts(messages, answer_type, budget, max_tokens, t0)
            except TimeoutError:
                raise LLMTimeout(
                    f"no answer within {time.monotonic() - t0:.2f} s (total budget)"
                ) from None
        except LLMError as exc:
            self.stats.failures[exc.kind] = self.stats.failures.get(exc.kind, 0) + 1
            log.warning("llm_call_failed", client=self.name, kind=exc.kind, error=str(exc))
            raise
        self.stats.ok += 1
        self.stats.add_latency(result.latency_s)
        if result.how == "extracted":
            self.stats.extracted += 1
        elif result.how == "salvaged":
            self.stats.salvaged += 1
        return result

    async def list_models(self, deadline: Deadline) -> list[str]:
        """``GET /v1/models`` ids; raises LLMError like :meth:`complete` (readiness checks)."""
        url = self._models_url
        try:
            async with asyncio.timeout(deadline.remaining()):
                # Streamed under the chat answers' cap: a server that answers this with an
                # endless body must cost a parse failure, not the deadline's worth of memory.
                async with self._http.stream(
                        "GET", url, timeout=max(0.01, deadline.remaining())) as resp:
                    raw = await _read_limited(resp)
        except TimeoutError:
            raise LLMTimeout("no /v1/models answer before the deadline") from None
        except httpx.HTTPError as exc:
            raise transport_error(exc) from None
        if resp.status_code != 200:
            raise http_error(resp.status_code, raw.decode("utf-8", "replace"))
        try:
            data = msgspec.json.decode(raw, type=ModelList)
        except msgspec.MsgspecError:
            raise LLMParseError("/v1/models: not an OpenAI model list") from None
        return [m.id for m in data.data]

    # --- private ---------------------------------------------------------------------------

    async def _attempts(
        self,
        messages: list[dict[str, str]],
        answer_type: type,
        budget: Deadline,
        max_tokens: int | None,
        t0: float,
    ) -> Completion:
        attempt = 0
        while True:
            attempt += 1
            try:
                text, finish, usage = await self._post(messages, answer_type, budget, max_tokens)
                parsed = parse_answer(text, answer_type, truncated=finish == "length")
                return Completion(
                    value=parsed.value,
                    text=text,
                    prompt_tokens=usage[0],
                    completion_tokens=usage[1],
                    latency_s=time.monotonic() - t0,
                    attempts=attempt,
                    how=parsed.how,
                    finish_reason=finish,
                    dialect=self._dialect,
                    adapted=tuple(sorted(self._adapted)),
                )
            except _DialectRejected as rej:
                # Not a retry: the request was refused for its form, before any generation.
                attempt -= 1
                self._next_dialect(rej.detail)
                continue
            except _ParamRejected as rej:
                attempt -= 1  # as the dialect: refused before any generation, so not a retry
                self._adapt(rej.adaptation)
                continue
            except LLMError as exc:
                if attempt > self.cfg.retries or not retryable(exc):
                    raise
                delay = min(_BACKOFF_S * 2 ** (attempt - 1), budget.remaining() / 4)
                asked = getattr(exc, "retry_after_s", None)
                if asked is not None:  # a rate limit's Retry-After (retry_after.py)
                    if asked >= budget.remaining():
                        raise past_budget(exc, asked, budget.remaining()) from None
                    delay = max(delay, asked)
                self.stats.retries += 1
                log.info("llm_retry", client=self.name, kind=exc.kind, attempt=attempt)
                await asyncio.sleep(delay)

    async def _post(
        self,
        messages: list[dict[str, str]],
        answer_type: type,
        budget: Deadline,
        max_tokens: int | None,
    ) -> tuple[str, str, tuple[int, int]]:
        body: dict[str, Any] = {
            "model": self.cfg.model,
            "messages": messages,
            "temperature": self.cfg.temperature,
            "max_tokens": max_tokens or self.cfg.max_tokens,
            "seed": self.cfg.seed,
            "stream": False,
        }
        if self._adapted:
            body = adapted_body(body, self._adapted)
        rf = encoded_response_format(self._dialect, answer_type,
                                      "no_length_limits" not in self._adapted)
        if rf is not None:
            body["response_format"] = rf
        timeout = max(0.01, budget.remaining())
        try:
            status, raw, asked_wait = await self._send_chat(msgspec.json.encode(body), timeout)
        except httpx.HTTPError as exc:
            raise transport_error(exc) from None
        if status != 200:
            detail = raw[:400].decode("utf-8", "replace")
            # A refused parameter first: a strict schema mode's refusal of a length limit
            # names response_format too, and needs the schema changed, not the dialect.
            adaptation = rejected_param(status, raw)
            if adaptation is not None and adaptation not in self._adapted:
                raise _ParamRejected(adaptation)
            if (
                self.cfg.dialect == "auto"
                and self._dialect != "none"
                and status in (400, 422, 500)
                and ("response_format" in detail or "json_schema" in detail)
            ):
                raise _DialectRejected(detail)
            err = http_error(status, detail)
            err.retry_after_s = asked_wait  # type: ignore[attr-defined]
            raise err
        try:
            data = msgspec.json.decode(raw, type=ChatResponse)
        except msgspec.MsgspecError:
            raise LLMParseError("response is not an OpenAI chat completion") from None
        usage = (data.usage.prompt_tokens, data.usage.completion_tokens) if data.usage else (0, 0)
        self.stats.prompt_tokens += usage[0]
        self.stats.completion_tokens += usage[1]
        if data.choices and data.choices[0].finish_reason == "length" and not (
                data.choices[0].message.content or "").strip():
            raise LLMNoText(no_text_detail(data.usage))
        if not data.choices or data.choices[0].message.content is None:
            raise LLMParseError("response has no message content")
        choice = data.choices[0]
        return choice.message.content or "", choice.finish_reason or "", usage

    async def _send_chat(self, content: bytes, timeout: float
                         ) -> tuple[int, bytes, float | None]:
        """POST ``content`` to the chat URL through the client's transport: (status, body,
        the wait a 429 or 503 asks for).

        httpx's client layers around a transport (the request built from the client's
        defaults, the auth and redirect flows, cookie adapters, event hooks) cost ~0.06 ms
        of CPU per call on either stack (an actor call 0.47 -> 0.41 ms on aiohttp;
        bench/robot_cpu_parts.py), and a chat call uses none of them but the static headers,
        set once here, and the sticky cookie.
        """
        req = httpx.Request("POST", self._chat_url, headers=self._chat_headers, content=content,
                            extensions={"timeout": {"connect": timeout, "read": timeout,
                                                    "write": timeout, "pool": timeout}})
        jar = self._http.cookies
        if jar:  # a load balancer's sticky-session cookie (rare): httpx's own jar decides
            jar.set_cookie_header(req)
        resp = await self._transport.handle_async_request(req)
        resp.request = req  # (the client sets it; the cookie jar reads it)
        try:
            jar.extract_cookies(resp)
            raw = await _read_limited(resp)
        finally:
            await resp.aclose()
        asked = retry_after_s(resp.headers) if resp.status_code in (429, 503) else None
        return resp.status_code, raw, asked

    def _next_dialect(self, detail: str) -> None:
        i = DIALECTS.index(self._dialect)
        new = DIALECTS[min(i + 1, len(DIALECTS) - 1)]
        log.info("llm_dialect_switch", client=self.name, old=self._dialect, new=new,
                 detail=detail[:120])
        self._dialect = new
        _DETECTED[self.url] = new
        self.stats.dialect_switches += 1

    def _adapt(self, adaptation: str) -> None:
        self._adapted = self._adapted | {adaptation}
        _ADAPTED[(self.url, self.cfg.model)] = self._adapted
        self.stats.param_adaptations += 1
        log.warning("llm_params_adapted", client=self.name, model=self.cfg.model,
                    change=adaptation, why=param_why(adaptation))


class _ParamRejected(Exception):
    def __init__(self, adaptation: str) -> None:
        super().__init__(adaptation)
        self.adaptation = adaptation


class _DialectRejected(Exception):
    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


async def _read_limited(resp: httpx.Response) -> bytes:
    chunks: list[bytes] = []
    size = 0
    async for chunk in resp.aiter_bytes():
        size += len(chunk)
        if size > MAX_RESPONSE_BYTES:
            raise LLMParseError(f"response larger than {MAX_RESPONSE_BYTES} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def _aiohttp_transport(verify: bool, limits: httpx.Limits,
                       proxy: httpx.Proxy | None) -> httpx.AsyncBaseTransport:
    # Imported here: a client on httpcore never loads aiohttp.
    from httpx_aiohttp import AiohttpTransport

    return AiohttpTransport(verify=verify, limits=limits, proxy=proxy)


def _split_credentials(url: str) -> tuple[str, str | None]:
    """The URL without its ``user:password@`` part, and that part as a Basic header.

    Sent in the URL, aiohttp refuses them next to an Authorization header (ValueError out of
    every call), and httpx's own ``get`` adds that header itself.

    >>> _split_credentials("https://bob:p%40ss@proxy.example/v1")
    ('https://proxy.example/v1', 'Basic Ym9iOnBAc3M=')
    >>> _split_credentials("http://127.0.0.1:8080")
    ('http://127.0.0.1:8080', None)
    """
    try:
        parsed = httpx.URL(url)
    except httpx.InvalidURL as exc:
        raise ConfigError(f"llm.base_url: not a URL ({exc})") from None
    if not parsed.userinfo:
        return url, None
    token = base64.b64encode(f"{parsed.username}:{parsed.password}".encode()).decode()
    return str(parsed.copy_with(userinfo=b"")), f"Basic {token}"
