"""``hmrcs kb list|show|export|clear FILE``: inspect, export or empty a knowledge-base file
(:class:`~hmrcs_marl.agents.knowledge_base.store.KnowledgeBaseStore`).

::

    hmrcs kb list kb.sqlite                    # one line per stored intervention
    hmrcs kb show kb.sqlite 3                  # one intervention, as JSON
    hmrcs kb export kb.sqlite memory.jsonl     # replayable with --human recorded:FILE
    hmrcs kb clear kb.sqlite --yes             # forget every intervention

``list`` and ``show`` open the file read-only and read no blob they do not print.
"""

from __future__ import annotations

import argparse

from hmrcs_marl.agents.knowledge_base.store import KnowledgeBaseStore, export_recording
from hmrcs_marl.cli.common import add_force, format_metric, strict_json

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs kb``."""
    p = sub.add_parser("kb", help="inspect, export or empty a knowledge-base file",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("action", choices=["list", "show", "export", "clear"])
    p.add_argument("file", help="the knowledge-base file (SQLite)")
    p.add_argument("target", nargs="?", default=None,
                   help="show: the intervention id; export: the output .jsonl file")
    p.add_argument("--scenario", default=None, help="export: only this scenario's memories")
    add_force(p, "export: an existing output file (never a knowledge base)")
    p.add_argument("--yes", action="store_true", help="clear: really empty the file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Do ``args.action`` on the file (only ``clear`` writes to it)."""
    if args.action == "clear":
        if not args.yes:
            raise ValueError(f"kb clear: refusing to empty {args.file} without --yes")
        with KnowledgeBaseStore(args.file) as store:
            n = store.clear()
        print(f"{args.file}: removed {n} intervention(s), the LSTMs and their loss curves")
        return 0
    with KnowledgeBaseStore(args.file, readonly=True) as store:
        if args.action == "export":
            if not args.target:
                raise ValueError("kb export: give the output file, e.g. hmrcs kb export "
                                 "kb.sqlite memory.jsonl")
            n = export_recording(store, args.target, args.scenario, force=args.force)
            print(f"{args.target}: {n} intervention(s) (replay with --human "
                  f"recorded:{args.target})")
            return 0
        if args.action == "list":  # no blob is read (kb_store.summaries)
            mems = store.summaries()
            lstms = store.trained()
            situations = sorted({m.situation for m in mems})
            print(f"{args.file}: {len(mems)} intervention(s) in {len(situations)} "
                  f"situation(s); {len(lstms)} LSTM(s) trained")
            print(f"{'id':>4} {'robot':<8} {'scenario':<17} {'episode':>7} {'time_s':>7} "
                  f"{'wait_s':>7} {'dur_s':>6} {'obstacles':>9} {'situation':>9} "
                  f"{'confidence':>10}")
            for m in mems:
                print(f"{m.id:>4} {m.robot:<8} {m.scenario:<17} {m.episode:>7} "
                      f"{m.time_s:>7.2f} {m.onset_to_takeover_s:>7.2f} {m.duration_s:>6.2f} "
                      f"{m.key_obstacles:>9} {m.situation:>9} {format_metric(m.confidence):>10}")
            return 0
        # show
        try:
            wanted = int(args.target)
        except (TypeError, ValueError):
            raise ValueError(f"kb show: expected an intervention id, got {args.target!r}"
                             ) from None
        m = store.memory(wanted)  # only this one's blobs are read
        if m is None:
            raise ValueError(f"kb show: {args.file} has no intervention {wanted} (ids: "
                             f"{', '.join(map(str, store.ids())) or 'none'})")
        info = {
            "id": m.id, "robot": m.robot, "scenario": m.scenario, "episode": m.episode,
            "time_s": m.time_s, "onset_to_takeover_s": m.onset_to_takeover_s,
            "duration_s": m.duration_s, "steps": m.steps, "handback": m.handback,
            "situation": m.situation, "confidence": m.confidence, "origin": m.origin.tolist(),
            "heading": m.heading.tolist(),
            "key": {"obstacles": m.key_obstacles.tolist(), "tracking_error": m.key_error.tolist(),
                    "potential": m.key_potential},
            "max_tracking_error": m.max_tracking_error,
            "envelope_obstacles": m.envelope_obstacles.tolist(),
            "path_points": len(m.path),
        }
        print(strict_json(info))
    return 0
