"""The paper's equations as plain numpy: the readable reference formula of each compiled kernel
of the world's step (:mod:`hmrcs_marl._kernels`), on ``[worlds, robots, ...]`` arrays.

The step never calls these; ``tests/core/test_kernels.py`` checks each kernel against its reference
here, bit for bit (the kernels compute the same operations in the same order). Read them to see
what the step computes; read the kernels to see how it is made fast. Kernel → reference:

* :func:`~hmrcs_marl._kernels.motion_reference` → :func:`motion_task` (eq 17, 23);
* :func:`~hmrcs_marl._kernels.sense_geometry` → :func:`sensing` (detection, eq 10's
  potential: :func:`hmrcs_marl.world.potential_field`);
* :func:`~hmrcs_marl._kernels.obstacle_rows` → :func:`obstacle_rows` (eq 19-20);
* :func:`~hmrcs_marl._kernels.task_velocity_2d` → :func:`task_velocity_2d` (eq 18, 22);
* :func:`~hmrcs_marl._kernels.fuse_rows_then_2d` → :func:`fuse_rows_then_2d` (eq 7-8, through
  :func:`hmrcs_marl.nsbc.fuse_planar`);
* :func:`~hmrcs_marl._kernels.integrate` → :func:`integrate` (the kinematics);
* :func:`~hmrcs_marl._kernels.latch_hold_anchor` → :func:`latch_hold_anchor`;
* :func:`~hmrcs_marl._kernels.tracking_safety_reward` → :func:`tracking_safety_reward`
  (eq 24-26);
* :func:`~hmrcs_marl._kernels.collide` → :func:`collide`;
* :func:`~hmrcs_marl._kernels.update_counters` → :func:`update_counters`;
  :func:`hmrcs_marl.metrics.distress_clock` → :func:`distress_clock`;
* :func:`~hmrcs_marl._kernels.distress`, :func:`~hmrcs_marl._kernels.apply_command`,
  :func:`~hmrcs_marl._kernels.after_step` → :func:`distress`, :func:`apply_command`,
  :func:`after_step` (the engine's question to the operator and its reading of the answer).

The spatial index's pass (:func:`hmrcs_marl._neighbours.sense_grid`) is checked against the
dense kernel, which is checked against :func:`sensing` here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hmrcs_marl.metrics import DistressClock
from hmrcs_marl.nsbc import fuse_planar
from hmrcs_marl.world import potential_field

__all__ = ["Sensing", "sensing", "obstacle_rows", "task_velocity_2d", "fuse_rows_then_2d",
           "integrate", "motion_task", "latch_hold_anchor", "tracking_safety_reward", "collide",
           "update_counters", "distress_clock", "distress", "apply_command", "after_step"]


def _norm(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """``sqrt(dx·dx + dy·dy)``: every distance of the step, in this order of operations."""
    return np.sqrt(dx * dx + dy * dy)


class Sensing(NamedTuple):
    """What one sensing pass gives (:func:`sensing`), ``[W, R, O]`` per obstacle, ``[W, R, R]``
    per robot pair, ``[W, R]`` per robot."""

    obstacle_dx: np.ndarray  # p̂ − p_o (x)
    obstacle_dy: np.ndarray  # p̂ − p_o (y)
    obstacle_distance: np.ndarray  # ‖p̂ − p_o‖
    true_obstacle_distance: np.ndarray  # ‖p − p_o‖
    detected: np.ndarray  # latched: detected before, or within sensor range (true distance)
    visible: np.ndarray  # detected and within sensor range of p̂
    robot_distance: np.ndarray  # ‖p̂_i − p̂_j‖, inf for a robot and itself
    potential: np.ndarray  # eq 10 over the detected obstacles
    min_distance: np.ndarray  # the nearest obstacle's true distance
    nearest_detected: np.ndarray  # the nearest detected obstacle's estimated distance
    nearest_visible: np.ndarray  # the nearest visible obstacle's estimated distance
    nearest_robot: np.ndarray  # the nearest other robot's estimated distance
    near_obstacle: np.ndarray  # a visible obstacle within the activation radius
    candidates: np.ndarray  # obstacle-row candidates (eq 19-20): see obstacle_rows


def sensing(est: np.ndarray, true: np.ndarray, obstacles: np.ndarray, detected: np.ndarray,
            sensor_range: float, gain: float, influence_radius: float, activation_radius: float,
            robot_activation_radius: float) -> Sensing:
    """One sensing pass from p̂ ``est`` and p ``true [W, R, 2]``, the obstacles ``[O, 2]`` and
    the latch ``detected [W, R, O]``: the geometry, detection, visibility, eq 10's potential
    ``U = Σ_o ½ λ (1/d_o − 1/d_0)²`` over the detected obstacles within ``influence_radius``
    (:func:`hmrcs_marl.world.potential_field`) and the nearest distances (``inf`` if none)."""
    R = est.shape[1]
    d_est = est[:, :, None, :] - obstacles  # [W, R, O, 2]
    cd = _norm(d_est[..., 0], d_est[..., 1])
    d_true = true[:, :, None, :] - obstacles
    true_d = _norm(d_true[..., 0], d_true[..., 1])
    det = detected | (true_d <= sensor_range)
    visible = det & (cd <= sensor_range)
    diff = est[:, :, None, :] - est[:, None, :, :]  # [W, R, R, 2]: p̂_i − p̂_j
    rd = _norm(diff[..., 0], diff[..., 1])
    rd[:, np.arange(R), np.arange(R)] = np.inf
    return Sensing(
        obstacle_dx=d_est[..., 0], obstacle_dy=d_est[..., 1], obstacle_distance=cd,
        true_obstacle_distance=true_d, detected=det, visible=visible, robot_distance=rd,
        potential=potential_field(np.ascontiguousarray(cd), gain, influence_radius, known=det),
        min_distance=true_d.min(-1, initial=np.inf),
        nearest_detected=np.where(det, cd, np.inf).min(-1, initial=np.inf),
        nearest_visible=np.where(visible, cd, np.inf).min(-1, initial=np.inf),
        nearest_robot=rd.min(-1),
        near_obstacle=(visible & (cd < activation_radius)).any(-1),
        candidates=((det & (cd < activation_radius)).sum(-1)
                    + (rd < robot_activation_radius).sum(-1)))


def obstacle_rows(cx: np.ndarray, cy: np.ndarray, cd: np.ndarray, detected: np.ndarray,
                  needs: np.ndarray, activation_radius: float, robot_activation_radius: float,
                  candidate_d_safe: np.ndarray, obstacle_gain: float, k: int) -> tuple:
    """The active obstacle rows of eq 19-20, nearest first (a stable sort: ties by candidate
    index), at most ``k``: candidates ``c`` (the obstacles, then the other robots; ``cx, cy``
    = p̂ − p_c, ``cd`` = ‖p̂ − p_c‖ ``[C, W, R]``) that are detected obstacles within
    ``activation_radius`` (``detected [O, W, R]``) or robots within
    ``robot_activation_radius``. Returns ``(count [W, R]`` (0 where ``needs`` is false),
    ``row_x, row_y`` (``J = (p̂ − p_c)ᵀ/‖p̂ − p_c‖``), ``vel_x, vel_y`` (``J⁺σ`` with ``σ = Λ_o
    (d_safe − ‖p̂ − p_c‖)``) ``[W, R, k])``, zero beyond the active rows."""
    O = detected.shape[0]
    near = np.empty(cd.shape, dtype=bool)
    near[:O] = (cd[:O] < activation_radius) & detected
    near[O:] = cd[O:] < robot_activation_radius
    dist = np.where(near, cd, np.inf).transpose(1, 2, 0)  # [W, R, C]
    order = np.argsort(dist, axis=-1, kind="stable")[..., :k]
    d = np.take_along_axis(dist, order, -1)
    active = d < np.inf
    d_pos = np.maximum(d, 1e-9)
    d_pos[~active] = 1.0
    ex = np.take_along_axis(cx.transpose(1, 2, 0), order, -1)
    ey = np.take_along_axis(cy.transpose(1, 2, 0), order, -1)
    row_x, row_y = ex * active / d_pos, ey * active / d_pos
    sigma = obstacle_gain * (candidate_d_safe[order] - d_pos)  # eq 20
    count = np.where(needs, active.sum(-1), 0)
    return count, row_x, row_y, row_x * sigma, row_y * sigma


def task_velocity_2d(slot: np.ndarray, desired_velocity: np.ndarray, tracking_error: np.ndarray,
                     position: np.ndarray, hold_anchor: np.ndarray, ref_pos: np.ndarray,
                     ref_vel: np.ndarray, motion_gain: float, hold_gain: float,
                     human_gain: float, memory_gain: float) -> np.ndarray:
    """Each robot's own velocity ``[W, R, 2]`` of its 2-D task ``slot [W, R]`` (J = I; slots as
    :data:`hmrcs_marl.world.BANK_TASKS`): 0 null; 1 motion, eq 18 ``ρ̇_md + Λ_m (ρ_md −
    p̂)`` (``tracking_error`` = ρ_md − p̂); 2 hold ``Λ_hold (p_anchor − p̂)``; 3 human, eq
    22, and 4 memory: ``ρ̇ + Λ (ρ − p̂)`` with the operator's (the knowledge base's)
    reference."""
    by_slot = (np.zeros_like(position),
               desired_velocity + motion_gain * tracking_error,
               hold_gain * (hold_anchor - position),
               ref_vel + human_gain * (ref_pos - position),
               ref_vel + memory_gain * (ref_pos - position))
    out = np.zeros_like(position)
    for s, v in enumerate(by_slot):
        out[slot == s] = v[slot == s]
    return out


def fuse_rows_then_2d(count: np.ndarray, row_x: np.ndarray, row_y: np.ndarray,
                      vel_x: np.ndarray, vel_y: np.ndarray, has_2d: np.ndarray,
                      v2d: np.ndarray) -> np.ndarray:
    """The NSBC composite velocity ``[W, R, 2]`` (eq 7-8) of the stack "obstacle rows, then a
    2-D task": :func:`hmrcs_marl.nsbc.fuse_planar` on ``k + 1`` slots, the rows ``[W, R, k]``
    (``JᵀJ = row rowᵀ``, own velocity ``vel``; zero beyond ``count``: inactive), then, where
    ``has_2d [W, R]``, the 2-D task (J = I) of own velocity ``v2d [W, R, 2]``."""
    del count  # (the rows beyond it are zero: inactive slots add and remove nothing)
    W, R, _ = row_x.shape
    ga = np.concatenate([row_x * row_x, has_2d[..., None] * 1.0], -1)
    gb = np.concatenate([row_x * row_y, np.zeros((W, R, 1))], -1)
    gc = np.concatenate([row_y * row_y, has_2d[..., None] * 1.0], -1)
    vx = np.concatenate([vel_x, v2d[..., :1]], -1)
    vy = np.concatenate([vel_y, v2d[..., 1:]], -1)
    return np.stack(fuse_planar((ga, gb, gc), (vx, vy)), -1)


def integrate(v_d: np.ndarray, alive: np.ndarray, disturbance: np.ndarray | None,
              max_speed: float, alpha: float, dt: float, velocity: np.ndarray,
              position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of the kinematics ``[W, R, 2]``: the command ``v_d`` saturated to
    ``max_speed``, the first-order speed loop ``v ← v + α (v_cmd − v)`` (0 for dead robots),
    then ``p + (v + w) Δt`` (``disturbance`` w, for the robots alive, or None). Returns the new
    ``(velocity, position)``."""
    speed = np.maximum(np.sqrt(v_d[..., 0] ** 2 + v_d[..., 1] ** 2), 1e-12)
    v = velocity + alpha * (v_d * np.minimum(max_speed / speed, 1.0)[..., None] - velocity)
    v[~alive] = 0.0
    step = v if disturbance is None else v + np.where(alive[..., None], disturbance, 0.0)
    return v, position + step * dt


