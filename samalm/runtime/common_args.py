"""Flags every Zenoh role takes (each also readable from the environment).

=================  ======================  ===============================================
flag               environment             meaning
=================  ======================  ===============================================
``--run NAME``     ``SAMALM_RUN``          run namespace (keys ``samalm/<run>/...``)
``--connect EP``   ``SAMALM_CONNECT``      router endpoint(s), repeatable / comma-separated
``--listen EP``    ``SAMALM_LISTEN``       own listen endpoint(s) (router, peer mode)
``--mode M``       ``SAMALM_ZENOH_MODE``   client (default) | peer | router
=================  ======================  ===============================================

Precedence: flag > environment > ``[zenoh]`` table of the config > default.
"""

from __future__ import annotations

import argparse
import os

from samalm.config import Config
from samalm.runtime.keys import validate_run
from samalm.runtime.transport import zenoh_settings

__all__ = ["add_zenoh_args", "apply_zenoh_args", "run_namespace"]


def add_zenoh_args(parser: argparse.ArgumentParser, *, run: bool = True) -> None:
    if run:
        parser.add_argument("--run", default=None, help="run namespace (env SAMALM_RUN; "
                            "default 'default')")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 "
                        "(repeatable; env SAMALM_CONNECT, comma-separated)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable; env SAMALM_LISTEN)")
    parser.add_argument("--mode", default=None, choices=["client", "peer", "router"],
                        help="Zenoh session mode (env SAMALM_ZENOH_MODE; default client)")


def _split(values: list[str]) -> list[str]:
    return [p.strip() for v in values for p in v.split(",") if p.strip()]


def apply_zenoh_args(cfg: Config, args: argparse.Namespace, *, mode: str | None = None) -> Config:
    """``cfg`` with its ``zenoh`` table merged with environment and flags."""
    import msgspec

    z = zenoh_settings(cfg.zenoh, mode=mode or args.mode, connect=_split(args.connect) or None,
                       listen=_split(args.listen) or None)
    return msgspec.structs.replace(cfg, zenoh=z)


def run_namespace(args: argparse.Namespace) -> str:
    return validate_run(args.run or os.environ.get("SAMALM_RUN") or "default")
