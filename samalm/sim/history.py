"""Every step's agent state, kept in one growing array per field (pure, in memory).

The episode record and the metrics need every step's state, so the simulator keeps all of
them until the episode ends. As a list of small numpy arrays that cost about 100 bytes of
object header each, six per step, which was most of it (1.1-1.3 MiB per 1 000 steps at 5
robots and 5 humans); one buffer per field, doubled when full, holds only the numbers. The
rows past the last step are allocated but never written, so the kernel does not back them
with memory, and the metrics read the steps as one array without stacking them again.

>>> h = StateHistory({"pos": ((2, 2), "float64"), "status": ((2,), "int8")})
>>> for k in range(5):
...     h.append(pos=np.full((2, 2), k), status=np.array([k, 0]))
>>> len(h), h.array("pos").shape, h.array("status")[:, 0].tolist()
(5, (5, 2, 2), [0, 1, 2, 3, 4])
>>> h.set_last("status", np.array([9, 9])); h.row("status", 4).tolist()
[9, 9]
"""

from __future__ import annotations

import numpy as np

__all__ = ["StateHistory"]

_FIRST_ROWS = 64


class StateHistory:
    """Rows of fixed-shape arrays, one per step, appended in step order."""

    def __init__(self, fields: dict[str, tuple[tuple[int, ...], str]]) -> None:
        self._bufs = {name: np.empty((_FIRST_ROWS, *shape), dtype=dtype)
                      for name, (shape, dtype) in fields.items()}
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, **rows: np.ndarray) -> None:
        """One step: a row for every field (copied)."""
        if rows.keys() != self._bufs.keys():
            raise ValueError(f"append: fields {sorted(rows)} != {sorted(self._bufs)}")
        if self._n == len(next(iter(self._bufs.values()))):
            self._grow()
        for name, row in rows.items():
            self._bufs[name][self._n] = row
        self._n += 1

    def set_last(self, name: str, row: np.ndarray) -> None:
        """Overwrite the latest step's row of ``name`` (a robot marked failed in it)."""
        if self._n == 0:
            raise IndexError("set_last: no step yet")
        self._bufs[name][self._n - 1] = row

    def row(self, name: str, k: int) -> np.ndarray:
        """Step ``k``'s row of ``name`` (a view: copy it to keep it)."""
        if not 0 <= k < self._n:
            raise IndexError(f"row: step {k} of {self._n}")
        return self._bufs[name][k]

    def array(self, name: str) -> np.ndarray:
        """Every step's row of ``name`` as one (steps, ...) array (a view)."""
        return self._bufs[name][: self._n]

    def _grow(self) -> None:
        for name, buf in self._bufs.items():
            bigger = np.empty((2 * len(buf), *buf.shape[1:]), dtype=buf.dtype)
            bigger[: self._n] = buf[: self._n]
            self._bufs[name] = bigger
