"""``samalm eval``: run one method on fixed test cases of one configuration (Table I).

Test case k is seed k, identical for every method (a paired comparison). Every episode runs
through the distributed runtime (router, simulator and robot processes over Zenoh, one
namespace per episode) and its record lands in ``OUT/<preset>/<label>/case-<k>.msgpack``; the
manifest beside the records says what produced them. Running the same command again resumes:
cases with a readable record are skipped. A different configuration in an existing folder is
refused (exit 2) unless ``--force``, which moves the old folder aside rather than mixing runs.
``--batch B`` runs up to B consecutive cases with one simulator and one set of robot processes
(each record is still saved as soon as its episode ends).

Example::

    samalm eval --preset fov90_h5_r3 --method samalm --cases 0:50 --llm embedded --out runs/t1
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from pathlib import Path

from samalm.cliutil import add_config_args
from samalm.config import Config, load_config
from samalm.errors import ConfigError
from samalm.eval.llm_pool import embedded_layout, parse_llm_urls
from samalm.eval.store import (
    LLM_FREE,
    EvalFolder,
    Manifest,
    RunEntry,
    comparable_config,
    config_diff,
    method_label,
    parse_cases,
    utc_now,
    versions,
)
from samalm.redact import redact_urls, redacted_config

__all__ = ["build_config", "configure_parser", "prepare_folder", "run"]



def configure_parser(parser: argparse.ArgumentParser) -> None:
    add_config_args(parser)
    parser.add_argument("--method", required=True,
                        choices=["centralized", "ablation", "samalm", "orca", "goal"])
    parser.add_argument("--cases", default="0:50", help="START:STOP or K,K,... (default 0:50)")
    parser.add_argument("--llm", default="embedded",
                        help="'embedded' (start the bundled model) or an OpenAI-compatible "
                             "base URL such as http://host:8000/v1; several URLs separated "
                             "by commas spread the episodes of --parallel over them")
    parser.add_argument("--llm-servers", type=int, default=None, metavar="S",
                        help="with --llm embedded: S servers, the cores shared between them, "
                             "each episode on the least busy (default: one per episode in "
                             "flight, up to one per core)")
    parser.add_argument("--model", default=None, help="model name sent to the endpoint")
    parser.add_argument("--critic", default=None, choices=["rule", "llm", "hybrid"])
    parser.add_argument("--profile", default=None, choices=["enhanced", "faithful"])
    parser.add_argument("--shield", default=None, choices=["none", "orca"])
    parser.add_argument("--parallel", type=int, default=1, metavar="K",
                        help="episodes (or batches) at once, each its own processes and "
                             "namespace")
    parser.add_argument("--batch", type=int, default=1, metavar="B",
                        help="run up to B consecutive cases with one simulator and one set of "
                             "robot processes (saves their start-up; a robot that crashes "
                             "stays dead for the rest of its batch). Default 1: every episode "
                             "fully isolated")
    parser.add_argument("--out", required=True, metavar="DIR", help="eval folder root")
    parser.add_argument("--label", default=None,
                        help="row/folder name instead of the derived one (e.g. samalm-gpt4o)")
    parser.add_argument("--force", action="store_true",
                        help="a folder made with another configuration is moved aside")
    parser.add_argument("--render", default="first", choices=["first", "all", "none"],
                        help="GIF and PNG per episode: first case only (default), all, none")
    parser.add_argument("--plot-case", type=int, default=None, metavar="K",
                        help="per-step Z/ω/rounds plot of case K (default: first case)")
    parser.add_argument("--episode-timeout", type=float, default=None, metavar="S",
                        help="wall seconds before an episode is stopped and counts as crashed "
                             "(default: the runtime's bound, every step at its deadline)")
    parser.add_argument("--no-llm-check", action="store_true",
                        help="start without asking the LLM endpoints for their models first")
    parser.add_argument("--no-progress", action="store_true", help="no progress output")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def build_config(args: argparse.Namespace) -> Config:
    """The preset, --config and --set, then the explicit flags of this command on top."""
    overrides = list(args.set)
    overrides.append(f"method={json.dumps(args.method)}")
    if args.profile:
        overrides.append(f"profile={json.dumps(args.profile)}")
    if args.shield:
        overrides.append(f"shield={json.dumps(args.shield)}")
    if args.critic:
        overrides.append(f"critic.mode={json.dumps(args.critic)}")
    if args.model:
        overrides.append(f"llm.model={json.dumps(args.model)}")
    if args.llm != "embedded":
        # the first endpoint is the recorded base URL; the episodes get theirs from the pool
        overrides.append(f"llm.base_url={json.dumps(parse_llm_urls(args.llm)[0])}")
    else:
        from samalm.llm.embedded import embedded_budgets

        # A CPU's seconds per call, for the budgets the user left unset.
        overrides += embedded_budgets(args.preset, args.config, overrides)
    return load_config(args.preset, args.config, overrides)


def _model(cfg: Config) -> str:
    if cfg.method in LLM_FREE:
        return ""
    models = {cfg.llm.model} | {c.model for c in cfg.robot_llm.values()}
    return ",".join(sorted(models))


def prepare_folder(root: str | Path, preset: str, label: str, cfg: Config, cases: list[int],
                   llm_url: str, *, force: bool) -> tuple[EvalFolder, Manifest]:
    """Create or reopen the folder; refuse (ConfigError) a different configuration."""
    folder = EvalFolder(root, preset, label)
    old = folder.read_manifest()
    if old is not None:
        diff = config_diff(comparable_config(old.config), comparable_config(cfg))
        if diff:
            if not force:
                more = f" (+{len(diff) - 1} more)" if len(diff) > 1 else ""
                raise ConfigError(
                    f"{folder.path} holds records of another configuration ({diff[0]}{more}); "
                    "use --force to move them aside, or another --out")
            aside = folder.path.parent / ".replaced" / f"{label}-{utc_now().replace(':', '')}"
            aside.parent.mkdir(parents=True, exist_ok=True)
            folder.path.rename(aside)
            print(f"samalm eval: moved the old {folder.path} to {aside}", file=sys.stderr)
            old = None
    now, command = utc_now(), ["samalm", *sys.argv[1:]]
    manifest = Manifest(
        preset=preset, label=label, method=cfg.method, profile=cfg.profile,
        critic=cfg.critic.mode, shield=cfg.shield, model=_model(cfg),
        llm_url=redact_urls(llm_url), config=redacted_config(cfg),
        cases=sorted(set(cases) | set(old.cases if old else [])),
        started=old.started if old and old.started else now, versions=versions(),
        command=command,
        history=[*(old.history if old else []),
                 RunEntry(started=now, llm_url=redact_urls(llm_url), command=command)],
    )
    folder.path.mkdir(parents=True, exist_ok=True)
    folder.write_manifest(manifest)
    return folder, manifest


def run(args: argparse.Namespace) -> int:
    from samalm.eval import backend
    from samalm.eval.runner import run_cases

    cfg = build_config(args)
    cases = parse_cases(args.cases)
    if args.parallel < 1:
        raise ConfigError("--parallel: must be >= 1")
    if args.batch < 1:
        raise ConfigError("--batch: must be >= 1")
    if args.llm_servers is not None and args.llm_servers < 1:
        raise ConfigError("--llm-servers: must be >= 1")
    if args.llm_servers is not None and args.llm != "embedded":
        raise ConfigError("--llm-servers: only with --llm embedded (several endpoints: "
                          "--llm URL1,URL2)")
    label = args.label or method_label(cfg.method, cfg.profile, cfg.critic.mode, cfg.shield)
    if not all(c.isalnum() or c in "-_." for c in label) or label.startswith("."):
        raise ConfigError(f"--label: {label!r} must be letters, digits, '-', '_' or '.'")
    preset = args.preset
    llm_spec = None if cfg.method in LLM_FREE else args.llm
    if args.episode_timeout is not None and not args.episode_timeout > 0:
        raise ConfigError("--episode-timeout: must be > 0 seconds")
    timeout = args.episode_timeout or backend.episode_timeout_s(cfg)
    if llm_spec is not None and not args.no_llm_check:
        # before the folder's history records a run that cannot call its LLM
        from samalm.llm.endpoint_check import check_endpoints, endpoints_of

        urls = [] if llm_spec == "embedded" else parse_llm_urls(llm_spec)
        for line in check_endpoints(endpoints_of(cfg, urls)):
            print(f"samalm eval: warning: {line}", file=sys.stderr)

    folder = EvalFolder(args.out, preset, label)
    with folder.lock():
        t0 = time.monotonic()
        # Refuse a mismatching folder before any process starts.
        folder, manifest = prepare_folder(args.out, preset, label, cfg, cases, llm_spec or "",
                                          force=args.force)
        servers, threads = embedded_layout(args.llm_servers, args.parallel, os.cpu_count() or 1)
        llm_arg = parse_llm_urls(llm_spec) if llm_spec not in (None, "embedded") else llm_spec
        # the shared processes' logs sit beside the episodes' own, for post-mortems
        with backend.open_stack(cfg, llm_arg, llm_servers=servers, llm_threads=threads,
                                log_dir=folder.path / ".work") as stack:
            if stack.pool.urls:
                manifest.llm_url = redact_urls(",".join(stack.pool.urls))
                if llm_spec == "embedded":
                    each = f"{threads} thread{'s' if threads > 1 else ''}"
                    each += " each" if servers > 1 else ""
                    manifest.llm_url = f"embedded ({manifest.llm_url}; {each})"
                    print(f"samalm eval: embedded model on {servers} server"
                          f"{'s' if servers > 1 else ''}, {each} (--llm-servers)",
                          file=sys.stderr)
                folder.write_manifest(manifest)
            # B = 1 keeps the per-case path (its own processes, .work/case-<k>/).
            batch = (backend.batch_fn(cfg, stack, folder, label, timeout_s=timeout)
                     if args.batch > 1 else None)
            result = asyncio.run(run_cases(
                folder, cases, backend.episode_fn(cfg, stack, folder, label, timeout_s=timeout),
                # the runtime stops a late episode itself; this bound only catches a stuck
                # launcher (both bounds grow with the size of a batch)
                backend.crashed_record_fn(cfg), parallel=args.parallel, timeout_s=timeout + 60.0,
                progress=not args.no_progress, batch=args.batch, batch_episode=batch))
        manifest.finished = utc_now()
        manifest.wall_s = round(time.monotonic() - t0, 3)
        entry = manifest.history[-1]
        entry.finished, entry.wall_s = manifest.finished, manifest.wall_s
        entry.ran, entry.crashed, entry.llm_url = result.ran, result.crashed, manifest.llm_url
        folder.write_manifest(manifest)
    _pictures(args, cfg, folder, cases, result.ran)
    status = _report(args, folder, cases, result)
    if result.ran and set(result.crashed) >= set(result.ran):
        # Every episode that ran crashed: the records say why, but a script must notice.
        print(f"samalm eval: all {len(result.ran)} episode(s) crashed; see the records' error",
              file=sys.stderr)
        return status or 1
    return status


def _pictures(args: argparse.Namespace, cfg: Config, folder: EvalFolder, cases: list[int],
              ran: list[int]) -> None:
    """Renderings, the per-step plot and the bar chart over OUT; failures only warn."""
    from samalm.eval.cli_table import collect_rows, write_steps_plot
    from samalm.eval.plots import bar_chart
    from samalm.eval.store import load_record

    targets = cases if args.render == "all" else cases[:1] if args.render == "first" else []
    for k in targets:
        gif, png = folder.case_path(k, ".gif"), folder.case_path(k, ".png")
        if k not in ran and gif.exists() and png.exists():
            continue
        try:
            from samalm.sim.render import render_gif, render_png

            rec = load_record(folder.case_path(k))
            if rec is not None:
                render_png(rec, png)
                render_gif(rec, gif)
        except Exception as exc:  # a picture is a convenience; the record is the result
            print(f"samalm eval: rendering case {k} failed: {exc}", file=sys.stderr)
    plot_case = args.plot_case if args.plot_case is not None else (
        cases[0] if cfg.method not in LLM_FREE else None)
    if plot_case is not None and folder.case_path(plot_case).exists():
        try:
            write_steps_plot(folder.case_path(plot_case))
        except Exception as exc:
            print(f"samalm eval: steps plot of case {plot_case} failed: {exc}", file=sys.stderr)
    try:
        bar_chart(collect_rows([args.out], warn=False), Path(args.out) / "table1.png")
    except Exception as exc:
        print(f"samalm eval: bar chart failed: {exc}", file=sys.stderr)


def _report(args: argparse.Namespace, folder: EvalFolder, cases: list[int], result) -> int:
    from samalm.eval.cli_table import emit
    from samalm.eval.summary import llm_adapted_note, llm_failure_note, sum_counts
    from samalm.eval.table import aggregate, json_payload, markdown

    summaries = [result.summaries[k] for k in cases if k in result.summaries]
    man = folder.read_manifest()
    row = aggregate(folder.preset, folder.label, summaries, method=man.method,
                    profile=man.profile, model=man.model)
    emit(markdown([row]))
    for k in result.crashed:
        s = result.summaries[k]
        print(f"samalm eval: case {k} {s.status}: {s.error}", file=sys.stderr)
    print(f"records: {folder.path} (ran {len(result.ran)}, resumed {len(result.skipped)}, "
          f"re-run unreadable {len(result.rerun_unreadable)}, crashed {len(result.crashed)}; "
          f"{result.wall_s:.1f} s)", file=sys.stderr)
    ran = [result.summaries[k] for k in result.ran if k in result.summaries]
    failures = sum_counts(one.llm_failures for one in ran)
    note = llm_failure_note(sum(one.llm_calls for one in ran), failures)
    if note is not None:  # this run's episodes only: a resumed folder's were reported then
        print(f"samalm eval: warning: {note} (the records hold each call's error)",
              file=sys.stderr)
    note = llm_adapted_note(sum(one.llm_calls for one in ran),
                            sum_counts(one.llm_adapted for one in ran))
    if note is not None:
        print(f"samalm eval: warning: {note} (each call's record says so: actor.adapted)",
              file=sys.stderr)
    if args.json:
        payload = json_payload([row])
        payload.update(out=str(folder.path), preset=folder.preset, label=folder.label,
                       crashed=row.crashed, sr_ci=[row.sr_ci_low, row.sr_ci_high],
                       ran=result.ran, skipped=result.skipped, wall_s=round(result.wall_s, 3))
        emit(json.dumps(payload, separators=(",", ":")))
    return 0
