"""Run one ``samalm`` command under cProfile with a CPU-time clock (for bench/profile_runtime.py).

    python bench/cprofile_role.py OUT.prof robot --config-json ... --id 2

A CPU clock (``time.process_time``) rather than wall time: on a loaded VM a process spends
most of its wall time waiting for a core, which says nothing about its code. Read the result
with ``python -m pstats OUT.prof`` or :func:`top`.
"""

from __future__ import annotations

import cProfile
import pstats
import sys
import time


def top(path: str, n: int = 30, sort: str = "tottime") -> None:
    pstats.Stats(path).sort_stats(sort).print_stats(n)


def main() -> int:
    out, argv = sys.argv[1], sys.argv[2:]
    from samalm.cli import main as samalm_main

    prof = cProfile.Profile(time.process_time)
    code = 1
    try:
        code = prof.runcall(samalm_main, argv)
    finally:
        prof.dump_stats(out)
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
