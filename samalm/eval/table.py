"""Aggregate episode summaries into the rows of Table I and render them.

One :class:`Row` per (configuration, method label). SR is the share of successful episodes
with a 95% Wilson score interval; SS is the mean Social Score over all episodes (0 for
failed and crashed ones, as the paper counts them); per-step LLM figures are pooled ratios
(sum over episodes / sum of simulator steps), so long episodes weigh as much as they cost.

Units: in Row, CSV and JSON the rates (SR, its interval, collision and timeout rates) are
fractions in [0, 1], as in ``samalm up --json``; the Social Score is 0–100. Markdown and plots
print rates in percent, as the paper's Table I does.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any

import msgspec

from samalm.config import PRESETS
from samalm.eval.summary import EpisodeSummary

__all__ = [
    "METHOD_ORDER",
    "Paired",
    "Row",
    "aggregate",
    "csv_text",
    "episodes_markdown",
    "json_payload",
    "markdown",
    "mcnemar_exact",
    "outcome",
    "paired",
    "paired_markdown",
    "preset_title",
    "profiles_text",
    "row_grid",
    "sort_rows",
    "wilson",
]

Z95 = 1.959963984540054  # two-sided 95% normal quantile
# Table I order: baselines, ablation, ours; then the non-LLM references (floor and ceiling).
METHOD_ORDER = ("centralized", "ablation", "samalm", "orca", "goal")


class Row(msgspec.Struct, kw_only=True):
    preset: str
    label: str
    method: str
    profile: str
    model: str
    episodes: int
    successes: int
    success_rate: float  # fraction in [0, 1] (Markdown and plots show percent)
    sr_ci_low: float  # fraction, Wilson 95%
    sr_ci_high: float
    social_score: float
    collision_rate: float  # fraction
    timeout_rate: float  # fraction
    crashed: int
    nav_time: float | None  # mean over successful episodes, seconds
    discomfort_frequency: float | None  # mean over episodes that report it
    llm_calls_per_step: float
    tokens_per_step: float
    requery_rounds_per_step: float
    fallbacks_per_step: float
    llm_latency_s: float | None  # mean seconds per LLM call
    wall_s_per_step: float | None  # mean wall seconds the simulator waited per step
    steps: int
    cases: list[int]
    source: str = ""  # the eval root the records came from
    success_cases: list[int] = []  # for paired comparisons on the same seeds


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion, as fractions in [0, 1].

    >>> tuple(round(x, 4) for x in wilson(5, 10))
    (0.2366, 0.7634)
    """
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = (z / denom) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # At k = 0 and k = n one bound is exactly 0 or 1; floating point would miss it by 1e-16.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def aggregate(preset: str, label: str, summaries: Sequence[EpisodeSummary], *,
              method: str = "", profile: str = "", model: str = "", source: str = "") -> Row:
    n = len(summaries)
    k = sum(1 for s in summaries if s.success)
    lo, hi = wilson(k, n)
    steps = sum(s.steps for s in summaries)
    calls = sum(s.llm_calls for s in summaries)
    nav = [s.nav_time for s in summaries if s.success and s.nav_time is not None]
    disc = [s.discomfort_frequency for s in summaries if s.discomfort_frequency is not None]

    def rate(count: int) -> float:
        return count / n if n else 0.0

    def per_step(total: int) -> float:
        return total / steps if steps else 0.0

    return Row(
        preset=preset, label=label, method=method or label.split("-")[0], profile=profile,
        model=model, episodes=n, successes=k, success_rate=rate(k),
        sr_ci_low=lo, sr_ci_high=hi,
        social_score=sum(s.social_score for s in summaries) / n if n else 0.0,
        collision_rate=rate(sum(1 for s in summaries if s.collision)),
        timeout_rate=rate(sum(1 for s in summaries if s.timeout)),
        crashed=sum(1 for s in summaries if s.crashed),
        nav_time=sum(nav) / len(nav) if nav else None,
        discomfort_frequency=sum(disc) / len(disc) if disc else None,
        llm_calls_per_step=per_step(sum(s.llm_calls for s in summaries)),
        tokens_per_step=per_step(sum(s.tokens for s in summaries)),
        requery_rounds_per_step=per_step(sum(s.requery_rounds for s in summaries)),
        fallbacks_per_step=per_step(sum(s.fallbacks for s in summaries)),
        llm_latency_s=(sum(s.llm_latency_s for s in summaries) / calls) if calls else None,
        wall_s_per_step=(sum(s.step_wall_s for s in summaries) / steps) if steps else None,
        steps=steps, cases=sorted(s.case for s in summaries), source=source,
        success_cases=sorted(s.case for s in summaries if s.success),
    )


def _preset_key(preset: str) -> tuple[int, str]:
    return (PRESETS.index(preset) if preset in PRESETS else len(PRESETS), preset)


