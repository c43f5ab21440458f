"""Compiled (numba) kernels of the per-step work of :class:`~hmrcs_marl.world.World` and
the env's episode counters: what the step actually runs.

A step of many worlds was ~150 numpy calls over short axes (3 robots, 8 obstacles, 2
components); each kernel here replaces a run of them with one pass. Each kernel's readable
numpy formula (its reference, with the paper's equation) is in :mod:`hmrcs_marl.reference`,
under the same name (:func:`motion_reference`: :func:`hmrcs_marl.reference.motion_task`;
:func:`sense_geometry`: :func:`hmrcs_marl.reference.sensing`). Kernel → what it computes:

* :func:`motion_reference` — ρ_md, ρ̇_md and e = ρ_md − p̂ (eq 17, 23).
* :func:`sense_geometry` — distances, detection, eq 10's potential
  (:func:`hmrcs_marl.world.potential_field`).
* :func:`obstacle_rows` — the active obstacle rows, nearest first (eq 19-20);
  :func:`obstacle_rows_list` the same from the spatial index's neighbour lists.
* :func:`fuse_rows_then_2d` — the NSBC fusion (eq 7-8); reference
  :func:`hmrcs_marl.nsbc.fuse_planar` (the general stack: :func:`hmrcs_marl.nsbc.fuse`).
* :func:`task_velocity_2d` — the 2-D tasks' own velocities (eq 18, 22).
* :func:`integrate`, :func:`latch_hold_anchor` — the kinematics and the hold task's anchor.
* :func:`tracking_safety_reward` — eq 24-26.
* :func:`update_counters` — the episode counters of :mod:`hmrcs_marl.metrics`.
* :func:`distress`, :func:`apply_command`, :func:`after_step` — the engine's question to the
  operator, its reading of the answer (take-overs, modes, decision wait, counters) and the
  bookkeeping after the world stepped.
* :func:`collide` — contacts and termination.

The step calls them through a few *composed passes* — :func:`advance` (hold anchor, fused
velocity, kinematics), :func:`sense_world` (geometry, detection, potential, motion
reference), :func:`fused_velocity` — which take the ``[W, R, ...]`` arrays as they are: one
compiled call per phase of the step, because at one world (``hmrcs_v0``) a Python-level
call or reshape costs as much as the arithmetic it feeds (``hmrcs bench env``; every
trajectory is pinned bit for bit by ``tests/test_step_bit_for_bit.py``).

Each computes exactly what its numpy formula computes, in the same order of operations, so
results are the same bit for bit (no fast-math: no reassociation, no fused multiply-add);
``tests/core/test_kernels.py`` checks each against that formula (:mod:`hmrcs_marl.reference`).
The kernels that belong to their owners live there: the observation rows in
:mod:`hmrcs_marl.envs._observations` (with the observation layout), the decision-waiting
clock in :mod:`hmrcs_marl.metrics`, the humans' rules in
:mod:`hmrcs_marl.human_models.scripted` (detour, reaction delay),
:mod:`~hmrcs_marl.human_models.composed` (hand-over) and
:mod:`~hmrcs_marl.human_models.ddm` (the DDM step around numpy's ``exp``).

Loops run over worlds and robots *inside* compiled code; nothing here is called per robot
from Python. Per-robot arrays are passed with the world and robot axes merged (``WR = W·R``,
row ``w·R + r``; see :func:`rows`): numba indexes 2-D arrays measurably faster than 3-D ones.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from hmrcs_marl.metrics import distress_clock
from hmrcs_marl.nsbc import DAMPING, EPS, RANK_TOL

__all__ = ["ModeTable", "TaskGains", "Avoidance", "Sensed", "Kinematics",
           "rows", "motion_reference", "sense_geometry", "obstacle_rows", "obstacle_rows_list",
           "fuse_rows_then_2d",
           "task_velocity_2d", "integrate", "update_counters",
           "latch_hold_anchor",
           "tracking_safety_reward", "fused_velocity", "advance", "sense_world", "collide",
           "distress",
           "apply_command", "after_step"]

_jit = numba.njit(cache=True, nogil=True)


# ----------------------------------------------------------------- the step's argument groups
# The composed passes (advance, fused_velocity) take their arguments in these groups, in this
# order; the world keeps one of each and unpacks it into the call (``*table``). A NamedTuple
# passed whole would read better inside the kernel, but numba types it in Python on every
# call: measured ~5 µs per NamedTuple argument (a plain tuple ~0.3 µs, positional arrays
# ~0.1 µs each), against a step of ~150 µs at one world (``hmrcs bench env``).


class ModeTable(NamedTuple):
    """Per mode ``[M]`` (:meth:`hmrcs_marl.world.World._build_mode_table`)."""

    hold: np.ndarray  # it holds (the hold task's anchor latches on entering it)
    first_2d: np.ndarray  # its first 2-D task's slot (hmrcs_marl.world.BANK_TASKS; 0: none)
    leads_2d: np.ndarray  # its stack starts with that task (no obstacle rows above it)


class TaskGains(NamedTuple):
    """The 2-D tasks' gains (:func:`task_velocity_2d`)."""

    motion: float  # Λ_m (eq 18)
    hold: float  # Λ_hold
    human: float  # Λ_h (eq 22)
    memory: float  # the knowledge base's task (KT)


class Sensed(NamedTuple):
    """What the avoidance rows read from the last sensing pass (:func:`sense_world` or
    :func:`hmrcs_marl._neighbours.sense_grid`)."""

    geometry: np.ndarray  # [3, C, W, R] p̂ − p_c (x, y), ‖p̂ − p_c‖ (dense; empty with the grid)
    detected: np.ndarray  # [O, W, R] the latched detections
    candidates: np.ndarray  # [W, R] the obstacle-row candidates
    neighbours: tuple  # the grid's lists (count [WR], c, x, y, d [WR, K]); empty when dense


