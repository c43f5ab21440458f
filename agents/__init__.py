"""Who decides besides the operator: task supervisors, and the knowledge base.

Task supervisors pick every robot's priority order (the env's action):

* :mod:`~hmrcs_marl.agents.base` — the :class:`Supervisor` protocol; :func:`require_rl`;
* :mod:`~hmrcs_marl.agents.fsa` — :class:`FSASupervisor`, the paper's rule baseline;
* :mod:`~hmrcs_marl.agents.dqn` — the RLTS: :class:`DQNAgents` (one dueling DQN per robot,
  Algorithm 1), :class:`DQNConfig`, :class:`DuelingQNetwork`;
* :mod:`~hmrcs_marl.agents.dqn_fast` — the RLTS learner's fast paths (the same numbers with less
  overhead: the written-out backward, Adam, the normaliser update, the thread helpers);
* :mod:`~hmrcs_marl.agents.checkpoint` — the RLTS checkpoint file and its checks:
  :class:`CheckpointError`;
* :mod:`~hmrcs_marl.agents.replay` — :class:`PrioritizedReplay`, the RLTS's replay;
* :mod:`~hmrcs_marl.agents.train` — :class:`TrainConfig` and ``train.train(cfg, out)``, the
  training loop behind ``hmrcs train``;
* :mod:`~hmrcs_marl.agents.learn` — :func:`learn`, the same agents trained on any gymnasium or
  PettingZoo env (e.g. CartPole);
* :mod:`~hmrcs_marl.agents.ppo` — :class:`PPOSupervisor`, a PPO policy over the priority
  orders trained by rsl_rl (:func:`train_ppo`, :class:`PPOConfig`,
  :class:`CategoricalDistribution`).

The knowledge base is not a supervisor: it wraps a human model (any operator) and memorizes
and reloads its interventions, through the same operator protocol:

* :mod:`~hmrcs_marl.agents.knowledge_base.agent` — :class:`KnowledgeBaseAgent`,
  :class:`KnowledgeBaseConfig`;
* :mod:`~hmrcs_marl.agents.knowledge_base.situation` — the situation frame and key (eq 16),
  :class:`MemoryIndex`;
* :mod:`~hmrcs_marl.agents.knowledge_base.store` — :class:`KnowledgeBaseStore` (its SQLite file),
  :class:`Memory`, :class:`KnowledgeBaseError`, :func:`export_recording`;
* :mod:`~hmrcs_marl.agents.knowledge_base.lstm` — :class:`PeepholeBiLSTM`, the memory's LSTM.

The FSA, the knowledge base's store and memory index, and the replay need only the core
install. The names backed by torch (the
RLTS, its training, the knowledge base's agent and LSTM) are imported on first use; without
the ``[rl]`` extra that import raises :class:`MissingExtraError` saying which ``pip install``
fixes it.
"""

from __future__ import annotations

import importlib
from typing import Any

from hmrcs_marl.agents.base import MissingExtraError, Supervisor, require_rl
from hmrcs_marl.agents.fsa import FSASupervisor

#: Public name → (module, what needs the [rl] extra: None = core install).
_LAZY = {
    "DQNAgents": ("dqn", "the RLTS"),
    "DQNConfig": ("dqn", "the RLTS"),
    "DuelingQNetwork": ("dqn", "the RLTS"),
    "CheckpointError": ("checkpoint", "the RLTS"),
    "TrainConfig": ("train", "RLTS training"),
    "learn": ("learn", "DQN training"),
    "PPOConfig": ("ppo", "the PPO supervisor"),
    "PPOSupervisor": ("ppo", "the PPO supervisor"),
    "CategoricalDistribution": ("ppo", "the PPO supervisor"),
    "train_ppo": ("ppo", "the PPO supervisor"),
    "KnowledgeBaseAgent": ("knowledge_base.agent", "the knowledge base"),
    "KnowledgeBaseConfig": ("knowledge_base.agent", "the knowledge base"),
    "MemoryIndex": ("knowledge_base.situation", None),
    "PeepholeBiLSTM": ("knowledge_base.lstm", "the knowledge base"),
    "KnowledgeBaseStore": ("knowledge_base.store", None),
    "KnowledgeBaseError": ("knowledge_base.store", None),
    "Memory": ("knowledge_base.store", None),
    "export_recording": ("knowledge_base.store", None),
    "PrioritizedReplay": ("replay", None),
}

__all__ = ["Supervisor", "FSASupervisor", "MissingExtraError", "require_rl", *_LAZY]


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module, what = _LAZY[name]
    if what is not None:
        needs_rsl_rl = module in ("dqn", "checkpoint", "train", "learn", "ppo")
        require_rl(what, ("torch", "rsl_rl") if needs_rsl_rl else ("torch",))
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
