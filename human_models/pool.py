"""A pool of human operators for a fleet: k people, N robots, a policy that picks who is next.

:class:`OperatorPool` ``(k, model, policy)`` runs ``k`` operators for the robots of each world.
Each operator attends to one robot at a time; the robots in distress that no operator attends
to wait in the queue (their status is DECIDING, and the env's decision waiting time, measured
from each robot's own distress onset, includes that wait). Whenever an operator is free, the
**allocation policy** ranks the waiting robots and the free operators take the first ones.
``k = 1`` with ``policy="fifo"`` is :class:`~.operators.SharedOperator`, bit for bit (tested).

The people themselves are one batched human model (``"ddm"``, ``"scripted"``, any registered
name or object): its per-robot decision and control run for the robots an operator attends to,
and only for those — the model's state is per robot, so k people with the same model are that
model seen through k "windows". An operator stays with a robot while it needs them (the model
drives it, or it is still in distress) and is then free again.

Minimum intervention time (``min_intervention_s``, the fleet-learning benchmark's *t_T*): an
operator who takes a robot over is busy for at least that long after the take-over, even if
they hand the robot back earlier — the switching cost of a real person.

Allocation policies (``policy=``; ``ALLOCATION_POLICIES``, or a package's entry point in the
group ``hmrcs_marl.allocation_policies``, or any object with ``reset`` and ``rank``):

=================  ==========================================================================
``fifo``           first come, first served (ties: the lower robot index) — the default
``random``         a uniformly random waiting robot (one generator per world)
``most_urgent``    the fleet-learning benchmark's constraint, uncertainty, risk priority:
                   robots breaching d_safe first, then (given an ``uncertainty``, e.g.
                   :func:`q_gap_uncertainty` of a DQN supervisor) the least sure, then
                   the smallest margin to d_safe (min obstacle distance − d_safe), then
                   the highest potential (eq 10), then the longest wait
=================  ==========================================================================

A policy's ``rank(situation, queued_since)`` returns sort keys ``[W, R]`` (a tuple of them,
most significant first; lower goes first); the pool breaks remaining ties by robot index.

Fleet metrics (per world, since the last reset; :meth:`OperatorPool.fleet_metrics`), named as
the interactive fleet-learning benchmark names them where they match:

=========================  =================================================================
``human_actions``          operator-steps spent driving a robot (HT or KT) or resetting one
``operator_switches``      times an operator started attending a robot other than their last
``operator_idle_s``        Σ over operators of the time free (no robot, not held by the
                           minimum intervention time) (s)
``robot_idle_s``           Σ over robots of the time waiting in the queue (s)
``queue_length_mean``      mean number of robots waiting, over the steps
``queue_length_max``       the longest queue
``constraint_violations``  robot-steps closer than d_safe to an obstacle centre (a robot
                           waiting for its hard reset: the first step only)
``hard_resets``            robots that collided and were reset by an operator
=========================  =================================================================

Beside them an episode (``hmrcs eval --json``'s ``"fleet"``, :func:`fleet_episode_metrics`)
reports ``task_successes`` (robots that reached their target) and the benchmark's *return on
human effort*, ``return_on_human_effort`` = task successes / human actions.

A scenario asks for a pool in its ``[operators]`` section (``count``, ``policy``,
``min_intervention_time``; :func:`with_operators`), so ``hmrcs eval`` and ``hmrcs sweep`` can
vary the number of people and the policy like any scenario field (``"operators.count" = [1,
2, 4]``).

Hard resets (the benchmark's *t_R*): with ``[episode] hard_reset_time`` > 0, a robot that
collides is not terminated (the paper's rule) but stands still, in distress, until an operator
has spent that time on it; then it stands again where it last stood safe. The pool
gives such robots to free operators before any other (whatever the policy), and the operator
resets it (HUMAN, holding it in place) without asking their model; the steps count as human
actions. A reset is one job: once it is done the operator is free, and the robot, if it still
needs help, queues again at the back.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hmrcs_marl.human_models.base import (
    DECIDING,
    HUMAN,
    IDLE,
    MEMORY,
    HumanModel,
    OperatorCommand,
    Situation,
    initial_info,
    spawn_each,
    with_world_resets,
)
from hmrcs_marl.streams import WorldStreams

__all__ = ["OperatorPool", "AllocationPolicy", "FIFO", "RandomAllocation", "MostUrgent",
           "ALLOCATION_POLICIES", "POLICY_ENTRY_POINT_GROUP", "make_policy", "FLEET_METRICS",
           "with_operators", "find_pool", "fleet_episode_metrics", "q_gap_uncertainty",
           "OwnOperatorResets"]

#: Entry-point group through which packages register allocation policies.
POLICY_ENTRY_POINT_GROUP = "hmrcs_marl.allocation_policies"

#: The pool's per-episode metrics (name → what it counts); the module docstring's table.
FLEET_METRICS = {
    "human_actions": "operator-steps spent driving a robot (HT or KT) or resetting one",
    "operator_switches": "times an operator started attending a robot other than their last",
    "operator_idle_s": "time operators were free (no robot, not held by the minimum "
                       "intervention time), summed over operators (s)",
    "robot_idle_s": "time robots waited in the queue, summed over robots (s)",
    "queue_length_mean": "mean number of robots waiting, over the steps",
    "queue_length_max": "the longest queue",
    "constraint_violations": "robot-steps closer than d_safe to an obstacle centre (a robot "
                             "waiting for its hard reset: the first step only)",
    "hard_resets": "robots that collided and were reset by an operator "
                   "(episode.hard_reset_time)",
}


@runtime_checkable
class AllocationPolicy(Protocol):
    """Which waiting robot a free operator takes next (see the module docstring)."""

    name: str

    def reset(self, scenario: Any, num_worlds: int, num_robots: int,
              seeds: list[np.random.SeedSequence]) -> None: ...

    def reset_worlds(self, worlds: np.ndarray, seeds: list[np.random.SeedSequence]) -> None: ...

    def rank(self, s: Situation, queued_since: np.ndarray) -> tuple[np.ndarray, ...]: ...


class FIFO:
    """First come, first served: the robot waiting longest (its ``queued_since`` is least)."""

    name = "fifo"

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        pass

    def reset_worlds(self, worlds, seeds) -> None:
        pass

    def rank(self, s, queued_since):
        return (queued_since,)


class RandomAllocation:
    """A uniformly random waiting robot; world w draws from its own generator."""

    name = "random"

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        self.streams = WorldStreams(num_worlds, num_robots, 0, 1)
        self.streams.reset(np.arange(num_worlds), [np.random.default_rng(s) for s in seeds])

    def reset_worlds(self, worlds, seeds) -> None:
        self.streams.reset(worlds, [np.random.default_rng(s) for s in seeds])

    def rank(self, s, queued_since):
        return (self.streams.next()[1][..., 0],)  # [W, R] uniform


class MostUrgent:
    """Constraint violation, then (where the supervisor has one) its uncertainty, then risk:
    breaching d_safe first, then the most uncertain, then the least margin to d_safe, then the
    highest potential, then the longest wait (module docstring).

    Args:
        uncertainty: ``uncertainty(situation) -> [W, R]``, higher = less sure (e.g.
            :func:`q_gap_uncertainty` of a DQN supervisor); None: no uncertainty key (the
            env does not see the supervisor, which acts outside it).
    """

    name = "most_urgent"

    def __init__(self, uncertainty: Any = None):
        self.uncertainty = uncertainty

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        self.d_safe = float(scenario.safety.d_safe)

    def reset_worlds(self, worlds, seeds) -> None:
        pass

    def rank(self, s, queued_since):
        margin = _nearest_obstacle(s) - self.d_safe  # [W, R] m (inf: nothing in view)
        if self.uncertainty is None:
            return (~(margin < 0), margin, -s.potential, queued_since)
        unsure = np.asarray(self.uncertainty(s), dtype=float)
        if unsure.shape != margin.shape:
            raise ValueError(f"MostUrgent: uncertainty: expected shape {margin.shape} [W, R], "
                             f"got {unsure.shape}")
        return (~(margin < 0), -unsure, margin, -s.potential, queued_since)


def q_gap_uncertainty(supervisor: Any, env: Any) -> Any:
    """A DQN supervisor's uncertainty for :class:`MostUrgent`: minus the gap between its two
    best Q values at the env's current observations (``[W, R]``, at most 0; 0 when two
    orders look equally good). ``supervisor``: an object with ``q_values(obs [W, R, D]) ->
    [W, R, A]`` (:class:`hmrcs_marl.agents.dqn.DQNAgents`); ``env``: the env (``hmrcs_v0`` or
    the vector env) whose ``engine`` writes the observations."""

    def uncertainty(s: Situation) -> np.ndarray:
        engine = getattr(env, "unwrapped", env).engine
        q = np.asarray(supervisor.q_values(engine.observations()))
        top = np.sort(q, axis=-1)
        return top[..., -2] - top[..., -1]

    return uncertainty


#: The built-in allocation policies by name.
ALLOCATION_POLICIES: dict[str, type] = {"fifo": FIFO, "random": RandomAllocation,
                                        "most_urgent": MostUrgent}


def make_policy(spec: str | AllocationPolicy) -> AllocationPolicy:
    """An allocation policy from a name (built-in or an entry point) or an object."""
    if not isinstance(spec, str):
        if not isinstance(spec, AllocationPolicy):
            raise TypeError(f"OperatorPool: policy: expected a name or an object with name, "
                            f"reset, reset_worlds and rank; got {type(spec).__name__}")
        return spec
    known: dict[str, Any] = dict(ALLOCATION_POLICIES)
    for ep in importlib.metadata.entry_points(group=POLICY_ENTRY_POINT_GROUP):
        known.setdefault(ep.name, ep)
    if spec not in known:
        raise ValueError(f"OperatorPool: policy: unknown {spec!r} (expected one of "
                         f"{', '.join(known)})")
    factory = known[spec]
    if hasattr(factory, "load") and not isinstance(factory, type):  # an entry point
        factory = factory.load()
    return factory()


def _nearest_obstacle(s: Situation) -> np.ndarray:
    """Distance from each robot to its nearest visible obstacle centre ``[W, R]`` (inf: none)."""
    if s.nearest_visible_obstacle is not None:  # (the world's, from its sensing pass)
        return s.nearest_visible_obstacle
    if s.obstacle_distance.shape[-1] == 0:
        return np.full(s.alive.shape, np.inf)
    return np.where(s.obstacle_visible, s.obstacle_distance, np.inf).min(axis=-1)


class OperatorPool(HumanModel):
    """``k`` operators for the robots of each world (module docstring).

    Args:
        k: operators per world (≥ 1).
        model: the human model the operators are (a name for ``make_human`` or an object).
        policy: the allocation policy (a name or an object; module docstring).
        min_intervention_s: an operator is busy at least this long after a take-over (s).
    """

    name = "pool"

    def __init__(self, k: int = 1, model: Any = "ddm", policy: Any = "fifo",
                 min_intervention_s: float = 0.0):
        # lazy: a cycle with hmrcs_marl.human_models (its __init__ imports this module)
        from hmrcs_marl.human_models import make_human

        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"OperatorPool: k: expected a positive integer, got {k!r}")
        if isinstance(min_intervention_s, bool) or not isinstance(
                min_intervention_s, (int, float)) or not 0 <= min_intervention_s < np.inf:
            raise ValueError(f"OperatorPool: min_intervention_s: expected a number >= 0, got "
                             f"{min_intervention_s!r}")
        self.k, self.min_intervention_s = int(k), float(min_intervention_s)
        self.model = with_world_resets(make_human(model))
        self.policy = make_policy(policy)

    # ------------------------------------------------------------------ reset
    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        super().reset(scenario, num_worlds, num_robots, seeds)
        model_seeds, policy_seeds = spawn_each(self.seeds, 2)  # model first: = SharedOperator
        self.model.reset(scenario, num_worlds, num_robots, model_seeds)
        self.policy.reset(scenario, num_worlds, num_robots, policy_seeds)
        self.d_safe = float(scenario.safety.d_safe)
        W, K, R = num_worlds, self.k, num_robots
        self.attending = np.full((W, K), -1)  # [W, K] robot index or -1
        self.last_robot = np.full((W, K), -1)  # [W, K] the robot each attended last
        self.busy_until = np.full((W, K), -np.inf)  # [W, K] s: min intervention time
        self.queued_since = np.full((W, R), np.inf)  # [W, R] arrival in the queue
        self._metrics = {name: np.zeros(W) for name in FLEET_METRICS}
        self._steps = np.zeros(W)
        self._resetting = np.zeros((W, R), dtype=bool)  # [W, R] attended, waiting for a reset
        self._reset_progress = np.zeros((W, R), dtype=np.int64)  # [W, R] its operator's steps
        self.hard_reset_steps = scenario.hard_reset_steps
        self._no_resets = np.zeros((W, R), dtype=bool)
        self._waiting_before = np.zeros((W, R), dtype=bool)  # [W, R] awaiting_reset last step

    def reset_worlds(self, worlds, seeds) -> None:
        model_seeds, policy_seeds = spawn_each(list(seeds), 2)
        self.model.reset_worlds(worlds, model_seeds)
        self.policy.reset_worlds(worlds, policy_seeds)
        self.attending[worlds] = -1
        self.last_robot[worlds] = -1
        self.busy_until[worlds] = -np.inf
        self.queued_since[worlds] = np.inf
        for arr in self._metrics.values():
            arr[worlds] = 0.0
        self._steps[worlds] = 0.0
        self._resetting[worlds] = False
        self._reset_progress[worlds] = 0
        self._waiting_before[worlds] = False

    # ------------------------------------------------------------------ step
    def step(self, s: Situation) -> OperatorCommand:
        t = s.time  # [W]
        asking = s.in_distress & s.alive  # [W, R]
        # hard resets (episode.hard_reset_time): a robot that collided waits for one; the
        # operator who attends to it resets it (HUMAN, holding it) without their model
        resetting = (s.awaiting_reset & s.alive if s.awaiting_reset is not None
                     else self._no_resets)  # [W, R]
        finished = self._resetting & ~resetting & s.alive  # [W, R] reset since the last step
        if finished.any():  # a reset is one job: its operator is free, the robot queues anew
            robot = np.maximum(self.attending, 0)
            done = (self.attending >= 0) & np.take_along_axis(finished, robot, axis=1)
            self.attending = np.where(done, -1, self.attending)
            self.queued_since[finished] = np.inf
        self.queued_since = np.where(asking, np.minimum(self.queued_since, t[:, None]), np.inf)
        free = (self.attending < 0) & (t[:, None] >= self.busy_until)  # [W, K]
        attended = self._attended()  # [W, R]
        waiting = asking & ~attended
        if (free.any(axis=1) & waiting.any(axis=1)).any():
            self._allocate(s, free, waiting, resetting)
            attended = self._attended()
        by_model = attended & ~resetting
        cmd = self.model.step(replace(s, in_distress=s.in_distress & by_model,
                                      under_control=s.under_control & by_model))
        status = np.where(attended, np.where(resetting, HUMAN, cmd.status),
                          np.where(asking, DECIDING, IDLE))
        self._resetting = attended & resetting
        if self._resetting.any() or self._reset_progress.any():  # the engine's count of steps
            self._reset_progress = np.where(resetting, self._reset_progress + self._resetting, 0)
            self._metrics["hard_resets"] += (self._reset_progress
                                             == self.hard_reset_steps).sum(axis=1)
        driving = attended & ((status == HUMAN) | (status == MEMORY))  # [W, R]
        # an operator keeps a robot while it needs them (driven, or still in distress)
        keep = driving | (attended & asking)
        robot = np.maximum(self.attending, 0)
        holds = (self.attending >= 0) & np.take_along_axis(keep, robot, axis=1)  # [W, K]
        takes = holds & np.take_along_axis(driving & ~s.under_control, robot, axis=1)
        self.busy_until = np.where(takes, t[:, None] + self.min_intervention_s,
                                   self.busy_until)
        self.attending = np.where(holds, self.attending, -1)
        queued = asking & ~attended
        self._count(s, driving, queued)
        info = dict(cmd.info)
        info["queued"] = queued
        ref_pos = np.where(by_model[..., None], cmd.reference_position, 0.0)
        if self._resetting.any():  # (the robot stands still: held where it is)
            ref_pos = np.where(self._resetting[..., None], s.position, ref_pos)
        return OperatorCommand(status=status.astype(np.int8), reference_position=ref_pos,
                               reference_velocity=np.where(by_model[..., None],
                                                           cmd.reference_velocity, 0.0),
                               info=info)

    def initial_info(self) -> dict[str, np.ndarray]:
        """The model's info before the first step, and ``queued`` (nobody yet)."""
        info = initial_info(self.model)
        info["queued"] = np.zeros((self.num_worlds, self.num_robots), dtype=bool)
        return info

    def _attended(self) -> np.ndarray:
        """``[W, R]`` bool: some operator attends to the robot."""
        W, R = self.num_worlds, self.num_robots
        out = np.zeros((W, R + 1), dtype=bool)  # column R catches the -1 (nobody)
        out[np.arange(W)[:, None], np.where(self.attending < 0, R, self.attending)] = True
        return out[:, :R]

    def _allocate(self, s: Situation, free: np.ndarray, waiting: np.ndarray,
                  resetting: np.ndarray) -> None:
        """The free operators (in operator order) take the waiting robots — those waiting
        for a hard reset first, then in the policy's order — as many as there are of both."""
        keys = tuple(np.broadcast_to(k, waiting.shape)
                     for k in self.policy.rank(s, self.queued_since))
        if resetting.any():
            keys = (~resetting, *keys)
        # np.lexsort: last key most significant; robot index breaks the remaining ties
        order = np.lexsort((np.broadcast_to(np.arange(self.num_robots), waiting.shape),
                            *reversed(keys), ~waiting), axis=-1)  # [W, R]
        rank = np.cumsum(free, axis=1) - 1  # [W, K]: the j-th free operator takes order[j]
        takes = free & (rank < waiting.sum(axis=1, keepdims=True))
        robot = np.take_along_axis(order, np.clip(rank, 0, self.num_robots - 1), axis=1)
        switched = takes & (self.last_robot >= 0) & (robot != self.last_robot)
        self._metrics["operator_switches"] += switched.sum(axis=1)
        self.attending = np.where(takes, robot, self.attending)
        self.last_robot = np.where(takes, robot, self.last_robot)

    def _count(self, s: Situation, driving: np.ndarray, queued: np.ndarray) -> None:
        m, dt = self._metrics, s.dt
        m["human_actions"] += driving.sum(axis=1)
        free = (self.attending < 0) & (s.time[:, None] >= self.busy_until)  # [W, K]
        m["operator_idle_s"] += free.sum(axis=1) * dt
        m["robot_idle_s"] += queued.sum(axis=1) * dt
        q = queued.sum(axis=1)
        self._steps += 1
        m["queue_length_mean"] += (q - m["queue_length_mean"]) / self._steps
        m["queue_length_max"] = np.maximum(m["queue_length_max"], q)
        breach = (_nearest_obstacle(s) < self.d_safe) & s.alive
        if s.awaiting_reset is not None:  # (a robot waiting for its reset: its contact, once)
            breach &= ~(s.awaiting_reset & self._waiting_before)
            self._waiting_before = s.awaiting_reset.copy()
        m["constraint_violations"] += breach.sum(axis=1)

    def fleet_metrics(self, world: int = 0) -> dict[str, float]:
        """World ``world``'s fleet metrics since its last reset (the module docstring's
        table)."""
        return {name: float(arr[world]) for name, arr in self._metrics.items()}