class Avoidance(NamedTuple):
    """The obstacle task's parameters (eq 19-20, :func:`obstacle_rows`)."""

    activation_radius: float  # a detected obstacle within it gives a row
    robot_activation_radius: float  # another robot within it gives a row
    candidate_d_safe: np.ndarray  # [O + R] d_safe of each candidate (obstacles, then robots)
    obstacle_gain: float  # Λ_o
    max_rows: int  # k: the nearest rows kept


class SensingParams(NamedTuple):
    """What one sensing pass needs of the scenario (:func:`sense_world`, :func:`sense_geometry`,
    :func:`hmrcs_marl._neighbours.sense_grid`)."""

    sensor_range: float  # obstacles are seen (and latched as detected) within it (m)
    gain: float  # λ of eq 10
    influence_radius: float  # d_o of eq 10 (m)
    activation_radius: float  # a detected obstacle within it gives an avoidance row (m)
    robot_activation_radius: float  # another robot within it gives a row (m)


class RewardParams(NamedTuple):
    """Eq 24-26's constants (:func:`tracking_safety_reward`)."""

    tracking_scale: float  # the 15 of eq 25
    k_r: float  # k_r of eq 25 (Table 1)
    d_safe: float  # inside it the safety penalty applies (m)
    safety_penalty: float  # the 12 of eq 26


class Kinematics(NamedTuple):
    """The robots' kinematics (:func:`integrate`)."""

    max_speed: float  # speed saturation (m/s)
    alpha: float  # the first-order speed loop's 1 − exp(−Δt / lag)
    dt: float  # Δt (s)


def rows(a: np.ndarray) -> np.ndarray:
    """``a [W, R, ...]`` with its world and robot axes merged, ``[W·R, ...]``: a view (the
    kernels write through it), or a ``ValueError`` if ``a``'s layout allows none."""
    if a.flags.c_contiguous:  # (the usual case, and the cheap check)
        return a.reshape(-1, *a.shape[2:])
    v = a.view()
    try:
        v.shape = (-1, *a.shape[2:])
    except AttributeError:  # numpy's way of saying it would need a copy
        raise ValueError(f"rows: an array of shape {a.shape} and strides {a.strides} has no "
                         "view with its first two axes merged") from None
    return v


@_jit
def motion_reference(time, horizon, motion_offset, motion_velocity, est_position, position,
                     exact, desired_position, desired_velocity, tracking_error,
                     decision_information,
                     true_tracking_error):  # pragma: no cover - compiled (tested against numpy)
    """The motion task's reference and error, in place: ``ρ_md = offset + velocity · min(t,
    horizon)`` and ``ρ̇_md`` (0 from the horizon on) ``[WR, 2]``, ``e = ρ_md − p̂`` (eq 23),
    the decision information ``‖e‖`` and the true tracking error ``‖ρ_md − p‖`` ``[WR]``
    (not written when ``exact``, where it is the decision information). ``time [W]``."""
    W = time.size
    R = motion_offset.shape[0]
    for w in range(W):
        t = min(time[w], horizon)
        moving = 1.0 if time[w] < horizon else 0.0
        for r in range(R):
            i = w * R + r
            ex = motion_offset[r, 0] + motion_velocity[r, 0] * t
            ey = motion_offset[r, 1] + motion_velocity[r, 1] * t
            desired_position[i, 0], desired_position[i, 1] = ex, ey
            desired_velocity[i, 0] = motion_velocity[r, 0] * moving
            desired_velocity[i, 1] = motion_velocity[r, 1] * moving
            e0, e1 = ex - est_position[i, 0], ey - est_position[i, 1]
            tracking_error[i, 0], tracking_error[i, 1] = e0, e1
            decision_information[i] = np.sqrt(e0 * e0 + e1 * e1)
            if not exact:
                f0, f1 = ex - position[i, 0], ey - position[i, 1]
                true_tracking_error[i] = np.sqrt(f0 * f0 + f1 * f1)


