"""``hmrcs sweep run|report|export``: the command line of :mod:`hmrcs_marl.eval.sweep`."""

from __future__ import annotations

import argparse

__all__ = ["add_sweep_parser"]


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs sweep`` on the ``hmrcs`` subparsers."""
    p = sub.add_parser("sweep", help="ablation sweeps: run a grid of conditions x seeds, "
                                     "report and export its results")
    p.set_defaults(func=_not_built)


def _not_built(args: argparse.Namespace) -> int:
    raise ValueError("hmrcs sweep: not built yet")
