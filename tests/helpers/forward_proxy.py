"""A forward HTTP proxy on 127.0.0.1 for tests: the lab proxy a client must go through.

It takes plain-HTTP requests in absolute form (``POST http://llm.lab.test:8080/v1/... HTTP/1.1``,
what a client sends to a proxy), records the host each asked for and its Proxy-Authorization,
and passes the request on in origin form to **127.0.0.1** at the asked-for port, whatever the
host name: the test can name an endpoint that does not resolve, and no byte leaves loopback.
Responses must carry a Content-Length (the fake LLM server's and llama.cpp's do). With
``require_user`` it answers a request without that user's Proxy-Authorization with HTTP 407,
as a lab proxy does. A CONNECT (an https endpoint) gets that 407, or else a tunnel to
127.0.0.1 at the asked-for port, where :func:`tls_front` can serve the TLS.

It runs on its own event loop in a thread, so synchronous tests (a ``samalm up`` subprocess)
and asynchronous ones use it alike.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import ssl
import subprocess
import threading
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

__all__ = ["ProxyLog", "forward_proxy", "self_signed_cert", "tls_front"]


@dataclass
class ProxyLog:
    """What went through the proxy (read it after the calls; appended from its thread)."""

    requests: list[tuple[str, str, str]] = field(default_factory=list)  # (method, host, path)
    proxy_users: list[str | None] = field(default_factory=list)  # per request; None: no auth
    refused: int = 0  # requests not in absolute form (a client that did not use the proxy)
    connects: list[str] = field(default_factory=list)  # CONNECT targets (host:port)


async def _read_head(reader: asyncio.StreamReader) -> tuple[str, list[tuple[str, str]]] | None:
    try:
        raw = await reader.readuntil(b"\r\n\r\n")
    except (asyncio.IncompleteReadError, ConnectionError):
        return None
    lines = raw.decode("latin-1").split("\r\n")
    headers = []
    for line in lines[1:]:
        if line:
            name, _, value = line.partition(":")
            headers.append((name.strip(), value.strip()))
    return lines[0], headers


def _length(headers: list[tuple[str, str]]) -> int:
    return next((int(v) for k, v in headers if k.lower() == "content-length"), 0)


def _user(headers: list[tuple[str, str]]) -> str | None:
    value = next((v for k, v in headers if k.lower() == "proxy-authorization"), None)
    if value is None or not value.startswith("Basic "):
        return None
    return base64.b64decode(value[6:]).decode().partition(":")[0]


_407 = (b"HTTP/1.1 407 Proxy Authentication Required\r\nProxy-Authenticate: Basic "
        b"realm=\"lab\"\r\nContent-Length: 0\r\n\r\n")


async def _serve(log: ProxyLog, require_user: str | None, reader: asyncio.StreamReader,
                 writer: asyncio.StreamWriter) -> None:
    upstream: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None
    try:
        while (head := await _read_head(reader)) is not None:
            request_line, headers = head
            method, target, version = request_line.split(" ", 2)
            body = await reader.readexactly(_length(headers))
            denied = require_user is not None and _user(headers) != require_user
            if method == "CONNECT":
                log.connects.append(target)
                if denied:
                    writer.write(_407)
                    await writer.drain()
                    return
                up_reader, up_writer = await asyncio.open_connection(
                    "127.0.0.1", int(target.rpartition(":")[2]))
                writer.write(b"HTTP/1.1 200 Connection established\r\n\r\n")
                await writer.drain()
                await _pipe_both(reader, writer, up_reader, up_writer)
                return
            if not target.startswith("http://"):
                log.refused += 1
                writer.write(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
                await writer.drain()
                return
            parts = urlsplit(target)
            log.requests.append((method, parts.netloc, parts.path))
            log.proxy_users.append(_user(headers))
            if denied:
                writer.write(_407)
                await writer.drain()
                continue
            if upstream is None:
                upstream = await asyncio.open_connection("127.0.0.1", parts.port or 80)
            up_reader, up_writer = upstream
            path = parts.path + (f"?{parts.query}" if parts.query else "")
            kept = [(k, v) for k, v in headers
                    if not k.lower().startswith("proxy-") and k.lower() != "connection"]
            out = f"{method} {path} {version}\r\n" + "".join(f"{k}: {v}\r\n" for k, v in kept)
            up_writer.write(out.encode("latin-1") + b"Connection: keep-alive\r\n\r\n" + body)
            await up_writer.drain()
            answer = await _read_head(up_reader)
            if answer is None:
                return
            status_line, answer_headers = answer
            answer_body = await up_reader.readexactly(_length(answer_headers))
            writer.write((status_line + "\r\n" + "".join(
                f"{k}: {v}\r\n" for k, v in answer_headers) + "\r\n").encode("latin-1")
                + answer_body)
            await writer.drain()
    except (ConnectionError, asyncio.IncompleteReadError, ValueError):
        return
    finally:
        if upstream is not None:
            upstream[1].close()
        writer.close()


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while chunk := await reader.read(65536):
            writer.write(chunk)
            await writer.drain()
    except ConnectionError:
        pass
    finally:
        writer.close()


async def _pipe_both(a_reader: asyncio.StreamReader, a_writer: asyncio.StreamWriter,
                     b_reader: asyncio.StreamReader, b_writer: asyncio.StreamWriter) -> None:
    await asyncio.gather(_pipe(a_reader, b_writer), _pipe(b_reader, a_writer))


@contextlib.contextmanager
def _serving(handler: Callable[[asyncio.StreamReader, asyncio.StreamWriter], Awaitable[None]],
             tls: ssl.SSLContext | None = None) -> Iterator[int]:
    """``handler`` on a free loopback port, on an event loop of its own in a thread; yields the
    port. At the end the server closes and its connections are cancelled."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="test-net-helper", daemon=True)
    thread.start()

    async def start() -> asyncio.Server:
        return await asyncio.start_server(handler, "127.0.0.1", 0, ssl=tls)

    async def stop(server: asyncio.Server) -> None:
        server.close()
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    try:
        server = asyncio.run_coroutine_threadsafe(start(), loop).result(timeout=10)
        try:
            yield server.sockets[0].getsockname()[1]
        finally:
            asyncio.run_coroutine_threadsafe(stop(server), loop).result(timeout=10)
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
        loop.close()


