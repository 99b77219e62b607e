"""Deadlines as values (cf. httpx's ``Timeout``): handed to the code, never read from a global.

>>> d = Deadline.after(0.5)
>>> 0.0 < d.remaining() <= 0.5
True
>>> d.sub(10.0).at == d.at  # a sub-deadline never extends its parent
True
"""

from __future__ import annotations

import asyncio
import time

import msgspec

__all__ = ["Deadline", "wait_event"]


class Deadline(msgspec.Struct, frozen=True):
    """An absolute point on the monotonic clock."""

    at: float

    @classmethod
    def after(cls, seconds: float) -> Deadline:
        return cls(time.monotonic() + max(0.0, seconds))

    def remaining(self) -> float:
        return max(0.0, self.at - time.monotonic())

    def expired(self) -> bool:
        return time.monotonic() >= self.at

    def sub(self, seconds: float) -> Deadline:
        """The earlier of this deadline and ``seconds`` from now."""
        return Deadline(min(self.at, time.monotonic() + max(0.0, seconds)))


async def wait_event(event: asyncio.Event, timeout_s: float) -> bool:
    """Wait for ``event`` at most ``timeout_s`` seconds; True if it is set.

    ``asyncio.timeout`` around the wait, not ``wait_for``: ``wait_for`` runs the wait in a task
    of its own, so each wake-up takes two more loop iterations (29 against 15 us per wake-up
    with hot caches, several times that on a process that slept). The simulator and the leader
    wake up this way once per message on a step's critical path.
    """
    if event.is_set():
        return True
    try:
        async with asyncio.timeout(max(0.0, timeout_s)):
            await event.wait()
    except TimeoutError:
        return False
    return True
