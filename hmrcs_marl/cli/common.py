"""What every ``hmrcs`` command shares (torch-free: importing it imports no optional extra).

* :func:`strict_json` — a result as strict JSON (a value that is not a finite number is
  ``null``), what ``--json`` prints;
* :func:`metric_table` — an evaluation result as text, one column per Table 2 metric.
"""

from __future__ import annotations

import json

from hmrcs_marl.eval.metrics import format_value
from hmrcs_marl.eval.runner import strict_json_data
from hmrcs_marl.metrics import METRIC_KEYS

__all__ = ["strict_json", "metric_table", "format_metric"]


def metric_table(result: dict) -> str:
    """The eval result as text: one column per metric (``METRIC_KEYS``), full names."""
    widths = [max(len(k), 7) for k in METRIC_KEYS]

    def line(seed, robot, row) -> str:
        return f"{seed:>4} {robot:<8} " + " ".join(
            f"{format_metric(row[k]):>{w}}" for k, w in zip(METRIC_KEYS, widths))

    lines = [f"scenario={result['scenario']} supervisor={result['supervisor']} "
             f"human={result['human']}", line("seed", "robot", {k: k for k in METRIC_KEYS})]
    for ep in result["episodes"]:
        for name, row in [*ep["robots"].items(), ("total", ep["total"])]:
            lines.append(line(ep["seed"], name, row))
    lines.append(line("mean", "total", result["summary"]))
    return "\n".join(lines)


def format_metric(v) -> str:
    return format_value(v)


def strict_json(data) -> str:
    """Strict JSON: a number that is not finite (a missing distance) is ``null``."""
    return json.dumps(strict_json_data(data), indent=2, allow_nan=False)
