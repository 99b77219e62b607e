"""An eval's episodes spread over several LLM endpoints (``--llm A,B``, ``--llm-servers``)."""

from __future__ import annotations

import asyncio
import doctest
import itertools
import json
from pathlib import Path

import pytest

import samalm.eval.llm_pool as llm_pool
from samalm.cli import main
from samalm.errors import ConfigError
from samalm.eval.llm_pool import LLMPool, embedded_layout, parse_llm_urls
from samalm.sim.records import read_record
from tests.eval.test_e2e import _calls_in
from tests.helpers.llm_servers import fake_llm_server, fake_stats

PRESET = "fov360_h5_r3"
SHORT = ["--set", "sim.time_limit=2", "--set", "runtime.step_deadline_s=10",
         "--set", "runtime.round_deadline_s=5"]


def test_the_module_examples_hold() -> None:
    result = doctest.testmod(llm_pool)
    assert result.attempted >= 7 and result.failed == 0


async def test_concurrent_episodes_take_the_least_busy_endpoint_and_give_it_back() -> None:
    pool = LLMPool(["http://a", "http://b", "http://c"])
    seen: list[tuple[str | None, list[int]]] = []
    gates = [asyncio.Event() for _ in range(5)]

    async def episode(i: int) -> None:
        with pool.lease() as url:
            seen.append((url, list(pool.busy)))
            await gates[i].wait()

    tasks = [asyncio.create_task(episode(i)) for i in range(3)]
    await asyncio.sleep(0)
    assert [u for u, _ in seen] == ["http://a", "http://b", "http://c"]
    gates[1].set()  # b's episode ends: b is the least busy one now
    await asyncio.sleep(0)
    tasks.append(asyncio.create_task(episode(3)))
    await asyncio.sleep(0)
    assert seen[-1] == ("http://b", [1, 1, 1])
    gates[0].set()
    gates[2].set()
    gates[3].set()
    await asyncio.gather(*tasks)
    assert pool.busy == [0, 0, 0]


async def test_a_failing_episode_gives_its_endpoint_back() -> None:
    pool = LLMPool(["http://a", "http://b"])
    with pytest.raises(RuntimeError), pool.lease() as url:
        assert url == "http://a"
        raise RuntimeError("episode crashed")
    assert pool.busy == [0, 0]
    with LLMPool([]).lease() as none:
        assert none is None


@pytest.mark.parametrize("text, error", [
    ("http://a,", "got ''"),
    ("http://a,,http://b", "got ''"),
    ("gpu-box:8000", "got 'gpu-box:8000'"),
    ("http://a, http://a/", "given twice"),
    ("https://", "got 'https:'"),
    ("http://", "got 'http:'"),
])
def test_bad_endpoint_lists_are_one_line_errors(text: str, error: str) -> None:
    with pytest.raises(ConfigError, match=error):
        parse_llm_urls(text)


def test_embedded_layout_shares_the_cores_between_the_servers() -> None:
    assert embedded_layout(None, 1, 2) == (1, 2)
    assert embedded_layout(None, 2, 2) == (2, 1)
    assert embedded_layout(None, 3, 1) == (1, 1)
    assert embedded_layout(None, 8, 64) == (8, 4)
    assert embedded_layout(2, 1, 3) == (2, 1)
    assert embedded_layout(4, 4, 2) == (4, 1)  # more servers than cores: one thread each


@pytest.mark.parametrize("argv, error", [
    (["--llm", "http://a,ftp://b"], "--llm: expected 'embedded' or http(s):// URLs"),
    (["--llm", "http://a", "--llm-servers", "2"], "--llm-servers: only with --llm embedded"),
    (["--llm-servers", "0"], "--llm-servers: must be >= 1"),
])
def test_eval_refuses_bad_llm_flags_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], error: str) -> None:
    rc = main(["eval", "--preset", PRESET, "--method", "ablation", "--cases", "0:1",
               "--out", str(tmp_path), "--no-progress", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert error in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / PRESET).exists()  # refused before any process or folder


@pytest.mark.slow
def test_parallel_episodes_spread_over_two_endpoints_each_episode_on_one(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    with fake_llm_server(latency=0.05) as a, fake_llm_server(latency=0.05) as b:
        rc = main(["eval", "--preset", PRESET, "--method", "ablation", "--cases", "0:4",
                   "--parallel", "2", "--llm", f"{a}/v1,{b}/v1", "--out", str(out), "--json",
                   "--no-progress", "--render", "none", *SHORT])
        captured = capsys.readouterr()
        assert rc == 0, captured.err
        served = [fake_stats(a)["chat_requests"], fake_stats(b)["chat_requests"]]
    assert json.loads(captured.out.strip().splitlines()[-1])["crashed"] == 0
    folder = out / PRESET / "ablation"
    per_episode = [_calls_in([read_record(folder / f"case-{k}.msgpack")])[0] for k in range(4)]
    assert all(per_episode) and sum(per_episode) == sum(served)
    assert all(served), f"both endpoints serve episodes: {served}"
    # every episode talked to one endpoint: some cases' calls make up exactly one server's
    assert any(sum(per_episode[k] for k in group) == served[0]
               for n in range(1, 4) for group in itertools.combinations(range(4), n))
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["llm_url"] == f"{a}/v1,{b}/v1"
