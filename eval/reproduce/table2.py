"""``hmrcs reproduce``: the paper's Table 2 on paper_sim — FSA and RLTS, each with a scripted
and a DDM human, without and with the knowledge base (and a second pass on its file) — printed
beside the paper's numbers, with the LSTM loss curves (Fig. 11) of the knowledge bases.

With the report (on by default, so ``make reproduce`` writes it; ``--no-report`` leaves it out)
it also writes ``OUT/report.html`` (self-contained, figures embedded) and ``OUT/report.md``
(figures beside it in ``OUT/report_figures/``):

* Table 2, the paper's columns beside ours, and the per-seed spread of each of our cells;
* the paper's Figs. 3–10 for FSA + DDM beside RLTS + DDM + KB on the first seed, and Fig. 2;
* the loss curves: Fig. 11 (the LSTM of each knowledge base) and Fig. 12 (the TD loss, from
  ``--td-loss CSV``: the shipped checkpoint holds no loss history);
* Fig. 16, paper_experiment's snapshots at 0, 36, 67, 78, 88 and 100 s (RLTS + DDM + KB);
* where and why our numbers differ from the paper's, computed from this run's numbers.

The table's FSA + DDM and RLTS + DDM + KB runs record their traces (every seed, and both
passes of the knowledge base) into ``OUT/traces/paper_sim_fsa_ddm/`` and
``OUT/traces/paper_sim_rlts_ddm_kb/``, so the figures show the table's own episodes; Fig. 16's
paper_experiment episode goes to ``OUT/traces/paper_experiment_rlts_ddm_kb_seed<N>.npz``.
``hmrcs plot`` draws any of them again. Progress goes to stderr: a bar per configuration, then
a line for the paper_experiment episode and one per figure.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.agents.base import require_rl
from hmrcs_marl.envs.trace import load_trace
from hmrcs_marl.eval.figures import paper as plots
from hmrcs_marl.eval.figures.loss import (
    lstm_loss_figure,
    read_lstm_losses,
    read_td_loss,
    save_loss_curve,
    td_loss_figure,
    td_loss_summary,
    td_loss_title,
)
from hmrcs_marl.eval.figures.paper import FIGURES, trace_label
from hmrcs_marl.eval.metrics import PAPER_TABLE2
from hmrcs_marl.eval.metrics import format_value as _fmt
from hmrcs_marl.eval.reproduce.report import (
    FIGURE_DIR,
    Report,
    ReportFigure,
    Section,
    Table,
    write_report,
)
from hmrcs_marl.eval.runner import (
    check_fresh_knowledge_bases,
    evaluate,
    evaluate_memory,
    parse_seeds,
    run_episode,
    trace_file,
)
from hmrcs_marl.fileio import check_output
from hmrcs_marl.human_models import make_human
from hmrcs_marl.style import figure_bytes

__all__ = ["run_reproduce", "TABLE2_ROWS", "TABLE2_COLUMNS", "table2",
           "spread_table", "differences", "wt_steps", "PAPER_SNAPSHOTS"]

#: Table 2's rows: (label, metric key).
TABLE2_ROWS = (("task-switch frequency (Hz)", "switch_hz"),
               ("number of task switches", "switches"),
               ("human interventions (HT)", "interventions"),
               ("knowledge-base reloads (KT)", "reloads"), ("failed reloads", "failed_reloads"),
               ("decision waiting time (s)", "waiting_s"),
               ("  of it unanswered (s)", "unanswered_distress_s"),
               ("collisions", "collisions"), ("mean tracking error (m)", "mean_tracking_error"))
#: Table 2's columns: the paper's and ours, FSA then RLTS.
TABLE2_COLUMNS = ("paper FSA", "FSA+scripted", "FSA+ddm", "FSA+ddm+KB", "FSA+ddm+KB 2nd",
                  "paper RLTS", "RLTS+ddm", "RLTS+ddm+KB", "RLTS+ddm+KB 2nd", "PPO+ddm")
_SHORT = {"FSA+scripted": "FSA+scr", "FSA+ddm+KB": "FSA+KB", "FSA+ddm+KB 2nd": "FSA+KB 2nd",
          "RLTS+ddm+KB": "RLTS+KB", "RLTS+ddm+KB 2nd": "RLTS+KB 2nd"}
#: The times of the paper's Fig. 16 (s).
PAPER_SNAPSHOTS = (0.0, 36.0, 67.0, 78.0, 88.0, 100.0)
#: The report's figures drawn from traces: (stem, caption); the loss curves are added apart.
_SIDE_BY_SIDE = ("trajectories", "tracking_error", "obstacle_distance", "modes")


# ---------------------------------------------------------------------------- the tables
def _paper_cell(column: str, key: str) -> str:
    """The paper's value of a row, or a dash where its Table 2 has no such row (failed
    reloads, collisions, the unanswered wait, the tracking error: this package's metrics)."""
    return _fmt(PAPER_TABLE2[column.split()[1]].get(key))


