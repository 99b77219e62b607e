"""Import a library without the optional packages it loads for features samalm never uses.

structlog imports rich (pretty tracebacks on a terminal) and httpx imports click, pygments
and rich (its command-line client) whenever they are installed, and samalm installs rich
for eval's progress bars. In every robot, simulator and server process that is 70-90 ms of
CPU spent at start, on the cores that all of a team's processes share while they start
(``samalm bench startup``). While the library imports, :func:`hidden` makes those packages
look absent, so its optional import takes the fallback it has for a machine without them;
afterwards they import as usual. The window is process-wide: samalm uses it at module import
time, where no other thread imports those names (another thread's ``import rich`` inside it
would fail).

>>> import sys
>>> with hidden("samalm_no_such_extra"):
...     try:
...         import samalm_no_such_extra
...     except ImportError:
...         print("absent")
absent
>>> "samalm_no_such_extra" in sys.modules
False
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

__all__ = ["hidden"]


@contextlib.contextmanager
def hidden(*names: str) -> Iterator[None]:
    """Within the block, ``import NAME`` raises ImportError for each name not yet imported."""
    added = [n for n in names if n not in sys.modules]
    for name in added:
        sys.modules[name] = None  # type: ignore[assignment]  # the import system's "absent"
    try:
        yield
    finally:
        for name in added:
            if name in sys.modules and sys.modules[name] is None:
                del sys.modules[name]