@_jit
def sense_geometry(ex, ey, px, py, obs_x, obs_y, detected, sensor_range, gain,
                   influence_radius, activation_radius, robot_activation_radius, exact, cx, cy,
                   cd, true_d, visible, potential, min_distance, nearest_detected,
                   near_obstacle, candidates, nearest_robot,
                   nearest_visible):  # pragma: no cover - compiled (tested against numpy)
    """The obstacle geometry of one sensing pass, in place, over the flattened world-robot
    axis (``WR = W·R``; every inner loop runs over it, contiguous, so it vectorizes).

    Inputs p̂ ``ex, ey`` and p ``px, py`` ``[WR]``, the obstacles ``obs_x, obs_y [O]``, and
    ``detected [O, WR]`` (latched here: ``|= true distance ≤ sensor range``). Writes
    ``cx, cy, cd [O + R, WR]`` (p̂ − p_c and its norm for every obstacle candidate c: the
    obstacles, then the robots; 0, 0, ``inf`` for a robot and itself), ``true_d [O, WR]``
    (true distances; not written when ``exact``, where they are ``cd[:O]``), ``visible
    [O, WR]`` (detected and within sensor range of p̂), ``potential [WR]`` (eq 10 over the
    detected obstacles, summed in numpy's order, as :func:`hmrcs_marl.world.potential_field`)
    ``min_distance [WR]`` (the nearest obstacle's true distance, ``inf`` if none),
    ``nearest_detected [WR]`` (the nearest detected obstacle's estimated distance, ``inf`` if
    none), ``near_obstacle [WR]`` (a visible obstacle within ``activation_radius``) and
    ``candidates [WR]`` (the number of obstacle-row candidates: detected obstacles within
    ``activation_radius``, other robots within ``robot_activation_radius``; see
    :func:`obstacle_rows`), ``nearest_robot [WR]`` (the nearest other robot's estimated
    distance) and ``nearest_visible [WR]`` (the nearest visible obstacle's estimated distance,
    ``inf`` if none).
    """
    O, WR = detected.shape
    R = cx.shape[0] - O
    half_gain = 0.5 * gain
    inv_influence = 1.0 / influence_radius
    u = np.empty((O, WR))  # eq 10's term of each obstacle
    for i in range(WR):
        min_distance[i] = nearest_detected[i] = np.inf
        near_obstacle[i] = False
        candidates[i] = 0
        nearest_robot[i] = nearest_visible[i] = np.inf
    for o in range(O):
        ox, oy = obs_x[o], obs_y[o]
        for i in range(WR):
            dx, dy = ex[i] - ox, ey[i] - oy
            cx[o, i], cy[o, i] = dx, dy
            cd[o, i] = np.sqrt(dx * dx + dy * dy)
        if not exact:
            for i in range(WR):
                tx, ty = px[i] - ox, py[i] - oy
                true_d[o, i] = np.sqrt(tx * tx + ty * ty)
        t = cd[o] if exact else true_d[o]
        for i in range(WR):
            d = cd[o, i]
            known = detected[o, i] | (t[i] <= sensor_range)
            detected[o, i] = known
            seen = known & (d <= sensor_range)
            visible[o, i] = seen
            q = 1.0 / max(d, 1e-3) - inv_influence  # ½ λ (1/d − 1/d_o)², within d_o
            u[o, i] = q * q * half_gain if known & (d <= influence_radius) else 0.0
            min_distance[i] = min(min_distance[i], t[i])
            nearest_detected[i] = min(nearest_detected[i], d if known else np.inf)
            nearest_visible[i] = min(nearest_visible[i], d if seen else np.inf)
            near_obstacle[i] |= seen & (d < activation_radius)
            candidates[i] += known & (d < activation_radius)
    # Σ_o in numpy's order for a contiguous row (as hmrcs_marl.world._sum_last): sequential
    # below 8 terms, else 8 running sums added pairwise, then the rest
    if O < 8:
        for i in range(WR):
            potential[i] = 0.0
        for o in range(O):
            for i in range(WR):
                potential[i] = potential[i] + u[o, i]
    else:
        acc = u[:8].copy()  # [8, WR]
        o = 8
        while o < O - O % 8:
            for j in range(8):
                for i in range(WR):
                    acc[j, i] = acc[j, i] + u[o + j, i]
            o += 8
        for i in range(WR):
            potential[i] = (((acc[0, i] + acc[1, i]) + (acc[2, i] + acc[3, i]))
                            + ((acc[4, i] + acc[5, i]) + (acc[6, i] + acc[7, i])))
        while o < O:
            for i in range(WR):
                potential[i] = potential[i] + u[o, i]
            o += 1
    for j in range(R):  # the other robots as candidates O + j: p̂_i − p̂_j
        for base in range(0, WR, R):
            for r in range(R):
                i = base + r
                if r == j:
                    cx[O + j, i], cy[O + j, i], cd[O + j, i] = 0.0, 0.0, np.inf
                else:
                    dx, dy = ex[i] - ex[base + j], ey[i] - ey[base + j]
                    cx[O + j, i], cy[O + j, i] = dx, dy
                    d = np.sqrt(dx * dx + dy * dy)
                    cd[O + j, i] = d
                    candidates[i] += d < robot_activation_radius
                    nearest_robot[i] = min(nearest_robot[i], d)


@_jit
def _active_row(c, d, O, detected, i, activation_radius,
                robot_activation_radius):  # pragma: no cover - compiled
    """Candidate ``c`` at distance ``d`` of robot ``i`` gives an obstacle row (eq 19-20): a
    detected obstacle (``c < O``) within ``activation_radius``, or another robot within
    ``robot_activation_radius``."""
    if c < O:
        return d < activation_radius and detected[c, i]
    return d < robot_activation_radius


@_jit
def _insert_nearest(n, k, c, d, x, y, pick, pick_d, pick_x, pick_y):  # pragma: no cover
    """Candidate ``c`` (distance ``d``, p̂ − p_c = ``x, y``) into the ``n`` nearest so far of
    at most ``k`` (``pick*``, nearest first; stable: a tie keeps the earlier one); returns the
    new count."""
    if n == k and not d < pick_d[k - 1]:
        return n
    j = min(n, k - 1)
    while j > 0 and d < pick_d[j - 1]:
        pick_d[j], pick[j] = pick_d[j - 1], pick[j - 1]
        pick_x[j], pick_y[j] = pick_x[j - 1], pick_y[j - 1]
        j -= 1
    pick_d[j], pick[j], pick_x[j], pick_y[j] = d, c, x, y
    return min(n + 1, k)


@_jit
def _write_rows(i, n, pick, pick_d, pick_x, pick_y, candidate_d_safe, obstacle_gain, row_x,
                row_y, vel_x, vel_y):  # pragma: no cover - compiled
    """Robot ``i``'s ``n`` picked rows ``(p̂ − p_c)ᵀ/‖p̂ − p_c‖`` and their ``J⁺σ`` (eq 20),
    zero beyond them."""
    for j in range(row_x.shape[-1]):
        if j < n:
            c, d = pick[j], max(pick_d[j], 1e-9)
            rx, ry = pick_x[j] / d, pick_y[j] / d
            sigma = obstacle_gain * (candidate_d_safe[c] - d)  # eq 20
            row_x[i, j], row_y[i, j] = rx, ry
            vel_x[i, j], vel_y[i, j] = rx * sigma, ry * sigma
        else:
            row_x[i, j] = row_y[i, j] = vel_x[i, j] = vel_y[i, j] = 0.0


