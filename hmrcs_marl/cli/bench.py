"""``hmrcs bench NAME``: the benchmarks (:mod:`hmrcs_marl.eval.bench`), each printing ratios
against a peer measured in the same run, beside its goal
(:data:`~hmrcs_marl.eval.bench.common.GOALS`).

::

    hmrcs bench env|vector|torchrl|dqn|train|kb|trace|sweep [--quick] [--steps N]
    hmrcs bench train --algo ppo                 # the PPO supervisor's training
    hmrcs bench fleet [--quick] [--json] [--plot F] [--force]  # cost per robot-step, 3 to 1 000

``--quick``: a smoke run of a few seconds (the tests run every benchmark so); its numbers mean
little.
"""

from __future__ import annotations

import argparse

from hmrcs_marl.cli.common import add_force, add_json, add_quick, add_steps
from hmrcs_marl.eval.bench import dqn, env, fleet, kb, sweep, trace
from hmrcs_marl.eval.bench import torchrl as bench_torchrl
from hmrcs_marl.eval.bench import train as bench_train

__all__ = ["add_parser", "run", "BENCHMARKS"]

#: Each benchmark: its name → the function that runs it given the parsed flags.
BENCHMARKS = {
    "env": lambda a: env.run_env(a.quick, a.steps),
    "vector": lambda a: env.run_vector(a.quick, a.steps),
    "torchrl": lambda a: bench_torchrl.run(a.quick, a.steps),
    "dqn": lambda a: dqn.run(a.quick, a.steps),
    "train": lambda a: bench_train.run(a.quick, a.algo),
    "kb": lambda a: kb.run(a.quick),
    "sweep": lambda a: sweep.run(a.quick, a.steps),
    "trace": lambda a: trace.run(a.quick, a.steps),
    "fleet": lambda a: fleet.run(a.quick, a.steps, as_json=a.json, plot=a.plot, force=a.force),
}

#: The flags that only some benchmarks take, and which.
ONLY = {"json": ("fleet",), "plot": ("fleet",), "force": ("fleet",), "algo": ("train",),
        "steps": ("env", "vector", "torchrl", "dqn", "sweep", "trace", "fleet")}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs bench``."""
    p = sub.add_parser("bench", help="benchmarks (ratios against a peer measured in the run)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=list(BENCHMARKS))
    add_steps(p, "steps per measurement (default: each benchmark's own)")
    add_quick(p)
    p.add_argument("--algo", choices=["dqn", "ppo"], default="dqn",
                   help="train: the RLTS (dqn, default) or the PPO supervisor (ppo)")
    add_json(p)
    p.add_argument("--plot", metavar="FILE", help="fleet: also draw the curves to FILE")
    add_force(p, "fleet: --plot's FILE")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Refuse a flag the benchmark does not take, then run it."""
    for name, takers in ONLY.items():
        value = getattr(args, name)
        if value not in (None, False, "dqn") and args.what not in takers:
            flag = "--" + name
            raise ValueError(f"{flag}: only with hmrcs bench {' | '.join(takers)}")
    return BENCHMARKS[args.what](args)
