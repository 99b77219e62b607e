"""Read a systemd unit's command line as systemd would run it, for tests on machines where
systemd is not PID 1 (no unit can be started, but its command can).

Only what SAMALM's units use: ``%i`` and ``%%`` specifiers; ``${VAR}`` (one word, empty when
unset) and a word that is exactly ``$VAR`` (split on white space, none when unset), the rules
of systemd.service(5), "Command lines"; ``KEY=VALUE`` environment files with ``#`` comments.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

_BRACED = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")
_BARE = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


def unit_values(path: Path, key: str, section: str = "Service") -> list[str]:
    """Every value of ``key`` in ``[section]`` of a unit file, in order."""
    values, current = [], None
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
            continue
        name, sep, value = line.partition("=")
        if sep and current == section and name.strip() == key:
            values.append(value.strip())
    return values


def env_file(path: Path) -> dict[str, str]:
    """An ``EnvironmentFile=``'s variables."""
    out = {}
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        name, sep, value = line.partition("=")
        if sep:
            out[name.strip()] = value.strip()
    return out


def exec_argv(unit: Path, env: dict[str, str], instance: str = "") -> list[str]:
    """The unit's one ``ExecStart=`` as an argv, with specifiers and variables expanded."""
    [line] = unit_values(unit, "ExecStart")
    argv: list[str] = []
    for word in shlex.split(line):
        word = word.replace("%%", "\0").replace("%i", instance).replace("\0", "%")
        bare = _BARE.fullmatch(word)
        if bare:
            argv += env.get(bare.group(1), "").split()
            continue
        argv.append(_BRACED.sub(lambda m: env.get(m.group(1), ""), word))
    return argv