def motion_task(time: np.ndarray, horizon: float, motion_offset: np.ndarray,
                motion_velocity: np.ndarray, est: np.ndarray, true: np.ndarray) -> tuple:
    """The motion task's reference (eq 17) at ``time [W]``: ``ρ_md = offset + velocity ·
    min(t, horizon)`` and ``ρ̇_md`` (0 from the horizon on) ``[W, R, 2]`` (``motion_offset``,
    ``motion_velocity [R, 2]``), the tracking error ``e = ρ_md − p̂`` (eq 23), the decision
    information ``‖e‖`` and the true tracking error ``‖ρ_md − p‖`` ``[W, R]``."""
    desired_position = motion_offset + motion_velocity * np.minimum(time, horizon)[:, None, None]
    desired_velocity = motion_velocity * (time < horizon)[:, None, None]
    e = desired_position - est
    f = desired_position - true
    return (desired_position, desired_velocity, e, np.sqrt(e[..., 0] ** 2 + e[..., 1] ** 2),
            np.sqrt(f[..., 0] ** 2 + f[..., 1] ** 2))


def latch_hold_anchor(hold_modes: np.ndarray, mode: np.ndarray, previous_mode: np.ndarray,
                      position: np.ndarray, hold_anchor: np.ndarray) -> np.ndarray:
    """The hold task's anchor ``[W, R, 2]``: the position where a robot enters a hold mode
    (``hold_modes [M]`` marks them; a hold mode now, not the same one as before), else the
    anchor it had."""
    entering = hold_modes[mode] & ~(hold_modes[previous_mode] & (mode == previous_mode))
    return np.where(entering[..., None], position, hold_anchor)


