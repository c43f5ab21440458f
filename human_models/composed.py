"""A human model = *when* (a trigger) × *how* (a control).

A :class:`Trigger` decides when the human takes a robot over and when it hands back; a
:class:`Control` decides what reference the human drives with. :class:`ComposedHuman` pairs any
trigger with any control and implements the operator protocol of :mod:`.base`::

    from hmrcs_marl.human_models import ComposedHuman, DDMTrigger, DetourControl
    human = ComposedHuman(DDMTrigger(noise=0.5), DetourControl(speed=0.8))

Both parts are batched over ``[worlds, robots]`` and reset with the scenario and a
``np.random.SeedSequence`` (one generator per world is spawned from it).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numba
import numpy as np

from hmrcs_marl.human_models.base import (
    DECIDING,
    HUMAN,
    IDLE,
    HumanModel,
    OperatorCommand,
    Situation,
    spawn_each,
)

__all__ = ["Trigger", "Control", "ComposedHuman", "TrapClearedHandBack", "unit",
           "motion_direction", "hand_over_status"]


def unit(v: np.ndarray) -> np.ndarray:
    """Unit vectors over the last axis (zero stays zero)."""
    n = np.sqrt((v * v).sum(axis=-1, keepdims=True))
    return np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), 0.0)


def motion_direction(s: Situation, idx: Any = ...) -> np.ndarray:
    """Unit desired motion direction ``[W, R, 2]`` (or of the robots ``idx``, an index into
    the ``[W, R]`` axes: ``[n, 2]``): along ρ̇_md, or towards ρ_md when the motion task stands
    still (zero where both are zero)."""
    desired_velocity = s.desired_velocity[idx]
    moving = (desired_velocity ** 2).sum(-1, keepdims=True) > 1e-18
    return unit(np.where(moving, desired_velocity, s.desired_position[idx] - s.position[idx]))


@runtime_checkable
class Trigger(Protocol):
    """When to take over (``take_over``) and when to hand back (``hand_back``)."""

    def reset(self, scenario: Any, num_worlds: int, num_robots: int,
              seeds: list[np.random.SeedSequence]) -> None: ...

    def reset_worlds(self, worlds: np.ndarray, seeds: list[np.random.SeedSequence]) -> None: ...

    def take_over(self, s: Situation, driving: np.ndarray) -> np.ndarray: ...

    def hand_back(self, s: Situation, driving: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Control(Protocol):
    """The reference ``(ρ_hd [W, R, 2], ρ̇_hd [W, R, 2])`` the human drives with (eq 22)."""

    def reset(self, scenario: Any, num_worlds: int, num_robots: int,
              seeds: list[np.random.SeedSequence]) -> None: ...

    def reset_worlds(self, worlds: np.ndarray, seeds: list[np.random.SeedSequence]) -> None: ...

    def reference(self, s: Situation, driving: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class TrapClearedHandBack:
    """Hand-back rule shared by the built-in triggers.

    At take-over the obstacles visible to the robot (the trap) and the desired motion direction
    are remembered; the human hands back once every one of those obstacles is behind the robot
    (relative to that direction) and farther than the obstacle task's activation radius, so the
    supervisor's orders are free of the trap again. A robot that stops running is handed back.
    """

    def _reset_hand_back(self, scenario: Any, num_worlds: int, num_robots: int) -> None:
        self.release_radius = scenario.safety.activation_radius
        self.trap = np.zeros((num_worlds, num_robots, len(scenario.obstacles)), dtype=bool)
        self.direction = np.zeros((num_worlds, num_robots, 2))

    def _reset_hand_back_worlds(self, worlds: np.ndarray) -> None:
        self.trap[worlds] = False
        self.direction[worlds] = 0.0

    def remember_trap(self, s: Situation, started: np.ndarray) -> None:
        if not np.count_nonzero(started):  # nothing to remember (the common case; count_nonzero:
            return  # ~3x faster than any() on a few robots)
        idx = np.nonzero(started)
        self.trap[idx] = s.obstacle_visible[idx]  # [n, O]
        self.direction[idx] = motion_direction(s, idx)  # [n, 2]

    def hand_back(self, s: Situation, driving: np.ndarray) -> np.ndarray:
        out = np.zeros(driving.shape, dtype=bool)  # [W, R]
        if not np.count_nonzero(driving):  # (the common case)
            return out
        wi, ri = np.nonzero(driving)  # only the robots being driven can be handed back, [n]
        p, d = s.position[wi, ri], self.direction[wi, ri]  # [n, 2]
        # behind: (p − o)·d > 0, i.e. p·d > o·d, for every obstacle o  # [n, O]
        behind = (p[:, :1] * d[:, :1] + p[:, 1:] * d[:, 1:]) > d @ s.obstacle_positions.T
        far = s.obstacle_distance[wi, ri] >= self.release_radius
        cleared = np.all(~self.trap[wi, ri] | (behind & far), axis=-1)
        out[wi, ri] = cleared | ~s.alive[wi, ri]
        return out


class ComposedHuman(HumanModel):
    """A human model made of a trigger and a control (see the module docstring).

    Per robot: idle → (distress) deciding → (trigger fires) human → (trigger hands back) idle.
    """

    name = "composed"

    def __init__(self, trigger: Trigger, control: Control, name: str | None = None):
        for obj, proto in ((trigger, Trigger), (control, Control)):
            if not isinstance(obj, proto):
                raise TypeError(f"ComposedHuman: {type(obj).__name__} does not implement "
                                f"{proto.__name__}")
        self.trigger, self.control = trigger, control
        if name is not None:
            self.name = name

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        super().reset(scenario, num_worlds, num_robots, seeds)
        t_seeds, c_seeds = spawn_each(self.seeds, 2)
        self.trigger.reset(scenario, num_worlds, num_robots, t_seeds)
        self.control.reset(scenario, num_worlds, num_robots, c_seeds)
        self.driving = np.zeros((num_worlds, num_robots), dtype=bool)

    def reset_worlds(self, worlds, seeds) -> None:
        t_seeds, c_seeds = spawn_each(list(seeds), 2)
        self.trigger.reset_worlds(worlds, t_seeds)
        self.control.reset_worlds(worlds, c_seeds)
        self.driving[worlds] = False

    def step(self, s: Situation) -> OperatorCommand:
        started = self.trigger.take_over(s, self.driving)
        if hasattr(self.trigger, "remember_trap"):
            self.trigger.remember_trap(s, started)
        self.driving = self.driving | started
        handed_back = self.trigger.hand_back(s, self.driving)
        # a take-over lasts at least the step it starts in: driving &= ~(handed_back &
        # ~started); status HUMAN where driving, else DECIDING in distress, else IDLE (one
        # compiled pass, hand_over_status)
        status = np.empty(self.driving.shape, dtype=np.int8)  # [W, R]
        if hand_over_status(self.driving, handed_back, started, s.in_distress, HUMAN, DECIDING,
                            IDLE, status):
            ref_pos, ref_vel = self.control.reference(s, self.driving)
        else:
            ref_pos, ref_vel = np.zeros((2, *s.position.shape))
        info = getattr(self.trigger, "info", dict)()
        return OperatorCommand(status=status, reference_position=ref_pos,
                               reference_velocity=ref_vel, info=info)

    def initial_info(self) -> dict[str, np.ndarray]:
        """The trigger's info (e.g. the DDM's evidence, 0) as it reads after the reset."""
        return getattr(self.trigger, "info", dict)()


@numba.njit(cache=True, nogil=True)
def hand_over_status(driving, handed_back, started, in_distress, human, deciding, idle,
                     status):  # pragma: no cover - compiled (tested against numpy)
    """:meth:`ComposedHuman.step`'s bookkeeping over ``[W, R]``, in place: ``driving &=
    ~(handed_back & ~started)``, ``status = where(driving, human, where(in_distress,
    deciding, idle))`` (int8); returns whether any robot is driven."""
    n = driving.size
    dr = driving.reshape(n)  # (written: the model's own C-contiguous array)
    hb = np.ascontiguousarray(handed_back).reshape(n)
    st = np.ascontiguousarray(started).reshape(n)
    dis = np.ascontiguousarray(in_distress).reshape(n)
    out = status.reshape(n)
    any_driven = False
    for i in range(n):
        dr[i] = dr[i] and not (hb[i] and not st[i])
        out[i] = human if dr[i] else (deciding if dis[i] else idle)
        any_driven |= dr[i]
    return any_driven
