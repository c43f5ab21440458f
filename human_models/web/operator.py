"""A real person as the operator: :class:`WebOperator`, driven from a browser console.

The person watches the robots on a web page (``hmrcs_marl/human_models/web/console/``: plain
HTML, JavaScript and CSS served by the package, no build step, no CDN, works offline), is
alerted when a robot is in distress, takes it over, drives it and hands it back. To the env
the person is one more human model under the operator protocol
(:mod:`~hmrcs_marl.human_models.base`), so supervisors, the knowledge base, the metrics,
recordings and traces work unchanged::

    from hmrcs_marl.human_models.web.operator import WebOperator
    human = WebOperator(port=8765)          # prints http://127.0.0.1:8765/?token=...
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human=human)

``hmrcs operate`` (:mod:`hmrcs_marl.eval.operate`) is the usual way in: it runs the episode
in the server's own event loop and shows the supervisor's modes and the metrics too. The
page's server and its defences: :mod:`~hmrcs_marl.human_models.web.server`; the messages
between them: :mod:`~hmrcs_marl.human_models.web.protocol`.

What the person's input means
    While the person drives robot r, its answer is HUMAN with ρ_hd = p̂ and ρ̇_hd = v (eq 22,
    as the scripted human's control): the human task's velocity reference is exactly the
    person's ``v``. The page sends ``v`` as a direction of norm ≤ 1 (arrow keys / WASD, or
    the joystick pad); the server scales it by the scenario's ``human.speed`` (paper_sim
    0.6 m/s). No key held: ``v = 0``, the person holds the robot where it is.

One person, one robot at a time
    The person drives at most one robot. The others in distress wait in a queue, first come
    first served (the page shows it; the person may pick any of them, as the person decides
    whom to help), and their decision waiting time counts — the env measures it from each
    robot's own distress onset, as for
    :class:`~hmrcs_marl.human_models.operators.SharedOperator`. A take-over is refused (and
    the page says why) for a robot that is not in distress (the human only acts when asked),
    while another robot is being driven (hand that one back first), and for a robot the
    knowledge base is replaying (it is hidden from the person). Handing back is the person's
    decision (key H or Esc): a robot stays driven after its distress ends until the person
    hands it back.
"""

from __future__ import annotations

import logging
import webbrowser
from typing import Any

import numpy as np

from hmrcs_marl.human_models.base import (
    DECIDING,
    HUMAN,
    IDLE,
    STATUS_NAMES,
    HumanModel,
    OperatorCommand,
)
from hmrcs_marl.human_models.web.protocol import PersonInput, mode_colours, state_message
from hmrcs_marl.human_models.web.server import Console
from hmrcs_marl.style import TARGET_COLOUR, page_colour

__all__ = ["WebOperator", "DistressTimes", "scene_of"]

log = logging.getLogger("hmrcs_marl.operate")


