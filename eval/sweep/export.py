"""A finished sweep's results as files (``hmrcs sweep export``): CSV, Parquet, marl-eval.

``--csv`` / ``--parquet``: one row per (cell, seed, kb_pass, robot) with ``robot = "total"``
rows for the per-episode totals (:func:`export_rows`); the columns are ``cell_id``, the cell's
parameters (one column each), ``kb_pass``, ``seed``, ``robot``, every metric, ``task_id``,
``version``, ``scenario_hash``. ``--marl-eval``: the JSON that ``id-marl-eval`` reads
(``marl_eval.utils.data_processing_utils.data_process_pipeline``; :func:`marl_eval_data`)::

    {"hmrcs": {TASK: {ALGORITHM: {"seed_S": {"step_0": {"step_count": STEPS, METRIC: [v]},
                                             "absolute_metrics": {METRIC: [v]}}}}}}

with TASK the scenario and grid values (``paper_sim;safety.d_safe=1.8``), ALGORITHM
``supervisor/human`` (``/pass2`` for a second knowledge-base pass), and only the metrics that
have a value in every episode (marl-eval averages lists of numbers). The cells and their order
are the report's (:func:`~hmrcs_marl.eval.sweep.statistics.load_results`).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from hmrcs_marl.config import load_scenario
from hmrcs_marl.eval.sweep.spec import resolve_scenario
from hmrcs_marl.eval.sweep.statistics import load_results
from hmrcs_marl.eval.sweep.store import SweepStore
from hmrcs_marl.extras import require_extra
from hmrcs_marl.fileio import atomic_write, check_output
from hmrcs_marl.metrics import METRIC_KEYS

__all__ = ["export_rows", "export_csv", "export_parquet", "marl_eval_data",
           "export_marl_eval"]


def export_rows(out: str | Path) -> list[dict[str, Any]]:
    """The export's rows (see the module), in the report's cell order."""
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
    require_extra("hmrcs sweep export --parquet", "sweep", ("pyarrow",))
    # lazy: pyarrow is the [sweep] extra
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
    target = check_output(path, force=force, what="marl-eval export")
    data, left_out = marl_eval_data(out)
    atomic_write(target, json.dumps(data, indent=1, allow_nan=False))
    runs = sum(len(r) for algs in data["hmrcs"].values() for r in algs.values())
    return runs, left_out