class OwnOperatorResets:
    """Hard resets (``episode.hard_reset_time``) for an operator that is not a pool: each
    robot's own operator resets it at once. A robot that waits for its reset is taken over
    (HUMAN, held where it stands) without asking the model, which meanwhile sees it neither in
    distress nor driven; once it is reset, the model sees it again as any other robot. The
    engine puts it around such an operator (a pool serves resets itself)."""

    def __init__(self, operator: Any):
        self.operator = operator
        self.name = getattr(operator, "name", type(operator).__name__)

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        self.operator.reset(scenario, num_worlds, num_robots, seeds)

    def reset_worlds(self, worlds, seeds) -> None:
        self.operator.reset_worlds(worlds, seeds)

    def initial_info(self) -> dict[str, np.ndarray]:
        return initial_info(self.operator)

    def step(self, s: Situation) -> OperatorCommand:
        waiting = s.awaiting_reset & s.alive if s.awaiting_reset is not None else None
        if waiting is None or not waiting.any():
            return self.operator.step(s)
        cmd = self.operator.step(replace(s, in_distress=s.in_distress & ~waiting,
                                         help_requested=s.help_requested & ~waiting,
                                         under_control=s.under_control & ~waiting))
        held = waiting[..., None]
        return OperatorCommand(
            status=np.where(waiting, HUMAN, cmd.status).astype(np.int8),
            reference_position=np.where(held, s.position, cmd.reference_position),
            reference_velocity=np.where(held, 0.0, cmd.reference_velocity), info=cmd.info)


