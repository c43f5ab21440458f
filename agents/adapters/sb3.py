"""Stable-Baselines3 models as task supervisors.

Stable-Baselines3 trains one policy over a vector of single-agent envs; on this package's
env that is parameter sharing, every robot one of them (SuperSuit's
``pettingzoo_env_to_vec_env_v1`` and ``concat_vec_envs_v1(..., base_class="stable_baselines3")``,
as ``docs/supervisors.md`` shows). :class:`SB3Supervisor` gives the model each robot's
observation as one row (``[W·R, D]``) and takes its deterministic action (``predict(...,
deterministic=True)``: the greedy order, the DQN's argmax)::

    from stable_baselines3 import PPO

    model.save("ppo_hmrcs.zip")
    # hmrcs eval --supervisor sb3:ppo_hmrcs.zip --seeds 0-9

:func:`load_sb3` reads the algorithm from the file (its policy's module: a DQN policy loads
with ``DQN.load``, an actor-critic one — PPO's and A2C's — with ``PPO.load``, which reads the
policy either way). The ``.zip`` holds pickled parts (Stable-Baselines3's own format): load
only files you trust.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from hmrcs_marl.agents.base import ArraySupervisor

__all__ = ["SB3Supervisor", "load_sb3"]


class SB3Supervisor(ArraySupervisor):
    """A Stable-Baselines3 model as a supervisor (see the module docstring).

    Args:
        model: a Stable-Baselines3 algorithm (``PPO``, ``A2C``, ``DQN``, ...) with a
            ``Discrete`` action space and a flat ``Box`` observation space.
        name: the label traces and results give the supervisor.
    """

    info_keys = ()  # (observations only)

    def __init__(self, model: Any, name: str = "sb3"):
        if not isinstance(model.action_space, spaces.Discrete):
            raise ValueError(f"{name}: expected a Discrete action space (the priority "
                             f"orders), got {model.action_space}")
        self.model = model
        self.name = name

    def act_worlds(self, observations: np.ndarray,
                   infos: Mapping[str, np.ndarray]) -> np.ndarray:
        """Deterministic orders ``[W, R]``: one row per robot."""
        w, r, d = np.shape(observations)
        rows = np.asarray(observations, dtype=np.float32).reshape(w * r, d)
        actions, _ = self.model.predict(rows, deterministic=True)
        return np.asarray(actions, dtype=np.int64).reshape(w, r)


def _algorithm(path: Path) -> type:
    """The algorithm class that loads ``path`` (from its policy class's module)."""
    from stable_baselines3 import DQN, PPO  # lazy: Stable-Baselines3 is the [sb3] extra

    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
        module = data["policy_class"]["__module__"]
    except (zipfile.BadZipFile, KeyError, ValueError, TypeError) as err:
        raise ValueError(f"sb3:{path}: not a Stable-Baselines3 model file ({err})") from None
    return DQN if module.endswith(".dqn.policies") else PPO


def load_sb3(file: str | Path, env: Any) -> SB3Supervisor:
    """The model Stable-Baselines3 saved to ``file``, checked against ``env``'s robot spaces."""
    path = Path(file)
    if not path.is_file():
        raise ValueError(f"sb3:{file}: no such file (expected a model's .zip)")
    model = _algorithm(path).load(path, device="cpu")
    agent = env.possible_agents[0]
    obs, act = env.observation_space(agent), env.action_space(agent)
    if model.observation_space.shape != obs.shape or getattr(model.action_space, "n",
                                                             None) != act.n:
        raise ValueError(f"sb3:{file}: the model was made for observations "
                         f"{model.observation_space.shape} and {model.action_space}; the "
                         f"scenario's robots have {obs.shape} and {act}")
    return SB3Supervisor(model, name=f"sb3:{path.name}")
