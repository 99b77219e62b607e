"""What a hosted API answers that a local server does not, over real HTTP against the fake
LLM server (TEST DOUBLE): parameters refused as OpenAI's reasoning models refuse them (the
o-series, GPT-5; ``--params reasoning`` answers with OpenAI's error bodies), answers cut while
reasoning, and rate limits that say how long to wait (the ``ratelimit`` fault).
"""

from __future__ import annotations

import json
import time

import pytest

from samalm.deadline import Deadline
from samalm.errors import LLMHTTPError
from samalm.llm.answers import ActorAnswer
from samalm.llm.client import LLMClient, LLMNoText
from samalm.sim.records import read_record
from tests.helpers.llm_servers import fake_llm_server, fake_script, fake_stats
from tests.llm.conftest import llm_cfg, samalm_up_on

MSGS = [{"role": "user", "content": "Answer with a velocity."}]


@pytest.mark.parametrize("http", ["aiohttp", "httpcore"])
async def test_a_reasoning_model_gets_max_completion_tokens_and_no_temperature(http):
    with fake_llm_server(params="reasoning") as url:
        async with LLMClient(llm_cfg(url, http=http, max_tokens=64, retries=0),
                             name="r0") as first:
            done = await first.complete(MSGS, ActorAnswer, Deadline.after(5))
            stats = first.stats
        sent = fake_stats(url)
        # another client of this process (a robot's critic, the next episode's actor) sends
        # the changed body at once
        async with LLMClient(llm_cfg(url, http=http, max_tokens=64), name="r1") as second:
            again = await second.complete(MSGS, ActorAnswer, Deadline.after(5))
            adapted_again = second.stats.param_adaptations
        after = fake_stats(url)
    assert done.value is not None and again.value is not None
    # two refusals (max_tokens, then temperature), each sent again at once: no retry spent
    assert (stats.param_adaptations, stats.retries, stats.ok) == (2, 0, 1)
    assert sent["param_refusals"] == 2 and sent["chat_requests"] == 3
    body = sent["last_request"]
    assert body["max_completion_tokens"] == 64 and "max_tokens" not in body
    assert "temperature" not in body and body["seed"] == 0
    assert adapted_again == 0 and after["param_refusals"] == 2 and after["chat_requests"] == 4


async def test_a_strict_mode_that_refuses_length_limits_keeps_the_schema_without_them():
    # Such a refusal names response_format; before, the client took it for the dialect's and
    # went on to json_object (an extra "schema" key on OpenAI), then to no schema at all.
    with fake_llm_server(params="strict_schema") as url:
        async with LLMClient(llm_cfg(url, retries=0), name="r0") as client:
            done = await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            again = await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            stats, dialect = client.stats, client.dialect
        sent = fake_stats(url)
    assert done.value is not None and again.value is not None
    assert done.adapted == ("no_length_limits",) and done.dialect == "json_schema"
    assert (stats.param_adaptations, stats.dialect_switches, stats.retries) == (1, 0, 0)
    assert dialect == "json_schema" and sent["param_refusals"] == 1
    assert sent["chat_requests"] == 3
    spec = sent["last_request"]["response_format"]["json_schema"]
    assert spec["strict"] is True and "maxLength" not in json.dumps(spec)
    assert spec["schema"]["properties"]["reasoning"] == {"type": "string"}


async def test_an_answer_cut_while_reasoning_is_one_error_that_says_why():
    # the limit ran out in the reasoning: the same call again would be cut the same way
    with fake_llm_server(params="reasoning", reasoning_tokens=200) as url:
        async with LLMClient(llm_cfg(url, max_tokens=96, retries=2), name="r0") as client:
            with pytest.raises(LLMNoText) as info:
                await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            failures, retries = dict(client.stats.failures), client.stats.retries
        async with LLMClient(llm_cfg(url, max_tokens=400), name="r1") as roomy:
            done = await roomy.complete(MSGS, ActorAnswer, Deadline.after(5))
        sent = fake_stats(url)
    assert str(info.value) == ("cut at the token limit before any text (96 of 96 tokens were "
                               "reasoning): raise llm.max_tokens")
    assert failures == {"no_text": 1} and retries == 0
    assert done.value is not None and done.completion_tokens > 200  # reasoning counted in
    assert sent["chat_requests"] == 2 + 1 + 1  # two refusals, the cut call once, the roomy one


