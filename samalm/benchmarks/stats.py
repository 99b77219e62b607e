"""Small statistics and machine facts shared by the benchmarks (pure, no I/O but os facts).

>>> percentile([1.0, 2.0, 3.0, 4.0], 50)
2.5
>>> summary([0.001, 0.002, 0.004], scale=1000.0)["p50"]
2.0
"""

from __future__ import annotations

import math
import os
import platform
import statistics
from collections.abc import Sequence
from typing import Any

__all__ = ["machine", "median", "percentile", "summary"]


def percentile(xs: Sequence[float], q: float) -> float:
    """Linear-interpolated percentile ``q`` in [0, 100] (numpy's default); NaN when empty."""
    if not xs:
        return math.nan
    s = sorted(xs)
    pos = (len(s) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def median(xs: Sequence[float]) -> float:
    return statistics.median(xs) if xs else math.nan


def summary(xs: Sequence[float], *, scale: float = 1.0, digits: int = 3) -> dict[str, Any]:
    """p50/p90/p99/mean/min/max of ``xs`` times ``scale`` (e.g. 1000 for ms), and n."""
    if not xs:
        return {"n": 0}
    v = [x * scale for x in xs]
    return {"p50": round(percentile(v, 50), digits), "p90": round(percentile(v, 90), digits),
            "p99": round(percentile(v, 99), digits), "mean": round(statistics.fmean(v), digits),
            "min": round(min(v), digits), "max": round(max(v), digits), "n": len(v)}


def machine() -> dict[str, Any]:
    """Where a figure came from: cores, load, CPU model (these VMs are shared and noisy)."""
    model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpus": os.cpu_count(), "cpu": model, "loadavg_1m": round(os.getloadavg()[0], 2),
            "python": platform.python_version()}
