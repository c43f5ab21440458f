"""``HMRCSGymVectorEnv``: the batched HMRCS worlds as a ``gymnasium.vector.VectorEnv``.

Description
-----------
A view of :class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv` (B worlds of one scenario, one
engine call per step) for single-agent and parameter-sharing loops written against gymnasium
1.x's vector API: CleanRL-style scripts, gymnasium's vector wrappers
(``RecordEpisodeStatistics``, ``NormalizeObservation``, ``NormalizeReward``, ``ClipReward``,
``RescaleObservation``, ``DictInfoToList``, …) and anything else that asks for a
``gymnasium.vector.VectorEnv``. One policy with shared parameters drives every robot (the
robot's own observation tells them apart), as in ``RslRlVecEnv``.

Sub-environments
----------------
``num_envs = N = B · R``: sub-env ``n = w · R + r`` is robot ``r`` (``robot_r``) of world
``w``, so ``obs.reshape(B, R, D)`` gives the vector env's layout back. The robots of one
world are coupled (they see and avoid each other, and may share an operator), so a world's
sub-envs share their episode boundaries: a world's episode ends on the step all its robots
are terminated or truncated, and all its R sub-envs report the end on that step.

Action Space
------------
``single_action_space``: ``hmrcs_v0``'s ``Discrete(K)`` over the scenario's priority orders
(0 = MT, 1 = OT, 2 = WT by default); ``action_space = batch_space(...)``:
``MultiDiscrete([K] * N)``. ``step`` takes an integer array of shape ``(N,)`` (a ``[B, R]``
array is refused: flatten it with ``.reshape(-1)``); a bad shape, dtype or order gets a
``ValueError`` that names the sub-env, its world and its robot.

Observation Space
-----------------
``single_observation_space``: the robot's ``Box(float32)`` of ``hmrcs_v0`` (finite bounds; the
layout is ``hmrcs_v0``'s doc page); ``observation_space = batch_space(...)``, shape ``(N, D)``.
Every observation lies in it (the env clips to the bounds).

Rewards
-------
``[N]`` float32: the robot's reward of ``hmrcs_v0`` (eq 24-26), 0 on the steps after the
robot terminated and on autoreset steps.

Episode End and Autoreset
-------------------------
``metadata["autoreset_mode"]`` is ``gymnasium.vector.AutoresetMode.NEXT_STEP``, gymnasium
1.x's default: on the step a world's episode ends, its rows return the episode's last
observation with ``terminated`` or ``truncated``; on the next ``step`` (the *autoreset step*)
they return the first observation of the world's next episode, reward 0,
``terminated = truncated = False``, and their actions are ignored; the world's next episode
starts there. NEXT_STEP rather than SAME_STEP because gymnasium 1.2's ``NormalizeObservation``
accepts only NEXT_STEP, and its ``RecordEpisodeStatistics`` counts an episode's first step
only under NEXT_STEP (under SAME_STEP it drops the first reward of every episode after the
first and reports the length one short); and because a world resets as a whole, which
NEXT_STEP expresses without a second observation per row in ``infos``.

At the world's last step each of its rows has exactly one of the two flags: ``terminated`` if
the robot terminated during the episode (a collision, where ``episode.terminate_on_collision``
is true), else ``truncated`` (``max_cycles`` reached). (``HMRCSVectorEnv`` itself sets both for
a robot that collided before ``max_cycles``.)

**A robot that terminates before its world ends** (a collision, while the other robots go on)
stays in its sub-env's episode as an absorbing state: until the world ends its row reports
reward 0, ``terminated = truncated = False``, the observation of the stopped robot, and its
action is ignored; ``terminated`` comes at the world's last step. So every robot has exactly
one episode per world episode, and ``RecordEpisodeStatistics`` reports, per row, the robot's
return (the sum of its rewards, which is what ``HMRCSVectorEnv`` gives with the same seed and
actions) and the world's episode length. The discounted return of every step is the one a
termination at the collision would give (all later rewards are 0); a learner that wants the
collision step itself terminal, and the ignored steps out of its batch, reads two info masks:

* ``infos["robot_terminated"]`` ``[N]`` bool — the robot itself is terminated (from the step
  it collided, on): the step where it turns True is the robot's terminal transition;
* ``infos["padding"]`` ``[N]`` bool — the robot was already terminated before this step: its
  action was ignored and its reward is 0; nothing there to learn.

Info
----
``infos`` holds ``HMRCSVectorEnv``'s infos (``hmrcs_v0``'s keys, see its doc page), each
``[B, R, ...]`` array reshaped to ``[N, ...]``, with the two masks above; every key is there
for every row at the reset and at every step, so there are no ``_key`` masks (gymnasium's
wrappers need none; ``RecordEpisodeStatistics`` adds ``"episode"`` and ``"_episode"``). On an
autoreset step a world's rows hold its fresh episode's infos, as a reset gives them. No
``final_obs`` / ``final_info`` (NEXT_STEP has the last observation on the step before).

Seeding
-------
``reset(seed=...)``: None, a non-negative int (world w's episodes from the w-th child of
``SeedSequence(seed)``, as ``HMRCSVectorEnv``; *not* gymnasium's ``seed + i`` per sub-env), a
list of B per-world seeds, or a list of N per-sub-env seeds whose R entries of each world are
equal (gymnasium's list convention; a world has one seed). A world's next episode (autoreset,
or ``reset()`` without a seed) uses the next child of its root, so the same seed and actions
give the same arrays, bit for bit, and world w's k-th episode is ``HMRCSVectorEnv``'s with
the same seed and that episode's actions. An int seed also seeds gymnasium's ``np_random``
(``super().reset``); the env draws nothing from it.

``reset(options=...)``: None or a dict whose only known key is ``"reset_mask"`` (gymnasium
1.x's partial reset: a bool array ``[N]``, True rows reset), which must select whole worlds;
the other worlds go on (a world whose episode has just ended still autoresets on the next
step). With a seed, the reset worlds take the roots that seed gives them; without one, each
its next child. Anything else is a ``ValueError`` naming the key.

Arguments
---------
``num_worlds`` (B), ``scenario``, ``human``, ``max_cycles`` and scenario overrides
(``section__field=value``), as :class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv`;
``render_mode`` is None (no rendering; traces: use ``HMRCSVectorEnv(trace_worlds=...)``).
``env.venv`` is the wrapped ``HMRCSVectorEnv`` (built with ``auto_reset=False``: this class
does the autoreset), ``env.state()`` ``[N, S]`` each row's world's global state (for a
centralized critic), in ``single_state_space``.

Example
-------
::

    import numpy as np
    from gymnasium.wrappers.vector import NormalizeObservation, RecordEpisodeStatistics
    from hmrcs_marl.envs.gym_vector import HMRCSGymVectorEnv

    envs = RecordEpisodeStatistics(HMRCSGymVectorEnv(num_worlds=2, max_cycles=50))
    envs = NormalizeObservation(envs)
    obs, infos = envs.reset(seed=0)               # obs [6, 21] (2 worlds x 3 robots)
    envs.action_space.seed(0)
    for _ in range(51):
        obs, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
        if "episode" in infos:                    # every robot's return, on the last step
            print(infos["episode"]["r"][infos["_episode"]])

Version History
---------------
* v0: initial release (gymnasium ≥ 1.0, tested with 1.2.2).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from hmrcs_marl.config import Scenario
from hmrcs_marl.envs._engine import Engine
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.human_models import HumanOperator
from hmrcs_marl.human_models.base import initial_info
from hmrcs_marl.validation import is_int

__all__ = ["HMRCSGymVectorEnv"]

_OPTIONS = ("reset_mask",)  # the reset options understood (gymnasium 1.x's partial reset)
_NOT_HERE = ("auto_reset", "trace_worlds")  # HMRCSVectorEnv's own switches, not overrides


class HMRCSGymVectorEnv(gymnasium.vector.VectorEnv):
    """B HMRCS worlds as a gymnasium vector env of B · R robots (see the module docstring).

    Args:
        num_worlds: B, the worlds stepped together (each adds R sub-envs).
        scenario: name, path or Scenario, as :class:`HMRCSVectorEnv`.
        human: the human model, likewise.
        max_cycles: steps per episode, likewise.
        **overrides: scenario overrides (``section__field=value``), likewise.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}
    render_mode = None

    def __init__(
        self,
        num_worlds: int,
        scenario: str | Scenario = "paper_sim",
        human: str | HumanOperator | None = None,
        max_cycles: int | None = None,
        **overrides: Any,
    ):
        for key in _NOT_HERE:
            if key in overrides:
                raise TypeError(f"HMRCSGymVectorEnv: {key} is not an argument here (it does its "
                                f"own autoreset and records no traces; use HMRCSVectorEnv)")
        self.venv = HMRCSVectorEnv(num_worlds, scenario=scenario, human=human,
                                   max_cycles=max_cycles, auto_reset=False, **overrides)
        self.scenario = self.venv.scenario
        self.num_worlds, self.num_robots = self.venv.num_worlds, self.venv.num_robots
        self.num_envs = self.num_worlds * self.num_robots
        self.possible_agents = self.venv.possible_agents
        self.single_observation_space = self.venv.single_observation_space
        self.single_action_space = self.venv.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_state_space = self.venv.single_state_space
        B, R = self.num_worlds, self.num_robots
        self._pending = np.zeros(B, dtype=bool)  # worlds that ended: autoreset on next step
        self._robot_term = np.zeros((B, R), dtype=bool)  # robots terminated after last step
        self._started = False

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        *,
        seed: int | list | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Reset every world (or, with ``options={"reset_mask": mask}``, the worlds of the
        True rows); ``obs [N, D]``, ``infos`` of ``[N, ...]`` arrays (module docstring)."""
        mask = self._reset_mask(options)
        seeds = self._world_seeds(seed)
        if mask is not None and not mask.all():
            if not self._started:
                raise ValueError("HMRCSGymVectorEnv: options['reset_mask'] resets some worlds "
                                 "only; call reset() for all of them first")
            worlds = np.flatnonzero(mask.reshape(self.num_worlds, self.num_robots)[:, 0])
            roots = (None if seeds is None
                     else [Engine.world_roots(seeds, self.num_worlds)[i] for i in worlds])
            self._reset_worlds(worlds, roots)
            self._robot_term[worlds] = False
            if is_int(seed):
                super().reset(seed=int(seed))
            infos = self._fresh_infos(worlds, self.venv.infos())
            infos["robot_terminated"] = self._robot_term.copy()
            infos["padding"] = np.zeros_like(self._robot_term)
            return self._flat(self.venv.engine.observations()), self._rows(infos)
        obs, infos = self.venv.reset(seed=seeds)
        if is_int(seed):  # gymnasium's np_random (its checks look at it; nothing draws on it)
            super().reset(seed=int(seed))
        self._started = True
        self._pending[:] = False
        self._robot_term[:] = False
        infos["robot_terminated"] = self._robot_term.copy()
        infos["padding"] = np.zeros_like(self._robot_term)
        return self._flat(obs), self._rows(infos)

    def _world_seeds(self, seed: Any) -> Any:
        """``seed`` for ``HMRCSVectorEnv.reset``: a list of N per-sub-env seeds becomes the B
        per-world ones (each world's R entries must agree); anything else passes (and is
        checked there)."""
        B, R, N = self.num_worlds, self.num_robots, self.num_envs
        if (not isinstance(seed, (list, tuple, np.ndarray)) or np.ndim(seed) != 1
                or len(seed) != N or R == 1):
            return seed
        per_world = []
        for w in range(B):
            first = seed[w * R]
            for r in range(1, R):
                s = seed[w * R + r]
                if s is not first and not (is_int(s) and is_int(first) and s == first):
                    raise ValueError(f"HMRCSGymVectorEnv: seed: a list of {N} per-sub-env seeds "
                                     f"must give the {R} robots of each world one seed; world "
                                     f"{w} has {first!r} (robot_0) and {s!r} (robot_{r})")
            per_world.append(first)
        return per_world

    def _reset_mask(self, options: Any) -> np.ndarray | None:
        """The checked ``options["reset_mask"]`` (``[N]`` bool, whole worlds), or None."""
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise ValueError(f"HMRCSGymVectorEnv: options: expected None or a dict, got "
                             f"{type(options).__name__}")
        unknown = [k for k in options if k not in _OPTIONS]
        if unknown:
            raise ValueError(f"HMRCSGymVectorEnv: options: unknown key(s) {unknown}; the known "
                             f"ones are {list(_OPTIONS)}")
        if "reset_mask" not in options:
            return None
        mask = np.asarray(options["reset_mask"])
        N, R = self.num_envs, self.num_robots
        if mask.shape != (N,) or mask.dtype != np.bool_:
            raise ValueError(f"HMRCSGymVectorEnv: options['reset_mask']: expected a bool array "
                             f"of shape ({N},), got {mask.dtype} {mask.shape}")
        if not mask.any():
            raise ValueError("HMRCSGymVectorEnv: options['reset_mask'] selects no sub-env")
        by_world = mask.reshape(-1, R)
        split = np.flatnonzero(by_world.any(axis=1) & ~by_world.all(axis=1))
        if split.size:
            w = int(split[0])
            raise ValueError(f"HMRCSGymVectorEnv: options['reset_mask'] must select whole "
                             f"worlds (a world resets as a whole): world {w}'s rows "
                             f"{w * R}..{w * R + R - 1} read {by_world[w].tolist()}")
        return mask

    def _reset_worlds(self, worlds: np.ndarray,
                      roots: list[np.random.SeedSequence] | None = None) -> None:
        """Start the next episode of ``worlds``: each from ``roots`` or, without them, from
        the next child of its episode's root — ``HMRCSVectorEnv``'s own auto-reset (the same
        seeds, so the same episodes)."""
        self.venv.reset_worlds(worlds, roots)
        self._pending[worlds] = False

    def _fresh_infos(self, worlds: np.ndarray,
                     infos: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``infos`` (``HMRCSVectorEnv.infos()`` read after ``worlds`` were reset) with the
        operator's keys of those worlds as a reset gives them (its ``initial_info()``; the
        engine keeps the last step's answer until the next step)."""
        fresh = initial_info(self.venv.engine.operator)
        for key, arr in fresh.items():
            arr = np.asarray(arr)
            if key in infos and arr.shape == infos[key].shape:
                infos[key][worlds] = arr[worlds]
        return infos

    # ------------------------------------------------------------------ step
    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, np.ndarray]]:
        """One step of every sub-env: ``actions [N]`` order indices (module docstring)."""
        if not self._started:
            raise RuntimeError("HMRCSGymVectorEnv: call reset() before step()")
        B, R = self.num_worlds, self.num_robots
        orders = self._validate(actions).reshape(B, R)
        pending = self._pending.copy()
        if pending.any():
            # the worlds that ended on the last step: their actions are ignored and they
            # reset after this engine step (which steps every world). Their robots are taken
            # out first, so that step moves nothing there and asks their operator nothing.
            orders = orders.copy()
            orders[pending] = 0
            self.venv.engine.world.alive[pending] = False
        obs, rewards, terminated, truncated, infos = self.venv.step(orders)
        del infos["_final"]  # (world-level, [B]; the rows' flags below say it)
        padding = self._robot_term & ~pending[:, None]  # already terminated before this step
        ended = (terminated | truncated).all(axis=1) & ~pending  # [B] worlds that end now
        term = terminated & ended[:, None]
        trunc = truncated & ~terminated & ended[:, None]
        robot_term = terminated.copy()
        if pending.any():
            worlds = np.flatnonzero(pending)
            self._reset_worlds(worlds)
            obs[worlds] = self.venv.engine.observations()[worlds]
            after = self._fresh_infos(worlds, self.venv.infos())
            for key, arr in infos.items():
                arr[worlds] = after[key][worlds]
            rewards[worlds] = 0.0
            robot_term[worlds] = False
        self._robot_term = robot_term
        self._pending = ended
        infos["robot_terminated"] = robot_term.copy()
        infos["padding"] = padding
        return (self._flat(obs), rewards.reshape(-1), term.reshape(-1), trunc.reshape(-1),
                self._rows(infos))

    def _validate(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        N, R = self.num_envs, self.num_robots
        if a.shape != (N,) or a.dtype.kind not in "iu":
            hint = (" (a [worlds, robots] array: pass .reshape(-1))"
                    if a.shape == (self.num_worlds, R) else "")
            raise ValueError(f"HMRCSGymVectorEnv: actions must be an integer array of shape "
                             f"({N},), one order per sub-env (row world * {R} + robot), got "
                             f"{a.dtype} {a.shape}{hint}")
        k = self.single_action_space.n
        if a.min() < 0 or a.max() >= k:
            n = int(np.flatnonzero((a < 0) | (a >= k))[0])
            w, r = divmod(n, R)
            raise ValueError(f"HMRCSGymVectorEnv: action of sub-env {n} (world {w} robot_{r}) "
                             f"must be in [0, {k}), got {a[n]}")
        return a.astype(np.int64)

    # ------------------------------------------------------------------ helpers
    def _flat(self, obs: np.ndarray) -> np.ndarray:
        return obs.reshape(self.num_envs, *obs.shape[2:])

    def _rows(self, infos: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``[B, R, ...]`` info arrays as ``[N, ...]`` rows."""
        return {k: np.asarray(v).reshape(self.num_envs, *np.shape(v)[2:])
                for k, v in infos.items()}

    def state(self) -> np.ndarray:
        """``[N, S]`` float32: each row's world's global state (``hmrcs_v0.state()``'s
        layout), for a centralized critic."""
        return np.repeat(self.venv.state(), self.num_robots, axis=0)

    def close_extras(self, **kwargs: Any) -> None:
        if getattr(self, "venv", None) is not None:  # (None: __init__ failed)
            self.venv.close()

    def __repr__(self) -> str:
        return (f"HMRCSGymVectorEnv({self.scenario.name}, num_worlds={self.num_worlds}, "
                f"num_robots={self.num_robots}, num_envs={self.num_envs})")
