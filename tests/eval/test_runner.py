"""Runner and `samalm table` on records with known outcomes (in-process episodes, no LLM)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import msgspec
import pytest

from samalm.cli import main
from samalm.config import load_config
from samalm.eval.backend import crashed_record_fn
from samalm.eval.cli_eval import prepare_folder
from samalm.eval.cli_table import collect_rows
from samalm.eval.runner import run_cases
from samalm.eval.store import EvalFolder, load_record, save_record
from samalm.eval.table import wilson
from samalm.sim.records import read_record

from .inprocess import run_inprocess

PRESET = "fov90_h5_r3"


def _folder(tmp_path: Path, label: str, method: str = "goal") -> tuple[EvalFolder, object]:
    cfg = load_config(PRESET, None, [f'method="{method}"'])
    folder, _ = prepare_folder(tmp_path, PRESET, label, cfg, [], "", force=False)
    return folder, cfg


async def test_resume_skips_finished_cases(tmp_path: Path) -> None:
    folder, cfg = _folder(tmp_path, "goal")
    calls: list[int] = []

    async def episode(k: int):
        calls.append(k)
        return run_inprocess(cfg, k, policy="goal")

    first = await run_cases(folder, [0, 1, 2], episode, crashed_record_fn(cfg), progress=False)
    assert first.ran == [0, 1, 2] and first.skipped == [] and sorted(calls) == [0, 1, 2]
    calls.clear()
    second = await run_cases(folder, range(5), episode, crashed_record_fn(cfg), parallel=2,
                             progress=False)
    assert sorted(calls) == [3, 4] and second.skipped == [0, 1, 2] and second.ran == [3, 4]
    assert sorted(second.summaries) == [0, 1, 2, 3, 4]
    assert folder.record_cases() == [0, 1, 2, 3, 4]
    # The records are the runtime's answers, stored bit for bit.
    assert read_record(folder.case_path(3)).seed == 3


async def test_unreadable_record_is_rerun_and_reported(tmp_path: Path) -> None:
    folder, cfg = _folder(tmp_path, "goal")

    async def episode(k: int):
        return run_inprocess(cfg, k, policy="goal")

    await run_cases(folder, [0, 1], episode, crashed_record_fn(cfg), progress=False)
    folder.case_path(1).write_bytes(folder.case_path(1).read_bytes()[:50])  # truncated
    assert load_record(folder.case_path(1)) is None
    again = await run_cases(folder, [0, 1], episode, crashed_record_fn(cfg), progress=False)
    assert again.rerun_unreadable == [1] and again.ran == [1] and again.skipped == [0]
    assert load_record(folder.case_path(1)) is not None


async def test_an_aborted_record_is_rerun_and_a_crashed_one_is_kept(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder, cfg = _folder(tmp_path / "a", "goal")

    async def episode(k: int):
        return run_inprocess(cfg, k, policy="goal")

    await run_cases(folder, [0, 1, 2], episode, crashed_record_fn(cfg), progress=False)
    for k, status in ((1, "aborted"), (2, "crashed")):
        save_record(folder.case_path(k), msgspec.structs.replace(
            read_record(folder.case_path(k)), status=status))
    # Until the eval is resumed, the table counts the crashed case as a failure and leaves the
    # aborted one out (work left to do, not the method's result), and says so.
    [row] = collect_rows([tmp_path / "a"])
    assert (row.cases, row.crashed) == ([0, 2], 1)
    assert "1 aborted record(s) left out (cases 1)" in capsys.readouterr().err
    # Pooled with a folder of the same experiment that finished case 1, that one counts.
    other, _ = _folder(tmp_path / "b", "goal")
    await run_cases(other, [1], episode, crashed_record_fn(cfg), progress=False)
    [row] = collect_rows([tmp_path / "a", tmp_path / "b"], merge=True, warn=False)
    assert row.cases == [0, 1, 2] and row.source == f"{tmp_path / 'a'} + {tmp_path / 'b'}"
    again = await run_cases(folder, [0, 1, 2], episode, crashed_record_fn(cfg), progress=False)
    assert again.ran == [1] and again.skipped == [0, 2] and again.rerun_unreadable == []
    assert read_record(folder.case_path(1)).status == "completed"
    assert read_record(folder.case_path(2)).status == "crashed"


async def test_crashed_and_hung_episodes_are_recorded_as_failures(tmp_path: Path) -> None:
    folder, cfg = _folder(tmp_path, "orca", "orca")

    async def episode(k: int):
        if k == 1:
            raise RuntimeError("robot 2 process died: exit status -11")
        if k == 2:
            await asyncio.sleep(30)
        return run_inprocess(cfg, k, policy="orca")

    res = await run_cases(folder, [0, 1, 2], episode, crashed_record_fn(cfg), timeout_s=1.0,
                          progress=False)
    assert res.crashed == [1, 2]
    rec = read_record(folder.case_path(1))
    assert rec.status == "crashed" and "robot 2 process died" in rec.error and rec.seed == 1
    assert "timeout" in read_record(folder.case_path(2)).error
    [row] = collect_rows([tmp_path])
    assert row.episodes == 3 and row.crashed == 2
    ok = read_record(folder.case_path(0)).metrics.success
    assert row.successes == int(ok)  # crashed episodes count as failures


def _write_cases(tmp_path: Path) -> None:
    """Three folders whose outcomes differ: goal (collides), orca (mixed), stop (times out)."""
    for label, method, policy, cases in (
        ("goal", "goal", "goal", range(4)),
        ("orca", "orca", "orca", range(6)),
        ("samalm", "samalm", "stop", range(2)),
    ):
        folder, cfg = _folder(tmp_path, label, method)
        for k in cases:
            from samalm.sim.records import write_record

            write_record(folder.case_path(k),
                         run_inprocess(cfg, k, policy=policy, decisions=method == "samalm"))


def test_table_equals_figures_recomputed_from_records(tmp_path: Path) -> None:
    _write_cases(tmp_path)
    rows = {r.label: r for r in collect_rows([tmp_path])}
    assert set(rows) == {"goal", "orca", "samalm"}
    for label, row in rows.items():
        recs = [read_record(p) for p in sorted((tmp_path / PRESET / label).glob("case-*.msgpack"))]
        n = len(recs)
        wins = [r.metrics.success for r in recs]
        assert row.episodes == n and row.successes == sum(wins)
        assert row.success_rate == pytest.approx(sum(wins) / n)
        lo, hi = wilson(sum(wins), n)
        assert row.sr_ci_low == pytest.approx(lo)
        assert row.sr_ci_high == pytest.approx(hi)
        assert row.social_score == pytest.approx(
            sum(r.metrics.social_score for r in recs if r.metrics.success) / n)
        assert row.collision_rate == pytest.approx(sum(r.metrics.collision for r in recs) / n)
        assert row.timeout_rate == pytest.approx(sum(r.metrics.timeout for r in recs) / n)
        nav = [r.metrics.nav_time for r in recs if r.metrics.success]
        assert row.nav_time == (pytest.approx(sum(nav) / len(nav)) if nav else None)
        steps = sum(r.metrics.steps for r in recs)
        calls = sum(d["llm_calls"] for r in recs for d in r.decisions)
        assert row.llm_calls_per_step == pytest.approx(calls / steps)
    # the known outcomes: robots that never move all time out, straight-to-goal collides here
    assert rows["samalm"].timeout_rate == 1.0 and rows["samalm"].success_rate == 0.0
    assert rows["samalm"].llm_calls_per_step == pytest.approx(3.0)
    assert rows["samalm"].tokens_per_step == pytest.approx(120.0)
    assert rows["samalm"].requery_rounds_per_step == pytest.approx(1.0)
    assert rows["goal"].collision_rate == 1.0


def test_table_cli_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write_cases(tmp_path)
    md, csv, png = tmp_path / "t.md", tmp_path / "t.csv", tmp_path / "bars.png"
    record = tmp_path / PRESET / "samalm" / "case-0.msgpack"
    rc = main(["table", str(tmp_path), "--json", "--markdown", str(md), "--csv", str(csv),
               "--plot", str(png), "--steps-plot", str(record)])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    payload = json.loads(out[-1])
    assert {r["label"] for r in payload["rows"]} == {"goal", "orca", "samalm"}
    assert "episodes" not in payload  # several rows: no top-level figures
    assert md.read_text().startswith("Table I") and "profile: enhanced" in md.read_text()
    assert csv.read_text().count("\n") == 4
    assert png.stat().st_size > 1000
    assert (tmp_path / PRESET / "samalm" / "case-0-steps.png").stat().st_size > 1000
    # one folder: the top-level figures of that run
    rc = main(["table", str(tmp_path / PRESET / "orca"), "--json"])
    payload = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    orca = [read_record(p) for p in sorted((tmp_path / PRESET / "orca").glob("case-*.msgpack"))]
    assert payload["episodes"] == 6
    assert payload["success_rate"] == pytest.approx(sum(r.metrics.success for r in orca) / 6)
    assert set(payload) >= {"rows", "episodes", "success_rate", "social_score", "collision_rate",
                            "timeout_rate"}
    # a prefix of cases (paired comparison on the first k)
    main(["table", str(tmp_path / PRESET / "orca"), "--json", "--cases", "0:2"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["episodes"] == 2


def test_table_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["table", str(tmp_path / "nope")]) == 2
    assert main(["table", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("error" in line for line in err)


def test_table_merge_pools_a_split_sweep(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A sweep split over two processes (or machines) is one experiment with --merge."""
    from samalm.sim.records import write_record

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for root, label, method, cases, extra in (
        (a, "orca", "orca", [0, 1], []),
        (b, "orca", "orca", [1, 2], []),  # case 1 twice: counted once
        (b, "goal", "goal", [0], []),
        (c, "orca", "orca", [3], ["sim.time_limit=30.0"]),  # another experiment: never pooled
    ):
        cfg = load_config(PRESET, None, [f'method="{method}"', *extra])
        folder, _ = prepare_folder(root, PRESET, label, cfg, [], "", force=False)
        for k in cases:
            write_record(folder.case_path(k), run_inprocess(cfg, k, policy=method))

    apart = collect_rows([a, b, c], warn=False)
    assert sorted((r.label, r.cases) for r in apart) == [
        ("goal", [0]), ("orca", [0, 1]), ("orca", [1, 2]), ("orca", [3])]
    pooled = {(r.label, tuple(r.cases)): r for r in collect_rows([a, b, c], merge=True)}
    assert set(pooled) == {("goal", (0,)), ("orca", (0, 1, 2)), ("orca", (3,))}
    assert "case 1 is in" in capsys.readouterr().err
    row = pooled[("orca", (0, 1, 2))]
    recs = [read_record(a / PRESET / "orca" / f"case-{k}.msgpack") for k in (0, 1)]
    recs.append(read_record(b / PRESET / "orca" / "case-2.msgpack"))
    assert row.episodes == 3 and row.successes == sum(r.metrics.success for r in recs)
    assert row.source == f"{a} + {b}"
    # Read from the folder that holds them (as bench/results/table1 is), the records are
    # named relative to it, so that the committed table names no machine's paths.
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        assert {r.source for r in collect_rows([a, b], merge=True)} == {"a + b", "b"}

    assert main(["table", str(a), str(b), "--merge", "--json", "--episodes"]) == 0
    out = capsys.readouterr().out
    payload = json.loads(out.strip().splitlines()[-1])
    assert sorted(r["episodes"] for r in payload["rows"]) == [1, 3]
    # the episode listing pools too: one block for orca, with its three cases
    assert out.count(f"Episodes — {PRESET}/orca") == 1
    block = out.split(f"Episodes — {PRESET}/orca")[1].split("Episodes —")[0]
    assert [ln.split("|")[1].strip() for ln in block.splitlines()
            if ln.startswith("| ") and ln[2].isdigit()] == ["0", "1", "2"]
