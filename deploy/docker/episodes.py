#!/usr/bin/env python3
"""Run one SAMALM role for each configured episode, one process per episode, in order.

``samalm sim`` and ``samalm robot`` each serve ONE episode in one run namespace and exit. In
a deployment of long-lived containers (docker compose, one container per robot) every
container runs this loop, so that all of them agree, without talking to each other, on the
namespace of episode k: ``<SAMALM_RUN>-c<case>``. The simulator of case k writes
``<SAMALM_OUT>/case-<case>.msgpack``; the robots of case k start as soon as case k-1 ended
for them and wait for the simulator (``--startup-wait-s``).

Environment: ``SAMALM_RUN`` (base namespace, default "compose"), ``SAMALM_CASES`` (test cases
= seeds, ``START:STOP`` or ``K,K,...``; default ``0:1``), ``SAMALM_OUT`` (record folder, default
``/runs/<SAMALM_RUN>``), and the configuration all roles share: ``SAMALM_PRESET``,
``SAMALM_CONFIG`` (TOML path), ``SAMALM_SET`` (``key=value ...``); the simulator waits
``SAMALM_WAIT_ROBOTS_S`` (120) for the robots.

    samalm-episodes sim -- --connect tcp/router:7447 --preset fov90_h5_r3
    samalm-episodes robot -- --id 0 --connect tcp/router:7447 --llm http://llm:8080/v1

Exit status: 0 when every episode's process exited 0 (for the simulator: when it wrote every
record, a crashed episode's included), else 1 (the loop still runs every episode: one crash
costs one episode); 2 on bad arguments; 143 on SIGTERM (forwarded to the running episode).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

_RUN_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,48}$")


def parse_cases(text: str) -> list[int]:
    """``"0:3"`` -> [0, 1, 2]; ``"4,7"`` -> [4, 7]; ``"5"`` -> [5]."""
    text = text.strip()
    try:
        if ":" in text:
            start, stop = (int(p) for p in text.split(":", 1))
            cases = list(range(start, stop))
        else:
            cases = [int(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise ValueError(f"SAMALM_CASES: {text!r} must be START:STOP or K,K,...") from None
    if not cases or min(cases) < 0:
        raise ValueError(f"SAMALM_CASES: {text!r} selects no case (cases are seeds >= 0)")
    return cases


def namespace(run: str, case: int) -> str:
    return f"{run}-c{case}"


def config_args(env: dict[str, str]) -> list[str]:
    """The configuration every role of a run must share, from the environment.

    ``SAMALM_PRESET`` (default "default"), ``SAMALM_CONFIG`` (a TOML file inside the
    container), ``SAMALM_SET`` (whitespace-separated ``key=value`` overrides).
    """
    preset = env.get("SAMALM_PRESET") or "default"
    argv = ["--preset", preset]
    if env.get("SAMALM_CONFIG"):
        argv += ["--config", env["SAMALM_CONFIG"]]
    sets = env.get("SAMALM_SET", "").split()
    for item in sets:
        if "=" not in item:
            raise ValueError(f"SAMALM_SET: {item!r} must be key=value")
    for item in [*sets, *embedded_budgets(env, preset, env.get("SAMALM_CONFIG"), sets)]:
        argv += ["--set", item]
    return argv


def embedded_budgets(env: dict[str, str], preset: str, config: str | None, sets: list[str]
                     ) -> list[str]:
    """With the embedded model (``SAMALM_LLM_SERVER=embedded``, compose's default) and an LLM
    method, the budgets a CPU needs for the keys the configuration leaves unset, as
    ``samalm up`` and ``samalm eval`` take them (``samalm.llm.embedded.EMBEDDED_BUDGETS``).
    Raises ``samalm.errors.ConfigError`` for a configuration samalm refuses."""
    if env.get("SAMALM_LLM_SERVER") != "embedded":
        return []
    from samalm.llm.embedded import embedded_budgets as take

    return take(preset, config, sets)


def episode_argv(role: str, run: str, case: int, out: Path, extra: list[str],
                 env: dict[str, str]) -> list[str]:
    argv = ["samalm", role, "--run", namespace(run, case), *config_args(env)]
    if role == "sim":
        argv += ["--seed", str(case), "--record", str(out / f"case-{case}.msgpack"),
                 "--wait-robots-s", env.get("SAMALM_WAIT_ROBOTS_S") or "120"]
    return argv + extra


class _Stop:
    def __init__(self) -> None:
        self.requested = False
        self.child: subprocess.Popen[bytes] | None = None

    def __call__(self, signum: int, _frame: object) -> None:
        self.requested = True
        if self.child is not None and self.child.poll() is None:
            self.child.send_signal(signum)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("role", choices=["sim", "robot"])
    p.add_argument("extra", nargs=argparse.REMAINDER, help="-- then arguments for the role")
    args = p.parse_args(argv)
    extra = args.extra[1:] if args.extra[:1] == ["--"] else args.extra
    run = os.environ.get("SAMALM_RUN", "compose")
    if not _RUN_RE.match(run):
        print(f"samalm-episodes: error: SAMALM_RUN {run!r} must match [A-Za-z0-9_.-]{{1,48}}",
              file=sys.stderr)
        return 2
    env = dict(os.environ)
    from samalm.errors import ConfigError

    try:
        cases = parse_cases(env.get("SAMALM_CASES", "0:1"))
        config_args(env)
    except (ValueError, ConfigError) as exc:
        print(f"samalm-episodes: error: {exc}", file=sys.stderr)
        return 2
    out = Path(os.environ.get("SAMALM_OUT") or f"/runs/{run}")
    if args.role == "sim":
        out.mkdir(parents=True, exist_ok=True)
    stop = _Stop()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    failed = 0
    for case in cases:
        if stop.requested:
            break
        cmd = episode_argv(args.role, run, case, out, extra, env)
        t0 = time.monotonic()
        stop.child = subprocess.Popen(cmd)
        code = stop.child.wait()
        stop.child = None
        # A simulator that wrote its record did its job even if the episode crashed (the
        # record says so, and the runner reports it); no record is the failure.
        ok = (out / f"case-{case}.msgpack").is_file() if args.role == "sim" else code == 0
        failed += not ok
        print(f"samalm-episodes: {args.role} case {case} ({namespace(run, case)}) exit {code}"
              f" in {time.monotonic() - t0:.1f}s", file=sys.stderr, flush=True)
    if stop.requested:
        return 143
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
