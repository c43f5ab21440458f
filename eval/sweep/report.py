"""A sweep's statistics, plots and exports (``hmrcs sweep report|export``).

What is reported
----------------
The report covers the cells of the sweep's last run (the ``planned`` tasks of its results
store, :mod:`.sweep_store`); a knowledge-base cell with ``kb_passes = 2`` is two report cells,
``kb_pass = 1`` and ``2``. For each cell and each metric of
:data:`hmrcs_marl.metrics.METRICS` — the per-episode total (``total`` of ``hmrcs eval
--json``), and the same per robot — the mean over the cell's episodes and its 95 % bootstrap
confidence interval: :func:`scipy.stats.bootstrap`, BCa, :data:`N_RESAMPLES` resamples. A
metric with no value in some episode (``time_to_target`` when a robot never arrives) is
summarised over the episodes that have one (``n``); with fewer than 2 values the interval is
``None``; a metric with the same value in every episode has the interval ``[m, m]`` (BCa is
undefined there, and no resample can differ).

Paired comparisons: two cells that share seeds and differ in one parameter — any two human
models, any two supervisors, two passes of one knowledge-base cell (a cell without a
knowledge base counts as pass 1, so ``ddm`` pairs with ``ddm+kb`` pass 1), or neighbouring
values of a grid key — are compared seed by seed: the mean of the differences ``b − a`` and
its BCa interval.

Across conditions (the RL community's protocol, ``rliable``): for the supervisors, and for the
human models, when a sweep has two or more, each one's episodes form a ``seeds × tasks`` score
matrix (a task: one combination of the other parameters); the report gives the interquartile
mean (IQM) of :data:`RLIABLE_METRICS` with its stratified-bootstrap interval
(:data:`RLIABLE_REPS` resamples, percentile), and the probability that one needs fewer than
another (rliable's probability of improvement on the negated metric: ties count one half).
The point values are ``rliable.metrics``' own functions. The stratified bootstrap (each task's
runs resampled on their own) is :func:`scipy.stats.bootstrap` with one sample per task: rliable
1.2's ``rliable.library`` needs ``arch``, whose 7.x releases do not import with pandas 3 and
whose 8.x refuses rliable's ``random_state``; the vectorized statistics are tested equal to
rliable's on the same data. The performance profile of :data:`PROFILE_METRIC` (the fraction
of all episodes above each threshold, rliable's score distribution) has a stratified-bootstrap
interval at each threshold and is drawn with ``rliable.plot_utils``.

Seeds: every generator comes from one root, ``np.random.SeedSequence(REPORT_SEED)``, with a
spawn key made of the cell's id (and the comparison's, the metric's index): a cell's interval
does not change when cells are added. The same store gives the same report, bit for bit.

Exports
-------
``--csv`` / ``--parquet``: one row per (cell, seed, kb_pass, robot) with ``robot = "total"``
rows for the per-episode totals; the columns are ``cell_id``, the cell's parameters (one
column each), ``kb_pass``, ``seed``, ``robot``, every metric, ``task_id``, ``version``,
``scenario_hash``. ``--marl-eval``: the JSON that ``id-marl-eval`` reads
(``marl_eval.utils.data_processing_utils.data_process_pipeline``)::

    {"hmrcs": {TASK: {ALGORITHM: {"seed_S": {"step_0": {"step_count": STEPS, METRIC: [v]},
                                             "absolute_metrics": {METRIC: [v]}}}}}}

with TASK the scenario and grid values (``paper_sim;safety.d_safe=1.8``), ALGORITHM
``supervisor/human`` (``/pass2`` for a second knowledge-base pass), and only the metrics that
have a value in every episode (marl-eval averages lists of numbers).
"""

from __future__ import annotations

import io
import json
import math
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.metrics import METRIC_KEYS, METRICS

__all__ = ["REPORT_SEED", "N_RESAMPLES", "RLIABLE_REPS", "RLIABLE_METRICS", "bootstrap_mean",
           "load_results", "build_report", "format_report", "plot_names", "write_plots",
           "export_rows", "export_csv", "export_parquet", "export_marl_eval", "marl_eval_data"]