#: The count metrics: a mean that is a whole number is shown as one (224, not 224.00).
_COUNTS = ("switches", "interventions", "reloads", "failed_reloads", "collisions")


def _mean_cell(key: str, value: Any) -> str:
    if key in _COUNTS and isinstance(value, float) and value.is_integer():
        return str(int(value))
    return _fmt(value)


def table2(results: dict[str, dict[str, Any]]) -> list[tuple[str, list[str]]]:
    """Table 2's rows ``(label, cells)``, one cell per :data:`TABLE2_COLUMNS` (our cells are
    the means over seeds)."""
    return [(label, [_paper_cell(c, key) if c.startswith("paper")
                     else _mean_cell(key, results[c]["summary"][key]) for c in TABLE2_COLUMNS])
            for label, key in TABLE2_ROWS]


def _per_seed(result: dict[str, Any], key: str) -> list[Any]:
    return [ep["total"][key] for ep in result["episodes"]]


def spread_table(results: dict[str, dict[str, Any]]) -> list[tuple[str, list[str]]]:
    """Each of our cells over the seeds: ``mean ± std [min–max]`` (or the value, when every
    seed gives it)."""
    ours = [c for c in TABLE2_COLUMNS if not c.startswith("paper")]
    rows = []
    for label, key in TABLE2_ROWS:
        cells = []
        for c in ours:
            vals = _per_seed(results[c], key)
            if any(v is None for v in vals):
                cells.append("-")
                continue
            v = np.asarray(vals, dtype=float)
            if np.all(v == v[0]):
                cells.append(f"{_fmt(vals[0])} (every seed)")
            else:
                cells.append(f"{v.mean():.2f} ± {v.std():.2f} [{_fmt(vals[int(v.argmin())])}"
                             f"–{_fmt(vals[int(v.argmax())])}]")
        rows.append((label.strip(), cells))
    return rows


def _mean_wait(result: dict[str, Any]) -> float:
    """The mean waiting time per take-over (HT or KT) over the run's episodes (s)."""
    waits = [w for ep in result["episodes"] for ws in ep["waits"].values() for w in ws]
    return sum(waits) / max(len(waits), 1)


def wt_steps(trace: Any) -> dict[str, int]:
    """Each robot's steps in WT (the supervisor's order: stop and request help) in a trace."""
    mode = np.asarray(trace["mode"])[1:]  # row k: the mode of the step ending at t[k]
    if "WT" not in trace.mode_names:
        return {robot: 0 for robot in trace.robots}
    k = trace.mode_names.index("WT")
    return {robot: int((mode[:, i] == k).sum()) for i, robot in enumerate(trace.robots)}


