"""Deadlines as values (cf. httpx's ``Timeout``): handed to the code, never read from a global.

>>> d = Deadline.after(0.5)
>>> 0.0 < d.remaining() <= 0.5
True
>>> d.sub(10.0).at == d.at  # a sub-deadline never extends its parent
True
"""

from __future__ import annotations

import time

import msgspec

__all__ = ["Deadline"]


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