def with_operators(model: Any, scenario: Any) -> Any:
    """``model`` as the scenario's ``[operators]`` section asks: an :class:`OperatorPool` of
    ``operators.count`` people, or ``model`` itself for a count of 0 (or a model that is a
    pool already). A knowledge base goes around the pool (its memory needs no operator)."""
    ops = scenario.operators
    if ops.count == 0 or isinstance(model, OperatorPool):
        return model
    return OperatorPool(ops.count, model, ops.policy, ops.min_intervention_time)


def find_pool(operator: Any) -> OperatorPool | None:
    """The :class:`OperatorPool` inside an env's operator (wrapped by a knowledge base, a
    recorder, per-world copies ...), or None."""
    seen = 0
    while operator is not None and seen < 8:
        if isinstance(operator, OperatorPool):
            return operator
        operator = getattr(operator, "human", None) or getattr(operator, "model", None)
        seen += 1
    return None


def fleet_episode_metrics(pool: OperatorPool, robots: dict[str, dict], world: int = 0
                          ) -> dict[str, float | None]:
    """One episode's fleet metrics: the pool's (module docstring) plus ``task_successes``
    (robots that reached their target: a ``time_to_target``) and ``return_on_human_effort``
    (task successes per human action; None without a human action)."""
    out: dict[str, float | None] = dict(pool.fleet_metrics(world))
    successes = sum(1 for row in robots.values() if row.get("time_to_target") is not None
                    and np.isfinite(row["time_to_target"]))
    out["task_successes"] = float(successes)
    out["return_on_human_effort"] = (successes / out["human_actions"]
                                     if out["human_actions"] else None)
    return out