def _rlts_orders(trace: Any | None) -> str:
    """What the RLTS's orders are at robot_1's traps, from a trace of it (empty: no trace)."""
    if trace is None:
        return ""
    steps, label = wt_steps(trace), trace_label(trace)
    if steps.get("robot_1", 0) == 0:
        text = (f" In the trace of {label}, robot_1 is never in WT (it does not ask for help): "
                "it holds OT at its traps until the human takes over (or the memory reloads)")
    else:
        text = (f" In the trace of {label}, robot_1 asks for help (WT) for {steps['robot_1']} "
                f"steps ({steps['robot_1'] * trace.dt:.2f} s)")
    others = [f"{r} {n} steps" for r, n in steps.items() if r != "robot_1" and n]
    text += ("; in WT: " + ", ".join(others) + "." if others else "; no robot is in WT.")
    return text


def differences(results: dict[str, dict[str, Any]], rlts_trace: Any | None = None) -> list[str]:
    """Where and why our numbers differ from the paper's, each with this run's numbers (and
    what the RLTS's orders are at robot_1's traps, from ``rlts_trace``, a trace of it)."""
    fsa, rlts = PAPER_TABLE2["FSA"], PAPER_TABLE2["RLTS"]

    def mean(config: str, key: str) -> float:
        return float(results[config]["summary"][key])

    out = [
        f"Task switches, FSA: ours {mean('FSA+ddm', 'switches'):.0f} against the paper's "
        f"{fsa['switches']}. Our FSA chatters at d_safe: it has no hysteresis and runs at "
        "20 Hz, so MT pushes a robot inside d_safe and OT pushes it back every few steps (the "
        "dense MT/OT bands of Fig. 8); a switch is any change of a robot's mode, summed over "
        "the three robots.",
        f"Task-switch frequency: ours is switches per second of the 100 s episode "
        f"({mean('FSA+ddm', 'switch_hz'):.2f} Hz for FSA + DDM). The paper's 2.63 Hz does not "
        f"follow from its 28 switches in 100 s (0.28 Hz); it does not say how it measured it.",
        f"Task switches, RLTS: ours {mean('RLTS+ddm+KB', 'switches'):.0f} against the "
        f"paper's {rlts['switches']}. Our RLTS is the shipped checkpoint trained by this "
        f"package, not the paper's network; it keeps d_safe at robot_1's two traps, with "
        f"{mean('RLTS+ddm', 'switches') / max(mean('FSA+ddm', 'switches'), 1):.2f} of the "
        f"FSA's switches (RLTS + DDM against FSA + DDM).{_rlts_orders(rlts_trace)}",
        _memory_difference(results),
        f"Decision waiting time: ours {mean('FSA+ddm', 'waiting_s'):.2f} s (FSA + DDM) and "
        f"{mean('RLTS+ddm+KB', 'waiting_s'):.2f} s (RLTS + DDM + KB) against the paper's "
        f"{fsa['waiting_s']} s and {rlts['waiting_s']} s: {_mean_wait(results['FSA+ddm']):.2f} "
        f"s per take-over for FSA + DDM against the paper's {fsa['waiting_s'] / 2:.2f} s "
        "(17.26 s over 2 interventions). Our DDM integrates the decision information until its "
        "evidence reaches ξ (Figs. 5/6), which takes longer; a reload (KT) starts the step the "
        "robot asks for help, so it adds no waiting.",
        "Not in the paper: the failed reloads, the unanswered part of the waiting time, the "
        "collisions and the mean tracking error are this package's metrics (a dash in the "
        "paper's columns: its Table 2 has no such rows).",
    ]
    return out


def _robot_1_pairs(result: dict[str, Any]) -> list[tuple[int, int]]:
    """robot_1's (HT, KT) in each seed."""
    return [(ep["robots"]["robot_1"]["interventions"], ep["robots"]["robot_1"]["reloads"])
            for ep in result["episodes"]]


