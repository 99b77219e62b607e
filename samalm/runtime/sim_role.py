"""``samalm sim``: the simulator process (its node and protocol are
:mod:`samalm.runtime.sim_node`).

Flags (and environment): ``--seed`` (0), ``--record PATH`` (default
``./episode_<seed>.msgpack``), ``--wait-robots-s`` (60: how long to wait for every robot's
liveliness token before step 0), ``--failed-after-s`` (1.0), ``--run`` (``SAMALM_RUN``),
``--connect`` (``SAMALM_CONNECT``), ``--listen`` (``SAMALM_LISTEN``), ``--mode``
(``SAMALM_ZENOH_MODE``), ``--preset/--config/--set`` and ``--config-json PATH``. Exit status
0 when the episode completed, 1 when it crashed or was aborted (the record then says so).
"""

from __future__ import annotations

import argparse
import asyncio
import os
from pathlib import Path

from samalm.errors import ConfigError
from samalm.runtime.sim_batch import run_batch_process

__all__ = ["configure_parser", "parse_seeds", "run"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from samalm.cliutil import add_config_args
    from samalm.runtime.common_args import add_zenoh_args

    add_config_args(parser)
    add_zenoh_args(parser)
    parser.add_argument("--seed", type=int, default=0, help="test case (default 0)")
    parser.add_argument("--record", default=None, help="record path (default "
                        "./episode_<seed>.msgpack)")
    parser.add_argument("--seeds", default=None, help="a batch, e.g. 0-49 or 0,3,7: one "
                        "episode after another with the same robot processes")
    parser.add_argument("--record-dir", default=".", help="where a batch writes "
                        "episode_<seed>.msgpack (default .)")
    parser.add_argument("--wait-robots-s", type=float, default=60.0,
                        help="bounded wait for every robot before step 0 (default 60)")
    parser.add_argument("--failed-after-s", type=float, default=1.0,
                        help="a robot whose liveliness token is gone this long is failed")
    parser.add_argument("--config-json", default=None, help="full configuration as JSON")


def run(args: argparse.Namespace) -> int:
    from samalm.runtime.common_args import apply_zenoh_args, run_namespace
    from samalm.runtime.robot_role import load_role_config

    cfg = apply_zenoh_args(load_role_config(args), args)
    if args.failed_after_s < 0 or args.wait_robots_s < 0:
        raise ConfigError("--failed-after-s and --wait-robots-s must be >= 0")
    if args.seeds is not None:
        seeds = parse_seeds(args.seeds)
        paths = [Path(args.record_dir) / f"episode_{s}.msgpack" for s in seeds]
    else:
        seeds, paths = [args.seed], [Path(args.record or f"episode_{args.seed}.msgpack")]
    for folder in {p.parent for p in paths}:
        # Fail now, not after a whole episode: the record is what the run is for.
        flag = "--record-dir" if args.seeds is not None else "--record"
        if not folder.is_dir():
            raise ConfigError(f"{flag}: folder {folder} does not exist")
        if not os.access(folder, os.W_OK):
            raise ConfigError(f"{flag}: folder {folder} is not writable")
    return asyncio.run(run_batch_process(cfg, run_namespace(args), seeds, paths,
                                         args.wait_robots_s, args.failed_after_s))


def parse_seeds(text: str) -> list[int]:
    """``"0-3,7"`` -> ``[0, 1, 2, 3, 7]``; duplicates and bad items are a ConfigError.

    >>> parse_seeds("0-3,7")
    [0, 1, 2, 3, 7]
    """
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ConfigError(f"--seeds: {part!r} is not N or N-M")
        out.extend(range(int(lo), int(hi) + 1) if sep else [int(lo)])
    if not out or len(set(out)) != len(out):
        raise ConfigError(f"--seeds: {text!r} is empty or names a seed twice")
    return out
