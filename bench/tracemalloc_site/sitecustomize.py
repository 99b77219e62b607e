"""What a long-running robot process allocates and keeps: two ``tracemalloc`` snapshots.

Imported by every Python process that has this folder on ``PYTHONPATH`` (``site`` loads a
``sitecustomize`` module at start-up); it does nothing unless ``SAMALM_TRACEMALLOC_DIR`` is
set, and then only in ``samalm robot --id $SAMALM_TRACEMALLOC_ROBOT`` (default 0, the
leader). That robot traces its allocations (one frame), takes a snapshot after
``SAMALM_TRACEMALLOC_AT`` seconds (default 20: past the start-up imports) and another
``SAMALM_TRACEMALLOC_FOR`` seconds later (default 30), and writes the 25 lines of samalm whose
live allocations grew most in between to ``$SAMALM_TRACEMALLOC_DIR/robot<id>-<pid>.txt``::

    PYTHONPATH=bench/tracemalloc_site SAMALM_TRACEMALLOC_DIR=/tmp/tm \\
        samalm bench soak --robots 5 --episodes 1 --steps 8000

Tracing slows the robot (and so the team) down; the soak's figures of such a run are not the
code's. CPython's free lists keep freed tuples and floats allocated (up to 2 000 tuples of
each size): a line that holds ~2 000 small tuples is a free list, not a leak. Nothing in
samalm imports this module.
"""

from __future__ import annotations

import os
import sys

_DIR = os.environ.get("SAMALM_TRACEMALLOC_DIR")
_ME = os.environ.get("SAMALM_TRACEMALLOC_ROBOT", "0")
_ARGS = sys.argv[1:]

if _DIR and "robot" in _ARGS[:2] and "--id" in _ARGS and _ARGS.index("--id") + 1 < len(_ARGS) \
        and _ARGS[_ARGS.index("--id") + 1] == _ME:
    import threading
    import time
    import tracemalloc

    tracemalloc.start(1)

    def _two_snapshots() -> None:
        time.sleep(float(os.environ.get("SAMALM_TRACEMALLOC_AT", "20")))
        first = tracemalloc.take_snapshot()
        time.sleep(float(os.environ.get("SAMALM_TRACEMALLOC_FOR", "30")))
        second = tracemalloc.take_snapshot()
        only = [tracemalloc.Filter(True, "*/samalm/*")]
        stats = second.filter_traces(only).compare_to(first.filter_traces(only), "lineno")
        path = os.path.join(_DIR, f"robot{_ME}-{os.getpid()}.txt")
        with open(path, "w") as out:
            out.write(f"samalm's live allocations grew by "
                      f"{sum(s.size_diff for s in stats) / 1024:.1f} KiB\n")
            for s in stats[:25]:
                out.write(f"{s}\n")

    threading.Thread(target=_two_snapshots, name="tracemalloc-site", daemon=True).start()