def tracking_safety_reward(true_tracking_error: np.ndarray, min_obstacle_distance: np.ndarray,
                           dt: float, tracking_scale: float, k_r: float, d_safe: float,
                           safety_penalty: float) -> np.ndarray:
    """Eq 24-26 per robot: ``r = −scale · tanh(eᵀe Δt − k_r) − penalty · [d < d_safe]``
    (``e`` the true tracking error, ``d`` the nearest obstacle's true distance)."""
    return (-tracking_scale * np.tanh(true_tracking_error ** 2 * dt - k_r)
            + np.where(min_obstacle_distance < d_safe, -safety_penalty, 0.0))


def collide(min_obstacle_distance: np.ndarray, nearest_robot_distance: np.ndarray,
            collision_radius: float, robot_contact: float, terminate: bool,
            collided: np.ndarray, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Contacts ``[W, R]``: ``collided | (d_obstacle < collision_radius | d_robot <
    robot_contact) & alive``; ``alive & ~collided`` when ``terminate``. Returns ``(collided,
    alive)``."""
    c = collided | (((min_obstacle_distance < collision_radius)
                     | (nearest_robot_distance < robot_contact)) & alive)
    return c, (alive & ~c if terminate else alive)


def update_counters(alive: np.ndarray, collided: np.ndarray, true_tracking_error: np.ndarray,
                    position: np.ndarray, target: np.ndarray, time: np.ndarray,
                    since: np.ndarray, collisions: np.ndarray, tracking_error_sum: np.ndarray,
                    max_tracking_error: np.ndarray, steps: np.ndarray,
                    time_to_target: np.ndarray, unanswered: np.ndarray) -> tuple:
    """The episode counters ``[W, R]`` after a step, for the robots ``alive`` before it:
    collisions, Σ and max of the true tracking error, steps, the time (``time [W]``) a robot
    first came within 0.5 m of its ``target [R, 2]``, and the open decision wait ``time −
    since`` (0 where ``since`` is NaN; a robot stopped before the step keeps its value).
    Returns the new ``(collisions, tracking_error_sum, max_tracking_error, steps,
    time_to_target, unanswered)``."""
    e = np.where(alive, true_tracking_error, 0.0)
    at = np.sqrt((position[..., 0] - target[:, 0]) ** 2
                 + (position[..., 1] - target[:, 1]) ** 2) < 0.5
    return (collisions + (collided & alive), tracking_error_sum + e,
            np.maximum(max_tracking_error, e), steps + alive,
            np.where(np.isnan(time_to_target) & at, time[:, None], time_to_target),
            np.where(alive, np.nan_to_num(time[:, None] - since, nan=0.0), unanswered))


def distress_clock(t: np.ndarray, in_distress: np.ndarray, takes: np.ndarray,
                   under_control: np.ndarray, since: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:class:`hmrcs_marl.metrics.DistressClock`'s step at ``t [W]``: a robot waits from the
    first step it is in distress and not taken over (``since``, NaN when not waiting).
    Returns ``(wait`` (of each new take-over: ``takes`` and not ``under_control`` before; NaN
    elsewhere), ``since)`` ``[W, R]``."""
    onset = np.where(np.isnan(since), t[:, None], since)
    wait = np.where(takes & ~under_control, t[:, None] - onset, np.nan)
    return wait, np.where(in_distress & ~takes, onset, np.nan)


def distress(actions: np.ndarray, help_mask: np.ndarray, alive: np.ndarray,
             decision_information: np.ndarray, alert_level: float, near_obstacle: np.ndarray,
             under_control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The engine's question to the operator ``[W, R]``: ``(help_requested, in_distress)``,
    ``help_requested = help_mask[actions] & alive`` (the supervisor chose a help order) and
    ``in_distress = alive & (help_requested | (‖e‖ ≥ alert_level) & near_obstacle |
    under_control)``."""
    help_requested = help_mask[actions] & alive
    return help_requested, alive & (help_requested
                                    | (decision_information >= alert_level) & near_obstacle
                                    | under_control)


def apply_command(status: np.ndarray, human_code: int, memory_code: int, actions: np.ndarray,
                  in_distress: np.ndarray, under_control: np.ndarray, alive: np.ndarray,
                  prev_mode: np.ndarray, time: np.ndarray, ht: int, kt: int,
                  failed_reload: np.ndarray, since: np.ndarray, counters: list,
                  takeover_waiting_s: np.ndarray, last_wait: np.ndarray) -> dict:
    """The operator's answer ``status [W, R]`` read (the engine's step in numpy): a take-over
    (``human_code`` or ``memory_code``, for a robot alive and in distress or already driven)
    runs mode ``ht`` or ``kt``, the supervisor's order ``actions`` otherwise; the decision
    waiting clock (:func:`distress_clock` from ``since``); the counters ``[switches,
    interventions, reloads, failed_reloads]``; the new take-overs' wait added to
    ``takeover_waiting_s`` and kept in ``last_wait``. Returns every output by name."""
    human, memory = status == human_code, status == memory_code
    takes = (human | memory) & (in_distress | under_control) & alive
    mode = np.where(takes & human, ht, np.where(takes & memory, kt, actions))
    clock = DistressClock(since.shape)
    clock.since[:] = since
    wait = clock.update(time[:, None], in_distress, takes, under_control)
    started = takes & ~under_control
    entered = mode != prev_mode
    switched = entered & (prev_mode >= 0) & alive
    return {"takes": takes, "mode": mode, "wait": wait, "since": clock.since,
            "started": started, "switched": switched,
            "status": (status * (takes | in_distress)).astype(np.int8),
            "counters": [counters[0] + switched, counters[1] + ((mode == ht) & entered),
                         counters[2] + ((mode == kt) & entered),
                         counters[3] + (failed_reload & alive)],
            "takeover_waiting_s": takeover_waiting_s + np.where(started, wait, 0.0),
            "last_wait": np.where(started, wait, last_wait)}


def after_step(was_alive: np.ndarray, was_collided: np.ndarray, collided: np.ndarray,
               mode: np.ndarray, prev_mode: np.ndarray, min_obstacle_distance: np.ndarray,
               counter_min_distance: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The engine's bookkeeping after the world stepped ``[W, R]`` (then
    :func:`update_counters` for the robots alive before the step): ``(crashed`` (``collided &
    ~was_collided``: the step a robot collides), ``prev_mode`` (``mode`` where it was alive),
    ``counter_min_distance`` (numpy's ``minimum``: NaN propagates)``)``."""
    return (collided & ~was_collided, np.where(was_alive, mode, prev_mode),
            np.minimum(counter_min_distance, min_obstacle_distance))
