"""Answer parsing: what is a valid answer and what is a parse failure (pure, no I/O)."""

from __future__ import annotations

import pytest

from samalm.errors import LLMParseError
from samalm.llm.answers import (
    ActorAnswer,
    CentralAnswer,
    CriticAnswer,
    answer_schema,
)
from samalm.llm.parse import first_json_object, parse_answer, salvage_truncated


def test_clean_answer_and_missing_reasoning_default():
    p = parse_answer('{"vx": 0.5, "vy": -1}', ActorAnswer)
    assert (p.value.vx, p.value.vy, p.value.reasoning, p.how) == (0.5, -1.0, "", "json")


@pytest.mark.parametrize("text", [
    '{"vx": NaN, "vy": 0}',
    '{"vx": 1e999, "vy": 0}',
    '{"vx": Infinity, "vy": 0}',
    '{"vx": "0.5", "vy": 0}',          # a string is not a number
    '{"vx": true, "vy": 0}',           # nor is a bool
    '{"vx": 0.5}',                     # missing vy
    '{"vx": 0.5, "vy": 0, "speed": 2}',  # unknown field
    '{"vx": 0.5, "vy": 0',             # truncated, finish_reason "stop"
    "move forward carefully",
    "",
    "[0.5, 0.2]",
])
def test_parse_failures(text):
    with pytest.raises(LLMParseError):
        parse_answer(text, ActorAnswer)


def test_prose_around_json_is_extracted():
    p = parse_answer('Sure! {"vx": 1, "vy": 2, "reasoning": "a {brace} inside"} ok?', ActorAnswer)
    assert (p.value.vx, p.value.vy, p.value.reasoning, p.how) == (1.0, 2.0, "a {brace} inside",
                                                                  "extracted")


def test_first_json_object_skips_unbalanced_prefix():
    assert first_json_object('x { y {"a": "}"} z') == '{"a": "}"}'
    assert first_json_object("no braces") is None


@pytest.mark.timeout(60)  # a hang guard: unbounded, the flood below scans for ~10 minutes
def test_a_brace_flood_is_a_parse_failure_not_a_hang():
    # A small model in a repetition loop can answer "{{{{...": every '{' that never closes
    # costs a scan to the end of the text, so the search for an object gives up after
    # SCAN_BUDGET characters instead of trying all 60 000 starts.
    flood = "{" * 60_000 + '{"vx": 1, "vy": 2}'
    assert first_json_object(flood) is None
    with pytest.raises(LLMParseError, match="not valid JSON"):
        parse_answer(flood, ActorAnswer)
    # within the budget the object after unbalanced braces is still found
    assert first_json_object("{ " * 3 + "y" * 60_000 + '{"vx": 1, "vy": 2}') == \
        '{"vx": 1, "vy": 2}'
    assert first_json_object("{ {" + '{"a": 1}', budget=15) is None  # 11 + 9 characters before it
    assert first_json_object("{ {" + '{"a": 1}', budget=25) == '{"a": 1}'


def test_salvage_only_when_cut_by_length_and_numbers_complete():
    cut = '{"vx": 0.5, "vy": 0.25, "reasoning": "the human is cl'
    with pytest.raises(LLMParseError):
        parse_answer(cut, ActorAnswer)  # not marked truncated: a failure
    p = parse_answer(cut, ActorAnswer, truncated=True)
    assert (p.value.vx, p.value.vy, p.how) == (0.5, 0.25, "salvaged")
    # vy may be cut inside its digits: not salvaged
    assert salvage_truncated('{"vx": 0.5, "vy": 0.2', ActorAnswer) is None
    with pytest.raises(LLMParseError):
        parse_answer('{"vx": 0.5, "vy": 0.2', ActorAnswer, truncated=True)


def test_huge_text_refused():
    with pytest.raises(LLMParseError, match="too long"):
        parse_answer("x" * 70_000, ActorAnswer)


def test_schemas_put_numbers_first_and_are_strict():
    s = answer_schema(ActorAnswer)
    assert list(s["properties"]) == ["vx", "vy", "reasoning"]
    assert s["required"] == ["vx", "vy", "reasoning"]
    assert s["additionalProperties"] is False
    assert s["properties"]["reasoning"]["maxLength"] == 120
    assert "default" not in s["properties"]["reasoning"]
    c = answer_schema(CriticAnswer)
    assert list(c["properties"]) == ["score", "reason"]
    central = answer_schema(CentralAnswer)
    assert "$ref" not in str(central) and "$defs" not in central
    item = central["properties"]["actions"]["items"]
    assert list(item["properties"]) == ["id", "vx", "vy"]
    assert item["additionalProperties"] is False


def test_central_answer_nested_nan_is_failure():
    with pytest.raises(LLMParseError):
        parse_answer('{"actions": [{"id": 0, "vx": NaN, "vy": 0}]}', CentralAnswer)
    ok = parse_answer('{"actions": [{"id": 0, "vx": 0.1, "vy": 0}]}', CentralAnswer)
    assert ok.value.actions[0].id == 0
