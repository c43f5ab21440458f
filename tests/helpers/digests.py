"""The digests of ``tests/test_step_bit_for_bit.py`` for other bit-for-bit tests (that file
stays exactly as pinned, so what its neighbours need is copied here): :class:`Digest`, the
sha256 of a stream of env outputs; :data:`COMPONENTS`, what is hashed; :func:`step_header`, a
trace header without the scenario's description; :class:`ReplayingOperator`, a cheap
knowledge-base-like operator."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from hmrcs_marl.human_models.base import DECIDING, HUMAN, IDLE, MEMORY, OperatorCommand


class Digest:
    """sha256 of a stream of env outputs: dicts (keys in order), arrays (dtype, shape, bytes),
    Python scalars (type and repr: a float's repr is its exact value)."""

    def __init__(self) -> None:
        self.h = hashlib.sha256()

    def feed(self, x: Any) -> None:
        if isinstance(x, dict):
            self.h.update(b"{")
            for k, v in x.items():
                self.h.update(repr(k).encode())
                self.feed(v)
            self.h.update(b"}")
        elif isinstance(x, (list, tuple)):
            self.h.update(b"[")
            for v in x:
                self.feed(v)
            self.h.update(b"]")
        elif isinstance(x, np.ndarray):
            self.h.update(f"{x.dtype.str}{x.shape}".encode())
            self.h.update(np.ascontiguousarray(x).tobytes())
        else:
            self.h.update(f"{type(x).__name__}:{x!r};".encode())

    def hex(self) -> str:
        return self.h.hexdigest()[:16]


#: What the digests hash, one digest each.
COMPONENTS = ("obs", "rewards", "dones", "infos", "state", "metrics", "trace")

#: Header entries that describe the scenario, not the episode: they change when the scenario
#: format gains a field (its hash is pinned by test_scenario_validation), so they are left out.
SCENARIO_HEADER = ("scenario_config", "scenario_hash")


def step_header(trace: Any) -> dict[str, Any]:
    """A trace's header without the entries that describe the scenario."""
    return {k: v for k, v in trace.header.items() if k not in SCENARIO_HEADER}


class ReplayingOperator:
    """A knowledge-base-like operator (cheap, no LSTM): it drives a robot in distress from
    memory (MEMORY, the KT stack) towards the desired point for 40 steps, then hands back;
    every third reload reports ``failed_reload`` and the human (HUMAN) drives instead. Its
    answers cover the engine's memory and failed-reload paths."""

    name = "replaying"

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        self.left = np.zeros((num_worlds, num_robots), dtype=np.int64)  # steps left driving
        self.kind = np.zeros((num_worlds, num_robots), dtype=np.int8)
        self.reloads = 0

    def reset_worlds(self, worlds, seeds) -> None:
        self.left[worlds] = 0
        self.kind[worlds] = 0

    def step(self, s) -> OperatorCommand:
        start = s.in_distress & s.alive & (self.left == 0)
        failed = np.zeros(start.shape, dtype=bool)
        for w, r in zip(*np.nonzero(start)):  # (rare: one entry per take-over)
            self.reloads += 1
            failed[w, r] = self.reloads % 3 == 0
            self.kind[w, r] = HUMAN if failed[w, r] else MEMORY
        self.left = np.where(start, 40, np.maximum(self.left - 1, 0))
        driving = self.left > 0
        status = np.where(driving, self.kind, np.where(s.in_distress, DECIDING, IDLE))
        aim = s.desired_position - s.position
        return OperatorCommand(status=status.astype(np.int8),
                               reference_position=s.position.copy(),
                               reference_velocity=np.where(driving[..., None], 0.5 * aim, 0.0),
                               info={"failed_reload": failed,
                                     "replay_steps_left": self.left.astype(float)})