def _memory_difference(results: dict[str, dict[str, Any]]) -> str:
    """The bullet on interventions and reloads with memory, from robot_1's counts."""
    rlts = PAPER_TABLE2["RLTS"]
    kb = results["RLTS+ddm+KB"]["summary"]
    text = (f"Interventions and reloads with memory: RLTS + DDM + KB has {kb['interventions']:g}"
            f" HT and {kb['reloads']:g} KT per episode on average (the paper: "
            f"{rlts['interventions']} HT, {rlts['reloads']} KT).")
    pairs = _robot_1_pairs(results["RLTS+ddm+KB"])
    if set(pairs) == {(1, 1)}:
        text += (" In every seed the human takes robot_1 (the paper's robot 2) over at its "
                 "first trap, the LSTM learns it, and the second trap, the same geometry "
                 "further on, is reloaded (KT), as in the paper's Fig. 4.")
    else:
        text += f" robot_1's (HT, KT) per seed: {pairs}."
    fsa = results["FSA+ddm+KB"]["summary"]
    text += (f" FSA + DDM + KB: {fsa['interventions']:g} HT, {fsa['reloads']:g} KT (the paper "
             "gives no FSA run with memory).")
    return text


# ---------------------------------------------------------------------------- the command
#: The two supervisors of Table 2, each run with and without the knowledge base.
_SUPERVISORS = ("FSA", "RLTS")


def run_reproduce(args: argparse.Namespace) -> int:
    """``hmrcs reproduce`` (its flags: :mod:`hmrcs_marl.cli.reproduce`): check every output,
    run Table 2's configurations, print the table, write the LSTM loss curves and the
    report."""
    require_rl("hmrcs reproduce (the RLTS and the knowledge base)")
    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    td_loss = None
    if args.td_loss is not None:
        if not args.report:
            raise ValueError("--td-loss: only for the report (drop --no-report)")
        td_loss = read_td_loss(args.td_loss)
    _check_outputs(out, seeds, args.report, td_loss is not None, args.force)
    results = _run_table(out, seeds, args.report, args.force)
    _print_table(args.seeds, results)
    lstm = _save_lstm_losses(out, seeds, results, args.force)
    if args.report:
        paths = _write_report(args, out, seeds, results, lstm, td_loss)
        print(f"Reproduction report: {paths[0]} (self-contained) and {paths[1]}")
    return 0


def _check_outputs(out: Path, seeds: list[int], report: bool, with_td: bool,
                   force: bool) -> None:
    """Every output, checked before the first episode: no run is lost to a refusal at its end.

    Raises:
        OutputError: an output exists and ``force`` is not given.
    """
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, expected the output folder")
    if not force:
        check_fresh_knowledge_bases(out / f"kb_{label.lower()}" / f"kb_seed{s}.sqlite"
                                    for label in _SUPERVISORS for s in seeds)
    out.mkdir(parents=True, exist_ok=True)
    for label in _SUPERVISORS:
        for suffix in (".csv", ".png"):
            check_output(out / f"lstm_loss_{label.lower()}{suffix}", force=force,
                         what="loss curve")
    if report:
        for path in _report_outputs(out, seeds, with_td):
            if path.parent.is_dir():  # (a folder not made yet holds nothing to replace)
                check_output(path, force=force, what="report")


def _run_table(out: Path, seeds: list[int], report: bool,
               force: bool) -> dict[str, dict[str, Any]]:
    """Table 2's configurations on paper_sim: ``{column: evaluate's result}``. With the
    report, the configurations it draws record their traces into ``OUT/traces``."""
    traced = {c: out / "traces" / folder for c, folder in _TRACED.items()} if report else {}
    results = {"FSA+scripted": evaluate("paper_sim", "fsa", "scripted", seeds,
                                        progress="FSA+scripted"),
               "FSA+ddm": evaluate("paper_sim", "fsa", "ddm", seeds, progress="FSA+ddm",
                                   record_trace=traced.get("FSA+ddm"), force=force)}
    for label in _SUPERVISORS:
        sup = label.lower()
        if label == "RLTS":
            results["RLTS+ddm"] = evaluate("paper_sim", sup, "ddm", seeds, progress="RLTS+ddm")
        first, second = evaluate_memory("paper_sim", sup, "ddm", seeds,
                                        kb_dir=out / f"kb_{sup}", force=force,
                                        progress=f"{label}+ddm+KB",
                                        record_trace=traced.get(f"{label}+ddm+KB"))
        results[f"{label}+ddm+KB"], results[f"{label}+ddm+KB 2nd"] = first, second
    # beyond the paper: the shipped PPO supervisor (rsl_rl's PPO, hmrcs_marl.agents.ppo)
    results["PPO+ddm"] = evaluate("paper_sim", "ppo", "ddm", seeds, progress="PPO+ddm")
    return results


