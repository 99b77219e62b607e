"""``samalm robot --id N``: one robot process (its node and protocol are
:mod:`samalm.runtime.robot_node`).

Flags (and environment): ``--id N`` (``SAMALM_ROBOT_ID``), ``--llm URL`` (``SAMALM_LLM_URL``;
overrides ``llm.base_url``), ``--run`` (``SAMALM_RUN``), ``--connect`` (``SAMALM_CONNECT``),
``--listen`` (``SAMALM_LISTEN``), ``--mode`` (``SAMALM_ZENOH_MODE``), ``--startup-wait-s``,
plus ``--preset/--config/--set`` and ``--config-json PATH`` (a full configuration as JSON, as
written by the launcher).
"""

from __future__ import annotations

import argparse
import asyncio
import os

import msgspec

from samalm.config import Config
from samalm.errors import ConfigError
from samalm.logs import get_logger
from samalm.runtime.agent import LLM_METHODS, LeaderPlanner, RobotAgent
from samalm.runtime.robot_node import RobotNode
from samalm.runtime.transport import Transport

__all__ = ["configure_parser", "load_role_config", "run"]

log = get_logger("samalm.robot")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from samalm.cliutil import add_config_args
    from samalm.runtime.common_args import add_zenoh_args

    add_config_args(parser)
    add_zenoh_args(parser)
    parser.add_argument("--id", type=int, default=None,
                        help="robot id 0..N-1 (env SAMALM_ROBOT_ID)")
    parser.add_argument("--llm", default=None,
                        help="OpenAI-compatible base URL (env SAMALM_LLM_URL)")
    parser.add_argument("--config-json", default=None, help="full configuration as JSON")
    parser.add_argument("--startup-wait-s", type=float, default=120.0,
                        help="exit 1 if no simulator appears within this time")


def load_role_config(args: argparse.Namespace) -> Config:
    """``--config-json`` (the launcher's exact config) or preset/config/--set."""
    from samalm.cliutil import config_from_args
    from samalm.config import config_from_mapping

    if getattr(args, "config_json", None):
        try:
            with open(args.config_json, "rb") as f:
                mapping = msgspec.json.decode(f.read())
        except (OSError, msgspec.DecodeError) as exc:
            raise ConfigError(f"--config-json: cannot read {args.config_json}: {exc}") from None
        return config_from_mapping(mapping)
    return config_from_args(args)


def run(args: argparse.Namespace) -> int:
    from samalm.runtime.common_args import apply_zenoh_args, run_namespace

    cfg = apply_zenoh_args(load_role_config(args), args)
    rid = args.id if args.id is not None else os.environ.get("SAMALM_ROBOT_ID")
    if rid is None:
        raise ConfigError("--id: a robot id is required (or SAMALM_ROBOT_ID)")
    if not str(rid).isdigit():
        raise ConfigError(f"--id: expected a whole number >= 0, got {str(rid)!r}")
    rid = int(rid)
    if not 0 <= rid < cfg.sim.robots:
        raise ConfigError(f"--id: {rid} outside 0..{cfg.sim.robots - 1} (sim.robots)")
    if args.startup_wait_s < 0:
        raise ConfigError(f"--startup-wait-s: must be >= 0, got {args.startup_wait_s:g}")
    url = args.llm or os.environ.get("SAMALM_LLM_URL")
    if url and not url.startswith(("http://", "https://")):
        raise ConfigError(f"--llm: {url!r} must start with http:// or https://")
    if url:
        cfg = msgspec.structs.replace(cfg, llm=msgspec.structs.replace(cfg.llm, base_url=url))
    if cfg.method in LLM_METHODS and not cfg.llm_for(rid).base_url:
        raise ConfigError("--llm: method needs an LLM endpoint (--llm URL, SAMALM_LLM_URL "
                          "or llm.base_url); `samalm up` starts the embedded one")
    return asyncio.run(_main(cfg, rid, run_namespace(args), args.startup_wait_s))


async def _main(cfg: Config, rid: int, run_ns: str, startup_wait_s: float) -> int:
    from samalm.runtime.procs import install_stop_signals

    client = None
    if cfg.method in LLM_METHODS:
        from samalm.llm.client import LLMClient

        client = LLMClient(cfg.llm_for(rid), name=f"robot-{rid}")
    transport = await Transport.open(cfg.zenoh)
    node: RobotNode | None = None
    try:
        node = RobotNode(cfg, rid, run_ns, transport, RobotAgent(cfg, rid, client),
                         LeaderPlanner(cfg, client))
        install_stop_signals(asyncio.get_running_loop(), node.stop)
        node.start()
        code = await node.run_until_done(startup_wait_s)
        emit = log.warning if node.codec.dropped else log.info
        emit("robot_exit", robot=rid, dropped=dict(node.codec.dropped), stats=dict(node.stats))
        return code
    finally:
        if node is not None:
            await node.shutdown()
        await transport.close()
        if client is not None:
            await client.aclose()
