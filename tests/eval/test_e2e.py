"""THE acceptance test: a two-case eval for every method through the real distributed runtime
(router, simulator and robot processes over Zenoh) with the fake LLM server, and the table's
numbers checked against the episode records and against the LLM server's own request count."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from samalm.cli import main
from samalm.eval.table import wilson
from samalm.sim.records import read_record
from tests.helpers.llm_servers import fake_llm_server, fake_stats

pytestmark = pytest.mark.slow

PRESET = "fov90_h5_r3"
METHODS = ("centralized", "ablation", "samalm", "orca", "goal")
# Short episodes keep the test quick; a collision or arrival ends them sooner still.
SHORT = ["--set", "sim.time_limit=6", "--set", "runtime.step_deadline_s=10",
         "--set", "runtime.round_deadline_s=5"]


def _last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def _calls_in(records: list) -> tuple[int, int]:
    """LLM calls and tokens counted straight from the decision traces."""
    calls = tokens = 0
    for r in records:
        for d in r.decisions:
            for rd in d.get("rounds", []):
                for e in rd.get("entries", []):
                    if e.get("actor"):
                        calls += 1
                        tokens += e["actor"]["prompt_tokens"] + e["actor"]["completion_tokens"]
            central = d.get("central") or {}
            if central.get("actor"):
                calls += 1
                n = len(central["actions"])
                tokens += n * (central["actor"]["prompt_tokens"]
                               + central["actor"]["completion_tokens"])
    return calls, tokens


def test_two_case_eval_every_method_table_equals_records(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    with fake_llm_server(latency=0.0) as url:
        requests_by_method = {}
        for method in METHODS:
            before = fake_stats(url)["chat_requests"]
            rc = main(["eval", "--preset", PRESET, "--method", method, "--cases", "0:2",
                       "--llm", url, "--out", str(out), "--json", "--no-progress", *SHORT])
            captured = capsys.readouterr()
            assert rc == 0, captured.err
            figures = _last_json(captured.out)
            assert figures["episodes"] == 2 and figures["crashed"] == 0, captured.err
            assert set(figures) >= {"episodes", "success_rate", "social_score",
                                    "collision_rate", "timeout_rate"}
            requests_by_method[method] = fake_stats(url)["chat_requests"] - before

        # Resume: the same command again runs nothing.
        rc = main(["eval", "--preset", PRESET, "--method", "samalm", "--cases", "0:2",
                   "--llm", url, "--out", str(out), "--json", "--no-progress", *SHORT])
        again = _last_json(capsys.readouterr().out)
        assert rc == 0 and again["ran"] == [] and again["skipped"] == [0, 1]

    rc = main(["table", str(out), "--json", "--csv", str(tmp_path / "t.csv")])
    payload = _last_json(capsys.readouterr().out)
    rows = {r["label"]: r for r in payload["rows"]}
    assert set(rows) == set(METHODS)
    for method in METHODS:
        folder = out / PRESET / method
        recs = [read_record(folder / f"case-{k}.msgpack") for k in (0, 1)]
        assert all(r.status == "completed" for r in recs)
        assert [r.seed for r in recs] == [0, 1]
        row = rows[method]
        wins = sum(r.metrics.success for r in recs)
        assert row["episodes"] == 2 and row["successes"] == wins
        assert row["success_rate"] == pytest.approx(wins / 2)  # fractions in JSON
        lo, hi = wilson(wins, 2)
        assert row["sr_ci_low"] == pytest.approx(lo)
        assert row["sr_ci_high"] == pytest.approx(hi)
        assert row["social_score"] == pytest.approx(
            sum(r.metrics.social_score for r in recs if r.metrics.success) / 2)
        assert row["collision_rate"] == pytest.approx(sum(r.metrics.collision for r in recs) / 2)
        assert row["timeout_rate"] == pytest.approx(sum(r.metrics.timeout for r in recs) / 2)
        steps = sum(r.metrics.steps for r in recs)
        assert row["steps"] == steps > 0
        calls, tokens = _calls_in(recs)
        assert row["llm_calls_per_step"] == pytest.approx(calls / steps)
        assert row["tokens_per_step"] == pytest.approx(tokens / steps)
        # every LLM request the server saw is in the records, and nothing else
        assert calls == requests_by_method[method], method
        if method in ("orca", "goal"):
            assert calls == 0
        else:
            assert calls > 0 and all(r.decisions for r in recs)
    assert (out / "table1.png").stat().st_size > 1000
    assert (out / PRESET / "samalm" / "case-0.gif").stat().st_size > 0
    assert (out / PRESET / "samalm" / "case-0-steps.png").stat().st_size > 0
