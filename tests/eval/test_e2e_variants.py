"""Variants through the real runtime with the fake LLM: the LLM critic's calls are counted
(server requests = actor + critic calls in the records), labels name the variant."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from samalm.cli import main
from samalm.eval.cli_table import collect_rows
from samalm.sim.records import read_record
from tests.helpers.llm_servers import fake_llm_server, fake_stats

pytestmark = pytest.mark.slow

PRESET = "fov360_h5_r3"
SHORT = ["--set", "sim.time_limit=4", "--set", "runtime.step_deadline_s=10",
         "--set", "runtime.round_deadline_s=5", "--render", "none", "--no-progress"]
VARIANTS = (
    (["--method", "samalm", "--critic", "hybrid"], "samalm-hybridcritic"),
    (["--method", "samalm", "--profile", "faithful"], "samalm-faithful"),
    (["--method", "ablation", "--shield", "orca"], "ablation-shield"),
)


def _trace_calls(rec) -> int:
    n = 0
    for d in rec.decisions:
        for rd in d.get("rounds", []):
            for e in rd.get("entries", []):
                n += bool(e.get("actor")) + bool((e.get("critic") or {}).get("messages"))
    return n


def test_variants_labels_and_critic_calls(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    with fake_llm_server(latency=0.0) as url:
        for flags, label in VARIANTS:
            before = fake_stats(url)["chat_requests"]
            rc = main(["eval", "--preset", PRESET, "--cases", "0:1", "--llm", url,
                       "--out", str(out), "--json", *flags, *SHORT])
            figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
            assert rc == 0 and figures["label"] == label and figures["crashed"] == 0
            requests = fake_stats(url)["chat_requests"] - before
            rec = read_record(out / PRESET / label / "case-0.msgpack")
            assert rec.config["profile"] == ("faithful" if "faithful" in label else "enhanced")
            calls = _trace_calls(rec)
            assert calls == requests > 0, label
            [row] = collect_rows([out / PRESET / label])
            assert row.llm_calls_per_step == pytest.approx(calls / rec.metrics.steps)
            if label == "samalm-hybridcritic":
                # one critic call per actor call: the hybrid critic writes every reason
                assert calls == 2 * sum(1 for d in rec.decisions for rd in d["rounds"]
                                        for e in rd["entries"] if e.get("actor"))
    manifest = json.loads((out / PRESET / "samalm-hybridcritic" / "manifest.json").read_text())
    assert manifest["critic"] == "hybrid" and manifest["llm_url"].startswith("http://127.0.0.1")


def _best_joint_agreement(rec) -> tuple[int, int]:
    """(decisions that hit the round limit, those that ran the best globally scored round's
    joint action: every robot's latest proposal as of that round)."""
    hit = agree = 0
    for d in rec.decisions:
        tr = d.get("rounds_trace")
        if not tr or tr["stop_reason"] != "round_limit":
            continue
        hit += 1
        rounds = tr["rounds"]
        floor = rec.config["critic"]["global_floor"]
        best = max(range(len(rounds)), key=lambda i: (
            rounds[i]["global_score"] >= floor, rounds[i]["global_score"], rounds[i]["z"], -i))
        joint = {str(p["robot"]): r["index"] for r in rounds[:best + 1] for p in r["proposals"]}
        agree += {str(k): v for k, v in tr["executed"].items()} == joint
    return hit, agree


def test_bound_commit_reaches_the_leader(tmp_path: Path) -> None:
    """``critic.bound_commit = "best_joint"`` through the real chain: every decision that hit
    the round limit ran the joint action of its best globally scored round; with the default
    ("best_local", each robot its best local proposal) some did not; "checked_local" scored
    the best local proposals' joint action at every bound."""
    out = tmp_path / "runs"
    with fake_llm_server(latency=0.0) as url:
        for rule in ("best_local", "best_joint", "checked_local"):
            rc = main(["eval", "--preset", "fov360_h10_r5", "--method", "samalm", "--cases",
                       "0:1", "--llm", url, "--out", str(out), "--label", rule, "--set",
                       f"critic.bound_commit={rule}", "--render", "none", "--no-progress"])
            assert rc == 0
    recs = {rule: read_record(out / "fov360_h10_r5" / rule / "case-0.msgpack")
            for rule in ("best_local", "best_joint", "checked_local")}
    assert recs["best_joint"].config["critic"]["bound_commit"] == "best_joint"
    hit, agree = _best_joint_agreement(recs["best_joint"])
    assert hit > 0 and agree == hit
    hit, agree = _best_joint_agreement(recs["best_local"])
    assert hit > 0 and agree < hit
    # checked: the leader scored the best local proposals' joint action once more at the bound
    checks = {rule: [d["rounds_trace"].get("bound_check") for d in rec.decisions
                     if (d.get("rounds_trace") or {}).get("stop_reason") == "round_limit"]
              for rule, rec in recs.items()}
    assert checks["checked_local"] and all(isinstance(q, float) for q in checks["checked_local"])
    assert set(checks["best_local"]) == set(checks["best_joint"]) == {None}
