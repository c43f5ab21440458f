"""``hmrcs sweep run|report|export``: the command line of :mod:`hmrcs_marl.eval.sweep`.

::

    hmrcs sweep run SPEC.toml --out DIR [--backend local|ray|serial] [--workers N]
                    [--address ADDR] [--quiet]
    hmrcs sweep report DIR [--json] [--plots [FOLDER]] [--force]
    hmrcs sweep export DIR (--csv [FILE] | --parquet [FILE] | --marl-eval [FILE]) [--force]

``run`` prints the number of cells, episodes and tasks first, shows a progress bar, and ends
with status 1 and a one-line summary when a task failed (its error and traceback are in the
results store; running the command again retries it). The spec format, the results store
and the statistics: docs/sweeps.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hmrcs_marl.cli.common import add_force, add_json
from hmrcs_marl.eval.runner import strict_json_data
from hmrcs_marl.eval.sweep import export as sr
from hmrcs_marl.eval.sweep.backends import BACKENDS, run_sweep
from hmrcs_marl.eval.sweep.plots import write_plots
from hmrcs_marl.eval.sweep.report import format_report
from hmrcs_marl.eval.sweep.spec import load_sweep
from hmrcs_marl.eval.sweep.statistics import build_report

__all__ = ["add_parser"]

#: Each export flag and its file in the results folder when the flag is given without one.
_EXPORT_FILES = {"csv": "results.csv", "parquet": "results.parquet",
                 "marl-eval": "marl_eval.json"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs sweep`` on the ``hmrcs`` subparsers."""
    p = sub.add_parser("sweep", help="ablation sweeps: run a grid of conditions x seeds, "
                                     "report and export its results")
    actions = p.add_subparsers(dest="action", required=True)
    r = actions.add_parser("run", help="run the tasks of a sweep file that DIR does not hold")
    r.add_argument("spec", help="the sweep file (TOML, see docs/sweeps.md)")
    r.add_argument("--out", required=True, help="results folder (DIR/results.sqlite)")
    r.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local: a process pool (default); ray: Ray core tasks (pip install "
                        "'hmrcs-marl[ray]'); serial: in this process")
    r.add_argument("--workers", type=int, default=None,
                   help="processes (local) or concurrent Ray tasks (default: this machine's "
                        "cores)")
    r.add_argument("--address", default=None,
                   help="ray: the cluster to join (e.g. 10.0.0.1:6379 or auto; default: a "
                        "local Ray instance)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)
    r = actions.add_parser("report", help="per-cell means and 95%% bootstrap CIs, paired "
                                          "comparisons, rliable IQMs")
    r.add_argument("dir", help="the results folder of hmrcs sweep run")
    add_json(r)
    r.add_argument("--plots", nargs="?", const="", default=None, metavar="FOLDER",
                   help="write the PNGs (default folder: DIR/plots)")
    add_force(r, "existing plots")
    r.set_defaults(func=_cmd_report)
    r = actions.add_parser("export", help="the results as CSV, Parquet or id-marl-eval JSON")
    r.add_argument("dir", help="the results folder of hmrcs sweep run")
    for flag, default in _EXPORT_FILES.items():
        r.add_argument(f"--{flag}", nargs="?", const="", default=None, metavar="FILE",
                       help=f"write FILE (without FILE: DIR/{default})")
    add_force(r, "an existing output file")
    r.set_defaults(func=_cmd_export)


def _cmd_run(args: argparse.Namespace) -> int:
    spec = load_sweep(args.spec)
    run = run_sweep(spec, args.out, backend=args.backend, workers=args.workers,
                    address=args.address, progress=not args.quiet,
                    announce=lambda line: print(line, file=sys.stderr))
    done = run.planned - run.failed
    if run.failed:
        first = run.failures[0]
        print(f"hmrcs sweep: {run.failed} of {run.planned} task(s) failed (first: "
              f"{json.dumps(first[0])}: {first[1]}); the others are in {args.out}; hmrcs "
              f"sweep run again retries the failed ones", file=sys.stderr)
        return 1
    print(f"{args.out}: {done}/{run.planned} tasks done ({run.ran} run now, {run.skipped} "
          f"already there) in {run.wall_s:.1f} s; hmrcs sweep report {args.out}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    rep = build_report(args.dir)
    if args.plots is not None:
        folder = Path(args.plots or Path(args.dir) / "plots")
        files = write_plots(rep, folder, force=args.force)
        print(f"plots: {', '.join(str(f) for f in files)}", file=sys.stderr)
    print(json.dumps(strict_json_data(rep), indent=2, allow_nan=False) if args.json
          else format_report(rep))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    chosen = [(f, getattr(args, f.replace("-", "_"))) for f in ("csv", "parquet", "marl-eval")]
    chosen = [(f, v) for f, v in chosen if v is not None]
    if len(chosen) != 1:
        raise ValueError("export: give one of --csv, --parquet, --marl-eval")
    flag, target = chosen[0]
    path = Path(target) if target else Path(args.dir) / _EXPORT_FILES[flag]
    if flag == "marl-eval":
        runs, left_out = sr.export_marl_eval(args.dir, path, force=args.force)
        extra = f"; left out (not a number in every episode): {', '.join(left_out)}" if (
            left_out) else ""
        print(f"{path}: {runs} run(s) for id-marl-eval{extra}")
        return 0
    n = (sr.export_csv if flag == "csv" else sr.export_parquet)(args.dir, path,
                                                                force=args.force)
    print(f"{path}: {n} row(s)")
    return 0
