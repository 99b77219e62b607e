"""A long episode's finished steps on disk, not in the simulator's memory.

The simulator builds each step's record entry (the leader's decision trace, every robot's
prompt and answer merged back in, the step's timings) from messages that may come a little
late. Once a step is older than the window in which they are still taken, its entry is
final: :class:`DecisionSpill` encodes it once and appends it to an unnamed temporary file in
the record's folder. Held decoded until the end, entries cost 35 MiB per 1 000 steps at 5
robots; encoded in memory, 13 MiB; spilled, nothing (``samalm bench soak``).

:func:`write_spilled_record` writes the record with the spilled entries before its own
decisions, byte for byte what :func:`~samalm.sim.records.write_record` writes for a record
holding all of them, streamed in chunks through the same atomic write.

>>> array_header(3), array_header(16), array_header(70000)
(b'\\x93', b'\\xdc\\x00\\x10', b'\\xdd\\x00\\x01\\x11p')
"""

from __future__ import annotations

import io
import os
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import msgspec

from samalm.sim.records import EpisodeRecord, encode_part, encode_record, write_atomic

__all__ = ["DecisionSpill", "array_header", "write_spilled_record"]

_CHUNK = 1 << 20


class DecisionSpill:
    """Encoded record entries, appended in step order.

    ``folder``: an unnamed temporary file there (``O_TMPFILE``: gone when closed, or when the
    process dies); ``None``: in memory (tests, and a simulator that writes no record).
    """

    def __init__(self, folder: str | os.PathLike[str] | None = None) -> None:
        # Open for the spill's whole life (an episode), closed by close(): no `with`.
        self._file: IO[bytes] = (io.BytesIO() if folder is None
                                 else tempfile.TemporaryFile(  # noqa: SIM115
                                     dir=Path(folder), prefix=".decisions-"))
        self.count = 0

    def append(self, entry: dict[str, Any]) -> None:
        self._file.write(encode_part(entry))
        self.count += 1

    def chunks(self) -> Iterator[bytes]:
        """Every appended entry's bytes, in order; appending may go on afterwards."""
        self._file.flush()
        self._file.seek(0)
        try:
            while chunk := self._file.read(_CHUNK):
                yield chunk
        finally:
            self._file.seek(0, os.SEEK_END)

    def close(self) -> None:
        self._file.close()


def array_header(n: int) -> bytes:
    """MessagePack's shortest array header for ``n`` items (msgspec writes the shortest)."""
    if n < 16:
        return bytes([0x90 | n])
    if n < 1 << 16:
        return b"\xdc" + struct.pack(">H", n)
    return b"\xdd" + struct.pack(">I", n)


def _spliced(record: EpisodeRecord, spill: DecisionSpill) -> Iterator[bytes]:
    # The record encoded with one unique placeholder entry, split around it: the bytes before
    # the decisions array and after it. msgspec writes a Raw entry as it is.
    while True:
        mark = b"\xc4\x10" + os.urandom(16)  # a 16-byte bin: no other field holds it
        probe = encode_record(msgspec.structs.replace(record, decisions=[msgspec.Raw(mark)]))
        at = probe.find(mark)
        if probe.count(mark) == 1 and probe[at - 1] == 0x91:
            break
    recent = list(record.decisions)
    yield probe[:at - 1]
    yield array_header(spill.count + len(recent))
    yield from spill.chunks()
    for entry in recent:
        yield encode_part(entry)
    yield probe[at + len(mark):]


def write_spilled_record(path: str | os.PathLike[str], record: EpisodeRecord,
                         spill: DecisionSpill) -> Path:
    """Write ``record`` atomically with ``spill``'s entries before ``record.decisions``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(target, _spliced(record, spill))
    return target
