#!/usr/bin/env python3
"""The compose "runner": collect the episodes' records, render them, write the results.

It starts after the simulator service completed every configured case (compose
``depends_on: service_completed_successfully``), so it never polls or sleeps. For each case
of ``SAMALM_CASES`` it reads ``<SAMALM_OUT>/case-<k>.msgpack`` (written atomically by the
simulator), renders ``case-<k>.gif`` and ``case-<k>.png`` beside it (``SAMALM_RENDER``:
``first`` (default), ``all`` or ``none``), and writes ``summary.json`` (atomically) with one
row per case and the totals, then prints the rows.

Exit status: 0 when every case has a readable record whose status is "completed" (a timeout
or a collision is a result, not an error), 1 otherwise, 2 on bad settings.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from episodes import parse_cases


def case_row(case: int, path: Path) -> dict[str, Any]:
    from samalm.sim.records import read_record

    try:
        rec = read_record(path)
    except FileNotFoundError:
        return {"case": case, "status": "missing", "error": f"no record at {path.name}"}
    except Exception as exc:  # a corrupt record is reported, never a traceback
        return {"case": case, "status": "unreadable", "error": str(exc).splitlines()[0][:300]}
    m = rec.metrics
    fallbacks = sum(len(d.get("fallbacks") or []) + len(d.get("sim_fallback") or [])
                    for d in rec.decisions if isinstance(d, dict))
    return {
        "case": case, "seed": rec.seed, "status": rec.status, "error": rec.error,
        "success": m.success, "collision": m.collision, "timeout": m.timeout,
        "failed_robots": m.failed_robots, "nav_time": m.nav_time, "steps": m.steps,
        "path_length": m.path_length, "min_human_distance": m.min_human_distance,
        "discomfort_frequency": m.discomfort_frequency, "social_score": m.social_score,
        "missing_commands": m.missing_commands, "decisions": len(rec.decisions),
        "fallbacks": fallbacks, "robot_types": list(rec.robot_types),
        "record": path.name,
    }


def render(path: Path, stem: Path) -> list[str]:
    from samalm.sim.records import read_record
    from samalm.sim.render import render_gif, render_png

    rec = read_record(path)
    render_png(rec, stem.with_suffix(".png"))
    render_gif(rec, stem.with_suffix(".gif"))
    return [stem.with_suffix(".png").name, stem.with_suffix(".gif").name]


def totals(rows: list[dict[str, Any]]) -> dict[str, Any]:
    done = [r for r in rows if r["status"] == "completed"]
    n = len(done)
    return {
        "cases": len(rows), "completed": n,
        "success_rate": sum(r["success"] for r in done) / n if n else None,
        "collision_rate": sum(r["collision"] for r in done) / n if n else None,
        "timeout_rate": sum(r["timeout"] for r in done) / n if n else None,
        "mean_social_score": sum(r["social_score"] for r in done) / n if n else None,
    }


def write_json_atomic(path: Path, data: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are for everyone to read
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main() -> int:
    run = os.environ.get("SAMALM_RUN", "compose")
    out = Path(os.environ.get("SAMALM_OUT") or f"/runs/{run}")
    mode = os.environ.get("SAMALM_RENDER", "first")
    try:
        cases = parse_cases(os.environ.get("SAMALM_CASES", "0:1"))
        if mode not in ("first", "all", "none"):
            raise ValueError(f"SAMALM_RENDER: {mode!r} must be first, all or none")
    except ValueError as exc:
        print(f"samalm-runner: error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, case in enumerate(cases):
        path = out / f"case-{case}.msgpack"
        row = case_row(case, path)
        if row["status"] == "completed" and (mode == "all" or (mode == "first" and i == 0)):
            try:
                row["renderings"] = render(path, out / f"case-{case}")
            except Exception as exc:  # a rendering failure must not lose the results
                row["render_error"] = str(exc).splitlines()[0][:300]
        rows.append(row)
    summary = {"run": run, "cases": cases, "totals": totals(rows), "episodes": rows}
    write_json_atomic(out / "summary.json", summary)
    for r in rows:
        if r["status"] == "completed":
            print(f"case {r['case']}: {'success' if r['success'] else 'failure'} "
                  f"collision={r['collision']} timeout={r['timeout']} steps={r['steps']} "
                  f"SS={r['social_score']:.1f} fallbacks={r['fallbacks']}", flush=True)
        else:
            print(f"case {r['case']}: {r['status']} {r.get('error', '')}", flush=True)
    print(f"samalm-runner: {summary['totals']} -> {out / 'summary.json'}", flush=True)
    return 0 if all(r["status"] == "completed" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
