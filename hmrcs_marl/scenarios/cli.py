"""``hmrcs scenarios``: list the shipped scenarios."""

from __future__ import annotations

import argparse


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from hmrcs_marl.config import available_scenarios

    print("\n".join(available_scenarios()))
    return 0


def add_scenarios_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs scenarios`` on the ``hmrcs`` subparsers."""
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenarios)
