"""The ``samalm`` command. Each sub-command lives in its own module, imported lazily.

A command module exposes ``configure_parser(parser)`` and ``run(args) -> int``. Errors that are
the user's (bad config, bad flag) print one line and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from samalm.errors import ConfigError, SamalmError
from samalm.logs import configure_logging

DESCRIPTION = ("SAMALM: a team of robots in a human crowd, each robot driven by its own LLM "
               "(actor, local and global critics, a leader chain over Zenoh). Start with "
               "'samalm up'; Table I with 'samalm eval' and 'samalm table'.")

# name -> (module, help)
COMMANDS: dict[str, tuple[str, str]] = {
    "up": ("samalm.runtime.up", "run router, LLM, simulator and robots on this machine"),
    "router": ("samalm.runtime.router_role", "run a Zenoh router"),
    "sim": ("samalm.runtime.sim_role", "run the simulator process"),
    "robot": ("samalm.runtime.robot_role", "run one robot process"),
    "llm": ("samalm.llm.cli", "serve the embedded model, or the fake test server"),
    "eval": ("samalm.eval.cli_eval", "run a method on fixed test cases (Table I)"),
    "table": ("samalm.eval.cli_table", "print the Table I layout from eval folders"),
    "render": ("samalm.sim.render_cli", "render an episode record as GIF or PNG"),
    "sim-bench": ("samalm.sim.bench", "milliseconds per simulator step"),
    "bench": ("samalm.bench_cli", "runtime benchmarks (step, overhead, latency, sweep, llm, "
              "soak, startup, realtime)"),
    "config": ("samalm.config_cli", "print or validate a configuration"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``only``, just that sub-command's module is imported.

    Importing every command module costs ~0.3 s of CPU, more than a robot process needs for
    itself, and every episode starts 1 + N processes.
    """
    parser = _Parser(prog="samalm", description=DESCRIPTION)
    parser.add_argument("--log-level", default=None, help="debug, info, warning (default)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(_module=module)
        if only is not None and name != only:
            continue
        try:
            importlib.import_module(module).configure_parser(p)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            p.set_defaults(_missing=True)
    return parser


def _command_in(argv: list[str]) -> str | None:
    """The sub-command named in ``argv`` (skipping the global options), if any."""
    rest = list(argv)
    while rest:
        word = rest.pop(0)
        if word == "--log-level":
            if rest:
                rest.pop(0)
            continue
        if word.startswith("--log-level="):
            continue
        return word if word in COMMANDS else None
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(_command_in(argv))
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    if getattr(args, "_missing", False):
        print(f"samalm {args.command}: not available in this build", file=sys.stderr)
        return 2
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except ConfigError as exc:
        print(f"samalm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except SamalmError as exc:
        print(f"samalm {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # `samalm table ... | head`: the reader left; say nothing more, like a Unix filter.
        _silence_stdout()
        return 141
    except OSError as exc:
        # A file the user named cannot be written or read (a folder that is not one, a full
        # disk, no permission): the path and the reason, not a traceback. Files that matter
        # are written atomically, so nothing is left half-written.
        print(f"samalm {args.command}: error: {_os_error_line(exc)}", file=sys.stderr)
        return 1


def _os_error_line(exc: OSError) -> str:
    """The path and the reason of an OSError.

    >>> _os_error_line(FileExistsError(17, "File exists", "/etc/hostname"))
    '/etc/hostname: exists and is not a folder'
    >>> _os_error_line(PermissionError(13, "Permission denied", "/root/x"))
    '/root/x: Permission denied'
    """
    import os

    reason = exc.strerror or str(exc)
    if isinstance(exc, FileExistsError) and exc.filename and not os.path.isdir(exc.filename):
        reason = "exists and is not a folder"  # mkdir(parents=True) met a file on the path
    return f"{exc.filename}: {reason}" if exc.filename else reason


def _silence_stdout() -> None:
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


if __name__ == "__main__":
    sys.exit(main())
