"""Pictures of an eval: SR/SS bar chart per method and configuration, per-step Z/ω/rounds.

matplotlib runs with the Agg backend (no display); PNG bytes go through the atomic writer so a
half-drawn picture never replaces a good one.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import MaxNLocator

from samalm.eval.store import atomic_write_bytes
from samalm.eval.summary import StepPoint
from samalm.eval.table import Row, preset_title, profiles_text, row_grid

__all__ = ["bar_chart", "steps_plot"]


def _save(fig: plt.Figure, path: str | Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def bar_chart(rows: Sequence[Row], path: str | Path) -> Path:
    """Two panels (SR with its Wilson 95% interval, SS); groups = configurations, bars = methods."""
    presets, grid = row_grid(rows)
    n_methods = max(len(grid), 1)
    width = 0.8 / n_methods
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 2.2 * len(presets) + 4.0), 4.0),
                             squeeze=False)
    ax_sr, ax_ss = axes[0]
    xs = range(len(presets))
    cmap = plt.get_cmap("tab10")
    for i, (name, cells) in enumerate(grid):
        offs = [x - 0.4 + width * (i + 0.5) for x in xs]
        pc = {p: cells[p] for p in presets if p in cells}
        sr = [100 * pc[p].success_rate if p in pc else 0.0 for p in presets]
        lo = [100 * (pc[p].success_rate - pc[p].sr_ci_low) if p in pc else 0.0 for p in presets]
        hi = [100 * (pc[p].sr_ci_high - pc[p].success_rate) if p in pc else 0.0 for p in presets]
        ss = [cells[p].social_score if p in cells else 0.0 for p in presets]
        colour = cmap(i % 10)
        bars = ax_sr.bar(offs, sr, width, yerr=[lo, hi], capsize=3, label=name, color=colour)
        ax_sr.bar_label(bars, labels=[f"{v:.0f}" for v in sr], fontsize=7, padding=1)
        bars = ax_ss.bar(offs, ss, width, label=name, color=colour)
        ax_ss.bar_label(bars, labels=[f"{v:.0f}" for v in ss], fontsize=7, padding=1)
    for ax, title in ((ax_sr, "Success rate (%) with 95% Wilson CI"), (ax_ss, "Social Score")):
        ax.set_xticks(list(xs), [preset_title(p) for p in presets])
        ax.set_ylim(0, 105)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    ax_ss.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    eps = "/".join(str(e) for e in sorted({r.episodes for r in rows})) or "0"
    fig.suptitle(f"SAMALM Table I — profile: {profiles_text(rows)}; episodes per cell: {eps}",
                 fontsize=11)
    return _save(fig, path)


def steps_plot(points: Sequence[StepPoint], path: str | Path, *, title: str = "",
               z_th: float | None = None) -> Path:
    """Per decision step: fusion score Z (final and every round), ω, re-query rounds."""
    fig, (ax_z, ax_w, ax_r) = plt.subplots(3, 1, figsize=(8.0, 6.5), sharex=True)
    steps = [p.step for p in points]
    zs = [p.z for p in points]
    ax_z.plot([s for s, z in zip(steps, zs, strict=True) if z is not None],
              [z for z in zs if z is not None], "-", lw=1.2, label="Z (committed)")
    rs = [(p.step, z) for p in points for z in p.round_z]
    if rs:
        ax_z.scatter([s for s, _ in rs], [z for _, z in rs], s=8, alpha=0.5, color="tab:orange",
                     label="Z per round")
    if z_th is not None:
        ax_z.axhline(z_th, ls="--", color="gray", lw=1, label=f"Z_th = {z_th:g}")
    ax_z.set_ylabel("Z")
    ax_z.legend(fontsize=8, loc="lower left")
    om = [(p.step, p.omega) for p in points if p.omega is not None]
    ax_w.plot([s for s, _ in om], [w for _, w in om], "-", lw=1.2, color="tab:green")
    ax_w.set_ylim(-0.05, 1.05)
    ax_w.set_ylabel("ω")
    ax_r.bar(steps, [p.requery_rounds for p in points], width=0.9, color="tab:red")
    ax_r.set_ylabel("re-query rounds")
    ax_r.set_ylim(0, max([1, *(p.requery_rounds for p in points)]) + 0.5)
    ax_r.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax_r.set_xlabel("decision step")
    for ax in (ax_z, ax_w, ax_r):
        ax.grid(alpha=0.3)
    if not points:
        ax_z.text(0.5, 0.5, "no decision traces in this record", transform=ax_z.transAxes,
                  ha="center")
    fig.suptitle(title or "Per-step fusion", fontsize=11)
    return _save(fig, path)
