"""Is each LLM endpoint a run names there, before the run spends its episodes on it?

Given a wrong URL, a server that is down or a key it refuses, a run would otherwise go ahead:
every actor call fails, every proposal is the robot's fallback velocity, and ``samalm eval``
writes a table of fallbacks under the LLM's name. So ``samalm up``, ``samalm eval`` and the
benchmarks that take ``--llm URL`` ask each endpoint the user named for its model list first
(``GET /v1/models``, which OpenAI, vLLM, llama.cpp, Ollama and LM Studio serve) and stop with
one line if it cannot answer.

What stops a run (:class:`EndpointUnusable`, exit 2): no connection or no answer within the
wait (a server still starting is retried until then), HTTP 5xx after the wait, and HTTP 401
or 403 (the key). What only warns: HTTP 404 or a body that is not a model list (some
gateways serve chat only; a base URL without ``/v1`` is the usual mistake), and a model name
that the list lacks (llama.cpp serves any name; vLLM refuses one it does not serve).

The robot processes never check: a robot on a fleet keeps driving on its fallback until its
server answers again, and says so in its log.
"""

from __future__ import annotations

import asyncio
import os
import time
from urllib.parse import urlsplit

import msgspec

from samalm.config import Config, LLMConfig
from samalm.deadline import Deadline
from samalm.errors import ConfigError, LLMError, LLMHTTPError
from samalm.llm.proxy_env import proxy_for
from samalm.redact import redact_url

__all__ = ["EndpointUnusable", "check_endpoints", "check_endpoints_async", "endpoints_of",
           "verdict"]

_RETRY_S = 0.5


class EndpointUnusable(ConfigError):
    """An endpoint the run needs cannot serve it (one line, exit 2)."""


class Endpoint(msgspec.Struct, frozen=True):
    """One distinct endpoint and the robots that call it."""

    base_url: str
    llm: LLMConfig
    robots: tuple[int, ...]


def endpoints_of(cfg: Config, base_urls: list[str] | None = None) -> list[Endpoint]:
    """The endpoints the robots of ``cfg`` call, each once.

    ``base_urls`` replace ``llm.base_url`` for the robots without an endpoint of their own
    (``samalm eval --llm URL1,URL2`` spreads its episodes over them; ``[]``: servers the
    command started and waited for itself); ``robot_llm.N`` endpoints are checked as they
    are.

    >>> from samalm.config import load_config
    >>> cfg = load_config(None, None, ["llm.base_url=\\"http://a:1/v1\\"", "sim.robots=3",
    ...                                "robot_llm.2.base_url=\\"http://b:2/v1\\""])
    >>> [(e.base_url, e.robots) for e in endpoints_of(cfg)]
    [('http://a:1/v1', (0, 1)), ('http://b:2/v1', (2,))]
    >>> [(e.base_url, e.robots) for e in endpoints_of(cfg, ["http://c:3", "http://d:4"])]
    [('http://c:3', (0, 1)), ('http://d:4', (0, 1)), ('http://b:2/v1', (2,))]
    >>> [e.base_url for e in endpoints_of(cfg, [])]
    ['http://b:2/v1']
    """
    groups: dict[tuple[str, str, str], list[int]] = {}
    llms: dict[tuple[str, str, str], LLMConfig] = {}
    for rid in range(cfg.sim.robots):
        own = rid in cfg.robot_llm
        llm = cfg.llm_for(rid)
        urls = [llm.base_url] if own or base_urls is None else list(base_urls)
        for url in urls:
            if not url:
                continue
            key = (url, llm.model, llm.api_key_env)
            groups.setdefault(key, []).append(rid)
            llms.setdefault(key, msgspec.structs.replace(llm, base_url=url))
    return [Endpoint(base_url=k[0], llm=llms[k], robots=tuple(v)) for k, v in groups.items()]


