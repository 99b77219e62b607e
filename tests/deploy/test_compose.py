"""``docker compose up`` runs one short episode end to end, then leaves nothing behind.

Builds the images the way a user does (deploy/build-image.sh: the registry-free base image
when no registry answers, cached; the host's wheels; the app image), starts the generated
3-robot docker-compose.yml under a unique project name with the fake LLM service and a
3-second episode (deploy/compose-run.sh: up -d, wait for the runner), checks the containers
and the results in the mounted folder,
and tears everything down (``down -v --remove-orphans``), verifying that no container or
network of the project remains.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
IMAGE = os.environ.get("SAMALM_IMAGE", "samalm:latest")

pytestmark = [pytest.mark.slow, pytest.mark.docker]


def _compose_cmd() -> list[str] | None:
    """``docker compose`` (v2 plugin) when present, else ``docker-compose`` (v1.29)."""
    if shutil.which("docker") and subprocess.run(
            ["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    return None


def _docker_ok() -> bool:
    return shutil.which("docker") is not None and subprocess.run(
        ["docker", "info"], capture_output=True, timeout=30).returncode == 0


def _project_resources(project: str) -> tuple[str, str]:
    label = f"label=com.docker.compose.project={project}"
    containers = subprocess.run(["docker", "ps", "-aq", "--filter", label],
                                capture_output=True, text=True).stdout.strip()
    networks = subprocess.run(["docker", "network", "ls", "-q", "--filter", label],
                              capture_output=True, text=True).stdout.strip()
    return containers, networks


@pytest.fixture(scope="module")
def image() -> str:
    if not _docker_ok() or _compose_cmd() is None:
        pytest.skip("docker engine or docker compose not available")
    proc = subprocess.run([str(ROOT / "deploy/build-image.sh"), IMAGE], capture_output=True,
                          text=True, timeout=1500)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(proc.stdout.strip().splitlines()[-1])  # "built samalm:latest on ... in Ns: M MB"
    return IMAGE


@pytest.mark.timeout(1800)
def test_compose_runs_one_episode_and_cleans_up(image: str, tmp_path: Path) -> None:
    compose = _compose_cmd()
    assert compose is not None
    project = f"samalmtest{os.getpid()}{uuid.uuid4().hex[:6]}"
    runs = tmp_path / "runs"
    runs.mkdir()
    env = {**os.environ, "SAMALM_IMAGE": image, "SAMALM_RUNS_DIR": str(runs),
           "SAMALM_RUN": "ci", "SAMALM_CASES": "0:1", "SAMALM_LLM_SERVER": "fake",
           "SAMALM_SET": "sim.time_limit=3 sim.humans=2", "SAMALM_RENDER": "first"}
    if os.geteuid() == 0:
        os.chown(runs, 10001, 10001)  # the image's non-root user writes the results
    else:
        env.update(SAMALM_UID=str(os.getuid()), SAMALM_GID=str(os.getgid()))
    base = [*compose, "-p", project, "-f", str(ROOT / "docker-compose.yml"),
            "--project-directory", str(ROOT)]
    try:
        # The README's command: up -d, wait for the runner, print its lines (kept for checks).
        run = subprocess.run([str(ROOT / "deploy/compose-run.sh"), "--no-build", "--keep",
                              "-p", project], env=env, capture_output=True, text=True,
                             timeout=900, cwd=ROOT)
        logs = subprocess.run([*base, "logs", "--no-color"], env=env, capture_output=True,
                              text=True, timeout=60, cwd=ROOT).stdout
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:] + logs[-3000:]
        assert "case 0:" in run.stdout and "runner exit 0" in run.stdout

        # One container, one process loop per robot; each served the episode and exited 0.
        for svc in ("sim", "robot0", "robot1", "robot2"):
            cid = subprocess.run([*base, "ps", "-q", svc], env=env, capture_output=True,
                                 text=True, timeout=60, cwd=ROOT).stdout.strip()
            state = json.loads(subprocess.run(["docker", "inspect", cid], capture_output=True,
                                              text=True).stdout)[0]["State"]
            assert (state["Status"], state["ExitCode"]) == ("exited", 0), (svc, logs[-3000:])

        out = runs / "ci"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["totals"]["cases"] == 1 and summary["totals"]["completed"] == 1
        (row,) = summary["episodes"]
        assert row["status"] == "completed" and row["seed"] == 0
        # 3 s at dt 0.25 s is 12 steps, unless the episode ended early (collision/arrival).
        assert 1 <= row["steps"] <= 12
        assert row["steps"] == 12 or row["collision"] or row["success"]
        assert len(row["robot_types"]) == 3
        assert row["decisions"] >= 1  # the robots decided over the chain, step by step

        from samalm.sim.records import read_record

        rec = read_record(out / "case-0.msgpack")
        assert rec.status == "completed" and rec.seed == 0
        assert len(rec.steps) == rec.metrics.steps + 1  # initial state + one per step
        assert {d["leader"] for d in rec.decisions} == {0}  # lowest id leads
        assert (out / "case-0.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / "case-0.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    finally:
        down = subprocess.run([*base, "down", "-v", "--remove-orphans", "-t", "10"], env=env,
                              capture_output=True, text=True, timeout=300, cwd=ROOT)
        containers, networks = _project_resources(project)
        assert down.returncode == 0, down.stderr[-2000:]
        assert containers == "" and networks == "", (containers, networks)
