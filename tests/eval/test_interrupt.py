"""Ctrl-C in the middle of `samalm eval` keeps every finished record, leaves no process behind,
and the same command resumes with only the missing cases (real runtime, no LLM needed)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from samalm.sim.records import read_record

pytestmark = pytest.mark.slow


def _procs_mentioning(text: str) -> list[int]:
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if text in cmd:
            pids.append(int(entry))
    return pids


def sigint_after_first_record(argv: list[str], first: Path) -> tuple[int, str]:
    """Start ``argv``, send SIGINT once ``first`` exists; ``(returncode, stderr tail)``."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        end = time.monotonic() + 120
        while not first.exists() and time.monotonic() < end:
            time.sleep(0.05)
        assert first.exists(), proc.stderr.read().decode()[-2000:]
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, proc.stderr.read().decode()[-3000:]


def test_sigint_keeps_finished_cases_and_resume_runs_the_rest(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    argv = [sys.executable, "-m", "samalm.cli", "eval", "--preset", "fov90_h5_r3",
            "--method", "orca", "--cases", "0:6", "--out", str(out), "--no-progress",
            "--render", "none", "--json"]
    folder = out / "fov90_h5_r3" / "orca"
    rc, err = sigint_after_first_record(argv, folder / "case-0.msgpack")
    assert rc == 130, err  # interrupted, not finished
    done = sorted(int(p.stem.split("-")[1]) for p in folder.glob("case-*.msgpack"))
    assert 0 in done and len(done) < 6, err
    for k in done:
        assert read_record(folder / f"case-{k}.msgpack").seed == k
    assert not list(folder.glob(".*.tmp"))  # no partial file
    end = time.monotonic() + 15.0  # a loaded machine may take a moment to reap them
    while _procs_mentioning(str(out)) and time.monotonic() < end:
        time.sleep(0.2)
    assert _procs_mentioning(str(out)) == [], err  # sim and robots were stopped
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["finished"] == ""

    res = subprocess.run(argv, capture_output=True, timeout=300)
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    last = json.loads(res.stdout.decode().strip().splitlines()[-1])
    assert last["skipped"] == done and last["ran"] == [k for k in range(6) if k not in done]
    assert last["episodes"] == 6
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["finished"] != ""
    first, second = manifest["history"]
    assert first["finished"] == "" and second["finished"] != ""  # the interrupted one shows
    assert second["ran"] == last["ran"] and second["wall_s"] > 0