@_jit
def obstacle_rows(cx, cy, cd, detected, candidates, needs, activation_radius,
                  robot_activation_radius, candidate_d_safe, obstacle_gain, row_x, row_y, vel_x,
                  vel_y):  # pragma: no cover - compiled (tested against numpy)
    """Each marked robot's active obstacle rows (eq 19-20), nearest first, in place.

    On the flattened world-robot axis (``WR = W·R``; 2-D indexing, measured faster than
    3-D in numba). Candidates: the detected obstacles within ``activation_radius``, then the
    other robots within ``robot_activation_radius`` (``cx, cy, cd [C, WR]`` from
    :func:`sense_geometry`, ``detected [O, WR]``, their number ``candidates [WR]`` from the
    same pass); the ``k`` nearest (``row_x.shape[-1]``), ties by candidate index. For the
    robots ``needs [WR]`` marks and that have candidates, writes ``row_x, row_y [WR, k]``
    (unit rows ``(p̂ − p_c)ᵀ/‖p̂ − p_c‖``) and ``vel_x, vel_y`` (``J⁺σ = row · Λ_o (d_safe −
    d)``, eq 20), zero beyond the robot's candidates (left undefined for the others).
    Returns the ``[WR]`` count of active rows (0 where not marked or without candidates).
    """
    C, WR = cd.shape
    O = detected.shape[0]
    k = row_x.shape[-1]
    count = np.zeros(WR, dtype=np.int64)
    pick, pick_d = np.empty(k, dtype=np.int64), np.empty(k)
    pick_x, pick_y = np.empty(k), np.empty(k)
    for i in range(WR):
        if not needs[i] or candidates[i] == 0:
            continue
        n = 0
        for c in range(C):
            d = cd[c, i]
            if _active_row(c, d, O, detected, i, activation_radius, robot_activation_radius):
                n = _insert_nearest(n, k, c, d, cx[c, i], cy[c, i], pick, pick_d, pick_x,
                                    pick_y)
        count[i] = n
        _write_rows(i, n, pick, pick_d, pick_x, pick_y, candidate_d_safe, obstacle_gain, row_x,
                    row_y, vel_x, vel_y)
    return count


@_jit
def obstacle_rows_list(nb_count, nb_c, nb_x, nb_y, nb_d, O, detected, candidates, needs,
                       activation_radius, robot_activation_radius, candidate_d_safe,
                       obstacle_gain, row_x, row_y, vel_x,
                       vel_y):  # pragma: no cover - compiled (tested against obstacle_rows)
    """:func:`obstacle_rows` from the spatial index's neighbour lists
    (:func:`hmrcs_marl._neighbours.sense_grid`: ``nb_count [WR]`` entries ``nb_c, nb_x, nb_y,
    nb_d [WR, K]``, by candidate index) instead of the dense geometry: the same candidates
    (every one within an activation radius is listed), visited in the same index order, so
    the same rows, bit for bit."""
    WR = nb_count.size
    k = row_x.shape[-1]
    count = np.zeros(WR, dtype=np.int64)
    pick, pick_d = np.empty(k, dtype=np.int64), np.empty(k)
    pick_x, pick_y = np.empty(k), np.empty(k)
    for i in range(WR):
        if not needs[i] or candidates[i] == 0:
            continue
        n = 0
        for a in range(nb_count[i]):
            c, d = nb_c[i, a], nb_d[i, a]
            if _active_row(c, d, O, detected, i, activation_radius, robot_activation_radius):
                n = _insert_nearest(n, k, c, d, nb_x[i, a], nb_y[i, a], pick, pick_d, pick_x,
                                    pick_y)
        count[i] = n
        _write_rows(i, n, pick, pick_d, pick_x, pick_y, candidate_d_safe, obstacle_gain, row_x,
                    row_y, vel_x, vel_y)
    return count


@_jit
def _projector_weight(x, largest, eps, damping):  # pragma: no cover - compiled
    """:func:`hmrcs_marl.nsbc._weights`' projector weight s²/(s² + λ²) of one eigenvalue."""
    s2 = x if x >= 0.0 else 0.0
    lam2 = (damping * damping) * max(1.0 - s2 * (1.0 / (eps * eps)), 0.0)
    inv = 1.0 / (s2 + lam2)
    inv *= 1.0 if s2 > RANK_TOL * largest else 0.0
    return s2 * inv


@_jit
def _row_space_projector(a, b, c, eps, damping):  # pragma: no cover - compiled
    """:func:`hmrcs_marl.nsbc._planar_function` (``which`` = 1) of ``[[a, b], [b, c]]``."""
    half_tr = 0.5 * (a + c)
    q = a - c
    disc = np.sqrt(0.25 * (q * q) + b * b)
    lo, hi = half_tr - disc, half_tr + disc
    f_lo = _projector_weight(lo, hi, eps, damping)
    f_hi = _projector_weight(hi, hi, eps, damping)
    k = (f_hi - f_lo) / max(2.0 * disc, 1e-300)
    return f_lo + k * (a - lo), k * b, f_lo + k * (c - lo)


