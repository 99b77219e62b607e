"""Pictures of an episode record: a PNG summary and an animated GIF (matplotlib Agg).

Drawn: robot trajectories (colour per robot, type in the legend), starts (squares) and goals
(stars), robots with their radius, their social distance ``ρ_pref + r`` (dashed), their FOV
cone out to the sensor range (light wedge; not drawn for a 360° FOV, where it would cover the
whole scene), humans (grey discs, faint trails), collisions (red crosses) and the outcome in
the title. The GIF uses one figure: the static layer (axes, goals, legend, title) is drawn
once and each of at most ``max_frames`` evenly spaced frames only redraws the moving artists
over it (blitting).
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.artist import Artist
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Wedge

from samalm.config import ROBOT_TYPES
from samalm.sim.records import EpisodeRecord, write_atomic

__all__ = ["render_gif", "render_png"]

_COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
           "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]
_DPI = 80
_HUMAN_TAIL = 8  # states of trail drawn behind each human in the GIF


def render_png(record: EpisodeRecord, path: str | os.PathLike[str], *, step: int | None = None,
               size: float = 7.0) -> Path:
    """Whole trajectories plus the scene at ``step`` (default: the last state)."""
    scene = _Scene(record, size=size, animated=False)
    k = len(record.steps) - 1 if step is None else max(0, min(step, len(record.steps) - 1))
    scene.draw_full_trails()
    scene.update(k, trails=False)
    buf = io.BytesIO()
    scene.fig.savefig(buf, format="png", dpi=_DPI)
    plt.close(scene.fig)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(target, buf.getvalue())
    return target


def render_gif(record: EpisodeRecord, path: str | os.PathLike[str], *, max_frames: int = 80,
               fps: float = 8.0, size: float = 6.0) -> Path:
    """An animation with at most ``max_frames`` frames (the last state always included)."""
    import imageio.v3 as iio

    n = len(record.steps)
    count = max(1, min(max_frames, n))
    frames_at = sorted({round(float(x)) for x in np.linspace(0, n - 1, count)})
    scene = _Scene(record, size=size, animated=True)
    canvas = scene.fig.canvas
    canvas.draw()  # the static layer, once
    background = canvas.copy_from_bbox(scene.fig.bbox)
    frames = []
    for k in frames_at:
        scene.update(k, trails=True)
        canvas.restore_region(background)
        for artist in scene.moving:
            scene.ax.draw_artist(artist)
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    plt.close(scene.fig)
    data = iio.imwrite("<bytes>", np.stack(frames), extension=".gif",
                       duration=int(1000 / fps), loop=0)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(target, data)
    return target


# ---------------------------------------------------------------------------------------------
# private helpers


class _Scene:
    """One figure with one artist per drawn thing, moved from frame to frame."""

    def __init__(self, record: EpisodeRecord, *, size: float, animated: bool) -> None:
        self.rec = rec = record
        if not rec.steps:
            raise ValueError("render: the record holds no steps")
        sim = rec.sim
        self.rpos = np.array([s.robot_pos for s in rec.steps], dtype=float)  # (T+1, R, 2)
        self.heading = np.array([s.robot_heading for s in rec.steps], dtype=float)
        H = len(rec.steps[0].human_pos)
        self.hpos = np.array([s.human_pos for s in rec.steps], dtype=float).reshape(-1, H, 2)
        self.goals = np.array(rec.steps[0].robot_goal, dtype=float)
        R = self.rpos.shape[1]
        self.fig, self.ax = fig, ax = plt.subplots(figsize=(size, size), dpi=_DPI)
        fig.subplots_adjust(left=0.09, right=0.98, bottom=0.07, top=0.93)
        pts = [self.rpos.reshape(-1, 2), self.goals]
        if H:
            pts.append(self.hpos.reshape(-1, 2))
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0) - 1.0, allp.max(axis=0) + 1.0
        c, half = (lo + hi) / 2, max(hi - lo) / 2
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.2)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")

        self.moving: list[Artist] = []

        def moving(artist: Artist) -> Artist:
            artist.set_animated(animated)
            self.moving.append(artist)
            return artist

        self.fov = sim.fov_deg
        self.trails, self.bodies, self.social, self.cones = [], [], [], []
        for i in range(R):
            t = rec.robot_types[i] if i < len(rec.robot_types) else "mobile"
            col = _COLORS[i % len(_COLORS)]
            rho = ROBOT_TYPES[t].rho_pref if t in ROBOT_TYPES else 0.0
            ax.plot(*self.rpos[0, i], marker="s", color=col, ms=6, alpha=0.7)
            ax.plot(*self.goals[i], marker="*", color=col, ms=13, mec="k", mew=0.5)
            if self.fov < 360.0:
                cone = Wedge((0, 0), sim.sensor_range, 0, self.fov, color=col, alpha=0.08, lw=0)
                self.cones.append(moving(ax.add_patch(cone)))
            self.trails.append(moving(ax.plot([], [], "-", color=col, lw=1.8, alpha=0.9)[0]))
            soc = Circle((0, 0), sim.robot_radius + rho, fill=False, ls="--", ec=col, lw=1.0)
            self.social.append(moving(ax.add_patch(soc)))
            body = Circle((0, 0), sim.robot_radius, color=col, alpha=0.85, zorder=3)
            self.bodies.append(moving(ax.add_patch(body)))
        self.labels = [moving(ax.text(0, 0, str(i), fontsize=8, ha="center", va="center",
                                      zorder=4, color="w")) for i in range(R)]
        self.htrails = [moving(ax.plot([], [], "-", color="0.6", lw=0.7, alpha=0.6)[0])
                        for _ in range(H)]
        self.humans = [moving(ax.add_patch(Circle((0, 0), sim.human_radius, fc="0.55", ec="0.2",
                                                  lw=0.6, zorder=2))) for _ in range(H)]
        kinds = ("collision_human", "collision_robot")
        self.xmarks = []
        for e in rec.events:
            if e.kind in kinds and 0 <= e.robot < R:
                st = min(e.step, len(self.rpos) - 1)
                (m,) = ax.plot(*self.rpos[st, e.robot], "x", color="red", ms=14, mew=3, zorder=5)
                self.xmarks.append((st, moving(m)))
        self.clock = moving(ax.text(0.02, 0.02, "", transform=ax.transAxes, fontsize=9,
                                    va="bottom", ha="left"))
        m = rec.metrics
        outcome = ("success" if m.success else "collision" if m.collision
                   else "timeout" if m.timeout else rec.status)
        ax.set_title(f"{rec.name or 'episode'} seed {rec.seed}: {outcome}, "
                     f"SS {m.social_score:.0f}, FOV {self.fov:g}°", fontsize=10)
        robots = [Line2D([], [], ls="-", color=_COLORS[i % len(_COLORS)],
                         label=f"robot {i} ({rec.robot_types[i]})") for i in range(R)]
        ax.legend(handles=[
            *robots,
            Line2D([], [], marker="s", ls="", color="0.3", label="start"),
            Line2D([], [], marker="*", ls="", color="0.3", ms=10, label="goal"),
            Line2D([], [], marker="o", ls="", color="0.55", label="human"),
            Line2D([], [], ls="--", color="0.3", label="social distance"),
            Line2D([], [], marker="x", ls="", color="red", mew=2, label="collision"),
        ], loc="upper right", fontsize=7, framealpha=0.7)

    def draw_full_trails(self) -> None:
        for i, tr in enumerate(self.trails):
            tr.set_data(self.rpos[:, i, 0], self.rpos[:, i, 1])
        for j, tr in enumerate(self.htrails):
            tr.set_data(self.hpos[:, j, 0], self.hpos[:, j, 1])

    def update(self, k: int, *, trails: bool) -> None:
        half = self.fov / 2
        for i in range(len(self.bodies)):
            p = self.rpos[k, i]
            self.bodies[i].set_center(p)
            self.social[i].set_center(p)
            self.labels[i].set_position(p)
            if self.cones:
                h = math.degrees(self.heading[k, i])
                self.cones[i].set_center(p)
                self.cones[i].set_theta1(h - half)
                self.cones[i].set_theta2(h + half)
            if trails:
                self.trails[i].set_data(self.rpos[: k + 1, i, 0], self.rpos[: k + 1, i, 1])
        lo = max(0, k - _HUMAN_TAIL)
        for j, hc in enumerate(self.humans):
            hc.set_center(self.hpos[k, j])
            if trails:
                self.htrails[j].set_data(self.hpos[lo : k + 1, j, 0], self.hpos[lo : k + 1, j, 1])
        for st, m in self.xmarks:
            m.set_visible(st <= k)
        self.clock.set_text(f"t = {self.rec.steps[k].time:.2f} s (step {k})")