@contextlib.contextmanager
def tls_front(backend: str, cert: Path, key: Path) -> Iterator[int]:
    """TLS on a free loopback port, passing the plain bytes on to ``backend`` (a base URL on
    127.0.0.1): the https endpoint behind the proxy's tunnel. Yields the port."""
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.load_cert_chain(cert, key)
    backend_port = urlsplit(backend).port

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", backend_port)
        except OSError:
            writer.close()
            return
        await _pipe_both(reader, writer, up_reader, up_writer)

    with _serving(serve, context) as port:
        yield port


def self_signed_cert(folder: Path, host: str) -> tuple[Path, Path]:
    """A certificate for ``host`` and its key (openssl, as deploy/make-certs.sh uses); the
    certificate is its own CA, for ``SSL_CERT_FILE``."""
    cert, key = folder / f"{host}.crt", folder / f"{host}.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-keyout", str(key), "-out", str(cert), "-subj", f"/CN={host}",
                    "-addext", f"subjectAltName=DNS:{host}"],
                   check=True, capture_output=True, timeout=60)
    return cert, key


@contextlib.contextmanager
def forward_proxy(require_user: str | None = None) -> Iterator[tuple[str, ProxyLog]]:
    """Run the proxy on a free loopback port: yields (``http://127.0.0.1:PORT``, its log)."""
    log = ProxyLog()

    with _serving(lambda r, w: _serve(log, require_user, r, w)) as port:
        yield f"http://127.0.0.1:{port}", log