@_jit
def fuse_rows_then_2d(count, row_x, row_y, vel_x, vel_y, fused, has_2d,
                      v):  # pragma: no cover - compiled (tested against fuse_planar)
    """NSBC fusion (eq 7-8) of the stacks "active obstacle rows, then a 2-D task", in place.

    On the flattened world-robot axis ``WR``. For each robot ``fused [WR]`` marks: its
    ``count [WR]`` rows ``[WR, k]`` from :func:`obstacle_rows` (JᵀJ = row rowᵀ, own velocity
    ``vel``), then, if ``has_2d [WR]``, the 2-D task (J = I) whose own velocity is
    ``v [WR, 2]`` on entry; ``v`` receives the composite velocity.
    :func:`hmrcs_marl.nsbc.fuse_planar` on one robot's slots.
    """
    eps, damping = EPS, DAMPING
    for i in range(count.size):
        if not fused[i]:
            continue
        n = count[i]
        slots = n + 1 if has_2d[i] else n
        out_x = out_y = 0.0
        n00 = n01 = n11 = 0.0
        for s in range(slots):
            if s < n:
                wx, wy = vel_x[i, s], vel_y[i, s]
                rx, ry = row_x[i, s], row_y[i, s]
                ga, gb, gc = rx * rx, rx * ry, ry * ry
            else:  # the 2-D task
                wx, wy = v[i, 0], v[i, 1]
                ga, gb, gc = 1.0, 0.0, 1.0
            if s == 0:
                out_x, out_y = 0.0 + wx, 0.0 + wy
            else:  # v += N_{1..k-1} v_k
                out_x += n00 * wx + n01 * wy
                out_y += n01 * wx + n11 * wy
            if s + 1 == slots:
                break
            if s > 0:  # (J_k N)ᵀ(J_k N) = N J_kᵀJ_k N
                t00, t01 = n00 * ga + n01 * gb, n00 * gb + n01 * gc
                t10, t11 = n01 * ga + n11 * gb, n01 * gb + n11 * gc
                ga, gb, gc = (t00 * n00 + t01 * n01, t00 * n01 + t01 * n11,
                              t10 * n01 + t11 * n11)
            p00, p01, p11 = _row_space_projector(ga, gb, gc, eps, damping)
            if s == 0:  # N_{1..k} = N_{1..k-1} − (J_k N)⁺(J_k N)
                n00, n01, n11 = 1.0 - p00, -p01, 1.0 - p11
            else:
                n00, n01, n11 = n00 - p00, n01 - p01, n11 - p11
        v[i, 0], v[i, 1] = out_x, out_y


@_jit
def task_velocity_2d(slot, desired_velocity, tracking_error, position, hold_anchor, ref_pos,
                     ref_vel, motion_gain, hold_gain, human_gain, memory_gain,
                     v):  # pragma: no cover - compiled (tested against numpy)
    """Each robot's own velocity ``v [WR, 2]`` of its 2-D task ``slot [WR]`` (J = I; slots as
    :data:`hmrcs_marl.world.BANK_TASKS`): 0 null, 1 motion ``ρ̇_md + Λ_m (ρ_md − p̂)``
    (eq 18), 2 hold ``Λ_hold (p_anchor − p̂)``, 3 human / 4 memory ``ρ̇ + Λ (ρ − p̂)`` with the
    operator's reference (eq 22); then ``+ 0.0`` (−0 → +0, as the fusion's)."""
    for i in range(slot.size):
        s = slot[i]
        for a in range(2):
            if s == 1:
                x = desired_velocity[i, a] + motion_gain * tracking_error[i, a]
            elif s == 2:
                x = hold_gain * (hold_anchor[i, a] - position[i, a])
            elif s == 3:
                x = ref_vel[i, a] + human_gain * (ref_pos[i, a] - position[i, a])
            elif s == 4:
                x = ref_vel[i, a] + memory_gain * (ref_pos[i, a] - position[i, a])
            else:
                x = 0.0
            v[i, a] = x + 0.0


@_jit
def integrate(v_d, alive, disturbance, max_speed, alpha, dt, velocity, position,
              new_position):  # pragma: no cover - compiled (tested against numpy)
    """One step of the kinematics: saturate ``v_d [WR, 2]`` to ``max_speed``, the first-order
    speed loop ``v += α (v_cmd − v)`` on ``velocity`` (in place; 0 for dead robots), then
    ``new_position = position + (v + disturbance) Δt`` (``disturbance [WR, 2]`` or an empty
    array for none; dead robots get none)."""
    disturbed = disturbance.size > 0
    for i in range(alive.size):
        vx, vy = v_d[i, 0], v_d[i, 1]
        speed = max(np.sqrt(vx * vx + vy * vy), 1e-12)
        scale = min(max_speed / speed, 1.0)  # speed saturation
        for a in range(2):
            if alive[i]:
                u = velocity[i, a]
                u += alpha * (v_d[i, a] * scale - u)
                velocity[i, a] = u
                step = u + disturbance[i, a] if disturbed else u
            else:
                velocity[i, a] = 0.0
                step = 0.0
            new_position[i, a] = position[i, a] + step * dt


@_jit
def update_counters(alive, collided, true_tracking_error, position, target, time, since,
                    collisions, tracking_error_sum, max_tracking_error, steps, time_to_target,
                    unanswered):  # pragma: no cover - compiled (tested against numpy)
    """The episode counters ``[WR]`` after a step, in place, for the robots ``alive [WR]`` before
    it: collisions, Σ and max of the true tracking error, steps; the time ``time [W]`` a
    robot first came within 0.5 m of its ``target [R, 2]``; and the open decision wait
    ``unanswered = time − since`` where the :class:`~hmrcs_marl.metrics.DistressClock`'s
    ``since [WR]`` is not NaN, else 0 (a robot stopped before the step keeps its value: its
    wait ended with it; :data:`hmrcs_marl.metrics.METRICS`' ``unanswered_distress_s``).
    Reference (numpy): ``unanswered = where(alive, nan_to_num(time − since, nan=0),
    unanswered)``; the others as written here, per robot."""
    R = target.shape[0]
    for w in range(time.size):  # (nested: no integer division per robot)
        tw = time[w]
        for r in range(R):
            i = w * R + r
            a = alive[i]
            collisions[i] += collided[i] & a
            error = true_tracking_error[i] if a else 0.0
            tracking_error_sum[i] += error
            max_tracking_error[i] = max(max_tracking_error[i], error)
            steps[i] += a
            tx, ty = position[i, 0] - target[r, 0], position[i, 1] - target[r, 1]
            if np.isnan(time_to_target[i]) and np.sqrt(tx * tx + ty * ty) < 0.5:
                time_to_target[i] = tw
            if a:
                unanswered[i] = 0.0 if np.isnan(since[i]) else tw - since[i]


