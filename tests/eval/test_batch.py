"""`samalm eval --batch B`: cases run B at a time with one set of processes per batch.

Fast tests drive the runner with in-process batches (no runtime); the slow one runs a 4-case
eval through the real runtime with ``--batch 2`` and checks it against ``--batch 1``.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from samalm.cli import main
from samalm.config import load_config
from samalm.eval.backend import crashed_record_fn
from samalm.eval.cli_eval import prepare_folder
from samalm.eval.runner import plan_batches, run_cases
from samalm.eval.store import EvalFolder
from samalm.sim.records import read_record, write_record

from .inprocess import run_inprocess

PRESET = "fov90_h5_r3"


def _folder(tmp_path: Path, method: str = "goal") -> tuple[EvalFolder, object]:
    cfg = load_config(PRESET, None, [f'method="{method}"'])
    folder, _ = prepare_folder(tmp_path, PRESET, method, cfg, [], "", force=False)
    return folder, cfg


def test_plan_batches_cuts_the_todo_list_in_order() -> None:
    assert plan_batches([0, 1, 2, 3, 4], 2) == [[0, 1], [2, 3], [4]]
    assert plan_batches([0, 1, 2], 1) == [[0], [1], [2]]
    assert plan_batches([3, 7], 10) == [[3, 7]]
    assert plan_batches([], 4) == []


async def test_resume_skips_finished_cases_inside_a_batch(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder, cfg = _folder(tmp_path)
    for k in (1, 4):  # finished by an earlier, interrupted eval
        write_record(folder.case_path(k), run_inprocess(cfg, k, policy="goal"))
    batches: list[list[int]] = []

    async def batch(cases: list[int], report) -> list:
        batches.append(list(cases))
        records = []
        for k in cases:
            rec = run_inprocess(cfg, k, policy="goal")
            report(k, rec)  # saved at once, as the runtime's on_record does
            records.append(rec)
        return records

    res = await run_cases(folder, range(6), None, crashed_record_fn(cfg), batch=2,
                          batch_episode=batch, progress=True)
    assert batches == [[0, 2], [3, 5]]
    assert res.skipped == [1, 4] and res.ran == [0, 2, 3, 5] and res.crashed == []
    assert folder.record_cases() == list(range(6))
    assert all(read_record(folder.case_path(k)).seed == k for k in range(6))
    # the progress lines advance per episode, not per batch
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("[")]
    assert len(lines) == 4 and lines[-1].startswith("[6/6]")


async def test_a_broken_batch_keeps_what_it_reported_and_crashes_the_rest(
        tmp_path: Path) -> None:
    folder, cfg = _folder(tmp_path)

    async def batch(cases: list[int], report) -> list:
        if cases[0] == 0:  # the first episode ends, then the processes die
            report(0, run_inprocess(cfg, 0, policy="goal"))
            raise RuntimeError("simulator exited with status -9")
        # a record the runtime could not produce comes back as None
        return [run_inprocess(cfg, cases[0], policy="goal"), None]

    res = await run_cases(folder, range(4), None, crashed_record_fn(cfg), batch=2,
                          batch_episode=batch, parallel=2, progress=False)
    assert res.ran == [0, 1, 2, 3] and res.crashed == [1, 3]
    assert read_record(folder.case_path(0)).status == "completed"
    one = read_record(folder.case_path(1))
    assert one.status == "crashed" and "status -9" in one.error and one.seed == 1
    assert read_record(folder.case_path(3)).status == "crashed"


async def test_the_timeout_scales_with_the_batch(tmp_path: Path) -> None:
    folder, cfg = _folder(tmp_path)

    async def batch(cases: list[int], report) -> list:
        if 4 in cases or 6 in cases:
            await asyncio.sleep(30)  # hung
        await asyncio.sleep(0.3 * len(cases))  # more than one episode's 0.5 s, within 2 x 0.5
        return [run_inprocess(cfg, k, policy="goal") for k in cases]

    res = await run_cases(folder, range(7), None, crashed_record_fn(cfg), batch=2,
                          batch_episode=batch, timeout_s=0.5, parallel=4, progress=False)
    assert res.crashed == [4, 5, 6] and res.ran == list(range(7))
    assert read_record(folder.case_path(5)).error == (
        "batch of 2 episodes exceeded the eval timeout of 1.0 s (0.5 s per episode)")
    assert read_record(folder.case_path(6)).error == (
        "episode exceeded the eval timeout of 0.5 s")


def test_bad_batch_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["eval", "--preset", PRESET, "--method", "goal", "--cases", "0:2",
            "--out", str(tmp_path), "--no-progress"]
    assert main([*argv, "--batch", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--batch" in err[0]
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--batch", "two"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--batch" in err[0]
    assert not (tmp_path / PRESET).exists()  # refused before any folder or process


# ---------------------------------------------------------------------------------------------
# through the real runtime

SHORT = ["--set", "sim.time_limit=6", "--set", "runtime.step_deadline_s=10",
         "--set", "runtime.round_deadline_s=5"]
# Everything in a table row but wall-clock timings and where the records came from.
NOT_COMPARED = {"wall_s_per_step", "llm_latency_s", "source"}


def _eval(method: str, out: Path, batch: int, url: str,
          capsys: pytest.CaptureFixture[str]) -> dict:
    rc = main(["eval", "--preset", PRESET, "--method", method, "--cases", "0:4", "--llm", url,
               "--out", str(out), "--batch", str(batch), "--json", "--no-progress",
               "--render", "none", *SHORT])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    figures = json.loads(captured.out.strip().splitlines()[-1])
    assert figures["episodes"] == 4 and figures["crashed"] == 0, captured.err
    return figures


@pytest.mark.slow
def test_batched_eval_equals_isolated_episodes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.helpers.llm_servers import fake_llm_server

    with fake_llm_server(latency=0.0) as url:
        batched = {m: _eval(m, tmp_path / "b2", 2, url, capsys) for m in ("goal", "ablation")}
        isolated = _eval("goal", tmp_path / "b1", 1, url, capsys)

    for method in ("goal", "ablation"):
        folder = tmp_path / "b2" / PRESET / method
        recs = [read_record(folder / f"case-{k}.msgpack") for k in range(4)]
        assert [r.seed for r in recs] == [0, 1, 2, 3]
        assert all(r.status == "completed" for r in recs), [r.error for r in recs]
        # two batches, each one simulator (and one set of robots): two sim logs in all
        sims = sorted(p.parent.parent.name for p in (folder / ".work").glob("*/logs/*-sim.log"))
        assert sims == ["cases-0-1", "cases-2-3"]
        assert not list((folder / ".work").glob("*/episode_*.msgpack"))  # one copy kept
    assert all(r.decisions for r in (read_record(tmp_path / "b2" / PRESET / "ablation" /
                                                 f"case-{k}.msgpack") for k in range(4)))
    # goal is deterministic given the seed: batching changes nothing in the table
    [row_b], [row_1] = batched["goal"]["rows"], isolated["rows"]
    assert set(row_b) > NOT_COMPARED and row_b["episodes"] == 4 and row_b["steps"] > 0
    assert ({k: v for k, v in row_b.items() if k not in NOT_COMPARED}
            == {k: v for k, v in row_1.items() if k not in NOT_COMPARED})
    for k in range(4):
        a = read_record(tmp_path / "b2" / PRESET / "goal" / f"case-{k}.msgpack")
        b = read_record(tmp_path / "b1" / PRESET / "goal" / f"case-{k}.msgpack")
        assert a.metrics == b.metrics and a.events == b.events


@pytest.mark.slow
def test_interrupted_batch_keeps_its_finished_episodes(tmp_path: Path) -> None:
    """Records are saved per episode, not per batch: Ctrl-C in a batch of 3 keeps case 0."""
    import subprocess
    import sys
    import time

    from tests.eval.test_interrupt import _procs_mentioning, sigint_after_first_record

    out = tmp_path / "runs"
    argv = [sys.executable, "-m", "samalm.cli", "eval", "--preset", PRESET, "--method", "orca",
            "--cases", "0:6", "--batch", "3", "--out", str(out), "--no-progress",
            "--render", "none", "--json",
            # Real time at half speed: an episode lasts seconds, so on a quiet machine the
            # batch cannot finish cases 1 and 2 between case 0's record and the SIGINT.
            "--set", "runtime.mode=realtime", "--set", "runtime.realtime_rate=0.5"]
    folder = out / PRESET / "orca"
    rc, err = sigint_after_first_record(argv, folder / "case-0.msgpack")
    assert rc == 130, err
    done = sorted(int(p.stem.split("-")[1]) for p in folder.glob("case-*.msgpack"))
    # case 0 was saved while cases 1 and 2 of its batch still had to run
    assert 0 in done and 2 not in done, (done, err)
    assert all(read_record(folder / f"case-{k}.msgpack").status == "completed" for k in done)
    end = time.monotonic() + 15.0  # the batch's simulator and robots were stopped
    while _procs_mentioning(str(out)) and time.monotonic() < end:
        time.sleep(0.2)
    assert _procs_mentioning(str(out)) == [], err

    res = subprocess.run(argv, capture_output=True, timeout=300)
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    last = json.loads(res.stdout.decode().strip().splitlines()[-1])
    assert last["skipped"] == done and last["ran"] == [k for k in range(6) if k not in done]
    assert last["episodes"] == 6 and last["crashed"] == 0
