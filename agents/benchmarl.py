"""BenchMARL's experiments on the hmrcs_v0 tasks (:mod:`hmrcs_marl.envs.benchmarl`): the
algorithms that take the discrete action, the paper's defaults, and :func:`make_experiment`::

    from hmrcs_marl.agents.benchmarl import make_experiment

    experiment = make_experiment("mappo", save_folder="runs/benchmarl", max_n_iters=100)
    experiment.run()      # BenchMARL's loop: collect, train, evaluate, log (CSV), checkpoint

Experiment defaults
-------------------
:data:`EXPERIMENT_DEFAULTS` changes BenchMARL's experiment defaults where the paper's Table 1
gives a value (taken from :class:`~hmrcs_marl.agents.dqn.DQNConfig`, the RLTS's own
hyperparameters): the 128 × 128 hidden layers (the policy, the critic and the Q-networks),
ε₀ = 0.8 and the ε decay γ_ε = 0.99985 per step (BenchMARL anneals ε linearly: over the
frames γ_ε needs to take ε₀ to the floor 0.01, ≈ 29 200), hard target copies every N_C = 50
optimizer steps and a replay memory of N_D = 5000 frames; and two practical ones: CSV logs
(``wandb`` is no dependency) and no rendering. Everything else is BenchMARL's default
(``benchmarl/conf``), and every field can be overridden by name: ``make_experiment(...,
lr=3e-4, on_policy_collected_frames_per_batch=2000)``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hmrcs_marl.extras import require_extra

require_extra("the BenchMARL experiments (hmrcs_marl.agents.benchmarl)", "benchmarl",
              ["torch", "torchrl", "benchmarl"])

from benchmarl.algorithms import algorithm_config_registry  # noqa: E402
from benchmarl.experiment import Callback, Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402

from hmrcs_marl.agents.dqn import DQNConfig  # noqa: E402
from hmrcs_marl.config import available_scenarios  # noqa: E402
from hmrcs_marl.envs.benchmarl import HMRCSTask  # noqa: E402
from hmrcs_marl.validation import check_keys, is_int  # noqa: E402

__all__ = ["ALGORITHMS", "EXPERIMENT_DEFAULTS", "experiment_config", "model_config",
           "make_experiment"]

#: BenchMARL's algorithms that take a discrete action (the priority order), by name.
ALGORITHMS = {name: cls for name, cls in sorted(algorithm_config_registry.items())
              if cls.supports_discrete_actions()}

_TABLE_1 = DQNConfig()

#: BenchMARL's experiment defaults that this task changes (see the module docstring).
EXPERIMENT_DEFAULTS: dict[str, Any] = {
    "exploration_eps_init": _TABLE_1.epsilon_start,
    "exploration_eps_end": _TABLE_1.epsilon_min,
    "exploration_anneal_frames": math.ceil(
        math.log(_TABLE_1.epsilon_min / _TABLE_1.epsilon_start)
        / math.log(_TABLE_1.epsilon_decay)),
    "soft_target_update": False,
    "hard_target_update_frequency": _TABLE_1.target_update_interval,
    "off_policy_memory_size": _TABLE_1.buffer_capacity,
    "loggers": ["csv"],
    "render": False,
}



def experiment_config(**overrides: Any) -> ExperimentConfig:
    """BenchMARL's ``ExperimentConfig`` with :data:`EXPERIMENT_DEFAULTS`, then ``overrides``
    (its field names; an unknown one is a ValueError naming it). ``max_n_iters`` given without
    ``max_n_frames`` replaces BenchMARL's default ``max_n_frames`` (the two are exclusive)."""
    config = ExperimentConfig.get_from_yaml()
    check_keys(overrides, [f.name for f in dataclasses.fields(ExperimentConfig)],
               "BenchMARL experiment", noun="field")
    if overrides.get("max_n_iters") is not None and "max_n_frames" not in overrides:
        overrides = {**overrides, "max_n_frames": None}
    for key, value in {**EXPERIMENT_DEFAULTS, **overrides}.items():
        setattr(config, key, copy.deepcopy(value))  # EXPERIMENT_DEFAULTS' lists stay ours
    return config


def model_config() -> MlpConfig:
    """BenchMARL's MLP with the paper's hidden layers (Table 1: 128, 128)."""
    config = MlpConfig.get_from_yaml()
    config.num_cells = list(_TABLE_1.hidden_dims)
    return config


def make_experiment(algorithm: str = "mappo", *, task: str = "paper_sim",
                    task_config: Mapping[str, Any] | None = None, seed: int = 0,
                    save_folder: str | Path = ".", callbacks: list[Callback] | None = None,
                    **overrides: Any) -> Experiment:
    """A BenchMARL ``Experiment`` of ``algorithm`` (a key of :data:`ALGORITHMS`, with
    BenchMARL's defaults for it) on the scenario ``task``.

    Args:
        task_config: :class:`HMRCSTaskConfig`'s keys (``human``, ``max_cycles``).
        seed: BenchMARL's seed (torch's and numpy's global generators) and the envs' root.
        save_folder: the experiment writes its own new sub-folder there (config, CSV logs,
            checkpoints, marl-eval JSON); created if missing.
        callbacks: BenchMARL ``Callback`` objects (``on_batch_collected``, ``on_train_end``).
        overrides: ``ExperimentConfig`` fields over :data:`EXPERIMENT_DEFAULTS`.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"BenchMARL experiment: algorithm: unknown {algorithm!r} (expected "
                         f"one of {', '.join(ALGORITHMS)})")
    scenarios = available_scenarios()
    if task not in scenarios:
        raise ValueError(f"BenchMARL experiment: task: unknown scenario {task!r} (expected one "
                         f"of {', '.join(scenarios)})")
    if not is_int(seed) or seed < 0:
        raise ValueError(f"BenchMARL experiment: seed: expected a non-negative integer, got "
                         f"{seed!r}")
    config = experiment_config(save_folder=str(Path(save_folder).resolve()), **overrides)
    Path(config.save_folder).mkdir(parents=True, exist_ok=True)
    return Experiment(task=HMRCSTask[task.upper()].get_task(task_config),
                      algorithm_config=ALGORITHMS[algorithm].get_from_yaml(),
                      model_config=model_config(), critic_model_config=model_config(),
                      seed=int(seed), config=config, callbacks=callbacks)