@_jit
def latch_hold_anchor(hold_modes, mode, previous_mode, position,
                      hold_anchor):  # pragma: no cover - compiled (tested against numpy)
    """``hold_anchor [WR, 2] = position`` for the robots entering a hold mode (``hold_modes
    [M]`` marks them) this step: a hold mode now, and not the same hold mode as before."""
    for i in range(mode.size):
        m, p = mode[i], previous_mode[i]
        if hold_modes[m] and not (hold_modes[p] and m == p):
            hold_anchor[i, 0], hold_anchor[i, 1] = position[i, 0], position[i, 1]


@_jit
def tracking_safety_reward(true_tracking_error, min_obstacle_distance, dt, tracking_scale, k_r,
                           d_safe, safety_penalty,
                           out):  # pragma: no cover - compiled (tested against numpy)
    """Eq 24-26 per robot ``out [WR]``: ``−scale · tanh(eᵀe Δt − k_r) − penalty·[d < d_safe]``
    (``true_tracking_error``, ``min_obstacle_distance [WR]``)."""
    for i in range(out.size):
        e = true_tracking_error[i]
        r1 = -tracking_scale * np.tanh(e * e * dt - k_r)
        out[i] = r1 + (-safety_penalty if min_obstacle_distance[i] < d_safe else 0.0)


# --------------------------------------------------------------------------- composed passes
# The step runs the kernels above through these: one compiled call per phase of the step,
# which takes the [W, R, ...] arrays as they are and merges their world and robot axes
# inside (at one world, a Python-level reshape costs as much as the work it feeds).


@_jit
def _flat(a):  # pragma: no cover - compiled
    """``a [W, R, ...]`` (any layout) as a C-contiguous ``[W·R, ...]`` array: a view when
    ``a`` is C-contiguous (every array the world allocates), else a copy (an input only)."""
    return np.ascontiguousarray(a).reshape((a.shape[0] * a.shape[1],) + a.shape[2:])


@_jit
def fused_velocity(mode, mode_first_2d, mode_leads_2d, desired_velocity, tracking_error,
                   est_position, hold_anchor, ref_pos, ref_vel, motion_gain, hold_gain,
                   human_gain, memory_gain, geometry, detected, candidates, neighbours,
                   activation_radius, robot_activation_radius, candidate_d_safe, obstacle_gain,
                   max_rows, v):  # pragma: no cover - compiled (its parts are tested vs numpy)
    """The NSBC composite velocity ``v [W, R, 2]`` of each robot's ``mode [W, R]``
    (:meth:`hmrcs_marl.world.World.fused_reference`): the own velocity of the mode's first
    2-D task (``mode_first_2d [M]``, :func:`task_velocity_2d`), and for the modes that do not
    lead with it (``mode_leads_2d [M]``) the active obstacle rows (:func:`obstacle_rows`, at
    most ``max_rows``; candidates ``geometry [3, C, W, R]`` = p̂ − p_c (x, y) and ‖p̂ − p_c‖
    from :func:`sense_world`, ``detected [O, W, R]``,
    ``candidates [W, R]``) fused above it (:func:`fuse_rows_then_2d`). With the spatial
    index, ``neighbours`` is the grid's lists ``(count [WR], c, x, y, d [WR, K])`` of
    :func:`hmrcs_marl._neighbours.sense_grid` and ``geometry`` is not read
    (:func:`~hmrcs_marl._neighbours.obstacle_rows_list`); dense, ``count`` is empty."""
    WR = mode.size
    m = mode.reshape(WR)
    first = np.empty(WR, dtype=np.int64)  # the first 2-D task's slot (0: none)
    needs = np.empty(WR, dtype=np.bool_)  # obstacle rows above it
    has_2d = np.empty(WR, dtype=np.bool_)
    for i in range(WR):
        first[i] = mode_first_2d[m[i]]
        needs[i] = not mode_leads_2d[m[i]]
        has_2d[i] = first[i] != 0
    vf = v.reshape(WR, 2)
    task_velocity_2d(first, _flat(desired_velocity), _flat(tracking_error), _flat(est_position),
                     _flat(hold_anchor), _flat(ref_pos), _flat(ref_vel), motion_gain, hold_gain,
                     human_gain, memory_gain, vf)
    C, O = geometry.shape[1], detected.shape[0]
    row_x, row_y = np.empty((WR, max_rows)), np.empty((WR, max_rows))
    vel_x, vel_y = np.empty((WR, max_rows)), np.empty((WR, max_rows))
    nb_count, nb_c, nb_x, nb_y, nb_d = neighbours
    if nb_count.size:  # the spatial index's lists
        count = obstacle_rows_list(nb_count, nb_c, nb_x, nb_y, nb_d, O, detected.reshape(O, WR),
                                   candidates.reshape(WR), needs, activation_radius,
                                   robot_activation_radius, candidate_d_safe, obstacle_gain,
                                   row_x, row_y, vel_x, vel_y)
    else:
        g = geometry.reshape(3, C, WR)
        count = obstacle_rows(g[0], g[1], g[2], detected.reshape(O, WR), candidates.reshape(WR),
                              needs, activation_radius, robot_activation_radius,
                              candidate_d_safe, obstacle_gain, row_x, row_y, vel_x, vel_y)
    fuse_rows_then_2d(count, row_x, row_y, vel_x, vel_y, count > 0, has_2d, vf)