#: The root of every resampling generator of a report.
REPORT_SEED = 20_251_215
#: Resamples of each per-cell and paired interval (scipy.stats.bootstrap, BCa).
N_RESAMPLES = 9999
#: Resamples of each rliable stratified-bootstrap interval.
RLIABLE_REPS = 2000
#: The metrics compared across conditions with rliable (lower is better for both).
RLIABLE_METRICS = ("interventions", "waiting_s")
#: The metric whose performance profile is drawn.
PROFILE_METRIC = "interventions"
CONFIDENCE = 0.95

_UNITS = {m.name: m.unit for m in METRICS}


def _require_sweep(what: str) -> None:
    from hmrcs_marl.extras import require_extra

    require_extra(what, "sweep", ("scipy",))


# --------------------------------------------------------------------------- statistics


def _generator(*key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(REPORT_SEED, spawn_key=key))


def _key(text: str) -> int:
    """A stable integer for a spawn key (a cell id is 16 hex digits)."""
    return int(text[:15], 16) if re.fullmatch(r"[0-9a-f]+", text[:15]) else sum(
        (i + 1) * ord(c) for i, c in enumerate(text))


def bootstrap_mean(values: np.ndarray, rng: np.random.Generator,
                   n_resamples: int = N_RESAMPLES) -> list[dict[str, Any]]:
    """Mean and 95 % BCa interval of each column of ``values [episodes, k]`` (NaN: no value);
    returns ``[{"mean", "ci95", "n"}]`` per column. See the module for the edge cases."""
    from scipy.stats import bootstrap

    values = np.asarray(values, dtype=float)
    out: list[dict[str, Any]] = [{} for _ in range(values.shape[1])]
    full = [j for j in range(values.shape[1]) if not np.isnan(values[:, j]).any()]
    groups = [(full, values[:, full])] if full else []
    groups += [([j], values[~np.isnan(values[:, j]), j][:, None])
               for j in range(values.shape[1]) if j not in full]
    for cols, x in groups:
        n = x.shape[0]
        means = x.mean(axis=0) if n else np.full(len(cols), np.nan)
        lo = hi = np.full(len(cols), np.nan)
        varying = n >= 2 and bool((x.max(axis=0) > x.min(axis=0)).any())
        if varying:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # degenerate columns: set below
                ci = bootstrap((x,), np.mean, axis=0, n_resamples=n_resamples,
                               confidence_level=CONFIDENCE, method="BCa", rng=rng,
                               vectorized=True).confidence_interval
            lo, hi = np.atleast_1d(ci.low), np.atleast_1d(ci.high)
        for i, j in enumerate(cols):
            m = float(means[i]) if n else None
            if n < 2:
                interval = None
            elif x[:, i].max() == x[:, i].min():
                interval = [m, m]
            else:
                interval = [float(lo[i]), float(hi[i])]
            out[j] = {"mean": m, "ci95": interval, "n": n}
    return out


# --------------------------------------------------------------------------- the store's data


def load_results(out: str | Path) -> dict[str, Any]:
    """The store's data for the report: ``{"sweep", "spec", "tasks_total", "tasks_done",
    "tasks_failed", "failures", "cells": [{"cell_id", "params", "seeds", "episodes":
    [{seed, total}], "robots": {robot: [{seed, metrics}]}}]}`` (report cells, in spec order)."""
    from hmrcs_marl.eval.sweep.run import KB_SUFFIX
    from hmrcs_marl.eval.sweep.store import SweepStore

    with SweepStore(Path(out) / "results.sqlite", readonly=True) as store:
        planned = store.planned()
        tasks = {t["task_id"]: t for t in store.tasks()}
        cells = store.cells()
        episodes = store.rows("episodes")
        robots = store.rows("robot_metrics")
        spec = store.spec()
        name = store.meta("sweep")
    done = [tasks[t] for t in planned if t in tasks and tasks[t]["status"] == "done"]
    failed = [tasks[t] for t in planned if t in tasks and tasks[t]["status"] == "failed"]
    live = {t["task_id"] for t in done}
    order = list(dict.fromkeys(tasks[t]["cell_id"] for t in planned if t in tasks))
    order += [c for c in dict.fromkeys(t["cell_id"] for t in done) if c not in order]
    groups: dict[tuple[str, int], dict[str, Any]] = {}
    for row in episodes:
        if row["task_id"] in live:
            g = groups.setdefault((row["cell_id"], row["kb_pass"]), {"episodes": [],
                                                                      "robots": {}})
            g["episodes"].append({"seed": row["seed"], "total": {k: row[k] for k in
                                                                 METRIC_KEYS}})
    for row in robots:
        if row["task_id"] in live:
            g = groups[(row["cell_id"], row["kb_pass"])]
            g["robots"].setdefault(row["robot"], []).append(
                {"seed": row["seed"], "metrics": {k: row[k] for k in METRIC_KEYS}})
    report_cells = []
    for cid in order:
        for k in sorted(p for c, p in groups if c == cid):
            params = dict(cells[cid])
            if params["human"].endswith(KB_SUFFIX):
                params["kb_pass"] = k
            g = groups[(cid, k)]
            report_cells.append({"cell_id": cid, "params": params,
                                 "seeds": [e["seed"] for e in g["episodes"]], **g})
    return {"sweep": name, "spec": spec, "tasks_total": len(planned), "tasks_done": len(done),
            "tasks_failed": len(failed),
            "failures": [{"params": cells[t["cell_id"]], "seeds": json.loads(t["seeds"]),
                          "error": t["error"]} for t in failed],
            "cells": report_cells}


