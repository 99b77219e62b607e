"""``samalm table DIR...``: the Table I layout from eval folders.

Finds every eval folder (one with a manifest) at or below each DIR, summarises each readable
record, and prints Table I (rows = methods, columns = configurations, SR and SS) and the detail
table as Markdown. ``--csv``/``--markdown`` also write files, ``--plot`` a bar chart,
``--steps-plot RECORD`` the per-step Z/ω/rounds plot of one episode; ``--json`` ends the output
with one JSON line ``{"rows": [...]}`` (plus the top-level figures when there is one row).

The same variant found under two DIRs is two rows (two models, two machines to compare), unless
``--merge``: then folders with the same preset, label, model and result-affecting config are
pooled into one row (a sweep split over processes or machines), each case counted once.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from samalm.errors import ConfigError
from samalm.eval.store import (
    LLM_FREE,
    EvalFolder,
    atomic_write_bytes,
    comparable_config,
    find_folders,
    load_record,
    was_interrupted,
)
from samalm.eval.summary import EpisodeSummary, summarize
from samalm.eval.table import Row, aggregate, csv_text, json_payload, markdown, paired_markdown

__all__ = [
    "collect_rows",
    "configure_parser",
    "emit",
    "episodes_text",
    "folder_summaries",
    "pooled_summaries",
    "run",
    "write_steps_plot",
]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dirs", nargs="+", metavar="DIR", help="eval folder(s) (samalm eval --out)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    parser.add_argument("--csv", metavar="FILE", help="also write the rows as CSV")
    parser.add_argument("--markdown", metavar="FILE", help="also write the tables as Markdown")
    parser.add_argument("--plot", nargs="?", const="", metavar="PNG",
                        help="bar chart of SR/SS (default DIR/table1.png)")
    parser.add_argument("--steps-plot", metavar="RECORD",
                        help="per-step Z, ω and re-query rounds of one case-K.msgpack")
    parser.add_argument("--episodes", action="store_true",
                        help="also list every episode (outcome, steps, SS, LLM figures, error)")
    parser.add_argument("--cases", metavar="SPEC",
                        help="only these cases, e.g. 0:5 (a paired comparison on a prefix)")
    parser.add_argument("--merge", action="store_true",
                        help="pool the same variant (preset, label, model, config) found under "
                             "several DIRs into one row; a case in two folders counts once")


def emit(text: str = "", *, file=None) -> None:
    """print(), but a closed pipe (``samalm table DIR | head``) ends quietly, no traceback."""
    import os

    try:
        print(text, file=file or sys.stdout, flush=True)
    except BrokenPipeError:
        # Point stdout at /dev/null so the interpreter's final flush does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        raise SystemExit(0) from None


def folder_summaries(folder: EvalFolder, cases: Sequence[int] | None = None
                     ) -> tuple[list[EpisodeSummary], list[int], list[int]]:
    """Summaries of the finished records of a folder, the unreadable case numbers, and the
    aborted ones (stopped by a signal: `samalm eval` runs them again on resume, so they are
    work left to do, not a result of the method)."""
    wanted = set(cases) if cases is not None else None
    out, bad, aborted = [], [], []
    for k in folder.record_cases():
        if wanted is not None and k not in wanted:
            continue
        rec = load_record(folder.case_path(k))
        if rec is None:
            bad.append(k)
        elif was_interrupted(rec):
            aborted.append(k)
        else:
            out.append(summarize(rec, case=k))
    return out, bad, aborted


def _pool_key(folder: EvalFolder) -> tuple[str, str, str, bytes]:
    """Folders with equal keys hold episodes of one experiment (URL and Zenoh aside)."""
    man = folder.read_manifest()
    if man is None:  # no manifest to compare: never pooled with another folder
        return (folder.preset, folder.label, "", str(folder.path).encode())
    cfg = json.dumps(comparable_config(man.config), sort_keys=True).encode()
    return (man.preset, man.label, man.model, cfg)


def _groups(paths: Sequence[str | Path], merge: bool) -> list[list[EvalFolder]]:
    folders = find_folders(list(paths))
    if not merge:
        return [[f] for f in folders]
    groups: dict[tuple[str, str, str, bytes], list[EvalFolder]] = {}
    for f in folders:
        groups.setdefault(_pool_key(f), []).append(f)
    return list(groups.values())


def pooled_summaries(group: Sequence[EvalFolder], cases: Sequence[int] | None = None,
                     *, warn: bool = True) -> list[EpisodeSummary]:
    """The readable records of one or more folders of one variant, each case once, by case."""
    summaries: list[EpisodeSummary] = []
    seen: dict[int, EvalFolder] = {}
    for folder in group:
        found, bad, aborted = folder_summaries(folder, cases)
        for what, ks in (("unreadable", bad), ("aborted", aborted)):
            if ks and warn:
                print(f"samalm table: {folder.path}: {len(ks)} {what} record(s) left out "
                      f"(cases {', '.join(map(str, ks))}); rerun samalm eval to redo them",
                      file=sys.stderr)
        for s in found:
            if s.case in seen:
                if warn:
                    print(f"samalm table: case {s.case} is in {seen[s.case].path} and "
                          f"{folder.path}; counted once (the first)", file=sys.stderr)
                continue
            seen[s.case] = folder
            summaries.append(s)
    return sorted(summaries, key=lambda s: s.case)


def collect_rows(paths: Sequence[str | Path], cases: Sequence[int] | None = None,
                 *, warn: bool = True, merge: bool = False) -> list[Row]:
    rows = []
    for group in _groups(paths, merge):
        summaries = pooled_summaries(group, cases, warn=warn)
        if not summaries:
            continue
        first = group[0]
        man = first.read_manifest()
        rows.append(aggregate(
            man.preset if man else first.preset, man.label if man else first.label, summaries,
            method=man.method if man else "", profile=man.profile if man else "",
            model=man.model if man and man.method not in LLM_FREE else "",
            source=" + ".join(dict.fromkeys(_shown_path(f.root) for f in group))))
    return rows


def _shown_path(path: Path) -> str:
    """A folder below the current one by its relative path, so that a table committed beside
    its records names them the same on every machine; any other folder by its full path."""
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def episodes_text(paths: Sequence[str | Path], cases: Sequence[int] | None = None,
                  *, merge: bool = False) -> str:
    from samalm.eval.table import episodes_markdown

    parts = []
    for group in _groups(paths, merge):
        summaries = pooled_summaries(group, cases, warn=False)
        if summaries:
            parts.append(episodes_markdown(f"{group[0].preset}/{group[0].label}", summaries))
    return "\n".join(parts)


def write_steps_plot(record_path: str | Path, out: str | Path | None = None) -> Path:
    from samalm.eval.plots import steps_plot
    from samalm.eval.summary import step_series

    record_path = Path(record_path)
    rec = load_record(record_path)
    if rec is None:
        raise ConfigError(f"--steps-plot: cannot read record {record_path}")
    out = Path(out) if out else record_path.with_name(record_path.stem + "-steps.png")
    z_th = None
    cfg = getattr(rec, "config", None)
    crit = getattr(cfg, "critic", None) if cfg is not None else None
    if crit is not None:
        z_th = getattr(crit, "z_th", None)
    elif isinstance(cfg, dict):
        z_th = (cfg.get("critic") or {}).get("z_th")
    title = f"{record_path.parent.parent.name}/{record_path.parent.name} {record_path.stem}"
    return steps_plot(step_series(rec), out, title=title, z_th=z_th)


def run(args: argparse.Namespace) -> int:
    from samalm.eval.store import parse_cases

    for d in args.dirs:
        if not Path(d).exists():
            raise ConfigError(f"{d}: no such folder")
    cases = parse_cases(args.cases) if args.cases else None
    rows = collect_rows(args.dirs, cases, merge=args.merge)
    if not rows and not args.steps_plot:
        raise ConfigError(f"no eval records under {', '.join(args.dirs)}")
    if rows:
        md = markdown(rows)
        pairs = paired_markdown(rows)
        if pairs:
            md += "\n" + pairs
        if args.episodes:
            md += "\n" + episodes_text(args.dirs, cases, merge=args.merge)
        emit(md)
        if args.markdown:
            atomic_write_bytes(args.markdown, md.encode())
        if args.csv:
            atomic_write_bytes(args.csv, csv_text(rows).encode())
        if args.plot is not None:
            from samalm.eval.plots import bar_chart

            target = args.plot or str(Path(args.dirs[0]) / "table1.png")
            print(f"bar chart: {bar_chart(rows, target)}", file=sys.stderr)
    if args.steps_plot:
        print(f"steps plot: {write_steps_plot(args.steps_plot)}", file=sys.stderr)
    if args.json:
        emit(json.dumps(json_payload(rows), separators=(",", ":")))
    return 0