@_jit
def advance(mode, previous_mode, hold_modes, mode_first_2d, mode_leads_2d, desired_velocity,
            tracking_error, est_position, hold_anchor, ref_pos, ref_vel, motion_gain, hold_gain,
            human_gain, memory_gain, geometry, detected, candidates, neighbours,
            activation_radius,
            robot_activation_radius, candidate_d_safe, obstacle_gain, max_rows, alive,
            disturbance, max_speed, alpha, dt, velocity, position, fused,
            new_position):  # pragma: no cover - compiled (its parts are tested vs numpy)
    """The motion of one step (:meth:`hmrcs_marl.world.World.step`), ``[W, R, ...]``:
    :func:`latch_hold_anchor` (``mode`` against ``previous_mode``), the composite velocity
    ``fused`` of :func:`fused_velocity`, then :func:`integrate` (``velocity`` in place,
    ``new_position``; ``disturbance [W, R, 2]`` or empty).

    Arguments by group: ``mode, previous_mode [W, R]``; :class:`ModeTable` (``hold_modes,
    mode_first_2d, mode_leads_2d``); the motion task's ``desired_velocity, tracking_error``,
    p̂ ``est_position``, ``hold_anchor``, the operator's ``ref_pos, ref_vel [W, R, 2]``;
    :class:`TaskGains`; :class:`Sensed` (``geometry … neighbours``); :class:`Avoidance`
    (``activation_radius … max_rows``); ``alive [W, R]``, ``disturbance``;
    :class:`Kinematics`; the outputs ``velocity, position, fused, new_position``."""
    WR = mode.size
    latch_hold_anchor(hold_modes, mode.reshape(WR), previous_mode.reshape(WR),
                      _flat(est_position), hold_anchor.reshape(WR, 2))
    fused_velocity(mode, mode_first_2d, mode_leads_2d, desired_velocity, tracking_error,
                   est_position, hold_anchor, ref_pos, ref_vel, motion_gain, hold_gain,
                   human_gain, memory_gain, geometry, detected, candidates, neighbours,
                   activation_radius, robot_activation_radius, candidate_d_safe, obstacle_gain,
                   max_rows, fused)
    integrate(fused.reshape(WR, 2), alive.reshape(WR),
              np.ascontiguousarray(disturbance).reshape(disturbance.size // 2, 2), max_speed,
              alpha, dt, velocity.reshape(WR, 2), _flat(position), new_position.reshape(WR, 2))


@_jit
def sense_world(est_position, position, obs_x, obs_y, detected, sensor_range, gain,
                influence_radius, activation_radius, robot_activation_radius, exact, step_count,
                dt, horizon, motion_offset, motion_velocity, time, geometry, true_d, visible,
                distances, near_obstacle, candidates, motion,
                true_tracking_error):  # pragma: no cover - compiled (parts tested vs numpy)
    """:meth:`hmrcs_marl.world.World.sense` in one call: the time ``step_count [W] · dt``
    into ``time [W]``; :func:`sense_geometry` (p̂ ``est_position``, p ``position [W, R,
    2]``) into ``geometry [3, C, W, R]`` (cx, cy, cd), ``true_d [O, W, R]`` (not written when
    ``exact``), ``visible [O, W, R]``, ``distances [6, W, R]`` (potential, nearest obstacle's
    true distance, nearest detected obstacle's, nearest robot's, the decision information,
    nearest visible obstacle's), ``near_obstacle``, ``candidates [W, R]``; then
    :func:`motion_reference` into ``motion [3, W, R, 2]`` (ρ_md, ρ̇_md, e), ``distances[4]`` and
    ``true_tracking_error [W, R]``."""
    W, R = est_position.shape[0], est_position.shape[1]
    WR, C, O = W * R, geometry.shape[1], detected.shape[0]
    for w in range(W):
        time[w] = step_count[w] * dt
    est, pos = _flat(est_position), _flat(position)
    ex, ey = np.ascontiguousarray(est[:, 0]), np.ascontiguousarray(est[:, 1])
    px, py = (ex, ey) if exact else (np.ascontiguousarray(pos[:, 0]),
                                     np.ascontiguousarray(pos[:, 1]))
    g, d, m = geometry.reshape(3, C, WR), distances.reshape(6, WR), motion.reshape(3, WR, 2)
    sense_geometry(ex, ey, px, py, obs_x, obs_y, detected.reshape(O, WR), sensor_range, gain,
                   influence_radius, activation_radius, robot_activation_radius, exact, g[0],
                   g[1], g[2], true_d.reshape(true_d.shape[0], WR), visible.reshape(O, WR),
                   d[0], d[1], d[2], near_obstacle.reshape(WR), candidates.reshape(WR), d[3],
                   d[5])
    motion_reference(time, horizon, motion_offset, motion_velocity, est, pos, exact, m[0], m[1],
                     m[2], d[4], true_tracking_error.reshape(WR))


@_jit
def collide(min_obstacle_distance, nearest_robot_distance, collision_radius, robot_contact,
            terminate, collided, alive):  # pragma: no cover - compiled (tested against numpy)
    """In place, ``[W, R]``: ``collided |= (d_obstacle < collision_radius | d_robot <
    robot_contact) & alive``, then ``alive &= ~collided`` when ``terminate``."""
    c, a = collided.reshape(collided.size), alive.reshape(alive.size)
    d_o = min_obstacle_distance.reshape(a.size)
    d_r = nearest_robot_distance.reshape(a.size)
    for i in range(a.size):
        hit = d_o[i] < collision_radius or d_r[i] < robot_contact
        c[i] = c[i] or (hit and a[i])
        if terminate:
            a[i] = a[i] and not c[i]


@_jit
def distress(actions, help_mask, alive, decision_information, alert_level, near_obstacle,
             under_control, help_requested,
             in_distress):  # pragma: no cover - compiled (tested against numpy)
    """The env's question to the operator, ``[W, R]`` in place: ``help_requested =
    help_mask[actions] & alive`` (the supervisor chose a help order, ``help_mask [K]``) and
    ``in_distress = alive & (help_requested | (decision_information ≥ alert_level) &
    near_obstacle | under_control)``."""
    n = alive.size
    a, al = actions.reshape(n), alive.reshape(n)
    di, near = decision_information.reshape(n), near_obstacle.reshape(n)
    uc, hr, dis = under_control.reshape(n), help_requested.reshape(n), in_distress.reshape(n)
    for i in range(n):
        hr[i] = help_mask[a[i]] and al[i]
        alert = di[i] >= alert_level and near[i]
        dis[i] = al[i] and (hr[i] or alert or uc[i])


@_jit
def apply_command(status, human_code, memory_code, actions, in_distress, under_control, alive,
                  prev_mode, time, ht, kt, failed_reload, since, takes, mode, wait, started,
                  switched, status_out, switches, interventions, reloads, failed_reloads,
                  takeover_waiting_s, last_wait):  # pragma: no cover - compiled (tested vs numpy)
    """The operator's answer ``status [W, R]`` applied, in place; returns the number of new
    take-overs, or −1 (nothing written) if a status is not one of 0 (IDLE) to ``memory_code``
    (MEMORY, the largest).

    A take-over (``takes``) is ``human_code`` (HUMAN) or ``memory_code`` for a robot alive and
    in distress or
    already driven (``under_control``); its ``mode`` is ``ht`` or ``kt``, the supervisor's
    order (``actions``) otherwise. Then the decision-waiting clock
    (:func:`hmrcs_marl.metrics.distress_clock` on ``since``, ``wait``; ``time [W]``), the new
    take-overs ``started = takes & ~under_control``, ``switched`` (the mode changed, after a
    first step, alive), the counters (``switches``, ``interventions`` on entering ``ht``,
    ``reloads`` on entering ``kt``; ``failed_reloads += failed_reload & alive`` where
    ``failed_reload`` is not empty; with a new take-over ``takeover_waiting_s += where(started,
    wait, 0)`` and ``last_wait = where(started, wait, last_wait)``) and ``status_out =
    status · (takes | in_distress)`` (int8). Reference:
    :func:`hmrcs_marl.reference.apply_command`."""
    n = alive.size
    st = status.reshape(n)
    for i in range(n):
        if st[i] < 0 or st[i] > memory_code:
            return -1
    a, dis, uc = actions.reshape(n), in_distress.reshape(n), under_control.reshape(n)
    al, pm = alive.reshape(n), prev_mode.reshape(n)
    tk, md, sw = takes.reshape(n), mode.reshape(n), switched.reshape(n)
    so, stt = status_out.reshape(n), started.reshape(n)
    c_sw, c_iv, c_rl = switches.reshape(n), interventions.reshape(n), reloads.reshape(n)
    for i in range(n):
        human, memory = st[i] == human_code, st[i] == memory_code
        tk[i] = (human or memory) and (dis[i] or uc[i]) and al[i]
        md[i] = (ht if human else kt) if tk[i] else a[i]
    distress_clock(time, dis, tk, uc, since.reshape(n), wait.reshape(n))
    w = wait.reshape(n)
    count = 0
    for i in range(n):
        stt[i] = tk[i] and not uc[i]
        count += stt[i]
        entered = md[i] != pm[i]
        sw[i] = entered and pm[i] >= 0 and al[i]
        c_sw[i] += sw[i]
        c_iv[i] += md[i] == ht and entered
        c_rl[i] += md[i] == kt and entered
        so[i] = st[i] * (tk[i] or dis[i])
    if failed_reload.size:
        fr, c_fr = failed_reload.reshape(n), failed_reloads.reshape(n)
        for i in range(n):
            c_fr[i] += fr[i] and al[i]
    if count:  # (rare: a new take-over)
        tws, lw = takeover_waiting_s.reshape(n), last_wait.reshape(n)
        for i in range(n):
            tws[i] += w[i] if stt[i] else 0.0
            if stt[i]:
                lw[i] = w[i]
    return count


@_jit
def after_step(was_alive, was_collided, collided, mode, prev_mode, crashed, prev_mode_out,
               min_obstacle_distance, counter_min_distance, true_tracking_error, position,
               target, time, since, collisions, tracking_error_sum, max_tracking_error, steps,
               time_to_target, unanswered):  # pragma: no cover - compiled (tested vs numpy)
    """The engine's bookkeeping after the world stepped, ``[W, R]`` in place: ``crashed =
    collided & ~was_collided`` (the step a robot collides), ``prev_mode_out = where(was_alive,
    mode, prev_mode)``, ``counter_min_distance = minimum(counter_min_distance,
    min_obstacle_distance)`` (numpy's ``minimum``: NaN propagates) and
    :func:`update_counters` for the robots alive before the step."""
    n = was_alive.size
    wa, wc, c = was_alive.reshape(n), was_collided.reshape(n), collided.reshape(n)
    md, pm = mode.reshape(n), prev_mode.reshape(n)
    cr, po = crashed.reshape(n), prev_mode_out.reshape(n)
    d, m = min_obstacle_distance.reshape(n), counter_min_distance.reshape(n)
    for i in range(n):
        cr[i] = c[i] and not wc[i]
        po[i] = md[i] if wa[i] else pm[i]
        x, y = m[i], d[i]
        m[i] = x if (x < y or np.isnan(x)) else y
    update_counters(wa, c, true_tracking_error.reshape(n), position.reshape(n, 2), target, time,
                    since.reshape(n), collisions.reshape(n), tracking_error_sum.reshape(n),
                    max_tracking_error.reshape(n), steps.reshape(n), time_to_target.reshape(n),
                    unanswered.reshape(n))
