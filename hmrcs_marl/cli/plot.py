"""``hmrcs plot TRACE [TRACE2] --out DIR``: the paper's figures from one episode trace, or two
side by side.

::

    hmrcs plot runs/traces/fsa_seed0.npz --out runs/figs                   # every figure
    hmrcs plot fsa.npz rlts_kb.npz --out runs/cmp --figures 3,5,7,8      # side by side
    hmrcs plot exp.npz --out runs/exp --figures 16 --snapshots 0,36,67,78,88,100
    hmrcs plot fsa.npz --out runs/figs --figures 11,12 --kb runs/kb.sqlite \\
        --td-loss runs/rlts/td_loss.csv

``--figures`` takes the paper's numbers (:data:`hmrcs_marl.eval.figures.paper.FIGURES`; either
number of a pair, e.g. 3 or 4, selects the trajectories) or ``all``: every trace figure, plus
Fig. 11 with ``--kb`` and Fig. 12 with ``--td-loss``. Each figure is a PNG named after its
numbers (``fig3-4_trajectories.png``; ``--svg`` adds an SVG). With two traces the trajectory,
error, distance and mode figures put them side by side; the potential field (Fig. 2) is drawn
once when both traces share the scene, and each trace gets its own snapshots (Fig. 16; the
second trace's files end in ``_2``). Every output is checked before the first figure is drawn:
an existing file is replaced only with ``--force``, and never an input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hmrcs_marl.cli.common import add_force
from hmrcs_marl.envs.trace import load_trace
from hmrcs_marl.eval.figures import loss
from hmrcs_marl.eval.figures.paper import FIGURES, figure_for, snapshot_rows
from hmrcs_marl.fileio import check_output
from hmrcs_marl.style import save_figure

__all__ = ["add_parser", "parse_figures", "parse_times", "plot_traces"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs plot`` on the ``hmrcs`` subparsers."""
    numbers = ", ".join(f"{s.numbers} {s.key}" for s in FIGURES)
    p = sub.add_parser("plot", help="the paper's figures from an episode trace (or two, side "
                                    "by side)",
                       description=f"Figures: {numbers}.")
    p.add_argument("traces", nargs="+", metavar="TRACE",
                   help="a trace file (.npz, from hmrcs eval --trace); a second one is drawn "
                        "beside the first")
    p.add_argument("--out", required=True, help="folder for the figure files")
    p.add_argument("--figures", default="all",
                   help="'all' or the paper's figure numbers, e.g. 2,3,5 (default: all)")
    p.add_argument("--svg", action="store_true", help="also write each figure as SVG")
    p.add_argument("--snapshots", default=None, metavar="T1,T2,...",
                   help="Fig. 16's times in s (default: six evenly over the episode; the "
                        "paper's experiment: 0,36,67,78,88,100)")
    p.add_argument("--kb", default=None, metavar="FILE",
                   help="a knowledge-base file: its LSTM training losses (Fig. 11)")
    p.add_argument("--td-loss", default=None, metavar="CSV",
                   help="a training run's td_loss.csv (Fig. 12)")
    add_force(p, "existing figure files")
    p.set_defaults(func=_cmd_plot)


def parse_figures(text: str, *, kb: bool, td: bool) -> list[Any]:
    """The :class:`~hmrcs_marl.eval.figures.paper.FigureSpec` s that ``--figures TEXT`` selects, in
    the paper's order. ``all`` includes Fig. 11 only with ``kb`` and Fig. 12 only with ``td``.

    Raises:
        ValueError: an unknown number, or Fig. 11 / 12 without its input.
    """
    if text.strip() == "all":
        return [s for s in FIGURES
                if s.source == "trace" or (s.source == "kb" and kb) or (s.source == "td" and td)]
    chosen = []
    for part in text.split(","):
        try:
            number = int(part.strip())
        except ValueError:
            raise ValueError(f"--figures: expected 'all' or numbers like 2,3,5, got "
                             f"{text!r}") from None
        spec = figure_for(number)
        if spec.source == "kb" and not kb:
            raise ValueError(f"--figures {number}: the LSTM loss needs --kb FILE (a "
                             "knowledge-base file)")
        if spec.source == "td" and not td:
            raise ValueError(f"--figures {number}: the TD loss needs --td-loss CSV (a training "
                             "run's td_loss.csv; the shipped checkpoint holds no loss history)")
        if spec not in chosen:
            chosen.append(spec)
    return [s for s in FIGURES if s in chosen]


