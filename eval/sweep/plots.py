"""A finished sweep's plots (``hmrcs sweep report --plots``): :func:`write_plots` draws the
PNGs that :func:`plot_names` lists, from the report object of
:func:`~hmrcs_marl.eval.sweep.statistics.build_report`: the interventions per cell, every
metric against each numeric swept key, and rliable's performance profiles.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.eval.sweep.report import cell_label
from hmrcs_marl.eval.sweep.spec import section_types
from hmrcs_marl.eval.sweep.statistics import PROFILE_METRIC, algorithm_name
from hmrcs_marl.fileio import check_output
from hmrcs_marl.metrics import METRIC_KEYS, METRICS
from hmrcs_marl.style import save_figure, series_colour

__all__ = ["plot_names", "write_plots"]

#: Each metric's unit (``""``: none).
_UNITS = {m.name: m.unit for m in METRICS}


def _field_unit(key: str) -> str:
    """The unit in a scenario field's description (``"safe distance … (m)"`` → ``m``)."""
    section, name = key.split(".", 1)
    cls = section_types().get(section)
    for f in dataclasses.fields(cls) if cls else ():
        if f.name == name:
            found = re.search(r"\(([^()]*?)\)", f.metadata.get("doc", ""))
            if found and re.fullmatch(r"[A-Za-z/0-9²·]+", found.group(1)):
                return found.group(1)
    return ""


def _axis_label(metric: str) -> str:
    unit = _UNITS[metric]
    return f"{metric} ({unit})" if unit else f"{metric} (count)" if metric in (
        "switches", "interventions", "reloads", "failed_reloads", "collisions") else metric


def plot_names(rep: dict[str, Any]) -> list[str]:
    """The PNGs :func:`write_plots` draws for this report."""
    if not rep["cells"]:
        return []
    dims = rep.get("dimensions", {"grid": [], "zip": []})
    names = ["interventions_per_cell.png"]
    for key in [*dims["grid"], *(g[0] for g in dims["zip"])]:
        values = {c["params"][key] for c in rep["cells"]}
        if len(values) >= 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                    for v in values):
            names.append(f"metrics_vs_{key.replace('.', '_')}.png")
    names += [f"profile_{axis}.png" for axis, entry in rep.get("rliable", {}).items()
              if "profile" in entry.get(PROFILE_METRIC, {})]
    return names


def write_plots(rep: dict[str, Any], folder: str | Path, force: bool = False) -> list[Path]:
    """PNGs in ``folder`` (see docs/sweeps.md): ``interventions_per_cell.png``, for each
    numeric swept key ``metrics_vs_<key>.png``, for each rliable axis ``profile_<axis>.png``.
    Returns the files written. Every target is
    checked before the first is drawn: an existing one is replaced only with ``force``.

    Raises:
        OutputError: a target exists (without ``force``) or cannot be written.
    """
    # lazy: matplotlib stays off the hmrcs start-up, and Agg is chosen only when plotting
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name in plot_names(rep):
        check_output(folder / name, force=force, what="plot")
    written: list[Path] = []
    if not rep["cells"]:
        return written
    for name, fig in _figures(rep):  # each drawn, saved and closed before the next
        save_figure(fig, folder / name, tight=True, checked=True)
        plt.close(fig)
        written.append(folder / name)
    return written


