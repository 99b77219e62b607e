#!/usr/bin/env python3
"""Run a Zenoh router from a JSON5 configuration file (TLS, authentication, access control).

The same as ``samalm router --zenoh-config CONFIG.json5`` (kept as the image's
``samalm-zenoh-router`` and for the deployment docs): it prints one line when listening and
exits 0 on SIGTERM or SIGINT after closing the session; a bad file, a file not in router mode
or an endpoint in use gives one line and exit 2.

Usage: python deploy/zenoh/run_router.py CONFIG.json5 [--listen EP ...] [--connect EP ...]
(``--listen``/``--connect`` replace the file's endpoints, e.g. to pick the port in tests.)
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", help="zenoh JSON5 configuration file")
    p.add_argument("--listen", action="append", default=[], help="replace listen endpoints")
    p.add_argument("--connect", action="append", default=[], help="replace connect endpoints")
    args = p.parse_args(argv)

    from samalm.cli import main as samalm_main

    forwarded = ["router", "--zenoh-config", args.config]
    for ep in args.listen:
        forwarded += ["--listen", ep]
    for ep in args.connect:
        forwarded += ["--connect", ep]
    return samalm_main(forwarded)


if __name__ == "__main__":
    sys.exit(main())
