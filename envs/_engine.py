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
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hmrcs_marl._kernels import rows, update_counters
from hmrcs_marl.config import Scenario
from hmrcs_marl.envs._arguments import check_max_cycles, world_roots
from hmrcs_marl.envs._observations import (
    observation_bounds,
    observation_layout,
    observation_offsets,
    write_observations,
)
from hmrcs_marl.human_models.base import (
    HUMAN,
    MEMORY,
    HumanOperator,
    OperatorCommand,
    Situation,
    with_world_resets,
)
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
        self.obs_offsets = observation_offsets(self.layout)  # [8] each block's first column
        self.obs_low, self.obs_high = observation_bounds(sc, self.max_cycles)  # [D] float32
        self._clip_low = self.obs_low.astype(np.float64)  # (the kernel's copies)
        self._clip_high = self.obs_high.astype(np.float64)
        self.counters = EpisodeCounters(num_worlds, self.num_robots)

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
        self.command_info: dict[str, np.ndarray] = {}
        self.counters.reset(np.arange(W))
        self._update_counters_after_step(first=True)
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
        self.counters.reset(worlds)
        self._update_counters_after_step(first=True)

    # ------------------------------------------------------------------ step
    def situation(self, help_requested: np.ndarray) -> Situation:
        w, sc = self.world, self.scenario
        near = w.near_obstacle  # a visible obstacle within the activation radius, [W, R]
        alert = (w.decision_information >= sc.decision.alert_level) & near
        self.in_distress = w.alive & (help_requested | alert | self.under_control)
        return Situation(
            time=w.time.copy(), dt=w.dt, position=w.est_position,
            velocity=w.est_velocity, desired_position=w.desired_position,
            desired_velocity=w.desired_velocity, decision_information=w.decision_information,
            in_distress=self.in_distress, help_requested=help_requested,
            under_control=self.under_control, obstacle_positions=w.obstacles,
            obstacle_visible=w.obstacle_visible, obstacle_distance=w.obstacle_distance,
            potential=w.potential, alive=w.alive.copy(),
        )

    def _check_command(self, cmd: Any) -> OperatorCommand:
        name = getattr(self.operator, "name", type(self.operator).__name__)
        shape = (self.num_worlds, self.num_robots)
        if not isinstance(cmd, OperatorCommand):
            raise TypeError(f"operator {name!r}: step() must return an OperatorCommand, "
                            f"got {type(cmd).__name__}")
        for field, want in (("status", shape), ("reference_position", (*shape, 2)),
                            ("reference_velocity", (*shape, 2))):
            arr = np.asarray(getattr(cmd, field))
            if arr.shape != want:
                raise ValueError(f"operator {name!r}: {field} has shape {arr.shape}, "
                                 f"expected {want}")
        if cmd.status.min(initial=0) < 0 or cmd.status.max(initial=0) > 3:
            raise ValueError(f"operator {name!r}: status values must be IDLE/DECIDING/HUMAN/"
                             f"MEMORY (0-3), got {np.unique(cmd.status)}")
        return cmd

    def step(self, actions: np.ndarray) -> None:
        """Advance all worlds one step with the supervisors' orders ``[W, R]``."""
        w = self.world
        actions = np.asarray(actions, dtype=np.int64)
        self.help_requested = self.help_mask[actions] & w.alive
        sit = self.situation(self.help_requested)
        cmd = self._check_command(self.operator.step(sit))
        self.command_info = cmd.info
        status = np.asarray(cmd.status)
        human, memory = status == HUMAN, status == MEMORY  # [W, R]
        takes = (human | memory) & (self.in_distress | self.under_control) & w.alive
        mode = actions.copy()  # (the world keeps it: not the caller's array)
        if takes.any():  # the operator imposes HT (human) or KT (memory)
            mode = np.where(takes & human, self.ht, np.where(takes & memory, self.kt, actions))
        # decision waiting time: distress onset → take-over
        t = w.time[:, None]  # [W, 1]
        wait = self.clock.update(t, self.in_distress, takes, self.under_control)
        started = takes & ~self.under_control
        self.taken_over = started
        c = self.counters
        entered = mode != self.prev_mode
        self.switched = entered & (self.prev_mode >= 0) & w.alive
        c.switches += self.switched
        c.interventions += (mode == self.ht) & entered
        c.reloads += (mode == self.kt) & entered
        if "failed_reload" in cmd.info:  # a knowledge base aborted a reload to the human
            c.failed_reloads += np.asarray(cmd.info["failed_reload"], dtype=bool) & w.alive
        if started.any():  # rare: one entry per take-over
            c.takeover_waiting_s += np.where(started, wait, 0.0)
            for wi, ri in zip(*np.nonzero(started)):
                c.waits[wi][ri].append(float(wait[wi, ri]))
            self.last_wait = np.where(started, wait, self.last_wait)
        self.status = (status * (takes | self.in_distress)).astype(np.int8)
        self.under_control = takes
        was_alive = w.alive.copy()
        was_collided = w.collided.copy()
        ref_pos = np.asarray(cmd.reference_position, dtype=float)
        ref_vel = np.asarray(cmd.reference_velocity, dtype=float)
        if self.recorder is not None:
            human = takes & human
            self.recorder.step(float(t[0, 0]), human[0], started[0], wait[0], ref_pos[0],
                               ref_vel[0])
        w.step(mode, ref_pos, ref_vel)
        self.crashed = w.collided & ~was_collided  # the step a robot collides
        self.prev_mode = np.where(was_alive, mode, self.prev_mode)
        self._update_counters_after_step(alive=was_alive)

    def _update_counters_after_step(self, first: bool = False, alive=None) -> None:
        w, c = self.world, self.counters
        alive = w.alive if alive is None else alive
        c.min_obstacle_distance = np.minimum(c.min_obstacle_distance, w.min_obstacle_distance)
        if first:
            return
        # collisions, Σ / max tracking error, steps, the first arrival within 0.5 m of the
        # target and the decision wait still open after the step (up to now; frozen once its
        # robot stops), for the robots alive before the step (one compiled pass)
        update_counters(alive.reshape(-1), w.collided.reshape(-1),
                        w.true_tracking_error.reshape(-1), w.position.reshape(-1, 2), w.target,
                        w.time, rows(self.clock.since), rows(c.collisions),
                        rows(c.tracking_error_sum), rows(c.max_tracking_error), rows(c.steps),
                        rows(c.time_to_target), rows(c.unanswered_distress_s))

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
        (:func:`~hmrcs_marl.envs._observations.observation_bounds`)."""
        w, sc = self.world, self.scenario
        obs = np.empty((*w.alive.shape, self.obs_dim), dtype=np.float32)  # [W, R, D]
        WR = w.alive.size
        # World.sense stores the [W, R, ·] geometry obstacle-major: these are [·, W·R] views
        obstacle_distance = w.obstacle_distance.transpose(2, 0, 1).reshape(-1, WR)
        visible = w.obstacle_visible.transpose(2, 0, 1).reshape(-1, WR)
        robot_distance = w.robot_distance.transpose(2, 0, 1).reshape(-1, WR)
        write_observations(w.est_position.reshape(WR, 2), w.potential.reshape(WR),
                           obstacle_distance, visible, robot_distance,
                           w.tracking_error.reshape(WR, 2),
                           np.minimum(w.time / sc.scenario.horizon, 1.0),
                           self.prev_mode.reshape(WR), sc.sensing.sensor_range,
                           self.obs_offsets, self._clip_low, self._clip_high, obs)
        return obs

    def nearest_detected_obstacle(self) -> np.ndarray:
        """``[W, R]`` the nearest detected obstacle's estimated distance (``inf`` if none)."""
        return self.world.nearest_detected_distance.copy()
