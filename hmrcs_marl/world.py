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

Hard resets (``episode.hard_reset_time`` > 0, an extension): a robot that collides is not
terminated but stands still (``awaiting_reset``) until the engine calls :meth:`World.restore`,
which puts it back where it last stood safe (outside d_safe of every obstacle and robot_d_safe
of every other robot).

Neighbour search (``[sensing] index``): ``dense`` measures every obstacle and every other robot
from every robot; ``grid`` (:mod:`hmrcs_marl._neighbours`) only those near it, through a
uniform grid, with the same results bit for bit. With the grid the dense ``[W, R, O]`` and
``[W, R, R]`` arrays are :class:`PairView` objects, computed when read (only the rows a key
selects). ``auto`` picks the grid with the fixed-size observation where it spares each robot
enough of the candidates the dense search measures
(:func:`hmrcs_marl._neighbours.auto_index`: the scene's candidates and the area they spread
over, not their count alone).

The step runs the compiled kernels of :mod:`hmrcs_marl._kernels` (sensing, rows, fusion,
kinematics, reward). :func:`potential_field` (eq 10) here, like :mod:`hmrcs_marl.nsbc`
(eq 7-8) and the rest of :mod:`hmrcs_marl.reference`, is the numpy reference formula the
kernels are tested against (``tests/core/test_kernels.py``), not what the step calls.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hmrcs_marl._kernels import (
    Avoidance,
    Kinematics,
    ModeTable,
    RewardParams,
    Sensed,
    SensingParams,
    TaskGains,
    advance,
    collide,
    fused_velocity,
    motion_reference,
    sense_geometry,
    sense_world,
    tracking_safety_reward,
)
from hmrcs_marl._neighbours import auto_index, build_grid, search_radius, sense_grid
from hmrcs_marl.config import Scenario
from hmrcs_marl.estimation import BatchedKalmanFilter, FilterpyBank, measure_uwb
from hmrcs_marl.streams import WorldStreams

__all__ = ["World", "PairView", "potential_field", "BANK_TASKS"]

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


