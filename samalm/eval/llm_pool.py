"""Spread an eval's episodes over several LLM endpoints.

An eval with ``--parallel K`` runs K episodes (or batches) at once. With one endpoint their
robots' calls queue at it; with several (``--llm URL1,URL2``, or ``--llm embedded
--llm-servers S``) each episode takes the endpoint with the fewest episodes on it when it
starts, and keeps it to its end, so every robot of an episode talks to the same server (its
prompt prefix stays cached there). The episodes of one eval run as tasks of one event loop,
so the counts need no lock.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from samalm.errors import ConfigError

__all__ = ["LLMPool", "embedded_layout", "parse_llm_urls"]


class LLMPool:
    """The endpoints of an eval and how many episodes each one serves now."""

    def __init__(self, urls: list[str]) -> None:
        self.urls = list(urls)
        self.busy = [0] * len(self.urls)

    @contextlib.contextmanager
    def lease(self) -> Iterator[str | None]:
        """The least busy endpoint (the first of equals) for one episode; None without any.

        >>> pool = LLMPool(["http://a", "http://b"])
        >>> with pool.lease() as first, pool.lease() as second, pool.lease() as third:
        ...     (first, second, third, pool.busy)
        ('http://a', 'http://b', 'http://a', [2, 1])
        >>> pool.busy
        [0, 0]
        """
        if not self.urls:
            yield None
            return
        i = min(range(len(self.urls)), key=self.busy.__getitem__)
        self.busy[i] += 1
        try:
            yield self.urls[i]
        finally:
            self.busy[i] -= 1


def parse_llm_urls(text: str) -> list[str]:
    """``--llm URL[,URL...]``: the endpoints, each http(s)://, without trailing slashes.

    >>> parse_llm_urls("http://a:8000/v1, https://b/v1/")
    ['http://a:8000/v1', 'https://b/v1']
    >>> try:
    ...     parse_llm_urls("http://a,ftp://b")
    ... except ConfigError as exc:
    ...     print(exc)
    --llm: expected 'embedded' or http(s):// URLs separated by commas, got 'ftp://b'
    """
    urls = [u.strip().rstrip("/") for u in text.split(",")]
    for u in urls:
        scheme, _, rest = u.partition("://")
        if scheme not in ("http", "https") or not rest:
            raise ConfigError("--llm: expected 'embedded' or http(s):// URLs separated by "
                              f"commas, got {u!r}")
    if len(set(urls)) != len(urls):
        raise ConfigError(f"--llm: an endpoint is given twice in {text!r}")
    return urls


def embedded_layout(servers: int | None, parallel: int, cpus: int) -> tuple[int, int]:
    """(servers, threads per server) for the embedded model.

    By default one server per episode in flight, up to one per core, and the cores shared
    between them: a 135M model's matrix products are too small to keep several threads
    busy, so on 2 cores two 1-thread servers serve more decisions per second than one
    2-thread server (``bench/llm_servers.py``). Threads stay at most 4 per server, as
    ``samalm llm serve``'s default.

    >>> embedded_layout(None, 1, 2), embedded_layout(None, 2, 2), embedded_layout(None, 4, 2)
    ((1, 2), (2, 1), (2, 1))
    >>> embedded_layout(None, 2, 16), embedded_layout(3, 1, 2)
    ((2, 4), (3, 1))
    """
    cpus = max(1, cpus)
    n = servers if servers is not None else max(1, min(parallel, cpus))
    return n, max(1, min(4, cpus // n))
