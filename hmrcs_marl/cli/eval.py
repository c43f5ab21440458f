"""``hmrcs eval``: run a supervisor and a human model on a scenario over seeds; print Table 2's
metrics per robot and in total (:func:`hmrcs_marl.eval.runner.evaluate`).

::

    hmrcs eval --scenario paper_sim --supervisor fsa --human scripted --seeds 0-9 [--json]
    hmrcs eval --human ddm --record-humans run.jsonl ;  hmrcs eval --human recorded:run.jsonl
    hmrcs eval --human ddm --kb kb.sqlite      # the human wrapped by a knowledge base
    hmrcs eval --seeds 0 --trace runs/traces --video run.mp4   # traces per seed, a video
"""

from __future__ import annotations

import argparse

from hmrcs_marl.agents.registry import SUPERVISOR_FORMS
from hmrcs_marl.cli.common import add_force, add_json, add_seeds, metric_table, strict_json
from hmrcs_marl.eval.runner import evaluate, parse_seeds

__all__ = ["add_parser", "run", "add_speed_flag"]


def add_speed_flag(p: argparse.ArgumentParser) -> None:
    """``--speed X``: a video's speed-up (``hmrcs eval --video``, ``hmrcs render``)."""
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="video speed-up: 1 = real time (the sampling frequency), 4 = four "
                        "times faster (default: %(default)s)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs eval``."""
    p = sub.add_parser("eval", help="evaluate a supervisor and human model over seeds",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="paper_sim", help="name or path of a scenario TOML")
    p.add_argument("--supervisor", default="fsa",
                   help=f"task supervisor: {SUPERVISOR_FORMS} | a registered name (see "
                        "docs/supervisors.md)")
    p.add_argument("--human", default=None,
                   help="human model: scripted | ddm | recorded:FILE | a registered name "
                        "(default: the scenario's human.model)")
    p.add_argument("--record-humans", metavar="FILE", default=None,
                   help="write every human intervention to FILE (JSON Lines, replayable with "
                        "--human recorded:FILE)")
    p.add_argument("--kb", metavar="FILE", default=None,
                   help="wrap the human in a knowledge base stored in FILE (SQLite; created if "
                        "missing, shared by the seeds in order)")
    add_seeds(p)
    add_json(p)
    p.add_argument("--trace", metavar="DIR", default=None,
                   help="write each seed's episode trace to DIR/trace_seed<N>.npz (made if "
                        "missing; the format: docs/traces.md)")
    p.add_argument("--video", metavar="FILE", default=None,
                   help="render the first seed's episode to FILE (.mp4 or .gif; needs the "
                        "[video] extra)")
    add_speed_flag(p)
    add_force(p, "an existing --record-humans FILE, trace or video (never the replayed "
                 "recording or a knowledge base)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Evaluate and print the result (a table, or strict JSON with ``--json``)."""
    result = evaluate(args.scenario, args.supervisor, args.human, parse_seeds(args.seeds),
                      record_humans=args.record_humans, kb=args.kb, force=args.force,
                      record_trace=args.trace, video=args.video, speed=args.speed)
    print(strict_json(result) if args.json else metric_table(result))
    return 0
