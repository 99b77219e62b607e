"""The systemd units under a real systemd: a container of the registry-free Debian base with
systemd as PID 1 (deploy/build-base-image.sh with EXTRA_PACKAGES, cached), this checkout and
its Python mounted read-only at their own paths, the units installed by install.sh.

What systemd itself does with them: a robot SIGKILLed mid-episode is restarted and, with the
shipped ``runtime.rejoin``, navigates again in the same episode; each robot is restarted after
its episode ends (exit 0), ready for the next; a bad robot id (exit 2) fails its unit without
a restart, its one line in the journal; the simulator unit writes its record in a folder
outside its StateDirectory, through install.sh's drop-in. The robots' LLM is the fake server
(TEST DOUBLE), started in the container.

And the embedded model's own unit: samalm-llm.service serves SmolLM2-135M under
ProtectSystem=strict, and two robots and the simulator run an episode on it, every unit as an
unprivileged user (``install.sh --user``), the record in the StateDirectory made for that user.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
IMAGE = "samalm-systemd-test:bookworm"

pytestmark = [pytest.mark.slow, pytest.mark.docker]

_ENV = """SAMALM_RUN=fleet
SAMALM_CONNECT=tcp/127.0.0.1:7447
SAMALM_LLM_URL=http://127.0.0.1:8080/v1
SAMALM_ARGS=--preset fov360_h5_r3 --set llm.model=samalm-fake --set sim.time_limit=10.0
SAMALM_SIM_ARGS=--set runtime.rejoin=true
SAMALM_RECORDS=/srv/samalm-records
"""

_READ_RECORD = """
import json, sys
from samalm.sim.records import read_record
r = read_record(sys.argv[1])
print(json.dumps({"status": r.status, "steps": r.metrics.steps,
                  "failed_robots": r.metrics.failed_robots,
                  "events": [[e.kind, e.robot, e.step] for e in r.events or []],
                  "commanded": [[d["step"], sorted(d["commands"]), d.get("missing")]
                                for d in r.decisions]}))
