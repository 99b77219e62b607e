"""``samalm render EPISODE --out FILE.gif|png``: picture an episode record."""

from __future__ import annotations

import argparse
from pathlib import Path

from samalm.errors import ConfigError

__all__ = ["configure_parser", "run"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("episode", help="episode record (.msgpack)")
    parser.add_argument("--out", required=True, help="output file, .gif (animation) or .png")
    parser.add_argument("--max-frames", type=int, default=80, help="GIF frames at most (80)")
    parser.add_argument("--fps", type=float, default=8.0, help="GIF frames per second (8)")
    parser.add_argument("--step", type=int, default=None, help="PNG: scene at this step")


def run(args: argparse.Namespace) -> int:
    from samalm.sim.records import RecordError, read_record
    from samalm.sim.render import render_gif, render_png

    out = Path(args.out)
    ext = out.suffix.lower()
    if ext not in (".gif", ".png"):
        raise ConfigError(f"--out: expected a .gif or .png file name, got {args.out!r}")
    if args.max_frames < 1:
        raise ConfigError("--max-frames: must be >= 1")
    if not args.fps > 0:
        raise ConfigError("--fps: must be > 0")
    try:
        record = read_record(args.episode)
    except RecordError as exc:
        raise ConfigError(str(exc)) from None
    if not record.steps:
        raise ConfigError(f"{args.episode}: the record holds no steps")
    if args.step is not None and not 0 <= args.step < len(record.steps):
        raise ConfigError(f"--step: {args.step} is outside the episode's steps "
                          f"0..{len(record.steps) - 1}")
    if ext == ".gif":
        render_gif(record, out, max_frames=args.max_frames, fps=args.fps)
    else:
        render_png(record, out, step=args.step)
    print(out)
    return 0