def _matrix(rows: list[dict[str, Any]]) -> np.ndarray:
    return np.array([[np.nan if r[k] is None else r[k] for k in METRIC_KEYS] for r in rows],
                    dtype=float).reshape(len(rows), len(METRIC_KEYS))


def _stats(rows: list[dict[str, Any]], rng: np.random.Generator) -> dict[str, Any]:
    return dict(zip(METRIC_KEYS, bootstrap_mean(_matrix(rows), rng)))


# --------------------------------------------------------------------------- the report


def build_report(out: str | Path) -> dict[str, Any]:
    """The ``hmrcs sweep report --json`` object (see the module and docs/sweeps.md)."""
    _require_sweep("hmrcs sweep report")
    data = load_results(out)
    cells = []
    for c in data["cells"]:
        cid = _key(c["cell_id"]) + c["params"].get("kb_pass", 1)
        robots = {name: _stats([r["metrics"] for r in rows], _generator(cid, 1 + i))
                  for i, (name, rows) in enumerate(sorted(c["robots"].items()))}
        cells.append({"params": c["params"], "episodes": len(c["episodes"]),
                      "metrics": _stats([e["total"] for e in c["episodes"]],
                                        _generator(cid, 0)),
                      "robots": robots})
    return {"sweep": data["sweep"], "tasks_total": data["tasks_total"],
            "tasks_done": data["tasks_done"], "tasks_failed": data["tasks_failed"],
            "failures": data["failures"], "cells": cells,
            "comparisons": _comparisons(data), "rliable": _rliable(data),
            "dimensions": {"grid": list(data["spec"].get("grid", {})),
                           "zip": [list(g) for g in data["spec"].get("zip", [])]},
            "statistics": {"interval": "95% BCa bootstrap (scipy.stats.bootstrap)",
                           "resamples": N_RESAMPLES, "root_seed": REPORT_SEED,
                           "rliable_reps": RLIABLE_REPS}}


def _comparable(params: dict[str, Any]) -> dict[str, Any]:
    return {"kb_pass": 1, **{k: v for k, v in params.items() if k != "kb_chains"}}


def _adjacent(spec: dict[str, Any], key: str, a: Any, b: Any) -> bool:
    """Whether two values of ``key`` are compared: any two human models, supervisors or
    passes; grid values only next to each other in the spec."""
    if key in ("human", "supervisor", "kb_pass"):
        return True
    values = spec.get("grid", {}).get(key) or next(
        (g[key] for g in spec.get("zip", []) if key in g), None)
    if key == "scenario" or values is None:
        return False
    return abs(values.index(a) - values.index(b)) == 1


