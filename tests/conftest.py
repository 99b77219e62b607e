"""Suite-wide set-up.

A job that a non-interactive shell starts in the background (``make test &`` in a CI script)
inherits SIGINT *ignored*; Python then never turns SIGINT into KeyboardInterrupt, and neither
do the processes the tests start, so the Ctrl-C tests would see an eval that runs to the end.
The tests send SIGINT as a user at a terminal does, so the suite restores the default here:
an installed handler is reset to the default in every child at exec, an ignored one is not.
"""

from __future__ import annotations

import signal

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
