"""Every invalid value on every role's command line or in its configuration: one line on
stderr naming it, exit status 2, no traceback, no hang (real subprocesses, ~0.3 s each)."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from samalm.config import SimConfig
from samalm.runtime.procs import samalm_argv
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import goal_policy
from samalm.sim.records import write_record

pytestmark = pytest.mark.slow  # ~50 subprocesses, about a minute on a loaded 2-core VM


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("cli")
    env = CrowdEnv(SimConfig(time_limit=1.0))
    obs = env.reset(0)
    while not env.done:
        obs, _, _ = env.step({r: goal_policy(obs[r]) for r in env.agents})
    write_record(d / "rec.msgpack", env.record())
    (d / "garbage.msgpack").write_bytes(b"\x00not a record")
    (d / "bad.json").write_text("{not json")
    (d / "badvalue.json").write_text(json.dumps({"sim": {"humans": -1}}))
    (d / "unknown.json").write_text(json.dumps({"sim": {"hoomans": 3}}))
    (d / "bad.toml").write_text("[sim\nhumans = 3")
    (d / "badvalue.toml").write_text("[runtime]\nstep_deadline_s = -2\n")
    (d / "empty").mkdir()
    return {k: str(d / v) for k, v in {
        "rec": "rec.msgpack", "garbage": "garbage.msgpack", "badjson": "bad.json",
        "badvalue_json": "badvalue.json", "unknown_json": "unknown.json",
        "badtoml": "bad.toml", "badvalue_toml": "badvalue.toml", "empty": "empty",
        "dir": ".", "out": "out"}.items()}


G = ["--set", "method=goal"]
CASES: list = [
    # (id, argv with {file} placeholders, the text the one line must contain)
    ("router-listen", ("router", "--listen", "nohost"), "nohost"),
    ("router-preset", ("router", "--preset", "nope"), "preset"),
    ("router-config-missing", ("router", "--config", "/nonexistent.toml"), "config"),
    ("router-config-toml", ("router", "--config", "{badtoml}"), "TOML"),
    ("router-port", ("router", "--listen", "tcp/127.0.0.1:99999"), "99999"),
    ("sim-seed", ("sim", "--seed", "abc"), "--seed"),
    ("sim-wait", ("sim", "--wait-robots-s", "-1"), "--wait-robots-s"),
    ("sim-deadline", ("sim", "--set", "runtime.step_deadline_s=-1"),
     "runtime.step_deadline_s"),
    ("sim-fov", ("sim", "--set", "sim.fov_deg=400"), "sim.fov_deg"),
    ("sim-unknown-key", ("sim", "--set", "sim.hoomans=3"), "sim.hoomans"),
    ("sim-set-syntax", ("sim", "--set", "novalue"), "--set"),
    ("sim-run", ("sim", "--run", "a b"), "--run"),
    ("sim-mode", ("sim", "--mode", "bogus"), "--mode"),
    ("sim-config-json", ("sim", "--config-json", "{badjson}"), "--config-json"),
    ("sim-config-json-value", ("sim", "--config-json", "{badvalue_json}"), "sim.humans"),
    ("sim-config-json-key", ("sim", "--config-json", "{unknown_json}"), "sim.hoomans"),
    ("sim-config-toml-value", ("sim", "--config", "{badvalue_toml}"),
     "runtime.step_deadline_s"),
    ("sim-record-folder", ("sim", *G, "--record", "/nonexistent/dir/e.msgpack"), "--record"),
    ("sim-connect", ("sim", "--connect", "nohost"), "nohost"),
    ("robot-id-neg", ("robot", "--id", "-1", *G), "--id: expected a whole number >= 0, got '-1'"),
    ("robot-id-type", ("robot", "--id", "x", *G), "--id"),
    ("robot-id-range", ("robot", "--id", "3", *G), "--id"),
    ("robot-llm-url", ("robot", "--id", "0", "--llm", "ftp://x", "--set", "method=samalm"),
     "--llm"),
    ("robot-startup-wait", ("robot", "--id", "0", *G, "--startup-wait-s", "-5"),
     "--startup-wait-s"),
    ("robot-llm-timeout", ("robot", "--id", "0", "--set", "llm.timeout_s=0"), "llm.timeout_s"),
    ("robot-method", ("robot", "--id", "0", "--set", "method=telepathy"), "method"),
    ("up-episodes", ("up", *G, "--episodes", "0"), "--episodes"),
    ("up-fake-latency", ("up", "--fake-latency", "-1"), "--fake-latency"),
    ("up-llm", ("up", "--set", "method=ablation", "--llm", "bogus", "--out", "{out}"),
     "--llm"),
    ("up-robots", ("up", *G, "--set", "sim.robots=0"), "sim.robots"),
    # a slip of the keyboard: refused at once, not a scenario placement of minutes
    ("bench-robots", ("bench", "overhead", "--robots", "100000"),
     "sim.robots: must be in 1..256"),
    ("up-out-file", ("up", *G, "--out", "{rec}/x"), "--out: cannot create"),
    # nothing listens on port 1: asked for its models for 10 s, then one line, no episode
    ("up-llm-dead", ("up", "--set", "method=samalm", "--llm", "http://127.0.0.1:1/v1",
                     "--out", "{out}"), "LLM endpoint http://127.0.0.1:1/v1 (robots 0-2)"),
    ("eval-llm-dead", ("eval", "--method", "samalm", "--llm", "http://127.0.0.1:1/v1",
                       "--cases", "0:1", "--out", "{out}"), "LLM endpoint http://127.0.0.1:1/v1"),
    ("eval-out-file", ("eval", "--method", "orca", "--cases", "0:1", "--out", "{rec}/x"),
     "--out: cannot write under"),
    ("eval-method", ("eval", "--method", "bogus", "--out", "{out}"), "--method"),
    ("eval-cases-order", ("eval", "--method", "orca", "--cases", "5:2", "--out", "{out}"),
     "--cases"),
    ("eval-cases-text", ("eval", "--method", "orca", "--cases", "abc", "--out", "{out}"),
     "--cases"),
    ("eval-parallel", ("eval", "--method", "orca", "--parallel", "0", "--out", "{out}"),
     "--parallel"),
    ("eval-llm", ("eval", "--method", "samalm", "--llm", "ftp://x", "--out", "{out}"),
     "--llm"),
    ("eval-timeout", ("eval", "--method", "orca", "--episode-timeout", "-1",
                      "--out", "{out}", "--cases", "0:1"), "--episode-timeout"),
    ("eval-label", ("eval", "--method", "orca", "--label", "../evil", "--out", "{out}"),
     "--label"),
    ("eval-zth", ("eval", "--method", "orca", "--set", "critic.z_th=200", "--out", "{out}"),
     "critic.z_th"),
    ("table-missing", ("table", "/nonexistent/folder"), "/nonexistent/folder"),
    ("table-empty", ("table", "{empty}"), "{empty}"),
    ("table-cases", ("table", "{empty}", "--cases", "x:y"), "--cases"),
    ("llm-fault", ("llm", "fake", "--fault", "bogus"), "--fault"),
    ("llm-port", ("llm", "fake", "--port", "70000"), "--port"),
    ("llm-latency", ("llm", "fake", "--latency", "-1"), "latency"),
    ("llm-serve-threads", ("llm", "serve", "--threads", "0"), "--threads"),
    ("llm-serve-ready", ("llm", "serve", "--ready-timeout", "0"), "--ready-timeout"),
    ("render-missing", ("render", "/nonexistent.msgpack", "--out", "{out}.gif"),
     "/nonexistent.msgpack"),
    ("render-garbage", ("render", "{garbage}", "--out", "{out}.gif"), "{garbage}"),
    ("render-out-ext", ("render", "{rec}", "--out", "{out}.txt"), "--out"),
    ("render-fps", ("render", "{rec}", "--out", "{out}.gif", "--fps", "0"), "--fps"),
    ("render-step", ("render", "{rec}", "--out", "{out}.png", "--step", "9999"), "--step"),
    ("render-frames", ("render", "{rec}", "--out", "{out}.gif", "--max-frames", "-3"),
     "--max-frames"),
]


def _param(c):
    if hasattr(c, "marks"):  # a pytest.param (itself a tuple)
        return pytest.param(*c.values[1:], id=c.values[0], marks=c.marks)
    return pytest.param(*c[1:], id=c[0])


@pytest.mark.parametrize(("argv", "needle"), [_param(c) for c in CASES])
def test_invalid_value_is_one_line_and_exit_2(files, tmp_path, argv, needle):
    fmt = {**files, "out": str(tmp_path / "out")}
    args = [a.format(**fmt) for a in argv]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SAMALM_")}
    proc = subprocess.run(samalm_argv(*args), capture_output=True, text=True, timeout=30,
                          env=env, cwd=tmp_path)
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err[-1500:])
    assert "Traceback" not in err and len(err.splitlines()) == 1, err[-1500:]
    assert needle.format(**fmt) in err, err


def test_unwritable_output_is_one_line_and_exit_1(files, tmp_path):
    # Any command's file that cannot be written: the path and the reason (cli.main)
    env = {k: v for k, v in os.environ.items() if not k.startswith("SAMALM_")}
    proc = subprocess.run(samalm_argv("render", files["rec"], "--out", files["rec"] + "/x.png"),
                          capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    err = proc.stderr.strip()
    assert proc.returncode == 1, (proc.returncode, err[-1500:])
    assert err == f"samalm render: error: {files['rec']}: exists and is not a folder", err
    import doctest

    import samalm.cli

    result = doctest.testmod(samalm.cli)
    assert result.attempted > 0 and result.failed == 0


def test_an_eval_stopped_by_its_endpoint_check_leaves_no_folder(tmp_path):
    # the check runs before the folder and its manifest's history are written
    env = {k: v for k, v in os.environ.items() if not k.startswith("SAMALM_")}
    out = tmp_path / "out"
    proc = subprocess.run(samalm_argv("eval", "--method", "ablation", "--llm",
                                      "http://127.0.0.1:1/v1", "--cases", "0:1",
                                      "--out", str(out)),
                          capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert proc.returncode == 2 and "cannot connect" in proc.stderr, proc.stderr[-1500:]
    assert not out.exists()