def _figures(rep: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """``(file name, figure)`` of every plot of :func:`plot_names`, in its order, each drawn
    when the previous one has been taken."""
    cells = rep["cells"]
    eps = sorted({c["episodes"] for c in cells})
    ep_text = f"{eps[0]} episodes per cell" if len(eps) == 1 else (
        f"{eps[0]}-{eps[-1]} episodes per cell")
    names = plot_names(rep)
    yield "interventions_per_cell.png", _interventions_per_cell(rep, ep_text)
    dims = rep.get("dimensions", {"grid": [], "zip": []})
    partners = {key: [] for key in dims["grid"]}
    partners.update({g[0]: g[1:] for g in dims["zip"]})
    for key, along in partners.items():
        name = f"metrics_vs_{key.replace('.', '_')}.png"
        if name in names:
            yield name, _metrics_vs(rep, key, along, ep_text)
    for axis, entry in rep.get("rliable", {}).items():
        if "profile" in entry.get(PROFILE_METRIC, {}):
            yield f"profile_{axis}.png", _performance_profile(rep, axis, entry[PROFILE_METRIC])


def _interventions_per_cell(rep: dict[str, Any], ep_text: str) -> Any:
    """Plot 1: the interventions per cell, mean and 95% bootstrap CI, coloured by human
    model (by supervisor if only one human)."""
    import matplotlib.pyplot as plt  # lazy: write_plots chose Agg

    cells = rep["cells"]
    axis = "human" if len({algorithm_name(c["params"], "human") for c in cells}) > 1 else (
        "supervisor")
    humans = list(dict.fromkeys(algorithm_name(c["params"], axis) for c in cells))
    colors = {h: series_colour(i) for i, h in enumerate(humans)}
    fig, ax = plt.subplots(figsize=(9, 1.2 + 0.32 * len(cells)))
    y = np.arange(len(cells))[::-1]
    for yi, c in zip(y, cells):
        s = c["metrics"]["interventions"]
        err = None
        if s["ci95"] is not None:
            err = [[s["mean"] - s["ci95"][0]], [s["ci95"][1] - s["mean"]]]
        ax.barh(yi, s["mean"], xerr=err, capsize=3,
                color=colors[algorithm_name(c["params"], axis)])
        top = s["mean"] if s["ci95"] is None else s["ci95"][1]
        ax.text(top, yi, f" {s['mean']:.2f}", va="center", fontsize=7)
    ax.set_yticks(y, [cell_label(c["params"]) for c in cells], fontsize=8)
    ax.set_xlabel("human interventions (HT) per episode, all robots (count)")
    ax.set_title(f"sweep {rep['sweep']}: interventions per cell, mean and 95% bootstrap CI\n"
                 f"({ep_text})", fontsize=10)
    ax.legend(handles=[plt.Rectangle((0, 0), 1, 1, color=colors[h]) for h in humans],
              labels=humans, title="human model" if axis == "human" else "supervisor",
              fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_xlim(0, 1.12 * max([1.0, *(c["metrics"]["interventions"]["ci95"][1]
                                      if c["metrics"]["interventions"]["ci95"] else
                                      c["metrics"]["interventions"]["mean"] or 0.0
                                      for c in cells)]))
    ax.grid(axis="x", alpha=0.3)
    return fig


def _metrics_vs(rep: dict[str, Any], key: str, along: list[str], ep_text: str) -> Any:
    """Plot 2: every metric against the numeric swept ``key`` (with the zip keys ``along``
    moving with it), one line per other condition."""
    import matplotlib.pyplot as plt  # lazy: write_plots chose Agg

    lines: dict[str, list[dict[str, Any]]] = {}
    for c in rep["cells"]:
        lines.setdefault(cell_label(c["params"], skip=(key, *along)), []).append(c)
    ncol = 4
    nrow = math.ceil(len(METRIC_KEYS) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.1 * nrow), squeeze=False)
    unit = _field_unit(key)
    for ax, metric in zip(axes.flat, METRIC_KEYS):
        for i, (name, group) in enumerate(lines.items()):
            _metric_line(ax, sorted(group, key=lambda c: c["params"][key]), key, metric,
                         name, series_colour(i))
        ax.set_title(metric, fontsize=9)
        ax.set_ylabel(_axis_label(metric), fontsize=8)
        with_ = f"\n(with {', '.join(along)})" if along else ""
        ax.set_xlabel((f"{key} ({unit})" if unit else key) + with_, fontsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(METRIC_KEYS):]:
        ax.axis("off")
    handles, names = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(3, len(names)), fontsize=9,
               title="condition (line: mean; band: 95% bootstrap CI)")
    moved = f", {', '.join(along)} moving with it" if along else ""
    fig.suptitle(f"sweep {rep['sweep']}: per-episode totals against {key}{moved} "
                 f"({ep_text})", fontsize=12)
    fig.tight_layout(rect=(0, 0.04 + 0.025 * math.ceil(len(names) / 3), 1, 0.97))
    return fig


def _metric_line(ax: Any, group: list[dict[str, Any]], key: str, metric: str, name: str,
                 color: Any) -> None:
    """One condition's line in a panel of plot 2: the metric's mean against ``key``, with
    its 95% bootstrap CI as a band."""
    xs = [c["params"][key] for c in group]
    st = [c["metrics"][metric] for c in group]
    ms = [np.nan if s["mean"] is None else s["mean"] for s in st]
    lo = [np.nan if s["ci95"] is None else s["ci95"][0] for s in st]
    hi = [np.nan if s["ci95"] is None else s["ci95"][1] for s in st]
    ax.plot(xs, ms, marker="o", color=color, label=name)
    ax.fill_between(xs, lo, hi, color=color, alpha=0.2)


def _performance_profile(rep: dict[str, Any], axis: str, r: dict[str, Any]) -> Any:
    """Plot 3: rliable's performance profile along ``axis``, the fraction of episodes above
    each threshold τ (``r``: the axis's statistics of :data:`PROFILE_METRIC`)."""
    import matplotlib.pyplot as plt  # lazy: write_plots chose Agg
    from rliable import plot_utils  # lazy: rliable is the [sweep] extra

    prof = r["profile"]
    algs = list(r["iqm"])
    fig, ax = plt.subplots(figsize=(7, 4.2))
    plot_utils.plot_performance_profiles(
        {a: np.array(prof[a]["value"]) for a in algs}, np.array(prof["tau"]),
        performance_profile_cis={a: np.array(prof[a]["ci95"]) for a in algs}, ax=ax,
        colors={a: series_colour(i) for i, a in enumerate(algs)},
        xlabel=r"threshold $\tau$: " + f"{PROFILE_METRIC} per episode (count)",
        ylabel=r"fraction of episodes with more than $\tau$", labelsize="small",
        ticklabelsize="small")
    ax.legend(handles=[plt.Line2D([], [], color=series_colour(i)) for i in
                       range(len(algs))], labels=algs, title=axis, fontsize=8)
    ax.set_title(f"sweep {rep['sweep']}: performance profile of {PROFILE_METRIC} by "
                 f"{axis}\n({len(r['tasks'])} task(s) x {r['seeds']} seeds; band: 95% "
                 "stratified bootstrap CI; lower is better)", fontsize=9)
    return fig