def _print_table(seed_text: str, results: dict[str, dict[str, Any]]) -> None:
    """Table 2 on stdout, then robot_1's counts and mean waiting per configuration."""
    print(f"Paper Table 2 on paper_sim (mean over seeds {seed_text}; RLTS = the shipped "
          "checkpoint; +KB = DDM human wrapped by the knowledge base, every seed from an empty "
          "file; 2nd = the same seed again on that file; PPO = the shipped PPO supervisor, "
          "beyond the paper):")
    print(f"{'metric':<30} " + " ".join(f"{_SHORT.get(c, c):>11}" for c in TABLE2_COLUMNS))
    for label, cells in table2(results):
        print(f"{label:<30} " + " ".join(f"{v:>11}" for v in cells))
    for name, res in results.items():
        pairs = sorted(set(_robot_1_pairs(res)))
        print(f"{name}: robot_1 (the paper's robot 2) (HT, KT) per seed {pairs}; mean waiting "
              f"per take-over (HT or KT) {_mean_wait(res):.2f} s")
    print("switch_hz here is switches per second of the 100 s episode; paper FSA waiting: "
          "17.26 s / 2 = 8.63 s per intervention.")


def _save_lstm_losses(out: Path, seeds: list[int], results: dict[str, dict[str, Any]],
                      force: bool) -> dict[str, dict]:
    """Each knowledge base's first-seed LSTM losses (``{label: {run: rows}}``); the first
    training's curve written to ``OUT/lstm_loss_LABEL.{csv,png}``."""
    lstm = {}
    for label in _SUPERVISORS:
        lstm[label] = losses = read_lstm_losses(results[f"{label}+ddm+KB"]["kb_files"][0])
        if losses:
            first = min(losses)
            csv_path, png_path = save_loss_curve(
                losses[first], out / f"lstm_loss_{label.lower()}",
                f"paper_sim, {label} + ddm + KB, seed {seeds[0]}: first training", force=force,
                run=first)
            print(f"LSTM loss curve ({label}, seed {seeds[0]}): {csv_path} {png_path}")
    return lstm


# ---------------------------------------------------------------------------- the report
def _report_outputs(out: Path, seeds: list[int], with_td: bool) -> list[Path]:
    """Every file the report writes (checked before the first episode)."""
    files = [out / "report.html", out / "report.md"]
    files += [out / FIGURE_DIR / f"{name}.png" for name in _report_figure_names(with_td)]
    for config, folder in _TRACED.items():
        passes = (1, 2) if config.endswith("+KB") else (1,)
        files += [trace_file(out / "traces" / folder, s, k) for s in seeds for k in passes]
    files.append(out / "traces" / f"{_EXPERIMENT}_seed{seeds[0]}.npz")
    return files


#: The table's configurations whose traces the report draws: configuration → the folder in
#: ``OUT/traces`` (one trace per seed, and pass for the knowledge base).
_TRACED = {"FSA+ddm": "paper_sim_fsa_ddm", "RLTS+ddm+KB": "paper_sim_rlts_ddm_kb"}
#: Fig. 16's run: paper_experiment, RLTS + DDM + KB (the paper's experiment), first seed.
_EXPERIMENT = "paper_experiment_rlts_ddm_kb"


def _report_figure_names(with_td: bool) -> list[str]:
    by_key = {s.key: s for s in FIGURES}
    names = [by_key["potential_field"].stem]
    names += [by_key[k].stem for k in _SIDE_BY_SIDE]
    names += [f"{by_key['lstm_loss'].stem}_{label}" for label in ("fsa", "rlts")]
    if with_td:
        names.append(by_key["td_loss"].stem)
    names.append(by_key["snapshots"].stem)
    return names


