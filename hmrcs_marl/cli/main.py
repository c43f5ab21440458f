"""The ``hmrcs`` command line.

::

    hmrcs eval --scenario paper_sim --supervisor fsa --human scripted --seeds 0-9 [--json]
    hmrcs eval --human ddm --record-humans run.jsonl ;  hmrcs eval --human recorded:run.jsonl
    hmrcs eval --human ddm --kb kb.sqlite      # the human wrapped by a knowledge base
    hmrcs eval --seeds 0 --trace runs/traces --video run.mp4   # traces per seed, a video
    hmrcs render runs/traces/trace_seed0.npz --video run.gif --speed 4  # from a trace alone
    hmrcs kb list|show|export|clear kb.sqlite   # inspect / export / empty a knowledge base
    hmrcs plot TRACE [TRACE2] --out DIR [--figures 2,3,..]   # the paper's figures from traces
    hmrcs sweep run|report|export ...           # ablation sweeps (docs/sweeps.md)
    hmrcs reproduce            # Table 2 on paper_sim: FSA, RLTS, each without/with memory,
                               # and runs/reproduce/report.html
    hmrcs bench env|vector|dqn|train|kb|trace|sweep [--quick]  # benchmarks (ratios to a peer)
    hmrcs bench fleet [--quick] [--json] [--plot F]  # cost per robot-step, 3 to 1 000 robots
    hmrcs train --out runs/NAME [--resume]      # train the RLTS (flags: hmrcs train --help)
    hmrcs train --algo ppo --config ppo.toml --out runs/NAME   # the PPO supervisor (rsl_rl)
    hmrcs scenarios            # list the shipped scenarios
    hmrcs operate --supervisor rlts --kb mine.sqlite   # be the operator, at a browser console

No command writes onto an existing file unless given ``--force`` (never onto a knowledge base or
an input), and every file is written atomically. Bad input, a missing optional dependency or an
unwritable path is one line on stderr, ``hmrcs COMMAND: error: ...``, and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types
import typing
import warnings
from pathlib import Path

from hmrcs_marl.cli.common import format_metric, metric_table, strict_json

__all__ = ["main"]


def _cmd_eval(args: argparse.Namespace) -> int:
    from hmrcs_marl.eval.runner import evaluate, parse_seeds

    result = evaluate(args.scenario, args.supervisor, args.human, parse_seeds(args.seeds),
                      record_humans=args.record_humans, kb=args.kb, force=args.force,
                      record_trace=args.trace, video=args.video, speed=args.speed)
    print(strict_json(result) if args.json else metric_table(result))
    return 0


def _cmd_kb(args: argparse.Namespace) -> int:
    from hmrcs_marl.agents.knowledge_base.store import KnowledgeBaseStore, export_recording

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


def _cmd_render(args: argparse.Namespace) -> int:
    from hmrcs_marl.envs.trace import load_trace
    from hmrcs_marl.eval.figures.video import check_video_path, video_rows, write_video

    video_rows(1, args.speed)  # (checks --speed)
    check_video_path(args.video, force=args.force, protect=[args.trace])  # before the work
    trace = load_trace(args.trace)
    n = write_video(trace, args.video, speed=args.speed, force=args.force,
                    progress=not args.quiet)
    print(f"{args.video}: {n} frames of {args.trace} ({trace.header['scenario']}, "
          f"{trace.num_steps} steps)")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.steps < 0:
        raise ValueError(f"--steps: expected a positive number of steps, got {args.steps}")
    flags = ["--quick"] if args.quick else []
    for flag, given in (("--json", args.json), ("--plot", args.plot), ("--force", args.force)):
        if given and args.what != "fleet":
            raise ValueError(f"{flag}: only with hmrcs bench fleet")
    if args.what == "fleet":
        from hmrcs_marl.eval.bench import fleet as bench_fleet

        return bench_fleet.main([*flags, *(["--json"] if args.json else []),
                                 *(["--plot", args.plot] if args.plot else []),
                                 *(["--force"] if args.force else []),
                                 *(["--steps", str(args.steps)] if args.steps else [])])
    if args.what == "kb":
        from hmrcs_marl.eval.bench import kb as bench_kb

        return bench_kb.main(flags)
    if args.what == "trace":
        from hmrcs_marl.eval.bench import trace as bench_trace

        return bench_trace.main([*flags, *(["--steps", str(args.steps)] if args.steps else [])])
    if args.what == "sweep":
        from hmrcs_marl.eval.bench import sweep as bench_sweep

        return bench_sweep.main([*flags, *(["--steps", str(args.steps)] if args.steps else [])])
    from hmrcs_marl.eval.bench import env as bench

    if args.algo != "dqn":
        flags.append(f"--algo={args.algo}")
        if args.what != "train":
            raise ValueError("--algo: only with hmrcs bench train")
    return bench.main([args.what, *flags, *(["--steps", str(args.steps)] if args.steps else [])])


#: ``hmrcs train`` options that are not TrainConfig / DQNConfig fields.
_TRAIN_RUN_FLAGS = ("out", "resume", "force", "quiet", "algo", "config")


def _config_classes():
    from hmrcs_marl.agents.dqn import DQNConfig
    from hmrcs_marl.agents.train import TrainConfig

    return TrainConfig, DQNConfig


def _cmd_train(args: argparse.Namespace) -> int:
    import hmrcs_marl.agents.train as train_module

    train_config, dqn_config = _config_classes()
    values = {k: v for k, v in vars(args).items() if k not in (*_TRAIN_RUN_FLAGS, "func",
                                                                "command")}
    if args.algo == "ppo":
        return _train_ppo(args, values, (train_config, dqn_config))
    if args.config is not None:
        raise ValueError("--config: only with --algo ppo (the RLTS takes its settings as "
                         "flags: hmrcs train --help)")
    dqn_names = {f.name for f in dataclasses.fields(dqn_config)}
    cfg = train_config(**{k: v for k, v in values.items() if k not in dqn_names},
                       dqn=dqn_config(**{k: v for k, v in values.items() if k in dqn_names}))
    train_module.train(cfg, args.out, resume=args.resume, progress=not args.quiet,
                       force=args.force)
    curve = Path(args.out) / "td_loss.png"  # (none when no gradient step ran)
    print(f"checkpoint: {args.out}/checkpoint.pt" + (f"  loss curve: {curve}" if
                                                     curve.exists() else "  (no gradient "
                                                     "step yet: no loss curve)"))
    return 0


def _train_ppo(args: argparse.Namespace, values: dict, classes: tuple) -> int:
    """``hmrcs train --algo ppo [--config ppo.toml]``: rsl_rl's PPO (:func:`train_ppo`); the
    RLTS flags do not apply (a changed one is an error naming it)."""
    from hmrcs_marl.agents.ppo import PPOConfig, train_ppo

    defaults = {f.name: _field_default(f) for cls in classes for f in dataclasses.fields(cls)
                if f.name != "dqn"}
    changed = [k for k, v in values.items() if k in defaults and v != defaults[k]]
    if changed:
        flag = "--" + changed[0].replace("_", "-")
        raise ValueError(f"{flag}: an RLTS option; --algo ppo takes its settings from "
                         "--config ppo.toml (PPOConfig's fields)")
    if args.resume:
        raise ValueError("--resume: not supported with --algo ppo (train again with --force)")
    cfg = PPOConfig() if args.config is None else PPOConfig.from_toml(args.config)
    path = train_ppo(cfg, args.out, force=args.force, progress=not args.quiet)
    print(f"supervisor: {path} (use --supervisor ppo:{path})")
    return 0


def _parse_ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 128,128, got {text!r}"
                                         ) from None


def _field_default(f: dataclasses.Field) -> typing.Any:
    """A dataclass field's default value (its default, or what its factory makes)."""
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def _add_config_flags(parser: argparse.ArgumentParser, cls: type, skip: tuple = ()) -> None:
    """One flag per dataclass field: ``--field-name`` (plus ``metadata["aliases"]``), the
    field's type and default, its help text (:func:`~hmrcs_marl.agents.train.config_help`)."""
    from hmrcs_marl.agents.train import config_help

    hints = typing.get_type_hints(cls)
    docs = config_help(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flags = ["--" + f.name.replace("_", "-"), *f.metadata.get("aliases", ())]
        default = _field_default(f)
        kind = hints[f.name]
        if typing.get_origin(kind) in (typing.Union, types.UnionType):  # X | None
            kind = next(a for a in typing.get_args(kind) if a is not type(None))
        doc = docs[f.name].replace("%", "%%")
        if kind is bool:
            parser.add_argument(*flags, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=default, help=f"{doc} (default: %(default)s)")
        elif typing.get_origin(kind) is tuple:
            shown = ",".join(str(v) for v in default)
            parser.add_argument(*flags, dest=f.name, type=_parse_ints, default=default,
                                metavar="N,N", help=f"{doc} (default: {shown})")
        else:
            parser.add_argument(*flags, dest=f.name, type=kind, default=default,
                                metavar=f.name.upper(), help=f"{doc} (default: %(default)s)")


def _train_parser(p: argparse.ArgumentParser) -> None:
    """The ``hmrcs train`` flags: the run's, then every TrainConfig and DQNConfig field."""
    from hmrcs_marl.agents.base import require_rl

    require_rl("hmrcs train", ("torch", "rsl_rl", "tensorboard"))
    train_config, dqn_config = _config_classes()
    clash = ({f.name for f in dataclasses.fields(train_config)}
             & {f.name for f in dataclasses.fields(dqn_config)})
    assert not clash, clash  # one flag per name
    run = p.add_argument_group("the run")
    run.add_argument("--out", required=True, help="run folder (checkpoint, tb/, td_loss.*)")
    run.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    run.add_argument("--force", action="store_true",
                     help="train again from scratch in a folder that holds a run (replaces "
                          "its files)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--algo", choices=["dqn", "ppo"], default="dqn",
                     help="dqn: the RLTS (the flags below); ppo: rsl_rl's PPO over the "
                          "priority orders, configured by --config")
    run.add_argument("--config", metavar="PPO.TOML", default=None,
                     help="--algo ppo: a TOML table of PPOConfig fields (default: its "
                          "defaults)")
    _add_config_flags(p.add_argument_group("training (TrainConfig)"), train_config,
                      skip=("dqn",))
    _add_config_flags(p.add_argument_group("agents (DQNConfig, Table 1 defaults)"),
                      dqn_config)


def _error_line(err: BaseException) -> str:
    """One line for an error a user can fix (the file, field or argument it names)."""
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    if isinstance(err, KeyError):
        return f"missing {err}"
    return str(err)


def _add_speed_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="video speed-up: 1 = real time (the sampling frequency), 4 = four "
                        "times faster (default: %(default)s)")


