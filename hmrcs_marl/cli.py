"""The ``hmrcs`` command line.

::

    hmrcs eval --scenario paper_sim --supervisor fsa --human scripted --seeds 0-9 [--json]
    hmrcs eval --human ddm --record-humans run.jsonl ;  hmrcs eval --human recorded:run.jsonl
    hmrcs reproduce            # the FSA row on paper_sim beside the paper's Table 2
    hmrcs bench env            # env steps/s against PettingZoo MPE simple_spread_v3
    hmrcs scenarios            # list the shipped scenarios
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main"]

_ROW_KEYS = ("switches", "switch_hz", "interventions", "reloads", "waiting_s", "collisions",
             "min_obstacle_distance", "mean_tracking_error", "max_tracking_error")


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
                      record_humans=args.record_humans)
    print(json.dumps(result, indent=2) if args.json else _table(result))
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from hmrcs_marl.eval.metrics import PAPER_TABLE2
    from hmrcs_marl.eval.runner import evaluate, parse_seeds

    seeds = parse_seeds(args.seeds)
    runs = {"FSA+scripted": ("fsa", "scripted"), "FSA+ddm": ("fsa", "ddm"),
            "RLTS+ddm": ("rlts", "ddm")}
    results = {k: evaluate("paper_sim", sup, hum, seeds) for k, (sup, hum) in runs.items()}
    print(f"Paper Table 2 on paper_sim (mean over seeds {args.seeds}; RLTS = the shipped "
          "checkpoint, no knowledge base yet):")
    cols = ["paper FSA", *[k for k in runs if k.startswith("FSA")], "paper RLTS",
            *[k for k in runs if k.startswith("RLTS")]]
    print(f"{'metric':<30} " + " ".join(f"{c:>12}" for c in cols))
    rows = [("task-switch frequency (Hz)", "switch_hz"), ("number of task switches", "switches"),
            ("human interventions (HT)", "interventions"),
            ("knowledge-base reloads (KT)", "reloads"), ("decision waiting time (s)", "waiting_s"),
            ("collisions", "collisions"), ("mean tracking error (m)", "mean_tracking_error")]
    for label, key in rows:
        cells = []
        for c in cols:
            if c.startswith("paper"):
                paper = PAPER_TABLE2[c.split()[1]]
                cells.append(_fmt(paper.get(key, 0 if key == "collisions" else None)))
            else:
                cells.append(_fmt(results[c]["summary"][key]))
        print(f"{label:<30} " + " ".join(f"{v:>12}" for v in cells))
    for name, res in results.items():
        r1 = [ep["robots"]["robot_1"] for ep in res["episodes"]]
        waits = [w for ep in res["episodes"] for ws in ep["waits"].values() for w in ws]
        print(f"{name}: robot_1 (the paper's robot 2) HT per seed "
              f"{sorted({r['interventions'] for r in r1})}; mean waiting per intervention "
              f"{sum(waits) / max(len(waits), 1):.2f} s (paper FSA: 17.26 s / 2 = 8.63 s)")
    print("switch_hz here is switches per second of the 100 s episode.")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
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
                      checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                      dqn=DQNConfig(double_dqn=args.double_dqn,
                                    learning_rate=args.learning_rate))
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
    p.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 1,3,5")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_eval)
    p = sub.add_parser("reproduce", help="the paper's Table 2 FSA column on paper_sim")
    p.add_argument("--seeds", default="0-9")
    p.set_defaults(func=_cmd_reproduce)
    p = sub.add_parser("bench", help="benchmarks (ratios against a peer measured in the run)")
    p.add_argument("what", choices=["env", "vector", "dqn", "train"])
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
    p.add_argument("--checkpoint-every", type=int, default=5_000)
    p.add_argument("--eval-every", type=int, default=5_000,
                   help="greedy evaluation on the full scenario; best kept as OUT/best.pt")
    p.add_argument("--double-dqn", action="store_true", help="double-DQN target")
    p.add_argument("--learning-rate", type=float, default=1e-3)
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