def _progress(text: str) -> None:
    print(f"report: {text}", file=sys.stderr, flush=True)


def _write_report(args: argparse.Namespace, out: Path, seeds: list[int],
                  results: dict[str, dict[str, Any]], lstm: dict[str, dict],
                  td_loss: np.ndarray | None) -> list[Path]:
    """Load the first seed's traces, run paper_experiment for Fig. 16, draw the figures,
    write the report."""
    seed = seeds[0]
    traces = {config: load_trace(trace_file(out / "traces" / folder, seed))
              for config, folder in _TRACED.items()}
    traces["experiment"] = _run_experiment(args, out, seed)
    fsa, rlts = traces["FSA+ddm"], traces["RLTS+ddm+KB"]
    figure = _figure_counter(len(_report_figure_names(td_loss is not None)))
    # the figures in the report's order (the progress lines count them)
    scene = _scene_section(figure, fsa)
    side_by_side = _side_by_side_section(figure, fsa, rlts, seed)
    losses = _loss_section(figure, args, lstm, td_loss, seed)
    snapshots = _snapshots_section(figure, traces["experiment"], seed)
    report = Report(
        title="hmrcs-marl: reproduction of Huang et al. (FITEE 2022)",
        intro=[f"hmrcs reproduce --seeds {args.seeds}: Table 2 on paper_sim with the paper's "
               "columns beside ours, then the paper's figures drawn from this run's traces. "
               "RLTS is the shipped checkpoint; +KB is the DDM human wrapped by the knowledge "
               "base, every seed from an empty file; 2nd is the same seed again on that file. "
               f"The traces are in {out / 'traces'} (hmrcs plot draws them again)."],
        sections=[*_table_sections(args, results, rlts), scene, side_by_side, losses,
                  snapshots])
    return write_report(report, out, force=args.force)


def _run_experiment(args: argparse.Namespace, out: Path, seed: int) -> Any:
    """Fig. 16's episode: paper_experiment, RLTS + DDM + KB from an empty knowledge base, its
    trace recorded into ``OUT/traces`` and loaded back."""
    # lazy: torch is the [rl] extra
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent

    _progress(f"paper_experiment RLTS + ddm + KB, seed {seed} (Fig. 16)")
    experiment = out / "traces" / f"{_EXPERIMENT}_seed{seed}.npz"
    with tempfile.TemporaryDirectory(prefix="hmrcs_reproduce_kb_") as tmp:
        model = KnowledgeBaseAgent(make_human("ddm"), store=Path(tmp) / "kb.sqlite")
        run_episode("paper_experiment", "rlts", model, seed, record_trace=experiment,
                    force=args.force)
        model.close()
    return load_trace(experiment)


def _figure_counter(total: int) -> Any:
    """A maker of the report's figures, ``figure(name, caption, fig)``, that reports each
    on stderr as ``figure N/total``."""
    done = 0

    def figure(name: str, caption: str, fig: Any) -> ReportFigure:
        nonlocal done
        done += 1
        _progress(f"figure {done}/{total}: {name}")
        return ReportFigure(name, caption, figure_bytes(fig))

    return figure


def _figure_specs() -> dict[str, Any]:
    """The paper's figures (:data:`~hmrcs_marl.eval.figures.paper.FIGURES`) by key."""
    return {s.key: s for s in plots.FIGURES}