def _label_key(label: str) -> tuple[int, str]:
    method = label.split("-")[0]
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER), label)


def sort_rows(rows: Sequence[Row]) -> list[Row]:
    return sorted(rows, key=lambda r: (_label_key(r.label), r.model, r.source,
                                       _preset_key(r.preset)))


def preset_title(preset: str) -> str:
    """``fov90_h5_r3`` -> ``90° 5&3`` (the paper's column heading)."""
    parts = preset.split("_")
    try:
        if len(parts) == 3 and parts[0].startswith("fov"):
            return f"{parts[0][3:]}° {int(parts[1][1:])}&{int(parts[2][1:])}"
    except ValueError:
        pass
    return preset


def _row_name(row: Row, multi_model: bool, multi_source: bool) -> str:
    name = f"{row.label} ({row.model})" if multi_model and row.model else row.label
    return f"{name} [{row.source}]" if multi_source and row.source else name


def row_grid(rows: Sequence[Row]) -> tuple[list[str], list[tuple[str, dict[str, Row]]]]:
    rows = sort_rows(rows)
    presets = sorted({r.preset for r in rows}, key=_preset_key)
    models = {r.model for r in rows if r.method not in ("orca", "goal")}
    multi = len(models) > 1
    # The same variant from several eval roots (two runs, two machines): keep them apart.
    sources: dict[tuple[str, str, str], set[str]] = {}
    for r in rows:
        sources.setdefault((r.preset, r.label, r.model), set()).add(r.source)
    multi_source = any(len(v) > 1 for v in sources.values())
    grid: dict[str, dict[str, Row]] = {}
    for r in rows:
        grid.setdefault(_row_name(r, multi, multi_source), {})[r.preset] = r
    return presets, list(grid.items())


def profiles_text(rows: Sequence[Row]) -> str:
    llm_rows = [r for r in rows if r.method not in ("orca", "goal")]
    profs = sorted({r.profile for r in llm_rows if r.profile})
    return ", ".join(profs) if profs else "n/a"


def _models(rows: Sequence[Row]) -> str:
    models = sorted({r.model for r in rows if r.method not in ("orca", "goal") and r.model})
    return ", ".join(models) if models else "none"


