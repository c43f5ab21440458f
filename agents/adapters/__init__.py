"""Trained policies from other trainers as task supervisors (:mod:`hmrcs_marl.agents.base`).

Each adapter is an :class:`~hmrcs_marl.agents.base.ArraySupervisor`: it takes the batched
observations ``[W, R, D]`` and returns greedy (deterministic) orders ``[W, R]``, so it runs in
``hmrcs eval``, sweeps, ``hmrcs operate`` and the reproduction tables like the package's own
supervisors. Each loads what its trainer saves, with the trainer's own loader:

* :mod:`~hmrcs_marl.agents.adapters.torchrl` — a TorchRL policy module
  (:class:`TorchRLSupervisor`, ``--supervisor torchrl:FILE``) and a BenchMARL experiment
  (``--supervisor benchmarl:PATH``), whose policy is one;
* :mod:`~hmrcs_marl.agents.adapters.sb3` — a Stable-Baselines3 model (:class:`SB3Supervisor`,
  ``--supervisor sb3:FILE``), one policy shared by the robots;
* :mod:`~hmrcs_marl.agents.adapters.rllib` — an RLlib algorithm checkpoint
  (:class:`RLlibSupervisor`, ``--supervisor rllib:CHECKPOINT``), one module per robot or one
  shared.

Each module needs its trainer's extra (``[torchrl]``/``[benchmarl]``, ``[sb3]``, ``[rllib]``).
"""
