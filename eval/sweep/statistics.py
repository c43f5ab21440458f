"""A finished sweep's statistics: the numbers of ``hmrcs sweep report`` (:func:`build_report`).

What is reported
----------------
The report covers the cells of the sweep's last run (the ``planned`` tasks of its results
store, :mod:`~hmrcs_marl.eval.sweep.store`, read by :func:`load_results`); a knowledge-base
cell with ``kb_passes = 2`` is two report cells, ``kb_pass = 1`` and ``2``. For each cell and
each metric of :data:`hmrcs_marl.metrics.METRICS` — the per-episode total (``total`` of
``hmrcs eval --json``), and the same per robot — the mean over the cell's episodes and its 95 %
bootstrap confidence interval (:func:`bootstrap_mean`): :func:`scipy.stats.bootstrap`, BCa,
:data:`N_RESAMPLES` resamples. A metric with no value in some episode (``time_to_target`` when
a robot never arrives) is summarised over the episodes that have one (``n``); with fewer than 2
values the interval is ``None``; a metric with the same value in every episode has the interval
``[m, m]`` (BCa is undefined there, and no resample can differ).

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
interval at each threshold and is drawn with ``rliable.plot_utils``
(:mod:`~hmrcs_marl.eval.sweep.plots`).

Seeds: every generator comes from one root, ``np.random.SeedSequence(REPORT_SEED)``, with a
spawn key made of the cell's id (and the comparison's, the metric's index): a cell's interval
does not change when cells are added. The same store gives the same report, bit for bit.

The report as text: :mod:`~hmrcs_marl.eval.sweep.report`; its plots:
:mod:`~hmrcs_marl.eval.sweep.plots`; the rows as files: :mod:`~hmrcs_marl.eval.sweep.export`.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.eval.sweep.spec import KB_SUFFIX
from hmrcs_marl.eval.sweep.store import SweepStore
from hmrcs_marl.extras import require_extra
from hmrcs_marl.metrics import METRIC_KEYS

__all__ = ["REPORT_SEED", "N_RESAMPLES", "RLIABLE_REPS", "RLIABLE_METRICS", "PROFILE_METRIC",
           "CONFIDENCE", "bootstrap_mean", "load_results", "build_report", "algorithm_name"]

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
#: The confidence level of every interval.
CONFIDENCE = 0.95


def _require_sweep(what: str) -> None:
    """SciPy is installed (the ``[sweep]`` extra), or the one-line error naming ``what``."""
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
    from scipy.stats import bootstrap  # lazy: scipy.stats is the [sweep] extra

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


def algorithm_name(params: dict[str, Any], axis: str) -> str:
    """A cell's condition along ``axis`` (``"supervisor"`` or ``"human"``): its value, and a
    knowledge-base cell's pass (``ddm+kb pass 2``)."""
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
        alg = algorithm_name(p, axis)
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
    from scipy.stats import trim_mean  # lazy: scipy.stats is the [sweep] extra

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
    from scipy.stats import bootstrap  # lazy: scipy.stats is the [sweep] extra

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
    out: dict[str, Any] = {}
    axes = [ax for ax in ("supervisor", "human")
            if len({algorithm_name(c["params"], ax) for c in data["cells"]}) >= 2]
    if not axes:
        return out
    require_extra("hmrcs sweep report (rliable)", "sweep", ("rliable",))
    from rliable import metrics as rm  # lazy: rliable is the [sweep] extra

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
