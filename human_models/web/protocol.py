"""The messages between the console's page and its server, and their bounds.

The page (``hmrcs_marl/human_models/web/console/``) and the server
(:mod:`~hmrcs_marl.human_models.web.server`) speak JSON over one WebSocket:

The page sends (:data:`MESSAGES`; nothing else is accepted)
    ``input`` (the held direction ``vx, vy`` of norm ≤ 1 and its number ``seq``), ``take_over``
    (a robot), ``hand_back``, ``start``, ``pause``, ``resume``, ``speed`` (× real time, within
    :data:`SPEED_RANGE`) and ``claim`` (a watcher asks to become the controller). Every
    message is validated (:func:`parse_message`): malformed JSON, an unknown type, a missing,
    extra or ill-typed field, an out-of-range velocity, robot or speed is a
    :class:`MessageError`. A page may send at most :data:`RATE_LIMIT_PER_S` messages per
    second (a token bucket of :data:`RATE_LIMIT_BURST`), each at most
    :data:`MAX_MESSAGE_BYTES` long.
The server sends
    ``init`` (the page's role, the scene, the trail and the settings below), ``state`` (one
    step: :func:`state_message`), ``role``, ``rejected`` (the reason) and ``end`` (the
    Table 2 row).
The settings
    The controlling page sends its held input at :data:`INPUT_HZ` Hz when it has sent
    nothing else for that long (and at once on every key change; a joystick drag at most
    :data:`PAD_HZ` times a second, so a drag stays within the rate limit); a step runs only
    when the latest input is at most :data:`STALE_INPUT_S` seconds old. The page's trail
    gains a point every :data:`TRAIL_STEP_M`, its speed buttons step through
    :data:`SPEEDS`, and a robot whose distress flickers within :data:`ALERT_HOLD_S` raises
    one alert.

What the person asked for, latched for one step, is a :class:`PersonInput`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmrcs_marl.human_models.base import DECIDING, STATUS_NAMES
from hmrcs_marl.style import page_mode_colours
from hmrcs_marl.validation import check_keys, is_number

__all__ = ["PersonInput", "MessageError", "parse_message", "MESSAGES", "STALE_INPUT_S",
           "INPUT_HZ", "PAD_HZ", "TRAIL_STEP_M", "SPEED_RANGE", "SPEEDS", "RATE_LIMIT_PER_S",
           "RATE_LIMIT_BURST", "MAX_MESSAGE_BYTES", "MAX_INT", "ALERT_HOLD_S", "mode_colours",
           "state_message", "check_speed"]

#: A step runs only on input at most this old (s); older, the simulation pauses.
STALE_INPUT_S = 0.25
#: How often the controlling page sends its held input (Hz), as a heartbeat too.
INPUT_HZ = 20
#: The most joystick moves a page sends per second (the latest position, on a timer): with
#: the heartbeat and key changes, well under :data:`RATE_LIMIT_PER_S`.
PAD_HZ = 30
#: A trail gains a point when its robot has moved this far (m) or changed mode.
TRAIL_STEP_M = 0.05
#: The simulation speed range (× real time).
SPEED_RANGE = (0.25, 2.0)
#: The speeds the page's − / + step through.
SPEEDS = (0.25, 0.5, 1.0, 1.5, 2.0)
#: Messages a page may send per second (token bucket rate), and the bucket's size.
RATE_LIMIT_PER_S = 60.0
RATE_LIMIT_BURST = 60
#: The largest message a page may send (bytes); a larger one closes its connection.
MAX_MESSAGE_BYTES = 4096
#: A robot that was waiting or driven within this many simulated seconds does not raise a
#: new alert (beep, "needs help" line) when it is queued again: its distress flickers.
ALERT_HOLD_S = 2.0

#: The largest integer a message may hold (2**53 − 1, JavaScript's largest exact
#: integer): ``seq`` is 0 to this, a number ("num") a float or an integer within ± this.
MAX_INT = 2**53 - 1
#: The messages a page may send: type → {field: kind} ("int", "num"). Nothing else is
#: accepted.
MESSAGES: dict[str, dict[str, str]] = {
    "input": {"seq": "int", "vx": "num", "vy": "num"},  # held direction, norm <= 1
    "take_over": {"robot": "int"},
    "hand_back": {},
    "start": {},
    "pause": {},
    "resume": {},
    "speed": {"value": "num"},
    "claim": {},  # a watcher asks to become the controller (when none is connected)
}


def mode_colours(mode_names: list[str]) -> dict[str, str]:
    """Each mode's colour as ``#rrggbb`` (and ``""``: no mode yet), from the core's table
    (:func:`hmrcs_marl.style.page_mode_colours`), so the page and the videos agree."""
    return page_mode_colours(mode_names)


class MessageError(ValueError):
    """A page's message is invalid; the message says what was expected."""


