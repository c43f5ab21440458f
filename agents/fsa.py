"""The paper's rule-based FSA task supervisor (sec 4.3.1), the baseline.

Per robot, at every step:

* **WT** (obstacle ≻ hold: stop and request help) when *stalled*: the robot moved less than
  ``stall_distance`` within the last ``stall_time`` seconds while its tracking error exceeds
  ``stall_min_error`` (no progress along the desired trajectory);
* else **OT** (obstacle ≻ motion) when the nearest detected obstacle is inside ``d_safe``;
* else **MT** (motion ≻ obstacle).

There is no hysteresis on purpose: near an obstacle MT drives the robot inside d_safe, OT pushes
it back out, and the FSA chatters — this is the baseline the paper counts 28 switches for.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from hmrcs_marl.config import Scenario, load_scenario

__all__ = ["FSASupervisor"]


class FSASupervisor:
    """Rule-based supervisor; batched over ``[worlds, robots]``.

    Args:
        scenario: scenario (object, name or path) giving d_safe, the order names and defaults.
        stall_time: overrides the scenario's ``[fsa]`` table's value.
        stall_distance: likewise.
        stall_min_error: likewise.
    """

    def __init__(
        self,
        scenario: Scenario | str = "paper_sim",
        stall_time: float | None = None,
        stall_distance: float | None = None,
        stall_min_error: float | None = None,
    ):
        sc = self.scenario = load_scenario(scenario)
        names = sc.order_names
        for needed in ("MT", "OT", "WT"):
            if needed not in names:
                raise ValueError(
                    f"FSASupervisor: scenario {sc.name!r} has no order {needed!r} "
                    f"(orders: {', '.join(names)})"
                )
        self.MT, self.OT, self.WT = (names.index(n) for n in ("MT", "OT", "WT"))
        self.d_safe = sc.safety.d_safe
        self.stall_time = sc.fsa.stall_time if stall_time is None else stall_time
        self.stall_distance = sc.fsa.stall_distance if stall_distance is None else stall_distance
        self.stall_min_error = (sc.fsa.stall_min_error if stall_min_error is None
                                else stall_min_error)
        self.window = max(1, int(round(self.stall_time / sc.dt)))
        self.reset()

    def reset(self) -> None:
        self._history: np.ndarray | None = None  # [window + 1, W, R, 2] ring buffer
        self._count = 0
        self._filled: np.ndarray | None = None  # [W] samples since each world's reset
        self._agents: list[str] | None = None

    def reset_worlds(self, worlds: np.ndarray | None) -> None:
        """Forget the stall history of some worlds (after their auto-reset; ``None``: all)."""
        if worlds is None:
            self.reset()
        elif self._filled is not None:
            self._filled[worlds] = 0

    def act_worlds(self, observations: np.ndarray,
                   infos: Mapping[str, np.ndarray]) -> np.ndarray:
        """The batched protocol (:mod:`hmrcs_marl.agents.base`): orders ``[W, R]`` from the
        vector env's infos (the FSA reads no observation)."""
        return self.act_batch(infos["estimated_position"], infos["nearest_detected_obstacle"],
                              infos["decision_information"])

    def act_batch(
        self, position: np.ndarray, nearest_obstacle: np.ndarray, tracking_error: np.ndarray
    ) -> np.ndarray:
        """Orders ``[W, R]`` from estimated positions ``[W, R, 2]``, the distance to the nearest
        detected obstacle ``[W, R]`` and the tracking error norm ``[W, R]``."""
        if self._history is None:
            self._history = np.zeros((self.window + 1, *position.shape))
            self._filled = np.zeros(position.shape[0], dtype=np.int64)
        self._history[self._count % (self.window + 1)] = position
        self._count += 1
        self._filled += 1
        oldest = self._history[self._count % (self.window + 1)]  # window steps ago
        moved = np.sqrt(((position - oldest) ** 2).sum(axis=-1))
        stalled = ((self._filled > self.window)[:, None] & (moved < self.stall_distance)
                   & (tracking_error > self.stall_min_error))
        action = np.where(nearest_obstacle < self.d_safe, self.OT, self.MT)
        return np.where(stalled, self.WT, action)

    def act(self, observations: dict[str, Any], infos: dict[str, dict]) -> dict[str, int]:
        if self._agents is None:  # robots keep their slot when others terminate
            self._agents = list(observations)
        n = len(self._agents)
        pos, near, err = np.zeros((1, n, 2)), np.full((1, n), np.inf), np.zeros((1, n))
        for a in observations:
            i = self._agents.index(a)
            pos[0, i] = infos[a]["estimated_position"]
            near[0, i] = infos[a]["nearest_detected_obstacle"]
            err[0, i] = infos[a]["decision_information"]
        out = self.act_batch(pos, near, err)[0]
        return {a: int(out[self._agents.index(a)]) for a in observations}
