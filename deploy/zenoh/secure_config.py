#!/usr/bin/env python3
"""Write a Zenoh router configuration with TLS, user/password authentication and access control.

The access-control model (Zenoh 1.x ``access_control``), default deny:

* every identity in the credentials dictionary may *receive* anything under ``samalm/**`` and
  declare subscribers, liveliness subscribers and queries there (reading is not the threat);
* robot N may *publish* (put, delete, liveliness token, queryable, reply) only on
  ``samalm/*/robot/N/**``, ``samalm/*/chain/*/N`` (chain messages to any robot, or to all of
  them on ``chain/all/N``, keyed by their sender), ``samalm/*/alive/robot/N`` and
  ``samalm/*/sim/trace/N`` (its decision trace when it leads); receivers drop a message
  whose sender is not its key's, so no robot can speak for another, not even for the leader;
* the simulator publishes only on ``samalm/*/sim/**``, ``samalm/*/episode/**`` and
  ``samalm/*/alive/sim/**``;
* the runner (operator/launcher identity) and other routers (identity ``router``, for
  router-to-router links between hosts) may do everything.

Each identity's subject matches the username AND the TLS client certificate's common name
(``cert_common_names``), so a stolen password without its certificate does not join, and a
certificate without its password does not either. Routers are matched by their certificate
(CN ``router``) alone, because the router that opens a link to another host's router sees no
username from the listening side. Certificates and passwords come from
``deploy/make-certs.sh``.

Usage::

    python3 deploy/zenoh/secure_config.py --certs DIR [--robots 5] [--listen tls/0.0.0.0:7448]
        [--connect tls/HOST_A:7448 ...] [--router-password-file DIR/router.password] [--out FILE]

Only the standard library is used, so it runs on any host with Python 3.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ALL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
]
READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"]
WRITE_MESSAGES = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]
DEFAULT_CERTS = "/etc/samalm/certs"
DEFAULT_LISTEN = "tls/0.0.0.0:7448"


def robot_keys(robot: int) -> list[str]:
    """Keys robot ``robot`` may publish on, in every run namespace."""
    return [
        f"samalm/*/robot/{robot}/**",
        f"samalm/*/chain/*/{robot}",
        f"samalm/*/alive/robot/{robot}",
        f"samalm/*/sim/trace/{robot}",
    ]


SIM_KEYS = ["samalm/*/sim/**", "samalm/*/episode/**", "samalm/*/alive/sim/**"]


def identities(robots: int) -> list[str]:
    return ["sim", "runner", *(f"robot{i}" for i in range(robots))]


def build(
    *,
    certs: str,
    robots: int,
    listen: list[str],
    connect: list[str],
    router_password: str | None,
) -> dict:
    """The router configuration as a JSON-compatible dict (JSON is valid JSON5)."""
    ids = identities(robots)
    rules: list[dict] = [
        {"id": "receive", "permission": "allow", "flows": ["egress"],
         "messages": ALL_MESSAGES, "key_exprs": ["samalm/**"]},
        {"id": "read", "permission": "allow", "flows": ["ingress"],
         "messages": READ_MESSAGES, "key_exprs": ["samalm/**"]},
        {"id": "sim-publish", "permission": "allow", "flows": ["ingress"],
         "messages": WRITE_MESSAGES, "key_exprs": SIM_KEYS},
        {"id": "everything", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ALL_MESSAGES, "key_exprs": ["samalm/**"]},
    ]
    rules += [
        {"id": f"robot{i}-publish", "permission": "allow", "flows": ["ingress"],
         "messages": WRITE_MESSAGES, "key_exprs": robot_keys(i)}
        for i in range(robots)
    ]
    subjects = [{"id": name, "usernames": [name], "cert_common_names": [name]}
                for name in ids]
    # A router is known by its certificate alone: on the side that opened a router-to-router
    # link the other router sent no username (only listeners check passwords), but both
    # sides see each other's certificate (mTLS).
    subjects.append({"id": "router", "cert_common_names": ["router"]})
    policies = [
        {"id": "all-read", "rules": ["receive", "read"], "subjects": [*ids, "router"]},
        {"id": "sim", "rules": ["sim-publish"], "subjects": ["sim"]},
        {"id": "operators", "rules": ["everything"], "subjects": ["runner", "router"]},
    ]
    policies += [
        {"id": f"robot{i}", "rules": [f"robot{i}-publish"], "subjects": [f"robot{i}"]}
        for i in range(robots)
    ]
    usrpwd: dict = {"dictionary_file": f"{certs}/credentials.txt"}
    if router_password is not None:
        # Used when this router connects to another host's router.
        usrpwd.update(user="router", password=router_password)
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect, "timeout_ms": -1},
        "scouting": {"delay": 0, "multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": {
            "link": {
                # Plain tcp is refused: only TLS links are accepted or opened.
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{certs}/ca.pem",
                    "listen_certificate": f"{certs}/router.pem",
                    "listen_private_key": f"{certs}/router-key.pem",
                    # mTLS: clients must present a certificate signed by the CA.
                    "enable_mtls": True,
                    "connect_certificate": f"{certs}/router.pem",
                    "connect_private_key": f"{certs}/router-key.pem",
                    "verify_name_on_connect": True,
                },
                # As samalm.runtime.transport sets for its own sessions: without the grace a
                # queue full for 1 ms drops a message, and the step waits its whole deadline.
                "tx": {"queue": {"size": {"data": 16},
                                 "congestion_control": {"drop": {"wait_before_drop": 50000}}}},
            },
            "auth": {"usrpwd": usrpwd},
        },
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        },
    }


HEADER = """\
// Zenoh router with TLS (mTLS), user/password authentication and access control.
// GENERATED by deploy/zenoh/secure_config.py (edit that, not this); see its docstring for
// the access-control model. Certificates and credentials: deploy/make-certs.sh.
"""


def render(config: dict) -> str:
    return HEADER + json.dumps(config, indent=2) + "\n"


def write_atomic(path: Path, text: str) -> None:
    """The file holds a password when --router-password-file is given: mode 0600."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--certs", default=DEFAULT_CERTS, help="folder from make-certs.sh, as the "
                   "router sees it (default %(default)s)")
    p.add_argument("--robots", type=int, default=5, help="robot identities (default 5)")
    p.add_argument("--listen", action="append", default=None,
                   help=f"endpoint to listen on (default {DEFAULT_LISTEN}; repeatable)")
    p.add_argument("--connect", action="append", default=[],
                   help="another host's router, e.g. tls/10.0.0.1:7448 (repeatable)")
    p.add_argument("--router-password-file", default=None,
                   help="router.password from make-certs.sh; needed with --connect")
    p.add_argument("--out", default="-", help="output file (default stdout)")
    args = p.parse_args(argv)
    if args.robots < 1:
        p.error("--robots must be >= 1")
    for ep in [*(args.listen or []), *args.connect]:
        if not ep.startswith("tls/"):
            p.error(f"endpoint {ep!r} must be tls/HOST:PORT (plain tcp is refused)")
    if args.connect and not args.router_password_file:
        p.error("--connect needs --router-password-file (routers authenticate to each other)")
    password = None
    if args.router_password_file:
        try:
            password = Path(args.router_password_file).read_text().strip()
        except OSError as exc:
            p.error(f"--router-password-file: {exc.strerror}: {args.router_password_file}")
    text = render(build(certs=args.certs.rstrip("/"), robots=args.robots,
                        listen=args.listen or [DEFAULT_LISTEN], connect=args.connect,
                        router_password=password))
    if args.out == "-":
        sys.stdout.write(text)
    else:
        write_atomic(Path(args.out), text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
