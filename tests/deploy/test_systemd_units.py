"""deploy/systemd: the units install, systemd's own checker finds nothing in them, and their
command lines, with the shipped environment files, run a real episode: a router, three robot
processes, the simulator, and the fake LLM (TEST DOUBLE) as the robots' endpoint.

These machines have no systemd as PID 1, so no unit is started by systemd itself; the
commands are expanded as systemd would (tests/helpers/systemd_units.py) and started here.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

from samalm.runtime.procs import free_port
from samalm.sim.records import read_record
from tests.helpers.llm_servers import fake_llm_server, fake_stats
from tests.helpers.systemd_units import env_file, exec_argv, unit_values

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "deploy/systemd/install.sh"
UNITS = ["samalm-llm.service", "samalm-robot@.service", "samalm-router.service",
         "samalm-sim@.service"]


def _install(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(INSTALL), "--units", str(tmp_path / "units"), "--etc",
                           str(tmp_path / "etc"), *extra],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze")
def test_installed_units_pass_systemd_analyze_verify(tmp_path):
    done = _install(tmp_path, "--check")
    assert done.returncode == 0, done.stderr
    assert "systemd-analyze verify: no complaints" in done.stdout
    assert sorted(p.name for p in (tmp_path / "units").iterdir()) == UNITS
    for name in UNITS:
        [line] = unit_values(tmp_path / "units" / name, "ExecStart")
        assert line.startswith(f"{ROOT}/.venv/bin/samalm "), line
        assert unit_values(tmp_path / "units" / name, "EnvironmentFile")[0].startswith(
            str(tmp_path / "etc"))
        assert unit_values(tmp_path / "units" / name, "User") == [ROOT.owner()]
    # a unit that systemd would only warn about is a failure of the check
    robot = tmp_path / "units" / "samalm-robot@.service"
    robot.write_text(robot.read_text().replace("Restart=always", "Restartt=always"))
    verify = subprocess.run(["systemd-analyze", "verify", "samalm-robot@0.service"],
                            cwd=tmp_path / "units", capture_output=True, text=True, timeout=60)
    assert "Unknown key 'Restartt'" in verify.stderr


def test_a_reinstall_keeps_the_hosts_settings_and_bad_flags_are_one_line(tmp_path):
    assert _install(tmp_path).returncode == 0
    mine = tmp_path / "etc" / "samalm.env"
    mine.write_text("SAMALM_RUN=mine\n")
    again = _install(tmp_path)
    assert again.returncode == 0 and f"kept {mine}" in again.stdout
    assert mine.read_text() == "SAMALM_RUN=mine\n"
    for argv in (["--etc", "relative"], ["--prefix", "/no/such/checkout"], ["--units"],
                 ["--bogus"], ["--user", "no-such-user-here"]):
        bad = subprocess.run([str(INSTALL), *argv], capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_records_outside_the_state_directory_get_a_drop_in(tmp_path):
    """Under ProtectSystem=strict the simulator can write only /var/lib/samalm, so another
    SAMALM_RECORDS gets a ReadWritePaths= drop-in, gone again once the default is back."""
    etc, records = tmp_path / "etc", tmp_path / "data" / "records"
    etc.mkdir()
    (etc / "samalm.env").write_text(f"SAMALM_RUN=fleet\nSAMALM_RECORDS={records}\n")
    done = _install(tmp_path)
    assert done.returncode == 0, done.stderr
    dropin = tmp_path / "units" / "samalm-sim@.service.d" / "records.conf"
    assert unit_values(dropin, "ReadWritePaths") == [str(records)] and records.is_dir()
    if shutil.which("systemd-analyze") is not None:
        assert _install(tmp_path, "--check").returncode == 0
    (etc / "samalm.env").write_text("SAMALM_RECORDS=/var/lib/samalm\n")
    assert _install(tmp_path).returncode == 0
    assert not dropin.parent.exists()
    for bad, why in (("records", "must be an absolute path"),
                     ("/srv/my records", "a path with spaces")):
        (etc / "samalm.env").write_text(f"SAMALM_RECORDS={bad}\n")
        refused = _install(tmp_path)
        assert refused.returncode == 2 and why in refused.stderr, refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1


def test_the_units_command_lines_run_an_episode(tmp_path):
    assert _install(tmp_path).returncode == 0
    units, etc = tmp_path / "units", tmp_path / "etc"
    port = free_port()
    # what an operator edits in the shipped files: this host's endpoints, the run, the LLM
    router_env = {**env_file(etc / "router.env"),
                  "SAMALM_ROUTER_ARGS": f"--listen tcp/127.0.0.1:{port}"}
    procs: list[subprocess.Popen] = []

    def start(unit: str, env: dict[str, str], instance: str = "") -> subprocess.Popen:
        argv = exec_argv(units / unit, env, instance)
        proc = subprocess.Popen(argv, env={**os.environ, **env}, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        return proc

    with fake_llm_server() as llm_url:
        env = {**env_file(etc / "samalm.env"), "SAMALM_RUN": "systemd-test",
               "SAMALM_CONNECT": f"tcp/127.0.0.1:{port}", "SAMALM_LLM_URL": llm_url + "/v1",
               "SAMALM_RECORDS": str(tmp_path / "records"),
               # no quotes: systemd splits a $VAR's value at white space
               "SAMALM_ARGS": "--preset fov360_h5_r3 --set llm.model=samalm-fake "
                              "--set sim.time_limit=1.0 --set runtime.step_deadline_s=5"}
        (tmp_path / "records").mkdir()
        try:
            router = start("samalm-router.service", router_env)
            assert f"listening on tcp/127.0.0.1:{port}" in router.stderr.readline()
            robots = [start("samalm-robot@.service", env, str(i)) for i in range(3)]
            sim = start("samalm-sim@.service", env, "4")
            assert sim.wait(timeout=120) == 0, sim.stderr.read()[-2000:]
            assert [r.wait(timeout=60) for r in robots] == [0, 0, 0]
            router.send_signal(signal.SIGTERM)
            assert router.wait(timeout=20) == 0
            calls = fake_stats(llm_url)["chat_requests"]
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    rec = read_record(tmp_path / "records" / "episode_4.msgpack")
    assert rec.status == "completed", rec.error
    assert rec.seed == 4 and rec.metrics.steps == 4
    assert all(len(d["commands"]) == 3 for d in rec.decisions)
    assert calls >= 3 * rec.metrics.steps  # every robot asked the endpoint of samalm.env
