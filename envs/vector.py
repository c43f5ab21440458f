"""``HMRCSVectorEnv``: B independent HMRCS worlds stepped in one numpy call.

The same :class:`~hmrcs_marl.envs._engine.Engine` as ``hmrcs_v0`` (no second implementation
of the physics), with arrays shaped ``(B, robots, ...)``:

* ``reset(seed)`` → ``obs [B, R, D] float32, infos``; ``seed`` is None or a non-negative int
  (world w gets the w-th child of ``SeedSequence(seed)``), or a list of B per-world
  non-negative ints or SeedSequences (anything else: an error naming ``seed``). World w's
  first episode with per-world seed s is the same, bit for bit, as ``hmrcs_v0`` reset with
  ``seed=s``. ``reset()`` without a seed after a seeded reset continues from it (each world's
  next child, as an auto-reset does); without any seed yet it draws fresh entropy. A human
  model given by name is put under the scenario's ``[operators]`` pool.
* ``step(actions [B, R] int)`` → ``obs, rewards [B, R], terminated [B, R], truncated [B, R],
  infos``. Actions of terminated robots are ignored.
* Auto-reset: a world whose robots are all terminated or truncated is reset at the end of the
  step; ``infos["final_observation"]`` ``[B, R, D]`` holds its last observation and
  ``infos["_final"]`` ``[B]`` marks such worlds. Its next episode uses the next child of its
  root seed. Wrappers that reset worlds themselves (``auto_reset=False``: the gymnasium and
  TorchRL views) call ``reset_worlds(worlds)``, the same step, and read ``infos()``.

Observation and action spaces are those of one robot in ``hmrcs_v0`` (``single_observation_space``,
``single_action_space``); ``state()`` ``[B, S]`` is every world's global state, in
``single_state_space`` (``hmrcs_v0.state()``'s layout, for a centralized critic).

Traces (``trace_worlds=[0, ...]``): the chosen worlds' episodes are recorded
(:class:`~hmrcs_marl.envs.trace.TraceRecorder`: only their rows are copied, into buffers
preallocated for an episode, so the other worlds cost nothing more). Each ended episode's
:class:`~hmrcs_marl.envs.trace.Trace` is appended to ``env.traces`` (take them with
:meth:`HMRCSVectorEnv.pop_traces`); ``env.trace(world)`` is the episode so far. The
header's ``seed`` is the world's own seed when ``reset`` got a list of them, else the env's
seed (then ``world`` and ``episode`` identify the episode). World w's trace equals, bit for
bit, that of ``hmrcs_v0`` reset with world w's seed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from hmrcs_marl.config import Scenario
from hmrcs_marl.envs._arguments import check_max_cycles, load_env_scenario
from hmrcs_marl.envs._engine import Engine
from hmrcs_marl.envs._state import global_state, state_bounds
from hmrcs_marl.envs.trace import TraceRecorder
from hmrcs_marl.human_models import HumanOperator, make_human
from hmrcs_marl.human_models.pool import with_operators

__all__ = ["HMRCSVectorEnv"]


class HMRCSVectorEnv:
    """B worlds of one scenario (see the module docstring).

    Args:
        num_worlds: B.
        scenario: name, path or Scenario; ``**overrides`` as in ``hmrcs_v0``.
        human: human model (a name or an object with the operator protocol of
            :mod:`hmrcs_marl.human_models.base`; one without ``reset_worlds`` runs as one copy
            per world); default the scenario's ``human.model``.
        max_cycles: steps per episode (default horizon · F).
        auto_reset: reset finished worlds at the end of ``step``.
        trace_worlds: the worlds whose episodes are traced (see the module docstring).
    """

    def __init__(
        self,
        num_worlds: int,
        scenario: str | Scenario = "paper_sim",
        human: str | HumanOperator | None = None,
        max_cycles: int | None = None,
        auto_reset: bool = True,
        trace_worlds: list[int] | None = None,
        **overrides: Any,
    ):
        if (not isinstance(num_worlds, (int, np.integer))
                or isinstance(num_worlds, (bool, np.bool_)) or num_worlds < 1):
            raise ValueError(f"num_worlds: expected a positive integer, got {num_worlds!r}")
        sc = load_env_scenario(scenario, overrides)
        max_cycles = check_max_cycles(max_cycles)
        self.scenario = sc
        self.num_worlds = int(num_worlds)
        self.human = make_human(sc.human.model if human is None else human)
        if human is None or isinstance(human, str):  # the scenario's [operators]: a pool
            self.human = with_operators(self.human, sc)
        self.engine = Engine(sc, self.human, self.num_worlds, max_cycles)
        self.num_robots = self.engine.num_robots
        self.auto_reset = auto_reset
        self.possible_agents = [f"robot_{i}" for i in range(self.num_robots)]
        # one robot's spaces in hmrcs_v0 (the same engine bounds)
        self.single_observation_space = spaces.Box(self.engine.obs_low, self.engine.obs_high,
                                                   dtype=np.float32)
        self.single_action_space = spaces.Discrete(len(sc.order_names))
        # the global state of one world (hmrcs_v0's state_space; hmrcs_marl.envs._state)
        self._state_low, self._state_high = state_bounds(sc, max_cycles)
        self.single_state_space = spaces.Box(self._state_low, self._state_high,
                                             dtype=np.float32)
        self._roots: list[np.random.SeedSequence] | None = None
        self._tracer = None
        self.traces: list = []  # the traced worlds' ended episodes (Trace), oldest first
        if trace_worlds is not None:
            self._tracer = TraceRecorder(self.engine, trace_worlds)

    # ------------------------------------------------------------------ api
    def reset(self, seed: int | list[int] | None = None) -> tuple[np.ndarray, dict]:
        if seed is None and self._roots is not None:  # go on from the last episodes
            self._roots = [r.spawn(1)[0] for r in self._episode_roots]
        else:
            self._roots = Engine.world_roots(seed, self.num_worlds)
        self._episode_roots = list(self._roots)
        self.engine.reset(self._episode_roots)
        self._world_seeds = (list(seed) if isinstance(seed, (list, tuple))
                             else [seed] * self.num_worlds)  # (for the traces' headers)
        if self._tracer is not None:
            self._tracer.start(seeds=self._world_seeds)
        return self.engine.observations(), self._infos()

    def step(self, actions: np.ndarray):
        if self._roots is None:
            raise RuntimeError("HMRCSVectorEnv: call reset() before step()")
        actions = self._validate(actions)
        eng, w = self.engine, self.engine.world
        alive_before = w.alive.copy()
        eng.step(np.where(alive_before, actions, 0))
        obs = eng.observations()
        reward = eng.reward()
        rewards = np.where(alive_before, reward, 0.0).astype(np.float32)
        terminated = ~w.alive
        truncated = np.empty(terminated.shape, dtype=bool)
        truncated[:] = (w.step_count >= eng.max_cycles)[:, None]
        infos = self._infos()
        done = (terminated | truncated).all(axis=1)  # [B]
        infos["_final"] = done
        if self._tracer is not None:
            self._tracer.record(actions, reward)
            if done.any():
                self._finish_traces(done)
        if self.auto_reset and done.any():
            infos["final_observation"] = obs.copy()
            self.reset_worlds(np.flatnonzero(done))
            obs = eng.observations()
        return obs, rewards, terminated, truncated, infos

    def reset_worlds(self, worlds: np.ndarray,
                     roots: list[np.random.SeedSequence] | None = None) -> None:
        """Start the next episode of ``worlds [n]`` only (the auto-reset's step, for wrappers
        that reset worlds themselves): each from the next child of its episode's root, or
        from ``roots`` (one per world). Read the new observations and :meth:`infos` after."""
        if self._roots is None:
            raise RuntimeError("HMRCSVectorEnv: call reset() before reset_worlds()")
        worlds = np.asarray(worlds, dtype=np.int64)
        if roots is None:
            roots = [self._episode_roots[i].spawn(1)[0] for i in worlds]
        for i, r in zip(worlds, roots):
            self._episode_roots[i] = r
        self.engine.reset_worlds(worlds, roots)
        if self._tracer is not None:
            self._tracer.start(worlds, seeds=[self._world_seeds[i] for i in worlds])

    def infos(self) -> dict[str, np.ndarray]:
        """The infos of the worlds' current state (``reset``'s and ``step``'s, new arrays)."""
        return self._infos()

    # ------------------------------------------------------------------ traces
    def _finish_traces(self, done: np.ndarray) -> None:
        """Append the trace of each traced world whose episode just ended (rare)."""
        tr = self._tracer
        for j in np.flatnonzero(done[tr.worlds] & tr.active):
            self.traces.append(tr.finish(int(tr.worlds[j])))

    def state(self) -> np.ndarray:
        """``[B, S]`` float32: every world's global state (``hmrcs_v0.state()``'s layout)."""
        if self._roots is None:
            raise RuntimeError("HMRCSVectorEnv: call reset() before state()")
        return global_state(self.engine, self._state_low, self._state_high)

    def trace(self, world: int | None = None):
        """The :class:`~hmrcs_marl.envs.trace.Trace` of a traced world's current episode so
        far (default: the first of ``trace_worlds``)."""
        if self._tracer is None:
            raise RuntimeError("HMRCSVectorEnv: trace() needs trace_worlds=[...]")
        if self._roots is None:
            raise RuntimeError("HMRCSVectorEnv: call reset() before trace()")
        return self._tracer.trace(world)

    def pop_traces(self) -> list:
        """The ended episodes' traces since the last call (and forget them)."""
        out, self.traces = self.traces, []
        return out

    def _validate(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        shape = (self.num_worlds, self.num_robots)
        if a.shape != shape or a.dtype.kind not in "iu":  # (np.issubdtype: ~10 us)
            raise ValueError(f"HMRCSVectorEnv: actions must be an integer array of shape {shape},"
                             f" got {a.dtype} {a.shape}")
        k = self.single_action_space.n
        if a.min() < 0 or a.max() >= k:
            bad = np.argwhere((a < 0) | (a >= k))[0]
            raise ValueError(f"HMRCSVectorEnv: action of world {bad[0]} robot_{bad[1]} must be "
                             f"in [0, {k}), got {a[tuple(bad)]}")
        return a.astype(np.int64)

    def _infos(self) -> dict[str, np.ndarray]:
        eng, w, c = self.engine, self.engine.world, self.engine.counters
        out = {
            "mode": eng.prev_mode.copy(),  # index into scenario.mode_names (-1 before a step)
            "position": w.position.copy(),
            "estimated_position": w.est_position.copy(),
            "desired_position": w.desired_position.copy(),
            "tracking_error": w.tracking_error.copy(),
            "decision_information": w.decision_information.copy(),
            "min_obstacle_distance": w.min_obstacle_distance.copy(),
            "nearest_detected_obstacle": eng.nearest_detected_obstacle(),
            "help_requested": eng.help_requested.copy(),
            "in_distress": eng.in_distress.copy(),
            "intervention": eng.status.copy(),  # STATUS_NAMES index
            "interventions": c.interventions.copy(),
            "reloads": c.reloads.copy(),
            "failed_reloads": c.failed_reloads.copy(),
            "waiting_s": c.waiting_s,  # (a new array)
            "unanswered_distress_s": c.unanswered_distress_s.copy(),
            "last_waiting_s": np.where(np.isnan(eng.last_wait), -1.0, eng.last_wait),  # -1: none
            "switches": c.switches.copy(),
            "collided": w.collided.copy(),
        }
        if eng.hard_reset:  # (episode.hard_reset_time > 0)
            out["awaiting_reset"] = w.awaiting_reset.copy()
            out["hard_resets"] = eng.hard_resets.copy()
        for key, arr in eng.command_info.items():
            out[key] = np.asarray(arr).copy()
        return out

    def close(self) -> None:
        pass
