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

The protocol is ``name`` and two methods:

* ``reset(scenario, num_worlds, num_robots, seeds)`` — ``seeds`` holds one
  ``np.random.SeedSequence`` per world. A model draws all its randomness from them: world w's
  draws come from ``seeds[w]`` only, so a world behaves the same whatever the number of
  worlds. Models may be stateful; ``reset`` clears all state.
* ``step(situation) -> OperatorCommand`` — batched over ``[worlds, robots]``.

Optional: ``initial_info()`` — the ``info`` arrays (``[W, R]``) the operator reports, as they
read after ``reset`` and before the first step: the same keys, dtypes and shapes as every
``step``'s ``OperatorCommand.info`` (e.g. ``ddm_evidence`` 0, ``queued`` False). The env's infos
at reset carry them, so that a trainer that builds its specs from the reset's infos (TorchRL)
finds every key of the steps (:func:`initial_info`; a model without it reports none at reset).

Optional: ``reset_worlds(worlds, seeds)`` resets some worlds only, each from its own
SeedSequence (the vector env's auto-reset). A model without it still runs everywhere: the
env gives it :class:`PerWorldCopies` (see :func:`with_world_resets`). With one world that is
the model itself, and resetting world 0 is ``reset(scenario, 1, num_robots, seeds)``. With
W > 1 worlds each world gets its own deep copy of the model, reset with one world and its
own seed, and stepped on its own slice of the situation. That is exact for any model that
follows the rule above (a world's behaviour depends on its own seed only), but costs one
Python call per world and step: a batched model implements ``reset_worlds`` for speed. A
model that cannot be deep-copied gets a ``TypeError`` naming ``reset_worlds`` at its first
reset with W > 1.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields, replace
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
    "PerWorldCopies",
    "with_world_resets",
    "initial_info",
    "merge_info",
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
    #: [W, R, O] bool: detected and within sensor range. With the spatial index ([sensing]
    #: index = "grid") this and obstacle_distance are :class:`hmrcs_marl.world.PairView`
    #: objects: indexing the world and robot axes computes only the rows selected; numpy,
    #: operators and ndarray methods see the whole array
    obstacle_visible: np.ndarray
    obstacle_distance: np.ndarray  #: [W, R, O] estimated distances to obstacle centres (m)
    potential: np.ndarray  #: [W, R] eq 10 potential value
    alive: np.ndarray  #: [W, R] bool: robot still running
    #: [W, R] the nearest visible obstacle's estimated distance (m; inf: none), the minimum of
    #: ``obstacle_distance`` over ``obstacle_visible`` (None: compute it from them)
    nearest_visible_obstacle: np.ndarray | None = None
    #: [W, R] bool: the robot collided and stands still until an operator resets it
    #: (``episode.hard_reset_time``: taking it over as HUMAN for that long); None: no resets
    awaiting_reset: np.ndarray | None = None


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
        """Reset some worlds only. The default is exact for one world only (it resets the
        model); a subclass that batches many worlds overrides it. The env runs a subclass
        that does not override it as :class:`PerWorldCopies` (see the module docstring)."""
        if self.num_worlds != 1:
            raise NotImplementedError(
                f"{type(self).__name__} does not implement reset_worlds(worlds, seeds) for "
                f"{self.num_worlds} worlds: wrap it in with_world_resets()")
        self.reset(self.scenario, 1, self.num_robots, list(seeds))

    def step(self, situation: Situation) -> OperatorCommand:  # pragma: no cover - abstract
        raise NotImplementedError

    def initial_info(self) -> dict[str, np.ndarray]:
        """The info arrays before the first step (module docstring): none by default."""
        return {}


def initial_info(operator: Any) -> dict[str, np.ndarray]:
    """``operator.initial_info()`` (the info arrays ``[W, R]`` it reports, as they read before
    its first step), or ``{}`` for an operator without it."""
    method = getattr(operator, "initial_info", None)
    return dict(method()) if callable(method) else {}


def merge_info(parts: list[dict[str, Any]], axis: int) -> dict[str, np.ndarray]:
    """The info arrays of several operators' answers joined along ``axis`` (0: worlds, one
    answer per world; each key in the order first seen); a key one answer lacks reads 0 there
    (its dtype and shape from an answer that has it)."""
    keys = dict.fromkeys(k for p in parts for k in p)
    info = {}
    for k in keys:
        like = next(np.asarray(p[k]) for p in parts if k in p)
        info[k] = np.concatenate([np.asarray(p[k]) if k in p else np.zeros_like(like)
                                  for p in parts], axis=axis)
    return info


def _has_own_reset_worlds(model: Any) -> bool:
    """Whether ``model`` implements ``reset_worlds`` for many worlds (HumanModel's default
    covers one world only)."""
    method = getattr(type(model), "reset_worlds", None)
    return method is not None and method is not HumanModel.reset_worlds


def with_world_resets(model: Any) -> Any:
    """``model`` if it implements ``reset_worlds``, else ``PerWorldCopies(model)``."""
    return model if _has_own_reset_worlds(model) else PerWorldCopies(model)


#: Situation fields without a world axis (the rest are sliced per world).
_STATIC_FIELDS = ("dt", "obstacle_positions")


class PerWorldCopies:
    """A model without ``reset_worlds``, run as one independent copy per world.

    One world: the model itself; ``reset_worlds`` resets it. W > 1 worlds: world w runs
    copy w (the model itself for w = 0, deep copies for the others), reset with one world
    and ``seeds[w]``, stepped on ``situation[w]``; ``reset_worlds`` resets only those copies.
    Exact for any model whose world w depends only on ``seeds[w]`` (the protocol's rule).
    """

    def __init__(self, model: Any):
        self.model = model
        self.name = getattr(model, "name", type(model).__name__)
        self.models: list[Any] = [model]

    def reset(self, scenario: Any, num_worlds: int, num_robots: int,
              seeds: list[np.random.SeedSequence]) -> None:
        self.scenario, self.num_robots = scenario, num_robots
        seeds = as_world_seeds(seeds, num_worlds)
        if len(self.models) != num_worlds:
            self.models = [self.model] + [self._copy() for _ in range(num_worlds - 1)]
        if num_worlds == 1:
            self.model.reset(scenario, 1, num_robots, seeds)
            return
        for m, s in zip(self.models, seeds):
            m.reset(scenario, 1, num_robots, [s])

    def _copy(self) -> Any:
        try:
            return copy.deepcopy(self.model)
        except Exception as err:
            raise TypeError(
                f"operator {self.name!r}: has no reset_worlds(worlds, seeds), which many worlds "
                f"with auto-reset need, and cannot be copied once per world ({err}): implement "
                "reset_worlds") from err

    def reset_worlds(self, worlds: np.ndarray, seeds: list[np.random.SeedSequence]) -> None:
        for w, s in zip(np.atleast_1d(worlds), seeds):
            self.models[int(w)].reset(self.scenario, 1, self.num_robots, [s])

    def step(self, situation: Situation) -> OperatorCommand:
        if len(self.models) == 1:
            return self.model.step(situation)
        cmds = []
        for w, m in enumerate(self.models):
            cut = {f.name: getattr(situation, f.name)[w:w + 1] for f in fields(situation)
                   if f.name not in _STATIC_FIELDS and getattr(situation, f.name) is not None}
            cmd = m.step(replace(situation, **cut))
            if not isinstance(cmd, OperatorCommand):
                raise TypeError(f"operator {self.name!r}: step() must return an "
                                f"OperatorCommand, got {type(cmd).__name__}")
            cmds.append(cmd)
        info = merge_info([c.info for c in cmds], axis=0)
        return OperatorCommand(
            status=np.concatenate([np.asarray(c.status) for c in cmds]),
            reference_position=np.concatenate([np.asarray(c.reference_position) for c in cmds]),
            reference_velocity=np.concatenate([np.asarray(c.reference_velocity) for c in cmds]),
            info=info)

    def initial_info(self) -> dict[str, np.ndarray]:
        if len(self.models) == 1:
            return initial_info(self.model)
        return merge_info([initial_info(m) for m in self.models], axis=0)

    def __getattr__(self, key: str) -> Any:  # the model's own attributes (e.g. its events)
        if key == "model":
            raise AttributeError(key)
        return getattr(self.model, key)
