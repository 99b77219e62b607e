#!/usr/bin/env python3
"""Container health probes (standard library only): ``tcp HOST:PORT`` or ``http URL``.

Exit 0 when healthy, 1 with one line otherwise, within ``--timeout`` seconds. ``http`` sends
``Authorization: Bearer $SAMALM_LLM_API_KEY`` when that variable is set (external endpoints)
and counts any answer below 500 as alive (401 means the server is up but the key is wrong:
the robots will report that, the probe only gates start-up ordering).

    samalm-healthcheck tcp 127.0.0.1:7447
    samalm-healthcheck http http://127.0.0.1:8080/v1/models
    samalm-healthcheck llm   # the local server, or $SAMALM_LLM_URL when SAMALM_LLM_SERVER=none
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import socket
import sys
import urllib.error
import urllib.parse
import urllib.request


def tcp(target: str, timeout: float) -> str | None:
    host, _, port = target.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return None
    except (OSError, ValueError) as exc:
        return f"tcp {target}: {exc}"


def http(url: str, timeout: float) -> str | None:
    headers = {}
    key = os.environ.get(os.environ.get("SAMALM_LLM_API_KEY_ENV", "SAMALM_LLM_API_KEY"), "")
    if key:
        headers["Authorization"] = f"Bearer {key}"
    # A proxy from the environment, as the LLM client takes it (samalm/llm/proxy_env.py), but
    # never for a local host: the container's own server is on loopback, and a compose service
    # name has one label; a proxy elsewhere reaches neither.
    opener = (urllib.request.build_opener(urllib.request.ProxyHandler({})) if _local(url)
              else urllib.request.build_opener())
    try:
        with opener.open(urllib.request.Request(url, headers=headers), timeout=timeout):
            return None
    except urllib.error.HTTPError as exc:
        return None if exc.code < 500 else f"http {url}: status {exc.code}"
    except (OSError, ValueError) as exc:
        return f"http {url}: {exc}"


def _local(url: str) -> bool:
    # samalm.llm.proxy_env's rule, written again because this probe runs on the standard
    # library alone; tests/deploy/test_deploy_files.py holds the two to the same answers.
    host = (urllib.parse.urlsplit(url).hostname or "").lower().rstrip(".")
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return "." not in host


def models_url(base_url: str) -> str:
    """The model list of a base URL, by the LLM client's rule (samalm.llm.client.endpoint_url):
    the route after the URL's path, and ``/v1`` first where it has none."""
    parts = urllib.parse.urlsplit(base_url)
    path = parts.path.rstrip("/") or "/v1"
    return urllib.parse.urlunsplit((parts.scheme, parts.netloc, f"{path}/models", parts.query, ""))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=["tcp", "http", "llm"])
    p.add_argument("target", nargs="?", default=None)
    p.add_argument("--timeout", type=float, default=3.0)
    args = p.parse_args(argv)
    if args.kind == "llm":
        # The local server, unless the service only gates an external endpoint.
        external = os.environ.get("SAMALM_LLM_SERVER") == "none"
        port = os.environ.get("SAMALM_LLM_PORT", "8080")
        base = (os.environ.get("SAMALM_LLM_URL") if external else None) or \
            f"http://127.0.0.1:{port}/v1"
        err = http(models_url(base), args.timeout)
    elif args.target is None:
        p.error(f"{args.kind} needs a target")
    else:
        err = (tcp if args.kind == "tcp" else http)(args.target, args.timeout)
    if err:
        print(err, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
