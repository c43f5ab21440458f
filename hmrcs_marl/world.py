"""The batched HMRCS world: kinematics, sensing, elementary tasks and NSBC fusion.

Every array carries the world axis first: ``[worlds, robots, ...]``. One :class:`World` steps
all worlds at once; the PettingZoo env uses one world, the vector env many. Nothing here knows
about supervisors or human models: :meth:`World.step` takes each robot's *mode* (an index into
``scenario.mode_names``) and the operator's reference (used by the human and memory tasks).

Elementary tasks (each gives a Jacobian J and its own velocity v = J⁺σ per robot):

* ``motion`` — eq 17-18, CLIK: ``v = ρ̇_md + Λ_m (ρ_md − p̂)``, J = I.
* ``obstacle`` — eq 19-20, one 1-D equality task per *detected* obstacle within the activation
  radius, nearest first: ``J = (p̂ − p_o)ᵀ/‖p̂ − p_o‖``, ``σ = Λ_o (d_safe − ‖p̂ − p_o‖)``. Other
  robots count as moving obstacles with ``robot_d_safe``. Two obstacles closer than 2·d_safe
  leave the motion task no null space between them: the paper's local minimum.
* ``hold`` — keep the position at which the hold began: ``v = Λ_hold (p_anchor − p̂)``, J = I.
* ``human`` — eq 21-22: ``v = ρ̇_hd + Λ_h (ρ_hd − p̂)`` with the operator's reference, J = I.
* ``memory`` — the same form with the knowledge base's reference (KT).

Kinematics: single integrator, speed saturation, a first-order speed lag standing in for the
on-board PID, optional velocity disturbance. Positioning: exact, or UWB fixes filtered by a
constant-velocity Kalman filter (:mod:`hmrcs_marl.estimation`). Controllers and observations
use the estimate ``p̂``; metrics and rewards use the truth.

The step runs the compiled kernels of :mod:`hmrcs_marl._kernels` (sensing, rows, fusion,
kinematics, reward). :func:`potential_field` (eq 10) here, like :mod:`hmrcs_marl.nsbc`
(eq 7-8), is the numpy reference formula the kernels are tested against
(``tests/test_kernels.py``), not what the step calls.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hmrcs_marl._kernels import (
    advance,
    collide,
    fused_velocity,
    sense_world,
    tracking_safety_reward,
)
from hmrcs_marl.config import Scenario
from hmrcs_marl.estimation import BatchedKalmanFilter, FilterpyBank, measure_uwb
from hmrcs_marl.streams import WorldStreams

__all__ = ["World", "potential_field", "BANK_TASKS"]

# The 2-D tasks by slot (slot 0: none), as hmrcs_marl._kernels.task_velocity_2d numbers them.
BANK_TASKS = ("null", "motion", "hold", "human", "memory")


def _min_last(x: np.ndarray) -> np.ndarray:
    """Minimum over the (short) last axis, ``inf`` if it is empty. On an obstacle-major array
    (see :meth:`World.sense`) the reduction runs over contiguous ``[W, R]`` slabs."""
    return x.min(axis=-1, initial=np.inf)


def _sum_last(x: np.ndarray) -> np.ndarray:
    """Sum over the (short) last axis in numpy's order for a contiguous last axis (sequential
    below 8 terms, then 8 running sums added pairwise), whatever the memory layout of ``x``:
    the same result, bit for bit, as ``np.ascontiguousarray(x).sum(-1)``."""
    n = x.shape[-1]
    if n == 0 or n > 128:  # (numpy splits longer sums in halves)
        return np.ascontiguousarray(x).sum(axis=-1)
    if n < 8:
        out = x[..., 0] + 0.0  # numpy starts from 0
        for j in range(1, n):
            out += x[..., j]
        return out
    r = [x[..., j] for j in range(8)]
    i = 8
    while i < n - n % 8:
        r = [r[j] + x[..., i + j] for j in range(8)]
        i += 8
    out = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    for j in range(i, n):
        out += x[..., j]
    return out


def potential_field(distance: np.ndarray, gain: float, influence_radius: float,
                    known: np.ndarray | None = None) -> np.ndarray:
    """Repulsive potential of eq 10, summed over the last axis (the reference formula:
    the step computes it in :func:`hmrcs_marl._kernels.sense_geometry`).

    ``U = Σ_j ½ λ (1/d_j − 1/d_o)²`` for ``d_j ≤ d_o`` (``distance`` is ``[..., obstacles]``,
    with ``inf`` for obstacles the robot has not detected, or ``known`` marks the detected).
    """
    u = np.maximum(distance, 1e-3)  # d
    np.divide(1.0, u, out=u)
    u -= 1.0 / influence_radius
    np.square(u, out=u)
    u *= 0.5 * gain  # ½ λ (1/d − 1/d_o)²
    inside = distance <= influence_radius
    if known is not None:
        inside &= known
    u *= inside  # 0 beyond d_o (u is finite)
    return _sum_last(u)


class World:
    """``num_worlds`` independent copies of one scenario, stepped together.

    Args:
        scenario: the validated scenario.
        num_worlds: number of worlds W.
        filter_factory: optional ``factory(world, robot, initial_position)`` returning a filterpy
            filter per robot, used instead of the batched Kalman filter when UWB is enabled.
    """

    def __init__(
        self,
        scenario: Scenario,
        num_worlds: int = 1,
        filter_factory: Callable[..., Any] | None = None,
    ):
        sc = self.scenario = scenario
        self.num_worlds = W = int(num_worlds)
        self.num_robots = R = len(sc.robots)
        self.num_obstacles = O = len(sc.obstacles)
        self.dt = sc.dt
        self.filter_factory = filter_factory
        self.start = np.array([r.start for r in sc.robots], dtype=float)  # [R, 2]
        self.target = np.array([r.target for r in sc.robots], dtype=float)  # [R, 2]
        self.motion_offset = np.array([r.motion_offset for r in sc.robots], dtype=float)
        self.motion_velocity = np.array([r.motion_velocity for r in sc.robots], dtype=float)
        self.obstacles = np.array([o.position for o in sc.obstacles], dtype=float).reshape(O, 2)
        self.newly_detected = np.array([o.newly_detected for o in sc.obstacles], dtype=bool)
        self.collision_radius = sc.safety.robot_radius + sc.safety.obstacle_radius
        self.speed_alpha = 1.0 - np.exp(-self.dt / sc.dynamics.speed_lag)
        self._build_mode_table()
        # per-step variates: UWB noise + outlier offset (4 normals) and an outlier/dropout draw
        # (1 uniform) when UWB is on; a velocity disturbance (2 normals) when it is on
        self._n_normal = (4 if sc.uwb.enabled else 0) + (2 if sc.dynamics.disturbance_std else 0)
        self._noise = WorldStreams(W, R, self._n_normal, 1 if sc.uwb.enabled else 0)
        self._eye_other = ~np.eye(R, dtype=bool)  # [R, R]
        self._obs_x, self._obs_y = self.obstacles[:, 0].copy(), self.obstacles[:, 1].copy()  # [O]
        # d_safe of each obstacle candidate: the static obstacles, then the robots  [O + R]
        self._cand_safe = np.concatenate([np.full(O, sc.safety.d_safe),
                                          np.full(R, sc.safety.robot_d_safe)])
        self._max_rows = min(sc.safety.max_obstacle_rows, O + R)  # k rows at most
        self._exact = not sc.uwb.enabled
        self._reward_params = (sc.reward.tracking_scale, sc.reward.k_r, sc.safety.d_safe,
                               sc.reward.safety_penalty)  # eq 24-26
        self._horizon = sc.scenario.horizon
        self._sense_params = (sc.sensing.sensor_range, sc.potential.gain,
                              sc.potential.influence_radius, sc.safety.activation_radius,
                              sc.safety.robot_activation_radius)
        self._no_disturbance = np.empty((0, 0, 2))
        self._alloc()

    # ------------------------------------------------------------------ setup
    def _build_mode_table(self) -> None:
        """Per mode: its first 2-D task (a ``BANK_TASKS`` slot, 0 if none), whether the stack
        starts with it, and whether it holds.

        A stack lists each task once (the scenario validates it) and obstacle avoidance is the
        only task that is not 2-D, so from the top a stack is: maybe the obstacle rows, then
        its first 2-D task. That task has J = I (full rank): nothing below it gets any null
        space. So a stack that starts with it executes it alone, and the others are the
        obstacle rows fused with it (or alone, if there is none): see
        :meth:`fused_reference`."""
        stacks = self.scenario.mode_stacks
        first = [next((t for t in s if t != "obstacle"), "null") for s in stacks]
        self.mode_first_2d = np.array([BANK_TASKS.index(t) for t in first])  # [M]
        self.mode_leads_2d = np.array([s[0] != "obstacle" for s in stacks])  # [M]
        self.hold_modes = np.array(["hold" in s for s in stacks])  # [M]

    def _alloc(self) -> None:
        W, R, O = self.num_worlds, self.num_robots, self.num_obstacles
        self.step_count = np.zeros(W, dtype=np.int64)  # [W]
        self._time = np.zeros(W)  # [W] step_count · dt (see time)
        self.position = np.zeros((W, R, 2))  # true
        self.velocity = np.zeros((W, R, 2))  # true (after the speed loop)
        self.est_position = np.zeros((W, R, 2))
        self.est_velocity = np.zeros((W, R, 2))
        self._detected = np.zeros((O, W, R), dtype=bool)  # [O, W, R] (obstacle-major)
        self.detected = self._detected.transpose(1, 2, 0)  # [W, R, O] view
        self.hold_anchor = np.zeros((W, R, 2))
        self.alive = np.ones((W, R), dtype=bool)
        self.collided = np.zeros((W, R), dtype=bool)
        self.mode = np.zeros((W, R), dtype=np.int64)
        self.fused_velocity = np.zeros((W, R, 2))
        self.uwb_outlier = np.zeros((W, R), dtype=bool)
        self.kf: BatchedKalmanFilter | FilterpyBank | None = None

    def reset(self, worlds: np.ndarray | None = None, rngs: list | None = None) -> None:
        """Reset the given worlds (all by default), each with its own ``np.random.Generator``."""
        W = self.num_worlds
        worlds = np.arange(W) if worlds is None else np.asarray(worlds)
        if rngs is None:
            children = np.random.SeedSequence(0).spawn(W)
            rngs = [np.random.default_rng(children[w]) for w in worlds]
        self.step_count[worlds] = 0
        self.position[worlds] = self.start
        self.velocity[worlds] = 0.0
        self.detected[worlds] = ~self.newly_detected
        self.hold_anchor[worlds] = self.start
        self.alive[worlds] = True
        self.collided[worlds] = False
        self.mode[worlds] = 0
        self.fused_velocity[worlds] = 0.0
        self._noise.reset(worlds, rngs)
        if self.scenario.uwb.enabled:
            self._reset_filter(worlds)
        else:
            self.est_position[worlds] = self.position[worlds]
            self.est_velocity[worlds] = 0.0
        self.sense()

    def _reset_filter(self, worlds: np.ndarray) -> None:
        uwb = self.scenario.uwb
        if self.filter_factory is not None:
            if self.kf is None or len(worlds) == self.num_worlds:
                self.kf = FilterpyBank(self.filter_factory, self.position.copy())
            else:
                fresh = FilterpyBank(self.filter_factory, self.position.copy())
                for w in worlds:
                    self.kf.filters[w] = fresh.filters[w]
        else:
            fresh = BatchedKalmanFilter(self.dt, uwb, self.position, uwb.noise_std)
            if self.kf is None or len(worlds) == self.num_worlds:
                self.kf = fresh
            else:
                self.kf.x[worlds], self.kf.P[worlds] = fresh.x[worlds], fresh.P[worlds]
        self.est_position[worlds] = self.kf.position[worlds]
        self.est_velocity[worlds] = self.kf.velocity[worlds]

    # ------------------------------------------------------------------ sensing
    @property
    def time(self) -> np.ndarray:
        """Simulation time of each world (s), ``[W]`` (``step_count · dt``, updated by
        :meth:`sense`; do not modify)."""
        return self._time

    def sense(self) -> None:
        """Recompute everything derived from the state (desired points, errors, distances) and
        latch the obstacles now within sensor range (true distances) as detected.

        The ``[W, R, O]`` obstacle arrays (and the ``[W, R, R]`` robot ones) are stored
        obstacle-major, as views of ``[O, W, R]`` buffers: their elementwise work and their
        reductions over obstacles run on contiguous ``[W, R]`` slabs, not on short rows."""
        exact = self._exact  # p̂ = p (no UWB): the estimated geometry is the true one
        # One compiled pass (hmrcs_marl._kernels.sense_world): p̂ − p_c of every obstacle
        # candidate c (the obstacles, then the robots) and ‖p̂ − p_c‖; the detections latched,
        # the visible obstacles, the potential of eq 10, the nearest obstacle's distance; the
        # motion task's ρ_md, ρ̇_md (eq 17-18) and tracking error ρ_md − p̂ (eq 23). The
        # [W, R, O] obstacle arrays (and [W, R, R] robot ones) are views of [·, W, R] buffers.
        W, R, O = self.num_worlds, self.num_robots, self.num_obstacles
        self._time = np.empty(W)  # [W] step_count · dt
        self._geometry = geometry = np.empty((3, O + R, W, R))  # cx, cy, cd: [C, W, R] each
        self._true_d = true_d = geometry[2] if exact else np.empty((O, W, R))  # (exact: cd)
        self._visible = visible = np.empty((O, W, R), dtype=bool)
        distances = np.empty((5, W, R))  # [W, R] each
        self.near_obstacle = np.empty((W, R), dtype=bool)  # a visible one within activation
        self._row_candidates = np.empty((W, R), dtype=np.int64)  # (see fused_reference)
        motion = np.empty((3, W, R, 2))  # ρ_md, ρ̇_md, e: [W, R, 2] each
        (self.potential, self.min_obstacle_distance, self.nearest_detected_distance,
         nearest_robot, self.decision_information) = distances  # inf if none (detected)
        self.true_tracking_error = self.decision_information if exact else np.empty((W, R))
        sense_world(self.est_position, self.position, self._obs_x, self._obs_y, self._detected,
                    *self._sense_params, exact, self.step_count, self.dt, self._horizon,
                    self.motion_offset, self.motion_velocity, self._time, geometry, true_d,
                    visible, distances, self.near_obstacle, self._row_candidates, motion,
                    self.true_tracking_error)
        self.desired_position, self.desired_velocity, self.tracking_error = motion
        self.obstacle_distance = geometry[2, :O].transpose(1, 2, 0)  # [W, R, O] (estimated)
        self.obstacle_visible = visible.transpose(1, 2, 0)  # [W, R, O]
        if exact:
            self._true_robot_distance = None  # (the estimated one: see true_robot_distance)
            self.nearest_robot_distance = nearest_robot  # [W, R] (true)
        else:
            px, py = self.position[..., 0], self.position[..., 1]  # [W, R]
            tx = (px - px.T[:, :, None]).transpose(1, 2, 0)  # [W, R, R]
            ty = (py - py.T[:, :, None]).transpose(1, 2, 0)
            trd = np.sqrt(tx * tx + ty * ty)
            trd[:, ~self._eye_other] = np.inf
            self._true_robot_distance = trd  # [W, R, R]
            self.nearest_robot_distance = _min_last(trd)  # [W, R] (true)

    @property
    def robot_distance(self) -> np.ndarray:
        """``[W, R, R]`` estimated distance to each other robot, inf on the diagonal (a view
        of :meth:`sense`'s buffer)."""
        return self._geometry[2, self.num_obstacles:].transpose(1, 2, 0)

    @property
    def true_robot_distance(self) -> np.ndarray:
        """``[W, R, R]`` true distance to each other robot, inf on the diagonal."""
        t = self._true_robot_distance
        return self.robot_distance if t is None else t

    @property
    def true_obstacle_distance(self) -> np.ndarray:
        """``[W, R, O]`` true distance to each obstacle (a view of :meth:`sense`'s buffer)."""
        return self._true_d[:self.num_obstacles].transpose(1, 2, 0)

    # ------------------------------------------------------------------ tasks
    def fused_reference(self, mode: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray):
        """The NSBC composite velocity ``[W, R, 2]`` for each robot's mode (eq 7-8).

        A stack that starts with its first 2-D task (J = I, full rank) executes that task
        alone: its projector is exactly I, so nothing below it gets any null space
        (``v = v_2d``). The others (see :meth:`_build_mode_table`) are their active obstacle
        rows (eq 19-20: the detected static obstacles within the activation radius, then the
        other robots within theirs; the ``safety.max_obstacle_rows`` nearest, nearest first,
        ties by candidate index), then that task (inactive, zero rows add and remove
        nothing), fused in one compiled pass (:func:`hmrcs_marl._kernels.fused_velocity`:
        :func:`~hmrcs_marl._kernels.obstacle_rows`, then
        :func:`~hmrcs_marl._kernels.fuse_rows_then_2d`, which is
        :func:`~hmrcs_marl.nsbc.fuse_planar` per robot).
        """
        v = np.empty(self.est_position.shape)  # [W, R, 2]
        self._fused_velocity(np.ascontiguousarray(mode, dtype=np.int64), ref_pos, ref_vel, v)
        return v

    def _fused_velocity(self, mode: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray,
                        v: np.ndarray) -> None:
        """:meth:`fused_reference` into ``v [W, R, 2]`` (``mode`` C-contiguous int64)."""
        sc, g = self.scenario, self.scenario.gains
        fused_velocity(mode, self.mode_first_2d, self.mode_leads_2d, self.desired_velocity,
                       self.tracking_error, self.est_position, self.hold_anchor, ref_pos,
                       ref_vel, g.motion, g.hold, g.human, g.memory, self._geometry,
                       self._detected, self._row_candidates, sc.safety.activation_radius,
                       sc.safety.robot_activation_radius, self._cand_safe, g.obstacle,
                       self._max_rows, v)

    # ------------------------------------------------------------------ step
    def step(self, mode: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray) -> None:
        """Advance every world one sampling interval.

        Args:
            mode: ``[W, R]`` index into ``scenario.mode_names`` per robot.
            ref_pos, ref_vel: ``[W, R, 2]`` the operator's reference (human / memory task).
        """
        sc, g = self.scenario, self.scenario.gains
        mode = np.ascontiguousarray(mode, dtype=np.int64)
        normal, uniform = self._noise.next() if self._n_normal else (None, None)
        disturbance = (sc.dynamics.disturbance_std * normal[..., -2:]
                       if sc.dynamics.disturbance_std > 0 else self._no_disturbance)
        # One compiled pass (hmrcs_marl._kernels.advance): robots entering a hold mode keep
        # the position it began at; the NSBC composite velocity (see fused_reference); speed
        # saturation, the first-order speed loop (the on-board PID), p += (v + w) Δt.
        self.fused_velocity = v_d = np.empty(self.est_position.shape)  # [W, R, 2]
        position = np.empty(self.position.shape)  # [W, R, 2]
        advance(mode, self.mode, self.hold_modes, self.mode_first_2d, self.mode_leads_2d,
                self.desired_velocity, self.tracking_error, self.est_position, self.hold_anchor,
                np.ascontiguousarray(ref_pos, dtype=float),
                np.ascontiguousarray(ref_vel, dtype=float), g.motion, g.hold, g.human,
                g.memory, self._geometry, self._detected, self._row_candidates,
                sc.safety.activation_radius, sc.safety.robot_activation_radius,
                self._cand_safe, g.obstacle, self._max_rows, self.alive, disturbance,
                sc.dynamics.max_speed, self.speed_alpha, self.dt, self.velocity, self.position,
                v_d, position)
        self.mode = mode
        self.position = position
        self.step_count += 1
        if sc.uwb.enabled:
            z, self.uwb_outlier = measure_uwb(self.position, sc.uwb, uniform[..., 0],
                                              normal[..., :4])
            self.kf.predict()
            self.kf.update(z)
            self.est_position = self.kf.position
            self.est_velocity = self.kf.velocity
        else:
            self.est_position = self.position.copy()
            self.est_velocity = self.velocity.copy()
        self.sense()
        collide(self.min_obstacle_distance, self.nearest_robot_distance, self.collision_radius,
                2 * sc.safety.robot_radius, sc.episode.terminate_on_collision, self.collided,
                self.alive)

    # ------------------------------------------------------------------ reward
    def reward(self) -> np.ndarray:
        """Eq 24-26 per robot ``[W, R]``: ``−15 tanh(eᵀe Δt − k_r) − 12·[inside d_safe]``."""
        out = np.empty(self.alive.shape)  # [W, R], one compiled pass (hmrcs_marl._kernels)
        tracking_safety_reward(self.true_tracking_error.reshape(-1),
                               self.min_obstacle_distance.reshape(-1), self.dt,
                               *self._reward_params, out.reshape(-1))
        return out

