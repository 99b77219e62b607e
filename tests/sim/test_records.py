import os
import subprocess
import sys

import msgspec
import pytest

from samalm.sim.records import (
    RECORD_VERSION,
    EpisodeRecord,
    RecordError,
    decode_record,
    encode_record,
    read_record,
    recompute_metrics,
    write_record,
)

from .scenes import scene


@pytest.fixture(scope="module")
def record() -> EpisodeRecord:
    env = scene([((0.0, 0.0), (1.0, 0.0), "mobile"), ((0.0, 2.0), (3.0, 2.0), "dog")],
                [((2.0, 1.0), (-2.0, 1.0), 1.0)], robots_visible=True)
    env.reset(4)
    env.step({0: (1.25, 0.0)})
    env.step({0: (1.25, 0.0), 1: (1.0, 0.0)})
    env.mark_failed(1, "killed")
    return env.record([{"step": 0, "z": 91.5}], status="completed", name="unit",
                      config={"method": "goal"})


def test_record_holds_every_step_and_round_trips(tmp_path, record):
    assert record.version == RECORD_VERSION and len(record.steps) == 3
    s = record.steps[2]
    assert s.step == 2 and s.time == 0.5 and len(s.robot_pos) == 2 and len(s.human_pos) == 1
    assert s.robot_goal == [[1.0, 0.0], [3.0, 2.0]] and s.robot_status == [0, 2]
    assert s.robot_vel[0] == [1.25, 0.0] and s.robot_heading == [0.0, 0.0]
    assert [e.kind for e in record.events] == ["missing_command", "robot_failed"]
    path = write_record(tmp_path / "sub" / "ep.msgpack", record)
    assert read_record(path) == record
    assert decode_record(encode_record(record)) == record
    assert recompute_metrics(read_record(path)) == record.metrics
    assert oct(path.stat().st_mode & 0o777) == "0o644"


def test_write_is_atomic_replace(tmp_path, record):
    path = tmp_path / "ep.msgpack"
    path.write_bytes(b"old contents")
    with open(path, "rb") as old:  # a reader holding the old file keeps the old bytes
        write_record(path, record)
        assert old.read() == b"old contents"
    assert read_record(path) == record
    assert os.listdir(tmp_path) == ["ep.msgpack"]  # no temporary file left behind


def test_failed_write_leaves_no_temp_file(tmp_path, record):
    target = tmp_path / "ep.msgpack"
    target.mkdir()  # os.replace onto a directory fails after the temp file was written
    with pytest.raises(OSError):
        write_record(target, record)
    assert os.listdir(tmp_path) == ["ep.msgpack"]


def test_bad_files_give_one_line_record_errors(tmp_path, record):
    data = encode_record(record)
    cases = {
        "missing.msgpack": None,
        "trunc.msgpack": data[: len(data) // 2],
        "garbage.msgpack": b"\x00\xffnot msgpack",
        "v99.msgpack": msgspec.msgpack.encode(msgspec.structs.replace(record, version=99)),
    }
    for name, payload in cases.items():
        p = tmp_path / name
        if payload is not None:
            p.write_bytes(payload)
        with pytest.raises(RecordError) as exc:
            read_record(p)
        assert "\n" not in str(exc.value) and name in str(exc.value)
    with pytest.raises(RecordError, match="version 99"):
        read_record(tmp_path / "v99.msgpack")


def test_render_cli_bad_input_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "x.msgpack"
    bad.write_bytes(b"junk")
    for argv in ([str(bad), "--out", str(tmp_path / "a.png")],
                 [str(bad), "--out", str(tmp_path / "a.jpg")]):
        r = subprocess.run([sys.executable, "-m", "samalm.cli", "render", *argv],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
