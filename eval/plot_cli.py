"""``hmrcs plot TRACE``: the command line of :mod:`hmrcs_marl.eval.plots`."""

from __future__ import annotations

import argparse

__all__ = ["add_plot_parser"]


def add_plot_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs plot`` on the ``hmrcs`` subparsers."""
    p = sub.add_parser("plot", help="the paper's figures from an episode trace")
    p.set_defaults(func=_not_built)


def _not_built(args: argparse.Namespace) -> int:
    raise ValueError("hmrcs plot: not built yet")