class WebOperator(HumanModel):
    """A person at a browser as the operator (see the module docstring).

    Args:
        port: the port the console listens on (0: a free one).
        host: the address it listens on.
        speed: the initial simulation speed (× real time).
        token: the session token (default: random).
        open_browser: open the console in the default browser at the first reset.

    Used on its own (``human=WebOperator(port=...)`` in any env loop), it serves the
    console from a background thread at its first reset, prints the URL, and its
    :meth:`step` waits for the next tick (real time, fresh input, not paused); the page then
    shows what an operator sees (positions, distress, the operator's state; the
    supervisor's own mode only as "WT" when it asks for help). :mod:`hmrcs_marl.eval.operate`
    instead runs the console in its own event loop, paces the steps and sets
    :attr:`paced_externally`.
    """

    name = "web"

    def __init__(self, port: int = 0, host: str = "127.0.0.1", speed: float = 1.0,
                 token: str | None = None, open_browser: bool = False):
        self.console = Console(host, port, token, speed)
        self.open_browser = open_browser
        self.paced_externally = False
        self.latched = PersonInput()
        self.notes: list[str] = []  #: what the person asked for and could not have

    def reset(self, scenario: Any, num_worlds: int, num_robots: int,
              seeds: list[np.random.SeedSequence]) -> None:
        super().reset(scenario, num_worlds, num_robots, seeds)
        if num_worlds != 1:
            raise ValueError(f"WebOperator: one person operates one world (num_worlds = 1), "
                             f"got {num_worlds}")
        self.driving = -1
        self.human_speed = float(scenario.human.speed)
        self.latched = PersonInput()
        self.notes = []
        self._step = 0
        self._distress = DistressTimes(num_robots)
        self._detected = np.zeros(len(scenario.obstacles), dtype=bool)
        if not self.paced_externally:
            self.console.reset_episode(scene_of(scenario, human=self.name), num_robots,
                                       scenario.dt)
            if not self.console.serving_in_thread:
                url = self.console.start_in_thread()
                print(f"hmrcs operator console: {url}", flush=True)
                if self.open_browser:
                    webbrowser.open(url)

    def latch(self, person: PersonInput) -> None:
        """The person's input for the next step (:meth:`Console.next_tick`'s answer)."""
        self.latched = person

    def close(self) -> None:
        """Stop the console's background server (when this model started it)."""
        self.console.stop_thread()

    def step(self, s: Any) -> OperatorCommand:
        if not self.paced_externally:
            self.latch(self.console.next_tick_blocking())
        cmd = self.command(s)
        if not self.paced_externally:
            self.console.publish_threadsafe(self._situation_state(s, cmd))
        return cmd

    def command(self, s: Any) -> OperatorCommand:
        """The answer for one step from the latched input (see the module docstring)."""
        person, R = self.latched, self.num_robots
        asking = s.in_distress[0] & s.alive[0]
        if person.hand_back and self.driving >= 0:
            self.driving = -1
        r = person.take_over
        if r is not None and r != self.driving:
            if self.driving >= 0:
                self._note(f"robot_{r}: hand back robot_{self.driving} first (one robot at a "
                           "time)")
            elif not asking[r]:
                self._note(f"robot_{r} is not asking for help (the operator acts only when "
                           "asked, or the memory drives it)")
            else:
                self.driving = r
        if self.driving >= 0 and not s.alive[0, self.driving]:
            self._note(f"robot_{self.driving} has stopped: handed back")
            self.driving = -1
        status = np.where(asking, DECIDING, IDLE).astype(np.int8)
        ref_pos, ref_vel = np.zeros((1, R, 2)), np.zeros((1, R, 2))
        if self.driving >= 0:  # ρ_hd = p̂, ρ̇_hd = v: eq 22 gives v_h = v
            d = self.driving
            status[d] = HUMAN
            ref_pos[0, d] = s.position[0, d]
            ref_vel[0, d] = person.velocity * self.human_speed
        return OperatorCommand(status=status[None], reference_position=ref_pos,
                               reference_velocity=ref_vel)

    def _note(self, text: str) -> None:
        self.notes.append(text)
        log.info("take-over refused: %s", text)

    def _situation_state(self, s: Any, cmd: OperatorCommand) -> dict[str, Any]:
        """The ``state`` message from what an operator sees (used on its own)."""
        self._step += 1
        t = float(s.time[0])
        distress = s.in_distress[0]
        self._detected |= s.obstacle_visible[0].any(axis=0)
        op = np.asarray(cmd.status[0])
        modes = ["HT" if o == HUMAN else "WT" if h else None
                 for o, h in zip(op, s.help_requested[0])]
        return state_message(t, self._step, s.position[0], s.desired_position[0], modes, op,
                             s.decision_information[0], distress,
                             self._distress.update(t, distress), self._distress.since,
                             s.alive[0], {}, self._detected, self.driving,
                             self.latched.velocity, 0.0) | {"notes": self.take_notes()}

    def take_notes(self) -> list[str]:
        """The notes since the last call (the page shows them), emptied."""
        notes, self.notes = self.notes, []
        return notes


class DistressTimes:
    """Per robot: since when it has been in distress (the queue's order, the page's "time in
    distress")."""

    def __init__(self, num_robots: int):
        self.since = np.full(num_robots, np.nan)

    def update(self, t: float, distress: np.ndarray) -> np.ndarray:
        """Seconds in distress per robot at time ``t`` (0 when not)."""
        self.since = np.where(distress, np.where(np.isnan(self.since), t, self.since), np.nan)
        return np.where(distress, t - self.since, 0.0)


def scene_of(scenario: Any, *, supervisor: str | None = None, human: str | None = None,
             seed: int | None = None) -> dict[str, Any]:
    """The page's scene of a :class:`~hmrcs_marl.config.Scenario`: what does not change in an
    episode, and the view's bounds (obstacles, starts, targets and the motion tasks' paths,
    padded by d_safe + 0.5 m, as the videos frame it)."""
    sc = scenario
    offset = np.array([r.motion_offset for r in sc.robots], dtype=float)
    velocity = np.array([r.motion_velocity for r in sc.robots], dtype=float)
    obstacles = np.array([o.position for o in sc.obstacles], dtype=float).reshape(-1, 2)
    starts = np.array([r.start for r in sc.robots], dtype=float)
    targets = np.array([r.target for r in sc.robots], dtype=float)
    pts = np.concatenate([obstacles, starts, targets, offset,
                          offset + velocity * sc.scenario.horizon])
    pad = sc.safety.d_safe + 0.5
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    return {"scenario": sc.name, "supervisor": supervisor, "human": human, "seed": seed,
            "target_colour": page_colour(TARGET_COLOUR),
            "dt": sc.dt, "robots": [f"robot_{i}" for i in range(len(sc.robots))],
            "mode_names": list(sc.mode_names), "operator_states": list(STATUS_NAMES),
            "obstacles": obstacles.tolist(), "obstacle_radius": sc.safety.obstacle_radius,
            "robot_radius": sc.safety.robot_radius, "d_safe": sc.safety.d_safe,
            "alert_level": sc.decision.alert_level, "starts": starts.tolist(),
            "targets": targets.tolist(), "human_speed": sc.human.speed,
            "bounds": [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])],
            "colours": mode_colours(list(sc.mode_names))}
