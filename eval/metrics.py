"""Episode metrics of the paper's Table 2, per robot and in total (the metrics and how each
combines its robots: :data:`hmrcs_marl.metrics.METRICS`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from hmrcs_marl.metrics import METRIC_KEYS, METRICS

__all__ = ["METRIC_KEYS", "METRICS", "episode_total", "summarize", "format_value",
           "PAPER_TABLE2"]

#: The paper's Table 2 (simulation): FSA vs RLTS with memory.
PAPER_TABLE2 = {
    "FSA": {"switch_hz": 2.63, "switches": 28, "interventions": 2, "reloads": 0,
            "waiting_s": 17.26},
    "RLTS": {"switch_hz": 0.19, "switches": 4, "interventions": 1, "reloads": 1,
             "waiting_s": 3.75},
}


def _aggregate(how: str, vals: list[Any]) -> Any:
    """Combine the robots' values of one metric (``how``: see ``hmrcs_marl.metrics``)."""
    if how == "sum":
        total = sum(vals)
        return float(total) if any(isinstance(v, float) for v in vals) else total
    if any(v is None for v in vals):
        return None
    if how == "mean":
        return float(np.mean(vals))
    return float(min(vals) if how == "min" else max(vals))


def episode_total(robots: dict[str, dict[str, Any]], duration_s: float) -> dict[str, Any]:
    """The episode's total of each metric, as :data:`~hmrcs_marl.metrics.METRICS` declares
    it: counts and times summed over robots, distances and errors their min / mean / max,
    rates the total per second of episode."""
    vals = list(robots.values())
    out: dict[str, Any] = {}
    for m in METRICS:
        if m.aggregate != "rate":
            out[m.name] = _aggregate(m.aggregate, [r[m.name] for r in vals])
    for m in METRICS:
        if m.aggregate == "rate":
            out[m.name] = out[m.rate_of] / duration_s if duration_s > 0 else 0.0
    return {key: out[key] for key in METRIC_KEYS}


def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean of each total metric over episodes (None where an episode has None)."""
    out: dict[str, Any] = {}
    for key in METRIC_KEYS:
        vals = [e["total"][key] for e in episodes]
        out[key] = None if any(v is None for v in vals) else float(np.mean(vals))
    return out


def format_value(v: Any) -> str:
    """A metric's value in a text table: ``-`` for None, floats with two decimals."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)
