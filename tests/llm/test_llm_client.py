"""LLMClient against the fake server (TEST DOUBLE) over real HTTP: every failure kind."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import textwrap
import time

import msgspec
import pytest

from samalm.deadline import Deadline
from samalm.errors import (
    ConfigError,
    LLMConnectError,
    LLMHTTPError,
    LLMParseError,
    LLMTimeout,
)
from samalm.llm import client as client_mod
from samalm.llm.answers import ActorAnswer, CriticAnswer
from samalm.llm.client import LLMClient, LLMDropped, endpoint_url, response_format
from samalm.llm.embedded import free_port
from tests.helpers.llm_servers import fake_llm_server, fake_script, fake_stats
from tests.llm import conftest
from tests.llm.conftest import llm_cfg

MSGS = [
    {"role": "system", "content": "You steer a robot."},
    {"role": "user", "content": "self: position (0.00, 0.00), goal (3.00, 4.00)\n"
                                "preferred speed 1.00 m/s\nsafer velocity: (0.30, -0.40)"},
]


@pytest.fixture(autouse=True, params=["aiohttp", "httpcore"])
def http_stack(request, monkeypatch):
    """Every test here runs on both HTTP stacks under httpx (``llm.http``)."""
    monkeypatch.setattr(sys.modules[__name__], "llm_cfg",
                        lambda url="", **kw: conftest.llm_cfg(url, **{"http": request.param,
                                                                     **kw}))
    return request.param


@pytest.fixture(autouse=True)
def _forget_dialects():
    client_mod._DETECTED.clear()
    yield
    client_mod._DETECTED.clear()


async def _call(url, *, answer=ActorAnswer, budget=5.0, **cfg):
    async with LLMClient(llm_cfg(url, **cfg), name="r0") as c:
        done = await c.complete(MSGS, answer, Deadline.after(budget))
        return done, c.stats


async def _fail(url, exc_type, *, budget=5.0, **cfg):
    async with LLMClient(llm_cfg(url, **cfg), name="r0") as c:
        with pytest.raises(exc_type) as info:
            await c.complete(MSGS, ActorAnswer, Deadline.after(budget))
        return info.value, c.stats


# --- answers and dialects -------------------------------------------------------------------


async def test_valid_answer_copies_safer_velocity_and_counts_tokens(fresh_fake):
    done, stats = await _call(fresh_fake, dialect="json_schema")
    assert (done.value.vx, done.value.vy) == (0.3, -0.4)
    assert done.how == "json" and done.attempts == 1 and done.dialect == "json_schema"
    assert done.prompt_tokens > 0 and done.completion_tokens > 0
    assert stats.calls == 1 and stats.ok == 1 and stats.failures == {}
    assert stats.prompt_tokens == done.prompt_tokens and len(stats.latencies) == 1
    assert stats.p50 == stats.latencies[0]


def test_stats_keep_the_latest_latencies_only():
    """A robot calls its LLM every step for as long as it runs: the latencies kept for p50
    are the latest 1 000 to 2 000, not one float per call forever."""
    from samalm.llm.client import LATENCY_WINDOW, LLMStats

    stats = LLMStats()
    for i in range(10 * LATENCY_WINDOW + 7):
        stats.add_latency(float(i))
    assert LATENCY_WINDOW <= len(stats.latencies) <= 2 * LATENCY_WINDOW
    assert stats.latencies[-1] == 10 * LATENCY_WINDOW + 6  # the newest kept, in order
    assert stats.latencies == sorted(stats.latencies)
    assert stats.p50 > 8 * LATENCY_WINDOW  # the median of recent calls, not of all


async def test_request_bodies_of_both_dialects(fresh_fake):
    await _call(fresh_fake, dialect="json_schema")
    rf = fake_stats(fresh_fake)["last_request"]["response_format"]
    assert rf["type"] == "json_schema" and rf["json_schema"]["strict"] is True
    assert rf["json_schema"]["name"] == "actoranswer"
    assert list(rf["json_schema"]["schema"]["properties"]) == ["vx", "vy", "reasoning"]
    await _call(fresh_fake, dialect="json_object")
    body = fake_stats(fresh_fake)["last_request"]
    assert body["response_format"]["type"] == "json_object"
    assert body["response_format"]["schema"]["required"] == ["vx", "vy", "reasoning"]
    assert body["model"] == "samalm-fake" and body["temperature"] == 0.0
    await _call(fresh_fake, dialect="none")
    assert "response_format" not in fake_stats(fresh_fake)["last_request"]


def test_response_format_shapes():
    assert response_format("none", ActorAnswer) is None
    assert response_format("json_object", CriticAnswer)["schema"]["required"] == [
        "score", "reason"]


async def test_auto_falls_back_to_json_object_once_and_remembers():
    with fake_llm_server(dialect="json_object") as url:
        async with LLMClient(llm_cfg(url, dialect="auto"), name="r0") as c:
            d1 = await c.complete(MSGS, ActorAnswer, Deadline.after(5))
            d2 = await c.complete(MSGS, ActorAnswer, Deadline.after(5))
            assert c.stats.dialect_switches == 1 and c.dialect == "json_object"
            assert c.stats.retries == 0 and c.stats.failures == {}
        # a second client of the same endpoint starts with what was found
        async with LLMClient(llm_cfg(url, dialect="auto"), name="r1") as c2:
            await c2.complete(MSGS, ActorAnswer, Deadline.after(5))
            assert c2.stats.dialect_switches == 0
        assert fake_stats(url)["response_formats"] == [
            "json_schema", "json_object", "json_object", "json_object"]
    assert d1.attempts == 1 and d1.dialect == "json_object" and d2.value.vx == 0.3


async def test_auto_keeps_json_schema_where_it_is_accepted():
    with fake_llm_server(dialect="json_schema") as url:
        done, stats = await _call(url, dialect="auto")
        assert done.dialect == "json_schema" and stats.dialect_switches == 0


async def test_explicit_dialect_rejected_is_an_http_error_not_a_switch():
    with fake_llm_server(dialect="json_object") as url:
        err, stats = await _fail(url, LLMHTTPError, dialect="json_schema")
        assert err.status == 500 and stats.dialect_switches == 0
        assert stats.failures == {"http": 1}


# --- failure kinds ----------------------------------------------------------------------------


@pytest.mark.parametrize("fault", ["garbage", "truncated", "nan", "inf", "wrongtype",
                                   "bigbody", "badbody"])
async def test_parse_failures(fresh_fake, fault):
    fake_script(fresh_fake, [fault])
    err, stats = await _fail(fresh_fake, LLMParseError)
    assert err.kind == "parse" and stats.failures == {"parse": 1} and stats.ok == 0


async def test_a_model_list_over_the_cap_is_a_parse_failure():
    # readiness checks read /v1/models under the chat answers' cap (MAX_RESPONSE_BYTES), so a
    # server answering it with megabytes costs a clear error, not the deadline's memory
    with fake_llm_server(fault="bigbody") as url:
        async with LLMClient(llm_cfg(url), name="r0") as c:
            with pytest.raises(LLMParseError, match="response larger than 1000000 bytes"):
                await c.list_models(Deadline.after(10))


async def test_prose_is_extracted_and_counted(fresh_fake):
    fake_script(fresh_fake, ["prose"])
    done, stats = await _call(fresh_fake)
    assert done.how == "extracted" and stats.extracted == 1 and done.value.vx == 0.3


async def test_length_cutoff_inside_reasoning_keeps_the_numbers(fresh_fake):
    fake_script(fresh_fake, ["cutoff"])
    done, stats = await _call(fresh_fake)
    assert done.how == "salvaged" and done.finish_reason == "length"
    assert (done.value.vx, done.value.vy) == (0.3, -0.4) and stats.salvaged == 1


async def test_http_500_is_retried_then_reported(fresh_fake):
    fake_script(fresh_fake, ["http500", "http500"])
    err, stats = await _fail(fresh_fake, LLMHTTPError, retries=1)
    assert err.status == 500 and stats.retries == 1 and stats.failures == {"http": 1}


async def test_retry_cures_a_transient_fault(fresh_fake):
    fake_script(fresh_fake, ["http500", "drop"])
    done, stats = await _call(fresh_fake, retries=2)
    assert done.attempts == 3 and stats.retries == 2 and stats.failures == {}


async def test_http_401_is_not_retried(fresh_fake):
    fake_script(fresh_fake, ["http401"])
    err, stats = await _fail(fresh_fake, LLMHTTPError, retries=3)
    assert err.status == 401 and stats.retries == 0


async def test_http_429_is_retried(fresh_fake):
    fake_script(fresh_fake, ["http429"])
    done, stats = await _call(fresh_fake, retries=1)
    assert done.attempts == 2 and stats.retries == 1


async def test_dropped_connection(fresh_fake):
    fake_script(fresh_fake, ["drop"])
    err, stats = await _fail(fresh_fake, LLMDropped)
    assert err.kind == "dropped" and stats.failures == {"dropped": 1}


async def test_refused_connection_on_a_closed_port():
    url = f"http://127.0.0.1:{free_port()}"
    err, stats = await _fail(url, LLMConnectError, retries=2)
    assert err.kind == "connect" and stats.retries == 2 and stats.failures == {"connect": 1}


async def test_huge_values_are_valid_answers(fresh_fake):
    fake_script(fresh_fake, ["huge"])
    done, _ = await _call(fresh_fake)
    assert (done.value.vx, done.value.vy) == (1e6, -1e6)  # the actor clamps, not the client


# --- deadlines, cancellation, concurrency ----------------------------------------------------


async def test_total_deadline_covers_retries():
    with fake_llm_server(fault="slow", slow_s=30.0) as url:
        t0 = time.monotonic()
        err, stats = await _fail(url, LLMTimeout, budget=0.6, retries=5, timeout_s=20.0)
        elapsed = time.monotonic() - t0
    assert err.kind == "timeout" and stats.failures == {"timeout": 1}
    assert 0.55 <= elapsed < 1.5


async def test_config_timeout_caps_a_longer_deadline():
    with fake_llm_server(fault="slow", slow_s=30.0) as url:
        t0 = time.monotonic()
        await _fail(url, LLMTimeout, budget=30.0, timeout_s=0.4)
        assert time.monotonic() - t0 < 1.3


async def test_expired_deadline_fails_without_a_request(fresh_fake):
    before = fake_stats(fresh_fake)["chat_requests"]
    async with LLMClient(llm_cfg(fresh_fake), name="r0") as c:
        with pytest.raises(LLMTimeout):
            await c.complete(MSGS, ActorAnswer, Deadline.after(0.0))
    assert fake_stats(fresh_fake)["chat_requests"] == before


async def test_cancellation_closes_the_request():
    with fake_llm_server(fault="slow", slow_s=30.0) as url:
        async with LLMClient(llm_cfg(url, timeout_s=30.0), name="r0") as c:
            task = asyncio.create_task(c.complete(MSGS, ActorAnswer, Deadline.after(30)))
            for _ in range(100):  # wait until the server holds the request
                await asyncio.sleep(0.02)
                if fake_stats(url)["in_flight"] == 1:
                    break
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
        for _ in range(100):
            if fake_stats(url)["aborted"] == 1:
                break
            await asyncio.sleep(0.02)
        s = fake_stats(url)
    assert s["aborted"] == 1 and s["in_flight"] == 0


async def test_concurrent_calls_run_in_parallel():
    with fake_llm_server(latency=0.4) as url:
        async with LLMClient(llm_cfg(url), name="r0") as c:
            t0 = time.monotonic()
            done = await asyncio.gather(*(c.complete(MSGS, ActorAnswer, Deadline.after(5))
                                          for _ in range(5)))
            elapsed = time.monotonic() - t0
        assert fake_stats(url)["max_in_flight"] == 5
    assert len(done) == 5 and elapsed < 1.6  # 5 x 0.4 s in series would be 2 s
    assert c.stats.ok == 5 and len(c.stats.latencies) == 5


async def test_a_server_with_slots_answers_in_waves_in_arrival_order():
    # `samalm llm fake --slots 2`: 5 calls of 0.3 s come back in three waves of at most two.
    with fake_llm_server(latency=0.3, slots=2) as url:
        async with LLMClient(llm_cfg(url), name="r0") as c:
            await c.complete(MSGS, ActorAnswer, Deadline.after(10))
            assert fake_stats(url)["max_waiting"] == 0  # a free slot: no wait counted
            t0 = time.monotonic()
            order: list[int] = []

            async def call(i: int) -> float:
                await asyncio.sleep(0.05 * i)  # arrive in the order of i
                await c.complete(MSGS, ActorAnswer, Deadline.after(10))
                order.append(i)
                return time.monotonic() - t0

            done = await asyncio.gather(*(call(i) for i in range(5)))
        s = fake_stats(url)
    assert s["max_in_flight"] == 2 and s["max_waiting"] == 3
    assert s["in_flight"] == 0 and s["waiting"] == 0
    assert order == [0, 1, 2, 3, 4]  # first come, first served
    # Waves: the last call waits for two full waves before its own 0.3 s.
    assert done[4] >= 0.9 and done[2] >= 0.6 and min(done) >= 0.3


def test_slots_refuse_a_negative_count_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "samalm.cli", "llm", "fake", "--slots", "-1"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "--slots" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


async def test_a_latency_route_gives_one_base_url_its_own_speed():
    # The fake's /lat/<s> route (`samalm bench step --latencies`): one server, two speeds.
    import doctest

    from samalm.llm import fake

    assert doctest.testmod(fake).attempted > 0 and doctest.testmod(fake).failed == 0
    with fake_llm_server(latency=0.0) as url:
        finished: list[str] = []

        async def call(base: str, name: str) -> float:
            async with LLMClient(llm_cfg(base), name=name) as c:
                t0 = time.monotonic()
                done = await c.complete(MSGS, ActorAnswer, Deadline.after(5))
                finished.append(name)
                assert (done.value.vx, done.value.vy) == (0.3, -0.4)
                return time.monotonic() - t0

        slow, _ = await asyncio.gather(call(url + "/lat/0.5/v1", "slow"), call(url, "fast"))
        assert slow >= 0.5 and finished == ["fast", "slow"]
        err, _ = await _fail(url + "/lat/-1/v1", LLMHTTPError)  # not a latency: no such route
        assert err.status == 404


# --- configuration and secrets ---------------------------------------------------------------


def test_base_url_forms():
    assert endpoint_url("http://h:1") == "http://h:1/v1/chat/completions"
    assert endpoint_url("http://h:1/v1") == "http://h:1/v1/chat/completions"
    # any other path is the base as given, as in the OpenAI SDK (Gemini's OpenAI endpoint)
    assert endpoint_url("http://h:1/v1beta/openai", "models") == "http://h:1/v1beta/openai/models"
    with pytest.raises(ConfigError):
        LLMClient(llm_cfg(""), name="r0")
    with pytest.raises(ConfigError):
        LLMClient(llm_cfg(""), name="r0", base_url="ftp://x")


SECRET = "sk-test-SECRET-4f1c9e"


async def test_api_key_is_sent_and_never_exposed(monkeypatch):
    monkeypatch.setenv("SAMALM_TEST_KEY", SECRET)
    with fake_llm_server(api_key_env="SAMALM_TEST_KEY", env={"SAMALM_TEST_KEY": SECRET}) as url:
        c = LLMClient(llm_cfg(url, api_key_env="SAMALM_TEST_KEY"), name="r0")
        done = await c.complete(MSGS, ActorAnswer, Deadline.after(5))
        assert SECRET not in repr(c)
        assert SECRET not in msgspec.json.encode(c.stats).decode()
        assert SECRET not in msgspec.json.encode(done).decode()
        await c.aclose()
        monkeypatch.delenv("SAMALM_TEST_KEY")
        err, _ = await _fail(url, LLMHTTPError, api_key_env="SAMALM_TEST_KEY")
        assert err.status == 401 and SECRET not in str(err)


async def test_credentials_in_the_url_go_as_basic_auth_and_never_in_its_name(fresh_fake,
                                                                              monkeypatch):
    # a proxy in front of the server that wants user:password (aiohttp refused them in the
    # URL next to an Authorization header: a ValueError out of every call)
    monkeypatch.delenv("SAMALM_LLM_API_KEY", raising=False)
    with_user = fresh_fake.replace("http://", "http://robot%2D7:pw%40x@")
    async with LLMClient(llm_cfg(with_user), name="r0") as c:
        done = await c.complete(MSGS, ActorAnswer, Deadline.after(5))
        models = await c.list_models(Deadline.after(5))
        name = c.url
    assert done.value is not None and models == ["samalm-fake"]
    stats = fake_stats(fresh_fake)
    assert (stats["last_auth_scheme"], stats["last_basic_user"]) == ("Basic", "robot-7")
    assert "pw" not in name and name == fresh_fake + "/v1/chat/completions"
    monkeypatch.setenv("SAMALM_LLM_API_KEY", SECRET)  # two credentials: one line, at once
    with pytest.raises(ConfigError, match=r"user:password in the URL and an API key in "
                                          r"\$SAMALM_LLM_API_KEY") as info:
        LLMClient(llm_cfg(with_user), name="r0")
    assert SECRET not in str(info.value) and "pw" not in str(info.value)


def test_api_key_never_in_logs():
    """Debug logging of successes and every failure kind, in a child process (fresh logging)."""
    with fake_llm_server(api_key_env="K", env={"K": SECRET}) as url:
        script = textwrap.dedent(f"""
            import asyncio
            from samalm.logs import configure_logging
            from samalm.config import LLMConfig
            from samalm.deadline import Deadline
            from samalm.errors import LLMError
            from samalm.llm.answers import ActorAnswer
            from samalm.llm.client import LLMClient
            from tests.helpers.llm_servers import fake_script
            configure_logging("debug", json=True)
            async def main():
                c = LLMClient(LLMConfig(base_url={url!r}, api_key_env="K", retries=1,
                                        timeout_s=2.0), name="r0")
                fake_script({url!r}, ["http500", "garbage", "garbage", "drop", "drop"])
                for _ in range(4):
                    try:
                        await c.complete([{{"role": "user", "content": "hi"}}], ActorAnswer,
                                         Deadline.after(2))
                    except LLMError as e:
                        print("error", e.kind)
                await c.aclose()
            asyncio.run(main())
        """)
        r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                           timeout=60, env={**os.environ, "K": SECRET},
                           cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "llm_call_failed" in r.stderr and "llm_retry" in r.stderr
    assert SECRET not in r.stderr and SECRET not in r.stdout


async def test_the_configured_http_stack_carries_the_calls(fresh_fake, http_stack):
    async with LLMClient(llm_cfg(fresh_fake), name="r0") as c:
        done = await c.complete(MSGS, ActorAnswer, Deadline.after(5))
        transport = type(c._http._transport).__name__
    assert done.value is not None
    assert transport == {"aiohttp": "AiohttpTransport", "httpcore": "AsyncHTTPTransport"}[
        http_stack]


async def test_a_sticky_session_cookie_goes_back_on_the_next_call(fresh_fake):
    """The client skips httpx's per-response cookie work unless a Set-Cookie arrives; a load
    balancer's sticky-session cookie (it keeps a robot's prompt prefix cached on one
    replica) must still go back on the next request."""
    fake_script(fresh_fake, ["none", "cookie"])
    async with LLMClient(llm_cfg(fresh_fake), name="r0") as c:
        await c.complete(MSGS, ActorAnswer, Deadline.after(5))
        assert len(c._http.cookies.jar) == 0  # no Set-Cookie yet: nothing kept
        await c.complete(MSGS, ActorAnswer, Deadline.after(5))
        assert fake_stats(fresh_fake)["last_cookie"] is None  # sent before it was set
        assert dict(c._http.cookies) == {"samalm-fake-replica": "r1"}
        await c.complete(MSGS, ActorAnswer, Deadline.after(5))
    assert fake_stats(fresh_fake)["last_cookie"] == "samalm-fake-replica=r1"


async def test_the_fake_servers_stats_stay_bounded_over_many_requests(fresh_fake):
    """TEST DOUBLE upkeep: a benchmark sends ~10^5 requests to one fake server, and each
    /fake/stats answer carries the response formats seen; only the recent ones are kept."""
    before = fake_stats(fresh_fake)
    async with LLMClient(llm_cfg(fresh_fake), name="r0") as c:
        for _ in range(600):
            await c.complete(MSGS, ActorAnswer, Deadline.after(5))
    after = fake_stats(fresh_fake)
    assert after["chat_requests"] - before["chat_requests"] == 600
    assert 256 <= len(after["response_formats"]) <= 512
    assert set(after["response_formats"]) == {"json_schema"}
