"""``hmrcs render TRACE --video FILE``: an episode's video from its trace alone (no
simulation; :mod:`hmrcs_marl.eval.figures.video`).

::

    hmrcs render runs/traces/trace_seed0.npz --video run.gif --speed 4
"""

from __future__ import annotations

import argparse

from hmrcs_marl.cli.common import add_force
from hmrcs_marl.cli.eval import add_speed_flag
from hmrcs_marl.envs.trace import load_trace
from hmrcs_marl.eval.figures.video import check_video_path, video_rows, write_video

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs render``."""
    p = sub.add_parser("render", help="render an episode trace to a video (no simulation)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("trace", help="the trace file (.npz, written by hmrcs eval --trace)")
    p.add_argument("--video", metavar="FILE", required=True,
                   help="the output video: .mp4 (H.264, ffmpeg) or .gif (needs the [video] "
                        "extra)")
    add_speed_flag(p)
    add_force(p, "an existing video FILE")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check the output first, then render every frame of the trace."""
    video_rows(1, args.speed)  # (checks --speed)
    check_video_path(args.video, force=args.force, protect=[args.trace])  # before the work
    trace = load_trace(args.trace)
    n = write_video(trace, args.video, speed=args.speed, force=args.force,
                    progress=not args.quiet)
    print(f"{args.video}: {n} frames of {args.trace} ({trace.header['scenario']}, "
          f"{trace.num_steps} steps)")
    return 0
