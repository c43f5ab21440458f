"""Ablation sweeps: a declared grid of conditions × seeds, run as independent tasks.

* :mod:`~hmrcs_marl.eval.sweep.run` — the sweep file, its cells and tasks, and the backends
  (serial, local processes, Ray) that run them;
* :mod:`~hmrcs_marl.eval.sweep.store` — the results store (one SQLite file);
* :mod:`~hmrcs_marl.eval.sweep.report` — statistics, plots and exports of a finished sweep.
"""
