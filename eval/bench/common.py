"""What every benchmark shares: :data:`GOALS`, the one table of goals that both the printouts
and the docs read (docs/benchmarks.md; a test checks that they agree), and
:func:`require_peer`, the one-line error when a peer or torch is not installed.

A goal compares one measured number with a bound: ``GOALS["env"].text`` is
``"goal >= 3x"`` and ``GOALS["env"].met(3.4)`` is True.
"""

from __future__ import annotations

import importlib
import operator
from dataclasses import dataclass

from hmrcs_marl.agents.base import MissingExtraError, require_rl

__all__ = ["Goal", "GOALS", "require_peer", "measurement"]

_OPS = {">=": operator.ge, "<=": operator.le, "<": operator.lt}
_SYMBOLS = {">=": "≥", "<=": "≤", "<": "<"}


@dataclass(frozen=True)
class Goal:
    """One benchmark's goal: ``measure`` (what is compared) ``op`` ``bound`` (in ``unit``)."""

    benchmark: str  # the hmrcs bench command that measures it
    measure: str
    op: str
    bound: float
    unit: str  # "x" (a ratio against the peer), "ms", "s", "%"

    @property
    def text(self) -> str:
        """``goal >= 3x``, ``goal p99 < 1 ms``: how the printouts state it."""
        sign = "+" if self.unit == "%" else ""
        space = "" if self.unit == "x" else " "
        return f"goal {self.op} {sign}{self.bound:g}{space}{self.unit}"

    @property
    def cell(self) -> str:
        """``≥ 3×``, ``< 1 ms``: how the docs' benchmark tables state it (their "goal" column
        joins a row's goals with "; "; tests/test_docs.py checks each is one of these)."""
        sign = "+" if self.unit == "%" else ""
        unit = "×" if self.unit == "x" else f" {self.unit}"
        return f"{_SYMBOLS[self.op]} {sign}{self.bound:g}{unit}"

    def met(self, value: float) -> bool:
        """Whether a measured ``value`` meets the goal."""
        return bool(_OPS[self.op](value, self.bound))


#: Every benchmark's goals, by key; ``hmrcs bench NAME`` prints each beside its measurement.
GOALS: dict[str, Goal] = {
    "env": Goal("env", "hmrcs_v0 / MPE simple_spread_v4, steps per second", ">=", 3, "x"),
    "vector": Goal("vector", "HMRCSVectorEnv / VMAS navigation, world-robot steps/s at "
                   "B = 1024", ">=", 10, "x"),
    "torchrl": Goal("torchrl", "HMRCSTorchRLEnv through a TorchRL collector / the raw "
                    "HMRCSVectorEnv, frames/s at B = 64", ">=", 0.5, "x"),
    "torchrl_vmas": Goal("torchrl", "HMRCSTorchRLEnv / VMAS navigation's VmasEnv, the same "
                         "collector, frames/s at B = 64", ">=", 1, "x"),
    "dqn": Goal("dqn", "batched dueling DQNs / 3 networks in a loop, gradient steps/s", ">=",
                2, "x"),
    "dqn_act": Goal("dqn", "act() for all robots, p99", "<", 1, "ms"),
    "dqn_cartpole": Goal("dqn", "agents.learn / a plain torch DQN on CartPole-v1, steps/s",
                         ">=", 1, "x"),
    "train": Goal("train", "training the shipped checkpoint from scratch, wall time", "<=",
                  600, "s"),
    "train_switches": Goal("train", "the trained RLTS's switches / the FSA's (DDM human)",
                           "<=", 0.25, "x"),
    "kb_match": Goal("kb", "matching one situation among 10 000 memories, p99", "<", 1, "ms"),
    "kb_train": Goal("kb", "the LSTM's training after one intervention", "<", 10, "s"),
    "kb_reload": Goal("kb", "the reload's control per step, p99", "<", 0.5, "ms"),
    "trace": Goal("trace", "recording a trace: the step's overhead", "<=", 20, "%"),
    "sweep_local": Goal("sweep", "local backend, 2 workers / 1 worker, tasks/s", ">=", 1.8,
                        "x"),
    "sweep_ray": Goal("sweep", "ray / local, 2 workers each, tasks/s", ">=", 0.8, "x"),
    "fleet": Goal("fleet", "cost per world-robot step at 100 and 1 000 robots / paper_sim's",
                  "<=", 2, "x"),
}


#: A peer's module → the package that provides it (in the ``[dev]`` extra).
PEERS = {"mpe2": "mpe2", "vmas": "vmas"}


def require_peer(what: str, *modules: str) -> None:
    """Import what benchmark ``what`` needs, or say in one line which install gives it."""
    require_rl(f"hmrcs bench {what}", tuple(m for m in modules if m not in PEERS))
    for module in (m for m in modules if m in PEERS):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
            raise MissingExtraError(
                f"hmrcs bench {what} measures against {PEERS[module]}: pip install "
                f"'hmrcs-marl[dev]'") from err


def measurement(quick_kwargs: dict, quick: bool, steps: int | None) -> dict:
    """A measurement's keyword arguments: its ``--quick`` ones when ``quick``, then ``steps``
    (``--steps N``) over them when given."""
    return {**(quick_kwargs if quick else {}), **({"steps": steps} if steps else {})}
