"""Eval folder layout, manifest and resume guard, atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from samalm.config import load_config
from samalm.errors import ConfigError
from samalm.eval.cli_eval import prepare_folder
from samalm.eval.store import (
    EvalFolder,
    atomic_write_bytes,
    comparable_config,
    find_folders,
    method_label,
    parse_cases,
)
from samalm.redact import redact_url


def test_atomic_write_replaces_whole_file_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "f.bin"
    atomic_write_bytes(target, b"old")
    atomic_write_bytes(target, b"new" * 1000)
    assert target.read_bytes() == b"new" * 1000
    assert os.listdir(target.parent) == ["f.bin"]


def test_atomic_write_failure_keeps_old_file(tmp_path: Path) -> None:
    target = tmp_path / "f.bin"
    atomic_write_bytes(target, b"old")


    with pytest.raises(TypeError):
        atomic_write_bytes(target, object())  # type: ignore[arg-type]
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["f.bin"]


def test_method_labels() -> None:
    assert method_label("samalm") == "samalm"
    assert method_label("samalm", "faithful") == "samalm-faithful"
    assert method_label("samalm", critic="llm") == "samalm-llmcritic"
    assert method_label("samalm", critic="hybrid", shield="orca") == "samalm-hybridcritic-shield"
    assert method_label("ablation", critic="llm") == "ablation"  # no critic in the ablation
    assert method_label("centralized", "faithful") == "centralized-faithful"
    assert method_label("goal", "faithful", "llm", "orca") == "goal"


def test_parse_cases() -> None:
    assert parse_cases("0:5") == [0, 1, 2, 3, 4]
    assert parse_cases("3") == [3]
    assert parse_cases("0:2,10,1") == [0, 1, 10]
    for bad in ("5:5", "a", "1:x", "-1"):
        with pytest.raises(ConfigError):
            parse_cases(bad)


def test_redact_url() -> None:
    assert redact_url("https://user:secret@api.example.com:8443/v1?key=zz") == \
        "https://api.example.com:8443/v1"
    assert redact_url("http://127.0.0.1:8080/v1") == "http://127.0.0.1:8080/v1"
    assert redact_url("") == ""
    import doctest

    import samalm.redact

    result = doctest.testmod(samalm.redact)
    assert result.attempted > 0 and result.failed == 0


def test_manifest_written_and_mismatch_refused_then_forced(tmp_path: Path) -> None:
    cfg = load_config("fov90_h5_r3", None, ["method=\"goal\""])
    folder, man = prepare_folder(tmp_path, "fov90_h5_r3", "goal", cfg, [0, 1], "", force=False)
    assert folder.manifest_path.is_file()
    assert folder.read_manifest().cases == [0, 1]
    (folder.path / "case-0.msgpack").write_bytes(b"x")
    # Same config (another LLM port is not a difference): resumes, cases are the union.
    same = load_config("fov90_h5_r3", None,
                       ["method=\"goal\"", "llm.base_url=\"http://127.0.0.1:9/v1\""])
    folder, man = prepare_folder(tmp_path, "fov90_h5_r3", "goal", same, [5], "", force=False)
    assert man.cases == [0, 1, 5]
    assert len(man.history) == 2 and man.started == man.history[0].started
    other = load_config("fov90_h5_r3", None, ["method=\"goal\"", "sim.humans=7"])
    with pytest.raises(ConfigError) as err:
        prepare_folder(tmp_path, "fov90_h5_r3", "goal", other, [0], "", force=False)
    assert "sim.humans: 5 -> 7" in str(err.value) and "\n" not in str(err.value)
    folder, man = prepare_folder(tmp_path, "fov90_h5_r3", "goal", other, [0], "", force=True)
    assert man.cases == [0] and not (folder.path / "case-0.msgpack").exists()
    moved = list((tmp_path / "fov90_h5_r3" / ".replaced").iterdir())
    assert len(moved) == 1 and (moved[0] / "case-0.msgpack").read_bytes() == b"x"
    # The moved-aside folder is not picked up by the table.
    assert [f.path for f in find_folders([tmp_path])] == [folder.path.resolve()]


def test_manifest_never_holds_api_key(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SAMALM_LLM_API_KEY", "sk-very-secret")
    cfg = load_config("fov90_h5_r3", None,
                      ["llm.base_url=\"https://u:pw@example.com/v1\""])
    folder, _ = prepare_folder(tmp_path, "fov90_h5_r3", "samalm", cfg, [0],
                               cfg.llm.base_url, force=False)
    text = folder.manifest_path.read_text()
    assert "sk-very-secret" not in text and "pw@" not in text
    assert "https://example.com/v1" in text


def test_record_cases_lists_only_case_files(tmp_path: Path) -> None:
    f = EvalFolder(tmp_path, "p", "l")
    f.path.mkdir(parents=True)
    for name in ("case-2.msgpack", "case-10.msgpack", "case-1.gif", ".case-3.msgpack.x.tmp"):
        (f.path / name).write_bytes(b"")
    assert f.record_cases() == [2, 10]


def test_eval_cli_refuses_other_config_before_starting_anything(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from samalm.cli import main

    cfg = load_config("fov90_h5_r3", None, ["method=\"goal\""])
    prepare_folder(tmp_path, "fov90_h5_r3", "goal", cfg, [0], "", force=False)
    rc = main(["eval", "--preset", "fov90_h5_r3", "--method", "goal", "--cases", "0:1",
               "--out", str(tmp_path), "--set", "sim.humans=9"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "sim.humans: 5 -> 9" in err[0] and "--force" in err[0]
    for bad in (["--cases", "x"], ["--llm", "ftp://nope"], ["--parallel", "0"]):
        assert main(["eval", "--preset", "fov90_h5_r3", "--method", "goal", "--out",
                     str(tmp_path / "other"), *bad]) == 2
    assert main(["eval", "--preset", "fov90_h5_r3", "--method", "samalm", "--out",
                 str(tmp_path / "o2"), "--label", "../evil"]) == 2


def test_second_eval_on_a_folder_fails_at_once(tmp_path: Path) -> None:
    f = EvalFolder(tmp_path, "p", "l")
    with f.lock():
        # a second process: another open file description on the same lock file
        other = EvalFolder(tmp_path, "p", "l")
        with pytest.raises(ConfigError) as err, other.lock():
            pass
        assert f"pid {os.getpid()}" in str(err.value)
    with f.lock():  # released
        pass


def test_references_ignore_llm_and_critic_settings(tmp_path: Path) -> None:
    base = ["method=\"orca\""]
    prepare_folder(tmp_path, "fov90_h5_r3", "orca", load_config("fov90_h5_r3", None, base), [0],
                   "", force=False)
    # An LLM sweep's flags change nothing for orca: the folder resumes.
    llm_flags = [*base, "llm.max_tokens=48", "critic.z_th=90.0"]
    _, man = prepare_folder(tmp_path, "fov90_h5_r3", "orca",
                            load_config("fov90_h5_r3", None, llm_flags), [1], "", force=False)
    assert man.cases == [0, 1]
    # ...but the world still counts.
    with pytest.raises(ConfigError, match=r"sim\.humans"):
        prepare_folder(tmp_path, "fov90_h5_r3", "orca",
                       load_config("fov90_h5_r3", None, [*base, "sim.humans=7"]), [2], "",
                       force=False)
    # For an LLM method the same llm.* change is a different experiment.
    prepare_folder(tmp_path, "fov90_h5_r3", "samalm", load_config("fov90_h5_r3", None, []), [0],
                   "", force=False)
    with pytest.raises(ConfigError, match=r"llm\.max_tokens"):
        prepare_folder(tmp_path, "fov90_h5_r3", "samalm",
                       load_config("fov90_h5_r3", None, ["llm.max_tokens=48"]), [1], "",
                       force=False)


@pytest.mark.parametrize("timing", [["runtime.downlink=chain"], ["runtime.uplink=direct"],
                                    ["runtime.resend_s=0"], ["llm.http=httpcore"]])
def test_how_messages_travel_is_not_part_of_an_experiment(tmp_path: Path, timing) -> None:
    # The down- and uplink, the re-send period and the HTTP stack change how fast a decision
    # travels, not what it is; folders written before the options existed (no such keys in
    # their manifest) resume as well.
    cfg = load_config("fov90_h5_r3", None, timing)
    prepare_folder(tmp_path, "fov90_h5_r3", "samalm", cfg, [0], "", force=False)
    _, man = prepare_folder(tmp_path, "fov90_h5_r3", "samalm", load_config("fov90_h5_r3"),
                            [1], "", force=False)
    assert man.cases == [0, 1]
    old = comparable_config(load_config("fov90_h5_r3"))
    assert "downlink" not in old["runtime"] and "uplink" not in old["runtime"]
    assert "resend_s" not in old["runtime"]
    assert "round_deadline_s" in old["runtime"]
    assert "http" not in old["llm"] and "max_tokens" in old["llm"]


def test_a_folder_written_before_an_option_existed_resumes_and_pools(tmp_path: Path) -> None:
    # A manifest without runtime.rejoin and runtime.command_max_age_s (the Table I records
    # of 2026-12-17) is the code of that day, which behaved as their defaults do.
    import json

    from samalm.eval.cli_table import _groups

    cfg = load_config("fov90_h5_r3", None, ["method=\"goal\""])
    folder, _ = prepare_folder(tmp_path / "old", "fov90_h5_r3", "goal", cfg, [0], "",
                               force=False)
    path = folder.path / "manifest.json"
    man = json.loads(path.read_text())
    for key in ("rejoin", "command_max_age_s"):
        del man["config"]["runtime"][key]
    path.write_text(json.dumps(man))
    _, resumed = prepare_folder(tmp_path / "old", "fov90_h5_r3", "goal", cfg, [1], "",
                                force=False)
    assert resumed.cases == [0, 1]
    # An old folder and a new one of the same variant pool into one group (`table --merge`).
    path.write_text(json.dumps(man))
    prepare_folder(tmp_path / "new", "fov90_h5_r3", "goal", cfg, [2], "", force=False)
    groups = _groups([tmp_path / "old", tmp_path / "new"], merge=True)
    assert [len(g) for g in groups] == [2]
    # ...and so does one whose recorded endpoint was redacted beyond reading.
    man["config"]["llm"]["base_url"] = "<unparsable url>"
    path.write_text(json.dumps(man))
    _, resumed = prepare_folder(tmp_path / "old", "fov90_h5_r3", "goal", cfg, [5], "",
                                force=False)
    assert 5 in resumed.cases
    path.write_text(json.dumps(man))
    # A value other than the default is still another experiment.
    with pytest.raises(ConfigError, match=r"runtime\.rejoin"):
        rejoin = load_config("fov90_h5_r3", None, ["method=\"goal\"", "runtime.rejoin=true"])
        prepare_folder(tmp_path / "old", "fov90_h5_r3", "goal", rejoin, [3], "", force=False)
    # A config this code cannot read (a key it does not know) is compared as it is: refused.
    man["config"]["runtime"]["from_the_future"] = 1
    path.write_text(json.dumps(man))
    with pytest.raises(ConfigError, match="another configuration"):
        prepare_folder(tmp_path / "old", "fov90_h5_r3", "goal", cfg, [4], "", force=False)


def test_the_committed_table1_records_pool_with_todays_config() -> None:
    # bench/results/table1/records: t1a and t1b (2026-12-15/17), t1c (2026-12-18, after two
    # runtime options were added), t1d (cases 11-12 of the two 5&3 configurations, after
    # the endpoint check and the records' redacted endpoints) and t1e (cases 11-12 of 360°
    # 10&5, after the proxy, parameter and rate-limit changes of the LLM client) and t1f
    # (cases 13-14, after the adaptations were recorded) and t1g (cases 15-16, while the base
    # URL rule and the schema adaptation came in) and t1h (cases 17-18, while the client's
    # wire format moved to a module of its own) and t1i (cases 19-20, the same day) and t1j
    # (cases 21-22 of the two 5&3 configurations, while robot_node.py was split and the
    # simulator's aborted records were mended) and t1k (cases 21-22 of 360° 10&5, 2026-12-24)
    # and t1l (cases 23-26, the same day, while `samalm table` learned to leave aborted
    # records out) and t1m (cases 27-34, after the JSON search's budget) and t1n (cases 35-40,
    # after the model list's cap) and t1o (cases 41-44, 2026-12-25), t1p (45-46) and t1q
    # (47-49) are one row per variant, as the README's table is: the paper's 50 cases.
    from samalm.eval.cli_table import collect_rows

    root = Path(__file__).resolve().parents[2] / "bench" / "results" / "table1" / "records"
    rows = collect_rows([root / f"t1{x}" for x in "abcdefghijklmnopq"], merge=True, warn=False)
    assert len(rows) == 3 * 6  # 3 configurations x 6 methods
    assert {(r.preset, r.episodes) for r in rows} == {
        ("fov90_h5_r3", 50), ("fov360_h5_r3", 50), ("fov360_h10_r5", 50)}


def test_store_docstring_examples() -> None:
    import doctest

    from samalm.eval import store

    result = doctest.testmod(store)
    assert result.attempted > 0 and result.failed == 0
