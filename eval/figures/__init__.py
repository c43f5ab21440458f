"""Pictures drawn from what a run recorded, never from a new simulation:

* :mod:`~hmrcs_marl.eval.figures.paper` — the paper's figures from episode traces;
* :mod:`~hmrcs_marl.eval.figures.loss` — the loss curves (the paper's Figs. 11 and 12);
* :mod:`~hmrcs_marl.eval.figures.video` — an episode's video from its trace.
"""
