"""Security through the product's own path (``samalm sim/robot`` processes and the runtime's
``Transport``) against deploy/'s secure router (TLS + mTLS, user/password, access control):

* an episode runs with every process under its own identity;
* a client without credentials (no password, no certificate, wrong password) cannot join;
* robot 1 cannot publish robot 2's command, even one whose payload claims to be robot 2's
  (so only the router can stop it): the simulator's subscriber never receives it;
* API keys come from the environment and never appear in logs, configs or records.

tests/deploy/test_secure_router.py checks the ACL with bare zenoh sessions; this module checks
that the runtime's own configuration reaches the same router.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from samalm.config import Config, ZenohConfig, load_config
from samalm.runtime.keys import Keys
from samalm.runtime.launcher import run_episode, write_config_json
from samalm.runtime.messages import CmdMsg, Codec
from samalm.runtime.procs import free_port, samalm_argv, start_child, stop_children
from samalm.runtime.transport import Transport
from samalm.sim.records import read_record
from samalm.state import Velocity
from tests.faults.helpers import alive
from tests.helpers.llm_servers import fake_llm_server, fake_stats

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "deploy" / "zenoh"))
import secure_config  # noqa: E402

ROBOTS = 3
needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl missing")


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    subprocess.run([str(ROOT / "deploy" / "make-certs.sh"), str(d), str(ROBOTS)], check=True,
                   capture_output=True, timeout=60)
    return d


@pytest.fixture(scope="module")
def secure_router(certs: Path) -> Iterator[str]:
    port = free_port()
    conf = certs / "router.json5"
    conf.write_text(secure_config.render(secure_config.build(
        certs=str(certs), robots=ROBOTS, listen=[f"tls/127.0.0.1:{port}"], connect=[],
        router_password=None)))
    proc = subprocess.Popen([sys.executable, str(ROOT / "deploy/zenoh/run_router.py"),
                             str(conf)], stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert "listening on" in line, line
        yield f"tls/localhost:{port}"  # the router's certificate names localhost
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def _zenoh(certs: Path, endpoint: str, who: str | None, *, cert: str | None = "same"
           ) -> ZenohConfig:
    """The ``[zenoh]`` table of identity ``who`` (None: no user/password)."""
    name = who if cert == "same" else cert
    return ZenohConfig(
        mode="client", connect=[endpoint], root_ca=str(certs / "ca.pem"),
        cert=str(certs / f"{name}.pem") if name else "",
        key=str(certs / f"{name}-key.pem") if name else "",
        user=who or "", password_env="SAMALM_ZENOH_PASSWORD", connect_timeout_ms=2000)


def _password(certs: Path, who: str) -> dict[str, str]:
    return {"SAMALM_ZENOH_PASSWORD": (certs / f"{who}.password").read_text().strip()}


async def _open_as(certs: Path, endpoint: str, who: str) -> Transport:
    os.environ["SAMALM_ZENOH_PASSWORD"] = _password(certs, who)["SAMALM_ZENOH_PASSWORD"]
    try:
        return await Transport.open(_zenoh(certs, endpoint, who))
    finally:
        del os.environ["SAMALM_ZENOH_PASSWORD"]


class _Roles:
    """sim + robots as processes, each with its own identity's config file and password."""

    def __init__(self, cfg: Config, certs: Path, endpoint: str, run: str, tmp: Path) -> None:
        self.children = []
        self.record = tmp / f"{run}.msgpack"
        for who in ["sim", *(f"robot{i}" for i in range(ROBOTS))]:
            conf = write_config_json(msgspec.structs.replace(
                cfg, zenoh=_zenoh(certs, endpoint, who)), tmp / f"{run}-{who}.json")
            common = ["--config-json", str(conf), "--run", run]
            extra = (["--seed", "0", "--record", str(self.record)] if who == "sim"
                     else ["--id", who.removeprefix("robot")])
            self.children.append(start_child(
                who, samalm_argv("sim" if who == "sim" else "robot", *common, *extra),
                log_path=tmp / f"{run}-{who}.log", env=_password(certs, who)))

    @property
    def sim(self):
        return self.children[0]