def _parser(command: str | None) -> argparse.ArgumentParser:
    """The parser; the ``train`` flags (which import torch) only when ``command`` is train."""
    parser = argparse.ArgumentParser(prog="hmrcs", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("eval", help="evaluate a supervisor and human model over seeds")
    p.add_argument("--scenario", default="paper_sim", help="name or path of a scenario TOML")
    p.add_argument("--supervisor", default="fsa",
                   help="task supervisor: fsa | rlts (the shipped checkpoint) | rlts:CHECKPOINT "
                        "| ppo (the shipped PPO supervisor) | ppo:SUPERVISOR (hmrcs train "
                        "--algo ppo's supervisor.pt)")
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
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (strict: a missing number is null)")
    p.add_argument("--trace", metavar="DIR", default=None,
                   help="write each seed's episode trace to DIR/trace_seed<N>.npz (made if "
                        "missing; the format: docs/traces.md)")
    p.add_argument("--video", metavar="FILE", default=None,
                   help="render the first seed's episode to FILE (.mp4 or .gif; needs the "
                        "[video] extra)")
    _add_speed_flag(p)
    p.add_argument("--force", action="store_true",
                   help="replace an existing --record-humans FILE, trace or video (never the "
                        "replayed recording or a knowledge base)")
    p.set_defaults(func=_cmd_eval)
    p = sub.add_parser("render", help="render an episode trace to a video (no simulation)")
    p.add_argument("trace", help="the trace file (.npz, written by hmrcs eval --trace)")
    p.add_argument("--video", metavar="FILE", required=True,
                   help="the output video: .mp4 (H.264, ffmpeg) or .gif (needs the [video] "
                        "extra)")
    _add_speed_flag(p)
    p.add_argument("--force", action="store_true", help="replace an existing video FILE")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_render)
    from hmrcs_marl.eval.reproduce.table2 import add_reproduce_parser

    add_reproduce_parser(sub)  # hmrcs reproduce
    p = sub.add_parser("kb", help="inspect, export or empty a knowledge-base file")
    p.add_argument("action", choices=["list", "show", "export", "clear"])
    p.add_argument("file", help="the knowledge-base file (SQLite)")
    p.add_argument("target", nargs="?", default=None,
                   help="show: the intervention id; export: the output .jsonl file")
    p.add_argument("--scenario", default=None, help="export: only this scenario's memories")
    p.add_argument("--force", action="store_true",
                   help="export: replace an existing output file (never a knowledge base)")
    p.add_argument("--yes", action="store_true", help="clear: really empty the file")
    p.set_defaults(func=_cmd_kb)
    p = sub.add_parser("bench", help="benchmarks (ratios against a peer measured in the run)")
    p.add_argument("what", choices=["env", "vector", "dqn", "train", "kb", "sweep", "trace",
                                    "fleet"])
    p.add_argument("--steps", type=int, default=0,
                   help="steps per measurement (default: each benchmark's own)")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run of a few seconds: checks the benchmark runs, its numbers "
                        "mean little")
    p.add_argument("--algo", choices=["dqn", "ppo"], default="dqn",
                   help="train: the RLTS (dqn, default) or the PPO supervisor (ppo)")
    p.add_argument("--json", action="store_true", help="fleet: print the result as JSON")
    p.add_argument("--plot", metavar="FILE", help="fleet: also draw the curves to FILE")
    p.add_argument("--force", action="store_true", help="fleet: overwrite --plot's FILE")
    p.set_defaults(func=_cmd_bench)
    p = sub.add_parser("train", help="train the RLTS (dueling DQN per robot)")
    if command == "train":
        _train_parser(p)
    p.set_defaults(func=_cmd_train)
    from hmrcs_marl.cli.sweep import add_sweep_parser

    add_sweep_parser(sub)  # hmrcs sweep run|report|export
    from hmrcs_marl.cli.plot import add_plot_parser

    add_plot_parser(sub)  # hmrcs plot TRACE
    from hmrcs_marl.cli.scenarios import add_scenarios_parser

    add_scenarios_parser(sub)  # hmrcs scenarios
    from hmrcs_marl.cli.operate import add_operate_parser

    add_operate_parser(sub)  # hmrcs operate
    return parser


def main(argv: list[str] | None = None) -> int:
    from hmrcs_marl.agents.base import MissingExtraError

    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    try:
        parser = _parser(command)
    except MissingExtraError as err:
        print(f"hmrcs {command}: error: {err}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        # a warning for the user (a recording of another scenario, ...) is one line on
        # stderr, like an error, without the source line Python would print
        print(f"hmrcs {args.command}: warning: {message}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = one_line_warning
            return args.func(args)
    # bad input, a missing extra, a path that cannot be read or written: one clear line
    except (ValueError, TypeError, KeyError, OSError, MissingExtraError) as err:
        print(f"hmrcs {args.command}: error: {_error_line(err)}", file=sys.stderr)
        return 2

