#!/usr/bin/env python3
"""Run a Zenoh router from a JSON5 configuration file (TLS, authentication, access control).

``samalm router`` builds its configuration from flags; a router with access control needs the
whole file, which this script loads as is (no zenohd ships on PyPI; zenoh-python in router mode
is a complete router, see DESIGN.md). It prints one line when listening and exits 0 on SIGTERM
or SIGINT after closing the session; a bad file or an endpoint in use gives one line and exit 2.

Usage: python deploy/zenoh/run_router.py CONFIG.json5 [--listen EP ...] [--connect EP ...]
(``--listen``/``--connect`` replace the file's endpoints, e.g. to pick the port in tests.)
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", help="zenoh JSON5 configuration file")
    p.add_argument("--listen", action="append", default=[], help="replace listen endpoints")
    p.add_argument("--connect", action="append", default=[], help="replace connect endpoints")
    args = p.parse_args(argv)

    import zenoh

    # Zenoh's own log (errors by default, RUST_LOG=info|debug for more) goes to stderr.
    zenoh.init_log_from_env_or("error")
    try:
        conf = zenoh.Config.from_file(args.config)
        if args.listen:
            conf.insert_json5("listen/endpoints", json.dumps(args.listen))
        if args.connect:
            conf.insert_json5("connect/endpoints", json.dumps(args.connect))
        mode = json.loads(conf.get_json("mode"))
    except (zenoh.ZError, OSError, ValueError) as exc:
        print(f"run_router: error: {args.config}: {exc}", file=sys.stderr)
        return 2
    if mode != "router":
        print(f"run_router: error: {args.config}: mode is {mode!r}, not 'router'", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"run_router: error: cannot start router: {exc}", file=sys.stderr)
        return 2
    try:
        endpoints = json.loads(conf.get_json("listen/endpoints"))
        print(f"run_router: listening on {', '.join(endpoints)}", file=sys.stderr, flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
