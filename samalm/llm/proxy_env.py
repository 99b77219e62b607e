"""The proxy an LLM endpoint is reached through: the environment's, as curl and the OpenAI SDK
read it (``https_proxy`` / ``http_proxy`` by the URL's scheme, then ``all_proxy``; lower case
before upper case; ``no_proxy`` lists the hosts reached directly).

The LLM client builds its own transport (it calls the transport directly; see
``LLMClient._send_chat``), and httpx reads the proxy variables only for a transport it builds
itself, so a lab that reaches its LLM only through a proxy could not use it. Here the client
looks the proxy up itself and hands it to its transport, both HTTP stacks alike.

One rule beyond curl's: a local endpoint is never proxied, that is a loopback one
(``localhost``, ``127.0.0.0/8``, ``::1``) or a host name of one label (``llm``, ``gpu-box``;
what Windows calls ``<local>``).

- A proxy on another host would reach its own loopback, never the user's. The embedded server
  and ``samalm llm serve`` are on loopback, so a ``HTTP_PROXY`` set for pip must not break
  the default run.
- A one-label name is resolved on this host's network: a compose service (``http://llm:8080``,
  where Docker may inject its proxy settings into every container) or a robot fleet's
  ``/etc/hosts``. A lab's proxy is there for the internet; its full name (``gpu-box.lab.org``)
  still goes through it.
"""

from __future__ import annotations

import ipaddress
import urllib.request
from collections.abc import Mapping
from urllib.parse import urlsplit

import msgspec

from samalm.errors import ConfigError
from samalm.redact import redact_url

__all__ = ["EnvProxy", "proxy_for"]

_SCHEMES = ("http", "https")  # what both stacks speak to a proxy (no SOCKS: httpx needs socksio)


class EnvProxy(msgspec.Struct, frozen=True):
    """A proxy taken from the environment: its URL and the variable that named it."""

    url: str
    variable: str

    def describe(self) -> str:
        """For a log or an error line: no password.

        >>> EnvProxy("http://bob:pw@proxy:3128", "HTTPS_PROXY").describe()
        'the proxy http://proxy:3128 from $HTTPS_PROXY'
        """
        return f"the proxy {redact_url(self.url)} from ${self.variable}"


def proxy_for(url: str, env: Mapping[str, str]) -> EnvProxy | None:
    """The proxy that ``env`` names for ``url``, or None to connect directly (pure).

    >>> env = {"HTTPS_PROXY": "http://proxy:3128", "NO_PROXY": "internal.example,.lab"}
    >>> proxy_for("https://api.openai.com/v1", env)
    EnvProxy(url='http://proxy:3128', variable='HTTPS_PROXY')
    >>> proxy_for("http://api.openai.com/v1", env) is None  # no http_proxy, no all_proxy
    True
    >>> proxy_for("https://gpu.lab:8000/v1", env) is None  # a no_proxy suffix
    True
    >>> proxy_for("http://127.0.0.1:8080/v1", {"http_proxy": "proxy:3128"}) is None
    True
    >>> proxy_for("http://llm:8080/v1", {"http_proxy": "proxy:3128"}) is None  # a compose service
    True
    >>> proxy_for("http://gpu.lab.org:8000/v1", {"http_proxy": "proxy:3128"}).url  # as curl's
    'http://proxy:3128'
    >>> try:
    ...     proxy_for("http://gpu.lab.org:8000/v1", {"ALL_PROXY": "socks5://proxy:1080"})
    ... except ConfigError as exc:
    ...     line = str(exc)
    >>> for part in line.split(" ("):
    ...     print(part)
    $ALL_PROXY: the LLM client speaks to http:// and https:// proxies, not socks5://
    set NO_PROXY=gpu.lab.org to reach gpu.lab.org directly)
    """
    parts = urlsplit(url)
    host = parts.hostname or ""
    if not host or _is_local(host):
        return None
    found = _lookup(env, parts.scheme) or _lookup(env, "all")
    if found is None:
        return None
    variable, value = found
    no_proxy = _lookup(env, "no")
    if no_proxy is not None and no_proxy[1].strip():
        netloc = host if parts.port is None else f"{host}:{parts.port}"
        if urllib.request.proxy_bypass_environment(netloc, {"no": no_proxy[1]}):
            return None
    proxy = value if "://" in value else f"http://{value}"
    scheme = proxy.split("://", 1)[0].lower()
    if scheme not in _SCHEMES or not urlsplit(proxy).hostname:
        shown = f"{scheme}://" if scheme not in _SCHEMES else repr(redact_url(proxy))
        raise ConfigError(
            f"${variable}: the LLM client speaks to http:// and https:// proxies, not {shown} "
            f"(set NO_PROXY={host} to reach {host} directly)")
    return EnvProxy(url=proxy, variable=variable)


def _lookup(env: Mapping[str, str], name: str) -> tuple[str, str] | None:
    for variable in (f"{name}_proxy", f"{name.upper()}_PROXY"):
        value = env.get(variable, "").strip()
        if value:
            return variable, value
    return None


def _is_local(host: str) -> bool:
    """Loopback, or a name of one label.

    >>> [_is_local(h) for h in ("localhost", "a.localhost", "127.0.0.2", "::1", "llm")]
    [True, True, True, True, True]
    >>> [_is_local(h) for h in ("10.0.0.1", "fd00::1", "api.openai.com")]
    [False, False, False]
    """
    host = host.lower().rstrip(".")
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return "." not in host