def _comparisons(data: dict[str, Any]) -> list[dict[str, Any]]:
    """Paired comparisons (see the module): ``[{"a", "b", "differs", "episodes",
    "metrics": {m: {"mean", "ci95", "n"}}}]``, the difference is ``b − a``."""
    out = []
    cells = data["cells"]
    for i, a in enumerate(cells):
        pa = _comparable(a["params"])
        for b in cells[i + 1:]:
            pb = _comparable(b["params"])
            if set(pa) != set(pb):
                continue
            diff = [k for k in pa if pa[k] != pb[k]]
            group = next((g for g in data["spec"].get("zip", []) if set(diff) <= set(g)),
                         None)
            if group is not None and diff:  # a zip group's keys vary together: one step
                diff = [k for k in group if k in diff][:1]
                label = "+".join(group)
            else:
                label = diff[0] if len(diff) == 1 else ""
            if len(diff) != 1 or not _adjacent(data["spec"], diff[0], pa[diff[0]],
                                               pb[diff[0]]):
                continue
            ea = {e["seed"]: e["total"] for e in a["episodes"]}
            eb = {e["seed"]: e["total"] for e in b["episodes"]}
            seeds = sorted(set(ea) & set(eb))
            if len(seeds) < 1:
                continue
            d = _matrix([eb[s] for s in seeds]) - _matrix([ea[s] for s in seeds])
            rng = _generator(_key(a["cell_id"]) + pa["kb_pass"],
                             _key(b["cell_id"]) + pb["kb_pass"], 2)
            out.append({"a": a["params"], "b": b["params"], "differs": label,
                        "episodes": len(seeds),
                        "metrics": dict(zip(METRIC_KEYS, bootstrap_mean(d, rng)))})
    return out


def _algorithm(params: dict[str, Any], axis: str) -> str:
    name = str(params[axis])
    if axis == "human" and "kb_pass" in params:
        name += f" pass {params['kb_pass']}"
    return name


def _score_matrices(data: dict[str, Any], axis: str, metric: str
                    ) -> tuple[dict[str, np.ndarray], list[str], list[int]]:
    """``{algorithm: [seeds, tasks]}`` of ``metric`` over the tasks every algorithm has, on
    the seeds they all share (NaN-free), with the task labels and the seeds."""
    by: dict[str, dict[str, dict[int, Any]]] = {}
    for c in data["cells"]:
        p = c["params"]
        alg = _algorithm(p, axis)
        rest = {k: v for k, v in p.items() if k != axis and not (axis == "human"
                                                                 and k == "kb_pass")}
        task = ";".join(f"{k}={v}" for k, v in rest.items())
        by.setdefault(alg, {})[task] = {e["seed"]: e["total"][metric] for e in c["episodes"]}
    algs = list(by)
    tasks = [t for t in by[algs[0]] if all(t in by[a] for a in algs)]
    seeds = sorted(set.intersection(*[set(s for s, v in by[a][t].items() if v is not None)
                                      for a in algs for t in tasks])) if tasks else []
    mats = {a: np.array([[by[a][t][s] for t in tasks] for s in seeds], dtype=float)
            for a in algs}
    return mats, tasks, seeds


def _iqm(*tasks: np.ndarray, axis: int = -1) -> np.ndarray:
    """rliable's ``aggregate_iqm`` (the 25 % trimmed mean of every run of every task),
    vectorized over scipy's resample axis."""
    from scipy.stats import trim_mean

    return trim_mean(np.concatenate(tasks, axis=axis), 0.25, axis=axis)


def _poi(n_tasks: int) -> Any:
    """rliable's ``probability_of_improvement`` (mean over tasks of P(X > Y), ties one half:
    Mann-Whitney's U / (n·m)), vectorized over scipy's resample axis; the first ``n_tasks``
    arguments are X's tasks, the rest Y's."""
    def statistic(*cols: np.ndarray, axis: int = -1) -> np.ndarray:
        per_task = []
        for x, y in zip(cols[:n_tasks], cols[n_tasks:]):
            gt = (x[..., :, None] > y[..., None, :]).mean(axis=(-1, -2))
            eq = (x[..., :, None] == y[..., None, :]).mean(axis=(-1, -2))
            per_task.append(gt + 0.5 * eq)
        return np.mean(per_task, axis=0)

    return statistic


def _stratified(columns: list[np.ndarray], statistic: Any, rng: np.random.Generator
                ) -> list[float]:
    """rliable's stratified bootstrap: each task's runs resampled on their own (one scipy
    sample per task), percentile interval as rliable's default."""
    from scipy.stats import bootstrap

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ci = bootstrap(columns, statistic, n_resamples=RLIABLE_REPS, method="percentile",
                       confidence_level=CONFIDENCE, vectorized=True, rng=rng
                       ).confidence_interval
    return [float(ci.low), float(ci.high)]


