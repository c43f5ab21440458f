"""Episode metrics of the paper's Table 2, per robot and in total."""

from __future__ import annotations

from typing import Any

import numpy as np

from hmrcs_marl.metrics import METRIC_KEYS

__all__ = ["METRIC_KEYS", "episode_total", "summarize", "PAPER_TABLE2"]

#: The paper's Table 2 (simulation): FSA vs RLTS with memory.
PAPER_TABLE2 = {
    "FSA": {"switch_hz": 2.63, "switches": 28, "interventions": 2, "reloads": 0,
            "waiting_s": 17.26},
    "RLTS": {"switch_hz": 0.19, "switches": 4, "interventions": 1, "reloads": 1,
             "waiting_s": 3.75},
}


def episode_total(robots: dict[str, dict[str, Any]], duration_s: float) -> dict[str, Any]:
    """Sum the counts over robots; distances and errors take the min / mean / max."""
    vals = list(robots.values())
    switches = sum(r["switches"] for r in vals)
    times = [r["time_to_target"] for r in vals]
    return {
        "switches": switches,
        "switch_hz": switches / duration_s if duration_s > 0 else 0.0,
        "interventions": sum(r["interventions"] for r in vals),
        "reloads": sum(r["reloads"] for r in vals),
        "failed_reloads": sum(r["failed_reloads"] for r in vals),
        "waiting_s": float(sum(r["waiting_s"] for r in vals)),
        "collisions": sum(r["collisions"] for r in vals),
        "min_obstacle_distance": float(min(r["min_obstacle_distance"] for r in vals)),
        "mean_tracking_error": float(np.mean([r["mean_tracking_error"] for r in vals])),
        "max_tracking_error": float(max(r["max_tracking_error"] for r in vals)),
        "time_to_target": None if any(t is None for t in times) else float(max(times)),
    }


def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean of each total metric over episodes (None where an episode has None)."""
    out: dict[str, Any] = {}
    for key in METRIC_KEYS:
        vals = [e["total"][key] for e in episodes]
        out[key] = None if any(v is None for v in vals) else float(np.mean(vals))
    return out
