"""``samalm config``: print the merged configuration as JSON, or report the first error."""

from __future__ import annotations

import argparse
import sys

import msgspec

from samalm.cliutil import add_config_args, config_from_args
from samalm.redact import masked_config


def configure_parser(parser: argparse.ArgumentParser) -> None:
    add_config_args(parser)
    parser.add_argument(
        "--show-secrets", action="store_true",
        help="print endpoint URLs whole; by default their passwords and query values are "
             "starred, so that the output is safe to paste into a bug report")


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    data = msgspec.to_builtins(cfg) if args.show_secrets else masked_config(cfg)
    sys.stdout.write(msgspec.json.format(msgspec.json.encode(data), indent=2).decode() + "\n")
    return 0
