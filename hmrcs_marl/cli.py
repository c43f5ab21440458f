"""The ``hmrcs`` command line.

::

    hmrcs eval --scenario paper_sim --supervisor fsa --human scripted --seeds 0-9 [--json]
    hmrcs eval --human ddm --record-humans run.jsonl ;  hmrcs eval --human recorded:run.jsonl
    hmrcs eval --human ddm --kb kb.sqlite      # the human wrapped by a knowledge base
    hmrcs kb list|show|export|clear kb.sqlite   # inspect / export / empty a knowledge base
    hmrcs reproduce            # Table 2 on paper_sim: FSA, RLTS, each without/with memory
    hmrcs bench env|vector|dqn|train|kb        # benchmarks (ratios against a named peer)
    hmrcs scenarios            # list the shipped scenarios
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main"]

_ROW_KEYS = ("switches", "switch_hz", "interventions", "reloads", "failed_reloads",
             "waiting_s", "collisions", "min_obstacle_distance", "mean_tracking_error",
             "max_tracking_error")


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def _table(result: dict) -> str:
    head = f"{'seed':>4} {'robot':<8} " + " ".join(f"{k[:13]:>13}" for k in _ROW_KEYS)
    lines = [f"scenario={result['scenario']} supervisor={result['supervisor']} "
             f"human={result['human']}", head]
    for ep in result["episodes"]:
        for name, row in [*ep["robots"].items(), ("total", ep["total"])]:
            lines.append(f"{ep['seed']:>4} {name:<8} "
                         + " ".join(f"{_fmt(row[k]):>13}" for k in _ROW_KEYS))
    lines.append(f"{'mean':>4} {'total':<8} "
                 + " ".join(f"{_fmt(result['summary'][k]):>13}" for k in _ROW_KEYS))
    return "\n".join(lines)


def _cmd_eval(args: argparse.Namespace) -> int:
    from hmrcs_marl.eval.runner import evaluate, parse_seeds

    result = evaluate(args.scenario, args.supervisor, args.human, parse_seeds(args.seeds),
                      record_humans=args.record_humans, kb=args.kb)
    print(json.dumps(result, indent=2) if args.json else _table(result))
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hmrcs_marl.agents.kb_store import KnowledgeBaseStore
    from hmrcs_marl.eval.figures import save_loss_curve
    from hmrcs_marl.eval.metrics import PAPER_TABLE2
    from hmrcs_marl.eval.runner import evaluate, evaluate_memory, parse_seeds

    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    results = {"FSA+scripted": evaluate("paper_sim", "fsa", "scripted", seeds),
               "FSA+ddm": evaluate("paper_sim", "fsa", "ddm", seeds)}
    memory = {}
    for label, sup in (("FSA", "fsa"), ("RLTS", "rlts")):
        if label == "RLTS":
            results["RLTS+ddm"] = evaluate("paper_sim", "rlts", "ddm", seeds)
        first, second = evaluate_memory("paper_sim", sup, "ddm", seeds,
                                        kb_dir=out / f"kb_{label.lower()}")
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
                f"LSTM knowledge base, {label}, seed {seeds[0]}: first training (Fig. 11)")
            print(f"LSTM loss curve ({label}, seed {seeds[0]}): {csv_path} {png_path}")
    return 0


def _cmd_kb(args: argparse.Namespace) -> int:
    from hmrcs_marl.agents.kb_store import KnowledgeBaseStore, export_recording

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
            n = export_recording(store, args.target, args.scenario)
            print(f"{args.target}: {n} intervention(s) (replay with --human "
                  f"recorded:{args.target})")
            return 0
        mems = store.memories()
        if args.action == "list":
            lstms = store.load_lstms()
            situations = sorted({m.situation for m in mems})
            print(f"{args.file}: {len(mems)} intervention(s) in {len(situations)} "
                  f"situation(s); {len(lstms)} LSTM(s) trained")
            print(f"{'id':>4} {'robot':<8} {'scenario':<17} {'episode':>7} {'time_s':>7} "
                  f"{'wait_s':>7} {'dur_s':>6} {'obstacles':>9} {'situation':>9} "
                  f"{'confidence':>10}")
            for m in mems:
                print(f"{m.id:>4} {m.robot:<8} {m.scenario:<17} {m.episode:>7} "
                      f"{m.time_s:>7.2f} {m.onset_to_takeover_s:>7.2f} {m.duration_s:>6.2f} "
                      f"{len(m.key_obstacles):>9} {m.situation:>9} {_fmt(m.confidence):>10}")
            return 0
        # show
        try:
            wanted = int(args.target)
        except (TypeError, ValueError):
            raise ValueError(f"kb show: expected an intervention id, got {args.target!r}"
                             ) from None
        found = [m for m in mems if m.id == wanted]
        if not found:
            raise ValueError(f"kb show: {args.file} has no intervention {wanted} (ids: "
                             f"{', '.join(str(m.id) for m in mems) or 'none'})")
        m = found[0]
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
        print(json.dumps(info, indent=2))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "kb":
        from hmrcs_marl.eval import bench_kb

        return bench_kb.main([])
    from hmrcs_marl.eval import bench

    return bench.main([args.what, *(["--steps", str(args.steps)] if args.steps else [])])


def _cmd_train(args: argparse.Namespace) -> int:
    from hmrcs_marl.agents.dqn import DQNConfig
    from hmrcs_marl.agents.train import TrainConfig, train

    cfg = TrainConfig(scenario=args.scenario, human=args.human, num_worlds=args.worlds,
                      total_steps=args.steps, seed=args.seed,
                      switch_penalty=args.switch_penalty,
                      intervention_penalty=args.intervention_penalty,
                      safety_penalty=args.safety_penalty,
                      collision_penalty=args.collision_penalty,
                      safety_depth_penalty=args.safety_depth_penalty,
                      help_penalty=args.help_penalty,
                      tracking_penalty=args.tracking_penalty,
                      checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                      stagger_starts=args.stagger_starts,
                      fsa_guidance=args.fsa_guidance,
                      dqn=DQNConfig(double_dqn=args.double_dqn,
                                    learning_rate=args.learning_rate,
                                    epsilon_decay=args.epsilon_decay,
                                    buffer_capacity=args.buffer_capacity,
                                    batch_size=args.batch_size))
    train(cfg, args.out, resume=args.resume, progress=not args.quiet)
    print(f"checkpoint: {args.out}/checkpoint.pt  loss curve: {args.out}/td_loss.png")
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from hmrcs_marl.config import available_scenarios

    print("\n".join(available_scenarios()))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hmrcs", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("eval", help="evaluate a supervisor and human model over seeds")
    p.add_argument("--scenario", default="paper_sim", help="name or path of a scenario TOML")
    p.add_argument("--supervisor", default="fsa",
                   help="task supervisor: fsa | rlts (the shipped checkpoint) | rlts:CHECKPOINT")
    p.add_argument("--human", default=None,
                   help="human model: scripted | ddm | recorded:FILE | a registered name "
                        "(default: the scenario's human.model)")
    p.add_argument("--record-humans", metavar="FILE", default=None,
                   help="write every human intervention to FILE (JSON Lines, replayable with "
                        "--human recorded:FILE)")
    p.add_argument("--kb", metavar="FILE", default=None,
                   help="wrap the human in a knowledge base stored in FILE (SQLite; created if "
                        "missing, shared by the seeds in order)")
    p.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 1,3,5")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_eval)
    p = sub.add_parser("reproduce", help="the paper's Table 2 on paper_sim (FSA and RLTS, "
                                         "without and with the knowledge base)")
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--out", default="runs/reproduce",
                   help="folder for the knowledge-base files and the LSTM loss curves")
    p.set_defaults(func=_cmd_reproduce)
    p = sub.add_parser("kb", help="inspect, export or empty a knowledge-base file")
    p.add_argument("action", choices=["list", "show", "export", "clear"])
    p.add_argument("file", help="the knowledge-base file (SQLite)")
    p.add_argument("target", nargs="?", default=None,
                   help="show: the intervention id; export: the output .jsonl file")
    p.add_argument("--scenario", default=None, help="export: only this scenario's memories")
    p.add_argument("--yes", action="store_true", help="clear: really empty the file")
    p.set_defaults(func=_cmd_kb)
    p = sub.add_parser("bench", help="benchmarks (ratios against a peer measured in the run)")
    p.add_argument("what", choices=["env", "vector", "dqn", "train", "kb"])
    p.add_argument("--steps", type=int, default=0, help="steps per measurement")
    p.set_defaults(func=_cmd_bench)
    p = sub.add_parser("train", help="train the RLTS (dueling DQN per robot)")
    p.add_argument("--scenario", default="paper_sim")
    p.add_argument("--human", default="scripted")
    p.add_argument("--out", required=True, help="run folder (checkpoint, tb/, td_loss.*)")
    p.add_argument("--steps", type=int, default=30_000, help="vector-env steps")
    p.add_argument("--worlds", type=int, default=16, help="worlds stepped together")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--switch-penalty", type=float, default=1.0,
                   help="training reward extension: cost of a mode change (0 = paper)")
    p.add_argument("--intervention-penalty", type=float, default=0.0,
                   help="training reward extension: cost of a take-over (0 = paper)")
    p.add_argument("--safety-penalty", type=float, default=None,
                   help="training reward: eq 26 penalty per step inside d_safe (default: the "
                        "scenario's; evaluation keeps the scenario's)")
    p.add_argument("--collision-penalty", type=float, default=0.0,
                   help="training reward extension: cost charged on the step a robot collides "
                        "(0 = paper)")
    p.add_argument("--safety-depth-penalty", type=float, default=0.0,
                   help="training reward extension: cost per step and metre inside d_safe "
                        "under the supervisor's order (0 = paper)")
    p.add_argument("--checkpoint-every", type=int, default=5_000)
    p.add_argument("--fsa-guidance", type=float, default=0.0,
                   help="exploring steps take the FSA's order with this probability (0-1)")
    p.add_argument("--help-penalty", type=float, default=0.0,
                   help="training reward extension: cost per step of a help order (0 = paper)")
    p.add_argument("--tracking-penalty", type=float, default=0.0,
                   help="training reward extension: cost per step and metre of tracking error "
                        "under the supervisor's order (0 = paper)")
    p.add_argument("--stagger-starts", action="store_true",
                   help="cut world w's first episode at (w+1)/B of its length (spread phases)")
    p.add_argument("--eval-every", type=int, default=5_000,
                   help="greedy evaluation on the full scenario; best kept as OUT/best.pt")
    p.add_argument("--double-dqn", action="store_true", help="double-DQN target")
    p.add_argument("--learning-rate", type=float, default=1e-3)
    p.add_argument("--epsilon-decay", type=float, default=0.99985,
                   help="per-step factor on the exploration rate epsilon (from 0.8, floor 0.01)")
    p.add_argument("--buffer-capacity", type=int, default=5000,
                   help="replay capacity per agent (Table 1: N_D = 5000)")
    p.add_argument("--batch-size", type=int, default=64, help="mini-batch per agent")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenarios)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, KeyError) as err:  # bad input: one clear line, exit 2
        print(f"hmrcs {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
