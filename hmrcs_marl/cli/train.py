"""``hmrcs train``: train the RLTS (one dueling DQN per robot, :func:`hmrcs_marl.agents.train
.train`) or, with ``--algo ppo``, the PPO supervisor (:func:`hmrcs_marl.agents.ppo.train_ppo`).

::

    hmrcs train --out runs/NAME [--resume]      # the RLTS (flags: hmrcs train --help)
    hmrcs train --algo ppo --config ppo.toml --out runs/NAME   # the PPO supervisor (rsl_rl)

The RLTS's flags are the fields of :class:`~hmrcs_marl.agents.train.TrainConfig` and
:class:`~hmrcs_marl.agents.dqn.DQNConfig` (Table 1's defaults); they are built only when the
command is ``train`` (they import torch).
"""

from __future__ import annotations

import argparse
import dataclasses

from hmrcs_marl.agents.base import require_rl
from hmrcs_marl.cli.common import add_dataclass_flags, add_force, field_default
from hmrcs_marl.eval.figures.loss import write_run_td_loss

__all__ = ["add_parser", "run"]

#: ``hmrcs train`` options that are not TrainConfig / DQNConfig fields.
RUN_FLAGS = ("out", "resume", "force", "quiet", "algo", "config")


def _config_classes() -> tuple[type, type]:
    from hmrcs_marl.agents.dqn import DQNConfig
    from hmrcs_marl.agents.train import TrainConfig

    return TrainConfig, DQNConfig


def add_parser(sub: argparse._SubParsersAction, with_flags: bool = True) -> None:
    """Register ``hmrcs train``; its flags (which import torch) only with ``with_flags``."""
    p = sub.add_parser("train", help="train the RLTS (dueling DQN per robot)",
                       description=__doc__.split("\n\n")[0])
    p.set_defaults(func=run)
    if not with_flags:
        return
    require_rl("hmrcs train", ("torch", "rsl_rl", "tensorboard"))
    train_config, dqn_config = _config_classes()
    clash = ({f.name for f in dataclasses.fields(train_config)}
             & {f.name for f in dataclasses.fields(dqn_config)})
    assert not clash, clash  # one flag per name
    run_group = p.add_argument_group("the run")
    run_group.add_argument("--out", required=True,
                           help="run folder (checkpoint, tb/, td_loss.*)")
    run_group.add_argument("--resume", action="store_true",
                           help="continue from OUT/checkpoint.pt")
    add_force(run_group, "a run in OUT: train again from scratch (its files go)")
    run_group.add_argument("--quiet", action="store_true", help="no progress bar")
    run_group.add_argument("--algo", choices=["dqn", "ppo"], default="dqn",
                           help="dqn: the RLTS (the flags below); ppo: rsl_rl's PPO over the "
                                "priority orders, configured by --config")
    run_group.add_argument("--config", metavar="PPO.TOML", default=None,
                           help="--algo ppo: a TOML table of PPOConfig fields (default: its "
                                "defaults)")
    add_dataclass_flags(p.add_argument_group("training (TrainConfig)"), train_config,
                        skip=("dqn",))
    add_dataclass_flags(p.add_argument_group("agents (DQNConfig, Table 1 defaults)"), dqn_config)


def run(args: argparse.Namespace) -> int:
    """Train and print where the checkpoint (and the loss curve) went."""
    import hmrcs_marl.agents.train as train_module

    train_config, dqn_config = _config_classes()
    values = {k: v for k, v in vars(args).items() if k not in (*RUN_FLAGS, "func",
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
    curve = write_run_td_loss(args.out)  # Fig. 12 (None when no gradient step ran)
    print(f"checkpoint: {args.out}/checkpoint.pt" + (f"  loss curve: {curve}" if
                                                     curve is not None else "  (no gradient "
                                                     "step yet: no loss curve)"))
    return 0


def _train_ppo(args: argparse.Namespace, values: dict, classes: tuple) -> int:
    """``hmrcs train --algo ppo [--config ppo.toml]``: rsl_rl's PPO; the RLTS flags do not
    apply (a changed one is an error naming it)."""
    from hmrcs_marl.agents.ppo import PPOConfig, train_ppo

    defaults = {f.name: field_default(f) for cls in classes for f in dataclasses.fields(cls)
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
