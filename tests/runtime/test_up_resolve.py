"""``samalm up``'s choice of LLM and of the embedded model's budgets (no processes: the
arguments as the real parser builds them)."""

from __future__ import annotations

import argparse

import pytest

from samalm.config import load_config
from samalm.errors import ConfigError
from samalm.llm.embedded import EMBEDDED_BUDGETS
from samalm.runtime.up import configure_parser, resolve


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure_parser(parser)
    return parser.parse_args(list(argv))


@pytest.fixture(autouse=True)
def _no_env_url(monkeypatch):
    monkeypatch.delenv("SAMALM_LLM_URL", raising=False)


def test_the_embedded_default_takes_cpu_sized_budgets():
    cfg, llm, taken = resolve(_args())
    assert llm == "embedded" and taken == list(EMBEDDED_BUDGETS)
    assert (cfg.llm.timeout_s, cfg.runtime.round_deadline_s, cfg.runtime.step_deadline_s) \
        == (120.0, 240.0, 600.0)
    plain = load_config("default")  # what every other command and LLM gets
    assert plain.llm.timeout_s == 20.0 and plain.runtime.step_deadline_s == 60.0


def test_what_the_user_sets_wins(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[runtime]\nround_deadline_s = 45.0\n")
    cfg, llm, taken = resolve(_args("--config", str(f), "--set", "llm.timeout_s=20"))
    assert llm == "embedded" and taken == ["runtime.step_deadline_s=600"]
    assert (cfg.llm.timeout_s, cfg.runtime.round_deadline_s, cfg.runtime.step_deadline_s) \
        == (20.0, 45.0, 600.0)


@pytest.mark.parametrize("argv", [("--llm", "fake"), ("--llm", "http://127.0.0.1:9/v1"),
                                  ("--set", "method=\"orca\"")])
def test_other_llms_and_no_llm_keep_the_defaults(argv):
    cfg, llm, taken = resolve(_args(*argv))
    assert taken == [] and cfg.llm.timeout_s == 20.0 and cfg.runtime.step_deadline_s == 60.0
    assert llm in ("fake", "http://127.0.0.1:9/v1", None)


def test_an_env_url_is_not_the_embedded_model(monkeypatch):
    monkeypatch.setenv("SAMALM_LLM_URL", "http://127.0.0.1:9")
    _, llm, taken = resolve(_args())
    assert llm == "http://127.0.0.1:9" and taken == []


def test_a_bad_llm_is_one_config_error():
    with pytest.raises(ConfigError, match="--llm"):
        resolve(_args("--llm", "gpu-box:8000"))


@pytest.mark.parametrize(("argv", "timeout", "step"), [
    (("--method", "samalm"), 120.0, 600.0),                       # the embedded default
    (("--method", "samalm", "--set", "runtime.step_deadline_s=90"), 120.0, 90.0),
    (("--method", "ablation", "--llm", "http://127.0.0.1:9"), 20.0, 60.0),
    (("--method", "orca"), 20.0, 60.0),                           # no LLM at all
])
def test_eval_takes_the_same_budgets_on_the_embedded_model(argv, timeout, step):
    from samalm.eval.cli_eval import build_config
    from samalm.eval.cli_eval import configure_parser as eval_parser

    parser = argparse.ArgumentParser()
    eval_parser(parser)
    cfg = build_config(parser.parse_args([*argv, "--out", "unused"]))
    assert (cfg.llm.timeout_s, cfg.runtime.step_deadline_s) == (timeout, step)
