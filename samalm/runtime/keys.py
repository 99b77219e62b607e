"""The key-expression schema of one run namespace (DESIGN.md, "Processes").

Every key of a run lives under ``samalm/<run>/``, so many runs (parallel evaluation episodes,
several teams) share one router without seeing each other::

    samalm/<run>/sim/obs/<robot>        Observation for one robot          sim -> robot
    samalm/<run>/sim/state              full state per step (viewers)      sim -> *
    samalm/<run>/sim/trace/<robot>      the step's DecisionTrace           leader -> sim
    samalm/<run>/robot/<robot>/cmd      final velocity for this step       robot -> sim
    samalm/<run>/robot/<robot>/detail   prompt/answer of an own proposal   robot -> sim
    samalm/<run>/chain/<to>/<from>      chain messages from one robot      robot -> robot
                                        to another
    samalm/<run>/chain/all/<from>       a re-query or decision for every   leader -> robots
                                        robot of the chain, put once
    samalm/<run>/alive/<role>/<id>      liveliness tokens                  (sim, robot)
    samalm/<run>/episode/<n>/result     episode outcome and metrics        sim -> *

>>> k = Keys("demo")
>>> k.cmd(2)
'samalm/demo/robot/2/cmd'
>>> k.robot_from_key(k.cmd(2), k.cmd_prefix, "/cmd")
2
>>> k.detail(4), k.robot_from_key(k.detail(4), k.cmd_prefix, "/detail")
('samalm/demo/robot/4/detail', 4)
>>> k.chain(2, 0), k.chain_sender(k.chain(2, 0), 2), k.chain_sender(k.chain(2, 0), 1)
('samalm/demo/chain/2/0', 0, None)
>>> k.chain_all(3), k.chain_all_sender(k.chain_all(3)), k.chain_all_sender(k.chain(2, 0))
('samalm/demo/chain/all/3', 3, None)

The sending robot's id is the last chunk of every key it publishes on, so a router's access
control can give robot N its own keys only (``deploy/zenoh/secure_config.py``), and a
receiver drops a message whose ``sender`` is not the key's.
"""

from __future__ import annotations

import re

from samalm.errors import ConfigError

__all__ = ["BROADCAST", "ROOT", "Keys", "validate_run"]

ROOT = "samalm"
# The ``dst`` of a hop put once on ``chain/all/<from>`` for every robot of the chain; each
# receiver records the hop with its own id, as if it had been sent a copy of its own.
BROADCAST = -1
_RUN_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def validate_run(run: str) -> str:
    """A run namespace is one key chunk: letters, digits, ``_ . -`` (no ``/ * $ ?``)."""
    if not _RUN_RE.match(run):
        raise ConfigError(f"--run: namespace {run!r} must match [A-Za-z0-9_.-]{{1,64}}")
    return run


class Keys:
    """All keys of one run namespace."""

    def __init__(self, run: str) -> None:
        self.run = validate_run(run)
        self.base = f"{ROOT}/{run}"
        self.obs_prefix = f"{self.base}/sim/obs/"
        self.cmd_prefix = f"{self.base}/robot/"
        self.chain_prefix = f"{self.base}/chain/"
        self.state = f"{self.base}/sim/state"
        self.trace_all = f"{self.base}/sim/trace/*"
        self.cmd_all = f"{self.base}/robot/*/cmd"
        self.detail_all = f"{self.base}/robot/*/detail"  # (cmd_prefix is the robot prefix)
        self.alive_all = f"{self.base}/alive/**"
        self.alive_robots = f"{self.base}/alive/robot/*"
        self.alive_sim = f"{self.base}/alive/sim/*"
        self.results = f"{self.base}/episode/*/result"

    def obs(self, robot: int) -> str:
        return f"{self.obs_prefix}{robot}"

    def cmd(self, robot: int) -> str:
        return f"{self.cmd_prefix}{robot}/cmd"

    def detail(self, robot: int) -> str:
        return f"{self.cmd_prefix}{robot}/detail"

    def chain(self, to: int, sender: int) -> str:
        return f"{self.chain_prefix}{to}/{sender}"

    def chain_in(self, robot: int) -> str:
        """Every chain message addressed to ``robot``, whoever sent it."""
        return f"{self.chain_prefix}{robot}/*"

    def chain_all(self, sender: int) -> str:
        """The key on which ``sender``, leading, puts a re-query or decision once for all."""
        return f"{self.chain_prefix}all/{sender}"

    @property
    def chain_all_in(self) -> str:
        """Every re-query and decision put for all robots, whoever leads."""
        return f"{self.chain_prefix}all/*"

    def chain_all_sender(self, key: str) -> int | None:
        """The sender of a broadcast chain key; None when the key does not fit."""
        return self.robot_from_key(key, f"{self.chain_prefix}all/")

    def chain_sender(self, key: str, to: int) -> int | None:
        """The sender of a chain key addressed to ``to``; None when the key does not fit."""
        return self.robot_from_key(key, f"{self.chain_prefix}{to}/")

    def trace(self, sender: int) -> str:
        return f"{self.base}/sim/trace/{sender}"

    def trace_sender(self, key: str) -> int | None:
        """The sender of a trace key; None when the key does not fit."""
        return self.robot_from_key(key, f"{self.base}/sim/trace/")

    def alive(self, role: str, ident: int | str) -> str:
        return f"{self.base}/alive/{role}/{ident}"

    def result(self, episode: int) -> str:
        return f"{self.base}/episode/{episode}/result"

    @staticmethod
    def robot_from_key(key: str, prefix: str, suffix: str = "") -> int | None:
        """The robot id in ``<prefix><id><suffix>``, or None when the key does not fit."""
        if not key.startswith(prefix) or not key.endswith(suffix):
            return None
        middle = key[len(prefix) : len(key) - len(suffix)]
        return int(middle) if middle.isdigit() and len(middle) < 7 else None

    def alive_from_key(self, key: str) -> tuple[str, str] | None:
        """``(role, id)`` of a liveliness key of this run, else None."""
        prefix = f"{self.base}/alive/"
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix) :].split("/")
        return (parts[0], parts[1]) if len(parts) == 2 else None