@needs_openssl
@pytest.mark.slow
async def test_episode_over_the_secure_router_and_robot1_cannot_command_robot2(
        certs, secure_router, tmp_path, figure):
    cfg = load_config("fov360_h5_r3", overrides=["method=goal", "sim.time_limit=3.0",
                                                 "runtime.step_deadline_s=2.0"])
    run = "fz-secure"
    k = Keys(run)
    codec = Codec()
    # A test subscriber with the simulator's identity sees what the simulator would see.
    sim_eye = await _open_as(certs, secure_router, "sim")
    rogue = await _open_as(certs, secure_router, "robot1")
    seen: list[tuple[str, CmdMsg]] = []
    sim_eye.subscribe(k.cmd_all, lambda key, p: seen.append((key, codec.decode(p, (CmdMsg,)))))
    roles = None
    stop = asyncio.Event()
    sent = 0

    async def spoof() -> None:
        nonlocal sent
        while not stop.is_set():
            for step in range(16):  # every step of the episode, claiming to be robot 2
                rogue.publish(k.cmd(2), codec.encode(_cmd(step, 2, "rogue")))
                sent += 1
            rogue.publish(k.cmd(1), codec.encode(_cmd(999, 1, "rogue-own-key")))
            await asyncio.sleep(0.02)

    task = asyncio.create_task(spoof())
    try:
        t0 = time.monotonic()
        roles = _Roles(cfg, certs, secure_router, run, tmp_path)
        assert await roles.sim.wait(120.0) == 0, "\n".join(c.log_tail() for c in roles.children)
        for c in roles.children[1:]:
            assert await c.wait(15.0) == 0, c.log_tail()
        wall = time.monotonic() - t0
    finally:
        stop.set()
        await task
        await rogue.close()
        await sim_eye.close()
        if roles is not None:
            await stop_children(roles.children)
    assert alive(c.pid for c in roles.children) == []
    rec = read_record(roles.record)
    assert rec.status == "completed", rec.error
    assert rec.metrics.failed_robots == 0 and rec.metrics.missing_commands == 0
    for d in rec.decisions:
        assert sorted(d["commands"]) == ["0", "1", "2"]
        assert all(c["source"] == "decision" for c in d["commands"].values())
    own = [m for key, m in seen if m is not None and m.source == "rogue-own-key"]
    spoofed = [m for key, m in seen if m is not None and m.source == "rogue"]
    real2 = [m for key, m in seen if key == k.cmd(2) and m is not None and m.source == "decision"]
    assert own, "robot 1's own key is delivered (so the spoofs had a working link)"
    assert spoofed == [] and len(real2) == rec.metrics.steps
    figure("secure router: goal episode wall (s), steps", (round(wall, 1), rec.metrics.steps))
    figure("secure router: spoofed robot-2 commands sent / delivered", (sent, len(spoofed)))


def _cmd(step: int, robot: int, source: str) -> CmdMsg:
    kw = {"episode": 0} if "episode" in CmdMsg.__struct_fields__ else {}
    return CmdMsg(step=step, robot=robot, action=Velocity(1.0, 0.0), source=source, **kw)


@needs_openssl
@pytest.mark.parametrize(("who", "cert", "password"), [
    (None, "robot0", None),  # certificate, no user/password
    ("robot0", None, None),  # password, no certificate
    ("robot0", "same", "wrong"),  # wrong password
    ("robot0", "robot1", None),  # someone else's certificate: joins, may publish nothing
])
def test_robot_process_without_its_credentials_cannot_join(certs, secure_router, tmp_path,
                                                           who, cert, password):
    cfg = load_config("fov360_h5_r3", overrides=["method=goal"])
    cfg = msgspec.structs.replace(cfg, zenoh=_zenoh(certs, secure_router, who, cert=cert))
    conf = write_config_json(cfg, tmp_path / "cfg.json")
    env = {k: v for k, v in os.environ.items() if k != "SAMALM_ZENOH_PASSWORD"}
    if who:
        env["SAMALM_ZENOH_PASSWORD"] = password or _password(certs, who)[
            "SAMALM_ZENOH_PASSWORD"]
    t0 = time.monotonic()
    proc = subprocess.run(samalm_argv("robot", "--config-json", str(conf), "--run", "fz-nocred",
                                      "--id", "0", "--startup-wait-s", "3"),
                          capture_output=True, text=True, timeout=60, env=env)
    took = time.monotonic() - t0
    err = proc.stderr.strip()
    if cert == "robot1":
        # The link is up but the identity matches no subject: its token never reaches
        # anyone, so it sees no simulator and gives up after --startup-wait-s.
        assert proc.returncode == 1 and "sim_never_seen" in err, err
    else:
        assert proc.returncode == 1, err
        assert "cannot open zenoh session" in err and len(err.splitlines()) == 1, err
        assert "Traceback" not in err
    assert took < 20