def _f(v: float | None, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def markdown(rows: Sequence[Row]) -> str:
    """Table I (SR and SS per configuration) and the detail table, as Markdown."""
    presets, grid = row_grid(rows)
    eps = sorted({r.episodes for r in rows})
    ep_text = "/".join(str(e) for e in eps)
    out = [
        f"Table I — success rate SR (%) and Social Score SS; profile: {profiles_text(rows)}; "
        f"LLM: {_models(rows)}; episodes per cell: {ep_text}",
        "",
        "| Method | " + " | ".join(f"SR {preset_title(p)}" for p in presets) + " | "
        + " | ".join(f"SS {preset_title(p)}" for p in presets) + " |",
        "|---|" + "---:|" * (2 * len(presets)),
    ]
    for name, cells in grid:
        sr = [_f(100 * cells[p].success_rate, 0) if p in cells else "" for p in presets]
        ss = [_f(cells[p].social_score, 0) if p in cells else "" for p in presets]
        out.append(f"| {name} | " + " | ".join(sr) + " | " + " | ".join(ss) + " |")
    out += [
        "",
        f"Details — profile: {profiles_text(rows)}; rates in % of episodes; nav time over "
        "successful episodes; LLM figures per simulator step",
        "",
        "| Method | Config | N | SR | SR 95% CI (Wilson) | SS | Collision | Timeout | Crashed "
        "| Nav time (s) | Discomfort | LLM calls/step | Tokens/step | Re-query rounds/step "
        "| Fallbacks/step | s/LLM call | Wall s/step |",
        "|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, cells in grid:
        for p in presets:
            if p not in cells:
                continue
            r = cells[p]
            out.append(
                f"| {name} | {preset_title(p)} | {r.episodes} | {_f(100 * r.success_rate)} "
                f"| [{_f(100 * r.sr_ci_low)}, {_f(100 * r.sr_ci_high)}] | {_f(r.social_score)} "
                f"| {_f(100 * r.collision_rate)} | {_f(100 * r.timeout_rate)} | {r.crashed} "
                f"| {_f(r.nav_time, 2)} | {_f(r.discomfort_frequency, 3)} "
                f"| {_f(r.llm_calls_per_step, 2)} | {_f(r.tokens_per_step, 0)} "
                f"| {_f(r.requery_rounds_per_step, 2)} | {_f(r.fallbacks_per_step, 3)} "
                f"| {_f(r.llm_latency_s, 2)} | {_f(r.wall_s_per_step, 2)} |"
            )
    return "\n".join(out) + "\n"


def outcome(s: EpisodeSummary) -> str:
    """One word per episode: success, collision (human/robot), timeout, crashed, failed."""
    if s.crashed:
        return s.status if s.status not in ("", "completed") else "crashed"
    if s.success:
        return "success"
    if s.collision:
        kind = "human" if s.collision_human else "robot" if s.collision_robot else ""
        return f"collision-{kind}" if kind else "collision"
    return "timeout" if s.timeout else "failed"


def episodes_markdown(title: str, summaries: Sequence[EpisodeSummary]) -> str:
    """One line per episode, so every cell of Table I can be traced to its cases."""
    out = [f"Episodes — {title}", "",
           "| Case | Outcome | Steps | Nav time (s) | SS | Min human dist (m) | Discomfort "
           "| LLM calls | Tokens | Re-query rounds | Fallbacks | Deadline misses | Note |",
           "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for s in sorted(summaries, key=lambda s: s.case):
        stops = ", ".join(f"{k} {v}" for k, v in sorted(s.stop_reasons.items()))
        note = s.error[:80] if s.error else (f"stops: {stops}" if stops else "")
        out.append(
            f"| {s.case} | {outcome(s)} | {s.steps} | {_f(s.nav_time, 2)} | {_f(s.social_score)} "
            f"| {_f(s.min_human_distance, 2)} | {_f(s.discomfort_frequency, 3)} | {s.llm_calls} "
            f"| {s.tokens} | {s.requery_rounds} | {s.fallbacks} | {s.deadline_misses} | {note} |")
    return "\n".join(out) + "\n"


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pairs ``b`` (only A succeeded) and
    ``c`` (only B succeeded): a binomial test of ``min(b, c)`` against Bin(b + c, 1/2).

    >>> mcnemar_exact(5, 0)
    0.0625
    """
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


class Paired(msgspec.Struct, kw_only=True):
    preset: str
    a: str
    b: str
    cases: int  # cases both rows ran
    both: int
    only_a: int
    only_b: int
    neither: int
    p_value: float  # exact McNemar, two-sided


# Which differences the paper argues about: critics (samalm vs ablation), decentralisation
# (ablation vs centralized), and the LLM methods against the non-LLM references.
_PAIRS = (("samalm", "ablation"), ("samalm", "centralized"), ("ablation", "centralized"),
          ("samalm", "orca"), ("samalm", "goal"))


def paired(rows: Sequence[Row]) -> list[Paired]:
    """Success on the same seeds, per configuration, for the method pairs that exist."""
    presets, grid = row_grid(rows)
    out = []
    for p in presets:
        cells = [(name, cells[p]) for name, cells in grid if p in cells]
        for ma, mb in _PAIRS:
            for name_a, ra in cells:
                if ra.method != ma:
                    continue
                for name_b, rb in cells:
                    if rb.method != mb:
                        continue
                    common = set(ra.cases) & set(rb.cases)
                    if not common:
                        continue
                    sa, sb = set(ra.success_cases) & common, set(rb.success_cases) & common
                    out.append(Paired(
                        preset=p, a=name_a, b=name_b, cases=len(common), both=len(sa & sb),
                        only_a=len(sa - sb), only_b=len(sb - sa),
                        neither=len(common - sa - sb),
                        p_value=mcnemar_exact(len(sa - sb), len(sb - sa))))
    return out


def paired_markdown(rows: Sequence[Row]) -> str:
    pairs = paired(rows)
    if not pairs:
        return ""
    out = ["Paired comparisons on the same test cases (exact McNemar test on success)", "",
           "| Config | A | B | Cases | Both succeed | Only A | Only B | Neither | p |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for q in pairs:
        out.append(f"| {preset_title(q.preset)} | {q.a} | {q.b} | {q.cases} | {q.both} "
                   f"| {q.only_a} | {q.only_b} | {q.neither} | {q.p_value:.3g} |")
    return "\n".join(out) + "\n"


CSV_FIELDS = [f for f in Row.__struct_fields__ if f not in ("cases", "success_cases")]


def csv_text(rows: Sequence[Row]) -> str:
    """One CSV line per (method, configuration) with every figure (full precision)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for r in sort_rows(rows):
        w.writerow(["" if getattr(r, f) is None else getattr(r, f) for f in CSV_FIELDS])
    return buf.getvalue()


def json_payload(rows: Sequence[Row]) -> dict[str, Any]:
    """``{"rows": [...]}`` plus the top-level figures when there is exactly one row."""
    rows = sort_rows(rows)
    out: dict[str, Any] = {"rows": msgspec.to_builtins(rows)}
    pairs = paired(rows)
    if pairs:
        out["paired"] = msgspec.to_builtins(pairs)
    if len(rows) == 1:
        r = rows[0]
        out.update(episodes=r.episodes, success_rate=r.success_rate,
                   social_score=r.social_score, collision_rate=r.collision_rate,
                   timeout_rate=r.timeout_rate)
    return out
