"""The scripted human: a fixed reaction rule (trigger) and a geometric detour (control).

*When* (:class:`ReactionDelayTrigger`): the human takes over a robot in distress once its
decision information (the task tracking error) has stayed at or above the threshold ξ for
``reaction_delay`` seconds; it hands back by :class:`~.composed.TrapClearedHandBack`.

*How* (:class:`DetourControl`): the human drives the robot at ``speed`` towards its current
desired point ρ_md(t) — which lies beyond the obstacles it is stuck at — and slides along
circles of radius ``clearance`` around every visible obstacle in its way (the radial component
that would take it closer is removed, and a proportional push restores the clearance). Through
the paper's traps (gaps of 3 m) this drives through the middle of the gap; around a cluster too
tight for the clearance it goes around.

Parameters of :class:`ScriptedHuman` (``None`` = the scenario's value):

=================  ==========================================================================
threshold          ξ, tracking error (m) — scenario ``decision.threshold`` (paper_sim 4)
reaction_delay     seconds above ξ before take-over — scenario ``human.reaction_delay`` (1 s)
speed              driving speed (m/s) — scenario ``human.speed`` (paper_sim 0.6)
clearance          distance kept from obstacle centres (m) — scenario ``human.clearance``
=================  ==========================================================================
"""

from __future__ import annotations

import numba
import numpy as np

from hmrcs_marl.human_models.base import Situation
from hmrcs_marl.human_models.composed import ComposedHuman, TrapClearedHandBack

__all__ = ["ScriptedHuman", "DetourControl", "ReactionDelayTrigger", "detour_velocity",
           "reaction_delay_step"]


def _check(owner: str, **params: float | None) -> None:
    for key, val in params.items():
        if val is not None and not (isinstance(val, (int, float)) and np.isfinite(val)
                                    and val >= 0):
            raise ValueError(f"{owner}: {key} must be a finite number >= 0, got {val!r}")