def parse_times(text: str | None) -> list[float] | None:
    """``--snapshots 0,36,67`` → ``[0.0, 36.0, 67.0]`` (None stays None).

    Raises:
        ValueError: not a list of numbers.
    """
    if text is None:
        return None
    try:
        times = [float(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--snapshots: expected times in s like 0,36,67, got {text!r}") from None
    if not times:
        raise ValueError("--snapshots: expected at least one time (s)")
    return times


def plot_traces(traces: list[Any], out: str | Path, specs: list[Any], *, svg: bool = False,
                snapshot_times: list[float] | None = None, kb: str | Path | None = None,
                td_loss: str | Path | None = None, force: bool = False,
                protect: list[str | Path] = ()) -> list[Path]:
    """Draw ``specs`` from ``traces`` (one or two) into ``out``; returns the files written.

    Every output path is checked before the first figure is drawn (never over an input,
    never over an existing file without ``force``).

    Raises:
        OutputError: an output must not be written.
        ValueError: a snapshot time outside the episode, a missing loss input.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, expected the output folder")
    same_scene = len(traces) == 2 and (traces[0].header.get("scenario_hash")
                                       == traces[1].header.get("scenario_hash"))
    jobs = []  # (stem, draw) in the order they are written
    for spec in specs:
        if spec.key == "potential_field":
            for n, tr in enumerate(traces[:1] if same_scene else traces):
                jobs.append((spec.stem + ("_2" if n else ""), lambda tr=tr, s=spec: s.draw(tr)))
        elif spec.key == "snapshots":
            for tr in traces:
                snapshot_rows(tr, snapshot_times or [])  # a bad time fails before any work
            for n, tr in enumerate(traces):
                jobs.append((spec.stem + ("_2" if n else ""),
                             lambda tr=tr, s=spec: s.draw(tr, snapshot_times)))
        elif spec.source == "kb":
            runs = loss.read_lstm_losses(kb)
            jobs.append((spec.stem, lambda runs=runs: loss.lstm_loss_figure(
                runs, f"knowledge base {Path(kb).name}")))
        elif spec.source == "td":
            values = loss.read_td_loss(td_loss)
            jobs.append((spec.stem, lambda v=values: loss.td_loss_figure(
                v, loss.td_loss_title(td_loss))))
        else:
            jobs.append((spec.stem, lambda s=spec: s.draw(*traces)))
    suffixes = (".png", ".svg") if svg else (".png",)
    paths = [out / f"{stem}{sfx}" for stem, _ in jobs for sfx in suffixes]
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        for path in paths:
            check_output(path, force=force, protect=protect, what="figure")
    except Exception:
        if created:  # a refusal leaves no folder behind
            out.rmdir()
        raise
    written = []
    for stem, draw in jobs:
        try:
            fig = draw()
        except ValueError as err:
            raise ValueError(f"{stem}: {err}") from None
        for sfx in suffixes:
            path = out / f"{stem}{sfx}"
            save_figure(fig, path, checked=True)
            written.append(path)
    return written


def _cmd_plot(args: argparse.Namespace) -> int:
    """``hmrcs plot``: load the traces, check every output, draw and write each figure."""
    if len(args.traces) > 2:
        raise ValueError(f"expected one trace or two (side by side), got {len(args.traces)}")
    specs = parse_figures(args.figures, kb=args.kb is not None, td=args.td_loss is not None)
    times = parse_times(args.snapshots)
    traces = [load_trace(p) for p in args.traces]
    inputs = [*args.traces, *(x for x in (args.kb, args.td_loss) if x)]
    written = plot_traces(traces, args.out, specs, svg=args.svg, snapshot_times=times,
                          kb=args.kb, td_loss=args.td_loss, force=args.force, protect=inputs)
    for path in written:
        print(path)
    print(f"hmrcs plot: {len(written)} file(s) in {args.out}", file=sys.stderr)
    return 0
