"""Operator arrangements: one operator per robot, or one shared operator for all robots.

* :class:`PerRobotOperators` — robot i is watched by its own model ``models[i]`` (e.g. three
  operators with different reaction times). Each model sees the whole situation; only its own
  robot's column of its answer is used.
* :class:`SharedOperator` — one human who can attend to one robot at a time (per world). Robots
  in distress queue first come, first served; the operator only sees the robot it attends to
  as in distress, the others wait — and their decision waiting time, measured by the env from
  their own distress onset, includes the wait in the queue.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hmrcs_marl.human_models.base import (
    DECIDING,
    HUMAN,
    IDLE,
    MEMORY,
    HumanModel,
    OperatorCommand,
    spawn_each,
    with_world_resets,
)

__all__ = ["PerRobotOperators", "SharedOperator"]


class PerRobotOperators(HumanModel):
    """One human model per robot: ``PerRobotOperators([make_human("ddm"), ...])``."""

    name = "per_robot"

    def __init__(self, models: list):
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
            for key, arr in cmd.info.items():
                out.info.setdefault(key, np.zeros(arr.shape, dtype=arr.dtype))[:, r] = arr[:, r]
        return out


class SharedOperator(HumanModel):
    """One operator attending to one robot at a time (per world); the others queue."""

    name = "shared"

    def __init__(self, model):
        from hmrcs_marl.human_models import make_human

        self.model = with_world_resets(make_human(model))

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        super().reset(scenario, num_worlds, num_robots, seeds)
        self.model.reset(scenario, num_worlds, num_robots, spawn_each(self.seeds, 1)[0])
        self.attending = np.full(num_worlds, -1)  # robot index or -1, [W]
        self.queued_since = np.full((num_worlds, num_robots), np.inf)  # arrival order

    def reset_worlds(self, worlds, seeds) -> None:
        self.model.reset_worlds(worlds, spawn_each(list(seeds), 1)[0])
        self.attending[worlds] = -1
        self.queued_since[worlds] = np.inf

    def step(self, s) -> OperatorCommand:
        W, R = self.num_worlds, self.num_robots
        t = np.broadcast_to(s.time[:, None], (W, R))
        asking = s.in_distress & s.alive
        self.queued_since = np.where(asking, np.minimum(self.queued_since, t), np.inf)
        free = self.attending < 0
        if free.any():  # first come, first served (ties: lowest robot index)
            nxt = np.argmin(self.queued_since, axis=1)
            has = np.isfinite(self.queued_since[np.arange(W), nxt])
            self.attending = np.where(free & has, nxt, self.attending)
        focus = np.arange(R)[None, :] == self.attending[:, None]  # [W, R]
        cmd = self.model.step(replace(s, in_distress=s.in_distress & focus,
                                      under_control=s.under_control & focus))
        status = np.where(focus, cmd.status, np.where(asking, DECIDING, IDLE))
        # done with the robot once it no longer needs the operator
        active = focus & ((status == HUMAN) | (status == MEMORY) | asking)
        self.attending = np.where(active.any(axis=1), self.attending, -1)
        info = dict(cmd.info)
        info["queued"] = asking & ~focus
        return OperatorCommand(status=status.astype(np.int8),
                               reference_position=np.where(focus[..., None],
                                                           cmd.reference_position, 0.0),
                               reference_velocity=np.where(focus[..., None],
                                                           cmd.reference_velocity, 0.0),
                               info=info)