"""


def _docker_ok() -> bool:
    return shutil.which("docker") is not None and subprocess.run(
        ["docker", "info"], capture_output=True, timeout=30).returncode == 0


@pytest.fixture(scope="module")
def systemd_container():
    if not _docker_ok():
        pytest.skip("docker engine not available")
    if os.geteuid() != 0:
        pytest.skip("building the base image needs root (debootstrap)")
    built = subprocess.run([str(ROOT / "deploy/build-base-image.sh"), IMAGE],
                           env={**os.environ, "EXTRA_PACKAGES": "systemd,systemd-sysv,dbus"},
                           capture_output=True, text=True, timeout=1200)
    assert built.returncode == 0, built.stdout[-2000:] + built.stderr[-2000:]
    name = f"samalm-systemd-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    python = Path(sys.base_prefix)
    mounts = [f"{ROOT}:{ROOT}:ro"]
    if not python.is_relative_to(ROOT):
        mounts.append(f"{python}:{python}:ro")  # the interpreter .venv links to
    argv = ["docker", "run", "-d", "--name", name, "-e", "container=docker",
            "--cgroupns=host", "-v", "/sys/fs/cgroup:/sys/fs/cgroup:rw", "--cap-add",
            "SYS_ADMIN", "--tmpfs", "/run", "--tmpfs", "/run/lock"]
    for m in mounts:
        argv += ["-v", m]
    started = subprocess.run([*argv, IMAGE, "/sbin/init"], capture_output=True, text=True,
                             timeout=120)
    assert started.returncode == 0, started.stderr
    try:
        state = ""
        for _ in range(60):
            state = _exec(name, "systemctl is-system-running", check=False).stdout.strip()
            if state in ("running", "degraded"):
                break
            time.sleep(1)
        else:
            logs = subprocess.run(["docker", "logs", name], capture_output=True, text=True)
            pytest.skip(f"systemd did not boot in a container here ({state!r}): "
                        f"{(logs.stdout + logs.stderr)[-300:]}")
        yield name
    finally:
        subprocess.run(["docker", "rm", "-f", name], capture_output=True, timeout=120)


def _exec(name: str, script: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(["docker", "exec", name, "bash", "-c", script], capture_output=True,
                          text=True, timeout=300)
    if check:
        assert done.returncode == 0, f"{script}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    return done


def _show(name: str, unit: str, prop: str) -> str:
    return _exec(name, f"systemctl show -p {prop} --value {unit}").stdout.strip()


def _wait_inactive(name: str, unit: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while _exec(name, f"systemctl is-active {unit}", check=False).stdout.strip() in (
            "active", "activating"):
        assert time.monotonic() < deadline, f"{unit} still active after {timeout_s} s"
        time.sleep(0.5)


@pytest.mark.timeout(1500)
def test_systemd_restarts_a_killed_robot_into_its_episode(systemd_container):
    c = systemd_container
    samalm = f"{ROOT}/.venv/bin/samalm"
    # the records outside the StateDirectory: install.sh's drop-in makes them writable
    _exec(c, f"mkdir -p /etc/samalm && cat > /etc/samalm/samalm.env <<'EOF'\n{_ENV}EOF\n"
             "echo 'SAMALM_ROUTER_ARGS=--listen tcp/127.0.0.1:7447' > /etc/samalm/router.env\n"
             f"{ROOT}/deploy/systemd/install.sh --check\n"
             "systemctl daemon-reload\n"
             # 0.2 s a call paces the steps so that the kill lands early in the episode and
             # systemd's restart (RestartSec=1s and a Python start) costs a few steps of it:
             # here under load, failed at step 4 and back at 10. With 0.05 s the kill came at
             # step 19 and a teammate drove into the stopped robot 1 at step 28, before it was
             # back, which ended the episode (a CI run ended at step 27, without the rejoin).
             f"systemd-run --unit=fake-llm {samalm} llm fake --port 8080 --latency 0.2\n"
             "systemctl start samalm-router\n")
    _exec(c, f"{ROOT}/.venv/bin/python -c 'from samalm.runtime.procs import wait_port; "
             "assert wait_port(\"127.0.0.1\", 7447, 10.0)'")
    robots = [f"samalm-robot@{i}" for i in range(3)]
    _exec(c, f"systemctl start {' '.join(robots)}")
    time.sleep(3)  # the robots join the router and wait for a simulator
    _exec(c, "systemctl start samalm-sim@5")
    time.sleep(2.5)  # some steps into the 40-step episode
    killed = _show(c, "samalm-robot@1", "MainPID")
    _exec(c, f"kill -9 {killed}")
    _wait_inactive(c, "samalm-sim@5", 120)
    assert _show(c, "samalm-sim@5", "Result") == "success"
    record = json.loads(_exec(c, f"{ROOT}/.venv/bin/python -c '{_READ_RECORD}' "
                                 "/srv/samalm-records/episode_5.msgpack").stdout)
    seen = [e for e in record["events"] if e[0] != "missing_command"]
    assert record["status"] == "completed", seen
    kinds = [(kind, robot) for kind, robot, _ in record["events"]]
    # failed when its process vanished, back in the same episode once systemd restarted it
    assert ("robot_failed", 1) in kinds and ("robot_rejoined", 1) in kinds, seen
    assert kinds.index(("robot_failed", 1)) < kinds.index(("robot_rejoined", 1)), seen
    rejoined = next(step for kind, robot, step in record["events"]
                    if (kind, robot) == ("robot_rejoined", 1))
    assert record["failed_robots"] == 0, seen
    # and it commands again after it is back (the robots' own commands, not the simulator's)
    after = [ids for step, ids, _ in record["commanded"] if step > rejoined]
    assert after and any("1" in ids for ids in after), record["commanded"][-5:]
    time.sleep(3)  # each robot exits 0 after the result and is restarted for the next episode
    restarts = [int(_show(c, r, "NRestarts")) for r in robots]
    assert restarts[0] >= 1 and restarts[2] >= 1 and restarts[1] >= 2, restarts
    assert _show(c, "samalm-robot@1", "MainPID") != killed
    # a bad id is exit 2: the unit fails at once, with no restart loop
    _exec(c, "systemctl start samalm-robot@9")
    _wait_inactive(c, "samalm-robot@9", 30)
    assert _exec(c, "systemctl is-failed samalm-robot@9", check=False).stdout.strip() == "failed"
    assert _show(c, "samalm-robot@9", "NRestarts") == "0"
    assert _show(c, "samalm-robot@9", "ExecMainStatus") == "2"
    journal = _exec(c, "journalctl -u samalm-robot@9 --no-pager -o cat").stdout
    assert "samalm robot: error: --id: 9 outside 0..2 (sim.robots)" in journal


_EMBEDDED_ENV = """SAMALM_RUN=fleet
SAMALM_CONNECT=tcp/127.0.0.1:7447
SAMALM_LLM_URL=http://127.0.0.1:8080/v1
SAMALM_ARGS={args}
SAMALM_SIM_ARGS=--set runtime.rejoin=true
SAMALM_RECORDS=/var/lib/samalm
SAMALM_LLM_SERVE_ARGS=--host 127.0.0.1 --port 8080 --ready-timeout 600
""".format(args=" ".join([
    # two robots, two steps, no re-query, the short prompt; budgets for a loaded 2-core VM
    "--preset fov360_h5_r3 --set sim.robots=2 --set sim.time_limit=0.5 --set profile=faithful",
    "--set critic.round_limit=0 --set llm.timeout_s=400 --set runtime.round_deadline_s=420",
    "--set runtime.step_deadline_s=420"]))

_READ_ANSWERS = """
import json, sys
from samalm.sim.records import read_record
r = read_record(sys.argv[1])
print(json.dumps({"status": r.status, "steps": r.metrics.steps,
                  "missing": r.metrics.missing_commands,
                  "answers": [e["actor"]["answer_text"] for d in r.decisions
                              for e in d["rounds"][0]["entries"]]}))