def _profile(mats: dict[str, np.ndarray], n_tasks: int, key: tuple[int, ...]
             ) -> dict[str, Any]:
    """rliable's performance profile (score distribution): for each threshold τ, the fraction
    of all episodes (runs × tasks) above τ, with its stratified-bootstrap interval."""
    top = max(float(m.max()) for m in mats.values())
    taus = np.linspace(0.0, max(top, 1.0), 41)
    out: dict[str, Any] = {"tau": taus.tolist()}
    for k, (a, m) in enumerate(mats.items()):
        cols = [m[:, t] for t in range(n_tasks)]
        values, lo, hi = [], [], []
        for i, tau in enumerate(taus):
            def above(*c: np.ndarray, axis: int = -1, tau: float = tau) -> np.ndarray:
                return (np.concatenate(c, axis=axis) > tau).mean(axis=axis)

            values.append(float((m > tau).mean()))
            ci = _stratified(cols, above, _generator(*key, k, i))
            lo.append(ci[0])
            hi.append(ci[1])
        out[a] = {"value": values, "ci95": [lo, hi]}
    return out


def _rliable(data: dict[str, Any]) -> dict[str, Any]:
    """IQM and probability of improvement per axis with >= 2 values (see the module)."""
    from hmrcs_marl.extras import require_extra

    out: dict[str, Any] = {}
    axes = [ax for ax in ("supervisor", "human")
            if len({_algorithm(c["params"], ax) for c in data["cells"]}) >= 2]
    if not axes:
        return out
    require_extra("hmrcs sweep report (rliable)", "sweep", ("rliable",))
    from rliable import metrics as rm

    for ai, axis in enumerate(axes):
        entry: dict[str, Any] = {}
        for mi, metric in enumerate(RLIABLE_METRICS):
            mats, tasks, seeds = _score_matrices(data, axis, metric)
            if len(seeds) < 2 or not tasks:
                continue
            algs = list(mats)
            iqm = {}
            for k, a in enumerate(algs):
                cols = [mats[a][:, j] for j in range(len(tasks))]
                iqm[a] = {"value": float(rm.aggregate_iqm(mats[a])),
                          "ci95": _stratified(cols, _iqm, _generator(4, ai, mi, k))}
            fewer = {}
            for i, a in enumerate(algs):
                for j, b in enumerate(algs[i + 1:], start=i + 1):
                    # a needs fewer than b: a's negated metric improves on b's
                    x, y = -mats[a], -mats[b]
                    cols = [x[:, t] for t in range(len(tasks))] + [
                        y[:, t] for t in range(len(tasks))]
                    fewer[f"{a} < {b}"] = {
                        "value": float(rm.probability_of_improvement(x, y)),
                        "ci95": _stratified(cols, _poi(len(tasks)),
                                            _generator(5, ai, mi, i, j))}
            entry[metric] = {"tasks": tasks, "seeds": len(seeds), "iqm": iqm,
                             "probability_fewer": fewer}
            if metric == PROFILE_METRIC:
                entry[metric]["profile"] = _profile(mats, len(tasks), (6, ai, mi))
        if entry:
            out[axis] = entry
    return out