class DetourControl:
    """Aim at the desired point at ``speed``; slide along obstacle ``clearance`` circles."""

    def __init__(self, speed: float | None = None, clearance: float | None = None,
                 band: float = 0.5, push_gain: float = 2.0):
        _check("DetourControl", speed=speed, clearance=clearance, band=band, push_gain=push_gain)
        self._speed, self._clearance = speed, clearance
        self.band, self.push_gain = band, push_gain

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        self.speed = scenario.human.speed if self._speed is None else self._speed
        self.clearance = scenario.human.clearance if self._clearance is None else self._clearance

    def reset_worlds(self, worlds, seeds) -> None:  # stateless
        pass

    def velocity(self, s: Situation) -> np.ndarray:
        """Human reference velocity ``[W, R, 2]`` for every robot."""
        return self._velocity(s.position, s.desired_position, s.obstacle_visible,
                              s.obstacle_positions)

    def _velocity(self, position: np.ndarray, desired: np.ndarray, visible: np.ndarray,
                  obstacles: np.ndarray) -> np.ndarray:
        """:meth:`velocity` of robots given by ``position``, ``desired`` ``[..., 2]`` and
        ``visible`` ``[..., O]``."""
        # one compiled pass over the robots (detour_velocity, below):
        #   v = speed · (ρ_md − p̂)/‖ρ_md − p̂‖; for each visible obstacle o within c + b
        #   (c the clearance, b the band), with outward normal n_o = (p̂ − p_o)/‖p̂ − p_o‖:
        #   v −= w_o min(v·n_o, 0) n_o (slide), w_o = clip((c + b − d_o)/b, 0, 1), and
        #   v += k_push (c − d_o) n_o inside c (push out); then ‖v‖ ≤ speed
        shape = position.shape
        O = visible.shape[-1]
        v = np.empty((int(np.prod(shape[:-1])), 2))  # [n, 2]
        detour_velocity(position.reshape(-1, 2), desired.reshape(-1, 2),
                        visible.reshape(-1, O), np.ascontiguousarray(obstacles[:, 0]),
                        np.ascontiguousarray(obstacles[:, 1]), self.speed, self.clearance,
                        self.band, self.push_gain, v)
        return v.reshape(shape)

    def reference(self, s: Situation, driving: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # ρ_hd = p̂ and ρ̇_hd = v: eq 22 then gives exactly v_h = v; computed for the driven
        # robots only
        vel = np.zeros(s.position.shape)  # [W, R, 2]
        idx = np.nonzero(driving)
        if len(idx[0]):
            vel[idx] = self._velocity(s.position[idx], s.desired_position[idx],
                                      s.obstacle_visible[idx], s.obstacle_positions)
        return s.position.copy(), vel


@numba.njit(cache=True, nogil=True)
def detour_velocity(position, desired, visible, obs_x, obs_y, speed, clearance, band, push_gain,
                    v):  # pragma: no cover - compiled (tested against the numpy formula)
    """The scripted human's velocity ``v [n, 2]`` (:class:`DetourControl`): ``speed``
    towards ``desired [n, 2]`` from ``position [n, 2]``; for each obstacle ``visible [n, O]``
    within ``clearance + band``, the inward component along its outward normal removed with
    weight 1 inside the clearance fading to 0 at ``clearance + band``, and inside the
    clearance a push ``push_gain · (clearance − d)`` outwards (both summed over the obstacles
    in index order); then capped at ``speed``. The numpy formula it computes, bit for bit,
    is in :meth:`DetourControl._velocity`'s comment and in ``tests/core/test_kernels.py``."""
    n, O = visible.shape
    outer = clearance + band
    for i in range(n):
        gx, gy = desired[i, 0] - position[i, 0], desired[i, 1] - position[i, 1]
        norm = np.sqrt(gx * gx + gy * gy)
        ux, uy = (gx / norm, gy / norm) if norm > 1e-12 else (0.0, 0.0)
        vx, vy = speed * ux, speed * uy
        slide_x = slide_y = push_x = push_y = 0.0
        for o in range(O):
            rx, ry = position[i, 0] - obs_x[o], position[i, 1] - obs_y[o]
            d = np.sqrt(rx * rx + ry * ry)
            d_pos = max(d, 1e-9)
            nx, ny = rx / d_pos, ry / d_pos  # outward normal
            near = visible[i, o] and d < outer
            w = min(max((outer - d) / band, 0.0), 1.0) if near else 0.0
            inward = min(vx * nx + vy * ny, 0.0)
            wi = w * inward
            push = push_gain * (clearance - d) if near and d < clearance else 0.0
            if o == 0:
                slide_x, slide_y, push_x, push_y = wi * nx, wi * ny, push * nx, push * ny
            else:
                slide_x += wi * nx
                slide_y += wi * ny
                push_x += push * nx
                push_y += push * ny
        vx, vy = vx - slide_x, vy - slide_y  # slide: drop the inward part
        vx, vy = vx + push_x, vy + push_y  # then push out
        norm = np.sqrt(vx * vx + vy * vy)
        scale = min(1.0, speed / max(norm, 1e-12))
        v[i, 0], v[i, 1] = vx * scale, vy * scale


class ReactionDelayTrigger(TrapClearedHandBack):
    """Take over after the decision information stayed ≥ ξ for ``reaction_delay`` seconds."""

    def __init__(self, threshold: float | None = None, reaction_delay: float | None = None):
        _check("ReactionDelayTrigger", threshold=threshold, reaction_delay=reaction_delay)
        self._threshold, self._delay = threshold, reaction_delay

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        self.threshold = scenario.decision.threshold if self._threshold is None else (
            self._threshold)
        self.reaction_delay = scenario.human.reaction_delay if self._delay is None else (
            self._delay)
        self.above_steps = np.zeros((num_worlds, num_robots), dtype=np.int64)
        self._reset_hand_back(scenario, num_worlds, num_robots)

    def reset_worlds(self, worlds, seeds) -> None:
        self.above_steps[worlds] = 0
        self._reset_hand_back_worlds(worlds)

    def take_over(self, s: Situation, driving: np.ndarray) -> np.ndarray:
        # one compiled pass (reaction_delay_step, below): above = in distress, alive and
        # decision information ≥ ξ; above_steps counts the steps above while not driven (else
        # 0); take over once (above_steps − 1)·Δt ≥ reaction_delay (0 s at the first step)
        started = np.empty(driving.shape, dtype=bool)  # [W, R]
        reaction_delay_step(s.in_distress, s.alive, s.decision_information, self.threshold,
                            driving, s.dt, self.reaction_delay - 1e-9,
                            self.above_steps, started)
        return started


@numba.njit(cache=True, nogil=True)
def reaction_delay_step(in_distress, alive, decision_information, threshold, driving, dt,
                        delay, above_steps,
                        started):  # pragma: no cover - compiled (tested against numpy)
    """:class:`ReactionDelayTrigger`'s step over ``[W, R]``, in place: ``above = in_distress &
    alive & (decision_information ≥ threshold)``, ``above_steps = where(above & ~driving,
    above_steps + 1, 0)``, ``started = ~driving & above & ((above_steps − 1)·dt ≥ delay)``."""
    n = driving.size
    dis, al = np.ascontiguousarray(in_distress).reshape(n), np.ascontiguousarray(alive).reshape(n)
    di = np.ascontiguousarray(decision_information).reshape(n)
    dr = np.ascontiguousarray(driving).reshape(n)
    steps, out = above_steps.reshape(n), started.reshape(n)  # (written: C-contiguous)
    for i in range(n):
        above = dis[i] and al[i] and di[i] >= threshold
        steps[i] = steps[i] + 1 if above and not dr[i] else 0
        out[i] = not dr[i] and above and (steps[i] - 1) * dt >= delay


class ScriptedHuman(ComposedHuman):
    """:class:`ReactionDelayTrigger` × :class:`DetourControl` (see the module docstring)."""

    name = "scripted"

    def __init__(self, threshold: float | None = None, reaction_delay: float | None = None,
                 speed: float | None = None, clearance: float | None = None):
        super().__init__(ReactionDelayTrigger(threshold, reaction_delay),
                         DetourControl(speed, clearance))
