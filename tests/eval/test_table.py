"""Table arithmetic against hand-computed figures (records with known outcomes)."""

from __future__ import annotations

import json

import pytest

from samalm.eval.summary import EpisodeSummary, decision_figures, step_series, summarize
from samalm.eval.table import aggregate, csv_text, json_payload, markdown, preset_title, wilson


def test_wilson_hand_computed() -> None:
    # p = 0.5, n = 10, z = 1.95996: centre 0.5, half-width 1.41601 * sqrt(0.0346036) = 0.263406
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.236594, abs=1e-6)
    assert hi == pytest.approx(0.763406, abs=1e-6)
    # 0 of 10: centre = half = (z^2 / 2n) / (1 + z^2 / n) = 0.1920729 / 1.3841459 = 0.1387664
    lo, hi = wilson(0, 10)
    assert lo == 0.0
    assert hi == pytest.approx(0.277533, abs=2e-6)
    lo, hi = wilson(10, 10)
    assert (lo, hi) == (pytest.approx(1 - 0.277533, abs=2e-6), 1.0)
    # 1 of 2: the textbook interval [0.0945, 0.9055]
    lo, hi = wilson(1, 2)
    assert (round(lo, 4), round(hi, 4)) == (0.0945, 0.9055)
    assert wilson(0, 0) == (0.0, 1.0)


def _s(case: int, **kw) -> EpisodeSummary:
    return EpisodeSummary(case=case, seed=case, status=kw.pop("status", "completed"), **kw)


def _four() -> list[EpisodeSummary]:
    return [
        _s(0, success=True, nav_time=10.0, social_score=80.0, discomfort_frequency=0.1, steps=40,
           llm_calls=120, prompt_tokens=1000, completion_tokens=200, requery_rounds=4,
           fallbacks=1),
        _s(1, success=True, nav_time=14.0, social_score=60.0, discomfort_frequency=0.3, steps=56,
           llm_calls=168, prompt_tokens=1400, completion_tokens=400, requery_rounds=0),
        _s(2, collision=True, social_score=0.0, discomfort_frequency=0.5, steps=20,
           llm_calls=60, prompt_tokens=600, completion_tokens=100, fallbacks=3),
        _s(3, status="crashed", crashed=True, error="boom"),
    ]


def test_aggregate_known_outcomes() -> None:
    row = aggregate("fov90_h5_r3", "samalm", _four(), method="samalm", profile="enhanced",
                    model="m")
    assert row.episodes == 4 and row.successes == 2
    assert row.success_rate == 0.5
    lo, hi = wilson(2, 4)
    assert (row.sr_ci_low, row.sr_ci_high) == (pytest.approx(lo), pytest.approx(hi))
    assert row.social_score == pytest.approx((80 + 60 + 0 + 0) / 4)
    assert row.collision_rate == 0.25 and row.timeout_rate == 0.0 and row.crashed == 1
    assert row.nav_time == pytest.approx(12.0)  # successful episodes only
    assert row.discomfort_frequency == pytest.approx(0.3)  # the crashed one reports none
    steps = 40 + 56 + 20
    assert row.steps == steps
    assert row.llm_calls_per_step == pytest.approx(348 / steps)
    assert row.tokens_per_step == pytest.approx((1200 + 1800 + 700) / steps)
    assert row.requery_rounds_per_step == pytest.approx(4 / steps)
    assert row.fallbacks_per_step == pytest.approx(4 / steps)
    assert row.cases == [0, 1, 2, 3]


def test_markdown_layout_and_profile_title() -> None:
    rows = [
        aggregate("fov90_h5_r3", "samalm", _four(), method="samalm", profile="enhanced",
                  model="m"),
        aggregate("fov360_h5_r3", "samalm", _four()[:2], method="samalm", profile="enhanced",
                  model="m"),
        aggregate("fov90_h5_r3", "goal", [_s(0, timeout=True)], method="goal", profile="",
                  model=""),
        aggregate("fov90_h5_r3", "ablation", _four()[:1], method="ablation", profile="enhanced",
                  model="m"),
    ]
    md = markdown(rows)
    lines = md.splitlines()
    assert "profile: enhanced" in lines[0]
    assert lines[2] == ("| Method | SR 90° 5&3 | SR 360° 5&3 | SS 90° 5&3 | SS 360° 5&3 |")
    body = [ln for ln in lines[4:8]]
    # Table I order: baselines, ablation, ours, then the references
    assert body[0] == "| ablation | 100 |  | 80 |  |"
    assert body[1] == "| samalm | 50 | 100 | 35 | 70 |"
    assert body[2] == "| goal | 0 |  | 0 |  |"
    assert "| samalm | 90° 5&3 | 4 | 50.0 | [15.0, 85.0] | 35.0 | 25.0 | 0.0 | 1 |" in md
    assert preset_title("fov360_h10_r5") == "360° 10&5"


