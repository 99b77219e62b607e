"""The LLM client through the environment's proxy (HTTP_PROXY and the rest), over real HTTP.

The proxy is tests/helpers/forward_proxy.py on 127.0.0.1; behind it the fake LLM server
(TEST DOUBLE). The endpoint is named by a host that does not resolve (``llm.samalm.test``):
only a request that went through the proxy reaches the fake, and nothing leaves loopback.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from samalm.config import load_config
from samalm.deadline import Deadline
from samalm.errors import ConfigError, LLMHTTPError
from samalm.llm.answers import ActorAnswer
from samalm.llm.client import LLMClient
from samalm.llm.embedded import free_port, wait_ready
from samalm.llm.endpoint_check import EndpointUnusable, check_endpoints_async, endpoints_of
from samalm.sim.records import read_record
from tests.helpers.forward_proxy import forward_proxy, self_signed_cert, tls_front
from tests.helpers.llm_servers import fake_llm_server, fake_stats
from tests.llm.conftest import llm_cfg

MSGS = [{"role": "user", "content": "Answer with a velocity."}]
PROXY_VARS = ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy",
              "ALL_PROXY", "no_proxy", "NO_PROXY")


@pytest.fixture
def no_proxy_env(monkeypatch):
    for name in PROXY_VARS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delenv("SAMALM_LLM_API_KEY", raising=False)
    return monkeypatch


def _unresolvable(url: str) -> str:
    return url.replace("127.0.0.1", "llm.samalm.test")


@pytest.mark.parametrize("http", ["aiohttp", "httpcore"])
async def test_calls_go_through_the_proxy_the_environment_names(fresh_fake, no_proxy_env, http):
    with forward_proxy() as (proxy_url, seen):
        no_proxy_env.setenv("HTTP_PROXY", proxy_url.replace("http://", "http://lab:pw@"))
        url = _unresolvable(fresh_fake)
        async with LLMClient(llm_cfg(url, http=http), name="r0") as client:
            done = await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            models = await client.list_models(Deadline.after(5))
            via = client.proxy
    host = url.removeprefix("http://")
    assert done.value is not None and models == ["samalm-fake"]
    assert seen.requests == [("POST", host, "/v1/chat/completions"), ("GET", host, "/v1/models")]
    assert seen.proxy_users == ["lab", "lab"]  # the proxy's user:password, as Basic auth
    assert via is not None and via.variable == "HTTP_PROXY" and "pw" not in via.describe()


@pytest.mark.parametrize("http", ["aiohttp", "httpcore"])
async def test_an_https_endpoint_is_reached_through_the_proxys_tunnel(fresh_fake, no_proxy_env,
                                                                      tmp_path, http):
    # api.openai.com behind a lab proxy: CONNECT, then TLS end to end (the proxy sees no
    # request); the endpoint's certificate is trusted through SSL_CERT_FILE
    cert, key = self_signed_cert(tmp_path, "llm.samalm.test")
    with tls_front(fresh_fake, cert, key) as tls_port, forward_proxy() as (proxy_url, seen):
        no_proxy_env.setenv("HTTPS_PROXY", proxy_url)
        no_proxy_env.setenv("SSL_CERT_FILE", str(cert))
        url = f"https://llm.samalm.test:{tls_port}"
        async with LLMClient(llm_cfg(url, http=http), name="r0") as client:
            done = await client.complete(MSGS, ActorAnswer, Deadline.after(10))
            models = await client.list_models(Deadline.after(10))
    assert done.value is not None and models == ["samalm-fake"]
    assert seen.connects and set(seen.connects) == {f"llm.samalm.test:{tls_port}"}
    assert seen.requests == []  # inside the tunnel: nothing the proxy can read


async def test_a_loopback_endpoint_is_reached_directly_whatever_the_proxy(fresh_fake,
                                                                         no_proxy_env):
    # the embedded server is on loopback: an HTTP_PROXY set for pip must not take its calls
    with forward_proxy() as (proxy_url, seen):
        no_proxy_env.setenv("HTTP_PROXY", proxy_url)
        no_proxy_env.setenv("ALL_PROXY", proxy_url)
        async with LLMClient(llm_cfg(fresh_fake), name="r0") as client:
            done = await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            via = client.proxy
    assert done.value is not None and via is None
    assert seen.requests == [] and fake_stats(fresh_fake)["chat_requests"] >= 1


def test_the_embedded_servers_readiness_probe_ignores_the_proxy(fresh_fake, no_proxy_env):
    # httpx's own get() took HTTP_PROXY for 127.0.0.1 too: a proxy set for pip made `samalm
    # up` wait for an embedded server that was up, and time out
    no_proxy_env.setenv("HTTP_PROXY", f"http://127.0.0.1:{free_port()}")  # a proxy that is down
    wait_ready(fresh_fake, 5.0)  # returns: the fake answered GET /v1/models directly


def test_a_proxy_the_client_cannot_speak_is_one_line(no_proxy_env):
    no_proxy_env.setenv("ALL_PROXY", "socks5://127.0.0.1:1080")
    with pytest.raises(ConfigError, match=r"^\$ALL_PROXY: the LLM client speaks to http:// and "
                                          r"https:// proxies, not socks5:// \(set "
                                          r"NO_PROXY=gpu\.lab\.test"):
        LLMClient(llm_cfg("http://gpu.lab.test:8000/v1"), name="r0")
    no_proxy_env.setenv("NO_PROXY", ".lab.test")  # the way past it that the line names
    assert LLMClient(llm_cfg("http://gpu.lab.test:8000/v1"), name="r0").proxy is None


async def test_the_endpoint_check_names_the_proxy_it_asked_through(no_proxy_env):
    dead = f"http://127.0.0.1:{free_port()}"  # a proxy that is down
    no_proxy_env.setenv("HTTPS_PROXY", dead)
    cfg = load_config(None, None, ['llm.base_url="https://llm.samalm.test/v1"'])
    with pytest.raises(EndpointUnusable) as info:
        await check_endpoints_async(endpoints_of(cfg), wait_s=0.3)
    line = str(info.value)
    assert line.startswith("LLM endpoint https://llm.samalm.test/v1 (robots 0-2): ")
    assert (f"; it was asked through the proxy {dead} from $HTTPS_PROXY, which "
            "NO_PROXY=llm.samalm.test bypasses (start it") in line


def test_samalm_up_reaches_its_llm_through_the_proxy(tmp_path, no_proxy_env):
    # the check and every robot process take the proxy from the environment they inherit
    with fake_llm_server(latency=0.0) as fake, forward_proxy() as (proxy_url, seen):
        no_proxy_env.setenv("http_proxy", proxy_url)
        proc = subprocess.run(
            [sys.executable, "-m", "samalm.cli", "up", "--llm", _unresolvable(fake) + "/v1",
             "--out", str(tmp_path / "up"), "--no-gif", "--set", 'llm.model="samalm-fake"',
             "--set", "sim.time_limit=0.75"],
            capture_output=True, text=True, timeout=300)
        chats = fake_stats(fake)["chat_requests"]
    assert proc.returncode == 0, proc.stderr[-2000:]
    paths = [path for _, _, path in seen.requests]
    assert paths[0] == "/v1/models" and chats > 0
    assert paths.count("/v1/chat/completions") == chats  # every call went through it
    assert "LLM calls failed" not in proc.stdout + proc.stderr
    # a call the endpoint took as it was sent leaves the record's keys as they were
    record = read_record(tmp_path / "up" / "episode_0.msgpack")
    actors = [e["actor"] for d in record.decisions for r in d["rounds"] for e in r["entries"]]
    assert actors and not any("adapted" in a for a in actors)


@pytest.mark.parametrize("http", ["aiohttp", "httpcore"])
async def test_a_proxy_that_wants_credentials_is_a_407_on_either_path(no_proxy_env, http):
    # plain HTTP: the proxy's 407 is the answer to the request; https: it answers the CONNECT,
    # which each stack raises as its own proxy error. Both are HTTP 407, never retried.
    with forward_proxy(require_user="lab") as (proxy_url, seen):
        no_proxy_env.setenv("HTTP_PROXY", proxy_url)
        no_proxy_env.setenv("HTTPS_PROXY", proxy_url)
        for url in ("http://llm.samalm.test:8080", "https://llm.samalm.test"):
            async with LLMClient(llm_cfg(url, http=http, retries=2), name="r0") as client:
                with pytest.raises(LLMHTTPError) as info:
                    await client.complete(MSGS, ActorAnswer, Deadline.after(5))
            assert info.value.status == 407 and str(info.value) == "HTTP 407: from the proxy"
            assert client.stats.failures == {"http": 1} and client.stats.retries == 0, url
        cfg = load_config(None, None, ['llm.base_url="https://llm.samalm.test/v1"',
                                       f'llm.http="{http}"'])
        with pytest.raises(EndpointUnusable) as check:
            await check_endpoints_async(endpoints_of(cfg), wait_s=5.0)
    assert len(seen.requests) == 1  # the http call, once: a 407 is not retried (retries=2)
    assert seen.connects == ["llm.samalm.test:443"] * 2  # the https call, the check
    assert ("the proxy wants credentials it was not given (HTTP 407: from the proxy); they go "
            "in the proxy variable's URL") in str(check.value)


def test_proxy_env_and_client_docstring_examples() -> None:
    import doctest

    from samalm.llm import client, http_errors, proxy_env, wire

    result = doctest.testmod(proxy_env)
    assert result.attempted >= 10 and result.failed == 0
    result = doctest.testmod(client)  # _split_credentials
    assert result.attempted >= 2 and result.failed == 0
    result = doctest.testmod(http_errors)  # proxy_status, no_text_detail
    assert result.attempted >= 4 and result.failed == 0
    result = doctest.testmod(wire)  # endpoint_url, _without_lengths
    assert result.attempted >= 5 and result.failed == 0
