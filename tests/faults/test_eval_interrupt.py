"""`samalm eval` interrupted at random points (SIGINT, then SIGKILL when it has not stopped
within a random grace): no record file is ever unreadable, nothing it started keeps running,
and the eval resumed to the end prints the same table as one that was never interrupted.

(tests/eval/test_interrupt.py covers one SIGINT after the first record; this adds random
points, SIGKILL, repeated interruptions and the table comparison.)
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest

from samalm.sim.records import read_record
from tests.faults.helpers import alive, descendants

pytestmark = pytest.mark.slow

CASES = 6
TIMING = ("wall_s_per_step", "source", "llm_latency_s")


def _argv(out: Path) -> list[str]:
    return [sys.executable, "-m", "samalm.cli", "eval", "--preset", "fov90_h5_r3",
            "--method", "orca", "--cases", f"0:{CASES}", "--out", str(out), "--no-progress",
            "--render", "none", "--json", "--set", "sim.time_limit=5.0"]


def _rows(stdout: str) -> list[dict]:
    last = json.loads(stdout.strip().splitlines()[-1])
    return [{k: v for k, v in r.items() if k not in TIMING} for r in last["rows"]]


def _metrics(folder: Path) -> dict[int, dict]:
    return {int(p.stem.split("-")[1]): msgspec.to_builtins(read_record(p).metrics)
            for p in sorted(folder.glob("case-*.msgpack"))}


def test_random_interrupts_never_corrupt_and_resume_gives_the_same_table(tmp_path, figure):
    ref = subprocess.run(_argv(tmp_path / "ref"), capture_output=True, text=True, timeout=300)
    assert ref.returncode == 0, ref.stderr[-2000:]
    out = tmp_path / "int"
    folder = out / "fov90_h5_r3" / "orca"
    rng = random.Random(20261213)
    log: list[dict] = []
    for attempt in range(5):
        proc = subprocess.Popen(_argv(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            time.sleep(rng.uniform(1.0, 7.0))
            family = descendants(proc.pid)
            proc.send_signal(signal.SIGINT)
            grace = rng.uniform(0.0, 1.5)
            try:
                proc.wait(timeout=grace)
                how = "SIGINT"
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
                how = "SIGKILL"
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        proc.communicate()
        # Everything it started goes away (orphans of a SIGKILL within their own bounds).
        end = time.monotonic() + 15
        while alive(family) and time.monotonic() < end:
            time.sleep(0.2)
        leaked = alive(family)
        for p in folder.glob("case-*.msgpack"):
            read_record(p)  # never a torn file
        done = sorted(_metrics(folder)) if folder.exists() else []
        log.append({"attempt": attempt, "signal": how, "done": done,
                    "children": len(family), "leaked": len(leaked)})
        assert leaked == [], (how, leaked)
    final = subprocess.run(_argv(out), capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr[-2000:]
    a, b = _rows(final.stdout), _rows(ref.stdout)
    assert a == b, [(k, a[0][k], b[0].get(k)) for k in a[0] if a[0][k] != b[0].get(k)]
    assert _metrics(folder) == _metrics(tmp_path / "ref" / "fov90_h5_r3" / "orca")
    assert sorted(_metrics(folder)) == list(range(CASES))
    figure("eval interrupts (signal, cases done, children, leaked)",
           [(e["signal"], len(e["done"]), e["children"], e["leaked"]) for e in log])
