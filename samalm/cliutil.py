"""Flags shared by the commands that take a configuration."""

from __future__ import annotations

import argparse

from samalm.config import Config, load_config

__all__ = ["add_config_args", "config_from_args"]


def add_config_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--preset", default="default", help="fov90_h5_r3, fov360_h5_r3, fov360_h10_r5"
    )
    parser.add_argument("--config", default=None, help="TOML file merged over the preset")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override one key, e.g. --set sim.humans=10 (repeatable)",
    )


def config_from_args(args: argparse.Namespace) -> Config:
    """Raises ConfigError (one line) on any bad value."""
    return load_config(args.preset, args.config, args.set)
