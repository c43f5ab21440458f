"""``hmrcs reproduce``: the paper's Table 2 on paper_sim — FSA and RLTS, each with a scripted
and a DDM human, without and with the knowledge base (and a second pass on its file) — printed
beside the paper's numbers, with the LSTM loss curves (Fig. 11) of the knowledge bases."""

from __future__ import annotations

import argparse

from hmrcs_marl.eval.metrics import format_value as _fmt

__all__ = ["add_reproduce_parser"]


def add_reproduce_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs reproduce`` on the ``hmrcs`` subparsers."""
    p = sub.add_parser("reproduce", help="the paper's Table 2 on paper_sim (FSA and RLTS, "
                                         "without and with the knowledge base)")
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--out", default="runs/reproduce",
                   help="folder for the knowledge-base files and the LSTM loss curves")
    p.add_argument("--force", action="store_true",
                   help="replace the outputs of an earlier run in OUT (its knowledge bases "
                        "start again from empty)")
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    """``hmrcs reproduce``: Table 2 on paper_sim, printed, and the LSTM loss curves."""
    from pathlib import Path

    from hmrcs_marl.agents.base import require_rl
    from hmrcs_marl.agents.kb_store import KnowledgeBaseStore
    from hmrcs_marl.eval.figures import save_loss_curve
    from hmrcs_marl.eval.metrics import PAPER_TABLE2
    from hmrcs_marl.eval.runner import (
        check_fresh_knowledge_bases,
        evaluate,
        evaluate_memory,
        parse_seeds,
    )
    from hmrcs_marl.fileio import check_output

    require_rl("hmrcs reproduce (the RLTS and the knowledge base)")
    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    labels = ("FSA", "RLTS")
    # every output is checked before the first episode: no run is lost to a refusal at its end
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, expected the output folder")
    if not args.force:
        check_fresh_knowledge_bases(out / f"kb_{label.lower()}" / f"kb_seed{s}.sqlite"
                                    for label in labels for s in seeds)
    out.mkdir(parents=True, exist_ok=True)
    for label in labels:
        for suffix in (".csv", ".png"):
            check_output(out / f"lstm_loss_{label.lower()}{suffix}", force=args.force,
                         what="loss curve")
    results = {"FSA+scripted": evaluate("paper_sim", "fsa", "scripted", seeds,
                                        progress="FSA+scripted"),
               "FSA+ddm": evaluate("paper_sim", "fsa", "ddm", seeds, progress="FSA+ddm")}
    memory = {}
    for label in labels:
        sup = label.lower()
        if label == "RLTS":
            results["RLTS+ddm"] = evaluate("paper_sim", sup, "ddm", seeds, progress="RLTS+ddm")
        first, second = evaluate_memory("paper_sim", sup, "ddm", seeds,
                                        kb_dir=out / f"kb_{label.lower()}", force=args.force,
                                        progress=f"{label}+ddm+KB")
        results[f"{label}+ddm+KB"] = memory[label] = first
        results[f"{label}+ddm+KB 2nd"] = second
    print(f"Paper Table 2 on paper_sim (mean over seeds {args.seeds}; RLTS = the shipped "
          "checkpoint; +KB = DDM human wrapped by the knowledge base, every seed from an empty "
          "file; 2nd = the same seed again on that file):")
    cols = ["paper FSA", "FSA+scripted", "FSA+ddm", "FSA+ddm+KB", "paper RLTS", "RLTS+ddm",
            "RLTS+ddm+KB", "RLTS+ddm+KB 2nd"]
    short = {"FSA+scripted": "FSA+scr", "FSA+ddm+KB": "FSA+KB", "RLTS+ddm+KB": "RLTS+KB",
             "RLTS+ddm+KB 2nd": "RLTS+KB 2nd"}
    print(f"{'metric':<30} " + " ".join(f"{short.get(c, c):>11}" for c in cols))
    rows = [("task-switch frequency (Hz)", "switch_hz"), ("number of task switches", "switches"),
            ("human interventions (HT)", "interventions"),
            ("knowledge-base reloads (KT)", "reloads"), ("failed reloads", "failed_reloads"),
            ("decision waiting time (s)", "waiting_s"),
            ("  of it unanswered (s)", "unanswered_distress_s"),
            ("collisions", "collisions"), ("mean tracking error (m)", "mean_tracking_error")]
    for label, key in rows:
        cells = []
        for c in cols:
            if c.startswith("paper"):
                paper = PAPER_TABLE2[c.split()[1]]
                default = 0 if key in ("collisions", "failed_reloads") else None
                cells.append(_fmt(paper.get(key, default)))
            else:
                cells.append(_fmt(results[c]["summary"][key]))
        print(f"{label:<30} " + " ".join(f"{v:>11}" for v in cells))
    for name, res in results.items():
        r1 = [ep["robots"]["robot_1"] for ep in res["episodes"]]
        pairs = sorted({(r["interventions"], r["reloads"]) for r in r1})
        waits = [w for ep in res["episodes"] for ws in ep["waits"].values() for w in ws]
        print(f"{name}: robot_1 (the paper's robot 2) (HT, KT) per seed {pairs}; mean waiting "
              f"per take-over (HT or KT) {sum(waits) / max(len(waits), 1):.2f} s")
    print("switch_hz here is switches per second of the 100 s episode; paper FSA waiting: "
          "17.26 s / 2 = 8.63 s per intervention.")
    for label, res in memory.items():
        with KnowledgeBaseStore(res["kb_files"][0], readonly=True) as store:
            losses = store.training_losses()
        if losses:
            csv_path, png_path = save_loss_curve(
                losses[min(losses)], out / f"lstm_loss_{label.lower()}",
                f"LSTM knowledge base, {label}, seed {seeds[0]}: first training (Fig. 11)",
                force=args.force)
            print(f"LSTM loss curve ({label}, seed {seeds[0]}): {csv_path} {png_path}")
    return 0
