"""Ablation sweeps: a declared grid of conditions × seeds, run as independent tasks.

* :mod:`~hmrcs_marl.eval.sweep.spec` — the sweep file, its validation and its cells;
* :mod:`~hmrcs_marl.eval.sweep.tasks` — the cells' tasks (a seed, or a knowledge-base chain)
  and how one runs, anywhere, from plain data;
* :mod:`~hmrcs_marl.eval.sweep.backends` — where the tasks run (serial, local processes, Ray)
  and a whole sweep (:func:`~hmrcs_marl.eval.sweep.backends.run_sweep`);
* :mod:`~hmrcs_marl.eval.sweep.store` — the results store (one SQLite file);
* :mod:`~hmrcs_marl.eval.sweep.statistics` — a finished sweep's statistics (bootstrap
  intervals, paired comparisons, rliable);
* :mod:`~hmrcs_marl.eval.sweep.report` — the report as text;
* :mod:`~hmrcs_marl.eval.sweep.plots` — its plots;
* :mod:`~hmrcs_marl.eval.sweep.export` — its rows as CSV, Parquet and marl-eval JSON.
"""
