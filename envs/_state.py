"""The centralized state a critic needs (MAPPO, QMIX, VDN): every robot's true quantities in one
flat, bounded float32 vector per world — its layout, its finite bounds, and the batched pass that
writes it for all worlds.

Layout (:func:`state_layout`): the time, then one block group per robot, robot by robot
(``robot_0``'s blocks, then ``robot_1``'s, …):

==========================  =====  ==========================================================
block                       size   what (true values, not the robots' estimates)
==========================  =====  ==========================================================
``time``                    1      t / horizon (once, first)
``position``                2      true position p_i (m)
``velocity``                2      true velocity ṗ_i (m/s)
``tracking_error``          1      ‖ρ_md − p_i‖, the true task tracking error (m)
``mode``                    M      one-hot of the mode at the last step (none before a step)
``operator_state``          4      one-hot of idle, deciding, human, memory
``in_distress``             1      1 while the robot is in distress (alert, help or operator)
``obstacle_distance``       O      true distance to each obstacle (m), clipped at sensor range
==========================  =====  ==========================================================

Bounds (:func:`state_bounds`): the workspace of the observation bounds for positions
(:func:`hmrcs_marl.envs._observations.workspace`: the scene's box widened by 5.2 m in the
shipped scenarios), ``±(max_speed + 8 σ_disturbance)`` for each
velocity component, 0 to the largest distance between the motion paths and the workspace for
the tracking error, 0 to the sensor range for distances, 0 to 1 otherwise. Values are clipped to
them, so every state lies in the state space.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmrcs_marl.config import Scenario
from hmrcs_marl.envs._observations import block_bounds, workspace
from hmrcs_marl.human_models.base import STATUS_NAMES

__all__ = ["STATE_BLOCKS", "state_layout", "state_bounds", "global_state"]

#: The per-robot blocks of the state, in order (after the one ``time`` column).
STATE_BLOCKS = ("position", "velocity", "tracking_error", "mode", "operator_state",
                "in_distress", "obstacle_distance")


def state_layout(scenario: Scenario) -> list[tuple[str, int, str]]:
    """``(name, size, description)`` of each block of one robot's part of the state, in order
    (the state is ``time`` then these blocks for every robot in turn)."""
    M, O = len(scenario.mode_names), len(scenario.obstacles)
    return [
        ("position", 2, "true position p_i (m)"),
        ("velocity", 2, "true velocity (m/s)"),
        ("tracking_error", 1, "true tracking error ‖ρ_md − p_i‖ (m)"),
        ("mode", M, "one-hot of the mode at the last step (" + ", ".join(scenario.mode_names)
         + ")"),
        ("operator_state", len(STATUS_NAMES), "one-hot of the operator state ("
         + ", ".join(STATUS_NAMES) + ")"),
        ("in_distress", 1, "1 while in distress"),
        ("obstacle_distance", O, "true distance to each obstacle (m), clipped at sensor range"),
    ]


def state_size(scenario: Scenario) -> int:
    """The state's length: ``1 + R · (robot blocks)``."""
    return 1 + len(scenario.robots) * sum(size for _, size, _ in state_layout(scenario))


def state_bounds(scenario: Scenario,
                 max_cycles: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` ``[S]`` float32 bounds of the state (see the module docstring)."""
    sc = scenario
    lo, hi, path_lo, path_hi = workspace(sc)
    speed = sc.dynamics.max_speed + 8.0 * sc.dynamics.disturbance_std
    error = float(np.linalg.norm(np.maximum(np.abs(path_lo - hi), np.abs(path_hi - lo))))
    sensor = sc.sensing.sensor_range
    block = {"position": (lo, hi), "velocity": (-speed, speed), "tracking_error": (0.0, error),
             "mode": (0.0, 1.0), "operator_state": (0.0, 1.0), "in_distress": (0.0, 1.0),
             "obstacle_distance": (0.0, sensor)}
    block["time"] = (0.0, 1.0)
    layout = [("time", 1, "")] + state_layout(sc) * len(sc.robots)
    return block_bounds(layout, block, f"scenario {sc.name!r}: the state")


def global_state(engine: Any, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``[W, S]`` float32: the state of every world of ``engine`` (an env's engine: its
    ``world``, ``prev_mode``, ``status`` and ``in_distress``), clipped to ``low, high``."""
    w, sc = engine.world, engine.scenario
    W, R = w.alive.shape
    M, K = len(sc.mode_names), len(STATUS_NAMES)
    mode = engine.prev_mode[..., None] == np.arange(M)  # one-hot; none before a step (-1)
    operator = engine.status[..., None] == np.arange(K)
    sensor = sc.sensing.sensor_range
    per_robot = np.concatenate([
        w.position, w.velocity, w.true_tracking_error[..., None], mode, operator,
        engine.in_distress[..., None],
        np.minimum(w.true_obstacle_distance, sensor),
    ], axis=-1).reshape(W, -1)  # [W, R · blocks]
    time = np.minimum(w.time / sc.scenario.horizon, 1.0)[:, None]  # [W, 1]
    state = np.concatenate([time, per_robot], axis=1)
    return np.clip(state, low, high).astype(np.float32)
