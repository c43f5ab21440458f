"""The human operator protocol: what every human model (and the knowledge base) implements.

The env calls its operator once per step for *all* robots of *all* worlds at once, with a
:class:`Situation` (arrays with the world axis first, ``[W, R, ...]``), and reads back an
:class:`OperatorCommand`:

``status[w, r]`` is one of

* :data:`IDLE` — not involved (the supervisor's priority order runs);
* :data:`DECIDING` — the operator is considering the robot (accumulating evidence); the robot
  is still run by the supervisor, and the decision waiting time is running;
* :data:`HUMAN` — the human drives (the env imposes the ``HT`` stack, human ≻ obstacle) with
  ``reference_position``/``reference_velocity`` as ρ_hd, ρ̇_hd of eq 22;
* :data:`MEMORY` — the knowledge base replays a stored intervention (``KT`` stack).

Handing back is simply answering IDLE again for a robot the operator was driving.

The env only *asks* for robots in distress (``situation.in_distress``: the supervisor chose a
help order such as WT, or the decision information passed the alert level near obstacles), but
an operator may keep driving a robot after its distress ends — it is the operator who decides
when to hand back. An operator answering HUMAN/MEMORY for a robot that is not in distress and
that it was not already driving is ignored (the human only acts when asked).

A model is reset with the scenario, the number of worlds and robots, and one
``np.random.SeedSequence`` per world, from which it must draw all its randomness (world w's
draws must come from ``seeds[w]`` only, so a world behaves the same whatever the number of
worlds). Models may be stateful; ``reset`` clears all state. ``reset_worlds(worlds, seeds)``
resets some worlds only (the vector env's auto-reset); models that support many worlds
implement it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "IDLE",
    "DECIDING",
    "HUMAN",
    "MEMORY",
    "STATUS_NAMES",
    "Situation",
    "OperatorCommand",
    "HumanOperator",
    "HumanModel",
]

IDLE, DECIDING, HUMAN, MEMORY = 0, 1, 2, 3
STATUS_NAMES = ("idle", "deciding", "human", "memory")


@dataclass(frozen=True)
class Situation:
    """What an operator sees at one step. All arrays ``[W, R, ...]`` unless noted."""

    time: np.ndarray  #: [W] simulation time (s)
    dt: float  #: sampling interval (s)
    position: np.ndarray  #: [W, R, 2] estimated robot positions
    velocity: np.ndarray  #: [W, R, 2] estimated robot velocities
    desired_position: np.ndarray  #: [W, R, 2] ρ_md(t)
    desired_velocity: np.ndarray  #: [W, R, 2] ρ̇_md(t)
    decision_information: np.ndarray  #: [W, R] the task tracking error ‖ρ_md − p̂‖ (m)
    in_distress: np.ndarray  #: [W, R] bool: the env asks the operator about this robot
    help_requested: np.ndarray  #: [W, R] bool: the supervisor chose a help order (WT)
    under_control: np.ndarray  #: [W, R] bool: the operator drove this robot at the last step
    obstacle_positions: np.ndarray  #: [O, 2] obstacle centres (static)
    obstacle_visible: np.ndarray  #: [W, R, O] bool: detected and within sensor range
    obstacle_distance: np.ndarray  #: [W, R, O] estimated distances to obstacle centres (m)
    potential: np.ndarray  #: [W, R] eq 10 potential value
    alive: np.ndarray  #: [W, R] bool: robot still running


@dataclass
class OperatorCommand:
    """An operator's answer: ``status`` ``[W, R]`` and the reference it drives with."""

    status: np.ndarray  #: [W, R] int8, IDLE / DECIDING / HUMAN / MEMORY
    reference_position: np.ndarray  #: [W, R, 2] ρ_hd (eq 22)
    reference_velocity: np.ndarray  #: [W, R, 2] ρ̇_hd (eq 22)
    info: dict[str, np.ndarray] = field(default_factory=dict)  #: extra [W, R] arrays for infos

    @classmethod
    def idle(cls, num_worlds: int, num_robots: int) -> OperatorCommand:
        return cls(
            status=np.zeros((num_worlds, num_robots), dtype=np.int8),
            reference_position=np.zeros((num_worlds, num_robots, 2)),
            reference_velocity=np.zeros((num_worlds, num_robots, 2)),
        )


@runtime_checkable
class HumanOperator(Protocol):
    """The operator protocol (see the module docstring)."""

    name: str

    def reset(
        self, scenario: Any, num_worlds: int, num_robots: int,
        seeds: list[np.random.SeedSequence],
    ) -> None: ...

    def step(self, situation: Situation) -> OperatorCommand: ...


def as_world_seeds(seeds: Any, num_worlds: int) -> list[np.random.SeedSequence]:
    """Validate (or build, from an int or None) one SeedSequence per world."""
    if seeds is None or isinstance(seeds, (int, np.integer)):
        root = np.random.SeedSequence(seeds)
        return [root] if num_worlds == 1 else root.spawn(num_worlds)
    seeds = list(seeds)
    if len(seeds) != num_worlds or not all(isinstance(s, np.random.SeedSequence) for s in seeds):
        raise ValueError(f"expected {num_worlds} np.random.SeedSequence (one per world), got "
                         f"{len(seeds)} seeds")
    return seeds


def spawn_each(seeds: list[np.random.SeedSequence], n: int) -> list[list[np.random.SeedSequence]]:
    """``n`` lists of per-world children: ``out[k][w]`` is world w's k-th child."""
    children = [s.spawn(n) for s in seeds]
    return [[c[k] for c in children] for k in range(n)]


class HumanModel:
    """Convenience base class for human models (implements nothing of the decision itself)."""

    name = "human"

    def reset(
        self, scenario: Any, num_worlds: int, num_robots: int,
        seeds: list[np.random.SeedSequence],
    ) -> None:
        self.scenario = scenario
        self.num_worlds, self.num_robots = num_worlds, num_robots
        self.seeds = as_world_seeds(seeds, num_worlds)

    def reset_worlds(self, worlds: np.ndarray, seeds: list[np.random.SeedSequence]) -> None:
        raise NotImplementedError(f"{type(self).__name__} does not support per-world resets")

    def step(self, situation: Situation) -> OperatorCommand:  # pragma: no cover - abstract
        raise NotImplementedError
