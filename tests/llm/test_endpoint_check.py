"""The check of an LLM endpoint before a run (samalm.llm.endpoint_check), against the fake
LLM server (TEST DOUBLE) over real HTTP, and a port where nothing listens."""

from __future__ import annotations

import doctest
import subprocess
import sys
import threading
import time

import pytest

from samalm.config import load_config
from samalm.llm import endpoint_check
from samalm.llm.endpoint_check import EndpointUnusable, check_endpoints, endpoints_of
from samalm.llm.fake import MODEL_ID
from samalm.runtime.procs import free_port
from tests.helpers.llm_servers import fake_llm_server


def test_doctests() -> None:
    result = doctest.testmod(endpoint_check)
    assert result.attempted > 0 and result.failed == 0


def _cfg(*sets: str):
    # the fake lists one model, samalm-fake (and answers any name, as llama.cpp does)
    return load_config(None, None, ['method="samalm"', f'llm.model="{MODEL_ID}"', *sets])


def test_a_served_model_passes_and_another_name_warns() -> None:
    with fake_llm_server() as url:
        assert check_endpoints(endpoints_of(_cfg(), [url + "/v1"])) == []
        [warning] = check_endpoints(endpoints_of(_cfg('llm.model="gpt-9"'), [url]))
    assert "lists no model 'gpt-9'" in warning and "robots 0-2" in warning


def test_a_refused_key_stops_the_run_and_names_its_variable(monkeypatch) -> None:
    monkeypatch.setenv("FAKE_KEY", "s3cret")
    with fake_llm_server(api_key_env="FAKE_KEY") as url:
        monkeypatch.delenv("SAMALM_LLM_API_KEY", raising=False)
        with pytest.raises(EndpointUnusable) as info:
            check_endpoints(endpoints_of(_cfg(), [url]), wait_s=5.0)
        monkeypatch.setenv("SAMALM_LLM_API_KEY", "s3cret")
        assert check_endpoints(endpoints_of(_cfg(), [url])) == []
    text = str(info.value)
    assert "refused the key (HTTP 401" in text and "$SAMALM_LLM_API_KEY" in text
    assert "s3cret" not in text


def test_no_server_stops_the_run_after_the_wait() -> None:
    url = f"http://127.0.0.1:{free_port()}/v1"
    t0 = time.monotonic()
    with pytest.raises(EndpointUnusable) as info:
        check_endpoints(endpoints_of(_cfg(), [url]), wait_s=1.5)
    assert time.monotonic() - t0 >= 1.0  # it retried: a server may still be starting
    assert f"LLM endpoint {url} (robots 0-2): cannot connect" in str(info.value)
    assert "--no-llm-check" in str(info.value)
    # credentials in the URL are not echoed
    secret = url.replace("http://", "http://user:s3cret@") + "?key=k3y"
    with pytest.raises(EndpointUnusable) as info:
        check_endpoints(endpoints_of(_cfg(), [secret]), wait_s=0.2)
    assert f"LLM endpoint {url} (robots 0-2)" in str(info.value)
    assert "s3cret" not in str(info.value) and "k3y" not in str(info.value)


def test_a_server_that_comes_up_during_the_wait_passes() -> None:
    port = free_port()
    found: list = []
    worker = threading.Thread(target=lambda: found.append(check_endpoints(
        endpoints_of(_cfg(), [f"http://127.0.0.1:{port}"]), wait_s=30.0)))
    worker.start()
    time.sleep(1.0)
    proc = subprocess.Popen([sys.executable, "-m", "samalm.cli", "llm", "fake", "--port",
                             str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        worker.join(40.0)
    finally:
        proc.terminate()
        proc.wait(10)
    assert found == [[]]


def test_a_path_without_a_model_list_only_warns() -> None:
    # a gateway that serves chat only, or a base URL off the /v1 root: 404, not checked
    with fake_llm_server() as url:
        [warning] = check_endpoints(endpoints_of(_cfg(), [url + "/gateway"]))
    # the path it asked: the routes go after the base URL's own path
    assert "has no model list at GET /gateway/models (HTTP 404" in warning


def test_each_robot_endpoint_is_asked_once() -> None:
    with fake_llm_server() as url:
        cfg = _cfg("sim.robots=3", f'robot_llm.1.base_url="{url}"',
                   'robot_llm.2.base_url="http://127.0.0.1:1/v1"')
        with pytest.raises(EndpointUnusable) as info:
            check_endpoints(endpoints_of(cfg, []), wait_s=0.5)
    # robot 0 is the command's own server ([]); robot 1's answers; robot 2's is named
    assert "http://127.0.0.1:1/v1 (robot 2)" in str(info.value)
