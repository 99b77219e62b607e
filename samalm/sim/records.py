"""Episode records: every step's full state, the events, the metrics and the decisions.

A record is one MessagePack file (extension ``.msgpack``) holding an :class:`EpisodeRecord`.
It is versioned (:data:`RECORD_VERSION`); a reader refuses other versions and unknown
fields with a one-line :class:`RecordError`. Writing is atomic: a temporary file in the same
folder is written, flushed, fsynced and renamed over the target, so a reader never sees half
a record even if the writer dies.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from samalm.config import SimConfig
from samalm.errors import SamalmError
from samalm.sim.events import Event
from samalm.sim.metrics import EpisodeMetrics, compute_metrics

__all__ = [
    "RECORD_VERSION",
    "EpisodeRecord",
    "RecordError",
    "StepState",
    "decode_record",
    "encode_part",
    "encode_record",
    "read_record",
    "recompute_metrics",
    "write_record",
]

RECORD_VERSION = 1


class RecordError(SamalmError):
    """An episode file is missing, truncated, of another version or not a record."""


class StepState(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The ground truth after ``step`` steps (state 0 is the initial state).

    Lists are per robot (index = robot id) or per human (index = human id); points are
    ``[x, y]``. ``robot_status``: 0 navigating, 1 arrived, 2 failed. Human goals are not
    stored: they are the pedestrians' private intentions.
    """

    step: int
    time: float
    robot_pos: list[list[float]]
    robot_vel: list[list[float]]
    robot_heading: list[float]
    robot_goal: list[list[float]]
    robot_status: list[int]
    human_pos: list[list[float]]
    human_vel: list[list[float]]


class EpisodeRecord(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One episode, as written to ``<name>.msgpack``.

    ``name`` is the preset/config name, ``config`` the full run configuration as a mapping
    (filled by whoever knows it; the simulator knows only ``sim``), ``decisions`` the per-step
    decision traces filled by the runtime, ``status`` "completed" | "crashed" | "aborted" ...,
    ``error`` a one-line reason when not completed.
    """

    version: int = RECORD_VERSION
    name: str = ""
    seed: int
    sim: SimConfig
    config: dict[str, Any] = {}
    robot_types: list[str]
    steps: list[StepState]
    events: list[Event]
    metrics: EpisodeMetrics
    decisions: list[dict[str, Any]] = []
    status: str = "completed"
    error: str = ""


class _VersionOnly(msgspec.Struct):
    version: int = -1


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(EpisodeRecord)
_version_decoder = msgspec.msgpack.Decoder(_VersionOnly)


def encode_record(record: EpisodeRecord) -> bytes:
    """The exact bytes written to disk (deterministic for a given record)."""
    return _encoder.encode(record)


def encode_part(obj: Any) -> bytes:
    """``obj`` as :func:`encode_record` encodes it inside a record (``samalm.sim.spill``)."""
    return _encoder.encode(obj)


def decode_record(data: bytes, *, source: str = "record") -> EpisodeRecord:
    """Decode bytes, raising :class:`RecordError` (one line) on any problem."""
    try:
        version = _version_decoder.decode(data).version
    except msgspec.DecodeError as exc:
        raise RecordError(f"{source}: not an episode record ({_one_line(exc)})") from None
    if version != RECORD_VERSION:
        raise RecordError(
            f"{source}: record version {version}, this build reads version {RECORD_VERSION}"
        )
    try:
        return _decoder.decode(data)
    except msgspec.DecodeError as exc:
        raise RecordError(f"{source}: invalid episode record ({_one_line(exc)})") from None


def write_record(path: str | os.PathLike[str], record: EpisodeRecord) -> Path:
    """Write ``record`` atomically to ``path`` (parent folders are created)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(target, encode_record(record))
    return target


def read_record(path: str | os.PathLike[str]) -> EpisodeRecord:
    """Read a record file; :class:`RecordError` with a one-line message when unusable."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise RecordError(f"{p}: no such episode file") from None
    except OSError as exc:
        raise RecordError(f"{p}: cannot read ({exc.strerror})") from None
    return decode_record(data, source=str(p))


def recompute_metrics(record: EpisodeRecord) -> EpisodeMetrics:
    """The metrics of a record computed again from its states and events.

    Equal to ``record.metrics`` for a record written by this build; lets an evaluation check
    stored results, or rescore old records after a metric is added.
    """
    if not record.steps:
        raise RecordError("recompute_metrics: the record holds no steps")
    R, H = len(record.steps[0].robot_pos), len(record.steps[0].human_pos)
    return compute_metrics(
        robot_pos=np.array([s.robot_pos for s in record.steps], dtype=np.float64).reshape(-1, R, 2),
        human_pos=np.array([s.human_pos for s in record.steps], dtype=np.float64).reshape(-1, H, 2),
        robot_status=np.array([s.robot_status for s in record.steps]),
        robot_goals=np.array(record.steps[0].robot_goal, dtype=np.float64).reshape(R, 2),
        robot_types=record.robot_types,
        events=record.events,
        robot_radius=record.sim.robot_radius,
        human_radius=record.sim.human_radius,
        dt=record.sim.dt,
    )


def write_atomic(target: Path, data: bytes | Iterable[bytes], *, mode: int = 0o644) -> None:
    """Temp file in the target's folder, fsync, ``os.replace``; the temp file never lingers.

    ``data``: the bytes, or chunks of them (a record too large to hold whole). ``mode``:
    0644, as records are meant to be shared; 0600 for a file that holds a secret.
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            for chunk in ([data] if isinstance(data, bytes | bytearray) else data):
                fh.write(chunk)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    # Make the rename itself durable.
    try:
        dfd = os.open(target.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())
