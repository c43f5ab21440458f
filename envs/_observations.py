"""One robot's observation: its layout (blocks in order), its finite bounds, and the compiled
pass that writes it for all robots of all worlds.

Two layouts (the scenario's ``observation.layout``; the table of both: :mod:`hmrcs_marl.envs.
hmrcs_v0`): ``paper`` — the distance to every obstacle and every other robot, so its size grows
with the scene (:func:`write_observations`) — and ``nearest`` — the robot's own blocks, its
frame and the k nearest visible obstacles and other robots in that frame with presence masks, a
fixed size (:func:`observe_nearest`: a k-slot insertion per candidate, no sort of the scene).

The bounds (:func:`observation_bounds`) are each block's range in the scenario's episodes,
within a small factor, so that a normalising wrapper that maps the bounds to [0, 1]
(SuperSuit's ``normalize_obs_v0``) sees every block vary (``tests/envs/test_observation_bounds.py``:
over an FSA episode each column of the blocks below spans more than 5 % of its range, the
position more than 25 %, in every shipped scenario and both layouts). Three blocks are
saturated (clipped) at their bounds:

* ``position`` — the workspace: the box around the starts, the targets, the obstacles and the
  motion tasks' paths over the horizon, widened on every side by the scene margin
  (:func:`scene_margin`): the sensor range plus the largest of ``d_safe``, the activation
  radius and the human's clearance, 5.2 m in the shipped scenarios. A robot leaves the box
  only pushed by an obstacle's avoidance or driven round one; a position farther out reads as
  the workspace's edge;
* ``potential`` — 0 to :func:`potential_ceiling`: one obstacle's potential (eq 10) at the
  collision distance (robot + obstacle radius), ``½ λ (1/d_c − 1/d_o)²`` (1.19 in paper_sim,
  2.89 in paper_experiment); a robot short of a collision is above it only when several
  obstacles are that close at once, and reads it then (``min(V, ceiling)``);
* ``tracking_error`` — ``ρ_md − p̂``, each component within ± twice the decision threshold ξ
  (8 m in the shipped scenarios: the human takes over at ξ), or the motion paths minus the
  workspace where that is narrower;

and the others cannot leave theirs:

* ``obstacle_distance``, ``robot_distance`` — 0 to the sensor range (farther reads as it);
* ``time`` 0 to 1; ``mode`` 0 or 1;
* the ``nearest`` layout's (``[observation] layout = "nearest"``, :data:`NEAREST_BLOCKS`):
  ``frame`` −1 to 1; each slot of ``nearest_obstacles`` / ``nearest_robots`` ``(x, y,
  distance, present)`` within ``(±sensor range, ±sensor range, 0 … sensor range, 0 … 1)``
  (x, y are clipped to ± the sensor range against rounding in the rotation).

The paper's runs (the FSA, the shipped RLTS and PPO supervisors, random orders; the scripted
and the DDM human) stay inside the saturated blocks' bounds: the clip changes nothing there
(the same observations, bit for bit, as the earlier, wider bounds). paper_sim's episodes
(seed 0, 4 worlds, FSA and random orders, scripted and DDM human) reach positions 1 … 31 m
(bound −4.2 … 36.2), potentials up to 0.24 (bound 1.19) and tracking errors −0.8 … 4.1 m
(bound ±8); fleet_100's (one world, scripted human) positions −1.3 … 170 m (−7.7 … 177.1),
potentials up to 0.24, tracking errors −1.7 … 4.6 m. Outliers of the UWB fixes that the
filter's gate lets through can drag the *estimate* p̂ out of the workspace:
:func:`write_observations` clips it, so every observation lies in the observation space.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from hmrcs_marl.config import Scenario

__all__ = ["observation_layout", "observation_bounds", "observation_offsets",
           "write_observations", "observe", "observe_nearest", "OBSERVATION_BLOCKS",
           "NEAREST_BLOCKS", "DISTANCE_FLOOR", "scene_margin", "potential_ceiling",
           "tracking_error_bounds", "workspace"]

#: The observation blocks, in order (:func:`observation_layout` gives their sizes).
OBSERVATION_BLOCKS = ("position", "potential", "obstacle_distance", "tracking_error", "time",
                      "mode", "robot_distance")

#: The blocks of the fixed-size ``nearest`` layout, in order: the robot's own blocks of the paper
#: layout, its frame, then k slots of (x, y, distance, present) per kind of neighbour.
NEAREST_BLOCKS = ("position", "potential", "tracking_error", "time", "mode", "frame",
                  "nearest_obstacles", "nearest_robots")

#: The smallest distance eq 10 uses (m): :func:`hmrcs_marl.world.potential_field`'s floor.
DISTANCE_FLOOR = 1e-3

_jit = numba.njit(cache=True, nogil=True)


def observation_layout(scenario: Scenario) -> list[tuple[str, int, str]]:
    """``(name, size, description)`` of each observation block, in order (the order the
    writers write, from :func:`observation_offsets`), for the scenario's
    ``observation.layout``: :data:`OBSERVATION_BLOCKS` (``paper``) or :data:`NEAREST_BLOCKS`
    (``nearest``)."""
    O, R, M = len(scenario.obstacles), len(scenario.robots), len(scenario.mode_names)
    modes = ("one-hot of the mode at the last step (" + ", ".join(scenario.mode_names) + ")")
    own = {
        "position": (2, "estimated position P_i (m), eq 9"),
        "potential": (1, "potential field value V_i, eq 10"),
        "tracking_error": (2, "e_i = ρ_md − p̂ (m), eq 23"),
        "time": (1, "t / horizon"),
        "mode": (M, modes),
    }
    if scenario.observation.layout == "nearest":
        ko, kr = scenario.observation.nearest_obstacles, scenario.observation.nearest_robots
        entry = ("(x, y, distance, present) each, in the robot's frame (m), nearest first; "
                 "absent slots all 0")
        blocks = {
            **own,
            "frame": (2, "the robot frame's x axis in world coordinates (cos θ, sin θ): the "
                      "desired motion direction"),
            "nearest_obstacles": (4 * ko, f"the {ko} nearest visible obstacles, {entry}"),
            "nearest_robots": (4 * kr, f"the {kr} nearest other robots within sensor range, "
                               f"{entry}"),
        }
        return [(name, *blocks[name]) for name in NEAREST_BLOCKS]
    blocks = {
        **own,
        "obstacle_distance": (O, "distance to each obstacle D_i,o (m); undetected or beyond "
                              "sensor range → sensor range, eq 9"),
        "robot_distance": (R - 1, "distance to each other robot (m), clipped at sensor range"),
    }
    return [(name, *blocks[name]) for name in OBSERVATION_BLOCKS]


def observation_offsets(layout: list[tuple[str, int, str]]) -> np.ndarray:
    """int64: the first column of each block of :data:`OBSERVATION_BLOCKS` (``[8]``) or
    :data:`NEAREST_BLOCKS` (``[9]``), then the observation's size (the kernels read every
    offset from here)."""
    names = tuple(name for name, _, _ in layout)
    if names not in (OBSERVATION_BLOCKS, NEAREST_BLOCKS):
        raise ValueError(f"observation layout: expected blocks {OBSERVATION_BLOCKS} or "
                         f"{NEAREST_BLOCKS}, got {names}")
    ends = np.cumsum([size for _, size, _ in layout])
    return np.array([0, *ends], dtype=np.int64)


def scene_margin(scenario: Scenario) -> float:
    """The margin (m) of the workspace around the scene's box: the sensor range plus the
    largest avoidance radius (:attr:`~hmrcs_marl.config.Safety.d_safe`, the activation radius,
    the human's clearance): 5.2 m in the shipped scenarios (see the module docstring)."""
    sc = scenario
    return sc.sensing.sensor_range + max(sc.safety.d_safe, sc.safety.activation_radius,
                                         sc.human.clearance)


def workspace(scenario: Scenario) -> tuple[np.ndarray, ...]:
    """``(lo, hi)`` ``[2]`` of the positions observed (the workspace), and ``(path_lo,
    path_hi)`` ``[2]`` of the motion tasks' paths ρ_md(t) (see the module docstring)."""
    sc = scenario
    horizon = sc.scenario.horizon
    offset = np.array([r.motion_offset for r in sc.robots], dtype=float)  # [R, 2]
    velocity = np.array([r.motion_velocity for r in sc.robots], dtype=float)
    path = np.concatenate([offset, offset + velocity * horizon])  # ρ_md(0), ρ_md(horizon)
    points = np.concatenate([path, [r.start for r in sc.robots], [r.target for r in sc.robots],
                             np.reshape([o.position for o in sc.obstacles], (-1, 2))])
    margin = scene_margin(sc)
    return (points.min(0) - margin, points.max(0) + margin, path.min(0), path.max(0))


def potential_ceiling(scenario: Scenario) -> float:
    """The potential's bound (eq 10 units): one obstacle's potential at the collision distance
    ``d_c`` = robot + obstacle radius, ``½ λ (1/d_c − 1/d_o)²`` (1.19 in paper_sim); with
    ``d_c ≥ d_o`` (no potential short of a collision) one obstacle's at the 1 mm floor."""
    sc = scenario
    p = sc.potential
    d_c = max(sc.safety.robot_radius + sc.safety.obstacle_radius, DISTANCE_FLOOR)
    if d_c >= p.influence_radius:
        d_c = DISTANCE_FLOOR
    return 0.5 * p.gain * (1.0 / d_c - 1.0 / p.influence_radius) ** 2


def tracking_error_bounds(scenario: Scenario, lo: np.ndarray, hi: np.ndarray,
                          path_lo: np.ndarray, path_hi: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(low, high)`` ``[2]`` of the tracking error e = ρ_md − p̂: ± twice the decision
    threshold ξ (8 m in the shipped scenarios), or the motion paths minus the workspace
    ``(lo, hi)`` where that is narrower (see the module docstring)."""
    cap = 2.0 * scenario.decision.threshold
    return np.maximum(path_lo - hi, -cap), np.minimum(path_hi - lo, cap)


def observation_bounds(scenario: Scenario,
                       max_cycles: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` ``[D]`` float32 bounds of the observation (see the module docstring)."""
    sc = scenario
    lo, hi, path_lo, path_hi = workspace(sc)
    sensor = sc.sensing.sensor_range
    block = {
        "position": (lo, hi),
        "potential": (0.0, potential_ceiling(sc)),
        "obstacle_distance": (0.0, sensor),
        "tracking_error": tracking_error_bounds(sc, lo, hi, path_lo, path_hi),
        "time": (0.0, 1.0),
        "mode": (0.0, 1.0),
        "robot_distance": (0.0, sensor),
        "frame": (-1.0, 1.0),
    }
    for name, k in (("nearest_obstacles", sc.observation.nearest_obstacles),
                    ("nearest_robots", sc.observation.nearest_robots)):
        block[name] = (np.tile([-sensor, -sensor, 0.0, 0.0], k),
                       np.tile([sensor, sensor, sensor, 1.0], k))
    return block_bounds(observation_layout(sc), block, f"scenario {sc.name!r}: the observation")


def block_bounds(layout: list[tuple[str, int, str]], block: dict[str, tuple[Any, Any]],
                 what: str) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` float32 of a vector laid out as ``layout`` (``(name, size, …)`` blocks in
    order), each block's ``(low, high)`` from ``block`` (scalars or arrays of its size).

    Raises:
        ValueError: a bound overflows float32 (``what`` names the vector).
    """
    lows, highs = [], []
    for name, size, _ in layout:
        low, high = block[name]
        lows.append(np.broadcast_to(low, size))
        highs.append(np.broadcast_to(high, size))
    low32, high32 = (np.concatenate(b).astype(np.float32) for b in (lows, highs))
    if not (np.isfinite(low32).all() and np.isfinite(high32).all()):
        raise ValueError(f"{what} bounds overflow float32 (low {low32}, high {high32})")
    return low32, high32


@_jit
def _clip(x, low, high):  # pragma: no cover - compiled
    return min(max(x, low), high)


@_jit
def _own_columns(position, potential, tracking_error, time_fraction, prev_mode, p0, u0, e0, t0,
                 m0, M, low, high, R, rows):  # pragma: no cover - compiled
    """The robot's own columns of ``rows [WR, D]`` (both layouts): p̂, V, e (clipped to
    ``low, high``), the time fraction of its world and the one-hot mode (``M`` columns)."""
    # the clip bounds, read once (numba reloads them every row otherwise: obs may alias them)
    px_lo, px_hi, py_lo, py_hi = low[p0], high[p0], low[p0 + 1], high[p0 + 1]
    u_lo, u_hi = low[u0], high[u0]
    ex_lo, ex_hi, ey_lo, ey_hi = low[e0], high[e0], low[e0 + 1], high[e0 + 1]
    W = rows.shape[0] // R
    for w in range(W):
        for r in range(R):
            i = w * R + r
            rows[i, p0] = _clip(position[i, 0], px_lo, px_hi)
            rows[i, p0 + 1] = _clip(position[i, 1], py_lo, py_hi)
            rows[i, u0] = _clip(potential[i], u_lo, u_hi)
            rows[i, e0] = _clip(tracking_error[i, 0], ex_lo, ex_hi)
            rows[i, e0 + 1] = _clip(tracking_error[i, 1], ey_lo, ey_hi)
            rows[i, t0] = time_fraction[w]
            for m in range(M):
                rows[i, m0 + m] = 0.0
            if prev_mode[i] >= 0:
                rows[i, m0 + prev_mode[i]] = 1.0


@_jit
def write_observations(position, potential, obstacle_distance, visible, robot_distance,
                       tracking_error, time_fraction, prev_mode, sensor_range, offsets, low,
                       high, obs):  # pragma: no cover - compiled (tested against numpy)
    """The observation rows ``obs [W, R, D]`` (float32), in one pass, each block at its
    column ``offsets [8]`` (:func:`observation_offsets`): p̂ ``position [WR, 2]``,
    ``potential [WR]``, the ``obstacle_distance [O, WR]`` (sensor range where not
    ``visible [O, WR]``), ``tracking_error [WR, 2]``, ``time_fraction [W]``, the one-hot
    of ``prev_mode [WR]`` (none where < 0), the other robots' ``robot_distance [R, WR]``
    clipped at the sensor range. Position, potential and tracking error are clipped to
    ``low, high [D]`` (float64 copies of the float32 bounds). Reference (numpy, ``obs[..., b]``
    for block b)::

        position = clip(p̂, low, high);  potential = clip(V, low, high)
        obstacle_distance = where(visible, D, sensor_range)
        tracking_error = clip(e, low, high);  time = t / horizon (≤ 1)
        mode = eye(M)[prev_mode];  robot_distance = minimum(D_robots, sensor_range)
    """
    W, R, D = obs.shape
    O = visible.shape[0]
    o0, m0, r0 = offsets[2], offsets[5], offsets[6]
    rng32 = np.float32(sensor_range)
    rows = obs.reshape(W * R, D)  # (2-D indexing: measured 2x faster than obs[w, r, k])
    _own_columns(position, potential, tracking_error, time_fraction, prev_mode, offsets[0],
                 offsets[1], offsets[3], offsets[4], m0, r0 - m0, low, high, R, rows)
    for o in range(O):  # the obstacle columns, one contiguous [W·R] row of cd at a time
        for i in range(W * R):
            rows[i, o0 + o] = obstacle_distance[o, i] if visible[o, i] else rng32
    for j in range(R):  # the other robots' columns (nested: no integer modulo per robot)
        for w in range(W):
            for r in range(R):
                if j != r:
                    i = w * R + r
                    rows[i, r0 + (j if j < r else j - 1)] = min(robot_distance[j, i],
                                                                sensor_range)


@_jit
def observe(est_position, potential, candidate_distance, visible, tracking_error, time, horizon,
            prev_mode, sensor_range, offsets, low, high,
            obs):  # pragma: no cover - compiled (write_observations is tested against numpy)
    """:func:`write_observations` from the world's own arrays, in one call: p̂
    ``est_position``, ``tracking_error [W, R, 2]``, ``potential``, ``prev_mode [W, R]``, the
    ``candidate_distance [O + R, W, R]`` buffer of :meth:`hmrcs_marl.world.World.sense`
    (obstacles, then robots), ``visible [O, W, R]`` and the time fraction ``min(time [W] /
    horizon, 1)``."""
    W, R = prev_mode.shape
    WR, O = W * R, visible.shape[0]
    cd = candidate_distance.reshape(candidate_distance.shape[0], WR)
    time_fraction = _time_fraction(time, horizon)
    write_observations(np.ascontiguousarray(est_position).reshape(WR, 2),
                       potential.reshape(WR), cd[:O], visible.reshape(O, WR), cd[O:],
                       tracking_error.reshape(WR, 2), time_fraction, prev_mode.reshape(WR),
                       sensor_range, offsets, low, high, obs)


@_jit
def _time_fraction(time, horizon):  # pragma: no cover - compiled
    """``[W]``: ``min(time / horizon, 1)``."""
    out = np.empty(time.shape[0])
    for w in range(time.shape[0]):
        f = time[w] / horizon
        out[w] = f if f <= 1.0 else 1.0  # (numpy's minimum: f is never NaN)
    return out


@_jit
def _nearest_slots(cx, cy, cd, mask, has_mask, first, count, k, sensor_range, cos, sin, col,
                   rows):  # pragma: no cover - compiled (tested against numpy's argsort)
    """The ``k`` slots (x, y, distance, present) from column ``col`` of ``rows [WR, D]``:
    of the candidates ``first … first + count − 1`` of the ``[C, WR]`` geometry (``cx, cy``
    = p̂ − p_c, ``cd`` = ‖p̂ − p_c‖), those within ``sensor_range`` (and ``mask [count, WR]``
    where ``has_mask``), nearest first (ties: the lower index first), their offset p_c − p̂
    rotated into the robot's frame (x axis ``(cos, sin) [WR]``) and clipped to ±sensor range
    (rounding); the slots past the last present one all 0. A k-slot insertion per candidate
    (``O(count · k)``), candidate-major so each pass reads a contiguous ``[WR]`` row."""
    WR = rows.shape[0]
    if k == 0:
        return
    best_d = np.empty((WR, k))
    best_c = np.empty((WR, k), dtype=np.int64)
    n = np.zeros(WR, dtype=np.int64)
    for c in range(first, first + count):
        for i in range(WR):
            d = cd[c, i]
            if not d <= sensor_range or (has_mask and not mask[c - first, i]):
                continue
            m = n[i]
            if m == k and not d < best_d[i, k - 1]:
                continue
            j = m if m < k else k - 1
            while j > 0 and best_d[i, j - 1] > d:
                best_d[i, j], best_c[i, j] = best_d[i, j - 1], best_c[i, j - 1]
                j -= 1
            best_d[i, j], best_c[i, j] = d, c
            if m < k:
                n[i] = m + 1
    for i in range(WR):
        for j in range(k):
            s = col + 4 * j
            if j < n[i]:
                c = best_c[i, j]
                rx, ry = -cx[c, i], -cy[c, i]  # p_c − p̂
                rows[i, s] = _clip(cos[i] * rx + sin[i] * ry, -sensor_range, sensor_range)
                rows[i, s + 1] = _clip(cos[i] * ry - sin[i] * rx, -sensor_range, sensor_range)
                rows[i, s + 2] = best_d[i, j]
                rows[i, s + 3] = 1.0
            else:
                rows[i, s] = rows[i, s + 1] = rows[i, s + 2] = rows[i, s + 3] = 0.0


@_jit
def _nearest_slots_list(nb_count, nb_c, nb_x, nb_y, nb_d, nb_visible, obstacles, O, k,
                        sensor_range, cos, sin, col,
                        rows):  # pragma: no cover - compiled (tested against _nearest_slots)
    """:func:`_nearest_slots` from the spatial index's neighbour lists
    (:func:`hmrcs_marl._neighbours.sense_grid`: every candidate within sensor range, by
    index) instead of the dense geometry: the obstacles (``obstacles``, candidates below
    ``O``, visible ones) or the other robots; the same slots, bit for bit."""
    WR = rows.shape[0]
    if k == 0:
        return
    best_d = np.empty(k)
    best_x = np.empty(k)
    best_y = np.empty(k)
    for i in range(WR):
        n = 0
        for a in range(nb_count[i]):
            c, d = nb_c[i, a], nb_d[i, a]
            if (c < O) != obstacles or not d <= sensor_range or (obstacles
                                                                 and not nb_visible[i, a]):
                continue
            if n == k and not d < best_d[k - 1]:
                continue
            j = n if n < k else k - 1
            while j > 0 and best_d[j - 1] > d:
                best_d[j], best_x[j], best_y[j] = best_d[j - 1], best_x[j - 1], best_y[j - 1]
                j -= 1
            best_d[j], best_x[j], best_y[j] = d, nb_x[i, a], nb_y[i, a]
            if n < k:
                n += 1
        for j in range(k):
            s = col + 4 * j
            if j < n:
                rx, ry = -best_x[j], -best_y[j]  # p_c − p̂
                rows[i, s] = _clip(cos[i] * rx + sin[i] * ry, -sensor_range, sensor_range)
                rows[i, s + 1] = _clip(cos[i] * ry - sin[i] * rx, -sensor_range, sensor_range)
                rows[i, s + 2] = best_d[j]
                rows[i, s + 3] = 1.0
            else:
                rows[i, s] = rows[i, s + 1] = rows[i, s + 2] = rows[i, s + 3] = 0.0


@_jit
def observe_nearest(est_position, potential, geometry, visible, neighbours, nb_visible,
                    tracking_error, desired_position, desired_velocity, time, horizon,
                    prev_mode, sensor_range, offsets, low, high,
                    obs):  # pragma: no cover - compiled (tested against numpy)
    """The ``nearest`` layout's rows ``obs [W, R, D]`` (float32) from the world's arrays, at the
    columns ``offsets [9]`` (:data:`NEAREST_BLOCKS`): the own columns as :func:`observe`
    writes them, the frame (x along ρ̇_md, or towards ρ_md when the motion task stands still,
    the world's x axis when both are zero) and the k nearest visible obstacles and other
    robots within sensor range of :func:`_nearest_slots`, from ``geometry [3, O + R, W, R]``
    (:meth:`hmrcs_marl.world.World.sense`'s cx, cy, cd) and ``visible [O, W, R]``; or, with
    the spatial index (``neighbours``' count not empty), from its neighbour lists and
    ``nb_visible`` (:func:`_nearest_slots_list`; ``geometry`` and ``visible`` not read).
    Reference (numpy, per robot)::

        u = unit(ρ̇_md if |ρ̇_md| > 1e-9 else ρ_md − p̂) or (1, 0);  R_θ = [[ux, uy], [−uy, ux]]
        order = argsort(D, stable) over the present candidates, first k
        slot j = (R_θ (p_c − p̂), ‖p̂ − p_c‖, 1) for c = order[j], else (0, 0, 0, 0)
    """
    W, R, D = obs.shape
    WR, O = W * R, visible.shape[0]
    C = geometry.shape[1]
    rows = obs.reshape(WR, D)
    _own_columns(np.ascontiguousarray(est_position).reshape(WR, 2), potential.reshape(WR),
                 tracking_error.reshape(WR, 2), _time_fraction(time, horizon),
                 prev_mode.reshape(WR), offsets[0], offsets[1], offsets[2], offsets[3],
                 offsets[4], offsets[5] - offsets[4], low, high, R, rows)
    est = np.ascontiguousarray(est_position).reshape(WR, 2)
    ref = np.ascontiguousarray(desired_position).reshape(WR, 2)
    vel = np.ascontiguousarray(desired_velocity).reshape(WR, 2)
    cos, sin = np.empty(WR), np.empty(WR)
    f0 = offsets[5]
    for i in range(WR):
        ux, uy = vel[i, 0], vel[i, 1]
        if not ux * ux + uy * uy > 1e-18:  # the motion task stands still: towards ρ_md
            ux, uy = ref[i, 0] - est[i, 0], ref[i, 1] - est[i, 1]
        norm = np.sqrt(ux * ux + uy * uy)
        if norm > 1e-12:
            cos[i], sin[i] = _clip(ux / norm, -1.0, 1.0), _clip(uy / norm, -1.0, 1.0)
        else:  # no direction at all: the world's axes
            cos[i], sin[i] = 1.0, 0.0
        rows[i, f0], rows[i, f0 + 1] = cos[i], sin[i]
    ko, kr = (offsets[7] - offsets[6]) // 4, (offsets[8] - offsets[7]) // 4
    nb_count, nb_c, nb_x, nb_y, nb_d = neighbours
    if nb_count.size:  # the spatial index's lists (O: the obstacles' count)
        for obstacles, k, col in ((True, ko, offsets[6]), (False, kr, offsets[7])):
            _nearest_slots_list(nb_count, nb_c, nb_x, nb_y, nb_d, nb_visible, obstacles, O, k,
                                sensor_range, cos, sin, col, rows)
        return
    g = geometry.reshape(3, C, WR)
    vis = visible.reshape(O, WR)
    _nearest_slots(g[0], g[1], g[2], vis, True, 0, O, ko, sensor_range, cos, sin, offsets[6],
                   rows)
    _nearest_slots(g[0], g[1], g[2], vis, False, O, C - O, kr, sensor_range, cos, sin,
                   offsets[7], rows)
