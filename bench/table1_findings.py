"""The counts behind the README's "What the records say" (Table I with the embedded model),
re-counted from the committed records, so that they can be updated when cases are added.

    python bench/table1_findings.py [ROOT ...]   (default: bench/results/table1/records/*)

Reads `samalm table ROOTS --merge --episodes` (one row per case) and prints, per method and
configuration: outcomes, successes with their cases and SS, the steps at which collisions
happened, and the fallbacks of the whole sweep; then the records' size on disk.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
SAMALM = HERE / ".venv/bin/samalm"


def episode_rows(roots: list[str]) -> dict[tuple[str, str], list[dict[str, str]]]:
    out = subprocess.run([str(SAMALM), "table", *roots, "--merge", "--episodes"],
                         capture_output=True, text=True, check=True).stdout
    rows: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    cell, header = None, None
    for line in out.splitlines():
        if line.startswith("Episodes — "):
            config, _, method = line.removeprefix("Episodes — ").partition("/")
            cell, header = (config.strip(), method.strip()), None
        elif line.startswith("|") and not line.startswith("|---") and cell is not None:
            cols = [c.strip() for c in line.strip("|").split("|")]
            if header is None:
                header = cols
            else:
                rows[cell].append(dict(zip(header, cols, strict=False)))
    return rows


def main(argv: list[str]) -> int:
    roots = argv or sorted(str(p) for p in (HERE / "bench/results/table1/records").iterdir())
    rows = episode_rows(roots)
    fallbacks: Counter[str] = Counter()
    for (config, method), cases in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        outcomes = Counter(r["Outcome"] for r in cases)
        wins = [(r["Case"], r["SS"]) for r in cases if r["Outcome"] == "success"]
        hits = [int(r["Steps"]) for r in cases if r["Outcome"].startswith("collision")]
        fallbacks[method] += sum(int(r["Fallbacks"] or 0) for r in cases)
        steps = (f"collisions at steps {min(hits)}-{max(hits)} (median "
                 f"{statistics.median(hits):g})" if hits else "no collision")
        print(f"{method:16s} {config:14s} n={len(cases):2d} {dict(outcomes)}; "
              f"successes {wins}; {steps}")
    for method in sorted(rows and {m for _, m in rows}):
        hits = [int(r["Steps"]) for (_, m), cases in rows.items() if m == method
                for r in cases if r["Outcome"].startswith("collision")]
        outcomes = Counter(r["Outcome"] for (_, m), cases in rows.items() if m == method
                           for r in cases)
        where = (f", every collision at steps {min(hits)}-{max(hits)}, median "
                 f"{statistics.median(hits):g}" if hits else "")
        print(f"{method}: {dict(outcomes)}{where}")
    total = sum(fallbacks.values())
    print(f"fallbacks of the sweep: {total}, by method {dict(fallbacks)}")
    episodes = [r for cases in rows.values() for r in cases]
    misses = sum(int(r["Deadline misses"] or 0) for r in episodes)
    print(f"{len(episodes)} episodes, {misses} steps that missed their deadline")
    size = sum(p.stat().st_size for r in roots for p in Path(r).rglob("*") if p.is_file())
    print(f"records: {size / 1e6:.1f} MB in {len(roots)} folders")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
