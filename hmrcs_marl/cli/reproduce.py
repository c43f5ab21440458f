"""``hmrcs reproduce``: the paper's Table 2 on paper_sim beside the paper's numbers, the LSTM
loss curves and the reproduction report (:mod:`hmrcs_marl.eval.reproduce`).

::

    hmrcs reproduce [--seeds 0-9] [--out runs/reproduce] [--no-report] [--td-loss CSV]
"""

from __future__ import annotations

import argparse

from hmrcs_marl.cli.common import add_force, add_seeds
from hmrcs_marl.eval.reproduce.table2 import run_reproduce

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs reproduce``."""
    p = sub.add_parser("reproduce", help="the paper's Table 2 on paper_sim (FSA and RLTS, "
                                         "without and with the knowledge base), and the "
                                         "reproduction report")
    add_seeds(p)
    p.add_argument("--out", default="runs/reproduce",
                   help="folder for the knowledge-base files, the LSTM loss curves and the "
                        "report")
    p.add_argument("--report", action=argparse.BooleanOptionalAction, default=True,
                   help="write OUT/report.html and OUT/report.md with the paper's figures "
                        "(default: on; --no-report for the table only)")
    p.add_argument("--td-loss", default=None, metavar="CSV",
                   help="a training run's td_loss.csv for the report's Fig. 12 (hmrcs train "
                        "writes it; the shipped checkpoint holds no loss history)")
    add_force(p, "the outputs of an earlier run in OUT (its knowledge bases start again "
                 "from empty)")
    p.set_defaults(func=run_reproduce)