def test_samalm_up_on_a_reasoning_model_runs_on_its_answers(tmp_path):
    # Before, every call of such a run was an HTTP 400 and every robot drove on its fallback.
    with fake_llm_server(params="reasoning") as url:
        proc, summary = samalm_up_on(url + "/v1", tmp_path / "up")
        sent = fake_stats(url)
    calls = summary["llm_calls"]
    assert calls > 0 and summary["llm_failures"] == {}
    # each of the 3 robot processes learns the two changes once, on its first call
    assert sent["param_refusals"] == 2 * 3
    assert sent["chat_requests"] == calls + sent["param_refusals"]
    # and the run says that its answers were not greedy: at the end, and in every call's record
    assert summary["llm_adapted"] == {"max_completion_tokens": calls, "no_temperature": calls}
    assert (f"samalm up: warning: the endpoint refused llm.temperature, so {calls} of the run's "
            f"{calls} LLM calls were sampled at its default temperature: not greedy, not "
            "repeatable") in proc.stderr
    record = read_record(tmp_path / "up" / "episode_0.msgpack")
    actors = [e["actor"] for d in record.decisions for r in d["rounds"] for e in r["entries"]]
    assert actors and all(a["adapted"] == ["max_completion_tokens", "no_temperature"]
                          for a in actors)


def test_param_compat_and_retry_after_docstring_examples() -> None:
    import doctest

    from samalm.llm import fake, param_compat, retry_after

    result = doctest.testmod(param_compat)
    assert result.attempted >= 6 and result.failed == 0
    result = doctest.testmod(retry_after)
    assert result.attempted >= 4 and result.failed == 0
    result = doctest.testmod(fake)  # _reasoning_refusal among them
    assert result.attempted >= 2 and result.failed == 0


async def test_a_rate_limit_is_waited_out_as_the_server_asks(fresh_fake):
    # OpenAI's 429 carries retry-after-ms (0.3 s here); the client's own backoff is 50 ms,
    # which would spend its one retry inside the limit's window
    fake_script(fresh_fake, ["ratelimit"])
    async with LLMClient(llm_cfg(fresh_fake, retries=1), name="r0") as client:
        t0 = time.monotonic()
        done = await client.complete(MSGS, ActorAnswer, Deadline.after(5))
        waited = time.monotonic() - t0
        retries = client.stats.retries
    assert done.value is not None and done.attempts == 2 and retries == 1
    assert waited >= 0.3  # the asked-for wait, never less


async def test_a_rate_limit_that_outlasts_the_budget_fails_at_once():
    with fake_llm_server(retry_after_s=30.0) as url:
        fake_script(url, ["ratelimit"])
        async with LLMClient(llm_cfg(url, retries=3), name="r0") as client:
            t0 = time.monotonic()
            with pytest.raises(LLMHTTPError) as info:
                await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            spent = time.monotonic() - t0
        sent = fake_stats(url)
    assert info.value.status == 429 and "the server asks to wait 30 s, more than the call's" \
        in str(info.value)
    assert sent["chat_requests"] == 1 and spent < 4.0  # no retry, no sleep into the budget


def test_an_eval_on_a_reasoning_model_says_its_answers_were_not_greedy(tmp_path, capsys):
    # samalm eval, centralized (one call per decision): the table's row came from sampled
    # answers, and the end of the command says so
    from samalm.cli import main

    with fake_llm_server(params="reasoning") as url:
        rc = main(["eval", "--preset", "fov90_h5_r3", "--method", "centralized", "--cases", "0:1",
                   "--llm", url, "--out", str(tmp_path / "runs"), "--no-progress", "--set",
                   'llm.model="samalm-fake"', "--set", "sim.time_limit=0.75"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "samalm eval: warning: the endpoint refused llm.temperature, so " in err
    assert "(each call's record says so: actor.adapted)" in err and "LLM calls failed" not in err