def _table_sections(args: argparse.Namespace, results: dict[str, dict[str, Any]],
                    rlts: Any) -> list[Section]:
    """The report's tables: Table 2 beside the paper's, the per-seed spread of our cells,
    and where and why our numbers differ from the paper's."""
    cols = [c for c in TABLE2_COLUMNS if not c.startswith("paper")]
    return [
        Section("Table 2", [f"Mean over seeds {args.seeds}; a dash: not in the paper."],
                tables=[Table(("metric", *TABLE2_COLUMNS),
                              tuple((label.strip(), *cells)
                                    for label, cells in table2(results)))]),
        Section("Per-seed spread of our cells",
                ["mean ± standard deviation [min–max] over the seeds; 'every seed': each "
                 "seed gives that value."],
                tables=[Table(("metric", *cols),
                              tuple((label, *cells) for label, cells
                                    in spread_table(results)))]),
        Section("Where and why our numbers differ from the paper's",
                bullets=differences(results, rlts)),
    ]


def _scene_section(figure: Any, fsa: Any) -> Section:
    """Fig. 2: the potential field of paper_sim's obstacles."""
    spec = _figure_specs()["potential_field"]
    return Section("The scene (Fig. 2)", figures=[figure(
        spec.stem, "Fig. 2: the potential field (eq 10) of paper_sim's obstacles.",
        plots.potential_field(fsa))])


def _side_by_side_section(figure: Any, fsa: Any, rlts: Any, seed: int) -> Section:
    """Figs. 3-10: FSA + DDM (left) beside RLTS + DDM + KB (right) on the first seed."""
    by_key = _figure_specs()
    side = f"FSA + DDM (left) and RLTS + DDM + KB (right), paper_sim, seed {seed}"
    paired = [figure(by_key[k].stem, f"{by_key[k].numbers}: {by_key[k].what}; {side}.",
                     by_key[k].draw(fsa, rlts)) for k in _SIDE_BY_SIDE]
    return Section(f"FSA + DDM beside RLTS + DDM + KB, seed {seed} (Figs. 3-10)",
                   ["The paper draws the FSA in Figs. 3, 5, 7, 8 and the RLTS with memory in "
                    "Figs. 4, 6, 9, 10; here each figure holds both, FSA on the left."],
                   figures=paired)


def _loss_section(figure: Any, args: argparse.Namespace, lstm: dict[str, dict],
                  td_loss: np.ndarray | None, seed: int) -> Section:
    """The loss curves: Fig. 11 (each knowledge base's LSTM) and, from ``--td-loss``,
    Fig. 12 (the TD loss)."""
    by_key = _figure_specs()
    losses = []
    for label, runs in lstm.items():
        if runs:
            losses.append(figure(
                f"{by_key['lstm_loss'].stem}_{label.lower()}",
                f"Fig. 11: the LSTM training loss of paper_sim {label} + DDM + KB, seed {seed} "
                "(one curve per training).",
                lstm_loss_figure(runs, f"paper_sim, {label} + ddm + KB, seed {seed}")))
    if td_loss is not None:
        run = td_loss_title(args.td_loss)
        losses.append(figure(by_key["td_loss"].stem,
                             f"Fig. 12: the TD loss of the training run {run} "
                             f"({args.td_loss}).", td_loss_figure(td_loss, run)))
    return Section("Loss curves (Figs. 11, 12)",
                   [f"Fig. 12, {td_loss_title(args.td_loss)}: {td_loss_summary(td_loss)}"]
                   if td_loss is not None else [
                       "Fig. 12 (the RLTS's TD loss) is not drawn: the shipped checkpoint holds "
                       "no loss history. hmrcs train --out runs/NAME writes "
                       "runs/NAME/td_loss.csv; hmrcs reproduce --td-loss runs/NAME/td_loss.csv "
                       "adds its figure here."],
                   figures=losses)


def _snapshots_section(figure: Any, experiment: Any, seed: int) -> Section:
    """Fig. 16: paper_experiment's snapshots at the paper's times (RLTS + DDM + KB)."""
    snaps = [figure(_figure_specs()["snapshots"].stem,
                    f"Fig. 16: paper_experiment, RLTS + DDM + KB, seed {seed}, at "
                    f"{', '.join(f'{t:g}' for t in PAPER_SNAPSHOTS)} s.",
                    plots.snapshots(experiment, PAPER_SNAPSHOTS))]
    return Section("paper_experiment snapshots (Fig. 16)", figures=snaps)