def parse_message(text: str | bytes, num_robots: int) -> dict[str, Any]:
    """A page's message, validated: the JSON object as a dict.

    Raises:
        MessageError: not JSON, not an object, an unknown ``type``, a missing, extra or
            ill-typed field (``seq`` an integer 0 to :data:`MAX_INT`; a number a float, or
            an integer within ± :data:`MAX_INT`), a velocity of norm > 1, a robot outside
            ``0..num_robots − 1``, a speed outside :data:`SPEED_RANGE`.
    """
    if isinstance(text, bytes):
        raise MessageError("expected a JSON text message, got binary data")
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as err:  # (ValueError: also an int of > 4300 digits)
        raise MessageError(f"malformed JSON: {getattr(err, 'msg', err)}") from None
    if not isinstance(data, dict):
        raise MessageError(f"expected a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if kind not in MESSAGES:
        raise MessageError(f"unknown type {kind!r} (expected one of {', '.join(MESSAGES)})")
    want = MESSAGES[kind]
    check_keys(data, ("type", *want), kind, error=MessageError, noun="field", tail="")
    for key, what in want.items():
        if key not in data:
            raise MessageError(f"{kind}: missing field {key!r}")
        v = data[key]
        if what == "int":  # (robot is range-checked below, with its own message)
            ok = type(v) is int and (key == "robot" or 0 <= v <= MAX_INT)
            expected = "an integer" if key == "robot" else f"an integer from 0 to {MAX_INT}"
        else:  # a JSON integer may be any size: only those a float holds exactly
            ok = (type(v) is float and math.isfinite(v)) or (type(v) is int
                                                             and abs(v) <= MAX_INT)
            expected = "a finite number"
        if not ok:
            shown = repr(v) if len(repr(v)) <= 40 else repr(v)[:30] + "…"
            raise MessageError(f"{kind}: {key}: expected {expected}, got {shown}")
    if kind == "input" and math.hypot(data["vx"], data["vy"]) > 1.0 + 1e-9:
        raise MessageError(f"input: velocity ({data['vx']}, {data['vy']}) out of range: "
                           "expected a direction of norm <= 1")
    if kind == "take_over" and not 0 <= data["robot"] < num_robots:
        raise MessageError(f"take_over: robot {data['robot']} out of range (robot_0.."
                           f"robot_{num_robots - 1})")
    if kind == "speed" and not SPEED_RANGE[0] <= data["value"] <= SPEED_RANGE[1]:
        raise MessageError(f"speed: {data['value']} out of range (expected "
                           f"{SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g})")
    return data


@dataclass
class PersonInput:
    """What the person asked for, latched for one step
    (:meth:`~hmrcs_marl.human_models.web.server.Console.next_tick`)."""

    seq: int = -1  #: the latest input message's number
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  #: direction, norm ≤ 1
    received: float = -math.inf  #: when it last came, heartbeats too (the loop's clock, s)
    seq_received: float = -math.inf  #: when this ``seq`` first came (the loop's clock, s)
    take_over: int | None = None  #: a robot the person asked to take over
    hand_back: bool = False  #: the person handed back


def check_speed(speed: float) -> float:
    """``speed`` if within :data:`SPEED_RANGE`, else a ValueError naming ``--speed``."""
    if not is_number(speed) or not SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]:
        raise ValueError(f"--speed: expected {SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g} (× real "
                         f"time), got {speed!r}")
    return float(speed)


def state_message(t: float, step: int, positions: np.ndarray, desired: np.ndarray,
                  modes: list[str | None], operator: np.ndarray, error: np.ndarray,
                  distress: np.ndarray, distress_s: np.ndarray, since: np.ndarray,
                  alive: np.ndarray, extra: dict[str, np.ndarray], detected: np.ndarray,
                  controlled: int, velocity: np.ndarray, step_ms: float) -> dict[str, Any]:
    """The ``state`` message of one step (arrays over robots). The queue: the robots in
    distress that no one drives, first come first served."""
    waiting = distress & alive & (operator == DECIDING)
    order = np.argsort(np.where(waiting, since, np.inf), kind="stable")
    robots = []
    for r in range(len(positions)):
        row = {"p": [float(positions[r, 0]), float(positions[r, 1])],
               "d": [float(desired[r, 0]), float(desired[r, 1])], "mode": modes[r],
               "op": STATUS_NAMES[int(operator[r])], "err": float(error[r]),
               "distress": bool(distress[r]), "distress_s": float(distress_s[r]),
               "alive": bool(alive[r])}
        for key, arr in extra.items():
            v = arr[r]
            row[key] = v.item() if hasattr(v, "item") else v
        robots.append(row)
    return {"type": "state", "t": float(t), "step": int(step), "robots": robots,
            "queue": [int(r) for r in order if waiting[r]], "controlled": int(controlled),
            "input": [float(velocity[0]), float(velocity[1])],
            "detected": [bool(d) for d in detected], "step_ms": round(float(step_ms), 3)}

