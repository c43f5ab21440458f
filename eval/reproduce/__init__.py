"""``hmrcs reproduce``: the paper's Table 2 beside the paper's numbers, and its report.

* :mod:`~hmrcs_marl.eval.reproduce.table2` — the runs of Table 2 and the Fig. 11 curves;
* :mod:`~hmrcs_marl.eval.reproduce.report` — the self-contained HTML and markdown report.
"""
