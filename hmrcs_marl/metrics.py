"""Per-robot episode counters (paper Table 2 primitives), batched over ``[worlds, robots]``.

``eval/`` turns them into the Table 2 rows; the env reports them in ``infos``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EpisodeCounters", "METRIC_KEYS"]

#: Keys of one robot's (or one episode's total) metrics, as ``hmrcs eval --json`` writes them.
METRIC_KEYS = (
    "switches",
    "switch_hz",
    "interventions",
    "reloads",
    "failed_reloads",
    "waiting_s",
    "collisions",
    "min_obstacle_distance",
    "mean_tracking_error",
    "max_tracking_error",
    "time_to_target",
)


class EpisodeCounters:
    """Counters for W worlds × R robots, reset per world."""

    def __init__(self, num_worlds: int, num_robots: int):
        shape = (num_worlds, num_robots)
        self.shape = shape
        self.switches = np.zeros(shape, dtype=np.int64)
        self.interventions = np.zeros(shape, dtype=np.int64)
        self.reloads = np.zeros(shape, dtype=np.int64)
        self.failed_reloads = np.zeros(shape, dtype=np.int64)
        self.waiting_s = np.zeros(shape)
        self.waits: list[list[list[float]]] = [[[] for _ in range(num_robots)]
                                               for _ in range(num_worlds)]
        self.collisions = np.zeros(shape, dtype=np.int64)
        self.min_obstacle_distance = np.full(shape, np.inf)
        self.tracking_error_sum = np.zeros(shape)
        self.max_tracking_error = np.zeros(shape)
        self.steps = np.zeros(shape, dtype=np.int64)
        self.time_to_target = np.full(shape, np.nan)

    def reset(self, worlds: np.ndarray) -> None:
        for name in ("switches", "interventions", "reloads", "failed_reloads", "waiting_s",
                     "collisions", "tracking_error_sum", "max_tracking_error", "steps"):
            getattr(self, name)[worlds] = 0
        self.min_obstacle_distance[worlds] = np.inf
        self.time_to_target[worlds] = np.nan
        for w in np.atleast_1d(worlds):
            self.waits[w] = [[] for _ in range(self.shape[1])]

    def robot_metrics(self, w: int, r: int, dt: float) -> dict[str, float | int | None]:
        """One robot's metrics (``METRIC_KEYS``) for world ``w``."""
        steps = int(self.steps[w, r])
        duration = steps * dt
        ttt = self.time_to_target[w, r]
        return {
            "switches": int(self.switches[w, r]),
            # switches per second of episode
            "switch_hz": float(self.switches[w, r] / duration) if duration > 0 else 0.0,
            "interventions": int(self.interventions[w, r]),
            "reloads": int(self.reloads[w, r]),
            "failed_reloads": int(self.failed_reloads[w, r]),
            "waiting_s": float(self.waiting_s[w, r]),
            "collisions": int(self.collisions[w, r]),
            "min_obstacle_distance": float(self.min_obstacle_distance[w, r]),
            "mean_tracking_error": float(self.tracking_error_sum[w, r] / max(steps, 1)),
            "max_tracking_error": float(self.max_tracking_error[w, r]),
            "time_to_target": None if np.isnan(ttt) else float(ttt),
        }