def _label(params: dict[str, Any], skip: tuple[str, ...] = ()) -> str:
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
    labels = [_label(c["params"]) for c in rep["cells"]]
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
            other = _label(cmp["b"], skip=tuple(k for k in cmp["b"] if k not in varied))
            if cmp["differs"] == "kb_pass":
                other = f"pass {cmp['b']['kb_pass']}"
            lines.append(f"  {_label(cmp['a'])}  ->  {cmp['differs']} = {other}"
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
        lines.append(f"failed: {_label(f['params'])} seeds {f['seeds']}: {f['error']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots


def _field_unit(key: str) -> str:
    """The unit in a scenario field's description (``"safe distance … (m)"`` → ``m``)."""
    import dataclasses

    from hmrcs_marl.eval.sweep.run import section_types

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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hmrcs_marl.fileio import atomic_write, check_output

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name in plot_names(rep):
        check_output(folder / name, force=force, what="plot")
    written: list[Path] = []
    cells = rep["cells"]
    if not cells:
        return written
    eps = sorted({c["episodes"] for c in cells})
    ep_text = f"{eps[0]} episodes per cell" if len(eps) == 1 else (
        f"{eps[0]}-{eps[-1]} episodes per cell")

    def save(fig: Any, name: str) -> None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        atomic_write(folder / name, buf.getvalue())
        written.append(folder / name)

    # 1. interventions per cell, coloured by human model (by supervisor if only one human)
    axis = "human" if len({_algorithm(c["params"], "human") for c in cells}) > 1 else (
        "supervisor")
    humans = list(dict.fromkeys(_algorithm(c["params"], axis) for c in cells))
    colors = {h: plt.cm.tab10(i % 10) for i, h in enumerate(humans)}
    fig, ax = plt.subplots(figsize=(9, 1.2 + 0.32 * len(cells)))
    y = np.arange(len(cells))[::-1]
    for yi, c in zip(y, cells):
        s = c["metrics"]["interventions"]
        err = None
        if s["ci95"] is not None:
            err = [[s["mean"] - s["ci95"][0]], [s["ci95"][1] - s["mean"]]]
        ax.barh(yi, s["mean"], xerr=err, capsize=3,
                color=colors[_algorithm(c["params"], axis)])
        top = s["mean"] if s["ci95"] is None else s["ci95"][1]
        ax.text(top, yi, f" {s['mean']:.2f}", va="center", fontsize=7)
    ax.set_yticks(y, [_label(c["params"]) for c in cells], fontsize=8)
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
    save(fig, "interventions_per_cell.png")

    # 2. every metric against each numeric swept key, one line per other condition
    dims = rep.get("dimensions", {"grid": [], "zip": []})
    partners = {key: [] for key in dims["grid"]}
    partners.update({g[0]: g[1:] for g in dims["zip"]})
    for key, along in partners.items():
        if f"metrics_vs_{key.replace('.', '_')}.png" not in plot_names(rep):
            continue
        lines: dict[str, list[dict[str, Any]]] = {}
        for c in cells:
            lines.setdefault(_label(c["params"], skip=(key, *along)), []).append(c)
        ncol = 4
        nrow = math.ceil(len(METRIC_KEYS) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.1 * nrow), squeeze=False)
        unit = _field_unit(key)
        for ax, metric in zip(axes.flat, METRIC_KEYS):
            for i, (name, group) in enumerate(lines.items()):
                group = sorted(group, key=lambda c: c["params"][key])
                xs = [c["params"][key] for c in group]
                st = [c["metrics"][metric] for c in group]
                ms = [np.nan if s["mean"] is None else s["mean"] for s in st]
                lo = [np.nan if s["ci95"] is None else s["ci95"][0] for s in st]
                hi = [np.nan if s["ci95"] is None else s["ci95"][1] for s in st]
                color = plt.cm.tab10(i % 10)
                ax.plot(xs, ms, marker="o", color=color, label=name)
                ax.fill_between(xs, lo, hi, color=color, alpha=0.2)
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
        save(fig, f"metrics_vs_{key.replace('.', '_')}.png")

    # 3. rliable's performance profiles: the fraction of episodes above each threshold
    for axis, entry in rep.get("rliable", {}).items():
        r = entry.get(PROFILE_METRIC, {})
        if "profile" not in r:
            continue
        from rliable import plot_utils

        prof = r["profile"]
        algs = list(r["iqm"])
        fig, ax = plt.subplots(figsize=(7, 4.2))
        plot_utils.plot_performance_profiles(
            {a: np.array(prof[a]["value"]) for a in algs}, np.array(prof["tau"]),
            performance_profile_cis={a: np.array(prof[a]["ci95"]) for a in algs}, ax=ax,
            colors={a: plt.cm.tab10(i % 10) for i, a in enumerate(algs)},
            xlabel=r"threshold $\tau$: " + f"{PROFILE_METRIC} per episode (count)",
            ylabel=r"fraction of episodes with more than $\tau$", labelsize="small",
            ticklabelsize="small")
        ax.legend(handles=[plt.Line2D([], [], color=plt.cm.tab10(i % 10)) for i in
                           range(len(algs))], labels=algs, title=axis, fontsize=8)
        ax.set_title(f"sweep {rep['sweep']}: performance profile of {PROFILE_METRIC} by "
                     f"{axis}\n({len(r['tasks'])} task(s) x {r['seeds']} seeds; band: 95% "
                     "stratified bootstrap CI; lower is better)", fontsize=9)
        save(fig, f"profile_{axis}.png")
    return written


# --------------------------------------------------------------------------- exports


def export_rows(out: str | Path) -> list[dict[str, Any]]:
    """The export's rows (see the module), in the report's cell order."""
    from hmrcs_marl.eval.sweep.store import SweepStore

    data = load_results(out)
    with SweepStore(Path(out) / "results.sqlite", readonly=True) as store:
        tasks = {t["task_id"]: t for t in store.tasks()}
        task_of = {(r["cell_id"], r["seed"], r["kb_pass"]): r["task_id"]
                   for r in store.rows("episodes", ("cell_id", "seed", "kb_pass", "task_id"))}
    keys = list(dict.fromkeys(k for c in data["cells"] for k in c["params"]))
    rows = []
    for c in data["cells"]:
        k = c["params"].get("kb_pass", 1)
        params = {key: c["params"].get(key) for key in keys if key != "kb_pass"}
        per_seed: dict[int, list[tuple[str, dict[str, Any]]]] = {}
        for robot, items in sorted(c["robots"].items()):
            for it in items:
                per_seed.setdefault(it["seed"], []).append((robot, it["metrics"]))
        for e in c["episodes"]:
            t = tasks[task_of[(c["cell_id"], e["seed"], k)]]
            for robot, metrics in [*per_seed[e["seed"]], ("total", e["total"])]:
                rows.append({"cell_id": c["cell_id"], **params, "kb_pass": k,
                             "seed": e["seed"], "robot": robot, **metrics,
                             "task_id": t["task_id"], "version": t["version"],
                             "scenario_hash": t["scenario_hash"]})
    return rows


def export_csv(out: str | Path, path: str | Path, force: bool = False) -> int:
    """Write the rows as CSV (atomically; an existing file only with ``force``)."""
    import csv

    from hmrcs_marl.fileio import atomic_write, check_output

    target = check_output(path, force=force, what="CSV export")
    rows = export_rows(out)
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    atomic_write(target, buf.getvalue())
    return len(rows)


def export_parquet(out: str | Path, path: str | Path, force: bool = False) -> int:
    """Write the rows as Parquet (pyarrow; atomically, ``force`` as for CSV)."""
    from hmrcs_marl.extras import require_extra
    from hmrcs_marl.fileio import atomic_write, check_output

    require_extra("hmrcs sweep export --parquet", "sweep", ("pyarrow",))
    import pyarrow as pa
    import pyarrow.parquet as pq

    target = check_output(path, force=force, what="Parquet export")
    rows = export_rows(out)
    cols = list(rows[0]) if rows else []
    table = pa.table({c: [r[c] for r in rows] for c in cols}) if rows else pa.table({})
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf)
    atomic_write(target, buf.getvalue().to_pybytes())
    return len(rows)


