"""``samalm router``: a Zenoh router (zenoh-python in router mode; no zenohd ships on PyPI).

Flags: ``--listen EP`` (repeatable; env ``SAMALM_LISTEN``; default ``tcp/127.0.0.1:7447``),
``--connect EP`` to join other routers (multi-host; env ``SAMALM_CONNECT``), plus the config
flags (``[zenoh]`` TLS/user settings). ``--zenoh-config FILE.json5`` runs the router from a
whole zenoh configuration instead (TLS, users and access control, as in ``deploy/zenoh/``);
``--listen``/``--connect`` then replace the file's endpoints. Exits 0 on SIGTERM or SIGINT
after closing the session.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from typing import Any

import msgspec

from samalm.config import ZenohConfig
from samalm.errors import ConfigError
from samalm.runtime.procs import arm_forced_exit
from samalm.runtime.transport import Transport, zenoh_settings

__all__ = ["configure_parser", "run"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from samalm.cliutil import add_config_args

    add_config_args(parser)
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another router to connect to (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE",
                        help="a whole zenoh JSON5 router configuration (TLS, users, access "
                             "control: deploy/zenoh/); --listen/--connect replace its "
                             "endpoints, the [zenoh] config flags do not apply")


def router_settings(args: argparse.Namespace) -> ZenohConfig:
    from samalm.cliutil import config_from_args

    cfg = config_from_args(args)
    listen = _endpoints(args.listen)
    connect = _endpoints(args.connect)
    z = zenoh_settings(cfg.zenoh, mode="router", connect=connect or None, listen=listen or None)
    # A router connects only where told (flag or SAMALM_CONNECT), never to the client default.
    if not connect and not os.environ.get("SAMALM_CONNECT"):
        z = msgspec.structs.replace(z, connect=[])
    if not z.listen:
        z = msgspec.structs.replace(z, listen=["tcp/127.0.0.1:7447"])
    return z


def _endpoints(values: list[str]) -> list[str]:
    return [p for v in values for p in v.split(",") if p]


def run(args: argparse.Namespace) -> int:
    conf: ZenohConfig | Any
    if args.zenoh_config:
        from samalm.runtime.transport import router_config_from_file

        conf, listen = router_config_from_file(args.zenoh_config,
                                               listen=_endpoints(args.listen),
                                               connect=_endpoints(args.connect))
    else:
        conf = router_settings(args)
        listen = list(conf.listen)
    stop = threading.Event()

    def on_signal(*_: object) -> None:
        arm_forced_exit()  # a session close that hangs must not keep the router alive
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        session = Transport.open_blocking(conf)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"cannot start router on {', '.join(listen)}: {exc}") from None
    try:
        print(f"samalm router: listening on {', '.join(listen)}", file=sys.stderr, flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0
