"""Count the Zenoh messages of one run namespace (through the runtime's own Transport).

A benchmark opens one extra client on the router and subscribes to ``samalm/<run>/**``; every
publication of the run is delivered to it once, so the counts are the run's messages by kind
(obs, cmd, chain, state, trace, result). The counter adds one subscriber per message to the
router's fan-out and its own process's work, so the overhead benchmark counts in an episode
of its own, outside the timed ones.

:func:`classify` is pure:

>>> classify("samalm/r1/sim/obs/3", "samalm/r1/"), classify("samalm/r1/chain/0/2", "samalm/r1/")
('obs', 'chain')
>>> classify("samalm/r1/robot/2/cmd", "samalm/r1/")
'cmd'
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from samalm.config import ZenohConfig

__all__ = ["MessageCounter", "classify"]


def classify(key: str, prefix: str) -> str:
    """The kind of a key of the run (see :mod:`samalm.runtime.keys`)."""
    rest = key[len(prefix):] if key.startswith(prefix) else key
    parts = rest.split("/")
    if parts[:2] == ["sim", "obs"]:
        return "obs"
    if parts[0] == "robot" and parts[-1] == "cmd":
        return "cmd"
    if parts[0] == "robot" and parts[-1] == "detail":
        return "detail"
    if parts[0] == "chain":
        return "chain"
    if parts[:2] == ["sim", "state"]:
        return "state"
    if parts[:2] == ["sim", "trace"]:
        return "trace"
    if parts[0] == "episode":
        return "result"
    return "other"


class MessageCounter:
    """Messages and bytes per kind seen on ``samalm/<run>/**`` (use ``async with``)."""

    def __init__(self, connect: list[str], run: str) -> None:
        self.connect = list(connect)
        self.prefix = f"samalm/{run}/"
        self.count: Counter[str] = Counter()
        self.bytes: Counter[str] = Counter()
        self._t: Any = None

    async def __aenter__(self) -> MessageCounter:
        from samalm.runtime.transport import Transport

        self._t = await Transport.open(ZenohConfig(mode="client", connect=self.connect))
        self._t.subscribe(self.prefix + "**", self._on)
        return self

    def _on(self, key: str, payload: bytes) -> None:
        kind = classify(key, self.prefix)
        self.count[kind] += 1
        self.bytes[kind] += len(payload)

    async def __aexit__(self, *exc: object) -> None:
        if self._t is not None:
            await self._t.close()

    def per_step(self, steps: int) -> dict[str, Any]:
        """Messages and kilobytes per simulator step, by kind (the result message left out)."""
        kinds = [k for k in ("obs", "chain", "cmd", "detail", "trace", "state", "other")
                 if self.count[k]]
        n = max(1, steps)
        total = sum(self.count[k] for k in kinds)
        return {"messages": round(total / n, 2),
                "by_kind": {k: round(self.count[k] / n, 2) for k in kinds},
                "kbytes": round(sum(self.bytes[k] for k in kinds) / n / 1024, 2)}