def test_csv_and_json_line() -> None:
    row = aggregate("fov90_h5_r3", "samalm", _four(), method="samalm", profile="enhanced",
                    model="m")
    text = csv_text([row]).splitlines()
    header = text[0].split(",")
    values = dict(zip(header, text[1].split(","), strict=True))
    assert values["success_rate"] == "0.5" and values["episodes"] == "4"
    payload = json.loads(json.dumps(json_payload([row])))
    assert payload["episodes"] == 4 and payload["success_rate"] == 0.5
    assert payload["social_score"] == 35.0 and payload["collision_rate"] == 0.25
    assert payload["timeout_rate"] == 0.0 and payload["rows"][0]["label"] == "samalm"
    two = json_payload([row, row])
    assert "episodes" not in two and len(two["rows"]) == 2


def test_summarize_plain_record_and_crash() -> None:
    rec = {
        "seed": 7, "status": "completed", "error": "",
        "steps": [{}] * 41,
        "events": [{"kind": "arrival"}, {"kind": "missing_command"}],
        "metrics": {"success": True, "collision": False, "timeout": False, "nav_time": 10.0,
                    "path_length": 12.5, "min_human_distance": 0.7,
                    "discomfort_frequency": 0.05, "social_score": 77.0},
        "decisions": [
            {"step": 0, "llm_calls": 3, "prompt_tokens": 300, "completion_tokens": 60,
             "rounds": 1, "fallbacks": 0, "z": 95.0, "omega": 0.99},
            {"step": 1, "llm_calls": 5, "prompt_tokens": 500, "completion_tokens": 100,
             "rounds": 3, "fallbacks": 1, "z": 88.0, "omega": 0.9},
        ],
    }
    s = summarize(rec, case=7)
    assert (s.success, s.steps, s.social_score, s.nav_time) == (True, 40, 77.0, 10.0)
    assert (s.llm_calls, s.tokens, s.rounds, s.requery_rounds, s.fallbacks) == (8, 960, 4, 2, 1)
    assert s.missing_commands == 1
    crashed = summarize({"seed": 3, "status": "crashed", "error": "x", "metrics": None,
                         "steps": [{}]}, case=3)
    assert crashed.crashed and not crashed.success and crashed.social_score == 0.0


def _actor(p: int, c: int, fallback: str | None = None) -> dict:
    return {"action": [0.1, 0.0], "ok": fallback is None, "fallback_used": fallback,
            "answer_text": "{}", "prompt_tokens": p, "completion_tokens": c, "latency_s": 0.5}


def test_decision_figures_from_runtime_traces() -> None:
    """The trace shape of samalm.runtime.leader/sim_node, figures hand-counted."""
    samalm_step = {
        "step": 4, "method": "samalm",
        "rounds": [
            {"round": 0, "requested": [0, 1, 2], "missed": [2], "entries": [
                {"robot": 0, "actor": _actor(100, 20)},
                {"robot": 1, "actor": _actor(110, 0, "safe_heading"),
                 "critic": {"mode": "hybrid", "messages": [{"role": "user"}],
                            "answer_text": "x"}},
            ]},
            {"round": 1, "requested": [1], "missed": [], "entries": [
                {"robot": 1, "actor": _actor(130, 25)},
            ]},
        ],
        "rounds_trace": {"rounds": [{"index": 0, "z": 61.5, "omega": 0.98},
                                    {"index": 1, "z": 93.0, "omega": 0.97}],
                         "stop_reason": "threshold", "z": 93.0},
        "commands": {"0": {"source": "decision"}, "1": {"source": "decision+shield"}},
        "sim_fallback": [2],
    }
    central_step = {
        "step": 5, "method": "centralized",
        "rounds": [{"round": 0, "requested": [0, 1], "missed": [], "entries": [
            {"robot": 0}, {"robot": 1}]}],
        "central": {"actor": _actor(150, 30), "actions": {"0": [0, 0], "1": [0, 0]},
                    "fallbacks": {"1": "hold"}},
    }
    sim_only = {"step": 6, "commands": {}, "sim_fallback": [], "missing": []}
    f = decision_figures([samalm_step, central_step, sim_only, "garbage"])
    assert f["decision_steps"] == 4
    assert f["rounds"] == 3 and f["requery_rounds"] == 1  # 2 rounds, then 1 round, then none
    # actor calls 0, 1, 1 again, the hybrid critic of 1, the centralized call
    assert f["llm_calls"] == 5
    # the centralized call's tokens are the first robot's share times the 2 robots
    assert f["prompt_tokens"] == 100 + 110 + 130 + 2 * 150
    assert f["completion_tokens"] == 20 + 0 + 25 + 2 * 30
    assert f["fallbacks"] == 2  # robot 1's actor, robot 1 in the centralized answer
    assert f["deadline_misses"] == 2  # robot 2 missed round 0 and the step
    assert f["shield_interventions"] == 1
    assert f["stop_reasons"] == {"threshold": 1}
    [p1, p2, p3] = step_series({"decisions": [samalm_step, central_step, sim_only]})
    assert (p1.step, p1.z, p1.omega, p1.rounds, p1.requery_rounds) == (4, 93.0, 0.97, 2, 1)
    assert p1.round_z == [61.5, 93.0]
    assert (p2.z, p2.rounds, p3.rounds) == (None, 1, 0)
    # a trace with explicit totals wins over walking it
    assert decision_figures([{"llm_calls": 7, "prompt_tokens": 9}])["llm_calls"] == 7


