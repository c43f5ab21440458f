"""Operator arrangements: one operator per robot, or one shared operator for all robots.

* :class:`PerRobotOperators` — robot i is watched by its own model ``models[i]`` (e.g. three
  operators with different reaction times). Each model sees the whole situation; only its own
  robot's column of its answer is used.
* :class:`SharedOperator` — one human who can attend to one robot at a time (per world). Robots
  in distress queue first come, first served; the operator only sees the robot it attends to
  as in distress, the others wait — and their decision waiting time, measured by the env from
  their own distress onset, includes the wait in the queue. It is the operator pool
  (:mod:`.pool`) with one person; the pool has k people and other allocation policies.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmrcs_marl.human_models.base import (
    HumanModel,
    OperatorCommand,
    initial_info,
    spawn_each,
    with_world_resets,
)
from hmrcs_marl.human_models.pool import OperatorPool

__all__ = ["PerRobotOperators", "SharedOperator"]


class PerRobotOperators(HumanModel):
    """One human model per robot: ``PerRobotOperators([make_human("ddm"), ...])``."""

    name = "per_robot"

    def __init__(self, models: list):
        # lazy: a cycle with hmrcs_marl.human_models (its __init__ imports this module)
        from hmrcs_marl.human_models import make_human

        if not models:
            raise ValueError("PerRobotOperators: expected one model per robot, got none")
        self.models = [with_world_resets(make_human(m)) for m in models]

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        super().reset(scenario, num_worlds, num_robots, seeds)
        if len(self.models) != num_robots:
            raise ValueError(f"PerRobotOperators: {len(self.models)} models for "
                             f"{num_robots} robots in scenario {scenario.name!r}")
        for m, s in zip(self.models, spawn_each(self.seeds, num_robots)):
            m.reset(scenario, num_worlds, num_robots, s)

    def reset_worlds(self, worlds, seeds) -> None:
        for m, s in zip(self.models, spawn_each(list(seeds), self.num_robots)):
            m.reset_worlds(worlds, s)

    def step(self, s) -> OperatorCommand:
        out = OperatorCommand.idle(self.num_worlds, self.num_robots)
        for r, m in enumerate(self.models):  # one model per robot: a loop over models
            cmd = m.step(s)
            out.status[:, r] = cmd.status[:, r]
            out.reference_position[:, r] = cmd.reference_position[:, r]
            out.reference_velocity[:, r] = cmd.reference_velocity[:, r]
            _join_column(out.info, cmd.info, r)
        return out

    def initial_info(self) -> dict[str, np.ndarray]:
        """Robot r's columns of model r's info before the first step (as :meth:`step` joins
        the answers)."""
        out: dict[str, np.ndarray] = {}
        for r, m in enumerate(self.models):
            _join_column(out, initial_info(m), r)
        return out


def _join_column(out: dict[str, np.ndarray], info: dict[str, Any], r: int) -> None:
    """Put robot ``r``'s column of each ``[W, R, ...]`` array in ``info`` into ``out``."""
    for key, arr in info.items():
        arr = np.asarray(arr)
        out.setdefault(key, np.zeros(arr.shape, dtype=arr.dtype))[:, r] = arr[:, r]


class SharedOperator(OperatorPool):
    """One operator attending to one robot at a time (per world); the others queue, first come
    first served: the operator pool with one person (:class:`~.pool.OperatorPool` ``(1,
    model, "fifo")``, which also counts the fleet metrics)."""

    name = "shared"

    def __init__(self, model):
        super().__init__(1, model, "fifo")