@pytest.mark.slow
async def test_api_key_from_the_environment_never_reaches_logs_or_records(
        router, tmp_path, monkeypatch, figure):
    secret = "secret-xyz-0123456789"
    monkeypatch.setenv("SAMALM_LLM_API_KEY", secret)
    monkeypatch.setenv("SAMALM_LOG_LEVEL", "debug")  # as chatty as the processes get
    cfg = load_config("fov360_h5_r3", overrides=["method=samalm", "sim.time_limit=0.75",
                                                 "runtime.step_deadline_s=3.0"])
    # The fake server answers 401 unless the request carries "Bearer <key>".
    with fake_llm_server(latency=0.0, api_key_env="SAMALM_LLM_API_KEY") as url:
        rec = await run_episode(cfg, 0, run="fz-apikey", llm_url=url, connect=router,
                                out_dir=tmp_path)
        stats = fake_stats(url)
    assert rec.status == "completed", rec.error
    kinds = {v["error"] for d in rec.decisions for v in d["fallbacks"].values()}
    assert kinds == set(), kinds  # every call was authorised: the key was sent
    assert stats["chat_requests"] > 0
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert any(p.suffix == ".log" for p in files) and any(p.suffix == ".msgpack" for p in files)
    leaks = [str(p) for p in files if secret.encode() in p.read_bytes()]
    assert leaks == []
    assert secret not in msgspec.json.encode(msgspec.to_builtins(rec)).decode()
    figure("api key: files searched, leaks", (len(files), len(leaks)))


@pytest.mark.slow
def test_api_key_never_reaches_an_eval_folder(tmp_path, monkeypatch, figure):
    secret = "secret-xyz-eval-987"
    monkeypatch.setenv("SAMALM_LLM_API_KEY", secret)
    with fake_llm_server(latency=0.0, api_key_env="SAMALM_LLM_API_KEY") as url:
        proc = subprocess.run(
            [sys.executable, "-m", "samalm.cli", "--log-level", "debug", "eval", "--preset",
             "fov360_h5_r3", "--method", "ablation", "--cases", "0:2", "--llm", url, "--out",
             str(tmp_path / "ev"), "--no-progress", "--render", "first", "--json",
             "--set", "sim.time_limit=1.0"],
            capture_output=True, text=True, timeout=300)
        stats = fake_stats(url)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert stats["chat_requests"] > 0 and stats["faults"].get("http401", 0) == 0
    files = [p for p in (tmp_path / "ev").rglob("*") if p.is_file()]
    leaks = [str(p) for p in files if secret.encode() in p.read_bytes()]
    assert leaks == [] and secret not in proc.stdout + proc.stderr
    figure("api key: eval files searched, leaks", (len(files), len(leaks)))


@pytest.mark.slow
def test_credentials_in_the_llm_url_reach_only_the_processes_that_call_it(tmp_path, monkeypatch,
                                                                          figure):
    # A proxy's user:password in --llm: sent as Basic auth, written only to the 0600
    # configuration the children read, never to a record, the summary, a log or a line.
    monkeypatch.delenv("SAMALM_LLM_API_KEY", raising=False)
    password = "pw-proxy-5550123"
    with fake_llm_server(latency=0.0) as url:
        with_user = url.replace("http://", f"http://fleet:{password}@") + "/v1"
        proc = subprocess.run(
            [sys.executable, "-m", "samalm.cli", "--log-level", "debug", "up", "--llm",
             with_user, "--out", str(tmp_path / "up"), "--no-gif", "--set",
             'llm.model="samalm-fake"', "--set", "sim.time_limit=0.75"],
            capture_output=True, text=True, timeout=300)
        stats = fake_stats(url)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (stats["last_auth_scheme"], stats["last_basic_user"]) == ("Basic", "fleet")
    assert f"LLM: {url}/v1" in proc.stdout  # the summary names the endpoint, redacted
    files = [p for p in (tmp_path / "up").rglob("*") if p.is_file()]
    holders = [p for p in files if password.encode() in p.read_bytes()]
    assert [p.name for p in holders] == [next(p.name for p in files
                                              if p.name.endswith(".config.json"))]
    assert holders[0].stat().st_mode & 0o777 == 0o600
    assert password not in proc.stdout + proc.stderr
    figure("url credentials: files searched, holding them", (len(files), len(holders)))