"""


def _uid_of(name: str, unit: str) -> int:
    pid = _show(name, unit, "MainPID")
    status = _exec(name, f"cat /proc/{pid}/status").stdout
    return int(next(line.split()[1] for line in status.splitlines() if line.startswith("Uid:")))


@pytest.mark.embedded
@pytest.mark.timeout(1500)
def test_systemd_runs_the_embedded_model_and_a_team_as_a_user(systemd_container):
    """samalm-llm.service (the real embedded model, under ProtectSystem=strict) and a team of
    two robots and the simulator, every unit as an unprivileged user (install.sh --user)."""
    pytest.importorskip("llama_cpp")
    c = systemd_container
    # whatever the other test left standing in this container
    _exec(c, "systemctl stop 'samalm-robot@*' 'samalm-sim@*' samalm-router fake-llm "
             "samalm-llm 2>/dev/null; systemctl reset-failed; true")
    _exec(c, "id samalm >/dev/null 2>&1 || useradd --system --no-create-home "
             "--shell /usr/sbin/nologin samalm")
    # The container's own /root (0700), on the way to this machine's interpreter when it is
    # pyenv's under /root: a user could not start the .venv's python at all. On a host the
    # checkout and its Python sit where the service user can read them.
    _exec(c, f"d={sys.base_prefix}; while [ \"$d\" != / ]; do chmod o+x \"$d\"; "
             "d=$(dirname \"$d\"); done")
    _exec(c, f"mkdir -p /etc/samalm && cat > /etc/samalm/samalm.env <<'EOF'\n"
             f"{_EMBEDDED_ENV}EOF\n"
             "echo 'SAMALM_ROUTER_ARGS=--listen tcp/127.0.0.1:7447' > /etc/samalm/router.env\n"
             f"{ROOT}/deploy/systemd/install.sh --user samalm --check\n"
             "rm -f /var/lib/samalm/episode_3.msgpack\n"
             "systemctl daemon-reload\nsystemctl start samalm-llm samalm-router\n")
    _exec(c, f"{ROOT}/.venv/bin/python -c 'from samalm.runtime.procs import wait_port; "
             "assert wait_port(\"127.0.0.1\", 8080, 600.0) and "
             "wait_port(\"127.0.0.1\", 7447, 10.0)'", check=True)
    assert _show(c, "samalm-llm", "ActiveState") == "active"
    robots = ["samalm-robot@0", "samalm-robot@1"]
    _exec(c, f"systemctl start {' '.join(robots)}")
    time.sleep(3)  # the robots join the router and wait for a simulator
    _exec(c, "systemctl start samalm-sim@3")
    uid = int(_exec(c, "id -u samalm").stdout)
    for unit in ("samalm-llm", "samalm-router", *robots, "samalm-sim@3"):
        assert _uid_of(c, unit) == uid, unit
    _wait_inactive(c, "samalm-sim@3", 1200)
    assert _show(c, "samalm-sim@3", "Result") == "success", _exec(
        c, "journalctl -u samalm-sim@3 --no-pager -o cat | tail -20").stdout
    # the record, in the StateDirectory systemd made for the user
    owner = _exec(c, "stat -c %U /var/lib/samalm /var/lib/samalm/episode_3.msgpack").stdout
    assert owner.split() == ["samalm", "samalm"], owner
    record = json.loads(_exec(c, f"{ROOT}/.venv/bin/python -c '{_READ_ANSWERS}' "
                                 "/var/lib/samalm/episode_3.msgpack").stdout)
    assert record["status"] == "completed" and record["steps"] == 2
    assert record["missing"] == 0
    assert record["answers"] and any(record["answers"]), "the embedded model answered"
    served = _exec(c, "journalctl -u samalm-llm --no-pager -o cat").stdout
    assert "POST /v1/chat/completions" in served, served[-1500:]
