"""The batched step of an HMRCS env: world + intervention loop + bookkeeping.

``hmrcs_v0`` runs one :class:`Engine` with one world; a vector env runs one with many. The
human-robot intervention loop (supervisor's order → distress → operator's answer → world
step), per robot and step:

1. the world's *decision information* (task tracking error ‖ρ_md − p̂‖);
2. *distress*: the supervisor chose a help order (WT), or the decision information is at or
   above ``decision.alert_level`` while a detected obstacle is within the activation radius,
   or the operator is driving the robot;
3. the operator sees the :class:`~hmrcs_marl.human_models.Situation` and answers (idle /
   deciding / human / memory); a take-over imposes the HT (or KT) stack, the supervisor's
   order otherwise; an answer of idle hands back;
4. the world steps; counters (switches, interventions, reloads, waiting time, …) update
   (:mod:`hmrcs_marl.metrics`).

An operator without ``reset_worlds`` runs as one copy per world
(:class:`~hmrcs_marl.human_models.base.PerWorldCopies`).

Hard resets (``episode.hard_reset_time`` > 0): a robot that collided stands still and is in
distress until an operator has answered HUMAN for it on ``scenario.hard_reset_steps`` steps;
then :meth:`~hmrcs_marl.world.World.restore` puts it back where it last stood safe (with any
waiting robot it touches). An operator that is not a pool is wrapped in
:class:`~hmrcs_marl.human_models.pool.OwnOperatorResets`: each robot's own operator resets it
at once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hmrcs_marl._kernels import after_step, apply_command, distress
from hmrcs_marl.config import Scenario
from hmrcs_marl.envs._arguments import check_max_cycles, world_roots
from hmrcs_marl.envs._observations import (
    observation_bounds,
    observation_layout,
    observation_offsets,
    observe,
    observe_nearest,
)
from hmrcs_marl.human_models.base import (
    HUMAN,
    MEMORY,
    HumanOperator,
    OperatorCommand,
    Situation,
    initial_info,
    with_world_resets,
)
from hmrcs_marl.human_models.pool import OwnOperatorResets, find_pool
from hmrcs_marl.human_models.recorded import InterventionRecorder
from hmrcs_marl.metrics import DistressClock, EpisodeCounters
from hmrcs_marl.world import World

__all__ = ["Engine", "observation_layout"]


class Engine:
    """One batched HMRCS simulation (W worlds) with its operator."""

    def __init__(
        self,
        scenario: Scenario,
        operator: HumanOperator,
        num_worlds: int = 1,
        max_cycles: int | None = None,
        filter_factory: Callable[..., Any] | None = None,
        recorder: InterventionRecorder | None = None,
    ):
        self.scenario = sc = scenario
        self.recorder = recorder
        # a model without reset_worlds runs as one copy per world (human_models.base)
        self.operator = with_world_resets(operator)
        if sc.hard_reset_steps and find_pool(operator) is None:  # each robot's own operator
            self.operator = OwnOperatorResets(self.operator)  # resets it (a pool: its own)
        self.world = World(sc, num_worlds, filter_factory=filter_factory)
        self.num_worlds, self.num_robots = num_worlds, self.world.num_robots
        max_cycles = check_max_cycles(max_cycles)
        self.max_cycles = sc.num_steps if max_cycles is None else max_cycles
        names = sc.mode_names
        self.ht, self.kt = names.index("HT"), names.index("KT")
        self.help_mask = np.array([n in sc.help_orders for n in sc.order_names])  # [K]
        self.num_orders = len(sc.order_names)
        self.layout = observation_layout(sc)
        self.obs_dim = sum(size for _, size, _ in self.layout)
        ends = np.cumsum([size for _, size, _ in self.layout])
        self._block = {name: slice(e - size, e) for (name, size, _), e in zip(self.layout, ends)}
        self._nearest = sc.observation.layout == "nearest"
        self.obs_offsets = observation_offsets(self.layout)  # each block's first column, size
        self.obs_low, self.obs_high = observation_bounds(sc, self.max_cycles)  # [D] float32
        self._clip_low = self.obs_low.astype(np.float64)  # (the kernel's copies)
        self._clip_high = self.obs_high.astype(np.float64)
        self.counters = EpisodeCounters(num_worlds, self.num_robots)
        self._shape = (num_worlds, self.num_robots)  # [W, R]
        self._shape2 = (*self._shape, 2)  # [W, R, 2]
        self._alert_level = sc.decision.alert_level
        self._horizon, self._sensor_range = sc.scenario.horizon, sc.sensing.sensor_range
        self._no_failure = np.zeros(0, dtype=bool)  # (no failed_reload in the answer)
        # hard resets (episode.hard_reset_time > 0): the operator's steps a reset takes
        self.reset_steps_needed = sc.hard_reset_steps
        self.hard_reset = self.reset_steps_needed > 0
        # the kernels' inputs that one index does not read (hmrcs_marl.world.World.index)
        O = len(sc.obstacles)
        self._no_geometry = np.zeros((3, 0, num_worlds, self.num_robots))
        self._no_visible = np.zeros((O, 0, 0), dtype=bool)
        self._no_lists = self.world._no_neighbours
        self._no_nb_visible = np.zeros((0, 0), dtype=bool)

    # ------------------------------------------------------------------ reset
    @staticmethod
    def world_roots(seed: Any, num_worlds: int) -> list[np.random.SeedSequence]:
        """One root SeedSequence per world (see :func:`hmrcs_marl.envs._arguments.world_roots`,
        which checks ``seed`` and names it in its errors)."""
        return world_roots(seed, num_worlds)

    def reset(self, seed: Any = None) -> None:
        """Reset all worlds. World w draws only from its own root (see :meth:`world_roots`):
        its physics from ``root.spawn(2)[0]``, its operator from ``root.spawn(2)[1]``."""
        W, R = self.num_worlds, self.num_robots
        world_seqs, operator_seqs = zip(*(r.spawn(2) for r in self.world_roots(seed, W)))
        self.world.reset(np.arange(W), [np.random.default_rng(s) for s in world_seqs])
        self.operator.reset(self.scenario, W, R, list(operator_seqs))
        self.prev_mode = np.full((W, R), -1, dtype=np.int64)
        self.status = np.zeros((W, R), dtype=np.int8)
        self.under_control = np.zeros((W, R), dtype=bool)
        self.in_distress = np.zeros((W, R), dtype=bool)
        self.help_requested = np.zeros((W, R), dtype=bool)
        self.clock = DistressClock((W, R))
        self.switched = np.zeros((W, R), dtype=bool)
        self.taken_over = np.zeros((W, R), dtype=bool)
        self.crashed = np.zeros((W, R), dtype=bool)
        self.last_wait = np.full((W, R), np.nan)
        self.reset_steps = np.zeros((W, R), dtype=np.int64)  # an operator's steps on a reset
        self.hard_resets = np.zeros((W, R), dtype=np.int64)  # resets done this episode
        # the operator's info arrays as they read before its first step: the infos at reset
        # have the keys of every step's (trainers build their specs from them)
        self.command_info: dict[str, np.ndarray] = initial_info(self.operator)
        self.counters.reset(np.arange(W))
        self._start_counters()
        if self.recorder is not None:
            self.recorder.reset()

    def reset_worlds(self, worlds: np.ndarray, roots: list[np.random.SeedSequence]) -> None:
        """Reset some worlds only (auto-reset), each from its own root SeedSequence."""
        worlds = np.asarray(worlds)
        world_seqs, operator_seqs = zip(*(r.spawn(2) for r in roots))
        self.world.reset(worlds, [np.random.default_rng(s) for s in world_seqs])
        self.operator.reset_worlds(worlds, list(operator_seqs))
        self.prev_mode[worlds] = -1
        self.status[worlds] = 0
        for arr in (self.under_control, self.in_distress, self.help_requested):
            arr[worlds] = False
        self.clock.since[worlds] = np.nan
        self.switched[worlds] = False
        self.taken_over[worlds] = False
        self.crashed[worlds] = False
        self.last_wait[worlds] = np.nan
        self.reset_steps[worlds] = 0
        self.hard_resets[worlds] = 0
        self.counters.reset(worlds)
        self._start_counters()

    def _start_counters(self) -> None:
        """The counters' view of the start state (the steps update it in :meth:`step`)."""
        c = self.counters
        c.min_obstacle_distance = np.minimum(c.min_obstacle_distance,
                                             self.world.min_obstacle_distance)

    # ------------------------------------------------------------------ step
    def situation(self) -> Situation:
        """What the operator sees at this step (after :meth:`step` set ``help_requested`` and
        ``in_distress``)."""
        w = self.world
        return Situation(
            time=w.time.copy(), dt=w.dt, position=w.est_position,
            velocity=w.est_velocity, desired_position=w.desired_position,
            desired_velocity=w.desired_velocity, decision_information=w.decision_information,
            in_distress=self.in_distress, help_requested=self.help_requested,
            under_control=self.under_control, obstacle_positions=w.obstacles,
            obstacle_visible=w.obstacle_visible, obstacle_distance=w.obstacle_distance,
            potential=w.potential, alive=w.alive.copy(),
            nearest_visible_obstacle=w.nearest_visible_distance,
            awaiting_reset=w.awaiting_reset.copy() if self.hard_reset else None,
        )

    def _check_command(self, cmd: Any) -> OperatorCommand:
        """The operator's answer, its type and shapes checked (its status values are checked
        where they are applied, :meth:`step`)."""
        if not isinstance(cmd, OperatorCommand):
            raise TypeError(f"operator {self._operator_name()!r}: step() must return an "
                            f"OperatorCommand, got {type(cmd).__name__}")
        shape, shape2 = self._shape, self._shape2
        for field, want in (("status", shape), ("reference_position", shape2),
                            ("reference_velocity", shape2)):
            arr = getattr(cmd, field)
            got = arr.shape if isinstance(arr, np.ndarray) else np.shape(arr)
            if got != want:
                raise ValueError(f"operator {self._operator_name()!r}: {field} has shape "
                                 f"{got}, expected {want}")
        return cmd

    def _operator_name(self) -> str:
        return getattr(self.operator, "name", type(self.operator).__name__)

    def step(self, actions: np.ndarray) -> None:
        """Advance all worlds one step with the supervisors' orders ``[W, R]``."""
        w = self.world
        shape = self._shape
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        # distress: the supervisor chose a help order (WT), or the decision information is at
        # or above the alert level near a visible obstacle (within the activation radius),
        # or the operator is driving the robot; for the robots alive, [W, R]
        self.help_requested, self.in_distress = np.empty((2, *shape), dtype=bool)
        distress(actions, self.help_mask, w.alive, w.decision_information, self._alert_level,
                 w.near_obstacle, self.under_control, self.help_requested, self.in_distress)
        if self.hard_reset:  # a robot waiting for its hard reset asks for an operator too
            self.in_distress |= w.awaiting_reset & w.alive
        cmd = self._check_command(self.operator.step(self.situation()))
        status = np.ascontiguousarray(cmd.status)
        info = cmd.info
        failed = (np.ascontiguousarray(np.broadcast_to(
            np.asarray(info["failed_reload"], dtype=bool), shape))
            if "failed_reload" in info else self._no_failure)  # (a knowledge base's aborts)
        # The answer applied in one compiled pass (hmrcs_marl._kernels.apply_command): the
        # take-overs (HUMAN or MEMORY for a robot in distress or already driven) impose HT or
        # KT, the supervisor's order otherwise; the decision waiting time (distress onset →
        # take-over) and the counters (switches, interventions, reloads, …).
        takes, started, switched = np.empty((3, *shape), dtype=bool)
        mode = np.empty(shape, dtype=np.int64)
        wait = np.empty(shape)
        status_out = np.empty(shape, dtype=np.int8)
        c = self.counters
        n_started = apply_command(status, HUMAN, MEMORY, actions, self.in_distress,
                                  self.under_control, w.alive, self.prev_mode, w.time, self.ht,
                                  self.kt, failed, self.clock.since, takes, mode, wait, started,
                                  switched, status_out, *c.on_command, self.last_wait)
        if n_started < 0:
            raise ValueError(f"operator {self._operator_name()!r}: status values must be "
                             f"IDLE/DECIDING/HUMAN/MEMORY (0-3), got {np.unique(status)}")
        self.command_info = info
        if n_started:  # rare: one entry per take-over
            for wi, ri in zip(*np.nonzero(started)):
                c.waits[wi][ri].append(float(wait[wi, ri]))
        self.taken_over, self.switched, self.status = started, switched, status_out
        self.under_control = takes
        was_alive = w.alive.copy()
        was_collided = w.collided.copy()
        if self.hard_reset:  # an operator (HUMAN, not the memory) spends steps on a reset
            was_waiting = w.awaiting_reset.copy()
            on_it = was_waiting & takes & (status == HUMAN)
            self.reset_steps = np.where(was_waiting, self.reset_steps + on_it, 0)
            reset_done = was_waiting & (self.reset_steps >= self.reset_steps_needed)
        ref_pos = np.ascontiguousarray(cmd.reference_position, dtype=float)
        ref_vel = np.ascontiguousarray(cmd.reference_velocity, dtype=float)
        if self.recorder is not None:  # (a hard reset is no intervention to replay)
            human = takes & (status == HUMAN)
            if self.hard_reset:
                human &= ~w.awaiting_reset
            self.recorder.step(float(w.time[0]), human[0], started[0], wait[0], ref_pos[0],
                               ref_vel[0])
        w.step(mode, ref_pos, ref_vel)
        self.crashed = np.empty(shape, dtype=bool)  # the step a robot collides
        prev_mode = np.empty(shape, dtype=np.int64)
        # the bookkeeping after the step (one compiled pass): collisions, Σ / max tracking
        # error, steps, the first arrival within 0.5 m of the target and the decision wait
        # still open after the step (up to now; frozen once its robot stops), for the robots
        # alive before the step
        # (with hard resets a robot waiting for one stays collided: its contact counts once)
        collided = w.collided & ~was_waiting if self.hard_reset else w.collided
        after_step(was_alive, was_collided, collided, mode, self.prev_mode, self.crashed,
                   prev_mode, w.min_obstacle_distance, c.min_obstacle_distance,
                   w.true_tracking_error, w.position, w.target, w.time, self.clock.since,
                   *c.after_step)
        self.prev_mode = prev_mode
        if self.hard_reset and reset_done.any():  # back where it last stood safe, standing
            back = self._with_partners(reset_done)
            w.restore(back)
            self.reset_steps[back] = 0
            self.hard_resets += reset_done

    def _with_partners(self, done: np.ndarray) -> np.ndarray:
        """``done [W, R]`` and the robots waiting for a reset that touch one of them (two
        robots that collided with each other): a person separates them together, else the
        first back would stand in contact with the other (rare: only where a reset ends)."""
        w = self.world
        reach = 2 * self.scenario.safety.robot_radius
        out = done.copy()
        while True:
            p = w.position  # [W, R, 2]
            d = np.sqrt(((p[:, :, None, :] - p[:, None, :, :]) ** 2).sum(-1))  # [W, R, R]
            touching = ((d < reach) & out[:, None, :]).any(axis=2)
            more = w.awaiting_reset & touching & ~out
            if not more.any():
                return out
            out |= more

    # ------------------------------------------------------------------ outputs
    def reward(self) -> np.ndarray:
        """``[W, R]``: eq 24-26 (the world's), minus ``reward.switch_penalty`` on a mode change,
        ``reward.intervention_penalty`` on a take-over, ``reward.collision_penalty`` on the
        step a robot collides, ``reward.safety_depth_penalty`` per metre inside d_safe on the
        steps the supervisor's order (not the operator) drove the robot,
        ``reward.tracking_penalty`` per metre of tracking error on those steps and
        ``reward.help_penalty`` on the steps its order requested help (extensions; all 0 by
        default)."""
        rw = self.scenario.reward
        r = self.world.reward()
        if rw.switch_penalty:
            r = r - rw.switch_penalty * self.switched
        if rw.intervention_penalty:
            r = r - rw.intervention_penalty * self.taken_over
        if rw.collision_penalty:
            r = r - rw.collision_penalty * self.crashed
        if rw.safety_depth_penalty:
            depth = np.maximum(0.0, self.scenario.safety.d_safe - self.world.min_obstacle_distance)
            r = r - rw.safety_depth_penalty * depth * ~self.under_control
        if rw.tracking_penalty:
            r = r - rw.tracking_penalty * self.world.true_tracking_error * ~self.under_control
        if rw.help_penalty:
            r = r - rw.help_penalty * self.help_requested
        return r

    def observations(self) -> np.ndarray:
        """``[W, R, obs_dim]`` float32 observations (layout: :func:`observation_layout`), in
        one compiled pass (:func:`hmrcs_marl.envs._observations.write_observations`): an
        obstacle undetected or beyond sensor range reads as the sensor range, the other
        robots' distances are clipped at it, the mode is one-hot (none before the first
        step); position, potential and tracking error are clipped to the bounds
        (:func:`~hmrcs_marl.envs._observations.observation_bounds`). The scenario's
        ``observation.layout = "nearest"`` writes the fixed-size layout instead
        (:func:`~hmrcs_marl.envs._observations.observe_nearest`)."""
        w = self.world
        obs = np.empty((*self._shape, self.obs_dim), dtype=np.float32)  # [W, R, D]
        if self._nearest:
            if w.index == "grid":  # the spatial index's neighbour lists
                lists, nb_visible = w.neighbours()
                geometry, visible = self._no_geometry, self._no_visible
            else:
                (geometry, visible), lists = w.dense_geometry(), self._no_lists
                nb_visible = self._no_nb_visible
            observe_nearest(w.est_position, w.potential, geometry, visible, lists, nb_visible,
                            w.tracking_error, w.desired_position, w.desired_velocity, w.time,
                            self._horizon, self.prev_mode, self._sensor_range, self.obs_offsets,
                            self._clip_low, self._clip_high, obs)
            return obs
        # (World.sense keeps the [W, R, ·] geometry obstacle-major: the kernel reads its
        # [·, W, R] buffers; the grid computes them for this layout, whose size is O + R)
        geometry, visible = w.dense_geometry()
        observe(w.est_position, w.potential, geometry[2], visible, w.tracking_error,
                w.time, self._horizon, self.prev_mode, self._sensor_range, self.obs_offsets,
                self._clip_low, self._clip_high, obs)
        return obs

    def nearest_detected_obstacle(self) -> np.ndarray:
        """``[W, R]`` the nearest detected obstacle's estimated distance (``inf`` if none)."""
        return self.world.nearest_detected_distance.copy()