def verdict(endpoint: Endpoint, outcome: list[str] | LLMError) -> tuple[str | None, str | None]:
    """(the error that stops the run, a warning) for one endpoint's final answer.

    ``outcome`` is the model list, or the error of the last try.

    >>> from samalm.config import LLMConfig
    >>> from samalm.errors import LLMConnectError
    >>> e = Endpoint(base_url="http://h:8/v1", llm=LLMConfig(model="m"), robots=(0, 1))
    >>> verdict(e, ["m", "n"])
    (None, None)
    >>> verdict(e, ["n"])[1]
    "http://h:8/v1 (robots 0-1) lists no model 'm' (it lists n): its calls may be refused"
    >>> verdict(e, LLMConnectError("cannot connect: ConnectError"))[0]
    'LLM endpoint http://h:8/v1 (robots 0-1): cannot connect: ConnectError'
    """
    where = f"{redact_url(endpoint.base_url)} ({_robots(endpoint.robots)})"
    if isinstance(outcome, list):
        if outcome and endpoint.llm.model not in outcome:
            listed = ", ".join(outcome[:5]) + (", ..." if len(outcome) > 5 else "")
            return None, (f"{where} lists no model {endpoint.llm.model!r} (it lists {listed}): "
                          "its calls may be refused")
        return None, None
    status = getattr(outcome, "status", None) if isinstance(outcome, LLMHTTPError) else None
    if status in (401, 403):
        env = endpoint.llm.api_key_env
        return (f"LLM endpoint {where} refused the key ({outcome}); the key is read from "
                f"${env} (llm.api_key_env)" if env else
                f"LLM endpoint {where} refused the call ({outcome}); llm.api_key_env names "
                "the variable that holds its key"), None
    if status == 407:
        return (f"LLM endpoint {where}: the proxy wants credentials it was not given ("
                f"{outcome}); they go in the proxy variable's URL, "
                "http://user:password@host:port"), None
    if (status is not None and status < 500) or outcome.kind == "parse":
        from samalm.llm.wire import endpoint_url

        path = urlsplit(endpoint_url(redact_url(endpoint.base_url), "models")).path
        return None, (f"{where} has no model list at GET {path} ({outcome}); not checked "
                      "(an OpenAI-compatible base URL usually ends in /v1)")
    return f"LLM endpoint {where}: {outcome}", None


def check_endpoints(endpoints: list[Endpoint], wait_s: float = 10.0, *,
                    skip_flag: str | None = "--no-llm-check") -> list[str]:
    """Ask every endpoint for its models, all at once, each for up to ``wait_s``.

    Returns the warnings; raises :class:`EndpointUnusable` naming the first endpoint that
    cannot serve the run (and ``skip_flag``, the caller's way past the check, if it has one).
    """
    if not endpoints:
        return []
    return asyncio.run(check_endpoints_async(endpoints, wait_s, skip_flag=skip_flag))


async def check_endpoints_async(endpoints: list[Endpoint], wait_s: float = 10.0, *,
                                skip_flag: str | None = "--no-llm-check") -> list[str]:
    """:func:`check_endpoints` for a caller already in an event loop."""
    outcomes = await asyncio.gather(*(_ask(e, wait_s) for e in endpoints))
    warnings = []
    for endpoint, outcome in zip(endpoints, outcomes, strict=True):
        error, warning = verdict(endpoint, outcome)
        if error is not None:
            skip = f", or pass {skip_flag} to start anyway" if skip_flag else ""
            proxy = proxy_for(endpoint.base_url, os.environ)
            host = urlsplit(endpoint.base_url).hostname
            via = (f"; it was asked through {proxy.describe()}, which NO_PROXY={host} "
                   "bypasses" if proxy is not None else "")
            raise EndpointUnusable(f"{error}{via} (start it, or fix --llm or "
                                   f"llm.base_url{skip})")
        if warning is not None:
            warnings.append(warning)
    return warnings


async def _ask(endpoint: Endpoint, wait_s: float) -> list[str] | LLMError:
    from samalm.llm.client import LLMClient

    client = LLMClient(endpoint.llm, name="endpoint-check")
    until = time.monotonic() + wait_s
    try:
        while True:
            try:
                return await client.list_models(Deadline.after(max(0.05, until
                                                                   - time.monotonic())))
            except LLMError as exc:
                status = getattr(exc, "status", None)
                retry = (status is None and exc.kind != "parse") or (status or 0) >= 500
                if not retry or time.monotonic() + _RETRY_S >= until:
                    return exc
            await asyncio.sleep(_RETRY_S)
    finally:
        await client.aclose()


def _robots(ids: tuple[int, ...]) -> str:
    """Robot ids as a reader says them.

    >>> _robots((0, 1, 2)), _robots((3,)), _robots((0, 2))
    ('robots 0-2', 'robot 3', 'robots 0, 2')
    """
    if len(ids) == 1:
        return f"robot {ids[0]}"
    if list(ids) == list(range(ids[0], ids[-1] + 1)):
        return f"robots {ids[0]}-{ids[-1]}"
    return "robots " + ", ".join(map(str, ids))
