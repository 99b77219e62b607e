"""``samalm bench sweep``: wall time of the Table I sweep with the zero-latency fake LLM.

The sweep is 3 presets x 50 cases x 3 LLM methods (centralized, ablation, samalm), each cell
one ``samalm eval`` exactly as ``bench/table1_sweep.sh`` runs it (its own router, one process
per robot and per simulator, records written), against one fake LLM server (TEST DOUBLE)
answering at once. ``--cases K`` (< 50) runs K cases per cell and extrapolates each cell
linearly to 50 (``full_sweep_s_extrapolated``, labelled as such); with 50 it is measured.
``--batch B`` is passed to every eval (``BATCH=B`` for the script): up to B consecutive cases
share one simulator and one set of robot processes, instead of new ones per episode.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from samalm.benchmarks.stats import machine
from samalm.config import PRESETS
from samalm.errors import ConfigError, SamalmError

__all__ = ["extrapolate", "run_sweep"]

FULL_CASES = 50
LLM_METHODS = ("centralized", "ablation", "samalm")


def extrapolate(cells: list[dict[str, Any]], cases: int, full: int = FULL_CASES) -> float:
    """Each cell's wall time scaled linearly from ``cases`` to ``full`` cases (pure).

    >>> extrapolate([{"wall_s": 10.0}, {"wall_s": 20.0}], 5)
    300.0
    """
    return round(sum(c["wall_s"] * full / cases for c in cells), 1)


def run_sweep(*, cases: int = FULL_CASES, presets: list[str] | None = None,
              methods: list[str] | None = None, parallel: int = 2, batch: int = 1,
              out: str | None = None) -> dict[str, Any]:
    from samalm.runtime.procs import free_port, samalm_argv, start_child, stop_children, wait_port

    presets = presets or list(PRESETS)
    methods = methods or list(LLM_METHODS)
    for p in presets:
        if p not in PRESETS:
            raise ConfigError(f"--presets: unknown preset {p!r}; expected {', '.join(PRESETS)}")
    for m in methods:
        if m not in LLM_METHODS:
            raise ConfigError(f"--methods: {m!r} is not an LLM method ({', '.join(LLM_METHODS)})")
    if batch < 1:
        raise ConfigError(f"--batch: must be >= 1, got {batch}")
    tmp = tempfile.TemporaryDirectory(prefix="samalm-sweep-") if out is None else None
    root = Path(out or tmp.name)  # type: ignore[union-attr]
    root.mkdir(parents=True, exist_ok=True)
    port = free_port()
    fake = start_child("llm-fake", samalm_argv("llm", "fake", "--port", str(port),
                                               "--latency", "0"),
                       log_path=root / "llm-fake.log")
    cells: list[dict[str, Any]] = []
    t0 = time.monotonic()
    try:
        if not wait_port("127.0.0.1", port, 30.0):
            raise SamalmError(f"fake LLM did not start: {fake.log_tail()}")
        url = f"http://127.0.0.1:{port}"
        for preset in presets:
            for method in methods:
                cells.append(_cell(root, preset, method, cases, parallel, batch, url))
    finally:
        import asyncio

        asyncio.run(stop_children([fake]))
        if tmp is not None:
            tmp.cleanup()
    wall = time.monotonic() - t0
    episodes = len(cells) * cases
    whole = cases >= FULL_CASES and len(presets) == 3 and len(methods) == 3
    return {
        "bench": "sweep", "cases": cases, "parallel": parallel, "batch": batch,
        "presets": presets,
        "methods": methods, "episodes": episodes, "wall_s": round(wall, 1),
        "s_per_episode": round(wall / max(1, episodes), 2),
        "cells": cells,
        "extrapolated": not whole,
        "full_sweep_s": round(wall, 1) if whole else None,
        "full_sweep_s_extrapolated": None if whole else extrapolate(cells, cases) * (
            9 / max(1, len(cells))),
        "ok": all(c["rc"] == 0 for c in cells),
        "machine": machine(),
    }


def _cell(root: Path, preset: str, method: str, cases: int, parallel: int, batch: int,
          url: str) -> dict[str, Any]:
    argv = [sys.executable, "-m", "samalm.cli", "eval", "--preset", preset, "--method", method,
            "--cases", f"0:{cases}", "--llm", url, "--out", str(root), "--parallel",
            str(parallel), "--batch", str(batch), "--no-progress", "--render", "none"]
    t0 = time.monotonic()
    proc = subprocess.run(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, check=False)
    wall = time.monotonic() - t0
    cell = {"preset": preset, "method": method, "wall_s": round(wall, 2), "rc": proc.returncode}
    if proc.returncode != 0:
        cell["error"] = proc.stderr.decode(errors="replace").strip().splitlines()[-1:]
    return cell
