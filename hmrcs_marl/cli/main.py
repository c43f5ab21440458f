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
import sys
import warnings

from hmrcs_marl.agents.base import MissingExtraError
from hmrcs_marl.cli import bench, kb, operate, plot, render, reproduce, scenarios, sweep, train
from hmrcs_marl.cli import eval as eval_command

__all__ = ["main", "COMMANDS"]

#: Every command's module, in ``hmrcs --help``'s order; each has ``add_parser(sub)``, which
#: registers its flags and the function that runs it.
COMMANDS = (eval_command, render, reproduce, kb, bench, train, sweep, plot, scenarios, operate)


def _error_line(err: BaseException) -> str:
    """One line for an error a user can fix (the file, field or argument it names)."""
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    if isinstance(err, KeyError):
        return f"missing {err}"
    return str(err)


def _parser(command: str | None) -> argparse.ArgumentParser:
    """The parser: every command module's flags; ``train``'s (which import torch) only when
    ``command`` is train."""
    parser = argparse.ArgumentParser(prog="hmrcs", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        if module is train:
            module.add_parser(sub, with_flags=command == "train")
        else:
            module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``hmrcs ARGV``; returns the exit status (2: bad input, one line on stderr)."""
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

