"""RLlib checkpoints as task supervisors.

An RLlib algorithm saves its modules under ``CHECKPOINT/learner_group/learner/rl_module`` (the
new API stack's ``algo.save(CHECKPOINT)``). :func:`load_rllib` reads them with
``RLModule.from_checkpoint`` (no Ray instance is started) and maps the robots to modules as
the recipe in ``docs/trainers.md`` trains them: a module per robot (module id = agent id,
``robot_0`` …), or one module shared by every robot (e.g. ``default_policy``).
:class:`RLlibSupervisor` runs each module's ``forward_inference`` on its robots'
observations and takes the deterministic order (the argmax of the categorical
``action_dist_inputs``, as RLlib's own deterministic sampling does)::

    algo.save("runs/rllib/checkpoint")
    # hmrcs eval --supervisor rllib:runs/rllib/checkpoint --seeds 0-9

The checkpoint holds pickles (RLlib's own format): load only checkpoints you trust.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hmrcs_marl.agents.base import ArraySupervisor

__all__ = ["RLlibSupervisor", "load_rllib"]


class RLlibSupervisor(ArraySupervisor):
    """RLlib modules as a supervisor (see the module docstring).

    Args:
        modules: one RLModule per robot, in robot order (the same object for every robot
            when one module is shared).
        name: the label traces and results give the supervisor.
    """

    info_keys = ()  # (observations only)

    def __init__(self, modules: list[Any], name: str = "rllib"):
        self.modules = list(modules)
        self.name = name
        self._shared = all(m is self.modules[0] for m in self.modules)

    def act_worlds(self, observations: np.ndarray,
                   infos: Mapping[str, np.ndarray]) -> np.ndarray:
        """Deterministic orders ``[W, R]``."""
        obs = torch.from_numpy(np.ascontiguousarray(observations, dtype=np.float32))
        w, r, d = obs.shape
        if r != len(self.modules):
            raise ValueError(f"{self.name}: {len(self.modules)} robots' modules, the env has "
                             f"{r} robots")
        with torch.no_grad():
            if self._shared:
                logits = self._logits(self.modules[0], obs.reshape(w * r, d)).reshape(w, r, -1)
            else:
                logits = torch.stack([self._logits(m, obs[:, i])
                                      for i, m in enumerate(self.modules)], dim=1)
        return logits.argmax(-1).numpy().astype(np.int64)

    def _logits(self, module: Any, obs: torch.Tensor) -> torch.Tensor:
        out = module.forward_inference({"obs": obs})
        if "action_dist_inputs" not in out:
            raise ValueError(f"{self.name}: the module gave no action_dist_inputs (got "
                             f"{sorted(out)})")
        return out["action_dist_inputs"]


def load_rllib(checkpoint: str | Path, env: Any) -> RLlibSupervisor:
    """The modules of the RLlib checkpoint folder ``checkpoint`` for ``env``'s robots."""
    from ray.rllib.core.rl_module.rl_module import RLModule  # lazy: the [rllib] extra

    root = Path(checkpoint)
    folder = root / "learner_group" / "learner" / "rl_module"
    if not folder.is_dir():
        raise ValueError(f"rllib:{checkpoint}: no {folder.relative_to(root)} in it (expected "
                         "the folder an RLlib algorithm's save() writes, new API stack)")
    multi = RLModule.from_checkpoint(str(folder))
    ids = list(multi.keys())
    robots = list(env.possible_agents)
    if set(robots) <= set(ids):
        modules = [multi[a] for a in robots]
    elif len(ids) == 1:
        modules = [multi[ids[0]]] * len(robots)
    else:
        raise ValueError(f"rllib:{checkpoint}: modules {', '.join(sorted(ids))}: expected one "
                         f"per robot ({', '.join(robots)}) or a single shared one")
    sup = RLlibSupervisor(modules, name=f"rllib:{root.name}")
    dim, n = env.observation_space(robots[0]).shape[0], env.action_space(robots[0]).n
    for module in dict.fromkeys(modules):  # (each module once)
        try:
            with torch.no_grad():
                width = sup._logits(module, torch.zeros(1, dim)).shape[-1]
        except RuntimeError as err:  # a module made for another observation size
            raise ValueError(f"rllib:{checkpoint}: the modules do not fit the scenario's "
                             f"{dim}-long observations: {err}") from None
        if width != n:
            raise ValueError(f"rllib:{checkpoint}: a module gives {width} orders; the "
                             f"scenario's robots have {n}")
    return sup