def test_failed_actor_calls_counted_by_kind_and_told_in_one_line() -> None:
    from samalm.eval.summary import llm_failure_note

    def failed(kind: str) -> dict:
        return {**_actor(0, 0, "safe_heading"), "error_kind": kind, "error": kind}

    step = {"rounds": [{"round": 0, "requested": [0, 1, 2], "missed": [], "entries": [
        {"robot": 0, "actor": failed("connect")}, {"robot": 1, "actor": failed("timeout")},
        {"robot": 2, "actor": _actor(10, 2)}]}]}
    central_failed = {"rounds": [], "central": {"actor": failed("http"), "actions": {},
                                                "fallbacks": {"0": "safe_heading"}}}
    # the call answered, without robot 0: its fallback is not a failed call
    central_missing = {"rounds": [], "central": {"actor": failed("missing"), "actions": {},
                                                 "fallbacks": {"0": "safe_heading"}}}
    f = decision_figures([step, step, central_failed, central_missing])
    assert f["llm_failures"] == {"connect": 2, "timeout": 2, "http": 1}
    assert f["llm_calls"] == 8
    assert summarize({"seed": 0, "decisions": [step]}).llm_failures == {"connect": 1,
                                                                       "timeout": 1}
    assert llm_failure_note(f["llm_calls"], f["llm_failures"]) == (
        "5 of the run's 8 LLM calls failed (connect 2, timeout 2, http 1); each was the "
        "robot's fallback velocity")
    assert llm_failure_note(8, {}) is None
    import doctest

    import samalm.eval.summary

    result = doctest.testmod(samalm.eval.summary)
    assert result.attempted > 0 and result.failed == 0


def test_episode_listing_names_each_outcome() -> None:
    from samalm.eval.table import episodes_markdown, outcome

    cases = [_s(0, success=True, nav_time=9.5, social_score=71.0, steps=38),
             _s(1, collision=True, collision_human=True),
             _s(2, timeout=True),
             _s(3, status="crashed", crashed=True, error="simulator exited with status -9"),
             _s(4, status="aborted", crashed=True)]
    assert [outcome(s) for s in cases] == ["success", "collision-human", "timeout", "crashed",
                                           "aborted"]
    text = episodes_markdown("p/samalm", cases)
    assert "| 0 | success | 38 | 9.50 | 71.0 |" in text
    assert "simulator exited with status -9" in text


def test_same_variant_from_two_roots_gets_two_rows() -> None:
    from samalm.eval.table import row_grid

    a = aggregate("fov90_h5_r3", "samalm", _four(), method="samalm", profile="enhanced",
                  model="m", source="/runs/a")
    b = aggregate("fov90_h5_r3", "samalm", _four()[:2], method="samalm", profile="enhanced",
                  model="m", source="/runs/b")
    c = aggregate("fov90_h5_r3", "samalm", _four(), method="samalm", profile="enhanced",
                  model="other", source="/runs/c")
    _, grid = row_grid([a, b])
    assert [name for name, _ in grid] == ["samalm [/runs/a]", "samalm [/runs/b]"]
    _, grid = row_grid([a, c])
    assert [name for name, _ in grid] == ["samalm (m)", "samalm (other)"]


def test_mcnemar_exact_hand_computed() -> None:
    from samalm.eval.table import mcnemar_exact

    assert mcnemar_exact(5, 0) == 0.0625  # 2 * (1/2)^5
    assert mcnemar_exact(3, 1) == 0.625  # 2 * (C(4,0) + C(4,1)) / 16
    assert mcnemar_exact(2, 2) == 1.0
    assert mcnemar_exact(0, 0) == 1.0


def test_paired_comparison_on_common_cases() -> None:
    from samalm.eval.table import paired

    def rows_for(method: str, wins: set[int], cases: range) -> object:
        return aggregate("fov90_h5_r3", method,
                         [_s(k, success=k in wins) for k in cases], method=method,
                         profile="enhanced", model="m")

    sam = rows_for("samalm", {0, 1, 2, 5}, range(8))
    abl = rows_for("ablation", {2, 3}, range(6))  # only cases 0..5 in common
    [q] = paired([sam, abl])
    assert (q.a, q.b, q.cases) == ("samalm", "ablation", 6)
    assert (q.both, q.only_a, q.only_b, q.neither) == (1, 3, 1, 1)
    assert q.p_value == 0.625
