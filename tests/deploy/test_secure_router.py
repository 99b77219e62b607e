"""The secure router configuration (TLS + mTLS, user/password, access control) really enforces.

A router runs from deploy/zenoh/secure-router.json5's generator with certificates from
deploy/make-certs.sh, as its own process (deploy/zenoh/run_router.py, the deployment path);
the clients are in-process sessions. Checked: the right identities join and deliver their own
keys; a client without password, without certificate or with a wrong password cannot join;
robot 1 cannot publish robot 2's command, a simulator observation, or robot 2's liveliness.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "deploy" / "zenoh"))
import secure_config  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")

ROBOTS = 3
NO_CERT = "-"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    subprocess.run([str(ROOT / "deploy" / "make-certs.sh"), str(d), str(ROBOTS)], check=True,
                   capture_output=True, timeout=60)
    return d


@contextlib.contextmanager
def _secure_router(certs: Path, name: str, *, listen: str, connect: list[str]) -> Iterator[None]:
    """A secure router process from the generator's config; stopped by PID, exit 0 checked."""
    cfg_file = certs / f"{name}.json5"
    password = (certs / "router.password").read_text().strip() if connect else None
    cfg_file.write_text(secure_config.render(secure_config.build(
        certs=str(certs), robots=ROBOTS, listen=[listen], connect=connect,
        router_password=password)))
    proc = subprocess.Popen([sys.executable, str(ROOT / "deploy/zenoh/run_router.py"),
                             str(cfg_file)], stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()  # one line once listening, or an error
        assert "listening on" in line, line
        yield
    finally:
        proc.terminate()
        try:
            assert proc.wait(timeout=10) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.fixture(scope="module")
def router(certs: Path) -> Iterator[int]:
    port = _free_port()
    with _secure_router(certs, "router", listen=f"tls/127.0.0.1:{port}", connect=[]):
        yield port


def _client_config(port: int, certs: Path, *, user: str | None, cert: str | None,
                   password: str | None = None) -> zenoh.Config:
    tls: dict = {"root_ca_certificate": str(certs / "ca.pem")}
    if cert:
        # A client sends its certificate only with enable_mtls set on its side too.
        tls.update(enable_mtls=True, connect_certificate=str(certs / f"{cert}.pem"),
                   connect_private_key=str(certs / f"{cert}-key.pem"))
    c: dict = {"mode": "client",
               "connect": {"endpoints": [f"tls/localhost:{port}"], "timeout_ms": 1000},
               "scouting": {"delay": 0, "multicast": {"enabled": False}},
               "transport": {"link": {"tls": tls}}}
    if user:
        pw = password or (certs / f"{user}.password").read_text().strip()
        c["transport"]["auth"] = {"usrpwd": {"user": user, "password": pw}}
    return zenoh.Config.from_json5(json.dumps(c))


class _Inbox:
    def __init__(self) -> None:
        self.keys: list[str] = []
        self._cv = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._cv:
            self.keys.append(str(sample.key_expr))
            self._cv.notify_all()

    def wait_for(self, key: str, timeout: float = 3.0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: key in self.keys, timeout)


@pytest.fixture
def open_client(router: int, certs: Path) -> Iterator:
    sessions: list[zenoh.Session] = []

    def _open(user: str | None, cert: str | None = None, password: str | None = None,
              port: int = router):
        cert = None if cert == NO_CERT else (cert or user)
        s = zenoh.open(_client_config(port, certs, user=user, cert=cert, password=password))
        sessions.append(s)
        return s

    try:
        yield _open
    finally:
        for s in sessions:
            s.close()


def test_committed_config_is_the_generator_default() -> None:
    committed = (ROOT / "deploy/zenoh/secure-router.json5").read_text()
    assert committed == secure_config.render(secure_config.build(
        certs=secure_config.DEFAULT_CERTS, robots=5, listen=[secure_config.DEFAULT_LISTEN],
        connect=[], router_password=None))
    zenoh.Config.from_file(str(ROOT / "deploy/zenoh/secure-router.json5"))  # zenoh accepts it


def test_robot_publishes_own_command_but_not_another_robots(open_client) -> None:
    sim, r1 = open_client("sim"), open_client("robot1")
    inbox = _Inbox()
    sub = sim.declare_subscriber("samalm/t1/robot/*/cmd", inbox)
    time.sleep(0.3)  # let the subscription reach the router
    r1.put("samalm/t1/robot/2/cmd", b"spoof")
    r1.put("samalm/t1/robot/1/cmd", b"own")  # sent after the spoof on the same link
    assert inbox.wait_for("samalm/t1/robot/1/cmd")
    time.sleep(0.2)
    assert inbox.keys == ["samalm/t1/robot/1/cmd"]
    sub.undeclare()


def test_robot_sends_chain_messages_and_traces_only_as_itself(open_client) -> None:
    sim, r1, r2 = open_client("sim"), open_client("robot1"), open_client("robot2")
    chain, everyone, traces = _Inbox(), _Inbox(), _Inbox()
    subs = [r2.declare_subscriber("samalm/t3/chain/2/*", chain),
            r2.declare_subscriber("samalm/t3/chain/all/*", everyone),
            sim.declare_subscriber("samalm/t3/sim/trace/*", traces)]
    time.sleep(0.3)
    r1.put("samalm/t3/chain/2/0", b"as the leader")  # robot 1 posing as robot 0
    r1.put("samalm/t3/chain/all/0", b"as the leader, to all")
    r1.put("samalm/t3/sim/trace/0", b"as the leader")
    r1.put("samalm/t3/chain/2/1", b"own")  # sent after the spoofs on the same link
    r1.put("samalm/t3/chain/all/1", b"own, to all")
    r1.put("samalm/t3/sim/trace/1", b"own")
    assert chain.wait_for("samalm/t3/chain/2/1") and traces.wait_for("samalm/t3/sim/trace/1")
    assert everyone.wait_for("samalm/t3/chain/all/1")
    time.sleep(0.2)
    assert chain.keys == ["samalm/t3/chain/2/1"] and traces.keys == ["samalm/t3/sim/trace/1"]
    assert everyone.keys == ["samalm/t3/chain/all/1"]
    for sub in subs:
        sub.undeclare()


def test_robot_cannot_fake_observations_or_liveliness(open_client) -> None:
    sim, r1, r2 = open_client("sim"), open_client("robot1"), open_client("robot2")
    inbox = _Inbox()
    r2.declare_subscriber("samalm/t2/sim/obs/2", inbox)
    time.sleep(0.3)
    r1.put("samalm/t2/sim/obs/2", b"fake")
    sim.put("samalm/t2/sim/obs/2", b"real")
    assert inbox.wait_for("samalm/t2/sim/obs/2")
    time.sleep(0.2)
    assert len(inbox.keys) == 1  # only the simulator's
    own = r1.liveliness().declare_token("samalm/t2/alive/robot/1")
    fake = r1.liveliness().declare_token("samalm/t2/alive/robot/2")
    time.sleep(0.3)
    alive = sorted(str(r.ok.key_expr) for r in sim.liveliness().get("samalm/t2/alive/**",
                                                                       timeout=2) if r.ok)
    assert alive == ["samalm/t2/alive/robot/1"]
    own.undeclare()
    fake.undeclare()


@pytest.mark.parametrize(("user", "cert", "password"), [
    (None, "robot1", None),  # certificate but no user/password
    ("robot1", NO_CERT, None),  # password but no client certificate (mTLS)
    ("robot1", "robot1", "wrong"),  # wrong password
])
def test_client_without_credentials_cannot_join(open_client, user, cert, password) -> None:
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        open_client(user, cert, password)
    assert time.monotonic() - t0 < 5  # refused within the client's connect timeout


def test_password_with_someone_elses_certificate_publishes_nothing(open_client) -> None:
    # Joins (the certificate is valid) but matches no subject: default deny.
    sim, mixed = open_client("sim"), open_client("robot1", cert="robot2")
    inbox = _Inbox()
    sim.declare_subscriber("samalm/t3/robot/*/cmd", inbox)
    time.sleep(0.3)
    mixed.put("samalm/t3/robot/1/cmd", b"x")
    mixed.put("samalm/t3/robot/2/cmd", b"x")
    time.sleep(0.5)
    assert inbox.keys == []


def test_two_secure_routers_link_and_both_enforce(certs: Path, open_client) -> None:
    # Host A's router (the module's) and host B's, which connects to A over TLS as "router".
    port_a = _free_port()
    port_b = _free_port()
    with _secure_router(certs, "router-a", listen=f"tls/127.0.0.1:{port_a}", connect=[]), \
            _secure_router(certs, "router-b", listen=f"tls/127.0.0.1:{port_b}",
                           connect=[f"tls/localhost:{port_a}"]):
        sim = open_client("sim", port=port_a)
        r1 = open_client("robot1", port=port_b)  # a robot on host B, on its local router
        inbox = _Inbox()
        sim.declare_subscriber("samalm/t4/robot/*/cmd", inbox)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # until the routers have linked
            r1.put("samalm/t4/robot/1/cmd", b"own")
            if inbox.wait_for("samalm/t4/robot/1/cmd", timeout=0.3):
                break
        assert "samalm/t4/robot/1/cmd" in inbox.keys, "routers did not link over TLS"
        r1.put("samalm/t4/robot/2/cmd", b"spoof")
        r1.put("samalm/t4/robot/1/cmd", b"own-again")
        time.sleep(0.5)
        assert set(inbox.keys) == {"samalm/t4/robot/1/cmd"}
