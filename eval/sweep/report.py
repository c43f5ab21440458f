"""A finished sweep's report as text: :func:`format_report` (``hmrcs sweep report``).

One row per cell with every metric's mean ± the larger half of its 95 % interval, the
robots' interventions, the paired comparisons and rliable's IQMs, from the report object of
:func:`~hmrcs_marl.eval.sweep.statistics.build_report` (where the numbers and their
statistics are described). Its plots: :mod:`~hmrcs_marl.eval.sweep.plots`; its rows as files:
:mod:`~hmrcs_marl.eval.sweep.export`.
"""

from __future__ import annotations

from typing import Any

from hmrcs_marl.metrics import METRIC_KEYS

__all__ = ["format_report", "cell_label"]


def cell_label(params: dict[str, Any], skip: tuple[str, ...] = ()) -> str:
    """A cell's parameters in a few words: ``paper_sim | fsa | ddm+kb pass 2 | d_safe=1.8``
    (a knowledge-base cell always names its pass)."""
    parts = []
    for k, v in params.items():
        if k in skip or k in ("kb_pass", "kb_chains"):
            continue
        if k == "human" and "kb_pass" in params:
            v = f"{v} pass {params['kb_pass']}"
        parts.append(str(v) if "." not in k else f"{k.split('.', 1)[1]}={v}")
    return " | ".join(parts)


def _fmt(stat: dict[str, Any]) -> str:
    m, ci = stat["mean"], stat["ci95"]
    if m is None:
        return "-"
    if ci is None:
        return f"{m:.2f}"
    return f"{m:.2f} ±{max(ci[1] - m, m - ci[0]):.2f}"


def format_report(rep: dict[str, Any]) -> str:
    """The report as text: one row per cell with every metric's mean ± the larger half of
    its 95 % interval, the robots' interventions, the paired comparisons, rliable's IQMs."""
    head = (f"sweep {rep['sweep']}: {rep['tasks_done']}/{rep['tasks_total']} tasks done, "
            f"{rep['tasks_failed']} failed; per-episode totals, mean ±95% bootstrap CI")
    labels = [cell_label(c["params"]) for c in rep["cells"]]
    lw = max([len("cell"), *map(len, labels)])
    widths = [max(len(k), 12) for k in METRIC_KEYS]
    lines = [head, f"{'cell':<{lw}} {'eps':>4} " + " ".join(
        f"{k:>{w}}" for k, w in zip(METRIC_KEYS, widths))]
    for label, c in zip(labels, rep["cells"]):
        lines.append(f"{label:<{lw}} {c['episodes']:>4} " + " ".join(
            f"{_fmt(c['metrics'][k]):>{w}}" for k, w in zip(METRIC_KEYS, widths)))
    lines += ["", "interventions per robot (mean ±95% CI):"]
    for label, c in zip(labels, rep["cells"]):
        lines.append(f"  {label:<{lw}} " + "  ".join(
            f"{r}: {_fmt(s['interventions'])}" for r, s in c["robots"].items()))
    if rep["comparisons"]:
        lines += ["", "paired comparisons (b - a over shared seeds, mean ±95% CI):"]
        for cmp in rep["comparisons"]:
            varied = cmp["differs"].split("+")
            other = cell_label(cmp["b"], skip=tuple(k for k in cmp["b"] if k not in varied))
            if cmp["differs"] == "kb_pass":
                other = f"pass {cmp['b']['kb_pass']}"
            lines.append(f"  {cell_label(cmp['a'])}  ->  {cmp['differs']} = {other}"
                         f" ({cmp['episodes']} seeds): interventions "
                         f"{_fmt(cmp['metrics']['interventions'])}, waiting_s "
                         f"{_fmt(cmp['metrics']['waiting_s'])}")
    for axis, entry in rep["rliable"].items():
        for metric, r in entry.items():
            lines += ["", f"rliable, {axis}s over {len(r['tasks'])} task(s) x {r['seeds']} "
                          f"seeds: IQM of {metric} [95% stratified bootstrap CI]"]
            for a, v in r["iqm"].items():
                lines.append(f"  {a:<16} {v['value']:.2f} [{v['ci95'][0]:.2f}, "
                             f"{v['ci95'][1]:.2f}]")
            for k, v in r["probability_fewer"].items():
                lines.append(f"  P({k}) = {v['value']:.2f} [{v['ci95'][0]:.2f}, "
                             f"{v['ci95'][1]:.2f}]")
    for f in rep["failures"]:
        lines.append(f"failed: {cell_label(f['params'])} seeds {f['seeds']}: {f['error']}")
    return "\n".join(lines)
