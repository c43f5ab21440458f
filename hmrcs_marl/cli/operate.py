"""``hmrcs operate``: its flags (one per :class:`~hmrcs_marl.eval.operate.OperateConfig` field)
and what it prints; the session itself is :func:`hmrcs_marl.eval.operate.operate`."""

from __future__ import annotations

import argparse
import logging
import sys
import webbrowser

from hmrcs_marl.cli.common import (
    add_dataclass_flags,
    dataclass_values,
    metric_table,
    strict_json,
)
from hmrcs_marl.eval import operate as operate_session
from hmrcs_marl.eval.operate import OperateConfig


# ---------------------------------------------------------------------- the command line
def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs operate`` on the ``hmrcs`` subparsers: one flag per
    :class:`OperateConfig` field."""
    p = sub.add_parser("operate", help="be the operator: a browser console where you watch "
                                       "the robots, take one over and drive it",
                       description=operate_session.__doc__.split("\n")[0].replace("``", ""))
    add_dataclass_flags(p, OperateConfig, switches=True,
                        metavars={"kb": "FILE", "record": "FILE", "trace": "FILE"})
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = OperateConfig(**dataclass_values(args, OperateConfig))
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("hmrcs operate: %(message)s"))
    logger = logging.getLogger("hmrcs_marl.operate")
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)

    def on_url(url: str) -> None:  # (on stderr: stdout holds the result, with --json or not)
        print(f"hmrcs operate: the console is at {url}", file=sys.stderr, flush=True)
        print("hmrcs operate: press Space on the page to start; Ctrl-C here stops the run",
              file=sys.stderr, flush=True)
        if not config.no_browser:
            webbrowser.open(url)

    result = operate_session.operate(config, on_url)
    if result.get("interrupted"):
        t = result.get("console", {}).get("t_s")
        where = f" at t = {t:.2f} s" if t is not None else ""
        print(f"hmrcs operate: interrupted{where}; the recording and the knowledge base are "
              "closed", file=sys.stderr)
        if "episodes" not in result:
            return 130
    print(strict_json(result) if config.json else metric_table(result))
    if not config.json:
        timing = result["console"]
        print(f"console: step p99 {_ms(timing['step_ms']['p99'])}, the tick beside the step "
              f"p99 {_ms(timing['tick_overhead_ms']['p99'])} (its state message p99 "
              f"{_ms(timing['state_ms']['p99'])}), input → step p99 "
              f"{_ms(timing['input_to_step_ms']['p99'])}, "
              f"{timing['rejected_messages']} message(s) rejected")
    return 130 if result.get("interrupted") else 0


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} ms"
