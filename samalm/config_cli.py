"""``samalm config``: print the merged configuration as JSON, or report the first error."""

from __future__ import annotations

import argparse
import sys

import msgspec

from samalm.cliutil import add_config_args, config_from_args


def configure_parser(parser: argparse.ArgumentParser) -> None:
    add_config_args(parser)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    sys.stdout.write(msgspec.json.format(msgspec.json.encode(cfg), indent=2).decode() + "\n")
    return 0
