"""A scripted human operator: a fixed reaction rule and a geometric detour.

*When* (trigger): the human takes over a robot in distress once its decision information (the
task tracking error) has stayed at or above the threshold ξ for ``reaction_delay`` seconds.

*How* (control): the human drives the robot at ``speed`` towards its current desired point
ρ_md(t) — which lies beyond the obstacles it is stuck at — and slides along circles of radius
``clearance`` around every visible obstacle in its way (the radial component that would take it
closer is removed, and a proportional push restores the clearance). Through the paper's traps
(gaps of 3 m) this drives straight through the middle of the gap; around a cluster too tight for
the clearance it goes around.

*Hand-back*: once every obstacle that was visible at take-over is behind the robot (relative to
the desired motion direction) and farther than the obstacle task's activation radius, so the
supervisor's orders are free of the trap again.

Parameters (defaults from the scenario's ``[human]`` and ``[decision]`` tables):

=================  ==========================================================================
threshold          ξ (m of tracking error) — scenario ``decision.threshold``
reaction_delay     seconds above ξ before take-over — scenario ``human.reaction_delay``
speed              driving speed (m/s) — scenario ``human.speed``
clearance          distance kept from obstacle centres (m) — scenario ``human.clearance``
=================  ==========================================================================
"""

from __future__ import annotations

import numpy as np

from hmrcs_marl.human_models.base import (
    DECIDING,
    HUMAN,
    IDLE,
    HumanModel,
    OperatorCommand,
    Situation,
)

__all__ = ["ScriptedHuman", "DetourControl"]


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), 0.0)


class DetourControl:
    """The scripted detour: aim at the desired point, slide along obstacle clearance circles."""

    def __init__(self, speed: float, clearance: float, band: float = 0.5, push_gain: float = 2.0):
        self.speed, self.clearance, self.band, self.push_gain = speed, clearance, band, push_gain

    def velocity(self, s: Situation) -> np.ndarray:
        """Human reference velocity ``[W, R, 2]`` for every robot."""
        v = self.speed * _unit(s.desired_position - s.position)  # [W, R, 2]
        rel = s.position[:, :, None, :] - s.obstacle_positions  # [W, R, O, 2]
        d = np.linalg.norm(rel, axis=-1)  # [W, R, O]
        n = rel / np.maximum(d, 1e-9)[..., None]  # outward normals
        near = s.obstacle_visible & (d < self.clearance + self.band)
        # weight 1 inside the clearance, fading to 0 at clearance + band
        w = np.where(near, np.clip((self.clearance + self.band - d) / self.band, 0.0, 1.0), 0.0)
        inward = np.minimum((v[:, :, None, :] * n).sum(-1), 0.0)  # [W, R, O] (≤ 0)
        v = v - ((w * inward)[..., None] * n).sum(axis=2)  # slide: drop inward part
        push = np.where(near & (d < self.clearance), self.push_gain * (self.clearance - d), 0.0)
        v = v + (push[..., None] * n).sum(axis=2)
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        return v * np.minimum(1.0, self.speed / np.maximum(speed, 1e-12))


class ScriptedHuman(HumanModel):
    """Takes over after a fixed reaction delay above ξ; drives a geometric detour; hands back
    once the obstacles it saw are behind the robot and out of the avoidance radius.

    Args:
        threshold: ξ; ``None`` → ``scenario.decision.threshold``.
        reaction_delay: s above ξ before take-over; ``None`` → ``scenario.human.reaction_delay``.
        speed: driving speed (m/s); ``None`` → ``scenario.human.speed``.
        clearance: distance kept from obstacle centres (m); ``None`` → ``scenario.human.clearance``.
    """

    name = "scripted"

    def __init__(
        self,
        threshold: float | None = None,
        reaction_delay: float | None = None,
        speed: float | None = None,
        clearance: float | None = None,
    ):
        for key, val in (("threshold", threshold), ("reaction_delay", reaction_delay),
                         ("speed", speed), ("clearance", clearance)):
            if val is not None and not (np.isfinite(val) and val >= 0):
                raise ValueError(f"ScriptedHuman: {key} must be a finite number >= 0, got {val!r}")
        self._params = {"threshold": threshold, "reaction_delay": reaction_delay,
                        "speed": speed, "clearance": clearance}

    def reset(self, scenario, num_worlds, num_robots, seed) -> None:
        super().reset(scenario, num_worlds, num_robots, seed)
        p = self._params
        self.threshold = scenario.decision.threshold if p["threshold"] is None else p["threshold"]
        self.reaction_delay = (scenario.human.reaction_delay if p["reaction_delay"] is None
                               else p["reaction_delay"])
        speed = scenario.human.speed if p["speed"] is None else p["speed"]
        clearance = scenario.human.clearance if p["clearance"] is None else p["clearance"]
        self.control = DetourControl(speed, clearance)
        self.release_radius = scenario.safety.activation_radius
        shape = (num_worlds, num_robots)
        self.above_steps = np.zeros(shape, dtype=np.int64)
        self.driving = np.zeros(shape, dtype=bool)
        self.cluster = np.zeros((*shape, len(scenario.obstacles)), dtype=bool)
        self.direction = np.zeros((*shape, 2))

    def reset_worlds(self, worlds, seeds) -> None:
        self.above_steps[worlds] = 0
        self.driving[worlds] = False
        self.cluster[worlds] = False

    # ------------------------------------------------------------------ trigger
    def take_over(self, s: Situation) -> np.ndarray:
        """``[W, R]`` robots the human takes over at this step."""
        above = s.in_distress & s.alive & (s.decision_information >= self.threshold)
        self.above_steps = np.where(above & ~self.driving, self.above_steps + 1, 0)
        return (~self.driving & (self.above_steps * s.dt >= self.reaction_delay - 1e-9) & above)

    def hand_back(self, s: Situation) -> np.ndarray:
        """``[W, R]`` robots the human hands back at this step."""
        rel = s.position[:, :, None, :] - s.obstacle_positions  # [W, R, O, 2]
        behind = (rel * self.direction[:, :, None, :]).sum(-1) > 0
        far = s.obstacle_distance >= self.release_radius
        clear = np.all(~self.cluster | (behind & far), axis=-1)
        return self.driving & (clear | ~s.alive)

    # ------------------------------------------------------------------ step
    def step(self, s: Situation) -> OperatorCommand:
        start = self.take_over(s)
        self.cluster = np.where(start[..., None], s.obstacle_visible, self.cluster)
        motion_dir = _unit(np.where(np.linalg.norm(s.desired_velocity, axis=-1, keepdims=True)
                                    > 1e-9, s.desired_velocity, s.desired_position - s.position))
        self.direction = np.where(start[..., None], motion_dir, self.direction)
        self.driving |= start
        self.driving &= ~self.hand_back(s)
        status = np.where(self.driving, HUMAN, np.where(s.in_distress, DECIDING, IDLE))
        return OperatorCommand(
            status=status.astype(np.int8),
            reference_position=s.position.copy(),  # ρ_hd = p̂ and ρ̇_hd = v: eq 22 gives v_h = v
            reference_velocity=(np.where(self.driving[..., None], self.control.velocity(s), 0.0)
                                if self.driving.any() else np.zeros_like(s.position)),
        )
