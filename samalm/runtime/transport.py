"""The only module that imports zenoh: session configuration, pub/sub, liveliness, asyncio bridge.

Zenoh has no asyncio API. Its callbacks run on zenoh's own threads; :class:`Transport` copies
each sample's key and bytes there (``payload.to_bytes()``: msgspec cannot read ``ZBytes``) and
hands them to the event loop with ``call_soon_threadsafe``, batched so that at most one wake-up
is in flight (DESIGN.md: ~40k msg/s against ~10k with one call per sample). Handlers then run on
the loop thread, one after another, never on a zenoh thread; an exception in a handler is
counted (``errors``) and logged, never lost silently inside zenoh.

Sessions (DESIGN.md, "Known facts"):

* multicast scouting is off and ``scouting.delay`` is 0 (else opening takes 500 ms);
* endpoints are always explicit (the defaults listen on every interface);
* a client sets ``connect.timeout_ms`` so that it waits for a router that is not up yet;
* a peer behind a router gets its own listen endpoint (``tcp/127.0.0.1:0``), or peers deliver
  nothing to each other;
* :meth:`Transport.close` must run (``finally``/``async with``): an open session hangs
  interpreter exit.

Environment variables (read by :func:`zenoh_settings`, overridden by command-line flags):
``SAMALM_CONNECT`` (comma-separated endpoints), ``SAMALM_LISTEN`` (comma-separated),
``SAMALM_ZENOH_MODE`` (client|peer|router), and the password named by ``zenoh.password_env``
(default ``SAMALM_ZENOH_PASSWORD``). ``ZENOH_RUNTIME`` is zenoh's own (a value it
cannot parse is one :class:`ConfigError` line, not a Rust panic).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import threading
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import msgspec
import zenoh

from samalm.config import ZenohConfig
from samalm.errors import ConfigError, TransportError
from samalm.logs import get_logger

__all__ = ["Transport", "build_zenoh_config", "router_config_from_file", "zenoh_settings"]

log = get_logger("samalm.transport")

Handler = Callable[[str, bytes], None]
LivenessHandler = Callable[[str, bool], None]


def _split_env(name: str) -> list[str] | None:
    raw = os.environ.get(name, "").strip()
    return [p.strip() for p in raw.split(",") if p.strip()] if raw else None


def zenoh_settings(
    zcfg: ZenohConfig,
    *,
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
) -> ZenohConfig:
    """Merge config < environment < flags into one :class:`ZenohConfig` (flags win)."""
    mode = mode or os.environ.get("SAMALM_ZENOH_MODE") or zcfg.mode
    if mode not in ("client", "peer", "router"):
        raise ConfigError(f"zenoh.mode: {mode!r} must be client, peer or router")
    connect = connect or _split_env("SAMALM_CONNECT") or list(zcfg.connect)
    listen = listen or _split_env("SAMALM_LISTEN") or list(zcfg.listen)
    for ep in [*connect, *listen]:
        if "/" not in ep:
            raise ConfigError(f"--connect/--listen: endpoint {ep!r} must look like tcp/HOST:PORT")
    return msgspec.structs.replace(zcfg, mode=mode, connect=connect, listen=listen)


# Zenoh's thread layout is its ZENOH_RUNTIME variable (RON), left to the user on purpose:
# handing RX and accept work to the app runtime, "(rx: (handover: app), acc: (handover: app))",
# cut step time and CPU by ~10 % at 3-5 robots on 2 cores, but while one robot's link was down
# the other robots' commands went missing (tests/faults/test_partition.py, past-lease: 2 of 2
# runs failed with it, 2 of 2 passed without). A dead link must cost time, never commands.
ZENOH_RUNTIME_ENV = "ZENOH_RUNTIME"


def _zenoh_open(conf: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except BaseException as exc:  # a Rust panic (pyo3's PanicException is a BaseException)
        if type(exc).__name__ != "PanicException":
            raise
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"zenoh refused to start (is ${ZENOH_RUNTIME_ENV}="
                          f"{os.environ.get(ZENOH_RUNTIME_ENV)!r} valid RON?): {first[:200]}"
                          ) from None


def router_config_from_file(path: str, *, listen: list[str], connect: list[str]
                            ) -> tuple[zenoh.Config, list[str]]:
    """A router's whole JSON5 configuration (TLS, users, access control) as zenoh reads it;
    ``listen``/``connect``, when given, replace the file's endpoints. Returns the config and
    the endpoints it listens on; a file zenoh cannot read, or one not in router mode, is a
    one-line :class:`ConfigError`."""
    try:
        conf = zenoh.Config.from_file(path)
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        mode = json.loads(conf.get_json("mode"))
        endpoints = json.loads(conf.get_json("listen/endpoints"))
    except (zenoh.ZError, OSError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        first = re.sub(r" at \S+\.rs:\d+\.?$", "", first)  # zenoh's Rust source location
        raise ConfigError(f"--zenoh-config {path}: {first[:300]}") from None
    if mode != "router":
        raise ConfigError(f"--zenoh-config {path}: mode is {mode!r}, not 'router'")
    if isinstance(endpoints, dict):  # mode-dependent form: {router: [...], peer: [...]}
        endpoints = endpoints.get("router", [])
    return conf, [str(e) for e in endpoints]


def build_zenoh_config(zcfg: ZenohConfig) -> zenoh.Config:
    """A ``zenoh.Config`` with explicit endpoints, no multicast, no scouting delay."""
    conf = zenoh.Config()

    def put(key: str, value: Any) -> None:
        conf.insert_json5(key, json.dumps(value))

    listen = list(zcfg.listen)
    if zcfg.mode == "peer" and not listen:
        listen = ["tcp/127.0.0.1:0"]
    if zcfg.mode == "router" and not listen:
        listen = ["tcp/127.0.0.1:7447"]
    put("mode", zcfg.mode)
    put("connect/endpoints", list(zcfg.connect) if zcfg.mode != "router" or zcfg.connect else [])
    put("listen/endpoints", listen)
    put("scouting/multicast/enabled", False)
    put("scouting/delay", 0)
    # No shared memory: every session maps a 16 MiB /dev/shm pool that outlives a killed
    # process, and a router keeps an fd to each client's segment after the client has gone
    # (measured: +4 fds and segments per episode, for ever). Messages here are small.
    put("transport/shared_memory/enabled", False)
    # Zenoh drops a message when a link's queue (2 batches per priority) stays full for 1 ms.
    # With many robot processes on few cores a reader is often off-CPU for longer, and one
    # lost observation, bundle or command costs its step the whole deadline. Larger queues
    # and a 50 ms grace keep the drop policy (a dead link never blocks anyone) but absorb it.
    put("transport/link/tx/queue/size/data", 16)
    put("transport/link/tx/queue/congestion_control/drop/wait_before_drop", 50_000)
    if zcfg.mode == "client":
        # Wait for the router instead of failing at once; keep retrying while running.
        put("connect/timeout_ms", zcfg.connect_timeout_ms)
        put("connect/exit_on_failure", True)
    if zcfg.root_ca:
        put("transport/link/tls/root_ca_certificate", zcfg.root_ca)
    if zcfg.cert and zcfg.key:
        side = "listen" if zcfg.mode == "router" else "connect"
        put(f"transport/link/tls/{side}_certificate", zcfg.cert)
        put(f"transport/link/tls/{side}_private_key", zcfg.key)
        # Both sides: a router then demands client certificates, and a client sends its
        # certificate only with mTLS enabled on its own side too (else an mTLS router refuses).
        put("transport/link/tls/enable_mtls", True)
    if zcfg.user:
        password = os.environ.get(zcfg.password_env, "")
        if not password:
            raise ConfigError(f"zenoh.user is set but ${zcfg.password_env} is empty")
        put("transport/auth/usrpwd/user", zcfg.user)
        put("transport/auth/usrpwd/password", password)
    return conf


class Transport:
    """One Zenoh session bridged into one asyncio loop.

    Open it on the loop thread (``await Transport.open(...)``); use it from the loop only.
    """

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop,
                 mode: str = "client") -> None:
        self._session = session
        self._mode = mode
        self._loop = loop
        self._pending: deque[tuple[Callable[..., None], tuple[Any, ...]]] = deque()
        self._lock = threading.Lock()
        self._wake_scheduled = False
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self._closed = False
        self.errors: Counter[str] = Counter()
        self.sent = 0
        self.received = 0

    @classmethod
    async def open(cls, zcfg: ZenohConfig) -> Transport:
        """Open a session (in a worker thread: opening blocks while it connects)."""
        conf = build_zenoh_config(zcfg)
        try:
            session = await asyncio.to_thread(_zenoh_open, conf)
        except zenoh.ZError as exc:
            raise TransportError(f"cannot open zenoh session ({zcfg.mode} -> "
                                 f"{','.join(zcfg.connect) or '-'}): {exc}") from None
        return cls(session, asyncio.get_running_loop(), zcfg.mode)

    @staticmethod
    def open_blocking(zcfg: ZenohConfig | zenoh.Config) -> zenoh.Session:
        """A bare session for processes without a loop (the router); ``zcfg`` is ours, or a
        whole zenoh configuration (:func:`router_config_from_file`)."""
        conf = build_zenoh_config(zcfg) if isinstance(zcfg, ZenohConfig) else zcfg
        try:
            return _zenoh_open(conf)
        except zenoh.ZError as exc:
            raise TransportError(f"cannot open zenoh session: {exc}") from None

    # --- the bridge ---------------------------------------------------------------------------

    def _enqueue(self, fn: Callable[..., None], args: tuple[Any, ...]) -> None:
        # Runs on a zenoh thread: append, and schedule one drain if none is pending.
        with self._lock:
            self._pending.append((fn, args))
            if self._wake_scheduled:
                return
            self._wake_scheduled = True
        with contextlib.suppress(RuntimeError):  # the loop closed while shutting down
            self._loop.call_soon_threadsafe(self._drain)

    def _drain(self) -> None:
        with self._lock:
            batch = list(self._pending)
            self._pending.clear()
            self._wake_scheduled = False
        for fn, args in batch:
            try:
                fn(*args)
            except Exception as exc:  # a handler bug must not kill the bridge
                self.errors[type(exc).__name__] += 1
                log.error("handler_failed", error=repr(exc))

    # --- pub/sub ------------------------------------------------------------------------------

    def subscribe(self, key_expr: str, handler: Handler, *, remote_only: bool = False) -> None:
        """Call ``handler(key, payload_bytes)`` on the loop for every sample on ``key_expr``
        (``remote_only``: but not for this session's own puts, which zenoh delivers too)."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                item = (str(sample.key_expr), sample.payload.to_bytes())
            except Exception as exc:
                self.errors["sample"] += 1
                log.error("sample_unreadable", error=repr(exc))
                return
            self.received += 1
            self._enqueue(handler, item)

        origin = zenoh.Locality.REMOTE if remote_only else None
        sub = self._session.declare_subscriber(key_expr, zenoh.handlers.Callback(on_sample),
                                               allowed_origin=origin)
        self._declared.append(sub)

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key`` (publishers are declared once per key and reused)."""
        if self._closed:
            return
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._session.declare_publisher(key)
            self._publishers[key] = pub
        try:
            pub.put(payload)
            self.sent += 1
        except zenoh.ZError as exc:
            self.errors["publish"] += 1
            log.warning("publish_failed", key=key, error=str(exc))

    def connected(self) -> bool:
        """Whether this session reaches a router now (always True for a router or a peer)."""
        if self._closed:
            return False
        try:
            info = self._session.info
            return bool(info.routers_zid()) or bool(info.peers_zid()) or self._mode != "client"
        except Exception:
            return False

    # --- liveliness ---------------------------------------------------------------------------

    def declare_token(self, key: str) -> None:
        """Announce this process on ``key`` until the session closes (or the process dies)."""
        self._declared.append(self._session.liveliness().declare_token(key))

    def watch_liveliness(self, key_expr: str, handler: LivenessHandler) -> None:
        """``handler(key, alive)`` for every token on ``key_expr``, current ones included."""

        def on_sample(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self._enqueue(handler, (str(sample.key_expr), alive))

        sub = self._session.liveliness().declare_subscriber(
            key_expr, zenoh.handlers.Callback(on_sample), history=True
        )
        self._declared.append(sub)

    # --- lifetime -----------------------------------------------------------------------------

    async def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        await asyncio.to_thread(self._close_blocking)

    def _close_blocking(self) -> None:
        for obj in [*self._publishers.values(), *reversed(self._declared)]:
            with contextlib.suppress(Exception):  # already gone with its session
                obj.undeclare()
        self._publishers.clear()
        self._declared.clear()
        try:
            self._session.close()
        except Exception as exc:
            log.warning("close_failed", error=repr(exc))

    async def __aenter__(self) -> Transport:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