class PairView(np.lib.mixins.NDArrayOperatorsMixin):
    """A ``[W, R, N]`` array of robot-candidate pairs that the spatial index does not keep
    (the distance to every obstacle, or to every other robot), computed when it is read.

    Indexing the world and robot axes (``v[w]``, ``v[mask]`` with a ``[W, R]`` mask, ``v[wi,
    ri]``, …) computes only the rows it selects; anything else — ``np.asarray(v)``, numpy
    functions and operators (``v < 3``, ``~v``), ndarray methods and attributes (``v.min()``,
    ``v.reshape(…)``, ``v.T``), other keys — the whole array. Both give, bit for bit, what the
    dense sensing holds. It reads the world's last :meth:`World.sense` each time it is read
    (where the dense index gives new arrays after each step): to keep a step's values, keep
    ``np.asarray(v)``, not the view."""

    def __init__(self, shape: tuple[int, int, int], dtype: Any,
                 rows: Callable[[np.ndarray], np.ndarray], full: Callable[[], np.ndarray]):
        self.shape, self.dtype = shape, np.dtype(dtype)
        self._rows, self._full = rows, full  # flat rows (w·R + r) → [n, N]; → [W, R, N]
        self._index = np.arange(shape[0] * shape[1]).reshape(shape[:2])

    @property
    def ndim(self) -> int:
        return 3

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        return f"PairView(shape={self.shape}, dtype={self.dtype})"

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        a = self._full()
        return a if dtype is None else a.astype(dtype, copy=False)

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        inputs = tuple(np.asarray(x) if isinstance(x, PairView) else x for x in inputs)
        return getattr(ufunc, method)(*inputs, **kwargs)

    def __getattr__(self, name: str) -> Any:  # (ndarray's methods and attributes: the whole)
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(np.asarray(self), name)

    def __getitem__(self, key: Any) -> np.ndarray:
        key = key if isinstance(key, tuple) else (key,)
        key = tuple(np.asarray(k) if isinstance(k, list) else k for k in key)
        used = split = 0
        for k in key:  # the part of the key on the [W, R] axes: key[:split]
            if k is None or k is Ellipsis:
                return np.asarray(self)[key]
            used += k.ndim if isinstance(k, np.ndarray) and k.dtype == bool else 1
            split += 1
            if used >= 2:
                break
        head, tail = key[:split], key[split:]
        if used > 2 or any(not isinstance(t, (int, np.integer, slice)) for t in tail):
            return np.asarray(self)[key]
        sel = self._index[head]
        out = self._rows(np.ravel(sel)).reshape(*np.shape(sel), self.shape[2])
        return out[(..., *tail)] if tail else out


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
        # the step's fixed argument groups (hmrcs_marl._kernels: unpacked into its calls)
        g = sc.gains
        self._task_gains = TaskGains(g.motion, g.hold, g.human, g.memory)
        self._avoidance = Avoidance(sc.safety.activation_radius,
                                    sc.safety.robot_activation_radius, self._cand_safe,
                                    g.obstacle, self._max_rows)  # eq 19-20
        self._kinematics = Kinematics(sc.dynamics.max_speed, self.speed_alpha, self.dt)
        self._exact = not sc.uwb.enabled
        self._reward_params = RewardParams(sc.reward.tracking_scale, sc.reward.k_r,
                                           sc.safety.d_safe, sc.reward.safety_penalty)
        self._horizon = sc.scenario.horizon
        self._sense_params = SensingParams(sc.sensing.sensor_range, sc.potential.gain,
                                           sc.potential.influence_radius,
                                           sc.safety.activation_radius,
                                           sc.safety.robot_activation_radius)
        self._no_disturbance = np.empty((0, 0, 2))
        self._hard_reset = sc.hard_reset_steps > 0  # (restore(): the engine's call)
        # the neighbour search (module hmrcs_marl._neighbours): "auto" takes the grid for the
        # nearest observation layout where it spares each robot enough of the candidates the
        # dense search visits (auto_index; the paper layout reads every pair)
        index = sc.sensing.index
        if index == "auto":
            index = auto_index(sc)
        self.index = index  # "dense" or "grid"
        self._search_radius = search_radius(sc)
        self._no_geometry = np.zeros((3, 0, 0, 0))
        self._no_neighbours = (np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.int64),
                               np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)))
        if self.index == "grid":
            x0, y0, h, nx, ny, self._o_start, self._o_items = build_grid(
                self._obs_x, self._obs_y, self._search_radius)
            self._o_grid = np.array([x0, y0, h, nx, ny], dtype=float)
            self._capacity = max(1, min(O + R, 16))  # entries per robot's list (grows)
            self._make_pair_views()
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
        self._modes = ModeTable(self.hold_modes, self.mode_first_2d, self.mode_leads_2d)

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
        # hard resets (episode.hard_reset_time > 0): the robots that collided and stand still
        # until restore(); where each last stood safe (the place restore() puts it back)
        self.awaiting_reset = np.zeros((W, R), dtype=bool)
        self.last_safe_position = np.zeros((W, R, 2))
        self._known_count = np.zeros((W, R), dtype=np.int64)  # detected obstacles (the grid)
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
        self._known_count[worlds] = np.count_nonzero(~self.newly_detected)
        self.hold_anchor[worlds] = self.start
        self.alive[worlds] = True
        self.collided[worlds] = False
        self.awaiting_reset[worlds] = False
        self.last_safe_position[worlds] = self.start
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
        if self.index == "grid":
            self._sense_grid()
            return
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
        distances = np.empty((6, W, R))  # [W, R] each
        self.near_obstacle = np.empty((W, R), dtype=bool)  # a visible one within activation
        self._row_candidates = np.empty((W, R), dtype=np.int64)  # (see fused_reference)
        motion = np.empty((3, W, R, 2))  # ρ_md, ρ̇_md, e: [W, R, 2] each
        (self.potential, self.min_obstacle_distance, self.nearest_detected_distance,
         nearest_robot, self.decision_information,
         self.nearest_visible_distance) = distances  # inf if none (detected, visible)
        self.true_tracking_error = self.decision_information if exact else np.empty((W, R))
        sense_world(self.est_position, self.position, self._obs_x, self._obs_y, self._detected,
                    *self._sense_params, exact, self.step_count, self.dt, self._horizon,
                    self.motion_offset, self.motion_velocity, self._time, geometry, true_d,
                    visible, distances, self.near_obstacle, self._row_candidates, motion,
                    self.true_tracking_error)
        self.desired_position, self.desired_velocity, self.tracking_error = motion
        # what the step's kernels read: the dense geometry (the grid's lists: empty)
        self._sensed = Sensed(geometry, self._detected, self._row_candidates,
                              self._no_neighbours)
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

    def _sense_grid(self) -> None:
        """:meth:`sense` with the spatial index (:func:`hmrcs_marl._neighbours.sense_grid`):
        the same ``[W, R]`` results, each robot's neighbour list instead of the dense
        ``[·, W, R]`` geometry, and the dense views as :class:`PairView` objects."""
        exact = self._exact
        W, R, O = self.num_worlds, self.num_robots, self.num_obstacles
        self._time = self.step_count * self.dt  # [W]
        distances = np.empty((6, W, R))  # [W, R] each, as in the dense sense
        (self.potential, self.min_obstacle_distance, self.nearest_detected_distance,
         nearest_robot, self.decision_information, self.nearest_visible_distance) = distances
        self.near_obstacle = np.empty((W, R), dtype=bool)
        self._row_candidates = np.empty((W, R), dtype=np.int64)
        true_robot = nearest_robot if exact else np.empty((W, R))
        est = np.ascontiguousarray(self.est_position).reshape(W * R, 2)  # [WR, 2]
        pos = np.ascontiguousarray(self.position).reshape(W * R, 2)
        ex, ey = np.ascontiguousarray(est[:, 0]), np.ascontiguousarray(est[:, 1])
        px, py = (ex, ey) if exact else (np.ascontiguousarray(pos[:, 0]),
                                         np.ascontiguousarray(pos[:, 1]))
        if not (np.isfinite(est).all() and np.isfinite(pos).all()):
            w, r = np.argwhere(~(np.isfinite(self.est_position).all(-1)
                                 & np.isfinite(self.position).all(-1)))[0]
            raise ValueError(
                f"World.sense: world {w}, robot {r}: position {self.position[w, r].tolist()} "
                f"(estimated {self.est_position[w, r].tolist()}) is not finite; the spatial "
                "index ([sensing] index = \"grid\") places every robot in a cell (a NaN "
                "reference from a human model or a supervisor?)")
        d = distances.reshape(6, W * R)
        while True:
            K = self._capacity
            lists = (np.empty(W * R, dtype=np.int64), np.empty((W * R, K), dtype=np.int64),
                     np.empty((W * R, K)), np.empty((W * R, K)), np.empty((W * R, K)))
            visible = np.empty((W * R, K), dtype=bool)
            longest = sense_grid(ex, ey, px, py, R, self._obs_x, self._obs_y, self._o_grid,
                                 self._o_start, self._o_items, self._detected.reshape(O, W * R),
                                 self._known_count.reshape(-1), *self._sense_params,
                                 self._search_radius, exact,
                                 d[0], d[1], d[2], self.near_obstacle.reshape(-1),
                                 self._row_candidates.reshape(-1), d[3], true_robot.reshape(-1),
                                 d[5], *lists, visible)
            if longest <= K:
                break
            self._capacity = 2 * longest  # (then again: the latches are idempotent)
        self._neighbours, self._neighbour_visible = lists, visible
        # what the step's kernels read: the lists (the dense geometry: empty)
        self._sensed = Sensed(self._no_geometry, self._detected, self._row_candidates, lists)
        motion = np.empty((3, W, R, 2))  # ρ_md, ρ̇_md, e: [W, R, 2] each
        self.true_tracking_error = self.decision_information if exact else np.empty((W, R))
        m = motion.reshape(3, W * R, 2)
        motion_reference(self._time, self._horizon, self.motion_offset, self.motion_velocity,
                         est, pos, exact, m[0], m[1], m[2], d[4],
                         self.true_tracking_error.reshape(-1))
        self.desired_position, self.desired_velocity, self.tracking_error = motion
        self.nearest_robot_distance = true_robot  # [W, R] (true)
        self._dense_cache = None  # (the PairViews compute from this sensing when read)

    # the dense arrays with the grid: rows on demand, or the whole of them

    def _make_pair_views(self) -> None:
        """The grid's :class:`PairView` objects, made once: each reads the world's state (its
        last :meth:`sense`) when it is read."""
        W, R, O = self.num_worlds, self.num_robots, self.num_obstacles
        shape_o, shape_r = (W, R, O), (W, R, R)
        self.obstacle_distance = PairView(shape_o, float, self._obstacle_rows,
                                          lambda: self._dense_views()[0])
        self.obstacle_visible = PairView(shape_o, bool, self._visible_rows,
                                         lambda: self._dense_views()[1])
        self._grid_views = {
            "robot_distance": PairView(shape_r, float, self._robot_rows,
                                       lambda: self._dense_views()[2]),
            "true_obstacle_distance": PairView(
                shape_o, float, lambda f: self._obstacle_rows(f, true=True),
                lambda: self._dense_views()[3]),
            "true_robot_distance": PairView(shape_r, float,
                                            lambda f: self._robot_rows(f, true=True),
                                            lambda: self._dense_views()[4])}

    def _obstacle_rows(self, flat: np.ndarray, true: bool = False) -> np.ndarray:
        """``[n, O]`` distance of the flat rows ``flat`` (w·R + r) to each obstacle (the dense
        formula: ``dx = p̂_x − o_x``, ``sqrt(dx·dx + dy·dy)``)."""
        p = self.position if true and not self._exact else self.est_position
        p = p.reshape(-1, 2)[flat]  # [n, 2]
        dx = p[:, :1] - self._obs_x
        dy = p[:, 1:] - self._obs_y
        return np.sqrt(dx * dx + dy * dy)

    def _visible_rows(self, flat: np.ndarray) -> np.ndarray:
        """``[n, O]``: detected and within sensor range (estimated distance)."""
        W, R, O = self.num_worlds, self.num_robots, self.num_obstacles
        detected = self._detected.reshape(O, W * R)[:, flat].T
        return detected & (self._obstacle_rows(flat) <= self.scenario.sensing.sensor_range)

    def _robot_rows(self, flat: np.ndarray, true: bool = False) -> np.ndarray:
        """``[n, R]`` distance of the flat rows ``flat`` to each robot of their world, inf to
        themselves (``dx = p̂_i − p̂_j``)."""
        R = self.num_robots
        p = self.position if true and not self._exact else self.est_position  # [W, R, 2]
        w, r = np.divmod(flat, R)
        own = p.reshape(-1, 2)[flat]  # [n, 2]
        dx = own[:, :1] - p[w, :, 0]
        dy = own[:, 1:] - p[w, :, 1]
        d = np.sqrt(dx * dx + dy * dy)
        d[np.arange(flat.size), r] = np.inf
        return d

    def _dense_views(self) -> tuple[np.ndarray, ...]:
        """The dense sensing's ``[W, R, ·]`` arrays at this state (computed once per
        :meth:`sense`, by the dense kernel on a copy of the latches, which the grid pass
        already set): obstacle distance, visible, robot distance, true obstacle distance, true
        robot distance. Also kept: ``geometry [3, C, W, R]`` and ``visible [O, W, R]`` for the
        paper observation (:meth:`dense_geometry`)."""
        if self._dense_cache is None:
            W, R, O = self.num_worlds, self.num_robots, self.num_obstacles
            WR = W * R
            exact = self._exact
            geometry = np.empty((3, O + R, W, R))
            true_d = geometry[2] if exact else np.empty((O, W, R))
            visible = np.empty((O, W, R), dtype=bool)
            scratch = np.empty((5, WR))
            est = np.ascontiguousarray(self.est_position).reshape(WR, 2)
            pos = np.ascontiguousarray(self.position).reshape(WR, 2)
            ex, ey = np.ascontiguousarray(est[:, 0]), np.ascontiguousarray(est[:, 1])
            px, py = (ex, ey) if exact else (np.ascontiguousarray(pos[:, 0]),
                                             np.ascontiguousarray(pos[:, 1]))
            g = geometry.reshape(3, O + R, WR)
            sense_geometry(ex, ey, px, py, self._obs_x, self._obs_y,  # p̂, p [WR]; obstacles [O]
                           self._detected.reshape(O, WR).copy(), *self._sense_params, exact,
                           g[0], g[1], g[2], true_d.reshape(true_d.shape[0], WR),
                           visible.reshape(O, WR), scratch[0], scratch[1], scratch[2],
                           np.empty(WR, dtype=bool), np.empty(WR, dtype=np.int64), scratch[3],
                           scratch[4])
            robot = geometry[2, O:].transpose(1, 2, 0)
            true_robot = robot if exact else np.asarray(
                self._robot_rows(np.arange(WR), true=True)).reshape(W, R, R)
            self._dense_cache = (geometry[2, :O].transpose(1, 2, 0), visible.transpose(1, 2, 0),
                                 robot, true_d[:O].transpose(1, 2, 0), true_robot, geometry,
                                 visible)
        return self._dense_cache

    def dense_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """``(geometry [3, O + R, W, R], visible [O, W, R])``: the dense sensing's buffers
        (cx, cy, cd of every candidate; visible obstacles), with either index (the grid
        computes them on the first call after a :meth:`sense`)."""
        if self.index == "grid":
            views = self._dense_views()
            return views[5], views[6]
        return self._geometry, self._visible

    def neighbours(self) -> tuple[tuple[np.ndarray, ...], np.ndarray] | None:
        """The grid's neighbour lists ``((count [WR], c, x, y, d [WR, K]), visible [WR, K])``
        (see :func:`hmrcs_marl._neighbours.sense_grid`), or ``None`` with the dense index."""
        if self.index == "grid":
            return self._neighbours, self._neighbour_visible
        return None

    @property
    def robot_distance(self) -> np.ndarray | PairView:
        """``[W, R, R]`` estimated distance to each other robot, inf on the diagonal (a view
        of :meth:`sense`'s buffer; a :class:`PairView` with the grid)."""
        if self.index == "grid":
            return self._grid_views["robot_distance"]
        return self._geometry[2, self.num_obstacles:].transpose(1, 2, 0)

    @property
    def true_robot_distance(self) -> np.ndarray | PairView:
        """``[W, R, R]`` true distance to each other robot, inf on the diagonal."""
        if self.index == "grid":
            return self._grid_views["true_robot_distance"]
        t = self._true_robot_distance
        return self.robot_distance if t is None else t

    @property
    def true_obstacle_distance(self) -> np.ndarray | PairView:
        """``[W, R, O]`` true distance to each obstacle (a view of :meth:`sense`'s buffer; a
        :class:`PairView` with the grid)."""
        if self.index == "grid":
            return self._grid_views["true_obstacle_distance"]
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
        fused_velocity(mode, self.mode_first_2d, self.mode_leads_2d, self.desired_velocity,
                       self.tracking_error, self.est_position, self.hold_anchor, ref_pos,
                       ref_vel, *self._task_gains, *self._sensed, *self._avoidance, v)

    # ------------------------------------------------------------------ step
    def step(self, mode: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray) -> None:
        """Advance every world one sampling interval.

        Args:
            mode: ``[W, R]`` index into ``scenario.mode_names`` per robot.
            ref_pos: ``[W, R, 2]`` the operator's reference position (human / memory task).
            ref_vel: ``[W, R, 2]`` the operator's reference velocity.
        """
        sc = self.scenario
        mode = np.ascontiguousarray(mode, dtype=np.int64)  # [W, R]
        normal, uniform = self._noise.next() if self._n_normal else (None, None)
        disturbance = (sc.dynamics.disturbance_std * normal[..., -2:]  # [W, R, 2] or empty
                       if sc.dynamics.disturbance_std > 0 else self._no_disturbance)
        alive = self.alive & ~self.awaiting_reset if self._hard_reset else self.alive  # [W, R]
        # 1. tasks → NSBC → integrate, from the last sensing (hmrcs_marl._kernels.advance, one
        # compiled pass): the hold task's anchor latched on entering a hold mode; each mode's
        # 2-D task velocity (eq 18, 22) under its active obstacle rows (eq 19-20), fused in
        # the null space (eq 7-8: see fused_reference); speed saturation, the first-order speed
        # loop (the on-board PID), p += (v + w) Δt.
        self.fused_velocity = v_d = np.empty(self.est_position.shape)  # [W, R, 2]
        position = np.empty(self.position.shape)  # [W, R, 2]
        advance(mode, self.mode, *self._modes,  # [W, R] now and before; the mode table [M]
                self.desired_velocity, self.tracking_error,  # the motion task's [W, R, 2]
                self.est_position, self.hold_anchor,  # p̂, the hold anchor [W, R, 2]
                np.ascontiguousarray(ref_pos, dtype=float),  # the operator's [W, R, 2]
                np.ascontiguousarray(ref_vel, dtype=float),
                *self._task_gains, *self._sensed, *self._avoidance,
                alive, disturbance, *self._kinematics,
                self.velocity, self.position, v_d, position)  # in: v, p; out: v_d, p'
        self.mode = mode
        self.position = position
        self.step_count += 1
        # 2. positioning: UWB fixes through the Kalman filter, or the truth
        if sc.uwb.enabled:
            z, self.uwb_outlier = measure_uwb(self.position, sc.uwb, uniform[..., 0],
                                              normal[..., :4])
            self.kf.predict()
            self.kf.update(z)
        self._read_estimate()
        # 3. sense: geometry, detections, eq 10's potential, the motion task's reference and
        # error (eq 17, 23), for the next step's tasks
        self.sense()
        # 4. contacts
        collide(self.min_obstacle_distance, self.nearest_robot_distance, self.collision_radius,
                2 * sc.safety.robot_radius,
                sc.episode.terminate_on_collision and not self._hard_reset, self.collided,
                self.alive)
        if self._hard_reset:  # a robot that collided stands still until an operator resets it
            self.awaiting_reset |= self.collided & self.alive
            safe = ((self.min_obstacle_distance >= sc.safety.d_safe)
                    & (self.nearest_robot_distance >= sc.safety.robot_d_safe))
            self.last_safe_position = np.where(safe[..., None], self.position,
                                               self.last_safe_position)

    def restore(self, where: np.ndarray) -> None:
        """The hard reset of the robots ``where [W, R]`` marks (``episode.hard_reset_time``;
        the engine calls it once an operator has spent that time on them): back where each
        last stood safe (outside d_safe of every obstacle and robot_d_safe of every other
        robot; true distances), standing still, no longer collided nor waiting; the
        positioning filter restarts there (UWB); then :meth:`sense` again."""
        where = np.asarray(where, dtype=bool)
        self.position = self.position.copy()
        self.position[where] = self.last_safe_position[where]
        self.velocity[where] = 0.0
        self.collided[where] = False
        self.awaiting_reset[where] = False
        if self.scenario.uwb.enabled:
            if isinstance(self.kf, FilterpyBank):
                for w, r in zip(*np.nonzero(where)):
                    self.kf.filters[w][r] = self.filter_factory(int(w), int(r),
                                                                self.position[w, r].copy())
            else:  # the CV state [x, vx, y, vy] at the robot's place, standing, as at reset
                fresh = BatchedKalmanFilter(self.dt, self.scenario.uwb, self.position,
                                            self.scenario.uwb.noise_std)
                self.kf.x[where], self.kf.P[where] = fresh.x[where], fresh.P[where]
        self._read_estimate()
        self.sense()

    def _read_estimate(self) -> None:
        """p̂ and its velocity: the positioning filter's (UWB), else the truth (copies)."""
        if self.scenario.uwb.enabled:
            self.est_position = self.kf.position
            self.est_velocity = self.kf.velocity
        else:
            self.est_position = self.position.copy()
            self.est_velocity = self.velocity.copy()

    # ------------------------------------------------------------------ reward
    def reward(self) -> np.ndarray:
        """Eq 24-26 per robot ``[W, R]``: ``−15 tanh(eᵀe Δt − k_r) − 12·[inside d_safe]``."""
        out = np.empty(self.alive.shape)  # [W, R], one compiled pass (hmrcs_marl._kernels)
        tracking_safety_reward(self.true_tracking_error.reshape(-1),
                               self.min_obstacle_distance.reshape(-1), self.dt,
                               *self._reward_params, out.reshape(-1))
        return out