def marl_eval_data(out: str | Path) -> tuple[dict[str, Any], list[str]]:
    """The id-marl-eval JSON data (see the module) and the metrics left out (not a number in
    every episode)."""
    from hmrcs_marl.config import load_scenario
    from hmrcs_marl.eval.sweep.run import resolve_scenario

    data = load_results(out)
    cells = data["cells"]
    kept = [k for k in METRIC_KEYS
            if all(e["total"][k] is not None for c in cells for e in c["episodes"])]
    env: dict[str, Any] = {}
    source = data["spec"].get("source", "<sweep>")
    for c in cells:
        p = c["params"]
        task = ";".join([str(p["scenario"])] + [f"{k}={v}" for k, v in p.items() if "." in k])
        alg = f"{p['supervisor']}/{p['human']}" + (f"/pass{p['kb_pass']}" if p.get(
            "kb_pass", 1) > 1 else "")
        try:
            steps = resolve_scenario(p, source).num_steps
        except ValueError:
            steps = load_scenario("paper_sim").num_steps
        runs = env.setdefault(task, {}).setdefault(alg, {})
        for e in c["episodes"]:
            vals = {k: [e["total"][k]] for k in kept}
            runs[f"seed_{e['seed']}"] = {"step_0": {"step_count": steps, **vals},
                                         "absolute_metrics": vals}
    return {"hmrcs": env}, [k for k in METRIC_KEYS if k not in kept]


def export_marl_eval(out: str | Path, path: str | Path, force: bool = False
                     ) -> tuple[int, list[str]]:
    """Write the id-marl-eval JSON; returns the number of runs and the metrics left out."""
    from hmrcs_marl.fileio import atomic_write, check_output

    target = check_output(path, force=force, what="marl-eval export")
    data, left_out = marl_eval_data(out)
    atomic_write(target, json.dumps(data, indent=1, allow_nan=False))
    runs = sum(len(r) for algs in data["hmrcs"].values() for r in algs.values())
    return runs, left_out
