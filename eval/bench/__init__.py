"""Benchmarks (``hmrcs bench NAME``), one module each; every one prints ratios against a peer
measured in the same run:

* :mod:`~hmrcs_marl.eval.bench.env` — the env's step against MPE2 and VMAS, the vector env, the
  RLTS's training step and its training from scratch (``env``, ``vector``, ``dqn``, ``train``);
* :mod:`~hmrcs_marl.eval.bench.fleet` — the cost per robot step as the scene grows (``fleet``);
* :mod:`~hmrcs_marl.eval.bench.kb` — the knowledge base's match, training and store (``kb``);
* :mod:`~hmrcs_marl.eval.bench.sweep` — one sweep on every backend (``sweep``);
* :mod:`~hmrcs_marl.eval.bench.trace` — what recording a trace costs (``trace``).
"""
